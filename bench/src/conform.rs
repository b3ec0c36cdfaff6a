//! `quadstep conform`: plays the plant against whatever controller joins an instance and checks
//! each rule of PROTOCOL.md from what the plant received, never from what the controller claims.
//!
//! The plant is the real one (`SimVehicle`, or `SimQuad` with `--vehicle quad`, behind the one
//! clock-master loop over iceoryx2 or Zenoh), with
//! one addition for R9: before publishing the sample of the middle tick it pauses 300 ms, three
//! times the default peer timeout, so a controller that takes silence for death is caught. At
//! real-time pace it runs as the real plant does: pinned to `realtime.plant_core`, SCHED_FIFO and
//! mlockall where granted (never required). R8 is judged on the ticks conform itself was on time
//! for: a tick around which its own wake-up was late by more than a quarter of the budget is not
//! evidence against the controller; too few judged ticks make R8 inconclusive, never failed.

use std::time::{Duration, Instant};

use anyhow::Result;
use common::config::{Config, Pace};
use common::wire::{FLAG_STOP, PROTOCOL_VERSION};
use plant_proc::vehicle::{SimQuad, SimVehicle};
use runtime::clock_master::{self, Actuation, Applied, Cause, Params, Policy, Vehicle};
use runtime::link::PlantEnd;
use runtime::link::{PeerLiveness, TransportError};
use runtime::outcome::Ending;
use transports::Transport;

/// How long the plant pauses before the middle sample (R9).
pub const STALL: Duration = Duration::from_millis(300);
/// How long a controller has to exit after the plant's STOP (R10).
pub const EXIT_WITHIN: Duration = Duration::from_secs(2);

/// Options of one conformance run.
#[derive(Debug, Clone)]
pub struct ConformOptions {
    /// The instance the controller joins.
    pub instance: String,
    /// Free pace (every tick waited for) or real-time pace (the budget judged, R8).
    pub pace: Pace,
    /// Ticks to fly.
    pub ticks: u64,
    /// How long to wait for a controller to join.
    pub startup: Duration,
    /// The transport the controller joins over (iceoryx2 on this host, or Zenoh).
    pub transport: Transport,
    /// The vehicle the plant flies: the planar one, or the quad (protocol v3's kind 2).
    pub vehicle: common::vehicle::Kind,
}

/// One rule's verdict.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize)]
pub enum Verdict {
    /// The rule holds.
    Pass,
    /// The rule is broken.
    Fail,
    /// Not checked in this run (with why, in the evidence).
    NotApplicable,
    /// The evidence was spoiled by conform's own lateness: neither passed nor failed; run again.
    Inconclusive,
}

/// One line of the table: a rule of PROTOCOL.md, its verdict and the evidence.
#[derive(Debug, Clone, serde::Serialize)]
pub struct RuleResult {
    /// `R1` … `R10`.
    pub rule: &'static str,
    /// What the rule says, in a few words.
    pub what: &'static str,
    /// Pass, fail or not applicable.
    pub verdict: Verdict,
    /// What was seen.
    pub evidence: String,
}

/// The whole conformance report.
#[derive(Debug, Clone, serde::Serialize)]
pub struct ConformReport {
    /// The instance.
    pub instance: String,
    /// One line per rule.
    pub rules: Vec<RuleResult>,
    /// How conform's own plant ran (pinned, SCHED_FIFO, mlockall: granted or refused).
    pub plant_setup: String,
}

impl ConformReport {
    /// Every rule passed (or did not apply).
    pub fn passed(&self) -> bool {
        self.rules.iter().all(|r| r.verdict != Verdict::Fail)
    }

