//! `quadstep conform`: plays the plant against whatever controller joins an instance and checks
//! each rule of PROTOCOL.md from what the plant received, never from what the controller claims.
//!
//! The plant is the real one (`SimVehicle` behind the one clock-master loop over iceoryx2), with
//! one addition for R9: before publishing the sample of the middle tick it pauses 300 ms, three
//! times the default peer timeout, so a controller that takes silence for death is caught.

use std::time::{Duration, Instant};

use anyhow::Result;
use common::clock_master::{self, Actuation, Applied, Cause, Params, Policy, Vehicle};
use common::config::{Config, Pace};
use common::run::Ending;
use common::transport::{PeerLiveness, PlantLink, TransportError};
use common::wire::{VehicleInfo, FLAG_STOP, PROTOCOL_VERSION};
use common::State;
use plant_proc::lockstep::SimVehicle;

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
}

impl ConformReport {
    /// Every rule passed (or did not apply).
    pub fn passed(&self) -> bool {
        self.rules.iter().all(|r| r.verdict != Verdict::Fail)
    }

    /// The table printed by `quadstep conform`.
    pub fn table(&self) -> String {
        let mut s = format!("conformance to PROTOCOL.md v{PROTOCOL_VERSION}, instance `{}`\n", self.instance);
        for r in &self.rules {
            let v = match r.verdict {
                Verdict::Pass => "pass",
                Verdict::Fail => "FAIL",
                Verdict::NotApplicable => "n/a ",
            };
            s.push_str(&format!("{:<4} {v}  {:<44} {}\n", r.rule, r.what, r.evidence));
        }
        let failed = self.rules.iter().filter(|r| r.verdict == Verdict::Fail).count();
        s.push_str(&if failed == 0 { "all rules pass\n".to_string() } else { format!("{failed} rule(s) failed\n") });
        s
    }
}

fn rule(rule: &'static str, what: &'static str, ok: bool, evidence: String) -> RuleResult {
    RuleResult { rule, what, verdict: if ok { Verdict::Pass } else { Verdict::Fail }, evidence }
}

/// The simulated plant, pausing once before the sample of `stall_at`.
struct StallingVehicle {
    inner: SimVehicle,
    stall_at: u64,
    stalled: bool,
}

