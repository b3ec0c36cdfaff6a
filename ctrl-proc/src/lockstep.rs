//! The controller's side of the lockstep loop: wait for sample k, compute,
//! publish command k. It never reads the truth, and it notices a dead plant
//! within `lockstep.peer_timeout_ms` of silence.

use std::time::Duration;

use common::config::{Config, WaitStrategy};
use common::record::CtrlRecord;
use common::rt::{now_ns, LatencyHistogram};
use common::run::{CtrlResult, Ending};
use common::transport::{CtrlLink, PeerLiveness, TransportError};
use common::wire::{Command, Header, FLAG_STOP, PROTOCOL_VERSION};
use common::{ConfigError, Trajectory};

use crate::{AnyController, Controller};

/// Why the controller could not run.
#[derive(Debug, thiserror::Error)]
pub enum CtrlError {
    /// Transport or start-up failure.
    #[error(transparent)]
    Transport(#[from] TransportError),
    /// Bad config.
    #[error(transparent)]
    Config(#[from] ConfigError),
}

/// Options of one controller run beyond the config.
#[derive(Debug, Clone)]
pub struct CtrlOptions {
    /// iceoryx2 instance.
    pub instance: String,
    /// Protocol version announced at start-up.
    pub version: u32,
    /// Fault injection for tests: before every 10th good command, send a bad one.
    pub inject: Option<Inject>,
    /// iceoryx2 node name instead of `quadstep-ctrl-<instance>` (a foreign controller's stand-in:
    /// the plant must judge liveness by the pid of the greeting, never by a node name).
    pub node_name: Option<String>,
}

/// A hostile command to inject (tests of the plant's validation).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Inject {
    /// Ω₁ = NaN.
    Nan,
    /// Ω₁ above Ω_max.
    Over,
    /// A tick 1000 ahead.
    Future,
    /// Protocol version + 1.
    Version,
    /// After every 10th good command, the same command labelled with the next tick (an answer
    /// published before its sample): the plant must reject it as `before_sample`.
    Ahead,
    /// Every command in rpm instead of rad/s (×60/2π), and no good one: all out of range.
    Rpm,
    /// Every command without the SATURATED flag, whatever the rotors do (a controller that
    /// claims nothing): metrics must not depend on it.
    NoFlags,
    /// The first answer 150 ms late (a slow start), then normal.
    SlowStart,
}

impl Inject {
    /// Parses `nan`, `over`, `future`, `version`.
    pub fn parse(s: &str) -> Option<Self> {
        Some(match s {
            "nan" => Self::Nan,
            "over" => Self::Over,
            "future" => Self::Future,
            "version" => Self::Version,
            "ahead" => Self::Ahead,
            "rpm" => Self::Rpm,
            "noflags" => Self::NoFlags,
            "slowstart" => Self::SlowStart,
            _ => return None,
        })
    }

    /// The corrupted copy of a good command.
    pub fn corrupt(self, mut c: Command) -> Command {
        match self {
            Self::Nan => c.omega1 = f64::NAN,
            Self::Over => c.omega1 = 1e5,
            Self::Future => c.header.tick += 1000,
            Self::Version => c.header.version += 1,
            Self::Ahead => c.header.tick += 1,
            Self::Rpm => {
                c.omega1 *= 60.0 / std::f64::consts::TAU;
                c.omega2 *= 60.0 / std::f64::consts::TAU;
            }
            Self::NoFlags => c.header.flags = 0,
            Self::SlowStart => {}
        }
        c
    }

