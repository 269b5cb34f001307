//! The counting allocator sees allocations on marked RT threads (negative control for the
//! zero-allocation checks) and reading its counters does not allocate.

use rt_core::runtime::alloc::{self, CountingAllocator};
use rt_core::runtime::{spawn_loop, Control, LoopSpec, RtSpec, Tick};
use std::convert::Infallible;

#[global_allocator]
static ALLOC: CountingAllocator = CountingAllocator;

fn spec(name: &str, ticks: u64) -> LoopSpec {
    let mut s = LoopSpec::new(RtSpec::new(name, None, None), 500_000);
    s.rt.lock_memory = false;
    s.max_ticks = ticks;
    s.warmup_ticks = 5;
    s.stop_on_signal = false;
    s
}

#[test]
fn runtime_alloc_counts_per_thread_and_reading_does_not_allocate() {
    assert!(alloc::is_installed());
    let a = alloc::thread_allocations();
    let b = alloc::thread_allocations();
    assert_eq!(a, b, "reading the counter does not allocate");
    let v: Vec<u8> = Vec::with_capacity(16);
    assert_eq!(alloc::thread_allocations(), b + 1);
    drop(v);
    let other = std::thread::spawn(|| {
        let before = alloc::thread_allocations();
        let _s = String::from("x");
        alloc::thread_allocations() - before
    })
    .join()
    .unwrap();
    assert_eq!(other, 1);
}

#[test]
fn runtime_alloc_loop_that_allocates_is_caught() {
    let (h, _rx) = spawn_loop(spec("alloc-bad", 30), |_| {
        Ok::<_, Infallible>(|t: &Tick| {
            let v = vec![t.step; 4];
            std::hint::black_box(v);
            Control::Continue
        })
    })
    .unwrap();
    let s = h.join().unwrap();
    // Ticks 6..=30 run marked: one allocation each.
    assert_eq!(s.rt_allocations, 25, "{s:?}");
    assert!(alloc::rt_allocations() >= 25);
}

#[test]
fn runtime_alloc_loop_with_lazy_init_is_clean_after_warmup() {
    let (h, _rx) = spawn_loop(spec("alloc-good", 30), |_| {
        let mut buf: Vec<u64> = Vec::new();
        Ok::<_, Infallible>(move |t: &Tick| {
            if buf.is_empty() {
                buf.reserve(64); // lazy init on the first tick (warm-up)
            }
            buf.clear();
            buf.push(t.step);
            Control::Continue
        })
    })
    .unwrap();
    assert_eq!(h.join().unwrap().rt_allocations, 0);
}
