//! `Chassis::step` must not allocate: a counting global allocator watches it. Only the test's
//! own thread is counted (the test harness allocates on its own threads).

use rt_core::chassis::{Chassis, ChassisInput};
use rt_core::config::{load, PlantConfig};
use rt_core::runtime::alloc::{thread_allocations, CountingAllocator};

// The runtime's own counting allocator; only this thread's count is read.
#[global_allocator]
static GLOBAL: CountingAllocator = CountingAllocator;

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
    // The counter works: an allocation on this thread is seen.
    let probe_before = thread_allocations();
    drop(std::hint::black_box(vec![1u8; 16]));
    assert!(thread_allocations() > probe_before);
    let before = thread_allocations();
    for (k, input) in inputs.iter().enumerate() {
        let dt = [0.001, 0.005, 0.01, 0.015, 0.02][k % 5];
        let out = c.step(input, dt);
        sink += out.tie_rod_force;
        let x = c.state();
        sink += c.derivatives(&x, input)[0] + c.output_of(&x, input).yaw_rate;
        c.set_state(&x);
    }
    let after = thread_allocations();
    assert!(sink.is_finite());
    assert_eq!(after - before, 0, "step allocated");
}
