//! The one controller loop: wait for sample k, compute, publish command k, over any
//! [`CtrlEnd`] and any [`Controller`].
//!
//! It never reads the truth, and it notices a dead plant within
//! `lockstep.peer_timeout_ms` of silence. The per-sample step ([`Responder`]) is
//! also what the in-process link runs inside its `send`, so a controller process and
//! `quadstep sim` compute every command with the same calls in the same order.

use std::time::Duration;

use crate::histogram::LatencyHistogram;
use crate::link::CtrlEnd;
use crate::outcome::{CtrlResult, Ending};
use crate::realtime::{now_ns, sleep_until, thread_cpu_ns, Granted, WakeMargin};
use crate::record::CtrlRecord;
use common::config::{Config, WaitStrategy};
use common::control::{ControlOutput, Controller, Telemetry};
use common::wire::{Command, Header, Sample, FLAG_STOP, PROTOCOL_VERSION};

/// The per-sample step of every controller end: the sample's state and reference in, control
/// update, the wire command out.
#[derive(Debug, Clone)]
pub struct Responder<C> {
    ctrl: C,
    /// The last reading of each state component (a dropped-out one, NaN, is held from here).
    last: common::State,
}

/// A [`Responder`] that keeps its law hot while the loop waits ([`Respond::warm`]): the law is
/// copied into a scratch copy, so the copy must not allocate (quadstep's laws are plain data).
#[derive(Debug, Clone)]
pub struct Warmed<C> {
    resp: Responder<C>,
    scratch: C,
}

impl<C: Controller + Clone> Warmed<C> {
    /// A controller answering samples, warmed while the loop waits for them.
    pub fn new(ctrl: C) -> Self {
        Self { scratch: ctrl.clone(), resp: Responder::new(ctrl) }
    }
}

impl<C: Controller + Clone> Respond for Warmed<C> {
    #[inline]
    fn respond(&mut self, sample: &Sample, received_ns: u64, clock: fn() -> u64) -> (Command, Telemetry) {
        self.resp.respond(sample, received_ns, clock)
    }

    #[inline]
    fn warm(&mut self, sample: &Sample) {
        self.scratch.clone_from(&self.resp.ctrl);
        let mut last = self.resp.last;
        let y = sample.state().or_last(&mut last);
        std::hint::black_box(self.scratch.update(std::hint::black_box(&y), &sample.reference()));
    }
}

impl<C: Controller> Responder<C> {
    /// A controller answering samples (the reference comes with each one, PROTOCOL.md §3).
    pub fn new(ctrl: C) -> Self {
        Self { ctrl, last: common::State::default() }
    }

    /// The command answering `sample` (received at `received_ns`), stamped by `clock` after
    /// the update, and the controller's output.
    #[inline]
    pub fn answer(&mut self, sample: &Sample, received_ns: u64, clock: impl Fn() -> u64) -> (Command, ControlOutput) {
        let k = sample.header.tick;
        let r = sample.reference();
        // A sensor dropout reads NaN (PROTOCOL.md §5, item 12): the law gets the last reading.
        let y = sample.state().or_last(&mut self.last);
        let out = self.ctrl.update(&y, &r);
        let now = clock();
        (out.command(k, &r, now, now.saturating_sub(received_ns)), out)
    }
}

/// What answers each sample in the controller loop: a planar law behind a [`Responder`], or a
/// law of another vehicle (the quad's, in `ctrl-proc`).
pub trait Respond {
    /// The command answering `sample` (received at `received_ns`), stamped by `clock` after the
    /// law's update, its compute time from `received_ns`, and the law's telemetry.
    fn respond(&mut self, sample: &Sample, received_ns: u64, clock: fn() -> u64) -> (Command, Telemetry);

    /// Runs the law on `sample` in a scratch copy of itself, this one left as it was: called while
    /// the loop spins for a due sample, so that the law's code and data are in the caches when the
    /// sample comes (`lockstep.warm_us`). The default does nothing.
    #[inline]
    fn warm(&mut self, _sample: &Sample) {}
}

