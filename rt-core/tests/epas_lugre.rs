//! LuGre friction: steady-state sliding force and presliding behaviour.

use rt_core::epas::mechanics::{IDX_RACK_POS, IDX_RACK_VEL};
use rt_core::epas::{EpasInput, EpasMechanics, EpasParams, LuGre};

/// Sliding at an imposed velocity v with the bristle update the model uses at 1 ms: the force
/// settles at g(v) sign(v) + sigma2 v (oracle from eqs 6-8), within 1 % from 1e-5 to 1 m/s.
#[test]
fn steady_state_force_matches_stribeck_curve() {
    let p = EpasParams::default_config();
    for params in [&p.rack_friction, &p.column_friction] {
        let f = LuGre::new(params);
        let mut stiff = params.clone();
        stiff.sigma0 *= 10.0;
        for element in [f, LuGre::new(&stiff)] {
            for k in 0..=25 {
                let speed = 1e-5 * 10f64.powf(k as f64 * 5.0 / 25.0);
                for v in [speed, -speed] {
                    let mut z = 0.0;
                    // long enough for 10 bristle time constants g/(sigma0 |v|) at every speed
                    let tau = element.g(v).0 / (element.sigma0 * v.abs());
                    let steps = ((10.0 * tau / 1e-3).ceil() as usize).max(10);
                    for _ in 0..steps {
                        z = element.bristle_step(z, v, 1e-3);
                    }
                    let force = element.eval(v, z).force;
                    let (g, _) = element.g(v);
                    let oracle = g * v.signum() + params.sigma2 * v;
                    assert!(
                        (force - oracle).abs() <= 0.01 * oracle.abs(),
                        "v {v}: force {force} vs oracle {oracle}"
                    );
                }
            }
        }
    }
}

/// Same through the whole mechanics: the rack pushed along at constant speed by a stiff
/// actuator; the actuator force minus the motor's viscous drag equals the LuGre steady state.
#[test]
fn steady_state_force_through_the_mechanics() {
    let mut p = EpasParams::default_config();
    p.column_friction.enabled = false; // column just follows; no static load from it
    let n = p.belt.motor_rad_per_rack_m();
    let (kp, kd) = (1.0e6, 4.8e4);
    for v in [2e-4, 2e-3, 2e-2] {
        let mut m = EpasMechanics::new(&p);
        let (dt, steps) = (1e-4, 20_000);
        let mut force = 0.0;
        for k in 0..steps {
            let s = m.state();
            let x_ref = -0.05 + v * k as f64 * dt; // start from one side: room to travel
            if k == 0 {
                let mut s0 = s;
                s0[IDX_RACK_POS] = x_ref;
                s0[IDX_RACK_VEL] = v;
                s0[0] = x_ref / p.rack.pinion_radius;
                s0[1] = v / p.rack.pinion_radius;
                s0[2] = x_ref * n;
                s0[3] = v * n;
                m.set_state(&s0);
                continue;
            }
            force = kp * (x_ref - s[IDX_RACK_POS]) + kd * (v - s[IDX_RACK_VEL]);
            m.step(
                &EpasInput {
                    steering_torque: 0.0,
                    tie_rod_force: -force,
                    motor_torque: 0.0,
                },
                dt,
            );
        }
        let rack = LuGre::new(&p.rack_friction);
        // the free column follows at steady speed with no torsion-bar load; the motor's viscous
        // drag c_m (N v) acts through the belt as c_m N^2 v on the rack
        let oracle = rack.steady_state_force(v) + p.motor.damping * n * n * v;
        assert!(
            (force - oracle).abs() <= 0.01 * oracle,
            "v {v}: actuator force {force} vs oracle {oracle}"
        );
    }
}

/// A push below F_c on the rack, ramped up over 1 s and then held (column friction off so
/// the column adds no static stiffness). Oracles from eqs 6-8 at v -> 0 (g -> F_s):
/// the bristles settle at z = F / sigma0 (friction balances the push); the displacement adds
/// LuGre's small irreversible presliding share, x = -(F_s / sigma0) ln(1 - F / F_s), which is
/// F / sigma0 to first order. Then nothing moves any more (no drift).
#[test]
fn presliding_displacement_settles_without_drift() {
    use rt_core::epas::mechanics::IDX_Z_RACK;
    let mut p = EpasParams::default_config();
    p.column_friction.enabled = false;
    let (sigma0, fs) = (p.rack_friction.sigma0, p.rack_friction.static_level);
    for fraction in [0.1, 0.3, 0.5] {
        let push = fraction * p.rack_friction.coulomb;
        let mut m = EpasMechanics::new(&p);
        let mut at_2s = 0.0;
        for k in 0..4000 {
            let ramp = ((k as f64 + 1.0) / 1000.0).min(1.0);
            let input = EpasInput {
                steering_torque: 0.0,
                tie_rod_force: -push * ramp,
                motor_torque: 0.0,
            };
            m.step(&input, 1e-3);
            if k == 1999 {
                at_2s = m.state()[IDX_RACK_POS];
            }
        }
        let s = m.state();
        let (x, z) = (s[IDX_RACK_POS], s[IDX_Z_RACK]);
        let z_oracle = push / sigma0;
        let x_oracle = -(fs / sigma0) * (1.0 - push / fs).ln();
        assert!(
            (z - z_oracle).abs() < 0.01 * z_oracle,
            "F {push}: z {z} vs F/sigma0 {z_oracle}"
        );
        assert!(
            (x - x_oracle).abs() < 0.02 * x_oracle,
            "F {push}: x {x} vs {x_oracle}"
        );
        assert!(
            x < 1.6 * z_oracle,
            "F {push}: x {x} not near F/sigma0 {z_oracle}"
        );
        assert!(
            (x - at_2s).abs() < 1e-3 * z_oracle,
            "drift {} over 2 s",
            x - at_2s
        );
    }
}
