//! Assist on, rack loaded with a constant force, steering wheel held by a robot: the steady
//! handwheel torque is what the assist map implies, T + A(T, v) = F r_p, within 2 %.

use rt_core::epas::{ControllerParams, EpasParams, EpasPlant, PlantInput};

/// Independent bilinear interpolation of the configured table (odd in torque, clamped).
fn map(c: &ControllerParams, t: f64, kmh: f64) -> f64 {
    let a = &c.assist;
    let seg = |bp: &[f64], x: f64| -> (usize, f64) {
        let x = x.clamp(bp[0], bp[bp.len() - 1]);
        let i = (0..bp.len() - 1).find(|&i| x <= bp[i + 1]).unwrap();
        (i, (x - bp[i]) / (bp[i + 1] - bp[i]))
    };
    let (i, fi) = seg(&a.torque_nm, t.abs());
    let (j, fj) = seg(&a.speed_kmh, kmh);
    let row = |r: usize| a.assist_nm[r][i] * (1.0 - fi) + a.assist_nm[r][i + 1] * fi;
    t.signum() * (row(j) * (1.0 - fj) + row(j + 1) * fj)
}

#[test]
fn steady_handwheel_torque_matches_assist_map() {
    let mut p = EpasParams::default_config();
    // no mechanical friction: otherwise the held equilibrium is any point inside the band
    p.column_friction.enabled = false;
    p.rack_friction.enabled = false;
    let mut c = ControllerParams::default_config();
    // nothing to compensate without mechanical friction; its negative slope at zero speed
    // would only slow the settling of the friction-free plant
    c.friction.enabled = false;
    let r_p = p.rack.pinion_radius;
    let gain = p.belt.motor_rad_per_rack_m() * r_p / c.motor_per_pinion; // = 1 up to rounding
    for (kmh, load) in [
        (0.0, 3000.0),
        (0.0, 6000.0),
        (50.0, 1500.0),
        (100.0, 800.0),
        (20.0, -2500.0),
    ] {
        // oracle: solve T + gain A(T) = F r_p by bisection (left side increasing in T)
        let target = load * r_p;
        let (mut lo, mut hi) = (-50.0, 50.0);
        for _ in 0..200 {
            let mid = 0.5 * (lo + hi);
            if mid + gain * map(&c, mid, kmh) < target {
                lo = mid;
            } else {
                hi = mid;
            }
        }
        let oracle = 0.5 * (lo + hi);

        let mut plant = EpasPlant::new(&p, &c);
        let (kp, kd, hold) = (50.0, 1.0, 0.2);
        let mut ts = 0.0;
        for _ in 0..6000 {
            let y = plant.mechanics.output();
            ts = kp * (hold - y.swa) - kd * y.swa_rate;
            plant.tick(
                &PlantInput {
                    steering_torque: ts,
                    tie_rod_force: load,
                    vehicle_speed: kmh / 3.6,
                    external_request: 0.0,
                    external_enable: false,
                },
                1e-3,
            );
        }
        let y = plant.mechanics.output();
        assert!(
            y.swa_rate.abs() < 1e-4 && y.rack_velocity.abs() < 1e-6,
            "not steady: {y:?}"
        );
        assert!(
            (ts - oracle).abs() < 0.02 * oracle.abs(),
            "{kmh} km/h, {load} N: handwheel torque {ts} vs map {oracle}"
        );
    }
}
