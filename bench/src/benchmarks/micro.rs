//! In-process measurements: the AIBC update and the RK4 step (batches of 64 calls, as
//! `benches/core.rs`), the in-process flight's throughput, and a cyclictest-style loop.

use common::config::{Config, ControllerKind, RealtimeConfig};
use common::Trajectory;
use ctrl_proc::{AnyController, Controller};
use plant_proc::Plant;
use runtime::histogram::{LatencyHistogram, Percentiles};

use super::CallTimes;
use runtime::realtime::{now_ns, sleep_until};

/// Calls per timed batch (a clock read costs ~20 ns, too much to time one call alone).
pub const BATCH: u64 = 64;

/// One tick of a recorded flight: t, the reading, the reference, the plant's state, the wrench.
type Recorded = (f64, common::State, common::Reference, common::State, common::Wrench);

/// A real flight's inputs (the default config flown by AIBC), recorded before anything is timed.
fn recorded_flight(cfg: &Config) -> anyhow::Result<Vec<Recorded>> {
    let traj = Trajectory::from_config(&cfg.trajectory);
    let mut plant = Plant::new(cfg);
    let mut aibc = AnyController::of_kind(cfg, ControllerKind::Aibc)?;
    let n = cfg.sim.ticks() as usize;
    let mut samples = Vec::with_capacity(n);
    for k in 0..n {
        let t = k as f64 * cfg.sim.h;
        let y = plant.sample();
        let r = traj.at(t);
        let out = aibc.update(&y, &r);
        let w = plant.actuator().wrench(out.omega1, out.omega2);
        samples.push((t, y, r, *plant.state(), w));
        plant.step(t, cfg.sim.h, w);
    }
    Ok(samples)
}

/// Per-call times of the core: (AIBC update, RK4 step), over `batches` batches each.
pub fn core_calls(batches: usize) -> anyhow::Result<(Percentiles, Percentiles)> {
    let cfg = Config::default();
    let samples = recorded_flight(&cfg)?;
    let n = samples.len();
    let mut c = AnyController::of_kind(&cfg, ControllerKind::Aibc)?;
    let mut upd = LatencyHistogram::new();
    let mut i = 0;
    for _ in 0..batches {
        let t0 = now_ns();
        for _ in 0..BATCH {
            let (_, y, r, _, _) = &samples[i % n];
            std::hint::black_box(c.update(std::hint::black_box(y), r));
            i += 1;
        }
        upd.record((now_ns() - t0 + BATCH / 2) / BATCH);
    }
    let mut p = Plant::new(&cfg);
    let mut rk4 = LatencyHistogram::new();
    let mut i = 0;
    for _ in 0..batches {
        let t0 = now_ns();
        for _ in 0..BATCH {
            let (t, _, _, s, w) = &samples[i % n];
            p.set_state(*s);
            p.step(*t, cfg.sim.h, std::hint::black_box(*w));
            std::hint::black_box(p.state());
            i += 1;
        }
        rk4.record((now_ns() - t0 + BATCH / 2) / BATCH);
    }
    Ok((upd.percentiles(), rk4.percentiles()))
}

/// Per-call times of the 6-DoF quad's core beside the planar one: (AIBC-6 update, the quad's RK4
/// step), over `batches` batches each, on the inputs of a disturbed, noisy helix flown first.
pub fn quad_calls(batches: usize) -> anyhow::Result<(Percentiles, Percentiles)> {
    use ctrl_proc::quad::aibc::{Aibc6, Aibc6Config};
    use ctrl_proc::quad::QuadController;
    use vehicles::quad::{Quad, QuadDisturbance, QuadParams, QuadState};
    let p = QuadParams::default();
    let h = 1e-3;
    let (_, tr) = crate::quad::TRAJECTORIES[0];
    let noise = common::config::NoiseConfig::default();
    let mut quad = Quad::new(p, QuadDisturbance::default(), &noise, 1)?;
    let r0 = tr.at(0.0);
    quad.set(QuadState { p: r0.p.map(|a| a.p), v: r0.p.map(|a| a.d1), ..QuadState::default() }, [p.hover_speed(); 4]);
    let mut law = Aibc6::new(Aibc6Config::default())?;
    let n = 10_000;
    let mut samples = Vec::with_capacity(n);
    for k in 0..n {
        let t = k as f64 * h;
        let y = quad.sample();
        let r = tr.at(t);
        let out = law.update(&y, &r);
        samples.push((t, y, r, *quad.state(), quad.rotor_speeds(), out.omega));
        quad.step_rotors(t, h, out.omega);
    }
    let mut c = Aibc6::new(Aibc6Config::default())?;
    let mut upd = LatencyHistogram::new();
    let mut i = 0;
    for _ in 0..batches {
        let t0 = now_ns();
        for _ in 0..BATCH {
            let (_, y, r, _, _, _) = &samples[i % n];
            std::hint::black_box(c.update(std::hint::black_box(y), r));
            i += 1;
        }
        upd.record((now_ns() - t0 + BATCH / 2) / BATCH);
    }
    let mut q = Quad::new(p, QuadDisturbance::default(), &noise, 1)?;
    let mut rk4 = LatencyHistogram::new();
    let mut i = 0;
    for _ in 0..batches {
        let t0 = now_ns();
        for _ in 0..BATCH {
            let (t, _, _, s, w, cmd) = &samples[i % n];
            q.set(*s, *w);
            std::hint::black_box(q.step_rotors(*t, h, std::hint::black_box(*cmd)));
            i += 1;
        }
        rk4.record((now_ns() - t0 + BATCH / 2) / BATCH);
    }
    Ok((upd.percentiles(), rk4.percentiles()))
}