    /// The table printed by `quadstep conform`.
    pub fn table(&self) -> String {
        let mut s = format!("conformance to PROTOCOL.md v{PROTOCOL_VERSION}, instance `{}`\n", self.instance);
        if !self.plant_setup.is_empty() {
            s.push_str(&format!("conform's plant: {}\n", self.plant_setup));
        }
        for r in &self.rules {
            let v = match r.verdict {
                Verdict::Pass => "pass",
                Verdict::Fail => "FAIL",
                Verdict::NotApplicable => "n/a",
                Verdict::Inconclusive => "inconclusive",
            };
            s.push_str(&format!("{:<4} {v:<12}  {:<44} {}\n", r.rule, r.what, r.evidence));
        }
        let count = |v: Verdict| self.rules.iter().filter(|r| r.verdict == v).count();
        let (failed, unsure) = (count(Verdict::Fail), count(Verdict::Inconclusive));
        s.push_str(&match (failed, unsure) {
            (0, 0) => "all rules pass\n".to_string(),
            (0, n) => format!(
                "no rule failed; {n} inconclusive (conform itself was late too often to judge): run again on a quieter \
                 machine, or where quadstep gets SCHED_FIFO\n"
            ),
            (f, _) => format!("{f} rule(s) failed\n"),
        });
        s
    }
}

fn rule(rule: &'static str, what: &'static str, ok: bool, evidence: String) -> RuleResult {
    RuleResult { rule, what, verdict: if ok { Verdict::Pass } else { Verdict::Fail }, evidence }
}

/// The simulated plant (either vehicle), pausing once before the sample of `stall_at`.
struct StallingVehicle<V> {
    inner: V,
    stall_at: u64,
    stalled: bool,
}

impl<V: Vehicle<Frame = (), Error = std::convert::Infallible>> Vehicle for StallingVehicle<V> {
    fn kind(&self) -> common::vehicle::Kind {
        self.inner.kind()
    }
    type Frame = ();
    type Error = std::convert::Infallible;
    fn policy(&self) -> Policy {
        // Conform judges the protocol, not the flight: a law that loses the vehicle (CPID-6 under
        // the paper's noise) still answers, and every rule is judged over every tick.
        Policy { stop_on_divergence: false, ..self.inner.policy() }
    }
    fn start(&mut self, realtime: bool, period_ns: u64, stop: &dyn Fn() -> bool) -> Result<bool, Self::Error> {
        self.inner.start(realtime, period_ns, stop)
    }
    fn sample(&mut self, k: u64, t: f64) -> common::wire::Slots {
        if k == self.stall_at && !self.stalled {
            // The one deliberate pause of the run (R9), outside any real-time budget: at free
            // pace nothing is due, and at real-time pace the ticks it costs are the plant's own.
            self.stalled = true;
            std::thread::sleep(STALL);
        }
        self.inner.sample(k, t)
    }
    fn reference(&self, k: u64, t: f64) -> runtime::clock_master::Rows {
        self.inner.reference(k, t)
    }
    fn limits(&self) -> common::judge::Limits {
        self.inner.limits()
    }
    fn failsafe(&mut self, k: u64, cause: Cause) {
        self.inner.failsafe(k, cause)
    }
    fn actuate(&mut self, k: u64, t: f64, h: f64, a: &Actuation) -> Result<Applied<()>, Self::Error> {
        self.inner.actuate(k, t, h, a)
    }
    fn finish(&mut self, ticks_run: u64, ending: Ending, realtime: bool, period_ns: u64) -> Result<(), Self::Error> {
        self.inner.finish(ticks_run, ending, realtime, period_ns)
    }
}

/// The config conform flies: the defaults at the pace asked, for `ticks` ticks. At real-time pace
/// the plant's real-time set-up is asked for as the real plant's is, but never required (a busy
/// machine must not fail the controller for the plant's set-up); at free pace none is asked for.
pub fn conform_config(o: &ConformOptions) -> Result<Config> {
    let mut sets = vec![
        format!("lockstep.pace={}", if o.pace == Pace::Realtime { "realtime" } else { "free" }),
        format!("lockstep.startup_timeout_ms={}", o.startup.as_millis().max(1)),
        "realtime.required=false".into(),
    ];
    if o.pace == Pace::Free {
        sets.extend([
            "realtime.sched_fifo=false".into(),
            "realtime.mlockall=false".into(),
            "realtime.pin=false".into(),
        ]);
    }
    sets.push(format!("sim.duration={}", (o.ticks.max(2) - 1) as f64 * Config::default().sim.h));
    sets.push(format!("sim.vehicle={}", o.vehicle.name()));
    Ok(Config::load(None, &sets)?)
}

