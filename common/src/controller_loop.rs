//! The one controller loop: wait for sample k, compute, publish command k, over any
//! [`CtrlEnd`] and any [`Controller`].
//!
//! It never reads the truth, and it notices a dead plant within
//! `lockstep.peer_timeout_ms` of silence. The per-sample step ([`Responder`]) is
//! also what the in-process link runs inside its `send`, so a controller process and
//! `quadstep sim` compute every command with the same calls in the same order.

use std::time::Duration;

use crate::config::{Config, WaitStrategy};
use crate::control::{ControlOutput, Controller};
use crate::link::CtrlEnd;
use crate::record::CtrlRecord;
use crate::rt::{now_ns, Granted, LatencyHistogram};
use crate::run::{CtrlResult, Ending};
use crate::wire::{Command, Header, Sample, FLAG_STOP, PROTOCOL_VERSION};
use crate::Trajectory;

/// The per-sample step of every controller end: reference at the sample's time, control
/// update, the wire command.
#[derive(Debug, Clone)]
pub struct Responder<C> {
    ctrl: C,
    traj: Trajectory,
    h: f64,
}

impl<C: Controller> Responder<C> {
    /// A controller flying the config's trajectory at the config's h.
    pub fn new(ctrl: C, cfg: &Config) -> Self {
        Self { ctrl, traj: Trajectory::from_config(&cfg.trajectory), h: cfg.sim.h }
    }

    /// The command answering `sample` (received at `received_ns`), stamped by `clock` after
    /// the update, and the controller's output.
    #[inline]
    pub fn answer(&mut self, sample: &Sample, received_ns: u64, clock: impl Fn() -> u64) -> (Command, ControlOutput) {
        let k = sample.header.tick;
        let r = self.traj.at(k as f64 * self.h);
        let out = self.ctrl.update(&sample.state(), &r);
        let now = clock();
        (out.command(k, &r, now, now.saturating_sub(received_ns)), out)
    }
}

/// A hostile command to inject (tests of the clock master's judge); `--inject` of `ctrl-proc`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
#[value(rename_all = "lower")]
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
    /// Writes `ctrl.json`, `ctrl_record.bin`, `compute.hgrm` and `one_way.hgrm` into `dir`.
    pub fn write_outputs(&self, dir: &std::path::Path) -> std::io::Result<()> {
        crate::run::write_json(&dir.join("ctrl.json"), &self.result)?;
        crate::record::write(&dir.join("ctrl_record.bin"), &self.record)?;
        self.compute.write_hgrm(&dir.join("compute.hgrm"))?;
        self.one_way.write_hgrm(&dir.join("one_way.hgrm"))
    }
}

/// What ends the wait for a sample other than a sample.
enum Waited {
    Sample(Sample),
    End(Ending),
}

/// The loop's state between samples.
struct Loop {
    block: bool,
    peer_timeout_ns: u64,
    last_seen: u64,
    transport_error: Option<String>,
}

impl Loop {
    /// Waits for the next sample: a signal, a dead plant or a transport failure end the wait.
    #[inline]
    fn next_sample<L: CtrlEnd>(&mut self, link: &mut L) -> Waited {
        loop {
            match link.try_receive() {
                Ok(Some(s)) => return Waited::Sample(s),
                Ok(None) => {}
                Err(e) => {
                    self.transport_error = Some(e.to_string());
                    return Waited::End(Ending::TransportFailed);
                }
            }
            if crate::signals::received().is_some() {
                return Waited::End(Ending::Signal);
            }
            let now = now_ns();
            if now - self.last_seen > self.peer_timeout_ns {
                if link.peer_liveness() != crate::transport::PeerLiveness::Alive {
                    return Waited::End(Ending::PeerDead);
                }
                self.last_seen = now;
            }
            if self.block {
                link.wait(Duration::from_nanos(self.peer_timeout_ns));
            } else {
                std::hint::spin_loop();
            }
        }
    }
}

