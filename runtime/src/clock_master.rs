//! The one clock-master loop: the plant's side of every tick, for every vehicle and link.
//!
//! For tick k: (real-time pace) sleep until t_k on an absolute CLOCK_MONOTONIC
//! deadline; take the vehicle's sample and publish it; wait for `Command{k}` (free
//! pace: for as long as it takes; real-time pace: until t_k + budget); judge it
//! ([`common::judge`]); hand the vehicle the command (or the held one, counted as a
//! miss) and let it act over [t, t+h); publish the truth; record the tick in one
//! preallocated [`TickRecord`]. Files are written after the loop.
//!
//! Deadlines, judging, accounting and histograms belong to this loop; start
//! (arming), stop (motor stop) and what a failsafe does belong to the [`Vehicle`]:
//! the simulated plant (`plant-proc`), the ESC line (`esc-bridge`). The link is any
//! [`PlantEnd`]: iceoryx2 between processes, the in-process link of `quadstep sim`,
//! sockets in the benchmarks, so "two processes == in-process" holds by construction.

use std::time::Duration;

use crate::faults::{Effects, Faults};
use crate::histogram::LatencyHistogram;
use crate::link::{Link, PlantEnd};
use crate::outcome::{Ending, PlantResult, Rejections};
use crate::realtime::{now_ns, sleep_until, thread_cpu_ns, Granted, WakeMargin};
use crate::record::TickRecord;
use crate::spool::{Records, Spool, Spooled};
use crate::watch::LoopGauges;
use common::config::{Config, Pace, WaitStrategy};
use common::judge::{judge, Limits, Verdict};
use common::metrics::{Divergence, MetricsAccumulator, TraceRow};
use common::vehicle::Kind;
use common::wire::{
    or_last, Command, Header, Sample, Slots, Truth, FLAG_FAILSAFE, FLAG_FAULT, FLAG_HELD, FLAG_SATURATED, FLAG_SKIPPED,
    FLAG_STOP, MAX_ROTORS, REFERENCE_ROWS,
};
use common::{State, Wrench};

/// Longest single wait on the command event before the loop looks at signals and liveness again.
const WAIT_SLICE_NS: u64 = 10_000_000;
/// The kernel rounds a socket's receive timeout (iceoryx2's event wait) up to whole jiffies, up
/// to 10 ms at HZ = 100: an event wait that ends by its timeout can overshoot a sub-millisecond
/// deadline by that much, so a silent controller would make the plant itself fall behind (seen: 4
/// to 12 ms per missed tick while a controller was stopped). Closer to the deadline than this,
/// the loop sleeps on CLOCK_MONOTONIC instead, in slices of [`POLL_SLICE_NS`].
const EVENT_WAIT_GUARD_NS: u64 = 12_000_000;
/// Real-time pace: one precise sleep between looks for the command near its deadline.
const POLL_SLICE_NS: u64 = 20_000;
/// Failsafe entries and exits whose ticks are kept (the counts go on).
const EPISODES: usize = 64;

/// The loop's settings, resolved once from the config.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Params {
    /// Ticks to run (the vehicle may have fewer).
    pub ticks: u64,
    /// Tick period h (s).
    pub h: f64,
    /// Real-time pace (false: free pace, no sleeping, no deadline).
    pub realtime: bool,
    /// How the loop waits: until t_k and for the command.
    pub wait: WaitStrategy,
    /// Command budget after t_k (ns), real-time pace.
    pub budget_ns: u64,
    /// Consecutive misses before the vehicle's failsafe.
    pub after_misses: u64,
    /// Free pace: how often a silent controller's liveness is asked (ns).
    pub peer_timeout_ns: u64,
    /// Free pace: how long every answer may be rejected before the run ends (ns).
    pub rejected_timeout_ns: u64,
    /// Ticks recorded (a longer run keeps flying).
    pub record_ticks: u64,
    /// `deadline` wait: the margin's bounds (ns).
    pub margin_ns: (u64, u64),
    /// How the margin follows the wake-up lateness.
    pub margin_rule: common::config::MarginRule,
    /// `deadline` wait: spin this long after publication before sleeping on the event (ns).
    pub spin_ns: u64,
    /// Real-time pace: the most ticks the plant may run behind wall time before it skips.
    pub max_lag_ticks: u64,
    /// Real-time pace: a sample published later than this after t_k is a plant overrun (ns).
    pub publish_slack_ns: u64,
    /// Real-time pace: the wall-clock tick period (ns), h / `lockstep.speed`.
    pub wall_period_ns: u64,
}

