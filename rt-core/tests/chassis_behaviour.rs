//! Nonlinear behaviour of the reduced chassis: saturation, low speed, tie-rod force, signs,
//! kinematics, step accuracy, determinism, configuration errors.

use rt_core::chassis::{idx, Chassis, ChassisInput, ChassisOutput, ChassisParams, ChassisVector};
use rt_core::config::{load, ConfigError, PlantConfig};

fn params() -> ChassisParams {
    load::<PlantConfig>(None, &[]).unwrap().chassis
}

fn at_rack(p: &ChassisParams, rack: f64) -> Chassis {
    let mut c = Chassis::new(p);
    let mut x = ChassisVector::zeros();
    x[idx::RACK_POSITION] = rack;
    c.set_state(&x);
    c
}

fn settle(c: &mut Chassis, u: f64, seconds: f64) -> ChassisOutput {
    let input = ChassisInput {
        rack_velocity: 0.0,
        vehicle_speed: u,
    };
    let mut out = c.output();
    for _ in 0..(seconds / 0.01) as usize {
        out = c.step(&input, 0.01);
    }
    out
}

fn finite(o: &ChassisOutput) -> bool {
    [
        o.tie_rod_force,
        o.yaw_rate,
        o.lateral_velocity,
        o.lateral_acceleration,
        o.road_wheel_angle_left,
        o.road_wheel_angle_right,
        o.rack_position,
    ]
    .iter()
    .all(|v| v.is_finite())
}

#[test]
fn tyre_force_saturates_at_mu_fz() {
    let c = Chassis::new(&params());
    for tyre in c.tyres() {
        for scale in [0.3, 0.7, 1.0, 1.5, 2.0] {
            let fz = scale * tyre.fz0;
            let peak = tyre.peak_force(fz);
            let mut max = 0.0_f64;
            for i in 0..=3000 {
                let a = i as f64 * 1.5 / 3000.0;
                let f = tyre.lateral_force(a, fz);
                assert!(f <= peak * (1.0 + 1e-12), "exceeds mu Fz");
                assert_eq!(f, -tyre.lateral_force(-a, fz));
                max = max.max(f);
            }
            assert!(max > 0.9999 * peak, "peak {max} vs mu Fz {peak}");
            if scale == 1.0 {
                let mu = c.params().tyre.friction;
                assert!((peak / (mu * fz) - 1.0).abs() < 1e-12);
            }
        }
    }
}

#[test]
fn vehicle_lateral_acceleration_saturates_near_mu_g() {
    let p = params();
    let mu_g = p.tyre.friction * p.gravity;
    for rack in [0.03, 0.06, 0.1, 0.15] {
        let mut c = at_rack(&p, rack);
        let out = settle(&mut c, 80.0 / 3.6, 10.0);
        assert!(finite(&out));
        println!("rack {rack} m: ay {:.3} m/s^2", out.lateral_acceleration);
        assert!(out.lateral_acceleration > 0.0);
        assert!(out.lateral_acceleration <= mu_g * 1.001, "{out:?}");
    }
    let mut c = at_rack(&p, 0.06);
    let out = settle(&mut c, 80.0 / 3.6, 10.0);
    assert!(out.lateral_acceleration > 0.7 * mu_g, "{out:?}");
}

#[test]
fn signs_and_tie_rod_force_at_3_to_4_mps2() {
    let p = params();
    let u = 80.0 / 3.6;
    // Find the rack position for 3.5 m/s^2 with two secant iterations.
    let ay_of = |rack: f64| {
        let mut c = at_rack(&p, rack);
        settle(&mut c, u, 8.0)
    };
    let mut rack = 0.005;
    for _ in 0..3 {
        let ay = ay_of(rack).lateral_acceleration;
        rack *= 3.5 / ay;
    }
    let out = ay_of(rack);
    let mirrored = ay_of(-rack);
    println!(
        "80 km/h, ay {:.3} m/s^2: rack {:.2} mm, wheels {:.4}/{:.4} rad, yaw rate {:.4} rad/s, \
         vy {:.4} m/s, tie-rod force {:.0} N",
        out.lateral_acceleration,
        rack * 1e3,
        out.road_wheel_angle_left,
        out.road_wheel_angle_right,
        out.yaw_rate,
        out.lateral_velocity,
        out.tie_rod_force
    );
    assert!((out.lateral_acceleration - 3.5).abs() < 0.05);
    assert!(out.yaw_rate > 0.0);
    assert!(out.road_wheel_angle_left > out.road_wheel_angle_right); // Ackermann: left inner
    assert!(
        out.tie_rod_force > 0.0,
        "tie-rod force resists a left steer"
    );
    assert!(
        (800.0..6000.0).contains(&out.tie_rod_force),
        "order of kN: {}",
        out.tie_rod_force
    );
    // Mirror symmetry.
    assert!((mirrored.tie_rod_force + out.tie_rod_force).abs() < 1e-6 * out.tie_rod_force);
    assert!((mirrored.yaw_rate + out.yaw_rate).abs() < 1e-9);
}

