//! Real-time set-up and clocks shared by both processes: CLOCK_MONOTONIC,
//! absolute-deadline sleeping, core pinning, SCHED_FIFO, mlockall, timer
//! slack, pre-faulting, memory and page faults. The latency histograms are [`crate::histogram`].

use common::config::MarginRule;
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

/// CPU time of the calling thread in ns (CLOCK_THREAD_CPUTIME_ID).
#[inline]
pub fn thread_cpu_ns() -> u64 {
    let mut ts = libc::timespec { tv_sec: 0, tv_nsec: 0 };
    // SAFETY: `ts` is a valid out-pointer; the thread CPU clock always exists on Linux.
    unsafe { libc::clock_gettime(libc::CLOCK_THREAD_CPUTIME_ID, &mut ts) };
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}

/// Wakes the `quantile` margin rule looks back on.
const MARGIN_WINDOW: usize = 1024;
/// Width of one lateness bucket of the `quantile` rule (ns); the last bucket takes all later.
const MARGIN_BUCKET_NS: u64 = 2_000;
/// Lateness buckets of the `quantile` rule (2 µs each: up to 512 µs).
const MARGIN_BUCKETS: usize = 256;
/// Wakes seen before the `quantile` rule leaves its starting margin (the top).
const MARGIN_WARMUP: usize = 64;

/// The margin of a deadline-aware wait: a sleep ends this long before the due time and the
/// rest is spun. It adapts to the measured wake-up lateness of the sleeps, inside
/// [`min_ns`, `max_ns`], by its [`MarginRule`]:
/// - `peak`: up at once to twice a late wake, down by 1/256 a wake (halved in ~180 wakes);
/// - `quantile`: 1.25 × the 99.5th percentile of the last 1024 wakes (a histogram of 2 µs
///   buckets and a ring of the wakes in it: fixed arrays, no allocation, one pass of 256
///   buckets a wake).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct WakeMargin {
    cur_ns: u64,
    min_ns: u64,
    max_ns: u64,
    rule: MarginRule,
    counts: [u16; MARGIN_BUCKETS],
    ring: [u8; MARGIN_WINDOW],
    at: usize,
    seen: usize,
}

impl WakeMargin {
    /// A `peak`-rule margin between `min_ns` and `max_ns` (swapped if given the wrong way
    /// round), starting at the top.
    pub fn new(min_ns: u64, max_ns: u64) -> Self {
        Self::with_rule(min_ns, max_ns, MarginRule::Peak)
    }

    /// A margin by `rule` between `min_ns` and `max_ns`, starting at the top.
    pub fn with_rule(min_ns: u64, max_ns: u64, rule: MarginRule) -> Self {
        let (min_ns, max_ns) = (min_ns.min(max_ns), min_ns.max(max_ns));
        Self {
            cur_ns: max_ns,
            min_ns,
            max_ns,
            rule,
            counts: [0; MARGIN_BUCKETS],
            ring: [0; MARGIN_WINDOW],
            at: 0,
            seen: 0,
        }
    }

    /// The margin now (ns).
    #[inline]
    pub fn ns(&self) -> u64 {
        self.cur_ns
    }

    /// Takes the lateness of one sleep's wake-up (ns past the time it asked for).
    #[inline]
    pub fn observe(&mut self, late_ns: u64) {
        match self.rule {
            MarginRule::Peak => {
                let up = late_ns.saturating_mul(2);
                let down = self.cur_ns.saturating_sub((self.cur_ns / 256).max(1));
                self.cur_ns = up.max(down).clamp(self.min_ns, self.max_ns);
            }
            MarginRule::Quantile => self.observe_quantile(late_ns),
        }
    }

    /// The `quantile` rule's step.
    #[inline]
    fn observe_quantile(&mut self, late_ns: u64) {
        // Invariant: the bucket index is below MARGIN_BUCKETS = 256, so it fits a u8.
        let b = (late_ns / MARGIN_BUCKET_NS).min(MARGIN_BUCKETS as u64 - 1) as u8;
        if self.seen == MARGIN_WINDOW {
            let old = self.ring[self.at] as usize;
            self.counts[old] = self.counts[old].saturating_sub(1);
        } else {
            self.seen += 1;
        }
        self.ring[self.at] = b;
        self.counts[b as usize] += 1;
        self.at = (self.at + 1) % MARGIN_WINDOW;
        if self.seen < MARGIN_WARMUP {
            return;
        }
        // The bucket holding the 99.5th percentile: from the top, the first bucket at which more
        // than 0.5 % of the wakes are counted.
        let allowed = self.seen / 200;
        let mut above = 0usize;
        let mut q = 0usize;
        for i in (0..MARGIN_BUCKETS).rev() {
            above += self.counts[i] as usize;
            if above > allowed {
                q = i;
                break;
            }
        }
        let q_ns = (q as u64 + 1) * MARGIN_BUCKET_NS;
        self.cur_ns = (q_ns + q_ns / 4).clamp(self.min_ns, self.max_ns);
    }

