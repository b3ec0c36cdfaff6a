//! Records streamed to their file while the loop runs, so a flight's memory does not grow with
//! its length and a killed process leaves its records behind.
//!
//! The loop pushes each record into a preallocated ring: a copy and one atomic store, no lock,
//! no allocation, no system call. A thread of its own (`quadstep-spool`, unpinned and out of the
//! loop's real-time policy, as the watcher is) appends what the ring holds to the file every
//! [`DRAIN`], in one or two `write` calls, and at once again while the ring was half full or more. The file is the format of [`crate::record::write`]; its
//! count says [`OPEN_COUNT`] until the run ends and the count is written, so the file of a process
//! that was killed still reads, as the whole records it holds.
//!
//! When the ring is full (the writer was kept off the CPU for [`RING`] ticks' worth), a real-time
//! loop does not wait: the record is not kept and counted (`records_dropped`). A free-pace loop,
//! which has no deadline, wakes the writer once the ring is half full (`unpark`: a futex wake, on
//! that path alone) and waits for room when it is full; a real-time loop never makes a system call
//! for its records.

use std::fs::File;
use std::io::{Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::Duration;

use crate::record::{Pod, MAGIC, OPEN_COUNT};

/// Records the ring holds: about a second of a 1 kHz flight.
pub const RING: usize = 1024;

/// How often the writer drains the ring at least (at 1 kHz, 50 records a time; a killed process
/// loses this much of its flight, or up to a ring's worth if its writer was behind).
pub const DRAIN: Duration = Duration::from_millis(50);

/// What the loop and the writer share.
struct Shared<T> {
    /// The ring; slot `i % RING` holds record `i`.
    ring: Box<[std::cell::UnsafeCell<T>]>,
    /// Records pushed (the loop's store, Release).
    head: AtomicU64,
    /// Records written out (the writer's store, Release).
    tail: AtomicU64,
    /// The loop has ended: the writer drains what is left and stops.
    done: AtomicBool,
    /// The writer has started (its thread's own first allocations are behind it).
    ready: AtomicBool,
}

// SAFETY: slot i is written only by the loop before it publishes head > i (Release), and read only
// by the writer after it loaded that head (Acquire) and before it publishes tail > i, which the loop
// loads (Acquire) before it writes the slot again: never both at once. T is Copy (no drop, no
// interior mutability); only a Pod T is ever read as bytes (`drain`, started by `create` alone).
unsafe impl<T: Copy + Send> Sync for Shared<T> {}

/// What the spooled file holds once the run ended.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Spooled {
    /// The file.
    pub path: PathBuf,
    /// Records written to it.
    pub count: u64,
}

/// A spool whose file did not take every record (a full disk, a file size limit): which file,
/// and what failed. The file still holds the whole records written before it.
#[derive(Debug, thiserror::Error)]
#[error("{}: {error}", path.display())]
pub struct SpoolFailed {
    /// The file.
    pub path: PathBuf,
    /// What failed.
    pub error: std::io::Error,
}

/// The loop's end of a spool (see the module's account); made by [`Spool::create`] alone, for a
/// [`Pod`] record.
pub struct Spool<T: Copy + Default + Send + 'static> {
    shared: Arc<Shared<T>>,
    /// Records pushed, the loop's own copy.
    head: u64,
    /// The writer's tail as last loaded.
    tail: u64,
    /// Records not kept (ring full at real time).
    dropped: u64,
    /// Records the file may hold at most (`lockstep.record_ticks`).
    limit: u64,
    path: PathBuf,
    writer: Option<JoinHandle<std::io::Result<()>>>,
}