/// Runs the plant against the controller that joins `o.instance` and checks every rule.
pub fn conform(o: &ConformOptions) -> Result<ConformReport> {
    let cfg = conform_config(o)?;
    runtime::signals::install();
    let stop = || runtime::signals::received().is_some();
    let vehicle_info = match o.vehicle {
        common::vehicle::Kind::Planar => cfg.vehicle_info(),
        common::vehicle::Kind::Quad => cfg.quad_vehicle_info()?,
    };
    let rules = Vec::new();
    // As the real plant: the set-up before the handshake, on the thread that runs the loop.
    let granted = if o.pace == Pace::Realtime {
        runtime::realtime::setup(&cfg.realtime, cfg.realtime.plant_core)?
    } else {
        runtime::realtime::Granted::default()
    };
    let plant_setup = if o.pace == Pace::Realtime { granted.notes.join("; ") } else { String::new() };
    let j = transports::Joining { instance: &o.instance, version: PROTOCOL_VERSION, startup: o.startup, stop: &stop };
    let connected = o.transport.connect_plant(&j, &vehicle_info, Judge { cfg: &cfg, granted, rules });
    match connected {
        Ok(rules) => Ok(ConformReport { instance: o.instance.clone(), rules, plant_setup }),
        Err(e) => Ok(ConformReport { plant_setup, ..refused_at_start(o, &e) }),
    }
}

/// The flight over a connected link and every rule judged from it: R1 from the greeting, R2 from
/// the handshake's evidence that the controller read the vehicle, R3–R10 from the run; on this
/// host, R8 and R9 explained when the kernel throttled a real-time controller.
struct Judge<'a> {
    cfg: &'a Config,
    granted: runtime::realtime::Granted,
    rules: Vec<RuleResult>,
}

impl transports::OnPlantLink for Judge<'_> {
    type Output = Vec<RuleResult>;
    fn go<L: PlantEnd + transports::PlantHandshake>(self, link: L) -> Vec<RuleResult> {
        let (peer, vehicle_read) = (link.peer_hello(), link.vehicle_read());
        // A pid the plant may read is a process on this host (iceoryx2; Zenoh's peer may be remote).
        let local = link.peer_pid().is_some();
        let mut rules = fly_and_judge(self.cfg, link, peer, vehicle_read, self.granted, self.rules);
        if local {
            explain_throttling(&mut rules, peer.pid);
        }
        rules
    }
}

/// The flight over a connected link and every rule judged from it.
fn fly_and_judge<L: PlantEnd>(
    cfg: &Config,
    mut link: L,
    peer: common::wire::Hello,
    vehicle_read: (bool, String),
    granted: runtime::realtime::Granted,
    mut rules: Vec<RuleResult>,
) -> Vec<RuleResult> {
    rules.push(rule(
        "R1",
        "greeting: version and message sizes",
        true,
        format!(
            "v{}, {}, vehicle {} B, pid {}",
            peer.version,
            common::wire::sizes_text(peer.sizes),
            peer.vehicle_size,
            peer.pid
        ),
    ));
    rules.push(rule("R2", "reads the vehicle description", vehicle_read.0, vehicle_read.1));
    let ticks = cfg.sim.ticks();
    let stall_at = ticks / 2;
    let gauges = runtime::watch::LoopGauges::default();
    let p = Params::from_config(cfg);
    let run = match cfg.sim.vehicle {
        common::vehicle::Kind::Planar => {
            let mut v = StallingVehicle { inner: SimVehicle::new(cfg), stall_at, stalled: false };
            clock_master::run(&mut link, &mut v, p, cfg, &gauges, granted)
        }
        common::vehicle::Kind::Quad => {
            // Invariant: `conform` built this quad's Vehicle from the same config before the
            // handshake, so its parameters passed the checks `SimQuad::new` makes.
            let quad = SimQuad::new(cfg).expect("the quad's parameters were checked before the handshake");
            let mut v = StallingVehicle { inner: quad, stall_at, stalled: false };
            clock_master::run(&mut link, &mut v, p, cfg, &gauges, granted)
        }
    };
    let run = run.unwrap_or_else(|e| match e {});
    // A late answer to a tick that had none in time was in flight when STOP went out: allowed.
    let unanswered = |k: u64| k < run.result.ticks && run.record.get(k as usize).is_some_and(|t| !t.fresh());
    let after = after_stop(&mut link, unanswered);
    rules.extend(judge_run(cfg, &run, stall_at, &after));
    rules
}