impl Params {
    /// The settings of `cfg`.
    pub fn from_config(cfg: &Config) -> Self {
        let l = &cfg.lockstep;
        // The tick and its budget are the flight's, run `speed` times faster on the wall clock;
        // the wake-up margins and the publication slack are the machine's, and the time-outs
        // below only matter at free pace, where there is no speed.
        Self {
            ticks: cfg.sim.ticks(),
            h: cfg.sim.h,
            realtime: l.pace == Pace::Realtime,
            wait: l.plant_wait,
            budget_ns: l.wall_ns(l.budget_us * 1000),
            after_misses: cfg.failsafe.after_misses,
            peer_timeout_ns: l.peer_timeout_ms * 1_000_000,
            rejected_timeout_ns: l.startup_timeout_ms * 1_000_000,
            record_ticks: l.record_ticks,
            margin_ns: (l.margin_min_us * 1000, l.margin_max_us * 1000),
            margin_rule: l.margin_rule,
            spin_ns: l.spin_us * 1000,
            max_lag_ticks: l.max_lag_ticks,
            publish_slack_ns: l.publish_slack_us * 1000,
            wall_period_ns: l.period_ns(cfg.sim.h),
        }
    }

    /// The wall-clock tick period (ns): h at `lockstep.speed`.
    pub fn period_ns(&self) -> u64 {
        self.wall_period_ns
    }
}

/// What a vehicle's failsafe does.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FailsafeKind {
    /// Fly the vehicle's own fallback and give control back when valid commands return
    /// (the simulated plant: descend, a controller may take over).
    Recover,
    /// Disarm and stay disarmed (real ESCs).
    Latch,
}

/// A vehicle's policy towards the loop.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Policy {
    /// What the failsafe does.
    pub failsafe: FailsafeKind,
    /// A dead controller ends the run (after the failsafe has acted on that tick).
    pub dead_peer_ends_run: bool,
    /// A diverged flight ends the run (the metrics say so).
    pub stop_on_divergence: bool,
    /// Real-time pace: past `max_lag_ticks` behind wall time, integrate the lost ticks with the
    /// held command instead of publishing them late (a simulation can; real ESCs cannot).
    pub skip_when_behind: bool,
}

/// Why a failsafe starts.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Cause {
    /// `failsafe.after_misses` consecutive misses.
    Misses,
    /// The controller's process died (vehicles whose dead peer ends the run).
    PeerDead,
}

/// The reference rows of one instant (x, y, z, ψ; PROTOCOL.md §3), as a Sample carries them.
pub type Rows = [[f64; 5]; REFERENCE_ROWS];

/// What the loop hands the vehicle for one tick.
#[derive(Debug, Clone, Copy)]
pub struct Actuation<'a> {
    /// The sample published this tick, in the wire's slots.
    pub y: &'a Slots,
    /// The last valid command's rotor speeds (this tick's if it came in time); `None` before the first.
    pub held: Option<[f64; MAX_ROTORS]>,
    /// Whether the failsafe is on.
    pub failsafe: bool,
    /// What a scenario's faults do to the vehicle this tick (rotor thrust, gust).
    pub effects: Effects,
}

impl Actuation<'_> {
    /// The planar vehicle's reading.
    #[inline]
    pub fn planar_y(&self) -> State {
        State::from_slots(self.y)
    }

    /// The planar vehicle's two held rotor speeds.
    #[inline]
    pub fn planar_held(&self) -> Option<[f64; 2]> {
        self.held.map(|w| [w[0], w[1]])
    }
}

/// What a vehicle did over one tick.
#[derive(Debug, Clone, Copy)]
pub struct Applied<F> {
    /// Rotor speeds applied over [t, t+h) (rad/s), motor order.
    pub omega: [f64; MAX_ROTORS],
    /// The force they give (N).
    pub f: f64,
    /// The torques they give about body x, y, z (N·m); planar: M in y.
    pub torque: [f64; 3],
    /// The true state at t, before acting, in the wire's slots (None: the vehicle cannot know it).
    pub truth: Option<Slots>,
    /// What the vehicle adds to the tick's record.
    pub frame: F,
}

impl<F> Applied<F> {
    /// What the planar vehicle did: its two rotors, the wrench (2) they give, its true state.
    #[inline]
    pub fn planar(omega: [f64; 2], w: Wrench, truth: Option<State>, frame: F) -> Self {
        let mut o = [0.0; MAX_ROTORS];
        o[..2].copy_from_slice(&omega);
        Self { omega: o, f: w.f, torque: [0.0, w.m, 0.0], truth: truth.map(|s| s.to_slots()), frame }
    }
}