impl<T: Pod + Send + 'static> Spool<T> {
    /// Creates `path` (and its folder), writes the open header, and starts the writer; keeps at
    /// most `limit` records.
    pub fn create(path: &Path, limit: u64) -> std::io::Result<Self> {
        if let Some(dir) = path.parent() {
            std::fs::create_dir_all(dir)?;
        }
        let mut file = File::create(path)?;
        file.write_all(MAGIC)?;
        file.write_all(&(std::mem::size_of::<T>() as u64).to_ne_bytes())?;
        file.write_all(&OPEN_COUNT.to_ne_bytes())?;
        let ring: Box<[std::cell::UnsafeCell<T>]> =
            (0..RING).map(|_| std::cell::UnsafeCell::new(T::default())).collect();
        // Every page of the ring touched here, so the loop's first lap faults none (a zeroed
        // allocation may come as untouched pages). The last byte too: the ring need not start on
        // a page, and then its tail lies on one page more than its length spans (seen: a fresh
        // mmap'd ring 16 bytes into its page, its last 16 bytes faulting at record 1023).
        let base = ring.as_ptr() as *mut u8;
        let len = RING * std::mem::size_of::<T>();
        for off in (0..len).step_by(4096).chain(len.checked_sub(1)) {
            // SAFETY: in bounds of the ring's RING·size bytes; nothing else sees it yet; a byte is
            // written back as it was read (T is Pod: its bytes are plain data).
            unsafe { std::ptr::write_volatile(base.add(off), std::ptr::read_volatile(base.add(off))) };
        }
        let shared = Arc::new(Shared {
            ring,
            head: AtomicU64::new(0),
            tail: AtomicU64::new(0),
            done: AtomicBool::new(false),
            ready: AtomicBool::new(false),
        });
        let s = shared.clone();
        let writer = std::thread::Builder::new()
            .name("quadstep-spool".into())
            // Small: under mlockall(MCL_FUTURE) a thread's whole stack is locked and resident.
            .stack_size(128 * 1024)
            .spawn(move || {
                // Unpinned and out of the loop's policy: it must never compete with the loop.
                crate::realtime::leave_real_time();
                s.ready.store(true, Ordering::Release);
                drain(&s, &mut file)
            })?;
        // Whatever the thread's first steps allocate is done before the loop counts allocations.
        let t0 = std::time::Instant::now();
        while !shared.ready.load(Ordering::Acquire) && t0.elapsed() < Duration::from_secs(2) {
            std::thread::sleep(Duration::from_millis(1));
        }
        Ok(Self { shared, head: 0, tail: 0, dropped: 0, limit, path: path.to_path_buf(), writer: Some(writer) })
    }
}

impl<T: Copy + Default + Send + 'static> Spool<T> {
    /// Pushes one record; when the ring is full, waits for room if `wait`, else drops it (counted).
    /// Past the limit nothing more is kept (the run keeps flying).
    #[inline]
    pub fn push(&mut self, rec: T, wait: bool) {
        if self.head >= self.limit {
            return;
        }
        if wait && self.head - self.tail >= RING as u64 / 2 {
            // Free pace fills the ring faster than a drain comes round: the writer is woken.
            self.tail = self.shared.tail.load(Ordering::Acquire);
            if let (true, Some(w)) = (self.head - self.tail >= RING as u64 / 2, &self.writer) {
                w.thread().unpark();
            }
        }
        while self.head - self.tail >= RING as u64 {
            self.tail = self.shared.tail.load(Ordering::Acquire);
            if self.head - self.tail < RING as u64 {
                break;
            }
            if !wait || self.writer.as_ref().is_none_or(|w| w.is_finished()) {
                // Real time never waits; nor does anyone for a writer that stopped (a write failed).
                self.dropped += 1;
                return;
            }
            // Free pace: the writer needs a CPU, which a spinning loop would keep from it.
            std::thread::sleep(Duration::from_micros(50));
        }
        let slot = &self.shared.ring[(self.head % RING as u64) as usize];
        // SAFETY: the writer has written records < tail out and reads only records < head, so slot
        // `head % RING` (head - tail < RING) is the loop's alone until head is published below.
        unsafe { *slot.get() = rec };
        self.head += 1;
        self.shared.head.store(self.head, Ordering::Release);
    }

    /// Records not kept so far (the ring full at real time).
    pub fn dropped(&self) -> u64 {
        self.dropped
    }

    /// Records pushed so far (kept in the ring or written).
    pub fn len(&self) -> u64 {
        self.head
    }

    /// Whether no record was pushed.
    pub fn is_empty(&self) -> bool {
        self.head == 0
    }

    /// Ends the spool: the writer drains the ring and stops, the count is written into the header.
    pub fn finish(mut self) -> Result<Spooled, SpoolFailed> {
        let path = self.path.clone();
        self.finish_io().map_err(|error| SpoolFailed { path, error })
    }

    fn finish_io(&mut self) -> std::io::Result<Spooled> {
        self.shared.done.store(true, Ordering::Release);
        if let Some(w) = &self.writer {
            w.thread().unpark();
        }
        let written = match self.writer.take().map(|w| w.join()) {
            Some(Ok(r)) => r,
            Some(Err(_)) => Err(std::io::Error::other("the record writer panicked")),
            None => Ok(()),
        };
        let count = self.shared.tail.load(Ordering::Acquire);
        written?;
        let mut f = std::fs::OpenOptions::new().write(true).open(&self.path)?;
        f.seek(SeekFrom::Start(16))?;
        f.write_all(&count.to_ne_bytes())?;
        Ok(Spooled { path: self.path.clone(), count })
    }
}

