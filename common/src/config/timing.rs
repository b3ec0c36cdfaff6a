//! The loop's timing: the lockstep (`[lockstep]`: pace, waits, deadlines, time-outs), the
//! real-time set-up (`[realtime]`) and the plant's failsafe (`[failsafe]`).

use clap::ValueEnum;
use serde::{Deserialize, Serialize};

use super::check::{field, range, urange};
use super::ConfigError;

/// The plant's fallback when commands stop arriving in time.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default, ValueEnum)]
#[serde(rename_all = "lowercase")]
#[value(rename_all = "lowercase")]
pub enum FailsafePolicy {
    /// Keep applying the last valid command.
    Hold,
    /// All rotors at Ω_idle.
    Idle,
    /// Level the attitude and descend at a bounded rate, idle on touchdown (z ≤ 0).
    #[default]
    Descend,
}

/// Failsafe settings of the plant.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct FailsafeConfig {
    /// Consecutive deadline misses after which the plant enters failsafe.
    pub after_misses: u64,
    /// hold, idle or descend.
    pub policy: FailsafePolicy,
    /// Descent rate of the `descend` policy (m/s).
    pub descent_rate: f64,
}

impl Default for FailsafeConfig {
    fn default() -> Self {
        Self { after_misses: 20, policy: FailsafePolicy::Descend, descent_rate: 0.5 }
    }
}

impl FailsafeConfig {
    /// Checks the miss count and the descent rate.
    pub fn validate(&self) -> Result<(), ConfigError> {
        urange("failsafe.after_misses", self.after_misses, 1, 1_000_000)?;
        range("failsafe.descent_rate", self.descent_rate, 0.01, 5.0)
    }
}

/// How the plant paces ticks.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default, ValueEnum)]
#[serde(rename_all = "lowercase")]
#[value(rename_all = "lowercase")]
pub enum Pace {
    /// As fast as both processes allow; never times out; deterministic.
    Free,
    /// One tick per h on CLOCK_MONOTONIC absolute deadlines (the HIL default).
    #[default]
    Realtime,
}

impl Pace {
    /// Lower-case name.
    pub fn name(self) -> &'static str {
        match self {
            Self::Free => "free",
            Self::Realtime => "realtime",
        }
    }
}

/// How a process waits for its peer's message.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default, ValueEnum)]
#[serde(rename_all = "lowercase")]
#[value(rename_all = "lowercase")]
pub enum WaitStrategy {
    /// Busy-poll the subscriber.
    #[default]
    Spin,
    /// Sleep on the link's event (iceoryx2: the listener) with a timeout.
    Block,
    /// Deadline-aware: sleep until the message is due − an adaptive margin, spin a bounded
    /// window (`lockstep.spin_us`), then sleep on the event (real-time pace; at free pace the
    /// bounded spin and the event).
    Deadline,
}

impl WaitStrategy {
    /// Lower-case name.
    pub fn name(self) -> &'static str {
        match self {
            Self::Spin => "spin",
            Self::Block => "block",
            Self::Deadline => "deadline",
        }
    }
}

/// The lockstep loop between the two processes.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LockstepConfig {
    /// Free or real-time pace.
    pub pace: Pace,
    /// Wait strategy of the plant.
    pub plant_wait: WaitStrategy,
    /// Wait strategy of the controller.
    pub ctrl_wait: WaitStrategy,
    /// Real-time pace: how long after t_k the plant waits for command k (µs).
    pub budget_us: u64,
    /// How long each side waits for its peer at start-up (ms).
    pub startup_timeout_ms: u64,
    /// The controller declares the plant dead after this long without a sample (ms).
    pub peer_timeout_ms: u64,
    /// Per-tick records (trace.csv, trace.mcap, replay) cover at most this many ticks.
    pub record_ticks: u64,
    /// `deadline` wait: the least margin before a due time at which a sleep ends (µs).
    pub margin_min_us: u64,
    /// `deadline` wait: the most margin; the margin adapts to the wake-up lateness between them (µs).
    pub margin_max_us: u64,
    /// `deadline` wait: how the margin follows the wake-up lateness of the sleeps.
    pub margin_rule: MarginRule,
    /// `deadline` wait: how long past the due time a side spins before it sleeps on the event (µs).
    pub spin_us: u64,
    /// Real-time pace: while the controller spins for a due sample, it runs a scratch copy of its
    /// law on the last sample every this many µs, so that the law is hot when the sample comes
    /// (0: never). quadstep's own planar laws; a user's law through the SDK is not copied.
    pub warm_us: u64,
    /// Real-time pace: the plant never runs more than this many ticks behind wall time; past it,
    /// the lost interval is integrated with the held command and its ticks counted as skipped.
    pub max_lag_ticks: u64,
    /// Real-time pace: a sample published later than this after t_k is a plant overrun (µs).
    pub publish_slack_us: u64,
    /// Real-time pace: wall-clock speed factor; the loop runs `speed` times faster than simulated
    /// time (0.5: half speed), every deadline and time-out divided by it. The flight is the same.
    pub speed: f64,
}

