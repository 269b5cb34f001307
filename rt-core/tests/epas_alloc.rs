//! A counting global allocator: 10,000 plant-and-controller ticks allocate nothing.

use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicUsize, Ordering};

struct Counting;

static ALLOCATIONS: AtomicUsize = AtomicUsize::new(0);

thread_local! {
    // Only the measuring thread counts: the test harness allocates on its own threads.
    static COUNTING: std::cell::Cell<bool> = const { std::cell::Cell::new(false) };
}

fn count() {
    if COUNTING.with(|c| c.get()) {
        ALLOCATIONS.fetch_add(1, Ordering::SeqCst);
    }
}

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        count();
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        count();
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

use rt_core::epas::{ControllerParams, EpasParams, EpasPlant, PlantInput};

#[test]
fn ten_thousand_ticks_allocate_nothing() {
    let p = EpasParams::default_config();
    let c = ControllerParams::default_config();
    let mut plant = EpasPlant::new(&p, &c);
    let mut sink = 0.0;
    // the counter itself works (so a zero below means something)
    COUNTING.with(|c| c.set(true));
    let probe = ALLOCATIONS.load(Ordering::SeqCst);
    drop(std::hint::black_box(vec![1u8; 16]));
    assert_eq!(ALLOCATIONS.load(Ordering::SeqCst) - probe, 1);
    let before = ALLOCATIONS.load(Ordering::SeqCst);
    for k in 0..10_000 {
        let t = k as f64 * 1e-3;
        let y = plant.mechanics.output();
        let u = PlantInput {
            steering_torque: 3.0 * (std::f64::consts::TAU * 0.5 * t).sin(),
            tie_rod_force: 4.0e5 * y.rack_position,
            vehicle_speed: 13.9,
            external_request: if k > 5000 { 2.0 } else { 0.0 },
            external_enable: k > 5000,
        };
        sink += plant.tick(&u, 1e-3).swa;
    }
    let after = ALLOCATIONS.load(Ordering::SeqCst);
    COUNTING.with(|c| c.set(false));
    assert!(sink.is_finite());
    assert_eq!(
        after - before,
        0,
        "{} allocations in 10,000 ticks",
        after - before
    );
}