/// The in-process flight of `cfg` (AIBC): (ticks flown, wall ns).
pub fn in_process(cfg: &Config) -> anyhow::Result<(u64, u64)> {
    let t0 = now_ns();
    let f = crate::sim::fly(cfg, ControllerKind::Aibc, crate::sim::Keep::Nothing)?;
    let wall = now_ns() - t0;
    let ticks = f.metrics.diverged_at_tick.map_or(cfg.sim.ticks(), |k| k + 1);
    Ok((ticks, wall))
}

/// A cyclictest-style loop on `rt.plant_core` with `rt`'s priority: sleep to each absolute
/// deadline t_k = t0 + k·period on CLOCK_MONOTONIC and record the wake-up lateness.
///
/// Restores SCHED_OTHER afterwards if SCHED_FIFO was granted. Returns the lateness, the
/// allocations of the loop and the grants.
///
/// With `spin`, each deadline is reached as the plant's `deadline` wait reaches t_k: sleep to
/// t_k − an adaptive margin (`lockstep.margin_*_us` defaults), spin the rest.
pub fn cyclic(
    rt: &RealtimeConfig,
    ticks: u64,
    period_ns: u64,
    spin: bool,
) -> (LatencyHistogram, u64, runtime::realtime::Granted) {
    let l = common::config::LockstepConfig::default();
    let margins = spin.then_some((l.margin_min_us * 1000, l.margin_max_us * 1000));
    cyclic_on(rt, rt.plant_core, ticks, period_ns, margins)
}

/// [`cyclic`] on `core`; with `margins` (ns, least and most), each deadline is reached by a
/// sleep to t_k − an adaptive margin between them and a spin for the rest.
pub fn cyclic_on(
    rt: &RealtimeConfig,
    core: usize,
    ticks: u64,
    period_ns: u64,
    margins: Option<(u64, u64)>,
) -> (LatencyHistogram, u64, runtime::realtime::Granted) {
    let g = runtime::realtime::setup(rt, core).unwrap_or_default();
    let spin = margins.is_some();
    let (lo, hi) = margins.unwrap_or((0, 0));
    let mut margin =
        runtime::realtime::WakeMargin::with_rule(lo, hi, common::config::LockstepConfig::default().margin_rule);
    let mut wake = LatencyHistogram::new();
    let t0 = now_ns() + 2 * period_ns;
    let mark = runtime::alloc_count::allocations();
    for k in 0..ticks {
        let t_k = t0 + k * period_ns;
        let woke = if spin {
            margin.sleep_then_spin(t_k)
        } else {
            sleep_until(t_k);
            now_ns()
        };
        wake.record(woke.saturating_sub(t_k));
    }
    let allocs = runtime::alloc_count::allocations() - mark;
    if g.sched_fifo {
        let p = libc::sched_param { sched_priority: 0 };
        // SAFETY: plain syscall on this thread with a valid parameter.
        unsafe { libc::sched_setscheduler(0, libc::SCHED_OTHER, &p) };
    }
    (wake, allocs, g)
}

/// A normal-priority busy loop pinned to each core, for as long as this value lives (the load
/// of `realtime_load_*`, as `.ci/test-under-load` puts on the test suite).
pub struct BusyLoops {
    stop: std::sync::Arc<std::sync::atomic::AtomicBool>,
    threads: Vec<std::thread::JoinHandle<()>>,
}

impl BusyLoops {
    /// Starts one busy thread per core.
    pub fn start() -> Self {
        let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
        let cores = core_ids();
        let threads = cores
            .into_iter()
            .map(|core| {
                let stop = stop.clone();
                std::thread::spawn(move || {
                    pin_to(core);
                    while !stop.load(std::sync::atomic::Ordering::Relaxed) {
                        std::hint::spin_loop();
                    }
                })
            })
            .collect();
        Self { stop, threads }
    }
}