impl Default for LockstepConfig {
    fn default() -> Self {
        Self {
            pace: Pace::Realtime,
            // Both sides sleep until their message is due − a margin, spin a bounded window, then
            // sleep on the event: a whole-run busy poll at SCHED_FIFO is throttled by the kernel
            // (sched_rt_runtime_us: 50 ms of every second; measured 485 of 10 001 ticks missed),
            // and a blocked side pays a cross-core wake-up (~25 µs here) on every message.
            plant_wait: WaitStrategy::Deadline,
            ctrl_wait: WaitStrategy::Deadline,
            budget_us: 500,
            startup_timeout_ms: 10_000,
            peer_timeout_ms: 100,
            record_ticks: 1_000_000,
            margin_min_us: 30,
            margin_max_us: 300,
            margin_rule: MarginRule::Quantile,
            spin_us: 100,
            warm_us: 10,
            max_lag_ticks: 5,
            publish_slack_us: 100,
            speed: 1.0,
        }
    }
}

impl LockstepConfig {
    /// Checks the budget against one tick period `h` (s) and the time-outs and record length.
    pub fn validate(&self, h: f64) -> Result<(), ConfigError> {
        let period_us = (h * 1e6).round() as u64;
        if self.budget_us == 0 || self.budget_us > period_us {
            return Err(field(
                "lockstep.budget_us",
                format!("must be in [1, {period_us}] µs (one tick period h), got {}", self.budget_us),
            ));
        }
        urange("lockstep.startup_timeout_ms", self.startup_timeout_ms, 1, 600_000)?;
        urange("lockstep.peer_timeout_ms", self.peer_timeout_ms, 1, 600_000)?;
        urange("lockstep.record_ticks", self.record_ticks, 1, 10_000_000)?;
        // Absolute bounds, not the period's: the defaults hold for every allowed h (a margin longer
        // than a period only means the wait never sleeps).
        urange("lockstep.margin_min_us", self.margin_min_us, 0, 1_000_000)?;
        urange("lockstep.margin_max_us", self.margin_max_us, self.margin_min_us, 1_000_000)?;
        urange("lockstep.spin_us", self.spin_us, 0, 1_000_000)?;
        urange("lockstep.warm_us", self.warm_us, 0, 1_000_000)?;
        urange("lockstep.max_lag_ticks", self.max_lag_ticks, 1, 1_000_000)?;
        urange("lockstep.publish_slack_us", self.publish_slack_us, 1, 1_000_000)?;
        range("lockstep.speed", self.speed, 0.05, 20.0)?;
        if self.pace == Pace::Free && self.speed != 1.0 {
            return Err(field(
                "lockstep.speed",
                format!(
                    "a speed factor needs lockstep.pace = realtime (free pace has no clock to speed up), got {}",
                    self.speed
                ),
            ));
        }
        Ok(())
    }

    /// A simulated interval (ns) as wall-clock time at this `speed` (ns).
    pub fn wall_ns(&self, sim_ns: u64) -> u64 {
        (sim_ns as f64 / self.speed).round() as u64
    }

    /// The wall-clock tick period (ns) of steps of `h` (s) at this `speed`.
    pub fn period_ns(&self, h: f64) -> u64 {
        (h * 1e9 / self.speed).round() as u64
    }
}

/// How the `deadline` wait's margin (sleep ends this long before the due time) follows the
/// measured wake-up lateness, inside [`margin_min_us`, `margin_max_us`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum MarginRule {
    /// 1.25 × the 99.5th percentile of the last 1024 wakes' lateness: a rare late wake is let be
    /// late rather than paid for by spinning through the next few hundred ticks.
    #[default]
    Quantile,
    /// Up at once to twice a late wake, down by 1/256 a wake (the rule before `quantile`).
    Peak,
}

/// Real-time set-up; each step is tried and reported, fatal only when `required`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RealtimeConfig {
    /// Pin each process to its core.
    pub pin: bool,
    /// Core of the plant.
    pub plant_core: usize,
    /// Core of the controller.
    pub ctrl_core: usize,
    /// Ask for SCHED_FIFO.
    pub sched_fifo: bool,
    /// SCHED_FIFO priority (1–99).
    pub priority: i32,
    /// Lock all memory (mlockall).
    pub mlockall: bool,
    /// With mlockall, lock pages as they are first touched (MCL_ONFAULT), not every page mapped:
    /// the binary's untouched text and the transports' unused mappings stay out of memory.
    pub lock_on_fault: bool,
    /// Hold the kernel's PM QoS request `/dev/cpu_dma_latency` at 0 µs while the process runs,
    /// as cyclictest does: an idle core polls instead of halting, so a sleeping loop wakes on a
    /// core that never left (on a VM: a vCPU the hypervisor did not take away). Best effort: a
    /// refusal is reported, never fatal, whatever `required` says.
    pub cpu_dma_latency: bool,
    /// Fail the start-up when a requested step (pinning, SCHED_FIFO, mlockall) is refused.
    pub required: bool,
}

impl Default for RealtimeConfig {
    fn default() -> Self {
        Self {
            pin: true,
            plant_core: 0,
            ctrl_core: 1,
            sched_fifo: true,
            priority: 80,
            mlockall: true,
            lock_on_fault: true,
            cpu_dma_latency: true,
            required: false,
        }
    }
}

impl RealtimeConfig {
    /// Checks the SCHED_FIFO priority and both cores.
    pub fn validate(&self) -> Result<(), ConfigError> {
        if !(1..=99).contains(&self.priority) {
            return Err(field("realtime.priority", format!("must be in [1, 99], got {}", self.priority)));
        }
        urange("realtime.plant_core", self.plant_core as u64, 0, 4095)?;
        urange("realtime.ctrl_core", self.ctrl_core as u64, 0, 4095)
    }
}
