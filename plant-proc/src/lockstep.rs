//! The plant's side of the lockstep loop: the clock master.
//!
//! For tick k: (real-time pace) sleep until t_k on an absolute CLOCK_MONOTONIC
//! deadline; publish the sample; wait for `Command{tick: k}` (free pace: for
//! as long as it takes; real-time pace: until t_k + budget); validate it;
//! apply it or hold the last valid one and count a miss; integrate one RK4
//! step. Everything the loop records goes to preallocated buffers; files are
//! written after the loop.

use std::path::Path;
use std::time::Duration;

use common::config::{Config, Pace, WaitStrategy};
use common::metrics::{MetricsAccumulator, TraceRow};
use common::record::PlantRecord;
use common::rt::{now_ns, sleep_until, LatencyHistogram};
use common::run::{Ending, PlantResult, Rejections};
use common::transport::{PeerLiveness, PlantLink, TransportError};
use common::wire::{Command, Header, Sample, Truth, FLAG_FAILSAFE, FLAG_HELD, FLAG_SATURATED, FLAG_STOP};
use common::{Actuator, Trajectory};

use crate::failsafe::Failsafe;
use crate::Plant;

/// Options of one plant run beyond the config.
#[derive(Debug, Clone)]
pub struct PlantOptions {
    /// iceoryx2 instance.
    pub instance: String,
    /// Protocol version announced at start-up (tests of the refusal use another).
    pub version: u32,
}