    /// All allowed names, for the error message.
    pub const NAMES: &'static str = "nan, over, future, version, ahead, rpm, noflags, slowstart";
}

/// Outputs of a controller run.
pub struct CtrlRun {
    /// Counts and percentiles.
    pub result: CtrlResult,
    /// Compute-time histogram.
    pub compute: LatencyHistogram,
    /// One-way sample latency histogram.
    pub one_way: LatencyHistogram,
    /// Every sample processed and the command answered (up to the preallocated capacity).
    pub record: Vec<CtrlRecord>,
}

impl CtrlRun {
    /// Writes `ctrl.json`, `compute.hgrm` and `one_way.hgrm` into `dir`.
    pub fn write_outputs(&self, dir: &std::path::Path) -> std::io::Result<()> {
        common::run::write_json(&dir.join("ctrl.json"), &self.result)?;
        common::record::write(&dir.join("ctrl_record.bin"), &self.record)?;
        self.compute.write_hgrm(&dir.join("compute.hgrm"))?;
        self.one_way.write_hgrm(&dir.join("one_way.hgrm"))
    }
}

/// Runs the controller until the plant stops, dies, or a signal arrives.
pub fn run(cfg: &Config, opts: &CtrlOptions, granted: common::rt::Granted) -> Result<CtrlRun, CtrlError> {
    let mut ctrl = AnyController::from_config(cfg)?;
    let stop = || common::signals::received().is_some();
    let startup = Duration::from_millis(cfg.lockstep.startup_timeout_ms);
    let link = match &opts.node_name {
        Some(n) => CtrlLink::connect_ctrl_as(&opts.instance, n, opts.version, startup, &stop)?,
        None => CtrlLink::connect_ctrl(&opts.instance, opts.version, startup, &stop)?,
    };
    let traj = Trajectory::from_config(&cfg.trajectory);
    let h = cfg.sim.h;
    let block = cfg.lockstep.ctrl_wait == WaitStrategy::Block;
    let peer_timeout_ns = cfg.lockstep.peer_timeout_ms * 1_000_000;
    let (mut compute, mut one_way) = (LatencyHistogram::new(), LatencyHistogram::new());
    let (mut answered, mut rejected) = (0u64, 0u64);
    let mut last_tick = None;
    let mut ending = Ending::PlantStopped;
    let mut transport_error: Option<String> = None;

    // Room for the configured flight; a longer run (a soak) stops recording, never the loop.
    let mut record: Vec<CtrlRecord> = Vec::with_capacity(cfg.sim.ticks().min(cfg.lockstep.record_ticks) as usize + 16);
    common::rt::prefault(&mut record);
    let mut alloc_mark = common::alloc_count::allocations();
    let mut last_seen = now_ns();
    'run: loop {
        if answered == 100 {
            alloc_mark = common::alloc_count::allocations();
        }
        // Wait for the next sample.
        let sample = loop {
            match link.try_receive() {
                Ok(Some(s)) => break s,
                Ok(None) => {}
                Err(e) => {
                    transport_error = Some(e.to_string());
                    ending = Ending::TransportFailed;
                    break 'run;
                }
            }
            if stop() {
                ending = Ending::Signal;
                break 'run;
            }
            let now = now_ns();
            if now - last_seen > peer_timeout_ns {
                if link.peer_liveness() != PeerLiveness::Alive {
                    ending = Ending::PeerDead;
                    break 'run;
                }
                last_seen = now;
            }
            if block {
                link.wait_event(Duration::from_nanos(peer_timeout_ns));
            } else {
                std::hint::spin_loop();
            }
        };
        let received = now_ns();
        last_seen = received;
        if sample.header.version != PROTOCOL_VERSION {
            rejected += 1;
            continue;
        }
        if sample.header.flags & FLAG_STOP != 0 {
            break;
        }
        one_way.record(received.saturating_sub(sample.header.stamp_ns));
        let k = sample.header.tick;
        let r = traj.at(k as f64 * h);
        let out = ctrl.update(&sample.state(), &r);
        let now = now_ns();
        let mut cmd = out.command(k, &r, now, now - received);
        match opts.inject {
            Some(i @ (Inject::Nan | Inject::Over | Inject::Future | Inject::Version)) if k % 10 == 5 => {
                let _ = link.send(i.corrupt(cmd));
            }
            Some(i @ (Inject::Rpm | Inject::NoFlags)) => cmd = i.corrupt(cmd),
            Some(Inject::SlowStart) if answered == 0 => std::thread::sleep(Duration::from_millis(150)),
            _ => {}
        }
        if let Err(e) = link.send(cmd) {
            transport_error = Some(e.to_string());
            ending = Ending::TransportFailed;
            break;
        }
        if let (Some(i @ Inject::Ahead), 5) = (opts.inject, k % 10) {
            let _ = link.send(i.corrupt(cmd));
        }
        if record.len() < record.capacity() {
            record.push(CtrlRecord { sample, command: cmd });
        }
        compute.record(now_ns() - received);
        answered += 1;
        last_tick = Some(k);
    }
    if ending == Ending::Signal {
        // Tell the plant we stop, so it ends its run instead of flying on in failsafe.
        let next = last_tick.map_or(0, |k| k + 1);
        let _ = link.send(Command { header: Header::new(next, FLAG_STOP, now_ns()), ..Default::default() });
    }
    let result = CtrlResult {
        ending,
        answered,
        rejected_samples: rejected,
        compute: compute.percentiles(),
        one_way: one_way.percentiles(),
        realtime: granted,
        allocations_in_loop: if answered > 100 { common::alloc_count::allocations() - alloc_mark } else { 0 },
        loans_in_loop: answered.saturating_sub(100),
        peak_rss_kib: common::rt::peak_rss_kib(),
        last_tick,
        transport_error,
    };
    Ok(CtrlRun { result, compute, one_way, record })
}