/// When R8 or R9 failed for a controller on this host that runs SCHED_FIFO or SCHED_RR: the kernel
/// throttles a real-time task that never sleeps (`kernel.sched_rt_runtime_us` of each
/// `sched_rt_period_us`), which fails exactly these rules; said in their evidence.
fn explain_throttling(rules: &mut [RuleResult], pid: u32) {
    let Ok(pid) = libc::pid_t::try_from(pid) else { return };
    // SAFETY: reads another process's scheduling policy; no memory is passed.
    let policy = unsafe { libc::sched_getscheduler(pid) };
    if policy != libc::SCHED_FIFO && policy != libc::SCHED_RR {
        return;
    }
    let read = |f: &str| std::fs::read_to_string(format!("/proc/sys/kernel/{f}")).map(|s| s.trim().to_string());
    let limit = match (read("sched_rt_runtime_us"), read("sched_rt_period_us")) {
        (Ok(r), Ok(p)) if r != "-1" => format!("{r} µs of each {p} µs (kernel.sched_rt_runtime_us)"),
        _ => return,
    };
    for r in rules.iter_mut().filter(|r| (r.rule == "R8" || r.rule == "R9") && r.verdict == Verdict::Fail) {
        r.evidence.push_str(&format!(
            "; the controller runs {}: if it busy-polls, the kernel throttles it to {limit}, which fails this rule; \
             sleep on the `sample` listener instead (PROTOCOL.md §5, item 9)",
            if policy == libc::SCHED_FIFO { "SCHED_FIFO" } else { "SCHED_RR" }
        ));
    }
}

/// A controller that never completed the handshake: R1 fails with the reason.
fn refused_at_start(o: &ConformOptions, e: &TransportError) -> ConformReport {
    let why = runtime::outcome::error_chain(e);
    let mut rules = vec![rule("R1", "greeting: version and message sizes", false, why)];
    for (r, what) in RULES.iter().skip(1) {
        rules.push(RuleResult {
            rule: r,
            what,
            verdict: Verdict::NotApplicable,
            evidence: "not reached: no controller completed the handshake".into(),
        });
    }
    ConformReport { instance: o.instance.clone(), rules, plant_setup: String::new() }
}

/// The rules, in order (R1 and R2 are judged at the handshake).
const RULES: [(&str, &str); 10] = [
    ("R1", "greeting: version and message sizes"),
    ("R2", "reads the vehicle description"),
    ("R3", "one answer per sample, with its tick"),
    ("R4", "no answer before its sample"),
    ("R5", "finite speeds inside [omega_min, omega_max]"),
    ("R6", "protocol version in every command"),
    ("R7", "no answer for a future tick"),
    ("R8", "real-time answers within the budget"),
    ("R9", "answers again after a 300 ms pause"),
    ("R10", "after STOP: no more commands, exits"),
];

/// What came after the plant's STOP.
struct AfterStop {
    /// Commands after STOP that R10 forbids (not a first answer to a tick that had none in time).
    commands: u64,
    /// Late answers to ticks before STOP that had no answer in time: in flight when STOP went out.
    in_flight: u64,
    stop_commands: u64,
    exited_in: Option<Duration>,
}