/// Where a loop's records go while it runs: preallocated memory handed back after the loop, or a
/// spool (the one choice both loops make).
pub enum Records<T: Copy + Default + Send + 'static> {
    /// Kept in preallocated, prefaulted memory, up to its capacity.
    Memory(Vec<T>),
    /// Streamed to a file.
    Spool(Spool<T>),
}

/// How a loop's records ended: those kept in memory (none when spooled), the spooled file or why
/// it could not be finished (None: in memory), and the records the spool could not keep.
pub type Recorded<T> = (Vec<T>, Option<Result<Spooled, SpoolFailed>>, u64);

impl<T: Copy + Default + Send + 'static> Records<T> {
    /// Into `spool` when one is given, else into memory for `capacity` records, prefaulted.
    pub fn new(spool: Option<Spool<T>>, capacity: usize) -> Self {
        match spool {
            Some(s) => Self::Spool(s),
            None => {
                let mut v = Vec::with_capacity(capacity);
                crate::realtime::prefault(&mut v);
                Self::Memory(v)
            }
        }
    }

    /// Keeps one record (see [`Spool::push`] for `wait`); memory past its capacity keeps nothing.
    #[inline]
    pub fn push(&mut self, rec: T, wait: bool) {
        match self {
            Self::Memory(v) if v.len() < v.capacity() => v.push(rec),
            Self::Memory(_) => {}
            Self::Spool(s) => s.push(rec, wait),
        }
    }

    /// Ends the records: a spool's writer drains and stops ([`Spool::finish`]).
    pub fn finish(self) -> Recorded<T> {
        match self {
            Self::Memory(v) => (v, None, 0),
            Self::Spool(s) => {
                let dropped = s.dropped();
                (Vec::new(), Some(s.finish()), dropped)
            }
        }
    }
}

impl<T: Copy + Default + Send + 'static> Drop for Spool<T> {
    fn drop(&mut self) {
        // A spool dropped without finish (a panic on the way out) still stops its writer.
        self.shared.done.store(true, Ordering::Release);
        if let Some(w) = self.writer.take() {
            w.thread().unpark();
            let _ = w.join();
        }
    }
}