impl<C: Controller> Respond for Responder<C> {
    #[inline]
    fn respond(&mut self, sample: &Sample, received_ns: u64, clock: fn() -> u64) -> (Command, Telemetry) {
        let (c, out) = self.answer(sample, received_ns, clock);
        (c, out.telemetry)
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
            Self::Nan => c.omega[0] = f64::NAN,
            Self::Over => c.omega[0] = 1e5,
            Self::Future => c.header.tick += 1000,
            Self::Version => c.header.version += 1,
            Self::Ahead => c.header.tick += 1,
            Self::Rpm => {
                for w in &mut c.omega {
                    *w *= 60.0 / std::f64::consts::TAU;
                }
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
    /// Every sample processed and the command answered (up to the preallocated capacity); empty
    /// when they were spooled.
    pub record: Vec<CtrlRecord>,
    /// The file the records were spooled to while the loop ran, or why it could not be finished
    /// (None: they are in `record`).
    pub spooled: Option<Result<crate::spool::Spooled, crate::spool::SpoolFailed>>,
    /// The plant's vehicle description this run flew (`vehicle.bin`, for `quadstep replay`),
    /// when the caller knows it.
    pub vehicle: Option<common::wire::VehicleInfo>,
}

impl CtrlRun {
    /// Writes `ctrl.json`, `ctrl_record.bin` (unless the loop spooled it there), `compute.hgrm`,
    /// `one_way.hgrm` and, when known, `vehicle.bin` (the Vehicle flown) into `dir`. A spool that
    /// could not be finished is told after everything else is written.
    pub fn write_outputs(&self, dir: &std::path::Path) -> std::io::Result<()> {
        std::fs::create_dir_all(dir)?;
        crate::outcome::write_json(&dir.join("ctrl.json"), &self.result)?;
        if let Some(v) = self.vehicle {
            crate::record::write(&dir.join("vehicle.bin"), &[v])?;
        }
        self.compute.write_hgrm(&dir.join("compute.hgrm"))?;
        self.one_way.write_hgrm(&dir.join("one_way.hgrm"))?;
        match &self.spooled {
            None => crate::record::write(&dir.join("ctrl_record.bin"), &self.record),
            Some(Ok(_)) => Ok(()),
            Some(Err(e)) => Err(std::io::Error::new(e.error.kind(), format!("the controller's records: {e}"))),
        }
    }
}

/// What ends the wait for a sample other than a sample.
// The sample travels by value on purpose: boxing it would allocate on every tick.
#[allow(clippy::large_enum_variant)]
enum Waited {
    Sample(Sample),
    End(Ending),
}

/// The loop's state between samples.
struct Loop {
    wait: WaitStrategy,
    peer_timeout_ns: u64,
    last_seen: u64,
    transport_error: Option<String>,
    /// Real-time pace: the tick period (ns); 0 at free pace (no sample is due at a known time).
    period_ns: u64,
    /// The earliest publication phase seen, stamp_k − k·period: the plant publishes at t_k plus
    /// a little, so the next sample is due at phase + (k + 1)·period (a late sample moves nothing).
    phase: Option<u64>,
    next_tick: u64,
    margin: WakeMargin,
    spin_ns: u64,
    /// Real-time pace: run the law's scratch copy on the last sample every this many ns of a
    /// spin for the next one (0: never).
    warm_ns: u64,
}

impl Loop {
    /// Notes sample k, stamped `stamp_ns`, for the due time of the next.
    #[inline]
    fn seen(&mut self, k: u64, stamp_ns: u64) {
        if self.period_ns > 0 {
            let p = stamp_ns.saturating_sub(k.saturating_mul(self.period_ns));
            self.phase = Some(self.phase.map_or(p, |q| q.min(p)));
        }
        self.next_tick = k + 1;
    }

    /// The `deadline` wait before the spin: sleep until the next sample is due − the margin
    /// (at most one period); returns when it is due (0 when not known yet) and until when to spin
    /// before sleeping on the event.
    #[inline]
    fn sleep_to_due(&mut self) -> (u64, u64) {
        let now = now_ns();
        let Some(phase) = self.phase else { return (0, now + self.spin_ns) };
        let due = phase.saturating_add(self.next_tick.saturating_mul(self.period_ns));
        let wake = due.saturating_sub(self.margin.ns()).min(now + self.period_ns);
        if now < wake {
            sleep_until(wake);
            self.margin.observe(now_ns().saturating_sub(wake));
        }
        (due, due.max(now) + self.spin_ns)
    }

    /// Waits for the next sample: a signal, a dead plant or a transport failure end the wait.
    #[inline]
    fn next_sample<L: CtrlEnd, R: Respond>(&mut self, link: &mut L, resp: &mut R, last: Option<&Sample>) -> Waited {
        let mut spin_until = match self.wait {
            WaitStrategy::Spin => u64::MAX,
            WaitStrategy::Block => 0,
            // Decided after the first look: a sample already there is taken at once.
            WaitStrategy::Deadline => u64::MAX,
        };
        let mut first = true;
        let warm = if self.period_ns > 0 && self.warm_ns > 0 { last } else { None };
        // The law is warmed only before the sample is due, never when it may be landing (a warm
        // call in progress would delay its detection by the call's length).
        let (mut next_warm, mut warm_until) = (0, 0);
        loop {
            match link.try_receive() {
                Ok(Some(s)) => return Waited::Sample(s),
                Ok(None) => {}
                Err(e) => {
                    self.transport_error = Some(crate::outcome::error_chain(&e));
                    return Waited::End(Ending::TransportFailed);
                }
            }
            if first && self.wait == WaitStrategy::Deadline {
                first = false;
                (warm_until, spin_until) = self.sleep_to_due();
                continue;
            }
            if crate::signals::received().is_some() {
                return Waited::End(Ending::Signal);
            }
            let now = now_ns();
            if now - self.last_seen > self.peer_timeout_ns {
                if let Some(gone) = Ending::of_gone_peer(link.peer_liveness()) {
                    // What it sent before it went is still there to take (its STOP).
                    if let Ok(Some(s)) = link.try_receive() {
                        return Waited::Sample(s);
                    }
                    return Waited::End(gone);
                }
                self.last_seen = now;
            }
            if now >= spin_until {
                link.wait(Duration::from_nanos(self.peer_timeout_ns));
            } else if let Some(s) = warm.filter(|_| now >= next_warm && now < warm_until) {
                resp.warm(s);
                next_warm = now + self.warm_ns;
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
) -> Result<Command, crate::link::TransportError> {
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
    run_with(link, Responder::new(ctrl), cfg, inject, granted)
}

/// [`run`] with any [`Respond`]er: the one controller loop for every vehicle's law.
pub fn run_with<L: CtrlEnd, R: Respond>(
    link: &mut L,
    resp: R,
    cfg: &Config,
    inject: Option<Inject>,
    granted: Granted,
) -> CtrlRun {
    run_recording(link, resp, cfg, inject, granted, None)
}

/// [`run_with`], its records streamed into `spool` as the loop runs when one is given (a
/// process's flight: its memory does not grow with the flight).
pub fn run_recording<L: CtrlEnd, R: Respond>(
    link: &mut L,
    mut resp: R,
    cfg: &Config,
    inject: Option<Inject>,
    granted: Granted,
    spool: Option<crate::spool::Spool<CtrlRecord>>,
) -> CtrlRun {
    let l = &cfg.lockstep;
    let realtime = l.pace == common::config::Pace::Realtime;
    let mut lp = Loop {
        wait: l.ctrl_wait,
        peer_timeout_ns: l.wall_ns(l.peer_timeout_ms * 1_000_000),
        last_seen: now_ns(),
        transport_error: None,
        period_ns: if realtime { l.period_ns(cfg.sim.h) } else { 0 },
        phase: None,
        next_tick: 0,
        margin: WakeMargin::with_rule(l.margin_min_us * 1000, l.margin_max_us * 1000, l.margin_rule),
        spin_ns: l.spin_us * 1000,
        warm_ns: l.warm_us * 1000,
    };
    let (mut compute, mut one_way) = (LatencyHistogram::new(), LatencyHistogram::new());
    let (mut answered, mut rejected) = (0u64, 0u64);
    let mut last_tick = None;
    let mut last_sample: Option<Sample> = None;
    let mut ending = Ending::PlantStopped;
    // Room for the configured flight; a longer run (a soak) stops recording, never the loop.
    let mut record = crate::spool::Records::new(spool, cfg.sim.ticks().min(cfg.lockstep.record_ticks) as usize + 16);
    let mut alloc_mark = L::allocations();
    let mut fault_mark = crate::realtime::thread_page_faults();
    let (loop_start, cpu_start) = (now_ns(), thread_cpu_ns());
    loop {
        if answered == 100 {
            alloc_mark = L::allocations();
            fault_mark = crate::realtime::thread_page_faults();
        }
        let sample = match lp.next_sample(link, &mut resp, last_sample.as_ref()) {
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
        lp.seen(sample.header.tick, sample.header.stamp_ns);
        let (cmd, _) = resp.respond(&sample, received, now_ns);
        let cmd = match send_injected(link, inject, cmd, answered) {
            Ok(c) => c,
            Err(e) => {
                lp.transport_error = Some(crate::outcome::error_chain(&e));
                ending = Ending::TransportFailed;
                break;
            }
        };
        // Free pace has no deadline: a spool waits for its writer rather than lose a record.
        record.push(CtrlRecord { sample, command: cmd }, !realtime);
        compute.record(now_ns() - received);
        // The next command's loan, off the path from the next sample to its answer.
        link.prepare();
        answered += 1;
        last_tick = Some(sample.header.tick);
        last_sample = Some(sample);
    }
    let cpu_share = (thread_cpu_ns() - cpu_start) as f64 / (now_ns() - loop_start).max(1) as f64;
    // Counted before anything below allocates (the memory figures read /proc).
    let page_faults = if answered > 100 { crate::realtime::thread_page_faults().saturating_sub(fault_mark) } else { 0 };
    let allocations_in_loop = if answered > 100 { L::allocations() - alloc_mark } else { 0 };
    if ending == Ending::Signal {
        // Tell the plant we stop, so it ends its run instead of flying on in failsafe.
        let next = last_tick.map_or(0, |k| k + 1);
        let _ = link.send(Command { header: Header::new(next, FLAG_STOP, now_ns()), ..Default::default() });
    }
    // The memory as the loop left it, before the spool's writer is stopped.
    let memory = crate::realtime::memory();
    let (record, spooled, dropped) = record.finish();
    let result = CtrlResult {
        ending,
        records_dropped: dropped,
        answered,
        rejected_samples: rejected,
        compute: compute.percentiles(),
        one_way: one_way.percentiles(),
        realtime: granted,
        allocations_in_loop,
        loans_in_loop: answered.saturating_sub(100) * L::ALLOCS_PER_SEND,
        memory,
        page_faults_in_loop: page_faults,
        last_tick,
        transport_error: lp.transport_error,
        cpu_share,
        wake_margin_ns: if lp.wait == WaitStrategy::Deadline { lp.margin.ns() } else { 0 },
    };
    CtrlRun { result, compute, one_way, record, spooled, vehicle: None }
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::ValueEnum;

    /// A law whose every answer depends on all it has seen (a running sum).
    #[derive(Debug, Clone, Default)]
    struct Summing(f64);
    impl Controller for Summing {
        fn update(&mut self, y: &common::State, _r: &common::Reference) -> ControlOutput {
            self.0 += y.x + 1.0;
            ControlOutput { omega1: self.0, omega2: -self.0, ..Default::default() }
        }
    }

    #[test]
    fn warming_runs_a_copy_and_leaves_the_law_s_answers_as_they_were() {
        let (mut warmed, mut cold) = (Warmed::new(Summing::default()), Responder::new(Summing::default()));
        for k in 0..20u64 {
            let st = common::State { x: k as f64 * 0.25, ..Default::default() };
            let s = Sample::of(Header::new(k, 0, 1000 * k), &st);
            for _ in 0..3 {
                warmed.warm(&s);
            }
            let (a, b) = (warmed.resp.answer(&s, 1000 * k, || 7).0, cold.answer(&s, 1000 * k, || 7).0);
            assert_eq!(a, b, "tick {k}: warming changed the answer");
        }
        // The copy really ran the law: it holds the last state plus one more update.
        let (ctrl, scratch) = (&warmed.resp.ctrl, &warmed.scratch);
        assert_eq!(ctrl.0, (0..20).map(|k| k as f64 * 0.25 + 1.0).sum::<f64>());
        assert_eq!(scratch.0, ctrl.0, "a copy of the law before tick 19, then tick 19 in the copy");
    }

    #[test]
    fn inject_names_are_the_ones_the_tests_pass() {
        let names: Vec<String> =
            Inject::value_variants().iter().map(|v| v.to_possible_value().unwrap().get_name().to_string()).collect();
        assert_eq!(names, ["nan", "over", "future", "version", "ahead", "rpm", "noflags", "slowstart"]);
    }
}

#[cfg(test)]
mod wait_tests {
    use super::*;
    use crate::link::Link;
    use crate::link::TransportError;
    use common::control::ControlOutput;
    use std::collections::VecDeque;

    /// A law that answers hover speeds.
    struct Hover;
    impl Controller for Hover {
        fn update(&mut self, _y: &common::State, _r: &common::Reference) -> ControlOutput {
            ControlOutput { omega1: 1500.0, omega2: 1500.0, ..Default::default() }
        }
    }

    /// A plant's end that releases each sample at its time and counts the event waits.
    struct Schedule {
        pending: VecDeque<(u64, Sample)>,
        waits: u64,
        answers: u64,
    }

    impl Link for Schedule {
        type Out = Command;
        type In = Sample;
        fn send(&mut self, _c: Command) -> Result<(), TransportError> {
            self.answers += 1;
            Ok(())
        }
        fn try_receive(&mut self) -> Result<Option<Sample>, TransportError> {
            match self.pending.front() {
                Some(&(at, s)) if now_ns() >= at => {
                    self.pending.pop_front();
                    Ok(Some(s))
                }
                _ => Ok(None),
            }
        }
        fn wait(&mut self, timeout: Duration) {
            self.waits += 1;
            let next = self.pending.front().map_or(u64::MAX, |&(at, _)| at);
            sleep_until(next.min(now_ns() + timeout.as_nanos() as u64));
        }
    }

    /// A responder that answers as `Hover` and counts the warm calls.
    struct CountWarms(Responder<Hover>, std::rc::Rc<std::cell::Cell<u64>>);
    impl Respond for CountWarms {
        fn respond(&mut self, s: &Sample, at: u64, clock: fn() -> u64) -> (Command, Telemetry) {
            self.0.respond(s, at, clock)
        }
        fn warm(&mut self, _s: &Sample) {
            self.1.set(self.1.get() + 1);
        }
    }

    /// 30 samples a period apart, released at their times, and the STOP.
    fn thirty_samples() -> Schedule {
        let period = 1_000_000;
        let t0 = now_ns() + 2 * period;
        let mut pending: VecDeque<(u64, Sample)> = (0..30u64)
            .map(|k| (t0 + k * period, Sample::of(Header::new(k, 0, t0 + k * period), &Default::default())))
            .collect();
        let end = t0 + 31 * period;
        pending.push_back((end, Sample::of(Header::new(30, FLAG_STOP, end), &Default::default())));
        Schedule { pending, waits: 0, answers: 0 }
    }

    #[test]
    fn the_deadline_wait_warms_the_law_before_a_due_sample_and_only_when_asked() {
        for (warm_us, warms) in [(10, true), (0, false)] {
            let sets = ["lockstep.ctrl_wait=deadline".to_string(), format!("lockstep.warm_us={warm_us}")];
            let cfg = common::Config::from_toml_str_with("", &sets).unwrap();
            let mut link = thirty_samples();
            let count = std::rc::Rc::new(std::cell::Cell::new(0));
            let run =
                run_with(&mut link, CountWarms(Responder::new(Hover), count.clone()), &cfg, None, Default::default());
            assert_eq!((run.result.answered, link.answers), (30, 30), "warm_us {warm_us}");
            // The margin (30 µs at least) before each due sample leaves room for warm calls 10 µs apart.
            assert_eq!(count.get() > 0, warms, "warm_us {warm_us}: {} warm calls", count.get());
        }
        // Free pace: no due time, no warming.
        let cfg =
            common::Config::from_toml_str_with("", &["lockstep.pace=free".into(), "lockstep.ctrl_wait=spin".into()])
                .unwrap();
        let mut link = thirty_samples();
        let count = std::rc::Rc::new(std::cell::Cell::new(0));
        let run = run_with(&mut link, CountWarms(Responder::new(Hover), count.clone()), &cfg, None, Default::default());
        assert_eq!((run.result.answered, count.get()), (30, 0));
    }

    #[test]
    fn the_deadline_wait_falls_back_to_the_event_when_a_sample_is_late_and_answers_every_one() {
        let cfg = common::Config::from_toml_str_with("", &["lockstep.ctrl_wait=deadline".into()]).unwrap();
        assert_eq!(cfg.lockstep.pace, common::config::Pace::Realtime);
        let period = 1_000_000;
        let t0 = now_ns() + 2 * period;
        let mut pending = VecDeque::new();
        for k in 0..50u64 {
            // Tick 30 comes 40 ms late (a stalled plant): the controller must not spin through it.
            let at = t0 + k * period + if k >= 30 { 40 * period } else { 0 };
            pending.push_back((at, Sample::of(Header::new(k, 0, at), &Default::default())));
        }
        let end = t0 + 95 * period;
        pending.push_back((end, Sample::of(Header::new(50, FLAG_STOP, end), &Default::default())));
        let mut link = Schedule { pending, waits: 0, answers: 0 };
        let run = run(&mut link, Hover, &cfg, None, Default::default());
        let r = &run.result;
        assert_eq!(r.ending, Ending::PlantStopped);
        assert_eq!((r.answered, link.answers), (50, 50), "every sample answered once");
        assert!(link.waits >= 1, "the late sample is waited for on the event");
        assert!(r.cpu_share < 0.5, "a run that waits mostly sleeps: {}", r.cpu_share);
        let (lo, hi) = (cfg.lockstep.margin_min_us * 1000, cfg.lockstep.margin_max_us * 1000);
        assert!((lo..=hi).contains(&r.wake_margin_ns), "{}", r.wake_margin_ns);
    }
}
