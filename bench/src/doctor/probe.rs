//! The measured probe of `quadstep doctor`: a cyclictest-style loop on each of the loop's cores
//! at once, with the loop's own real-time set-up, first with a plain sleep to each deadline, then
//! with the `deadline` wait's sleep-then-spin. It records the wake-up lateness (how long after
//! t_k = t0 + k·period the thread ran) and how many wakes came later than the budget.

use super::needs::LoopNeeds;
use common::config::{Config, RealtimeConfig};
use runtime::histogram::Percentiles;
use serde::Serialize;

/// What the probe measured.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct ProbeResult {
    /// Seconds each wait ran.
    pub duration_s: f64,
    /// SCHED_FIFO was granted on every core.
    pub sched_fifo: bool,
    /// mlockall was granted.
    pub mlockall: bool,
    /// Plain sleep to each deadline (what a blocking wait pays to wake).
    pub sleep: ModeResult,
    /// Sleep to the deadline − an adaptive margin, then spin (the `deadline` wait).
    pub deadline: ModeResult,
}

/// One wait, on each core.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct ModeResult {
    /// Per core.
    pub cores: Vec<CoreWake>,
}

/// One core's wake-ups.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct CoreWake {
    /// The core.
    pub core: usize,
    /// The thread was pinned to it (else pinning was refused: no such core, or the cpuset).
    pub pinned: bool,
    /// Wakes recorded.
    pub wakes: u64,
    /// Wakes later than the budget.
    pub past_budget: u64,
    /// Wake-up lateness percentiles (ns).
    pub wake: Percentiles,
}

/// Wakes later than `budget_ns` in `h` (the histogram's 3 significant digits: a wake within
/// 0.1 % of the budget may land on either side).
pub fn past(h: &runtime::histogram::LatencyHistogram, budget_ns: u64) -> u64 {
    h.inner().count_between(budget_ns.saturating_add(1), u64::MAX)
}

/// Runs the probe for `duration_s` per wait on the loop's cores, with `cfg`'s real-time set-up
/// (never `required`: a refused step is measured, not fatal).
pub fn run(cfg: &Config, need: &LoopNeeds, duration_s: f64) -> ProbeResult {
    let rt = RealtimeConfig { pin: true, required: false, ..cfg.realtime.clone() };
    let ticks = ((duration_s * 1e9) / need.period_ns.max(1) as f64).ceil().max(1.0) as u64;
    let margins = (cfg.lockstep.margin_min_us * 1000, cfg.lockstep.margin_max_us * 1000);
    let budget_ns = need.budget_us * 1000;
    let period_ns = need.period_ns;
    let threads: Vec<_> = need
        .distinct_cores()
        .into_iter()
        .map(|core| {
            let rt = rt.clone();
            std::thread::spawn(move || {
                let (sleep, _, g) = crate::benchmarks::micro::cyclic_on(&rt, core, ticks, period_ns, None);
                let (spin, _, _) = crate::benchmarks::micro::cyclic_on(&rt, core, ticks, period_ns, Some(margins));
                let wake = |h: &runtime::histogram::LatencyHistogram| {
                    let p = h.percentiles();
                    CoreWake { core, pinned: g.pinned, wakes: p.count, past_budget: past(h, budget_ns), wake: p }
                };
                (wake(&sleep), wake(&spin), g)
            })
        })
        .collect();
    let mut r = ProbeResult {
        duration_s: ticks as f64 * period_ns as f64 / 1e9,
        sched_fifo: true,
        mlockall: true,
        sleep: ModeResult { cores: Vec::new() },
        deadline: ModeResult { cores: Vec::new() },
    };
    for t in threads {
        match t.join() {
            Ok((a, b, g)) => {
                r.sched_fifo &= g.sched_fifo || !rt.sched_fifo;
                r.mlockall &= g.mlockall || !rt.mlockall;
                r.sleep.cores.push(a);
                r.deadline.cores.push(b);
            }
            // A probe thread cannot panic short of a bug; count that core as granting nothing.
            Err(_) => {
                r.sched_fifo = false;
                r.mlockall = false;
            }
        }
    }
    r
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn wakes_past_the_budget_are_counted_from_the_histogram() {
        let mut h = runtime::histogram::LatencyHistogram::new();
        for ns in [10, 1_000, 400_000, 499_000, 501_000, 600_000, 2_000_000, 30_000_000] {
            h.record(ns);
        }
        assert_eq!(past(&h, 500_000), 4);
        assert_eq!(past(&h, 1_000), 6);
        assert_eq!(past(&h, 50_000_000), 0);
    }

    #[test]
    fn the_probe_accounts_for_every_wake_on_each_core() {
        let mut cfg = Config::default();
        // Unprivileged settings, so the test changes nothing of the process it shares.
        cfg.realtime.sched_fifo = false;
        cfg.realtime.mlockall = false;
        let need = LoopNeeds::of(&cfg, Some([0, 0]));
        let r = run(&cfg, &need, 0.05);
        let ticks = 50;
        assert!((r.duration_s - 0.05).abs() < 1e-9, "{}", r.duration_s);
        for m in [&r.sleep, &r.deadline] {
            assert_eq!(m.cores.len(), 1, "one core asked for");
            let c = &m.cores[0];
            assert_eq!(c.core, 0);
            assert!(c.pinned, "core 0 always exists");
            assert_eq!(c.wakes, ticks, "every deadline is one wake");
            assert!(c.past_budget <= c.wakes);
            let w = c.wake;
            assert!(w.p50 <= w.p99 && w.p99 <= w.p999 && w.p999 <= w.max, "{w:?}");
        }
        assert!(r.sched_fifo && r.mlockall, "not asked for counts as granted");
    }
}