/// Sends `cmd` with the injection `inject` applied (tests of the plant's judge).
#[inline]
fn send_injected<L: CtrlEnd>(
    link: &mut L,
    inject: Option<Inject>,
    mut cmd: Command,
    answered: u64,
) -> Result<Command, crate::transport::TransportError> {
    let k = cmd.header.tick;
    match inject {
        Some(i @ (Inject::Nan | Inject::Over | Inject::Future | Inject::Version)) if k % 10 == 5 => {
            let _ = link.send(i.corrupt(cmd));
        }
        Some(i @ (Inject::Rpm | Inject::NoFlags)) => cmd = i.corrupt(cmd),
        Some(Inject::SlowStart) if answered == 0 => std::thread::sleep(Duration::from_millis(150)),
        _ => {}
    }
    link.send(cmd)?;
    if let (Some(i @ Inject::Ahead), 5) = (inject, k % 10) {
        let _ = link.send(i.corrupt(cmd));
    }
    Ok(cmd)
}

/// Runs the controller on `link` until the plant stops, dies, or a signal arrives.
pub fn run<L: CtrlEnd, C: Controller>(
    link: &mut L,
    ctrl: C,
    cfg: &Config,
    inject: Option<Inject>,
    granted: Granted,
) -> CtrlRun {
    let mut resp = Responder::new(ctrl, cfg);
    let peer_timeout_ns = cfg.lockstep.peer_timeout_ms * 1_000_000;
    let block = cfg.lockstep.ctrl_wait == WaitStrategy::Block;
    let mut lp = Loop { block, peer_timeout_ns, last_seen: now_ns(), transport_error: None };
    let (mut compute, mut one_way) = (LatencyHistogram::new(), LatencyHistogram::new());
    let (mut answered, mut rejected) = (0u64, 0u64);
    let mut last_tick = None;
    let mut ending = Ending::PlantStopped;
    // Room for the configured flight; a longer run (a soak) stops recording, never the loop.
    let mut record: Vec<CtrlRecord> = Vec::with_capacity(cfg.sim.ticks().min(cfg.lockstep.record_ticks) as usize + 16);
    crate::rt::prefault(&mut record);
    let mut alloc_mark = crate::alloc_count::allocations();
    loop {
        if answered == 100 {
            alloc_mark = crate::alloc_count::allocations();
        }
        let sample = match lp.next_sample(link) {
            Waited::Sample(s) => s,
            Waited::End(e) => {
                ending = e;
                break;
            }
        };
        let received = now_ns();
        lp.last_seen = received;
        if sample.header.version != PROTOCOL_VERSION {
            rejected += 1;
            continue;
        }
        if sample.header.flags & FLAG_STOP != 0 {
            break;
        }
        one_way.record(received.saturating_sub(sample.header.stamp_ns));
        let (cmd, _) = resp.answer(&sample, received, now_ns);
        let cmd = match send_injected(link, inject, cmd, answered) {
            Ok(c) => c,
            Err(e) => {
                lp.transport_error = Some(e.to_string());
                ending = Ending::TransportFailed;
                break;
            }
        };
        if record.len() < record.capacity() {
            record.push(CtrlRecord { sample, command: cmd });
        }
        compute.record(now_ns() - received);
        answered += 1;
        last_tick = Some(sample.header.tick);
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
        allocations_in_loop: if answered > 100 { crate::alloc_count::allocations() - alloc_mark } else { 0 },
        loans_in_loop: answered.saturating_sub(100) * L::ALLOCS_PER_SEND,
        peak_rss_kib: crate::rt::peak_rss_kib(),
        last_tick,
        transport_error: lp.transport_error,
    };
    CtrlRun { result, compute, one_way, record }
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::ValueEnum;

    #[test]
    fn inject_names_are_the_ones_the_tests_pass() {
        let names: Vec<String> =
            Inject::value_variants().iter().map(|v| v.to_possible_value().unwrap().get_name().to_string()).collect();
        assert_eq!(names, ["nan", "over", "future", "version", "ahead", "rpm", "noflags", "slowstart"]);
    }
}
