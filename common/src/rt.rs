//! Real-time set-up and clocks shared by both processes: CLOCK_MONOTONIC,
//! absolute-deadline sleeping, core pinning, SCHED_FIFO, mlockall, timer
//! slack, pre-faulting; and the preallocated latency histograms.

use serde::{Deserialize, Serialize};

/// CLOCK_MONOTONIC in ns.
#[inline]
pub fn now_ns() -> u64 {
    let mut ts = libc::timespec { tv_sec: 0, tv_nsec: 0 };
    // SAFETY: `ts` is a valid out-pointer; CLOCK_MONOTONIC always exists on Linux.
    unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}

/// Sleeps until the absolute CLOCK_MONOTONIC time `deadline_ns` (TIMER_ABSTIME: no drift).
#[inline]
pub fn sleep_until(deadline_ns: u64) {
    let ts = libc::timespec {
        tv_sec: (deadline_ns / 1_000_000_000) as libc::time_t,
        tv_nsec: (deadline_ns % 1_000_000_000) as libc::c_long,
    };
    loop {
        // SAFETY: valid timespec; a null remainder is allowed with TIMER_ABSTIME.
        let r = unsafe { libc::clock_nanosleep(libc::CLOCK_MONOTONIC, libc::TIMER_ABSTIME, &ts, std::ptr::null_mut()) };
        if r != libc::EINTR {
            return;
        }
    }
}

/// One step of the real-time set-up and whether it was granted.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, Default)]
pub struct Granted {
    /// Pinned to the requested core.
    pub pinned: bool,
    /// SCHED_FIFO granted.
    pub sched_fifo: bool,
    /// mlockall granted.
    pub mlockall: bool,
    /// Timer slack set to 1 ns.
    pub timer_slack: bool,
    /// The core asked for, if pinning was requested.
    pub core: Option<usize>,
    /// One line per step: what was asked and what happened.
    pub notes: Vec<String>,
}

/// Error when a `required` real-time step is refused.
#[derive(Debug, thiserror::Error)]
#[error("real-time set-up refused and realtime.required = true: {0}")]
pub struct RealtimeRefused(pub String);

/// Applies the real-time set-up for `core`, reporting each step; fails only when `required`.
pub fn setup(cfg: &crate::config::RealtimeConfig, core: usize) -> Result<Granted, RealtimeRefused> {
    let mut g = Granted::default();
    let mut refused = Vec::new();
    if cfg.pin {
        g.core = Some(core);
        // sched_setaffinity with just this core, not core_affinity's lookup: that one lists only
        // the cores of the current mask, so a child of a pinned parent could never move.
        let n = core_affinity::get_core_ids().map_or(0, |v| v.len()).max(num_cpus_online());
        if core >= n.max(1) {
            refused.push(format!("pin to core {core}: no such core (have {n})"));
        } else {
            // SAFETY: a zeroed cpu_set_t is valid; CPU_SET stays in bounds (core < CPU_SETSIZE checked by n).
            let ok = unsafe {
                let mut set: libc::cpu_set_t = std::mem::zeroed();
                libc::CPU_SET(core, &mut set);
                libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set) == 0
            };
            if ok {
                g.pinned = true;
                g.notes.push(format!("pinned to core {core}: granted"));
            } else {
                refused.push(format!("pin to core {core}: refused ({})", std::io::Error::last_os_error()));
            }
        }
    }
    // SAFETY: plain syscalls on the current thread/process with valid arguments.
    unsafe {
        if libc::prctl(libc::PR_SET_TIMERSLACK, 1 as libc::c_ulong, 0, 0, 0) == 0 {
            g.timer_slack = true;
            g.notes.push("timer slack 1 ns: granted".into());
        } else {
            g.notes.push("timer slack 1 ns: refused".into());
        }
        if cfg.mlockall {
            if libc::mlockall(libc::MCL_CURRENT | libc::MCL_FUTURE) == 0 {
                g.mlockall = true;
                g.notes.push("mlockall: granted".into());
            } else {
                refused.push(format!("mlockall: refused ({})", std::io::Error::last_os_error()));
            }
        }
        if cfg.sched_fifo {
            let p = libc::sched_param { sched_priority: cfg.priority };
            if libc::sched_setscheduler(0, libc::SCHED_FIFO, &p) == 0 {
                g.sched_fifo = true;
                g.notes.push(format!("SCHED_FIFO priority {}: granted", cfg.priority));
            } else {
                refused.push(format!(
                    "SCHED_FIFO priority {}: refused ({})",
                    cfg.priority,
                    std::io::Error::last_os_error()
                ));
            }
        }
    }
    prefault_stack();
    g.notes.extend(refused.iter().cloned());
    if cfg.required && !refused.is_empty() {
        return Err(RealtimeRefused(refused.join("; ")));
    }
    Ok(g)
}

/// Touches every page of a vector's spare capacity so that filling it in the tick loop
/// never page-faults (mlockall covers this too, but is not always granted).
pub fn prefault<T: Copy + Default>(v: &mut Vec<T>) {
    let cap = v.capacity();
    v.resize(cap, T::default());
    v.clear();
}

/// Number of online CPUs.
fn num_cpus_online() -> usize {
    // SAFETY: sysconf has no preconditions.
    let n = unsafe { libc::sysconf(libc::_SC_NPROCESSORS_ONLN) };
    if n > 0 {
        (n as usize).min(libc::CPU_SETSIZE as usize)
    } else {
        1
    }
}