/// The writer: appends the ring's new records to `file` every [`DRAIN`] (at once again after a
/// drain of half a ring or more, or when the loop wakes it) until the loop is done.
fn drain<T: Pod>(s: &Shared<T>, file: &mut File) -> std::io::Result<()> {
    let size = std::mem::size_of::<T>();
    let mut tail = 0u64;
    loop {
        // Done first: records pushed before it was set are all visible in the head loaded next.
        let done = s.done.load(Ordering::Acquire);
        let head = s.head.load(Ordering::Acquire);
        let busy = head - tail >= RING as u64 / 2;
        while tail < head {
            let from = (tail % RING as u64) as usize;
            let n = ((head - tail) as usize).min(RING - from);
            // SAFETY: records tail..tail+n are published (head, Acquire) and not written again until
            // tail passes them (Release below); T is Pod, so its bytes are plain data; UnsafeCell<T>
            // has T's layout, so the n slots are n·size contiguous bytes, reached from the ring's
            // own pointer (not one slot's reference).
            let bytes = unsafe {
                let first = std::cell::UnsafeCell::raw_get(s.ring.as_ptr().add(from));
                std::slice::from_raw_parts(first as *const u8, n * size)
            };
            file.write_all(bytes)?;
            tail += n as u64;
            s.tail.store(tail, Ordering::Release);
        }
        if done {
            return file.flush();
        }
        if !busy {
            std::thread::park_timeout(DRAIN);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::record::CtrlRecord;

    fn rec(i: u64) -> CtrlRecord {
        let mut r = CtrlRecord::default();
        r.sample.header.tick = i;
        r.command.omega[0] = i as f64 * 0.5;
        r
    }

    fn dir(name: &str) -> PathBuf {
        std::env::temp_dir().join(format!("qsspool-{name}-{}", std::process::id()))
    }

    #[test]
    fn every_record_pushed_is_in_the_file_in_order_across_many_laps() {
        let p = dir("laps").join("r.bin");
        let mut s = Spool::<CtrlRecord>::create(&p, u64::MAX).unwrap();
        let n = 10 * RING as u64 + 17;
        for i in 0..n {
            s.push(rec(i), true);
        }
        assert_eq!(s.dropped(), 0);
        let done = s.finish().unwrap();
        assert_eq!(done, Spooled { path: p.clone(), count: n });
        let back: Vec<CtrlRecord> = crate::record::read(&p).unwrap();
        assert_eq!(back.len() as u64, n);
        assert!(back.iter().enumerate().all(|(i, r)| *r == rec(i as u64)), "each record where it was pushed");
    }

    #[test]
    fn the_limit_keeps_the_first_records_only() {
        let p = dir("limit").join("r.bin");
        let mut s = Spool::<CtrlRecord>::create(&p, 5).unwrap();
        for i in 0..50 {
            s.push(rec(i), true);
        }
        assert_eq!(s.len(), 5);
        assert_eq!(s.finish().unwrap().count, 5);
        let back: Vec<CtrlRecord> = crate::record::read(&p).unwrap();
        assert_eq!(back, (0..5).map(rec).collect::<Vec<_>>());
    }

    #[test]
    fn a_loop_that_never_waits_keeps_or_counts_every_record() {
        let p = dir("full").join("r.bin");
        let mut s = Spool::<CtrlRecord>::create(&p, u64::MAX).unwrap();
        // Far more than a ring in one go, faster than a drain comes round: whatever the writer
        // took in time is in the file, in order, and the rest is counted, to the record.
        let n = 20 * RING as u64;
        for i in 0..n {
            s.push(rec(i), false);
        }
        let dropped = s.dropped();
        let done = s.finish().unwrap();
        assert_eq!(done.count + dropped, n, "every push is either in the file or counted");
        let back: Vec<CtrlRecord> = crate::record::read(&p).unwrap();
        assert_eq!(back.len() as u64, done.count);
        assert!(back.windows(2).all(|w| w[0].sample.header.tick < w[1].sample.header.tick), "kept in order");
    }

    #[test]
    fn the_file_of_a_spool_never_finished_reads_as_the_records_written_so_far() {
        let p = dir("open").join("r.bin");
        let mut s = Spool::<CtrlRecord>::create(&p, u64::MAX).unwrap();
        for i in 0..3 {
            s.push(rec(i), true);
        }
        // What a killed process leaves: the writer has drained, the count was never written.
        let t0 = std::time::Instant::now();
        while s.shared.tail.load(Ordering::Acquire) < 3 {
            assert!(t0.elapsed() < Duration::from_secs(30), "the writer never drained");
            std::thread::sleep(Duration::from_millis(1));
        }
        let back: Vec<CtrlRecord> = crate::record::read(&p).unwrap();
        assert_eq!(back, (0..3).map(rec).collect::<Vec<_>>());
        // Half a record more (a write cut short) is left out, not refused.
        let mut bytes = std::fs::read(&p).unwrap();
        bytes.extend_from_slice(&[7u8; 10]);
        std::fs::write(&p, &bytes).unwrap();
        assert_eq!(crate::record::read::<CtrlRecord>(&p).unwrap().len(), 3);
        drop(s);
    }
}
