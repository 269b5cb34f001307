//! A counting global allocator: 10,000 plant-and-controller ticks allocate nothing.

use rt_core::runtime::alloc::{thread_allocations, CountingAllocator};

// The runtime's own counting allocator; only this thread's count is read (the test harness
// allocates on its own threads).
#[global_allocator]
static GLOBAL: CountingAllocator = CountingAllocator;

use rt_core::epas::{ControllerParams, EpasParams, EpasPlant, PlantInput};

#[test]
fn ten_thousand_ticks_allocate_nothing() {
    let p = EpasParams::default_config();
    let c = ControllerParams::default_config();
    let mut plant = EpasPlant::new(&p, &c);
    let mut sink = 0.0;
    // the counter itself works (so a zero below means something)
    let probe = thread_allocations();
    drop(std::hint::black_box(vec![1u8; 16]));
    assert_eq!(thread_allocations() - probe, 1);
    let before = thread_allocations();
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
    let after = thread_allocations();
    assert!(sink.is_finite());
    assert_eq!(
        after - before,
        0,
        "{} allocations in 10,000 ticks",
        after - before
    );
}