/// Whatever the clock master drives: the simulated plant, the ESC line, a recorded run.
pub trait Vehicle {
    /// Which vehicle it is: what its state slots mean, and so its trace and metrics (no default:
    /// a vehicle that forgot would be judged as another). Asked once, before the first tick.
    fn kind(&self) -> Kind;
    /// What the vehicle adds to each tick's record.
    type Frame: Copy + Default + Send + 'static;
    /// Why it failed.
    type Error: std::error::Error + 'static;
    /// Its policy.
    fn policy(&self) -> Policy;
    /// Ticks it has (a replay runs out); `None`: as many as configured.
    fn ticks(&self) -> Option<u64> {
        None
    }
    /// Start (arming); false when `stop` said so before it was done. By default there is nothing
    /// to arm (a simulated vehicle, a recording).
    fn start(&mut self, _realtime: bool, _period_ns: u64, _stop: &dyn Fn() -> bool) -> Result<bool, Self::Error> {
        Ok(true)
    }
    /// The measurement of tick k at t, in the wire's slots.
    fn sample(&mut self, k: u64, t: f64) -> Slots;
    /// The true state now, if the vehicle knows it (a scenario's `sensor_noise` fault needs it).
    fn truth_now(&self) -> Option<Slots> {
        None
    }
    /// The reference the harness flies at tick k, t = k·h (the rows the Sample carries).
    fn reference(&self, k: u64, t: f64) -> Rows;
    /// What a command's rotor speeds are judged against.
    fn limits(&self) -> Limits;
    /// The failsafe starts at tick k.
    fn failsafe(&mut self, k: u64, cause: Cause);
    /// Acts over [t, t+h) on what the loop hands it (actuators, ESC frame, RK4 step).
    fn actuate(&mut self, k: u64, t: f64, h: f64, a: &Actuation) -> Result<Applied<Self::Frame>, Self::Error>;
    /// Stop (motor stop) after `ticks_run` ticks, the run ending `ending`. By default there is
    /// nothing to stop (a simulated vehicle, a recording).
    fn finish(
        &mut self,
        _ticks_run: u64,
        _ending: Ending,
        _realtime: bool,
        _period_ns: u64,
    ) -> Result<(), Self::Error> {
        Ok(())
    }
    /// The ground's account after the flight, for a vehicle with a ground (none by default).
    fn ground(&self) -> Option<crate::outcome::Ground> {
        None
    }
}

/// Outputs of one clock-master run: the result, histograms and the tick records (written by the caller).
pub struct MasterRun<F = ()> {
    /// Counts, metrics, latencies.
    pub result: PlantResult,
    /// Round-trip histogram.
    pub round_trip: LatencyHistogram,
    /// Wake-up lateness histogram.
    pub wake_lateness: LatencyHistogram,
    /// Slack histogram.
    pub slack: LatencyHistogram,
    /// One record per tick (up to `lockstep.record_ticks`); empty when they were spooled.
    pub record: Vec<TickRecord<F>>,
    /// The file the records were spooled to while the loop ran, or why it could not be finished
    /// (None: they are in `record`).
    pub spooled: Option<Result<Spooled, crate::spool::SpoolFailed>>,
    /// Tick period (s).
    pub h: f64,
    /// Which vehicle flew.
    pub kind: Kind,
    /// The vehicle's error that ended the run, if one did.
    pub vehicle_error: Option<String>,
}

impl<F> MasterRun<F> {
    /// The trace rows (`trace.csv`), derived from the records.
    pub fn trace_rows(&self) -> Vec<TraceRow> {
        self.record.iter().map(|r| r.row(self.kind, self.h)).collect()
    }
}

/// The loop's counters.
#[derive(Default)]
struct Counts {
    on_time: u64,
    misses: u64,
    stale: u64,
    rej: Rejections,
    fs_ticks: u64,
    fs_entries: u64,
    fs_exits: u64,
    seen_dead: u64,
    entered_at: Vec<u64>,
    left_at: Vec<u64>,
    loans: u64,
    overruns: u64,
    skipped: u64,
}

/// The clock of a link: the wall clock, or 0 for an untimed (in-process) link.
#[inline]
fn stamp<L: Link>() -> u64 {
    if L::TIMED {
        now_ns()
    } else {
        0
    }
}

/// One run's loop state.
struct Master<'a, L, V: Vehicle> {
    p: Params,
    link: &'a mut L,
    v: &'a mut V,
    policy: Policy,
    limits: Limits,
    gauges: &'a LoopGauges,
    c: Counts,
    acc: MetricsAccumulator,
    /// The vehicle's kind, asked once.
    kind: Kind,
    rtt: LatencyHistogram,
    wake: LatencyHistogram,
    slack: LatencyHistogram,
    publish_late: LatencyHistogram,
    margin: WakeMargin,
    record: Records<TickRecord<V::Frame>>,
    held: Option<[f64; MAX_ROTORS]>,
    in_failsafe: bool,
    consecutive: u64,
    /// How the current controller went, once counted (its death, or its leaving: its ports
    /// closed while its process lives); reset by a new one.
    peer_gone: Option<Ending>,
    /// Free pace: the last accepted command and the rejections since.
    last_valid: u64,
    rejected_since_valid: u64,
    transport_error: Option<String>,
    vehicle_error: Option<String>,
    /// The scenario's faults (none in a plain flight).
    faults: Faults,
    /// The last reading of each state slot (what a dropped-out one is taken as).
    last_reading: Slots,
}

