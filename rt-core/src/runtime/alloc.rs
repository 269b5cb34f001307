//! A counting global allocator that proves the RT loops do not allocate.
//!
//! Install it in a binary or a test file:
//! ```ignore
//! #[global_allocator]
//! static ALLOC: rt_core::runtime::alloc::CountingAllocator = rt_core::runtime::alloc::CountingAllocator;
//! ```
//! Every thread has a `const`-initialised thread-local counter (reading or bumping it never
//! allocates). A thread that calls [`mark_rt_thread`] additionally adds each of its allocations
//! (and reallocations) to the process-wide [`rt_allocations`] sum. The RT loop marks itself after
//! its warm-up, so the sum counts exactly "allocations in RT threads in steady state".
//! Without the allocator installed, the counters simply stay at zero; [`is_installed`] says so.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};

/// Wraps [`System`] and counts allocations per thread and over marked RT threads.
pub struct CountingAllocator;

static RT_ALLOCATIONS: AtomicU64 = AtomicU64::new(0);
static TOTAL_ALLOCATIONS: AtomicU64 = AtomicU64::new(0);
static INSTALLED: AtomicBool = AtomicBool::new(false);

thread_local! {
    static THREAD_ALLOCATIONS: Cell<u64> = const { Cell::new(0) };
    static IS_RT: Cell<bool> = const { Cell::new(false) };
}

#[inline]
fn count() {
    TOTAL_ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
    if !INSTALLED.load(Ordering::Relaxed) {
        INSTALLED.store(true, Ordering::Relaxed);
    }
    // `try_with`: during thread teardown the TLS may be gone; then the allocation is not
    // attributed to a thread (an RT thread is not allocating then anyway).
    let _ = THREAD_ALLOCATIONS.try_with(|c| c.set(c.get() + 1));
    if IS_RT.try_with(|r| r.get()).unwrap_or(false) {
        RT_ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
    }
}

// SAFETY: delegates to System; counting has no effect on the returned memory.
unsafe impl GlobalAlloc for CountingAllocator {
    #[inline]
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        count();
        unsafe { System.alloc(layout) }
    }
    #[inline]
    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        count();
        unsafe { System.alloc_zeroed(layout) }
    }
    #[inline]
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        count();
        unsafe { System.realloc(ptr, layout, new_size) }
    }
    #[inline]
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
}

/// Marks (or unmarks) the calling thread as an RT thread: its allocations are summed in
/// [`rt_allocations`] from now on.
pub fn mark_rt_thread(on: bool) {
    IS_RT.with(|r| r.set(on));
}

/// True on a thread [`mark_rt_thread`] marked: code that may run on an RT loop (e.g. an FMU's
/// callbacks) must not allocate, lock or print there.
pub fn is_rt_thread() -> bool {
    IS_RT.with(|r| r.get())
}

/// Allocations made by the calling thread since it started (0 without the allocator).
pub fn thread_allocations() -> u64 {
    THREAD_ALLOCATIONS.with(|c| c.get())
}

/// Allocations made on marked RT threads while marked, process-wide.
pub fn rt_allocations() -> u64 {
    RT_ALLOCATIONS.load(Ordering::Relaxed)
}

/// Allocations made by all threads, process-wide.
pub fn total_allocations() -> u64 {
    TOTAL_ALLOCATIONS.load(Ordering::Relaxed)
}

/// True when [`CountingAllocator`] is the global allocator (detected by its having counted).
pub fn is_installed() -> bool {
    if INSTALLED.load(Ordering::Relaxed) {
        return true;
    }
    // Probe: one allocation goes through the global allocator.
    drop(std::hint::black_box(Box::new(0u8)));
    INSTALLED.load(Ordering::Relaxed)
}