    /// Sleeps until `due` − margin, adapts, then spins to `due`; returns the time it returned
    /// (never before `due`).
    #[inline]
    pub fn sleep_then_spin(&mut self, due: u64) -> u64 {
        let wake_at = due.saturating_sub(self.cur_ns);
        let mut now = now_ns();
        if now < wake_at {
            sleep_until(wake_at);
            now = now_ns();
            self.observe(now.saturating_sub(wake_at));
        }
        while now < due {
            std::hint::spin_loop();
            now = now_ns();
        }
        now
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
    /// `/dev/cpu_dma_latency` held at 0 µs (idle cores poll).
    #[serde(default)]
    pub cpu_dma_latency: bool,
    /// The core asked for, if pinning was requested.
    pub core: Option<usize>,
    /// SCHED_FIFO was asked for (`realtime.sched_fifo`); not asked, it is off, not refused.
    /// A result file without it (an older build's, a foreign process's) reads as asked.
    #[serde(default = "asked")]
    pub sched_fifo_asked: bool,
    /// mlockall was asked for (`realtime.mlockall`); read as [`Granted::sched_fifo_asked`].
    #[serde(default = "asked")]
    pub mlockall_asked: bool,
    /// One line per step: what was asked and what happened.
    pub notes: Vec<String>,
}

/// What a result file that does not say whether a step was asked is read as: asked.
fn asked() -> bool {
    true
}

/// Error when a `required` real-time step is refused.
#[derive(Debug, thiserror::Error)]
#[error("real-time set-up refused and realtime.required = true: {0}")]
pub struct RealtimeRefused(pub String);

/// Applies the real-time set-up for `core`, reporting each step; fails only when `required`.
pub fn setup(cfg: &common::config::RealtimeConfig, core: usize) -> Result<Granted, RealtimeRefused> {
    let mut g = Granted { sched_fifo_asked: cfg.sched_fifo, mlockall_asked: cfg.mlockall, ..Granted::default() };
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
            // MCL_ONFAULT (Linux 4.4): a page is locked when first touched, not every page mapped.
            // Without it the whole binary (15 MB of text, Zenoh's included, mostly never run) and
            // every mapping made later were made resident and locked: 30 MiB a process. What the
            // loop touches is touched before it (prefault, the warm-up ticks), and the loop's own
            // page faults are counted (`page_faults_in_loop`). An older kernel, or
            // `lock_on_fault = false`: every mapped page, as before.
            if cfg.lock_on_fault && libc::mlockall(libc::MCL_CURRENT | libc::MCL_FUTURE | libc::MCL_ONFAULT) == 0 {
                g.mlockall = true;
                g.notes.push("mlockall (pages locked as touched, MCL_ONFAULT): granted".into());
            } else if libc::mlockall(libc::MCL_CURRENT | libc::MCL_FUTURE) == 0 {
                g.mlockall = true;
                let how = if cfg.lock_on_fault { "MCL_ONFAULT refused: " } else { "" };
                g.notes.push(format!("mlockall: granted ({how}every mapped page locked)"));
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
    if cfg.cpu_dma_latency {
        match hold_cpu_dma_latency() {
            Ok(()) => {
                g.cpu_dma_latency = true;
                g.notes.push("cpu_dma_latency 0 µs (idle cores poll, not halt): granted".into());
            }
            // Best effort, outside `required`: the device is root's alone on most systems, and a
            // loop without it still runs (its wake-ups are later on a host whose idle cores halt).
            Err(e) => g.notes.push(format!("cpu_dma_latency 0 µs: refused ({e})")),
        }
    }
    prefault_stack();
    g.notes.extend(refused.iter().cloned());
    if cfg.required && !refused.is_empty() {
        return Err(RealtimeRefused(refused.join("; ")));
    }
    Ok(g)
}

/// This process's PM QoS request: the open `/dev/cpu_dma_latency`, for as long as it is held.
static CPU_DMA_LATENCY: std::sync::Mutex<Option<std::fs::File>> = std::sync::Mutex::new(None);

/// Asks the kernel for an idle exit latency of 0 µs on every core (PM QoS): the request lasts while
/// the file stays open, here until [`release_cpu_dma_latency`] or the process ends. Held already:
/// nothing to do. Called at set-up (by [`setup`]), never on the tick path.
pub fn hold_cpu_dma_latency() -> std::io::Result<()> {
    use std::io::Write;
    let mut held = CPU_DMA_LATENCY.lock().unwrap_or_else(|p| p.into_inner());
    if held.is_none() {
        let mut f = std::fs::OpenOptions::new().write(true).open("/dev/cpu_dma_latency")?;
        // The kernel reads a native-endian i32 of microseconds.
        f.write_all(&0i32.to_ne_bytes())?;
        *held = Some(f);
    }
    Ok(())
}

/// Gives back the PM QoS request of [`setup`] (idle cores halt again); true if one was held.
pub fn release_cpu_dma_latency() -> bool {
    CPU_DMA_LATENCY.lock().unwrap_or_else(|p| p.into_inner()).take().is_some()
}

/// Puts the calling thread back on the normal policy (SCHED_OTHER) and every online core: for a
/// thread beside the loop (the watcher, a transport's runtime) started after [`setup`], which would
/// otherwise inherit the loop's SCHED_FIFO and its one core and compete with the tick there (or,
/// under a spinning loop of equal priority, never run). Returns whether both calls were granted.
pub fn leave_real_time() -> bool {
    let n = num_cpus_online().clamp(1, libc::CPU_SETSIZE as usize);
    // SAFETY: a zeroed cpu_set_t and sched_param are valid; CPU_SET stays below CPU_SETSIZE (clamped).
    unsafe {
        let mut set: libc::cpu_set_t = std::mem::zeroed();
        for c in 0..n {
            libc::CPU_SET(c, &mut set);
        }
        let pinned = libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set) == 0;
        let p = libc::sched_param { sched_priority: 0 };
        pinned & (libc::sched_setscheduler(0, libc::SCHED_OTHER, &p) == 0)
    }
}

/// The calling thread's SCHED_FIFO priority, if it runs under SCHED_FIFO.
pub fn fifo_priority() -> Option<i32> {
    // SAFETY: plain queries of the calling thread (pid 0) into a valid sched_param.
    unsafe {
        if libc::sched_getscheduler(0) != libc::SCHED_FIFO {
            return None;
        }
        let mut p = libc::sched_param { sched_priority: 0 };
        (libc::sched_getparam(0, &mut p) == 0).then_some(p.sched_priority)
    }
}

/// Puts the calling thread on SCHED_FIFO at `priority` (1–99); returns whether it was granted.
pub fn set_fifo(priority: i32) -> bool {
    let p = libc::sched_param { sched_priority: priority.clamp(1, 99) };
    // SAFETY: a valid sched_param for the calling thread.
    unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO, &p) == 0 }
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