impl Drop for BusyLoops {
    fn drop(&mut self) {
        self.stop.store(true, std::sync::atomic::Ordering::Relaxed);
        for t in self.threads.drain(..) {
            let _ = t.join();
        }
    }
}

/// The machine's online cores (not this thread's mask: the bench pins itself to core 0).
fn core_ids() -> Vec<usize> {
    // SAFETY: sysconf has no preconditions.
    let n = unsafe { libc::sysconf(libc::_SC_NPROCESSORS_ONLN) };
    (0..n.clamp(1, 1024) as usize).collect()
}

/// Pins the calling thread to `core` (best effort: unpinned if refused).
fn pin_to(core: usize) {
    // SAFETY: a zeroed cpu_set_t is valid; CPU_SET writes one bit of it.
    let mut set: libc::cpu_set_t = unsafe { std::mem::zeroed() };
    // SAFETY: as above; `core` < 1024 = CPU_SETSIZE (from `core_ids`).
    unsafe { libc::CPU_SET(core, &mut set) };
    // SAFETY: valid pointer and size for this thread.
    let _ = unsafe { libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set) };
}

/// The AIBC update timed one call at a time (two clock reads around each) at four paces.
#[derive(Debug, Clone, Copy, serde::Serialize, serde::Deserialize)]
pub struct PacedCalls {
    /// Back to back, as fast as the loop goes: the baseline of the three below.
    pub back_to_back: CallTimes,
    /// One call a period, spinning on the clock between (the core never sleeps).
    pub paced_spin: CallTimes,
    /// One call a period, the deadline wait's sleep to t_k − margin and spin between.
    pub paced_sleep: CallTimes,
    /// As `paced_sleep`, and during the spin the law runs on a copy of itself (its state and the
    /// last inputs) every `lockstep.warm_us` (its default), to keep its code and data hot.
    pub paced_warm: CallTimes,
}

/// The AIBC update on a recorded flight's inputs, `ticks` calls at each pace of [`PacedCalls`],
/// one a `period_ns` for the paced ones, on this thread as it is set up (the bench: core 0).
pub fn paced_calls(ticks: u64, period_ns: u64) -> anyhow::Result<PacedCalls> {
    let cfg = Config::default();
    let inputs: Vec<_> = recorded_flight(&cfg)?.into_iter().map(|(_, y, r, _, _)| (y, r)).collect();
    let n = inputs.len();
    #[derive(Clone, Copy, PartialEq)]
    enum Pace {
        BackToBack,
        Spin,
        Sleep,
        Warm,
    }
    let l = common::config::LockstepConfig::default();
    let run = |pace: Pace| -> anyhow::Result<CallTimes> {
        let mut c = AnyController::of_kind(&cfg, ControllerKind::Aibc)?;
        let mut scratch = c.clone();
        let mut margin =
            runtime::realtime::WakeMargin::with_rule(l.margin_min_us * 1000, l.margin_max_us * 1000, l.margin_rule);
        let mut times = LatencyHistogram::new();
        let t0 = now_ns() + 2 * period_ns;
        for k in 0..ticks {
            let i = k as usize % n;
            let due = t0 + k * period_ns;
            match pace {
                Pace::BackToBack => {}
                Pace::Spin => {
                    while now_ns() < due {
                        std::hint::spin_loop();
                    }
                }
                Pace::Sleep => {
                    margin.sleep_then_spin(due);
                }
                Pace::Warm => {
                    let wake_at = due.saturating_sub(margin.ns());
                    if now_ns() < wake_at {
                        sleep_until(wake_at);
                        margin.observe(now_ns().saturating_sub(wake_at));
                    }
                    let (y, r) = &inputs[(i + n - 1) % n];
                    let mut next_warm = 0;
                    loop {
                        let now = now_ns();
                        if now >= due {
                            break;
                        }
                        if now >= next_warm {
                            scratch.clone_from(&c);
                            std::hint::black_box(scratch.update(std::hint::black_box(y), r));
                            next_warm = now + l.warm_us * 1000;
                        }
                        std::hint::spin_loop();
                    }
                }
            }
            let (y, r) = &inputs[i];
            let s = now_ns();
            std::hint::black_box(c.update(std::hint::black_box(y), r));
            times.record(now_ns() - s);
        }
        Ok(times.percentiles().into())
    };
    Ok(PacedCalls {
        back_to_back: run(Pace::BackToBack)?,
        paced_spin: run(Pace::Spin)?,
        paced_sleep: run(Pace::Sleep)?,
        paced_warm: run(Pace::Warm)?,
    })
}