/// Watches the command stream and the controller's process for [`EXIT_WITHIN`] after STOP.
fn after_stop<L: PlantEnd>(link: &mut L, unanswered: impl Fn(u64) -> bool) -> AfterStop {
    let start = Instant::now();
    let (mut commands, mut stop_commands, mut in_flight) = (0, 0, 0);
    let mut late_ticks = std::collections::HashSet::new();
    let mut exited_in = None;
    while start.elapsed() < EXIT_WITHIN {
        while let Ok(Some(c)) = link.try_receive() {
            if c.header.flags & FLAG_STOP != 0 {
                stop_commands += 1;
            } else if unanswered(c.header.tick) && late_ticks.insert(c.header.tick) {
                in_flight += 1;
            } else {
                commands += 1;
            }
        }
        if exited_in.is_none() && link.peer_liveness() == PeerLiveness::Dead {
            exited_in = Some(start.elapsed());
            break;
        }
        link.wait(Duration::from_millis(5));
    }
    AfterStop { commands, in_flight, stop_commands, exited_in }
}

/// The share of judged ticks R8 requires answered within the budget: 98 %. On this shared VM,
/// with a busy loop per core, ctrl-proc pinned with SCHED_FIFO once answered 685 of 694 judged
/// ticks in time (98.7 %), in 1 of 20 runs: millisecond hiccups of its core that conform cannot see.
pub const R8_WITHIN: f64 = 0.98;

/// R8 at real-time pace, from the plant's record. A tick is judged unless it was skipped, lies in
/// R9's pause window, or conform's own wake-up at it or at the next tick was later than a quarter
/// of the budget (then a late answer may be conform's lateness, not the controller's). It passes
/// when at least [`R8_WITHIN`] of the judged ticks were answered within the budget, and is
/// inconclusive when fewer than half the ticks could be judged.
fn judge_budget(
    record: &[runtime::record::TickRecord<()>],
    budget_ns: u64,
    stall_at: u64,
    rtt: &runtime::histogram::Percentiles,
) -> RuleResult {
    let late_self = budget_ns / 4;
    let (mut judged, mut within, mut spoiled) = (0u64, 0u64, 0u64);
    for (i, t) in record.iter().enumerate() {
        let k = t.sample.header.tick;
        if t.truth.header.flags & common::wire::FLAG_SKIPPED != 0 || (stall_at..stall_at + 10).contains(&k) {
            continue;
        }
        let next_late = record.get(i + 1).is_some_and(|n| n.wake_lateness_ns > late_self);
        if t.wake_lateness_ns > late_self || next_late {
            spoiled += 1;
            continue;
        }
        judged += 1;
        if t.fresh() && t.round_trip_ns <= budget_ns {
            within += 1;
        }
    }
    let total = judged + spoiled;
    let us = |ns: u64| ns as f64 / 1e3;
    let evidence = format!(
        "{within} of {judged} judged ticks answered within the {:.0} µs budget ({:.0} % needed); {spoiled} of {total} not \
         judged: conform's own wake-up was over {:.0} µs late; round trip p50 {:.1} µs, p99 {:.1} µs",
        us(budget_ns),
        R8_WITHIN * 100.0,
        us(late_self),
        us(rtt.p50),
        us(rtt.p99)
    );
    let verdict = if judged * 2 < total {
        Verdict::Inconclusive
    } else if within as f64 >= R8_WITHIN * judged as f64 {
        Verdict::Pass
    } else {
        Verdict::Fail
    };
    RuleResult { rule: "R8", what: RULES[7].1, verdict, evidence }
}