/// This process's memory as the kernel counts it (`/proc/self/status`), KiB each.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
pub struct Memory {
    /// Peak resident set size (VmHWM).
    pub peak_rss_kib: Option<u64>,
    /// Resident set size now (VmRSS).
    pub rss_kib: Option<u64>,
    /// Resident and locked now: the `Rss` of the mappings /proc/self/smaps flags `lo` (locked),
    /// the pages mlockall holds. (VmLck counts the address space under the lock, touched or not,
    /// and smaps' `Locked:` splits shared pages among their sharers.)
    pub locked_kib: Option<u64>,
}

/// The resident KiB of the locked mappings of an smaps text (each mapping's `Rss:` line comes
/// before its `VmFlags:` line).
fn locked_resident_kib(smaps: &str) -> Option<u64> {
    let (mut total, mut rss, mut seen) = (0u64, 0u64, false);
    for line in smaps.lines() {
        if let Some(v) = line.strip_prefix("Rss:") {
            rss = v.split_whitespace().next()?.parse().ok()?;
        } else if let Some(flags) = line.strip_prefix("VmFlags:") {
            seen = true;
            if flags.split_whitespace().any(|f| f == "lo") {
                total += rss;
            }
            rss = 0;
        }
    }
    seen.then_some(total)
}

/// Reads [`Memory`] now (each field `None` where /proc does not say).
pub fn memory() -> Memory {
    let field = |file: &str, name: &str| -> Option<u64> {
        let s = std::fs::read_to_string(file).ok()?;
        let line = s.lines().find(|l| l.starts_with(name))?;
        line.split_whitespace().nth(1)?.parse().ok()
    };
    let status = "/proc/self/status";
    Memory {
        peak_rss_kib: field(status, "VmHWM:"),
        rss_kib: field(status, "VmRSS:"),
        locked_kib: std::fs::read_to_string("/proc/self/smaps").ok().and_then(|s| locked_resident_kib(&s)),
    }
}

