//! A non-real-time watcher beside a loop: the loop stores a few counters in atomics (relaxed
//! stores, no lock, no allocation, no I/O) and a thread of its own reads them every 10 ms and
//! says on stderr what a person at the terminal must know while it happens, e.g. that every
//! command is being rejected. The tick path never prints; the watcher never touches the loop.

use std::sync::atomic::{AtomicBool, AtomicU64, Ordering::Relaxed};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::Duration;

use crate::outcome::Rejections;
use crate::realtime::now_ns;
use common::judge::Verdict;

/// The counters a clock master shares with its watcher.
#[derive(Debug, Default)]
pub struct LoopGauges {
    /// The tick being waited for.
    pub tick: AtomicU64,
    /// CLOCK_MONOTONIC of the last accepted command (or the loop's start).
    pub last_valid_ns: AtomicU64,
    /// Rejections by reason: non-finite, out of range, future tick, wrong version, before sample.
    pub rejected: [AtomicU64; 5],
    stop: AtomicBool,
    ready: AtomicBool,
}

impl LoopGauges {
    /// Notes a rejected verdict (the loop counts it in its own [`Rejections`] too).
    #[inline]
    pub fn rejected(&self, v: Verdict) {
        let i = match v {
            Verdict::NonFinite => 0,
            Verdict::OutOfRange => 1,
            Verdict::FutureTick => 2,
            Verdict::WrongVersion => 3,
            Verdict::BeforeSample => 4,
            Verdict::Accept | Verdict::Stale | Verdict::PeerStop => return,
        };
        self.rejected[i].fetch_add(1, Relaxed);
    }

    /// Notes an accepted command at `now`.
    #[inline]
    pub fn accepted(&self, now: u64) {
        self.last_valid_ns.store(now, Relaxed);
    }

    fn snapshot(&self) -> Rejections {
        let r = |i: usize| self.rejected[i].load(Relaxed);
        Rejections { non_finite: r(0), out_of_range: r(1), future_tick: r(2), wrong_version: r(3), before_sample: r(4) }
    }
}

/// Names the non-zero reasons of a rejection count, e.g. `out_of_range 12, before_sample 3`.
pub fn reasons(r: &Rejections) -> String {
    let all = [
        ("non_finite", r.non_finite),
        ("out_of_range", r.out_of_range),
        ("future_tick", r.future_tick),
        ("wrong_version", r.wrong_version),
        ("before_sample", r.before_sample),
    ];
    let v: Vec<String> = all.iter().filter(|(_, n)| *n > 0).map(|(k, n)| format!("{k} {n}")).collect();
    v.join(", ")
}

/// The watcher thread; stops (and is joined) on drop.
pub struct Watcher {
    gauges: Arc<LoopGauges>,
    thread: Option<JoinHandle<()>>,
}

impl Watcher {
    /// Starts watching: when no command has been valid for `quiet_ms` while some were rejected,
    /// prints one line on stderr naming the tick, the reasons and the counts, then again at most
    /// once a second while it lasts. `who` prefixes the line (the process name).
    pub fn start(who: &'static str, gauges: Arc<LoopGauges>, quiet_ms: u64) -> Self {
        Self::start_with_progress(who, gauges, quiet_ms, None)
    }

    /// As [`Watcher::start`], and when stderr is a terminal, a progress line (tick of `total`)
    /// redrawn twice a second.
    pub fn start_with_progress(who: &'static str, gauges: Arc<LoopGauges>, quiet_ms: u64, total: Option<u64>) -> Self {
        use std::io::IsTerminal;
        let progress = total.filter(|_| std::io::stderr().is_terminal());
        gauges.last_valid_ns.store(now_ns(), Relaxed);
        let g = gauges.clone();
        let thread = std::thread::Builder::new()
            .name("quadstep-watch".into())
            // Small: under mlockall(MCL_FUTURE) a thread's whole stack is locked and resident.
            .stack_size(128 * 1024)
            .spawn(move || {
                // Off the loop's core and policy: it watches the loop, it must not compete with it.
                crate::realtime::leave_real_time();
                let mut said_at = 0u64;
                let mut said = Rejections::default();
                let mut drawn_at = 0u64;
                // Whatever the thread's first steps allocate (thread-locals, the first sleep) is
                // done before the loop starts counting: start() waits for this.
                std::thread::sleep(Duration::from_millis(1));
                let _ = (now_ns(), g.snapshot());
                g.ready.store(true, Relaxed);
                while !g.stop.load(Relaxed) {
                    std::thread::sleep(Duration::from_millis(10));
                    let now = now_ns();
                    let quiet = now.saturating_sub(g.last_valid_ns.load(Relaxed));
                    let r = g.snapshot();
                    if quiet > quiet_ms * 1_000_000 && r.total() > said.total() && now - said_at > 1_000_000_000 {
                        eprintln!(
                            "{who}: no valid command for {} ms (waiting for tick {}); every answer rejected: {} in all ({})",
                            quiet / 1_000_000,
                            g.tick.load(Relaxed),
                            r.total(),
                            reasons(&r)
                        );
                        said_at = now;
                        said = r;
                    }
                    if let Some(total) = progress {
                        if now - drawn_at > 500_000_000 {
                            eprint!("\r{who}: tick {} of {total}, {} rejected   ", g.tick.load(Relaxed), r.total());
                            drawn_at = now;
                        }
                    }
                }
                if progress.is_some() {
                    eprintln!();
                }
            })
            .ok();
        if thread.is_some() {
            let t0 = std::time::Instant::now();
            while !gauges.ready.load(Relaxed) && t0.elapsed() < Duration::from_secs(2) {
                std::thread::sleep(Duration::from_millis(1));
            }
        }
        Self { gauges, thread }
    }
}

impl Drop for Watcher {
    fn drop(&mut self) {
        self.gauges.stop.store(true, Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}