fn judge_run(cfg: &Config, run: &clock_master::MasterRun<()>, stall_at: u64, a: &AfterStop) -> Vec<RuleResult> {
    let r = &run.result;
    let rj = &r.rejected;
    let free = cfg.lockstep.pace == Pace::Free;
    let mut v = Vec::new();
    let answered = r.ending == Ending::Completed;
    let r3 = if free {
        answered && r.on_time == r.ticks && r.stale_commands == 0
    } else {
        answered && r.stale_commands <= r.deadline_misses && r.on_time > 0
    };
    let flight = format!("RMSE x {:.4} m, z {:.4} m", r.metrics.rmse_x, r.metrics.rmse_z);
    let evidence = if free {
        format!(
            "free pace needs every sample answered once with its tick: {} of {} were, {} stale; the run {}; {flight}",
            r.on_time,
            r.ticks,
            r.stale_commands,
            if answered { "completed".to_string() } else { format!("ended: {}", r.ending) }
        )
    } else {
        format!(
            "every answer carried its sample's tick ({} in time; {} ticks without a timely answer, {} of them \
             skipped by the plant after its pause, the rest judged by R8; {} late answers dropped as stale, no \
             more than those ticks); the run {}; {flight}",
            r.on_time,
            r.deadline_misses,
            r.skipped_ticks,
            r.stale_commands,
            if answered { "completed".to_string() } else { format!("ended: {}", r.ending) }
        )
    };
    v.push(rule("R3", RULES[2].1, r3, evidence));
    v.push(rule("R4", RULES[3].1, rj.before_sample == 0, format!("{} before_sample", rj.before_sample)));
    let bad = rj.non_finite + rj.out_of_range;
    v.push(rule("R5", RULES[4].1, bad == 0, format!("{} non_finite, {} out_of_range", rj.non_finite, rj.out_of_range)));
    v.push(rule("R6", RULES[5].1, rj.wrong_version == 0, format!("{} wrong_version", rj.wrong_version)));
    v.push(rule("R7", RULES[6].1, rj.future_tick == 0, format!("{} future_tick", rj.future_tick)));
    if free {
        v.push(RuleResult {
            rule: "R8",
            what: RULES[7].1,
            verdict: Verdict::NotApplicable,
            evidence: "free pace (run with --pace realtime)".into(),
        });
    } else {
        v.push(judge_budget(&run.record, cfg.lockstep.budget_us * 1000, stall_at, &r.round_trip));
    }
    // The 10 ticks the plant published from the pause on: at real time it skips what the pause
    // cost (no sample, nothing to answer), so a fixed window of ticks would judge little but the
    // one late sample at the pause, and with it one wake-up of the controller from its longest
    // sleep, which this VM sometimes makes over the budget.
    let skipped = |t: &&runtime::record::PlantRecord| t.truth.header.flags & common::wire::FLAG_SKIPPED != 0;
    let resumed =
        run.record.iter().skip(stall_at as usize).filter(|t| !skipped(t)).take(10).filter(|t| t.fresh()).count();
    let r9 = if free { resumed == 10 } else { resumed >= 1 };
    let need = if free {
        "free pace: all 10 needed"
    } else {
        "real time: at least 1 needed, as the plant skips ticks to catch up after its pause"
    };
    v.push(rule(
        "R9",
        RULES[8].1,
        r9 && answered,
        format!("{resumed} of the 10 ticks published from the pause at tick {stall_at} on answered in time ({need})"),
    ));
    let exited = a.exited_in.map_or("still running".to_string(), |d| format!("exited {} ms after", d.as_millis()));
    v.push(rule(
        "R10",
        RULES[9].1,
        a.commands == 0 && a.stop_commands == 0 && a.exited_in.is_some(),
        format!(
            "{} command(s), {} STOP command(s) after STOP (and {} late answer(s) to earlier ticks that had none in \
             time, in flight when STOP went out: allowed); {exited}",
            a.commands, a.stop_commands, a.in_flight
        ),
    ));
    v
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_rules_are_the_ones_protocol_md_numbers() {
        let spec = include_str!("../../PROTOCOL.md");
        for (r, _) in RULES {
            assert!(spec.contains(&format!("**{r}**")), "{r} is not defined in PROTOCOL.md");
        }
        assert!(!spec.contains("**R11**"), "PROTOCOL.md defines a rule conform does not check");
    }

    #[test]
    fn a_report_fails_when_one_rule_fails() {
        let mut rep = ConformReport {
            instance: "i".into(),
            rules: vec![rule("R1", "x", true, String::new()), rule("R4", "y", true, String::new())],
            plant_setup: String::new(),
        };
        assert!(rep.passed());
        rep.rules[1].verdict = Verdict::Inconclusive;
        assert!(rep.passed(), "inconclusive is not failed");
        assert!(rep.table().contains("no rule failed; 1 inconclusive"), "{}", rep.table());
        rep.rules[1].verdict = Verdict::Fail;
        assert!(!rep.passed() && rep.table().contains("FAIL"));
    }

    #[test]
    fn a_failed_r9_of_a_sched_fifo_controller_names_rt_throttling() {
        let failed = || vec![rule("R8", "x", true, "p".into()), rule("R9", "y", false, "0 of the 10".into())];
        let mut rules = failed();
        explain_throttling(&mut rules, std::process::id());
        assert_eq!(rules[1].evidence, "0 of the 10", "a normal-policy controller: nothing to add");
        // A thread of ours under SCHED_FIFO stands for the controller (a thread id is a pid to the
        // kernel); it lives until the rules are explained.
        let (tx, rx) = std::sync::mpsc::channel();
        let (done_tx, done_rx) = std::sync::mpsc::channel::<()>();
        let t = std::thread::spawn(move || {
            let p = libc::sched_param { sched_priority: 1 };
            // SAFETY: plain syscalls on this thread with a valid parameter.
            let granted = unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO, &p) == 0 };
            // SAFETY: gettid has no arguments.
            tx.send((unsafe { libc::gettid() }, granted)).unwrap();
            let _ = done_rx.recv();
        });
        let (tid, granted) = rx.recv().unwrap();
        let mut rules = failed();
        explain_throttling(&mut rules, tid as u32);
        done_tx.send(()).unwrap();
        t.join().unwrap();
        if !granted {
            eprintln!("skipped: SCHED_FIFO not granted here (needs CAP_SYS_NICE or RLIMIT_RTPRIO)");
            return;
        }
        let runtime = std::fs::read_to_string("/proc/sys/kernel/sched_rt_runtime_us").unwrap_or_default();
        if runtime.trim() == "-1" {
            assert_eq!(rules[1].evidence, "0 of the 10", "no throttling configured: nothing to add");
        } else {
            assert!(
                rules[1].evidence.contains("runs SCHED_FIFO: if it busy-polls, the kernel throttles"),
                "{}",
                rules[1].evidence
            );
            assert_eq!(rules[0].evidence, "p", "a passed rule is left as it is");
        }
    }

    /// A record of `n` ticks, each answered after `rtt` ns (0: missed), conform late by `late` ns.
    fn record(n: u64, tick: impl Fn(u64) -> (u64, u64)) -> Vec<runtime::record::TickRecord<()>> {
        (0..n)
            .map(|k| {
                let (rtt, late) = tick(k);
                let mut t = runtime::record::TickRecord::<()>::default();
                t.sample.header.tick = k;
                t.truth.header.tick = k;
                if rtt == 0 {
                    t.truth.header.flags |= common::wire::FLAG_HELD;
                }
                t.round_trip_ns = rtt;
                t.wake_lateness_ns = late;
                t
            })
            .collect()
    }

    #[test]
    fn r8_judges_the_controller_only_on_ticks_conform_was_on_time_for() {
        let p = runtime::histogram::Percentiles::default();
        let budget = 500_000;
        // All answered in 100 µs: pass.
        let r = judge_budget(&record(1000, |_| (100_000, 0)), budget, 500, &p);
        assert_eq!(r.verdict, Verdict::Pass, "{}", r.evidence);
        assert!(r.evidence.starts_with("990 of 990 judged ticks"), "{}", r.evidence);
        // 5 % missed while conform was on time: the controller's fault.
        let r = judge_budget(&record(1000, |k| (if k % 20 == 0 { 0 } else { 100_000 }, 0)), budget, 500, &p);
        assert_eq!(r.verdict, Verdict::Fail, "{}", r.evidence);
        // The same misses, each where conform itself woke 300 µs late: not judged, pass.
        let r = judge_budget(&record(1000, |k| if k % 20 == 0 { (0, 300_000) } else { (100_000, 0) }), budget, 500, &p);
        assert_eq!(r.verdict, Verdict::Pass, "{}", r.evidence);
        // Conform late on most ticks: inconclusive, never failed.
        let r = judge_budget(&record(1000, |k| (0, if k % 3 == 0 { 0 } else { 300_000 })), budget, 500, &p);
        assert_eq!(r.verdict, Verdict::Inconclusive, "{}", r.evidence);
    }
}
