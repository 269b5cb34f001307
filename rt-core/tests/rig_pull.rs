//! Virtual steering rig, controller off (paper Figs 3, 4): the hysteresis half-widths equal the
//! friction the parameters imply, within 5 %.

use rt_core::epas::{EpasParams, LuGre};
use rt_core::rig::{pull_by_rack, pull_by_torque, PULL_BY_RACK_SPEED, PULL_BY_TORQUE_RATE_DEG_S};

/// Sliding friction of column and rack at the steady rig speeds, and the motor's viscous drag
/// reflected to the rack (c_m N^2 v): the torque (or force) the robot must supply while moving.
fn implied(p: &EpasParams, swa_rate: f64) -> (f64, f64) {
    let r = p.rack.pinion_radius;
    let n = p.belt.motor_rad_per_rack_m();
    let v = swa_rate * r;
    let col = LuGre::new(&p.column_friction).steady_state_force(swa_rate);
    let rack = LuGre::new(&p.rack_friction).steady_state_force(v) + p.motor.damping * n * n * v;
    (col, rack)
}

#[test]
fn pull_by_torque_half_width_is_the_implied_friction() {
    let p = EpasParams::default_config();
    let run = pull_by_torque(&p, None);
    let w = PULL_BY_TORQUE_RATE_DEG_S.to_radians();
    let (col, rack) = implied(&p, w);
    let oracle = col + rack * p.rack.pinion_radius;
    println!(
        "pull-by-torque half-width {} Nm, implied {oracle} Nm",
        run.hysteresis_half_width
    );
    assert_eq!(run.unit, "Nm");
    assert!(run.samples.len() > 1000);
    assert!(
        (run.hysteresis_half_width - oracle).abs() < 0.05 * oracle,
        "half-width {} vs implied {oracle}",
        run.hysteresis_half_width
    );
}

#[test]
fn pull_by_rack_half_width_is_the_implied_friction() {
    let p = EpasParams::default_config();
    let run = pull_by_rack(&p, None);
    let w = PULL_BY_RACK_SPEED / p.rack.pinion_radius;
    let (col, rack) = implied(&p, w);
    let oracle = rack + col / p.rack.pinion_radius;
    println!(
        "pull-by-rack half-width {} N, implied {oracle} N",
        run.hysteresis_half_width
    );
    assert_eq!(run.unit, "N");
    assert!(
        (run.hysteresis_half_width - oracle).abs() < 0.05 * oracle,
        "half-width {} vs implied {oracle}",
        run.hysteresis_half_width
    );
}

#[test]
fn rig_half_width_follows_the_friction_parameters() {
    // doubling the rack's Coulomb/static levels raises the half-width by the implied amount
    let mut p = EpasParams::default_config();
    p.rack_friction.coulomb *= 2.0;
    p.rack_friction.static_level *= 2.0;
    let run = pull_by_torque(&p, None);
    let (col, rack) = implied(&p, PULL_BY_TORQUE_RATE_DEG_S.to_radians());
    let oracle = col + rack * p.rack.pinion_radius;
    assert!((run.hysteresis_half_width - oracle).abs() < 0.05 * oracle);
}
