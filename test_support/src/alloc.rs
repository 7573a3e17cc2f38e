//! A counting global allocator for the allocation-free tests (the servo tick, the RTDE client's tick paths, the
//! world model's rollout, the VRPN client's memory under a hostile server).
//!
//! ```ignore
//! #[global_allocator]
//! static GLOBAL: test_support::alloc::Counting = test_support::alloc::Counting::new();
//! ```
//!
//! It forwards every call to the system allocator unchanged and counts only on the threads that asked for it
//! ([`count_on_this_thread`]): the test harness's own threads allocate when they like. A test that installs it
//! is its own test binary, so that no other test's allocations are counted.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::sync::atomic::{AtomicI64, AtomicU64, Ordering};

thread_local! {
    static COUNTING: Cell<bool> = const { Cell::new(false) };
}

/// Starts (`true`) or stops counting the allocations of the calling thread.
pub fn count_on_this_thread(on: bool) {
    COUNTING.with(|c| c.set(on));
}

fn counting() -> bool {
    // `try_with`: the allocator runs during thread teardown too, after the thread-local is gone.
    COUNTING.try_with(Cell::get).unwrap_or(false)
}

/// The counting allocator: allocation calls (`alloc` and `realloc`), deallocations, and the live and peak bytes
/// of the counted threads.
#[derive(Debug)]
pub struct Counting {
    allocs: AtomicU64,
    deallocs: AtomicU64,
    live: AtomicI64,
    peak: AtomicI64,
}

impl Counting {
    /// A counter at zero (for a `static`).
    pub const fn new() -> Self {
        Counting {
            allocs: AtomicU64::new(0),
            deallocs: AtomicU64::new(0),
            live: AtomicI64::new(0),
            peak: AtomicI64::new(0),
        }
    }

    /// `alloc` and `realloc` calls counted so far.
    pub fn allocs(&self) -> u64 {
        self.allocs.load(Ordering::SeqCst)
    }

    /// `dealloc` calls counted so far.
    pub fn deallocs(&self) -> u64 {
        self.deallocs.load(Ordering::SeqCst)
    }

    /// The most bytes the counted threads held at once (allocated while counted minus freed while counted).
    pub fn peak_bytes(&self) -> i64 {
        self.peak.load(Ordering::SeqCst)
    }

    fn grow(&self, n: i64) {
        let now = self.live.fetch_add(n, Ordering::Relaxed) + n;
        self.peak.fetch_max(now, Ordering::Relaxed);
    }
}

impl Default for Counting {
    fn default() -> Self {
        Self::new()
    }
}

// SAFETY: forwards every call to the system allocator unchanged; only counts.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        if counting() {
            self.allocs.fetch_add(1, Ordering::Relaxed);
            self.grow(layout.size() as i64);
        }
        // SAFETY: same contract as our caller's.
        unsafe { System.alloc(layout) }
    }

    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        if counting() {
            self.deallocs.fetch_add(1, Ordering::Relaxed);
            self.live.fetch_sub(layout.size() as i64, Ordering::Relaxed);
        }
        // SAFETY: same contract as our caller's.
        unsafe { System.dealloc(ptr, layout) }
    }

    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        if counting() {
            self.allocs.fetch_add(1, Ordering::Relaxed);
            self.grow(new_size as i64 - layout.size() as i64);
        }
        // SAFETY: same contract as our caller's.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}
