//! The in-process flight (`quadstep bench`'s `in_process` figure) flown again and again: for
//! `perf record` and for before/after comparisons of the tick's own work.
//!
//! `cargo bench -p bench --bench inproc [-- FLIGHTS]` (default 40): one AIBC flight of the default
//! config per run; prints the median ticks/s with its min–max.

use common::config::Config;
use runtime::realtime::now_ns;

fn main() {
    let flights: usize = std::env::args().skip(1).find_map(|a| a.parse().ok()).unwrap_or(40).max(1);
    let mut cfg = Config::default();
    if let Some(d) = std::env::var("QS_DURATION").ok().and_then(|v| v.parse().ok()) {
        cfg.sim.duration = d;
    }
    let mut rates = Vec::with_capacity(flights);
    for _ in 0..flights {
        let t0 = now_ns();
        let (ticks, _) = bench::benchmarks::micro::in_process(&cfg).expect("the default config flies");
        let wall = now_ns() - t0;
        rates.push(ticks as f64 * 1e9 / wall as f64);
    }
    rates.sort_by(f64::total_cmp);
    let (lo, mid, hi) = (rates[0], rates[rates.len() / 2], rates[rates.len() - 1]);
    println!("in_process: {flights} flights, median {mid:.0} ticks/s (min–max {lo:.0}–{hi:.0})");
}