/// Page faults (minor and major) of the calling thread so far (getrusage RUSAGE_THREAD; 0 if refused).
pub fn thread_page_faults() -> u64 {
    // SAFETY: a zeroed rusage is valid and getrusage only writes it.
    unsafe {
        let mut u: libc::rusage = std::mem::zeroed();
        if libc::getrusage(libc::RUSAGE_THREAD, &mut u) == 0 {
            (u.ru_minflt as u64).saturating_add(u.ru_majflt as u64)
        } else {
            0
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_step_not_asked_is_off_and_an_older_result_file_reads_as_asked() {
        let cfg = common::config::RealtimeConfig {
            sched_fifo: false,
            mlockall: false,
            pin: false,
            cpu_dma_latency: false,
            ..Default::default()
        };
        let g = setup(&cfg, 0).unwrap();
        assert!(!g.sched_fifo_asked && !g.mlockall_asked && !g.sched_fifo && !g.mlockall);
        let mut old = serde_json::to_value(&g).unwrap();
        let o = old.as_object_mut().unwrap();
        o.remove("sched_fifo_asked");
        o.remove("mlockall_asked");
        let back: Granted = serde_json::from_value(old).unwrap();
        assert!(back.sched_fifo_asked && back.mlockall_asked, "without the fields: asked, so refused if not granted");
    }

    #[test]
    fn the_pm_qos_request_stays_open_until_released() {
        // The only test of this binary that touches the request (setup holds it too): no race.
        let open = || {
            std::fs::read_dir("/proc/self/fd")
                .unwrap()
                .filter_map(|e| std::fs::read_link(e.ok()?.path()).ok())
                .any(|p| p == std::path::Path::new("/dev/cpu_dma_latency"))
        };
        match hold_cpu_dma_latency() {
            Ok(()) => {
                assert!(open(), "held: the device stays open");
                assert!(hold_cpu_dma_latency().is_ok(), "held twice: nothing more to do");
                assert_eq!(
                    std::fs::read_dir("/proc/self/fd")
                        .unwrap()
                        .filter_map(|e| std::fs::read_link(e.ok()?.path()).ok())
                        .filter(|p| p == std::path::Path::new("/dev/cpu_dma_latency"))
                        .count(),
                    1,
                    "one request"
                );
                assert!(release_cpu_dma_latency());
                assert!(!open(), "released: closed, idle cores may halt again");
                assert!(!release_cpu_dma_latency(), "nothing left to release");
            }
            // Not root (or no PM QoS): refused by the kernel, reported, never held.
            Err(e) => {
                assert!(matches!(e.kind(), std::io::ErrorKind::PermissionDenied | std::io::ErrorKind::NotFound), "{e}");
                assert!(!open() && !release_cpu_dma_latency());
            }
        }
    }

    #[test]
    fn locked_memory_is_the_resident_part_of_the_locked_mappings_only() {
        let smaps =
            "00400000-00500000 r-xp 00000000 08:01 1 /bin/x\nSize: 1024 kB\nRss: 300 kB\nVmFlags: rd ex mr mw me lo\n\
                     00600000-00700000 rw-p 00000000 00:00 0\nSize: 1024 kB\nRss: 40 kB\nVmFlags: rd wr mr mw me ac\n\
                     7f000000-7f100000 rw-s 00000000 00:05 2 /dev/shm/iox\nRss: 12 kB\nVmFlags: rd wr sh lo\n";
        assert_eq!(locked_resident_kib(smaps), Some(312));
        assert_eq!(locked_resident_kib("garbage"), None, "no mapping at all is not 0 KiB locked");
        // This process: whatever it is, the locked resident part is at most the resident set.
        let m = memory();
        if let (Some(l), Some(r)) = (m.locked_kib, m.rss_kib) {
            assert!(l <= r, "{m:?}");
        }
    }

    #[test]
    fn the_wake_margin_stays_in_its_bounds_grows_at_once_and_shrinks_slowly() {
        let mut m = WakeMargin::new(30_000, 300_000);
        assert_eq!(m.ns(), 300_000, "starts cautious");
        for _ in 0..100_000 {
            m.observe(0);
        }
        assert_eq!(m.ns(), 30_000, "on time for long: the floor");
        m.observe(70_000);
        assert_eq!(m.ns(), 140_000, "a late wake: twice it, at once");
        m.observe(0);
        assert_eq!(m.ns(), 140_000 - 140_000 / 256, "then down by 1/256 a wake");
        m.observe(u64::MAX);
        assert_eq!(m.ns(), 300_000, "never above the ceiling");
        let mut r = WakeMargin::new(9, 3);
        assert_eq!(r.ns(), 9, "bounds given the wrong way round: 3 to 9, starting at 9");
        for _ in 0..100 {
            r.observe(1);
        }
        assert_eq!(r.ns(), 3, "and down to 3, even in steps smaller than 1/256");
    }

    #[test]
    fn the_quantile_margin_covers_all_but_the_rarest_wakes_and_forgets_them() {
        let mut m = WakeMargin::with_rule(30_000, 300_000, MarginRule::Quantile);
        for _ in 0..63 {
            m.observe(0);
        }
        assert_eq!(m.ns(), 300_000, "starts cautious, until 64 wakes are seen");
        m.observe(0);
        assert_eq!(m.ns(), 30_000, "on time: the floor");
        // Wakes 10–12 µs late, one in 400 (0.25 %) 200 µs late: the 99.5th percentile is 12 µs.
        let rare = |i: u64| if i.is_multiple_of(400) { 200_000 } else { 10_000 + i % 3 * 1000 };
        for i in 0..1024u64 {
            m.observe(rare(i));
        }
        assert_eq!(m.ns(), 30_000, "0.25 % of wakes 200 µs late do not lift a margin whose floor covers the rest");
        let mut m = WakeMargin::with_rule(1_000, 300_000, MarginRule::Quantile);
        for i in 0..1024u64 {
            m.observe(rare(i));
        }
        // The 12 µs bucket is [12, 14) µs: its top, 14 µs, × 1.25.
        assert_eq!(m.ns(), 17_500, "1.25 × the top of the 99.5th percentile's bucket");
        // 2 % of the wakes late is more than 0.5 %: covered.
        for i in 0..1024u64 {
            m.observe(if i.is_multiple_of(50) { 100_000 } else { 10_000 });
        }
        assert_eq!(m.ns(), 127_500, "2 % late: covered ((100 + 2) µs × 1.25)");
        // And after 1024 on-time wakes the late ones have left the window.
        for _ in 0..1024 {
            m.observe(0);
        }
        assert_eq!(m.ns(), 2_500, "forgotten");
        for _ in 0..1024 {
            m.observe(u64::MAX);
        }
        assert_eq!(m.ns(), 300_000, "never above the ceiling");
    }

    #[test]
    fn sleep_then_spin_never_returns_before_the_due_time() {
        let mut m = WakeMargin::new(20_000, 200_000);
        for i in 0..50 {
            let due = now_ns() + 300_000 + i * 1000;
            let back = m.sleep_then_spin(due);
            assert!(back >= due && now_ns() >= due, "returned {back} before {due}");
        }
        // A due time in the past returns at once, without sleeping.
        let past = now_ns() - 1;
        assert!(m.sleep_then_spin(past) >= past);
        assert!((20_000..=200_000).contains(&m.ns()));
    }

    #[test]
    fn thread_cpu_time_advances_with_work_and_not_with_sleep() {
        let a = thread_cpu_ns();
        let mut x = 0u64;
        for i in 0..2_000_000u64 {
            x = x.wrapping_add(std::hint::black_box(i));
        }
        std::hint::black_box(x);
        let b = thread_cpu_ns();
        assert!(b > a, "work costs CPU time");
        std::thread::sleep(std::time::Duration::from_millis(20));
        let c = thread_cpu_ns();
        assert!(c - b < 20_000_000, "a sleep of 20 ms is not 20 ms of CPU: {} ns", c - b);
    }

    #[test]
    fn clock_is_monotonic_and_sleep_reaches_the_deadline() {
        let a = now_ns();
        let d = a + 2_000_000;
        sleep_until(d);
        assert!(now_ns() >= d);
    }
}
