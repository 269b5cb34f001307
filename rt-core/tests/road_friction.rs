//! Road friction in the native chassis: a step of the road friction scale from 1.0 to 0.3
//! during a steady 4.9 m/s^2 turn (more than a 0.3 road can carry). Physical oracle: on the
//! slippery road the front tyres saturate, their lateral force and aligning moment fall, so the
//! tie-rod force falls, and the same driver torque (assisted) steers further: the
//! steering-wheel angle grows; the lateral acceleration is bounded by the road's friction. The dry-road run is the
//! reference, and a scale of 1.0 is the configured road bit for bit.

use rt_core::config::PlantConfig;
use rt_core::cosim::{self, Trace};
use rt_core::scenario::Scenario;

fn turn(road: &str) -> Scenario {
    Scenario::from_toml(
        &format!(
            r#"
name = "turn"
description = "steady 3.5 Nm turn at 80 km/h"
duration_s = 8.0
vehicle_speed_kmh = 80.0
[steering_torque]
kind = "step"
amplitude = 3.5
start_s = 0.5
rise_s = 0.5
{road}
"#
        ),
        "test",
    )
    .unwrap()
}

fn at(trace: &Trace, t: f64) -> &cosim::Sample {
    &trace.samples[(t / cosim::RECORD_DT).round() as usize]
}

#[test]
fn a_slippery_road_lowers_the_rack_force_and_the_wheel_turns_further() {
    let config = PlantConfig::embedded_default();
    let case = cosim::case_by_name("CS-3").unwrap();
    let dry = cosim::run(&config, &turn(""), &case);
    // 1.0 everywhere: the configured road, bit for bit.
    let same = cosim::run(
        &config,
        &turn("[road_friction_change]\nkind = \"step\"\namplitude = 0.0\nstart_s = 4.0"),
        &case,
    );
    assert_eq!(dry.samples, same.samples);
    let wet = cosim::run(
        &config,
        &turn("[road_friction_change]\nkind = \"step\"\namplitude = -0.7\nstart_s = 4.0"),
        &case,
    );
    assert!(!dry.diverged && !wet.diverged);
    // Before the step: the same run.
    assert_eq!(at(&dry, 3.9), at(&wet, 3.9));
    // Steady on the dry road by 4 s (the turn is held).
    let (d4, d8) = (at(&dry, 4.0), at(&dry, 8.0));
    assert!(
        (d8.epas.swa - d4.epas.swa).abs() < 0.05 * d4.epas.swa.abs(),
        "dry not steady"
    );
    let w = at(&wet, 8.0);
    eprintln!(
        "at 8 s: F_rod dry {:.0} N wet {:.0} N; SWA dry {:.2} deg wet {:.2} deg; ay dry {:.2} wet {:.2}",
        d8.chassis.tie_rod_force,
        w.chassis.tie_rod_force,
        d8.epas.swa.to_degrees(),
        w.epas.swa.to_degrees(),
        d8.chassis.lateral_acceleration,
        w.chassis.lateral_acceleration
    );
    assert!(d8.chassis.tie_rod_force > 0.0);
    // Measured: F_rod 2324 -> 870 N, SWA 57 -> 539 deg (the wheel winds up to the rack's end
    // stop once the front axle saturates: the driver's torque no longer meets a rising force).
    assert!(w.chassis.tie_rod_force < 0.5 * d8.chassis.tie_rod_force);
    assert!(w.epas.swa > 2.0 * d8.epas.swa);
    // Friction bounds the lateral acceleration: at most 0.3 g-ish on the wet road.
    assert!(w.chassis.lateral_acceleration.abs() <= 0.3 * 9.81 * 1.1);
}