/// Why the plant could not run.
#[derive(Debug, thiserror::Error)]
pub enum PlantError {
    /// Transport or start-up failure.
    #[error(transparent)]
    Transport(#[from] TransportError),
    /// Real-time set-up refused while required.
    #[error(transparent)]
    Realtime(#[from] common::rt::RealtimeRefused),
}

pub use common::judge::{judge, Verdict};

/// Outputs of a plant run: the result, histograms and per-tick records (written by the caller).
pub struct PlantRun {
    /// Counts, metrics, latencies.
    pub result: PlantResult,
    /// Round-trip histogram.
    pub round_trip: LatencyHistogram,
    /// Wake-up lateness histogram.
    pub wake_lateness: LatencyHistogram,
    /// Slack histogram.
    pub slack: LatencyHistogram,
    /// Per-tick records (sample, applied command, truth, latencies).
    pub record: Vec<PlantRecord>,
    /// Tick period (s).
    pub h: f64,
}

impl PlantRun {
    /// The trace rows (`trace.csv`), derived from the records: true state at t,
    /// applied F, M and Ω held over [t, t+h).
    pub fn trace_rows(&self) -> Vec<TraceRow> {
        self.record
            .iter()
            .map(|r| TraceRow {
                tick: r.sample.header.tick,
                t: r.truth.header.tick as f64 * self.h,
                x: r.truth.x,
                z: r.truth.z,
                theta: r.truth.theta,
                x_d: r.x_d,
                z_d: r.z_d,
                f: r.truth.f,
                m: r.truth.m,
                omega1: r.truth.omega1,
                omega2: r.truth.omega2,
                m_computed: r.command.m,
                saturated: r.truth.header.flags & FLAG_SATURATED != 0,
            })
            .collect()
    }
}

/// Longest single wait on the command event before the loop looks at signals and liveness again.
const WAIT_SLICE_NS: u64 = 10_000_000;

/// Runs the plant for the config's ticks on `opts.instance`.
pub fn run(cfg: &Config, opts: &PlantOptions, granted: common::rt::Granted) -> Result<PlantRun, PlantError> {
    let stop = || common::signals::received().is_some();
    let startup = Duration::from_millis(cfg.lockstep.startup_timeout_ms);
    let mut link = PlantLink::connect_plant(&opts.instance, opts.version, startup, &stop)?;
    let gauges = std::sync::Arc::new(common::watch::LoopGauges::default());
    let _watcher = common::watch::Watcher::start("plant-proc", gauges.clone(), cfg.lockstep.peer_timeout_ms);

    let ticks = cfg.sim.ticks();
    let h = cfg.sim.h;
    let period_ns = (h * 1e9).round() as u64;
    let budget_ns = cfg.lockstep.budget_us * 1000;
    let realtime = cfg.lockstep.pace == Pace::Realtime;
    let block = cfg.lockstep.plant_wait == WaitStrategy::Block;

    let mut plant = Plant::new(cfg);
    let act = *plant.actuator();
    let traj = Trajectory::from_config(&cfg.trajectory);
    // Records cover the first `lockstep.record_ticks` ticks; a longer run (a soak) keeps flying.
    let mut record: Vec<PlantRecord> = Vec::with_capacity(ticks.min(cfg.lockstep.record_ticks) as usize);
    common::rt::prefault(&mut record);
    let mut acc = MetricsAccumulator::new(h);
    let (mut rtt, mut wake, mut slack) = (LatencyHistogram::new(), LatencyHistogram::new(), LatencyHistogram::new());
    let mut rej = Rejections::default();
    let (mut on_time, mut misses, mut stale) = (0u64, 0u64, 0u64);
    // Before the first valid command the rotors idle, the safe state of a real ESC.
    let mut held = (act.omega_min, act.omega_min);
    let mut ending = Ending::Completed;
    let mut transport_error: Option<String> = None;
    let mut ticks_run = 0u64;

    let mut fs = Failsafe::new(&cfg.failsafe);
    let mut in_failsafe = false;
    let mut consecutive_misses = 0u64;
    let (mut fs_ticks, mut fs_entries, mut fs_exits, mut seen_dead) = (0u64, 0u64, 0u64, 0u64);
    let mut entered_at: Vec<u64> = Vec::with_capacity(64);
    let mut left_at: Vec<u64> = Vec::with_capacity(64);
    // Whether the death of the current controller has been counted (reset by a new one).
    let mut peer_dead_noted = false;
    let peer_timeout_ns = cfg.lockstep.peer_timeout_ms * 1_000_000;
    let rejected_timeout_ns = cfg.lockstep.startup_timeout_ms * 1_000_000;
    // Free pace: the last accepted command and the rejections since, to end a run in which the
    // controller answers but nothing it sends can be applied.
    let mut last_valid = now_ns();
    let mut rejected_since_valid = 0u64;

    let mut alloc_mark = common::alloc_count::allocations();
    let mut loans = 0u64;
    let t0 = now_ns() + if realtime { 2 * period_ns } else { 0 };
    let loop_start = now_ns();
    'ticks: for k in 0..ticks {
        if k == 100.min(ticks - 1) {
            alloc_mark = common::alloc_count::allocations();
        }
        if stop() {
            ending = Ending::Signal;
            break;
        }
        let t_k = t0 + k * period_ns;
        let mut woke_late = 0;
        if realtime {
            sleep_until(t_k);
            woke_late = now_ns().saturating_sub(t_k);
            wake.record(woke_late);
        }
        let t = k as f64 * h;
        let r = traj.at(t);
        let y = plant.sample();
        let sent = now_ns();
        let sample_flags = if in_failsafe { FLAG_FAILSAFE } else { 0 };
        let sample = Sample::of(Header::new(k, sample_flags, sent), &y);
        if let Err(e) = link.send(sample) {
            transport_error = Some(e.to_string());
            ending = Ending::TransportFailed;
            break;
        }
        loans += 2; // this sample and this tick's truth
        if k == 100.min(ticks - 1) {
            loans = 2;
        }

        // Wait for command k.
        gauges.tick.store(k, std::sync::atomic::Ordering::Relaxed);
        let deadline = if realtime { t_k + budget_ns } else { u64::MAX };
        let mut got: Option<(Command, u64)> = None;
        let mut last_check = sent;
        while got.is_none() {
            loop {
                let c = match link.try_receive() {
                    Ok(Some(c)) => c,
                    Ok(None) => break,
                    Err(e) => {
                        transport_error = Some(e.to_string());
                        ending = Ending::TransportFailed;
                        break 'ticks;
                    }
                };
                let v = judge(&c, k, sent, &act);
                match v {
                    Verdict::Accept => {
                        let at = now_ns();
                        got = Some((c, at));
                        gauges.accepted(at);
                        last_valid = at;
                        rejected_since_valid = 0;
                        break;
                    }
                    Verdict::PeerStop => {
                        // Told by the controller; if we were signalled too, say so.
                        ending = if stop() { Ending::Signal } else { Ending::PeerStopped };
                        break 'ticks;
                    }
                    Verdict::Stale => stale += 1,
                    _ => {
                        rej.count(v);
                        gauges.rejected(v);
                        rejected_since_valid += 1;
                    }
                }
            }
            if got.is_some() {
                break;
            }
            let now = now_ns();
            if now >= deadline {
                break;
            }
            if stop() {
                ending = Ending::Signal;
                break 'ticks;
            }
            // Free pace never times out, but a dead controller ends the run, and so does one whose
            // every answer is rejected for the start-up timeout (the watcher has said so by then).
            if !realtime && now - last_check > peer_timeout_ns {
                last_check = now;
                if link.peer_liveness() != PeerLiveness::Alive {
                    seen_dead += 1;
                    ending = Ending::PeerDead;
                    break 'ticks;
                }
            }
            if !realtime && rejected_since_valid > 0 && now - last_valid > rejected_timeout_ns {
                ending = Ending::CommandsRejected;
                break 'ticks;
            }
            if block {
                let timeout = Duration::from_nanos(deadline.saturating_sub(now).min(WAIT_SLICE_NS));
                link.wait_event(timeout);
            } else {
                std::hint::spin_loop();
            }
        }
        let mut flags = 0;
        match got {
            Some((c, at)) => {
                on_time += 1;
                rtt.record(at - sent);
                if realtime {
                    slack.record(deadline.saturating_sub(at));
                }
                held = (c.omega1, c.omega2);
                consecutive_misses = 0;
                if in_failsafe {
                    in_failsafe = false;
                    fs_exits += 1;
                    if left_at.len() < 64 {
                        left_at.push(k);
                    }
                }
            }
            None => {
                misses += 1;
                consecutive_misses += 1;
                flags |= FLAG_HELD;
                if consecutive_misses >= cfg.failsafe.after_misses && !in_failsafe {
                    in_failsafe = true;
                    fs_entries += 1;
                    fs.enter();
                    if entered_at.len() < 64 {
                        entered_at.push(k);
                    }
                }
                // A quiet controller: is its process still there (one system call by the pid of
                // its greeting, no allocation)? A controller started again on this instance
                // greets us; take it as the new peer, and keep our greeting deliverable for it.
                if link.accept_new_peer().is_some() {
                    peer_dead_noted = false;
                }
                if !peer_dead_noted && link.peer_liveness() != PeerLiveness::Alive {
                    peer_dead_noted = true;
                    seen_dead += 1;
                }
                if in_failsafe {
                    link.refresh_greeting();
                }
            }
        }
        let applied = if in_failsafe {
            fs_ticks += 1;
            flags |= FLAG_FAILSAFE;
            fs.rotors(&y, held, &cfg.plant, &act)
        } else {
            held
        };
        let w = act.wrench(applied.0, applied.1);
        let truth = *plant.state();
        if is_at_limit(&act, applied.0) || is_at_limit(&act, applied.1) {
            flags |= FLAG_SATURATED;
        }
        let m_computed = got.map_or(f64::NAN, |(c, _)| c.m);
        // Saturation as applied and measured here, never the controller's own flag.
        let row = TraceRow::of(k, t, &truth, &r, w, applied, m_computed, flags & FLAG_SATURATED != 0);
        ticks_run += 1;
        let truth_msg = Truth {
            header: Header::new(k, flags, now_ns()),
            x: truth.x,
            z: truth.z,
            theta: truth.theta,
            xdot: truth.xdot,
            zdot: truth.zdot,
            thetadot: truth.thetadot,
            f: w.f,
            m: w.m,
            omega1: applied.0,
            omega2: applied.1,
            on_time,
            deadline_misses: misses,
        };
        link.send_truth(truth_msg);
        if record.len() < record.capacity() {
            record.push(PlantRecord {
                sample,
                command: got.map_or(Command::default(), |(c, _)| c),
                truth: truth_msg,
                round_trip_ns: got.map_or(0, |(_, at)| at - sent),
                wake_lateness_ns: woke_late,
                x_d: r.x.p,
                z_d: r.z.p,
            });
        }
        if let Some(d) = acc.push(&row) {
            // A failsafe descent leaves z_d by design: only a non-finite state stops it then.
            if d == common::metrics::Divergence::NonFinite || fs_entries == 0 {
                ending = Ending::Diverged;
                break;
            }
        }
        plant.step(t, h, w);
    }
    let loop_ns = now_ns() - loop_start;
    if ending == Ending::Completed && in_failsafe && peer_dead_noted {
        // The run flew to its end, but without a controller since the current one died.
        ending = Ending::PeerDead;
    }
    let allocations_in_loop = if ticks_run > 100 { common::alloc_count::allocations() - alloc_mark } else { 0 };
    // Tell the controller the run is over.
    let _ = link.send(Sample::of(Header::new(ticks_run, FLAG_STOP, now_ns()), &Default::default()));
    let result = PlantResult {
        ending,
        ticks: ticks_run,
        on_time,
        deadline_misses: misses,
        stale_commands: stale,
        rejected: rej,
        failsafe_ticks: fs_ticks,
        failsafe_entries: fs_entries,
        failsafe_exits: fs_exits,
        in_failsafe_at_end: in_failsafe,
        controller_seen_dead: seen_dead,
        failsafe_entered_at: entered_at,
        failsafe_left_at: left_at,
        transport_error,
        metrics: acc.finish(),
        round_trip: rtt.percentiles(),
        wake_lateness: wake.percentiles(),
        slack: slack.percentiles(),
        realtime: granted,
        allocations_in_loop,
        loans_in_loop: if ticks_run > 100 { loans } else { 0 },
        peak_rss_kib: common::rt::peak_rss_kib(),
        loop_ns,
    };
    Ok(PlantRun { result, round_trip: rtt, wake_lateness: wake, slack, record, h })
}

/// Whether a rotor speed sits at one of its limits (17).
#[inline]
fn is_at_limit(act: &Actuator, w: f64) -> bool {
    act.at_limit(w)
}

/// Writes `plant.json`, `trace.csv` and `round_trip`/`wake_lateness`/`slack.hgrm` into `dir`.
pub fn write_outputs(dir: &Path, run: &PlantRun) -> std::io::Result<()> {
    common::run::write_json(&dir.join("plant.json"), &run.result)?;
    common::metrics::write_trace_csv(&dir.join("trace.csv"), &run.trace_rows())?;
    common::record::write(&dir.join("plant_record.bin"), &run.record)?;
    run.round_trip.write_hgrm(&dir.join("round_trip.hgrm"))?;
    run.wake_lateness.write_hgrm(&dir.join("wake_lateness.hgrm"))?;
    run.slack.write_hgrm(&dir.join("slack.hgrm"))
}
