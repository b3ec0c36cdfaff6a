//! `shm_limit`: the physical limit of a two-process ping-pong, one shared page and an
//! `AtomicU64` per direction, both sides busy-spinning, the `Sample` and `Command` bytes
//! copied through the page.

use std::ffi::CString;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Duration;

use anyhow::{bail, Result};
use clap::Args;
use common::wire::{Command, Header, Sample};
use runtime::histogram::LatencyHistogram;
use runtime::realtime::now_ns;

use super::bytes::{as_bytes, from_bytes, Pod};
use super::child::{arg, unique, Helper};

const PAGE: usize = 4096;
/// Offsets in the page: each sequence word on its own cache line, then the two payloads.
const PING: usize = 0;
const PONG: usize = 64;
const SAMPLE_AT: usize = 128;
const COMMAND_AT: usize = 256;
/// Sequence value that tells the echo to exit.
const STOP: u64 = u64::MAX;
/// A side gives up after this long without progress.
const STALL_NS: u64 = 10_000_000_000;

/// One mapped shared page (a POSIX shm object), unlinked by its creator on drop.
struct ShmPage {
    name: CString,
    base: *mut u8,
    owner: bool,
}

impl ShmPage {
    fn open(name: &str, create: bool) -> Result<Self> {
        let cname = CString::new(name)?;
        let flags = if create { libc::O_CREAT | libc::O_EXCL | libc::O_RDWR } else { libc::O_RDWR };
        // SAFETY: plain syscalls with a valid NUL-terminated name; the mapping is checked.
        unsafe {
            let fd = libc::shm_open(cname.as_ptr(), flags, 0o600);
            if fd < 0 {
                bail!("shm_open {name}: {}", std::io::Error::last_os_error());
            }
            if create && libc::ftruncate(fd, PAGE as libc::off_t) != 0 {
                let e = std::io::Error::last_os_error();
                libc::close(fd);
                libc::shm_unlink(cname.as_ptr());
                bail!("ftruncate {name}: {e}");
            }
            let p = libc::mmap(std::ptr::null_mut(), PAGE, libc::PROT_READ | libc::PROT_WRITE, libc::MAP_SHARED, fd, 0);
            libc::close(fd);
            if p == libc::MAP_FAILED {
                if create {
                    libc::shm_unlink(cname.as_ptr());
                }
                bail!("mmap {name}: {}", std::io::Error::last_os_error());
            }
            Ok(Self { name: cname, base: p as *mut u8, owner: create })
        }
    }

    #[inline]
    fn word(&self, at: usize) -> &AtomicU64 {
        // SAFETY: `at` is a 64-aligned offset inside the page, which lives as long as `self`.
        unsafe { &*(self.base.add(at) as *const AtomicU64) }
    }

    #[inline]
    fn put<T: Pod>(&self, at: usize, v: &T) {
        let b = as_bytes(v);
        // SAFETY: in-bounds copy into the page; the peer reads it only after the Release store.
        unsafe { std::ptr::copy_nonoverlapping(b.as_ptr(), self.base.add(at), b.len()) };
    }

    #[inline]
    fn get<T: Pod>(&self, at: usize) -> T {
        // SAFETY: in-bounds; written by the peer before its Release store we Acquired.
        let b = unsafe { std::slice::from_raw_parts(self.base.add(at), T::SIZE) };
        // Invariant: the slice has exactly T::SIZE bytes.
        from_bytes(b).expect("slice of T::SIZE bytes")
    }
}

impl Drop for ShmPage {
    fn drop(&mut self) {
        // SAFETY: unmapping our own mapping; unlinking our own object.
        unsafe {
            libc::munmap(self.base as *mut libc::c_void, PAGE);
            if self.owner {
                libc::shm_unlink(self.name.as_ptr());
            }
        }
    }
}

/// Arguments of the hidden `shm-echo` role.
#[derive(Debug, Clone, Args)]
pub struct ShmEchoArgs {
    /// Name of the shm object (created by the bench).
    #[arg(long)]
    pub name: String,
    /// Core to pin to.
    #[arg(long, default_value_t = 1)]
    pub core: usize,
}

/// The echo side: answers every sample with a command of the same tick until told to stop.
pub fn echo_main(a: &ShmEchoArgs) -> Result<()> {
    let _ = runtime::realtime::setup(&super::free_realtime(), a.core);
    let page = ShmPage::open(&a.name, false)?;
    let (ping, pong) = (page.word(PING), page.word(PONG));
    let mut last = pong.load(Ordering::Acquire);
    let mut idle = 0u32;
    let mut since = now_ns();
    loop {
        let v = ping.load(Ordering::Acquire);
        if v == last {
            idle = idle.wrapping_add(1);
            if idle.is_multiple_of(4096) && now_ns() - since > STALL_NS {
                bail!("shm-echo: no ping for {} s", STALL_NS / 1_000_000_000);
            }
            std::hint::spin_loop();
            continue;
        }
        if v == STOP {
            return Ok(());
        }
        let s: Sample = page.get(SAMPLE_AT);
        let c = Command { header: Header::new(s.header.tick, 0, 0), ..Default::default() };
        page.put(COMMAND_AT, &c);
        pong.store(v, Ordering::Release);
        last = v;
        since = now_ns();
    }
}

/// Runs `ticks` ping-pongs against an `shm-echo` helper on core 1; returns the round trips
/// and the allocations of this side's loop.
pub fn run(ticks: u64) -> Result<(LatencyHistogram, u64)> {
    let name = format!("/{}", unique("shm"));
    let page = ShmPage::open(&name, true)?;
    let mut helper = Helper::spawn("shm-echo", &[arg("--name"), arg(&name), arg("--core"), arg("1")])?;
    let (ping, pong) = (page.word(PING), page.word(PONG));
    let mut rtt = LatencyHistogram::new();
    let mut sample = Sample::default();
    let mark = runtime::alloc_count::allocations();
    for k in 0..ticks {
        let seq = k + 1;
        let t0 = now_ns();
        sample.header = Header::new(k, 0, t0);
        page.put(SAMPLE_AT, &sample);
        ping.store(seq, Ordering::Release);
        let mut spins = 0u32;
        while pong.load(Ordering::Acquire) != seq {
            spins = spins.wrapping_add(1);
            if spins.is_multiple_of(4096) && (now_ns() - t0 > STALL_NS || helper.exited()) {
                bail!("shm_limit: no answer to tick {k} (the echo exited or stalled)");
            }
            std::hint::spin_loop();
        }
        let c: Command = page.get(COMMAND_AT);
        rtt.record(now_ns() - t0);
        if c.header.tick != k {
            bail!("shm_limit: answer for tick {} to tick {k}", c.header.tick);
        }
    }
    let allocs = runtime::alloc_count::allocations() - mark;
    ping.store(STOP, Ordering::Release);
    helper.wait(Duration::from_secs(10))?;
    Ok((rtt, allocs))
}