/// Touches 256 KiB of stack so the tick never page-faults on it.
#[inline(never)]
pub fn prefault_stack() {
    let mut buf = [0u8; 256 * 1024];
    for i in (0..buf.len()).step_by(4096) {
        // SAFETY: in-bounds volatile write to a local buffer.
        unsafe { std::ptr::write_volatile(buf.as_mut_ptr().add(i), 1) };
    }
    std::hint::black_box(&buf);
}

/// A latency histogram: ns resolution, 3 significant digits, 1 ns – 100 s, preallocated.
#[derive(Debug, Clone)]
pub struct LatencyHistogram {
    h: hdrhistogram::Histogram<u64>,
}

/// Percentiles of one histogram (ns).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
pub struct Percentiles {
    /// Number of values recorded.
    pub count: u64,
    /// Median.
    pub p50: u64,
    /// 90th percentile.
    pub p90: u64,
    /// 99th percentile.
    pub p99: u64,
    /// 99.9th percentile.
    pub p999: u64,
    /// Maximum.
    pub max: u64,
}

impl Default for LatencyHistogram {
    fn default() -> Self {
        Self::new()
    }
}

impl LatencyHistogram {
    /// A preallocated histogram; recording never allocates.
    pub fn new() -> Self {
        // Invariant: these bounds (1 ≤ low, high ≥ 2·low, sigfig 3) are always valid.
        let h = hdrhistogram::Histogram::new_with_bounds(1, 100_000_000_000, 3).expect("valid histogram bounds");
        Self { h }
    }

    /// Records one value in ns (clamped into the histogram's range).
    #[inline]
    pub fn record(&mut self, ns: u64) {
        self.h.saturating_record(ns.max(1));
    }

    /// The percentiles.
    pub fn percentiles(&self) -> Percentiles {
        let q = |p: f64| if self.h.is_empty() { 0 } else { self.h.value_at_quantile(p) };
        Percentiles {
            count: self.h.len(),
            p50: q(0.5),
            p90: q(0.9),
            p99: q(0.99),
            p999: q(0.999),
            max: if self.h.is_empty() { 0 } else { self.h.max() },
        }
    }

    /// Writes HdrHistogram's percentile-distribution text (the 4-column `.hgrm` format its
    /// plotter reads), values in µs.
    pub fn write_hgrm(&self, path: &std::path::Path) -> std::io::Result<()> {
        std::fs::write(path, self.hgrm_text())
    }

    /// The `.hgrm` text, values in µs (ns / 1000).
    pub fn hgrm_text(&self) -> String {
        let mut s = String::from("       Value     Percentile TotalCount 1/(1-Percentile)\n\n");
        let mut total = 0u64;
        if !self.h.is_empty() {
            for v in self.h.iter_quantiles(5) {
                total += v.count_since_last_iteration();
                let q = v.quantile_iterated_to();
                let inv = if q < 1.0 { format!("{:14.2}", 1.0 / (1.0 - q)) } else { String::new() };
                s.push_str(&format!(
                    "{:12.3} {:2.12} {:10} {}\n",
                    v.value_iterated_to() as f64 / 1000.0,
                    q,
                    total,
                    inv
                ));
            }
        }
        let (mean, sd, max) = if self.h.is_empty() {
            (0.0, 0.0, 0.0)
        } else {
            (self.h.mean() / 1000.0, self.h.stdev() / 1000.0, self.h.max() as f64 / 1000.0)
        };
        s.push_str(&format!("#[Mean    = {mean:12.3}, StdDeviation   = {sd:12.3}]\n"));
        s.push_str(&format!("#[Max     = {max:12.3}, Total count    = {:12}]\n", self.h.len()));
        s.push_str(&format!(
            "#[Buckets = {:12}, SubBuckets     = {:12}]\n",
            self.h.buckets(),
            self.h.distinct_values()
        ));
        s
    }

    /// The underlying histogram.
    pub fn inner(&self) -> &hdrhistogram::Histogram<u64> {
        &self.h
    }
}

/// Peak resident set size of this process (VmHWM), KiB.
pub fn peak_rss_kib() -> Option<u64> {
    let s = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = s.lines().find(|l| l.starts_with("VmHWM:"))?;
    line.split_whitespace().nth(1)?.parse().ok()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn clock_is_monotonic_and_sleep_reaches_the_deadline() {
        let a = now_ns();
        let d = a + 2_000_000;
        sleep_until(d);
        assert!(now_ns() >= d);
    }

    #[test]
    fn histogram_percentiles() {
        let mut h = LatencyHistogram::new();
        for v in 1..=1000u64 {
            h.record(v * 1000);
        }
        let p = h.percentiles();
        assert_eq!(p.count, 1000);
        assert!((p.p50 as f64 / 500_000.0 - 1.0).abs() < 0.01, "{p:?}");
        assert!(p.max >= 1_000_000 && p.max < 1_002_000);
        let t = h.hgrm_text();
        let rows: Vec<Vec<f64>> = t
            .lines()
            .skip(2)
            .take_while(|l| !l.starts_with('#'))
            .map(|l| l.split_whitespace().map(|x| x.parse().unwrap()).collect())
            .collect();
        assert!(rows.len() > 10 && rows.iter().all(|r| r.len() >= 3));
        assert_eq!(rows.last().unwrap()[2], 1000.0);
        assert!(t.contains("Total count    =         1000"));
    }
}