#[test]
fn tie_rod_force_centres_at_standstill_and_is_zero_straight() {
    let p = params();
    let straight = Chassis::new(&p).output();
    assert!(straight.tie_rod_force.abs() < 1e-9);
    let mut c = at_rack(&p, 0.05);
    let out = settle(&mut c, 0.0, 2.0);
    assert!(out.tie_rod_force > 0.0, "kingpin jacking centres: {out:?}");
    assert!(out.yaw_rate.abs() < 1e-12 && out.lateral_velocity.abs() < 1e-12);
}

#[test]
fn low_speed_and_standstill_stay_finite_and_bounded() {
    let p = params();
    for u in [0.0, 0.1, -0.1, 0.5, 2.0] {
        for dt in [0.001, 0.01, 0.02] {
            let mut c = Chassis::new(&p);
            let n = (30.0 / dt) as usize;
            let mut worst = 0.0_f64;
            for k in 0..n {
                let t = k as f64 * dt;
                let input = ChassisInput {
                    rack_velocity: 0.1 * (2.0 * std::f64::consts::PI * 0.5 * t).cos(),
                    vehicle_speed: u,
                };
                let out = c.step(&input, dt);
                assert!(finite(&out), "u {u} dt {dt} t {t}: {out:?}");
                worst = worst
                    .max(out.yaw_rate.abs())
                    .max(out.lateral_velocity.abs());
            }
            assert!(worst < 0.5, "u {u} dt {dt}: |r|, |vy| up to {worst}");
        }
    }
}

#[test]
fn finite_on_extreme_finite_input() {
    let p = params();
    let mut c = Chassis::new(&p);
    for (v, u) in [
        (5.0, 70.0),
        (-5.0, 70.0),
        (0.0, 1e3),
        (1e3, 0.0),
        (-1e3, -30.0),
    ] {
        for _ in 0..200 {
            let out = c.step(
                &ChassisInput {
                    rack_velocity: v,
                    vehicle_speed: u,
                },
                0.02,
            );
            assert!(finite(&out), "{v} {u}: {out:?}");
        }
    }
    // Non-positive or non-finite dt leaves the state alone.
    let x = c.state();
    c.step(&ChassisInput::default(), f64::NAN);
    c.step(&ChassisInput::default(), -1.0);
    assert_eq!(c.state(), x);
}

#[test]
fn steering_ratio_16_with_the_configured_pinion_and_ackermann() {
    let c = Chassis::new(&params());
    let k = c.kinematics();
    let pinion = rt_core::config::PlantConfig::embedded_default()
        .epas
        .rack
        .pinion_radius;
    let ratio = k.overall_ratio(pinion);
    println!("overall steering ratio at {pinion} m pinion radius: {ratio:.4}");
    assert!((ratio / 16.0 - 1.0).abs() < 0.005, "{ratio}");
    let (al, ar) = k.steering_arms(0.0);
    println!("effective steering arms at centre: {al:.4} / {ar:.4} m");
    let a = k.at(0.05);
    assert!(a.left > a.right && a.left > 0.0);
    let b = k.at(-0.05);
    assert!((b.left + a.right).abs() < 1e-12 && (b.right + a.left).abs() < 1e-12);
}

