//! `Chassis::step` must not allocate: a counting global allocator watches it. Only the test's
//! own thread is counted while armed (the test harness allocates on its own threads).

use rt_core::chassis::{Chassis, ChassisInput};
use rt_core::config::{load, PlantConfig};
use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::sync::atomic::{AtomicUsize, Ordering};

struct Counting;
static ALLOCATIONS: AtomicUsize = AtomicUsize::new(0);
thread_local! {
    static ARMED: Cell<bool> = const { Cell::new(false) };
}

fn count() {
    if ARMED.with(|a| a.get()) {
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

#[test]
fn step_does_not_allocate() {
    let p = load::<PlantConfig>(None, &[]).unwrap().chassis;
    let mut c = Chassis::new(&p);
    let inputs: Vec<ChassisInput> = (0..2000)
        .map(|k| ChassisInput {
            rack_velocity: 0.05 * (k as f64 * 0.01).sin(),
            vehicle_speed: if k < 1000 { 22.0 } else { 0.05 },
        })
        .collect();
    let mut sink = 0.0;
    // The counter works: an allocation while armed is seen.
    ARMED.with(|a| a.set(true));
    let probe = std::hint::black_box(vec![1u8; 16]);
    ARMED.with(|a| a.set(false));
    drop(probe);
    assert!(ALLOCATIONS.load(Ordering::SeqCst) >= 1);
    let before = ALLOCATIONS.load(Ordering::SeqCst);
    ARMED.with(|a| a.set(true));
    for (k, input) in inputs.iter().enumerate() {
        let dt = [0.001, 0.005, 0.01, 0.015, 0.02][k % 5];
        let out = c.step(input, dt);
        sink += out.tie_rod_force;
        let x = c.state();
        sink += c.derivatives(&x, input)[0] + c.output_of(&x, input).yaw_rate;
        c.set_state(&x);
    }
    ARMED.with(|a| a.set(false));
    let after = ALLOCATIONS.load(Ordering::SeqCst);
    assert!(sink.is_finite());
    assert_eq!(after - before, 0, "step allocated");
}