fn stop_asked() -> bool {
    crate::signals::received().is_some()
}

/// Runs the clock master for `p.ticks` ticks of `vehicle` over `link`, its records kept in
/// memory; fails only if the vehicle cannot start.
pub fn run<L: PlantEnd, V: Vehicle>(
    link: &mut L,
    vehicle: &mut V,
    p: Params,
    cfg: &Config,
    gauges: &LoopGauges,
    granted: Granted,
) -> Result<MasterRun<V::Frame>, V::Error> {
    run_recording(link, vehicle, p, cfg, gauges, granted, None)
}

/// [`run`], its records streamed into `spool` as the loop runs when one is given (a process's
/// flight: its memory does not grow with the flight, and a killed plant leaves its records).
pub fn run_recording<L: PlantEnd, V: Vehicle>(
    link: &mut L,
    vehicle: &mut V,
    p: Params,
    cfg: &Config,
    gauges: &LoopGauges,
    granted: Granted,
    spool: Option<Spool<TickRecord<V::Frame>>>,
) -> Result<MasterRun<V::Frame>, V::Error> {
    let ticks = vehicle.ticks().map_or(p.ticks, |n| n.min(p.ticks));
    let record = Records::new(spool, ticks.min(p.record_ticks) as usize);
    let c = Counts {
        entered_at: Vec::with_capacity(EPISODES),
        left_at: Vec::with_capacity(EPISODES),
        ..Default::default()
    };
    let limits = vehicle.limits();
    let kind = vehicle.kind();
    let mut m = Master {
        p,
        policy: vehicle.policy(),
        link,
        v: vehicle,
        limits,
        gauges,
        c,
        kind,
        acc: match kind {
            Kind::Planar => MetricsAccumulator::new(p.h),
            Kind::Quad => MetricsAccumulator::with_y(p.h),
        },
        rtt: LatencyHistogram::new(),
        wake: LatencyHistogram::new(),
        slack: LatencyHistogram::new(),
        publish_late: LatencyHistogram::new(),
        margin: WakeMargin::with_rule(p.margin_ns.0, p.margin_ns.1, p.margin_rule),
        record,
        held: None,
        in_failsafe: false,
        consecutive: 0,
        peer_gone: None,
        last_valid: stamp::<L>(),
        rejected_since_valid: 0,
        transport_error: None,
        vehicle_error: None,
        faults: Faults::for_vehicle(&cfg.faults, p.h, p.realtime, kind),
        last_reading: Slots::default(),
    };
    let started = m.v.start(p.realtime, p.period_ns(), &stop_asked)?;
    // The free-pace rejection timer starts with the ticks, not before the arming.
    m.last_valid = stamp::<L>();
    let (loop_start, cpu_start) = (now_ns(), thread_cpu_ns());
    let (ending, ticks_run, allocations) = if started { m.ticks(ticks) } else { (Ending::Signal, 0, [0, 0]) };
    let loop_ns = now_ns() - loop_start;
    let cpu_share = (thread_cpu_ns() - cpu_start) as f64 / loop_ns.max(1) as f64;
    Ok(m.finish(ending, ticks_run, allocations, (loop_ns, cpu_share), granted))
}