#[test]
fn coarse_steps_match_a_fine_reference() {
    // Same zero-order-hold input at 20 ms; 1 ms steps vs 20 ms steps (8 sub-steps).
    let p = params();
    let run = |dt: f64| {
        let mut c = Chassis::new(&p);
        let per = (0.02 / dt).round() as usize;
        let mut out = c.output();
        for k in 0..250 {
            let t = k as f64 * 0.02;
            let input = ChassisInput {
                rack_velocity: 0.02 * (2.0 * std::f64::consts::PI * 1.0 * t).sin(),
                vehicle_speed: 80.0 / 3.6,
            };
            for _ in 0..per {
                out = c.step(&input, dt);
            }
        }
        out
    };
    let fine = run(0.001);
    let coarse = run(0.02);
    let rel = |a: f64, b: f64| (a - b).abs() / b.abs().max(1e-3);
    println!("fine {fine:?}\ncoarse {coarse:?}");
    assert!(rel(coarse.yaw_rate, fine.yaw_rate) < 1e-4);
    assert!(rel(coarse.tie_rod_force, fine.tie_rod_force) < 1e-4);
}

#[test]
fn deterministic() {
    let p = params();
    let mut a = Chassis::new(&p);
    let mut b = Chassis::new(&p);
    for k in 0..500 {
        let input = ChassisInput {
            rack_velocity: 0.03 * (k as f64 * 0.05).sin(),
            vehicle_speed: 25.0,
        };
        assert_eq!(a.step(&input, 0.01), b.step(&input, 0.01));
    }
    assert_eq!(a.state(), b.state());
}

#[test]
fn config_errors_name_the_key() {
    let err = load::<PlantConfig>(None, &["chassis.tyre.friction=-1".into()]).unwrap_err();
    match err {
        ConfigError::Invalid { key, .. } => assert_eq!(key, "chassis.tyre.friction"),
        e => panic!("{e}"),
    }
    let err = load::<PlantConfig>(
        None,
        &["chassis.steering.wheel_angle_left=[0.0, 1.0]".into()],
    )
    .unwrap_err();
    match err {
        ConfigError::Invalid { key, .. } => assert_eq!(key, "chassis.steering.wheel_angle_left"),
        e => panic!("{e}"),
    }
    let err = load::<PlantConfig>(None, &["chassis.mass=0".into()]).unwrap_err();
    assert!(matches!(err, ConfigError::Invalid { ref key, .. } if key == "chassis.mass"));
}

/// NRMSE (normalised by the reference's range) of yaw rate and tie-rod force of a 5 s sine
/// steer at 80 km/h (~3.5 m/s^2 peak), 10 ms zero-order-hold steps, for a given max_substep,
/// against 0.25 ms sub-steps.
fn substep_error(max_substep: f64) -> (f64, f64) {
    let run = |h: f64| {
        let p = load::<PlantConfig>(None, &[format!("chassis.max_substep={h}")])
            .unwrap()
            .chassis;
        let mut c = Chassis::new(&p);
        (0..500)
            .map(|k| {
                let t = k as f64 * 0.01;
                let w = 2.0 * std::f64::consts::PI * 0.5;
                let input = ChassisInput {
                    rack_velocity: 0.0054 * w * (w * t).cos(),
                    vehicle_speed: 80.0 / 3.6,
                };
                let o = c.step(&input, 0.01);
                (o.yaw_rate, o.tie_rod_force)
            })
            .collect::<Vec<_>>()
    };
    let reference = run(0.00025);
    let test = run(max_substep);
    let nrmse = |f: fn(&(f64, f64)) -> f64| {
        let (lo, hi) = reference
            .iter()
            .map(f)
            .fold((f64::MAX, f64::MIN), |(l, h), v| (l.min(v), h.max(v)));
        let mse = reference
            .iter()
            .zip(&test)
            .map(|(a, b)| (f(a) - f(b)).powi(2))
            .sum::<f64>()
            / reference.len() as f64;
        mse.sqrt() / (hi - lo)
    };
    (nrmse(|s| s.0), nrmse(|s| s.1))
}

#[test]
fn default_substep_is_accurate_for_the_sine_manoeuvre() {
    let default = params().max_substep;
    for h in [0.01, 0.005, 0.0025, default] {
        let (r, f) = substep_error(h);
        println!("max_substep {h}: NRMSE yaw rate {r:.2e}, tie-rod force {f:.2e}");
    }
    let (r, f) = substep_error(default);
    assert!(r < 1e-4 && f < 1e-4, "{r:e} {f:e}");
}