impl Vehicle for StallingVehicle {
    type Frame = ();
    type Error = std::convert::Infallible;
    fn policy(&self) -> Policy {
        self.inner.policy()
    }
    fn start(&mut self, realtime: bool, period_ns: u64, stop: &dyn Fn() -> bool) -> Result<bool, Self::Error> {
        self.inner.start(realtime, period_ns, stop)
    }
    fn sample(&mut self, k: u64, t: f64) -> State {
        if k == self.stall_at && !self.stalled {
            // The one deliberate pause of the run (R9), outside any real-time budget: at free
            // pace nothing is due, and at real-time pace the ticks it costs are the plant's own.
            self.stalled = true;
            std::thread::sleep(STALL);
        }
        self.inner.sample(k, t)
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

/// The config conform flies: the defaults at the pace asked, for `ticks` ticks, no real-time
/// demands (a busy machine must not fail the controller for the plant's set-up).
pub fn conform_config(o: &ConformOptions) -> Result<Config> {
    let mut sets = vec![
        format!("lockstep.pace={}", if o.pace == Pace::Realtime { "realtime" } else { "free" }),
        format!("lockstep.startup_timeout_ms={}", o.startup.as_millis().max(1)),
        "realtime.sched_fifo=false".into(),
        "realtime.mlockall=false".into(),
    ];
    sets.push(format!("sim.duration={}", (o.ticks.max(2) - 1) as f64 * Config::default().sim.h));
    Ok(Config::load(None, &sets)?)
}

/// Runs the plant against the controller that joins `o.instance` and checks every rule.
pub fn conform(o: &ConformOptions) -> Result<ConformReport> {
    let cfg = conform_config(o)?;
    common::signals::install();
    let stop = || common::signals::received().is_some();
    let vehicle_info = VehicleInfo::from_config(&cfg);
    let mut rules = Vec::new();
    let mut link = match PlantLink::connect_plant(&o.instance, PROTOCOL_VERSION, &vehicle_info, o.startup, &stop) {
        Ok(l) => l,
        Err(e) => return Ok(refused_at_start(o, &e)),
    };
    let peer = link.peer_hello();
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
    let readers = link.vehicle_readers();
    rules.push(rule(
        "R2",
        "reads the vehicle description",
        readers >= 1,
        format!("{readers} reader(s) of quadstep/{}/vehicle when the data services opened", o.instance),
    ));
    let ticks = cfg.sim.ticks();
    let stall_at = ticks / 2;
    let mut v = StallingVehicle { inner: SimVehicle::new(&cfg), stall_at, stalled: false };
    let gauges = common::watch::LoopGauges::default();
    let granted = common::rt::Granted::default();
    let run = match clock_master::run(&mut link, &mut v, Params::from_config(&cfg), &cfg, &gauges, granted) {
        Ok(r) => r,
        Err(e) => match e {},
    };
    let after = after_stop(&mut link);
    rules.extend(judge_run(&cfg, &run, stall_at, &after));
    Ok(ConformReport { instance: o.instance.clone(), rules })
}

/// A controller that never completed the handshake: R1 fails with the reason.
fn refused_at_start(o: &ConformOptions, e: &TransportError) -> ConformReport {
    let why = common::run::error_chain(e);
    let mut rules = vec![rule("R1", "greeting: version and message sizes", false, why)];
    for (r, what) in RULES.iter().skip(1) {
        rules.push(RuleResult {
            rule: r,
            what,
            verdict: Verdict::NotApplicable,
            evidence: "not reached: no controller completed the handshake".into(),
        });
    }
    ConformReport { instance: o.instance.clone(), rules }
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
    commands: u64,
    stop_commands: u64,
    exited_in: Option<Duration>,
}

/// Watches the command stream and the controller's process for [`EXIT_WITHIN`] after STOP.
fn after_stop(link: &mut PlantLink) -> AfterStop {
    let start = Instant::now();
    let (mut commands, mut stop_commands) = (0, 0);
    let mut exited_in = None;
    while start.elapsed() < EXIT_WITHIN {
        while let Ok(Some(c)) = link.try_receive() {
            if c.header.flags & FLAG_STOP != 0 {
                stop_commands += 1;
            } else {
                commands += 1;
            }
        }
        if exited_in.is_none() && link.peer_liveness() == PeerLiveness::Dead {
            exited_in = Some(start.elapsed());
            break;
        }
        link.wait_event(Duration::from_millis(5));
    }
    AfterStop { commands, stop_commands, exited_in }
}

fn judge_run(cfg: &Config, run: &clock_master::MasterRun<()>, stall_at: u64, a: &AfterStop) -> Vec<RuleResult> {
    let r = &run.result;
    let rj = &r.rejected;
    let free = cfg.lockstep.pace == Pace::Free;
    let mut v = Vec::new();
    let answered = r.ending == Ending::Completed;
    let counts =
        format!("{} ticks: {} on time, {} missed, {} stale", r.ticks, r.on_time, r.deadline_misses, r.stale_commands);
    let r3 = if free {
        answered && r.on_time == r.ticks && r.stale_commands == 0
    } else {
        answered && r.stale_commands <= r.deadline_misses && r.on_time > 0
    };
    let flight = format!("RMSE x {:.4} m, z {:.4} m", r.metrics.rmse_x, r.metrics.rmse_z);
    v.push(rule("R3", RULES[2].1, r3, format!("{counts}; ending: {}; {flight}", r.ending)));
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
        let budget = cfg.lockstep.budget_us * 1000;
        let p99 = r.round_trip.p99;
        v.push(rule("R8", RULES[7].1, p99 <= budget, format!("round trip p99 {p99} ns, budget {budget} ns")));
    }
    let resumed = run.record.iter().skip(stall_at as usize).take(10).filter(|t| t.fresh()).count();
    let r9 = if free { resumed == 10 } else { resumed >= 1 };
    v.push(rule(
        "R9",
        RULES[8].1,
        r9 && answered,
        format!("{resumed} of the 10 ticks after the pause at tick {stall_at} answered"),
    ));
    let exited = a.exited_in.map_or("still running".to_string(), |d| format!("exited {} ms after", d.as_millis()));
    v.push(rule(
        "R10",
        RULES[9].1,
        a.commands == 0 && a.stop_commands == 0 && a.exited_in.is_some(),
        format!("{} command(s), {} STOP command(s) after STOP; {exited}", a.commands, a.stop_commands),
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
        };
        assert!(rep.passed());
        rep.rules[1].verdict = Verdict::Fail;
        assert!(!rep.passed() && rep.table().contains("FAIL"));
    }
}