impl<L: PlantEnd, V: Vehicle> Master<'_, L, V> {
    /// The ticks: returns how the run ended, the ticks run, and the allocations and the loop
    /// thread's page faults after tick 100.
    fn ticks(&mut self, ticks: u64) -> (Ending, u64, [u64; 2]) {
        let period_ns = self.p.period_ns();
        let mark_at = 100.min(ticks.saturating_sub(1));
        let mut alloc_mark = L::allocations();
        let mut fault_mark = crate::realtime::thread_page_faults();
        let t0 = now_ns() + if self.p.realtime { 2 * period_ns } else { 0 };
        let mut ending = Ending::Completed;
        let mut ticks_run = 0;
        let mut k = 0;
        while k < ticks {
            if k == mark_at {
                alloc_mark = L::allocations();
                fault_mark = crate::realtime::thread_page_faults();
                self.c.loans = 0;
            }
            if stop_asked() {
                ending = Ending::Signal;
                break;
            }
            let t_k = t0 + k * period_ns;
            let behind = self.ticks_behind(t_k, period_ns).min(ticks - k);
            if behind > 0 {
                // Simulated time keeps to wall time: the lost ticks, integrated with the held command.
                for j in k..k + behind {
                    if let Err(e) = self.skip(j) {
                        ending = e;
                        break;
                    }
                    ticks_run += 1;
                }
                k += behind;
                if ending != Ending::Completed {
                    break;
                }
                continue;
            }
            match self.tick(k, t_k) {
                Ok(()) => ticks_run += 1,
                Err((e, ran)) => {
                    ticks_run += ran as u64;
                    ending = e;
                    break;
                }
            }
            k += 1;
        }
        let counted = |now: u64, mark: u64| if ticks_run > 100 { now.saturating_sub(mark) } else { 0 };
        let allocations = counted(L::allocations(), alloc_mark);
        (ending, ticks_run, [allocations, counted(crate::realtime::thread_page_faults(), fault_mark)])
    }

    /// Tick k, due at `t_k`. `Err((ending, ran))` ends the run; `ran` says whether the tick counts.
    #[inline]
    fn tick(&mut self, k: u64, t_k: u64) -> Result<(), (Ending, bool)> {
        // This tick's sample loan, taken before the wait: off the path from its time stamp to the
        // controller. Here at the top, so that a tick that sends has its loan's allocation in the
        // same tick, whatever ends the run after it (a dead controller ends it inside the wait). A
        // dropped sample (a fault) keeps its loan for the next tick's send: over a run the counts
        // still match, off by one only if the drop is the tick before the count starts or the last.
        self.link.prepare();
        let mut woke_late = 0;
        if self.p.realtime {
            let woke = if self.p.wait == WaitStrategy::Deadline {
                self.margin.sleep_then_spin(t_k)
            } else {
                sleep_until(t_k);
                now_ns()
            };
            woke_late = woke.saturating_sub(t_k);
            self.wake.record(woke_late);
        }
        let faults = !self.faults.is_empty();
        let t = k as f64 * self.p.h;
        // The reference the harness flies travels in the sample (PROTOCOL.md §3): no controller
        // re-implements the pre-filter; the metrics use the very same numbers.
        let r = self.v.reference(k, t);
        let xz_d = (r[0][0], r[2][0]);
        let (y, faulty) = self.read(k, t);
        let sent = stamp::<L>();
        let flags = if self.in_failsafe { FLAG_FAILSAFE } else { 0 };
        let sample = Sample { header: Header::new(k, flags, sent), state: y, reference: r };
        self.gauges.tick.store(k, std::sync::atomic::Ordering::Relaxed);
        let mut deadline = u64::MAX;
        let got = if faulty && self.faults.drop_sample(k) {
            // Not published: no command can answer it; the tick is a miss.
            None
        } else {
            if let Err(e) = self.link.send(sample) {
                self.transport_error = Some(crate::outcome::error_chain(&e));
                return Err((Ending::TransportFailed, false));
            }
            self.c.loans += L::ALLOCS_PER_SEND;
            // The controller's deadline runs from the sample's publication: a late sample is the
            // plant's overrun, never the controller's miss.
            if self.p.realtime {
                deadline = self.published(t_k, sent) + self.p.budget_ns;
            }
            let got = self.wait_command(k, sent, deadline).map_err(|e| (e, false))?;
            if faults {
                self.link_faults(k, got)
            } else {
                got
            }
        };
        let mut flags = if faulty { FLAG_FAULT } else { 0 };
        let peer_gone = match got {
            Some((c, at)) => {
                self.fresh(k, &c, sent, at, deadline);
                None
            }
            None => {
                flags |= FLAG_HELD;
                self.missed(k)
            }
        };
        // The vehicle's own failsafe flies on the reading too: a dropped-out component (NaN) is
        // its last reading, as for the controller.
        let y = if faults { or_last(y, &mut self.last_reading) } else { y };
        let applied = self.apply(k, t, &y, &mut flags).map_err(|e| (e, false))?;
        let cmd = got.map(|(c, _)| c);
        let rtt = got.map_or(0, |(_, at)| at - sent);
        let diverged = self.publish(k, flags, sample, cmd, rtt, woke_late, xz_d, &applied);
        if diverged {
            return Err((Ending::Diverged, true));
        }
        if let Some(gone) = peer_gone.filter(|_| self.policy.dead_peer_ends_run) {
            return Err((gone, true));
        }
        Ok(())
    }

    /// Waits for command k until `deadline`: the accepted command and when it came, `None` at
    /// the deadline, `Err` when the run must end.
    #[inline]
    fn wait_command(&mut self, k: u64, sent: u64, deadline: u64) -> Result<Option<(Command, u64)>, Ending> {
        // A command already there costs no clock read (the in-process link answers inside `send`).
        if let Some(got) = self.drain(k, sent)? {
            return Ok(Some(got));
        }
        let mut last_check = now_ns();
        let spin_until = match self.p.wait {
            WaitStrategy::Spin => u64::MAX,
            WaitStrategy::Block => 0,
            WaitStrategy::Deadline => last_check + self.p.spin_ns,
        };
        loop {
            let now = now_ns();
            if now >= deadline {
                return Ok(None);
            }
            if stop_asked() {
                return Err(Ending::Signal);
            }
            if !self.p.realtime {
                // Free pace never times out, but a dead controller ends the run, and so does one
                // whose every answer is rejected for the start-up timeout (the watcher said so).
                if now - last_check > self.p.peer_timeout_ns {
                    last_check = now;
                    if let Some(gone) = Ending::of_gone_peer(self.link.peer_liveness()) {
                        // What it sent before it went is still there to take (a STOP, a last
                        // answer): taken first, so a controller that stops and closes its ports
                        // at once ends the run as stopped.
                        if let Some(got) = self.drain(k, sent)? {
                            return Ok(Some(got));
                        }
                        self.c.seen_dead += 1;
                        return Err(gone);
                    }
                }
                if self.rejected_since_valid > 0 && now.saturating_sub(self.last_valid) > self.p.rejected_timeout_ns {
                    return Err(Ending::CommandsRejected);
                }
            }
            if now >= spin_until {
                let left = deadline.saturating_sub(now);
                if left > EVENT_WAIT_GUARD_NS {
                    self.link.wait(Duration::from_nanos((left - EVENT_WAIT_GUARD_NS).min(WAIT_SLICE_NS)));
                } else {
                    sleep_until((now + POLL_SLICE_NS).min(deadline));
                }
            } else {
                std::hint::spin_loop();
            }
            if let Some(got) = self.drain(k, sent)? {
                return Ok(Some(got));
            }
        }
    }

    /// Judges every pending command; the first valid answer to tick k and when it came.
    #[inline]
    fn drain(&mut self, k: u64, sent: u64) -> Result<Option<(Command, u64)>, Ending> {
        loop {
            let c = match self.link.try_receive() {
                Ok(Some(c)) => c,
                Ok(None) => return Ok(None),
                Err(e) => {
                    self.transport_error = Some(crate::outcome::error_chain(&e));
                    return Err(Ending::TransportFailed);
                }
            };
            let v = judge(&c, k, sent, &self.limits);
            match v {
                Verdict::Accept => {
                    let at = stamp::<L>();
                    self.gauges.accepted(at);
                    self.last_valid = at;
                    self.rejected_since_valid = 0;
                    return Ok(Some((c, at)));
                }
                // Told by the controller; if we were signalled too, say so.
                Verdict::PeerStop => return Err(if stop_asked() { Ending::Signal } else { Ending::PeerStopped }),
                Verdict::Stale => self.c.stale += 1,
                _ => {
                    self.c.rej.count(v);
                    self.gauges.rejected(v);
                    self.rejected_since_valid += 1;
                }
            }
        }
    }

    /// When tick k's sample was published (the wall clock also for an untimed link), its
    /// lateness after t_k recorded, and a plant overrun counted past `publish_slack_ns`.
    #[inline]
    fn published(&mut self, t_k: u64, sent: u64) -> u64 {
        let at = if L::TIMED { sent } else { now_ns() };
        let late = at.saturating_sub(t_k);
        self.publish_late.record(late);
        if late > self.p.publish_slack_ns {
            self.c.overruns += 1;
        }
        at
    }

    /// Real-time pace: how many ticks to skip at t_k (0 unless the plant is more than
    /// `max_lag_ticks` behind wall time and its vehicle may skip).
    #[inline]
    fn ticks_behind(&self, t_k: u64, period_ns: u64) -> u64 {
        if !self.p.realtime || !self.policy.skip_when_behind {
            return 0;
        }
        let behind = now_ns().saturating_sub(t_k) / period_ns.max(1);
        if behind > self.p.max_lag_ticks {
            behind
        } else {
            0
        }
    }

    /// Skips tick j: no sample, the held command (or the failsafe, after `after_misses` ticks
    /// without a fresh command) integrated over it, the truth published and recorded as held and
    /// skipped, counted as a miss that is the plant's (an overrun).
    fn skip(&mut self, j: u64) -> Result<(), Ending> {
        let t = j as f64 * self.p.h;
        // No sample goes out, but the faults' clocks go on: the delay ring is fed, a command
        // due now arrives, and the failsafe flies on the faulty reading as it would have.
        let (y, faulty) = self.read(j, t);
        if !self.faults.is_empty() {
            self.link_faults(j, None);
        }
        let y = or_last(y, &mut self.last_reading);
        self.c.misses += 1;
        self.c.skipped += 1;
        self.c.overruns += 1;
        // Blame is the plant's, but safety counts every tick without a fresh command: a held
        // torque flown through a long stall would flip the vehicle before any failsafe.
        self.consecutive += 1;
        if self.consecutive >= self.p.after_misses && !self.in_failsafe {
            self.enter_failsafe(j, Cause::Misses);
        }
        let mut flags = FLAG_HELD | FLAG_SKIPPED | if faulty { FLAG_FAULT } else { 0 };
        let applied = self.apply(j, t, &y, &mut flags)?;
        let r = self.v.reference(j, t);
        let sample = Sample { header: Header::new(j, flags, 0), state: y, reference: r };
        if self.publish(j, flags, sample, None, 0, 0, (r[0][0], r[2][0]), &applied) {
            return Err(Ending::Diverged);
        }
        Ok(())
    }

    /// Tick k's reading at time t with its sensor faults (a delay keeps feeding its ring outside
    /// its window), and whether a fault is active at k. The one reading of [`Self::tick`] and
    /// [`Self::skip`].
    #[inline]
    fn read(&mut self, k: u64, t: f64) -> (Slots, bool) {
        let faults = !self.faults.is_empty();
        let faulty = faults && self.faults.begin(k, self.link.peer_pid());
        let mut y = self.v.sample(k, t);
        if faults {
            // On the slots themselves: a delayed sample is the whole reading of its tick (the
            // quad's too); a sensor fault acts on the slots its field names on this vehicle.
            let truth = if self.faults.needs_truth() { self.v.truth_now() } else { None };
            self.faults.measure(k, t, truth.as_ref(), &mut y);
        }
        (y, faulty)
    }

    /// Tick k's actuation over [t, t+h) on reading `y`: the held command or the failsafe, with the
    /// tick's effects; adds `FLAG_FAILSAFE` (counting the tick) and `FLAG_SATURATED` to `flags`.
    /// The one actuation of [`Self::tick`] and [`Self::skip`].
    #[inline]
    fn apply(&mut self, k: u64, t: f64, y: &Slots, flags: &mut u32) -> Result<Applied<V::Frame>, Ending> {
        if self.in_failsafe {
            self.c.fs_ticks += 1;
            *flags |= FLAG_FAILSAFE;
        }
        let a = Actuation { y, held: self.held, failsafe: self.in_failsafe, effects: self.faults.effects(k) };
        let applied = self.v.actuate(k, t, self.p.h, &a).map_err(|e| {
            self.vehicle_error = Some(crate::outcome::error_chain(&e));
            Ending::VehicleFailed
        })?;
        if applied.omega[..self.limits.rotors].iter().any(|&w| self.limits.at_limit(w)) {
            *flags |= FLAG_SATURATED;
        }
        Ok(applied)
    }

    /// The link faults of tick k on the accepted command `got`; a command a `delay_commands`
    /// fault held back (judged valid at its own tick) arriving now is applied from this tick on.
    #[inline]
    fn link_faults(&mut self, k: u64, got: Option<(Command, u64)>) -> Option<(Command, u64)> {
        let (got, late) = self.faults.command(k, got);
        if let Some(c) = late {
            self.held = Some(c.omega);
        }
        got
    }

    /// Command k came in time.
    #[inline]
    fn fresh(&mut self, k: u64, c: &Command, sent: u64, at: u64, deadline: u64) {
        self.c.on_time += 1;
        if L::TIMED {
            self.rtt.record(at - sent);
            if self.p.realtime {
                self.slack.record(deadline.saturating_sub(at));
            }
        }
        self.held = Some(c.omega);
        self.consecutive = 0;
        if self.in_failsafe && self.policy.failsafe == FailsafeKind::Recover {
            self.in_failsafe = false;
            self.c.fs_exits += 1;
            if self.c.left_at.len() < EPISODES {
                self.c.left_at.push(k);
            }
        }
    }

    /// Command k missed its deadline; how the controller went when it is found gone (dead, or
    /// left: its ports closed), or how the run ends instead when a vehicle whose dead peer ends the
    /// run finds its STOP still waiting.
    #[inline]
    fn missed(&mut self, k: u64) -> Option<Ending> {
        self.c.misses += 1;
        self.consecutive += 1;
        if self.consecutive >= self.p.after_misses && !self.in_failsafe {
            self.enter_failsafe(k, Cause::Misses);
        }
        // A quiet controller: is its process still there (one system call by the pid of its
        // greeting), and its ports (a few atomic operations on their shared counts; no
        // allocation)? A controller started
        // again on this instance greets us; take it as the new peer, and keep our greeting
        // deliverable for it.
        if self.link.accept_new_peer() {
            self.peer_gone = None;
        }
        let gone = Ending::of_gone_peer(self.link.peer_liveness());
        if gone.is_some() && self.policy.dead_peer_ends_run {
            // A STOP it sent before it went (still there to take) ends the run as a stop, before
            // anything counts it gone. Read as for tick k+1, whose sample never went out: a late
            // answer to k is stale, one labelled k+1 came before its sample.
            if let Err(e @ (Ending::PeerStopped | Ending::Signal | Ending::TransportFailed)) =
                self.drain(k + 1, u64::MAX)
            {
                return Some(e);
            }
        }
        if gone.is_some() && self.peer_gone.is_none() {
            self.peer_gone = gone;
            self.c.seen_dead += 1;
        }
        if gone.is_some() && self.policy.dead_peer_ends_run && !self.in_failsafe {
            self.enter_failsafe(k, Cause::PeerDead);
        }
        if self.in_failsafe {
            self.link.refresh_greeting();
        }
        gone
    }

    fn enter_failsafe(&mut self, k: u64, cause: Cause) {
        self.in_failsafe = true;
        self.c.fs_entries += 1;
        self.v.failsafe(k, cause);
        if self.c.entered_at.len() < EPISODES {
            self.c.entered_at.push(k);
        }
    }

    /// Publishes tick k's truth, records it and adds it to the metrics; true when it diverged.
    #[allow(clippy::too_many_arguments)]
    #[inline]
    fn publish(
        &mut self,
        k: u64,
        flags: u32,
        sample: Sample,
        cmd: Option<Command>,
        round_trip_ns: u64,
        wake_lateness_ns: u64,
        (x_d, z_d): (f64, f64),
        a: &Applied<V::Frame>,
    ) -> bool {
        // A vehicle that cannot know its state (the ESC line) records no position or attitude.
        let s = a.truth.unwrap_or(State { x: f64::NAN, z: f64::NAN, theta: f64::NAN, ..State::default() }.to_slots());
        let truth = Truth {
            header: Header::new(k, flags, stamp::<L>()),
            state: s,
            f: a.f,
            torque: a.torque,
            omega: a.omega,
            on_time: self.c.on_time,
            deadline_misses: self.c.misses,
        };
        if a.truth.is_some() && self.link.send_truth(truth) {
            self.c.loans += L::ALLOCS_PER_SEND;
        }
        let rec = TickRecord {
            sample,
            command: cmd.unwrap_or_default(),
            truth,
            round_trip_ns,
            wake_lateness_ns,
            x_d,
            z_d,
            vehicle: a.frame,
        };
        // Free pace has no deadline: a spool waits for its writer rather than lose a record.
        self.record.push(rec, !self.p.realtime);
        if a.truth.is_none() {
            return false;
        }
        // The metrics take the very row trace.csv is written from (saturation as applied and
        // measured here, never the controller's own flag).
        let row = rec.row(self.kind, self.p.h);
        match self.acc.push(&row) {
            // A failsafe descent leaves z_d by design: only a non-finite state stops it then.
            Some(d) => self.policy.stop_on_divergence && (d == Divergence::NonFinite || self.c.fs_entries == 0),
            None => false,
        }
    }

    /// Stops the vehicle, tells the controller the run is over, and sums up.
    fn finish(
        mut self,
        mut ending: Ending,
        ticks_run: u64,
        [allocations, page_faults]: [u64; 2],
        (loop_ns, cpu_share): (u64, f64),
        granted: Granted,
    ) -> MasterRun<V::Frame> {
        if let (Ending::Completed, true, Some(gone)) = (ending, self.in_failsafe, self.peer_gone) {
            // The run flew to its end, but without a controller since the current one went.
            ending = gone;
        }
        // A controller a stall stopped is let go before anything else.
        let pid = self.link.peer_pid();
        self.faults.release(pid);
        if let Err(e) = self.v.finish(ticks_run, ending, self.p.realtime, self.p.period_ns()) {
            self.vehicle_error.get_or_insert(crate::outcome::error_chain(&e));
            ending = Ending::VehicleFailed;
        }
        let _ = self.link.send(Sample::of(Header::new(ticks_run, FLAG_STOP, now_ns()), &Default::default()));
        // The memory as the loop left it, before the spool's writer is stopped.
        let memory = crate::realtime::memory();
        let (record, spooled, dropped) = self.record.finish();
        let c = self.c;
        let result = PlantResult {
            ending,
            ticks: ticks_run,
            on_time: c.on_time,
            deadline_misses: c.misses,
            stale_commands: c.stale,
            rejected: c.rej,
            failsafe_ticks: c.fs_ticks,
            failsafe_entries: c.fs_entries,
            failsafe_exits: c.fs_exits,
            in_failsafe_at_end: self.in_failsafe,
            controller_seen_dead: c.seen_dead,
            failsafe_entered_at: c.entered_at,
            failsafe_left_at: c.left_at,
            transport_error: self.transport_error,
            metrics: self.acc.finish(),
            round_trip: self.rtt.percentiles(),
            wake_lateness: self.wake.percentiles(),
            slack: self.slack.percentiles(),
            realtime: granted,
            allocations_in_loop: allocations,
            loans_in_loop: if ticks_run > 100 { c.loans } else { 0 },
            memory,
            records_dropped: dropped,
            page_faults_in_loop: page_faults,
            loop_ns,
            cpu_share,
            ground: self.v.ground(),
            plant_overruns: c.overruns,
            skipped_ticks: c.skipped,
            publish_lateness: self.publish_late.percentiles(),
            wake_margin_ns: if self.p.wait == WaitStrategy::Deadline { self.margin.ns() } else { 0 },
            faults: self.faults.counts(),
        };
        MasterRun {
            result,
            round_trip: self.rtt,
            wake_lateness: self.wake,
            slack: self.slack,
            record,
            spooled,
            h: self.p.h,
            kind: self.kind,
            vehicle_error: self.vehicle_error,
        }
    }
}
