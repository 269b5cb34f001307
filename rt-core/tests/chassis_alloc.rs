//! `Chassis::step` must not allocate: a counting global allocator watches it.

use rt_core::chassis::{Chassis, ChassisInput};
use rt_core::config::{load, PlantConfig};
use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicUsize, Ordering};

struct Counting;
static ALLOCATIONS: AtomicUsize = AtomicUsize::new(0);

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        ALLOCATIONS.fetch_add(1, Ordering::SeqCst);
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        ALLOCATIONS.fetch_add(1, Ordering::SeqCst);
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
    let before = ALLOCATIONS.load(Ordering::SeqCst);
    for (k, input) in inputs.iter().enumerate() {
        let dt = [0.001, 0.005, 0.01, 0.015, 0.02][k % 5];
        let out = c.step(input, dt);
        sink += out.tie_rod_force;
        let x = c.state();
        sink += c.derivatives(&x, input)[0] + c.output_of(&x, input).yaw_rate;
        c.set_state(&x);
    }
    let after = ALLOCATIONS.load(Ordering::SeqCst);
    assert!(sink.is_finite());
    assert_eq!(after - before, 0, "step allocated");
}
