//! A counting global allocator, so a process can prove its tick loop allocates
//! nothing: the binaries install [`Counting`], the loops read [`allocations`]
//! when steady state begins and when it ends, and report the difference. A thread beside the
//! loop that allocates by design (the live view's server) opts out with
//! [`exclude_this_thread`]; its allocations are counted apart ([`excluded_allocations`]).

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::sync::atomic::{AtomicU64, Ordering};

static ALLOCATIONS: AtomicU64 = AtomicU64::new(0);
static EXCLUDED: AtomicU64 = AtomicU64::new(0);

thread_local! {
    // A const-initialised `Cell<bool>` needs no lazy initialisation and no destructor, so the
    // allocator may read it at any time, even while a thread is being torn down.
    static EXCLUDED_THREAD: Cell<bool> = const { Cell::new(false) };
    // This thread's own allocations (const-initialised for the same reason).
    static THREAD_ALLOCATIONS: Cell<u64> = const { Cell::new(0) };
}

#[inline]
fn count() {
    let _ = THREAD_ALLOCATIONS.try_with(|c| c.set(c.get() + 1));
    if EXCLUDED_THREAD.try_with(Cell::get).unwrap_or(false) {
        EXCLUDED.fetch_add(1, Ordering::Relaxed);
    } else {
        ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
    }
}

/// The system allocator, counting every allocation and reallocation.
pub struct Counting;

// SAFETY: forwards every call to the system allocator unchanged.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        count();
        System.alloc(layout)
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        System.dealloc(ptr, layout)
    }
    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        count();
        System.alloc_zeroed(layout)
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        count();
        System.realloc(ptr, layout, new_size)
    }
}

/// Allocations so far in this process, but for the threads that opted out (0 forever when
/// [`Counting`] is not installed).
#[inline]
pub fn allocations() -> u64 {
    ALLOCATIONS.load(Ordering::Relaxed)
}

/// Allocations so far on the calling thread (0 forever when [`Counting`] is not installed): for a
/// loop beside a transport's own threads that allocate per message by design (Zenoh's runtime).
#[inline]
pub fn this_thread_allocations() -> u64 {
    THREAD_ALLOCATIONS.try_with(Cell::get).unwrap_or(0)
}

/// Counts the calling thread's allocations apart from [`allocations`] from now on: for a thread
/// beside the loop that allocates by design and never runs on the tick path.
pub fn exclude_this_thread() {
    EXCLUDED_THREAD.with(|c| c.set(true));
}

/// Allocations so far of the threads that opted out with [`exclude_this_thread`].
pub fn excluded_allocations() -> u64 {
    EXCLUDED.load(Ordering::Relaxed)
}
