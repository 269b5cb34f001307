//! The soak's faults, offline: the same Jacobi steppers as the real-time loops, with the
//! driver's torque cut (the CAN link's hold-then-fade) or the chassis missing for a while and
//! then joining cold, so that what the plant *should* do after a fault is known without a clock.
//! Used to choose the soak's settle time and to test the stale-chassis stand-in.

use super::{ChassisStepper, Coupling, EpasStepper, RackLoadGradient, RackLoadStandIn};
use crate::chassis::Chassis;
use crate::config::PlantConfig;
use crate::epas::EpasOutput;
use crate::scenario::Scenario;

/// The driver's torque stream stops at `start` for `duration` (s): the plant's link holds the
/// last value for `link_timeout`, then fades it linearly to zero over `fade` (the bridge's
/// behaviour); the stream returns at `start + duration`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TorqueCut {
    pub start: f64,
    pub duration: f64,
    pub link_timeout: f64,
    pub fade: f64,
}

/// No chassis from `start` for `duration` (s); then a new chassis joins from rest (its rack
/// position is the EPAS's at every step, as always).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ChassisOutage {
    pub start: f64,
    pub duration: f64,
    /// While stale: the stand-in rack load (true) or the held force alone.
    pub stand_in: bool,
    /// Missed chassis steps before the stand-in takes over (`runtime.chassis_stale_steps`).
    pub stale_steps: u64,
}

/// What to inject.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct OfflineFaults {
    pub torque_cut: Option<TorqueCut>,
    pub chassis_outage: Option<ChassisOutage>,
}

/// Runs `scenario` for `duration` s (its profiles continue past its own duration: a sine keeps
/// going, as the soak's simulator does) with 1 ms EPAS ticks and the configured chassis period
/// and coupling; returns the EPAS output after every tick.
pub fn run_with_faults(
    config: &PlantConfig,
    scenario: &Scenario,
    duration: f64,
    faults: &OfflineFaults,
) -> Vec<EpasOutput> {
    let rt = &config.runtime;
    let dt1 = rt.period_us as f64 * 1e-6;
    let n = rt.chassis_ratio().max(1) as usize;
    let dt2 = dt1 * n as f64;
    let coupling: Coupling = rt.coupling();
    let mut epas = EpasStepper::new(config, coupling, dt1, dt2);
    let mut chassis = ChassisStepper::new(config, coupling, dt2);
    let initial_force = Chassis::new(&config.chassis).output().tie_rod_force;
    let mut stand_in = RackLoadStandIn::new(
        RackLoadGradient::from_chassis(&config.chassis),
        initial_force,
    );
    let steps = (duration / dt1).round() as usize;
    let mut force = initial_force;
    // The chassis step of the previous macro step (force, energy): what boundary m receives.
    let mut pending: Option<(f64, f64)> = None;
    let mut epas_energy = 0.0;
    let mut stale = 0u64;
    let mut was_out = false;
    let mut out = Vec::with_capacity(steps);
    for k in 0..steps {
        let t = k as f64 * dt1;
        let mut driver = scenario.sample(t);
        if let Some(cut) = faults.torque_cut {
            let since = t - cut.start;
            if since >= 0.0 && since < cut.duration {
                let held = scenario.sample(cut.start).steering_torque;
                let fade = if since < cut.link_timeout {
                    1.0
                } else if cut.fade > 0.0 {
                    (1.0 - (since - cut.link_timeout) / cut.fade).clamp(0.0, 1.0)
                } else {
                    0.0
                };
                driver.steering_torque = held * fade;
            }
        }
        if k % n == 0 {
            let e = epas.output();
            // EPAS side of boundary m, as the real-time loop does it.
            match pending.take() {
                Some((f, energy)) => {
                    force = f;
                    stale = 0;
                    stand_in.hold(f, e.rack_position);
                    epas.on_boundary(f, energy);
                }
                None if k == 0 => {
                    epas.on_boundary(initial_force, 0.0);
                }
                None => {
                    stale += 1;
                    if let Some(o) = faults.chassis_outage {
                        if o.stand_in && stale >= o.stale_steps.max(1) {
                            force = stand_in.force(e.rack_position, driver.vehicle_speed);
                        }
                    }
                    // No chassis step happened: a zero residual, no energy correction.
                    epas.on_boundary(force, epas_energy);
                }
            }
            epas_energy = 0.0;
            // Chassis side: step m runs unless the chassis is out.
            let chassis_out = faults
                .chassis_outage
                .is_some_and(|o| t >= o.start - 1e-9 && t < o.start + o.duration - 1e-9);
            if chassis_out {
                was_out = true;
            } else {
                if was_out {
                    chassis = ChassisStepper::new(config, coupling, dt2);
                    was_out = false;
                }
                // A failed step (not the native chassis) leaves boundary m+1 stale.
                pending = chassis
                    .macro_step(
                        e.rack_velocity,
                        e.rack_position,
                        driver.vehicle_speed,
                        driver.road_friction,
                    )
                    .ok()
                    .map(|(c, energy)| (c.tie_rod_force, energy));
            }
        }
        let (o, f) = epas.tick(k % n, &driver);
        epas_energy += f * o.rack_velocity * dt1;
        out.push(o);
    }
    out
}
