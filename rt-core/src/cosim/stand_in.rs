//! What the EPAS feels from the road while the chassis is missing.
//!
//! Holding the last tie-rod force for longer than a few chassis steps takes the steering's
//! centring stiffness away: the driver's torque and the assist keep acting, nothing pushes
//! back harder as the rack moves, and the rack runs off (default plant at 80 km/h: SWA
//! 17 -> 113 deg in a 500 ms outage). A chassis that joins then finds its front tyres beyond
//! their peak, where the aligning moment collapses, and the coupled plant ends at the lock.
//!
//! The stand-in keeps the held force and adds the chassis' own steady-state gradient
//! `dF_rod / dx_rack` at the current speed around the rack position the held force belongs to:
//! a linear road load, exact for small excursions, computed once from the chassis model (no
//! second set of parameters to keep consistent). Measured with the default plant (test
//! `chassis_outage` in rt-core/tests/cosim_faults.rs): through the same 500 ms outage SWA stays
//! within a few degrees of the fault-free run, and a chassis that joins cold brings it back to
//! within 0.1 deg in about 5 s.

use crate::chassis::{Chassis, ChassisInput, ChassisParams};

/// Speed spacing of the gradient table, m/s.
pub const GRADIENT_SPEED_STEP: f64 = 2.5;
/// Entries of the gradient table: 0 to 70 m/s (252 km/h); faster reads the last entry.
pub const GRADIENT_SPEEDS: usize = 29;
/// Rack offset the gradient is taken at, m: well inside the tyres' linear range (0.5 mm is
/// about 0.2 deg of road-wheel angle with the default kinematics).
const PROBE_OFFSET: f64 = 5e-4;
/// Pre-roll step and its limit: the steady state is reached when the force changes by less
/// than [`SETTLED`] of itself over a step.
const PREROLL_DT: f64 = 0.01;
const PREROLL_MAX_STEPS: usize = 3000;
const SETTLED: f64 = 1e-9;

/// `dF_rod / dx_rack` of the chassis in steady-state cornering, N/m, tabulated over speed.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RackLoadGradient {
    per_speed: [f64; GRADIENT_SPEEDS],
}

impl RackLoadGradient {
    /// Drives a copy of the chassis with the rack held at a small offset until its tie-rod force
    /// is steady, at every tabulated speed. Costs a few tens of milliseconds: call it at set-up,
    /// never in a loop. A negative gradient (a vehicle that would pull the rack further) is
    /// stored as 0: the stand-in then only holds.
    pub fn from_chassis(params: &ChassisParams) -> Self {
        let mut per_speed = [0.0; GRADIENT_SPEEDS];
        for (i, k) in per_speed.iter_mut().enumerate() {
            let speed = i as f64 * GRADIENT_SPEED_STEP;
            *k = (steady_tie_rod_force(params, speed, PROBE_OFFSET) / PROBE_OFFSET).max(0.0);
        }
        Self { per_speed }
    }

    /// Gradient at `speed` (m/s), N/m: linear between entries, clamped at the table's ends.
    pub fn at(&self, speed: f64) -> f64 {
        let s = if speed.is_finite() {
            speed.max(0.0)
        } else {
            0.0
        };
        let x = s / GRADIENT_SPEED_STEP;
        let i = (x.floor() as usize).min(GRADIENT_SPEEDS - 1);
        let j = (i + 1).min(GRADIENT_SPEEDS - 1);
        let w = (x - i as f64).clamp(0.0, 1.0);
        self.per_speed[i] * (1.0 - w) + self.per_speed[j] * w
    }
}

/// The chassis' steady tie-rod force with the rack held at `rack_position`, N.
fn steady_tie_rod_force(params: &ChassisParams, speed: f64, rack_position: f64) -> f64 {
    let mut chassis = Chassis::new(params);
    let mut state = chassis.state();
    state[crate::chassis::idx::RACK_POSITION] = rack_position;
    chassis.set_state(&state);
    let input = ChassisInput {
        rack_velocity: 0.0,
        vehicle_speed: speed,
    };
    let mut force = chassis.output().tie_rod_force;
    for _ in 0..PREROLL_MAX_STEPS {
        let next = chassis.step(&input, PREROLL_DT).tie_rod_force;
        let settled = (next - force).abs() <= SETTLED * next.abs().max(1.0);
        force = next;
        if settled {
            break;
        }
    }
    force
}

/// The road load the EPAS uses while the chassis is stale: the last received tie-rod force plus
/// the gradient times the rack's excursion from where that force was computed.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RackLoadStandIn {
    gradient: RackLoadGradient,
    held_force: f64,
    held_rack_position: f64,
}

impl RackLoadStandIn {
    pub fn new(gradient: RackLoadGradient, initial_force: f64) -> Self {
        Self {
            gradient,
            held_force: initial_force,
            held_rack_position: 0.0,
        }
    }

    /// A fresh chassis force and the rack position it was computed from.
    pub fn hold(&mut self, tie_rod_force: f64, rack_position: f64) {
        self.held_force = tie_rod_force;
        self.held_rack_position = rack_position;
    }

    /// The force held.
    pub fn held_force(&self) -> f64 {
        self.held_force
    }

    /// The stand-in force with the rack at `rack_position` (m) and the vehicle at `speed` (m/s),
    /// N.
    pub fn force(&self, rack_position: f64, speed: f64) -> f64 {
        let excursion = rack_position - self.held_rack_position;
        if !excursion.is_finite() {
            return self.held_force;
        }
        self.held_force + self.gradient.at(speed) * excursion
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::PlantConfig;

    #[test]
    fn gradient_is_a_centring_spring_growing_with_speed() {
        let p = PlantConfig::embedded_default().chassis;
        let g = RackLoadGradient::from_chassis(&p);
        // Positive (centring) at road speed, growing from 10 to 30 m/s (more aligning moment per
        // rack travel as the yaw response stiffens the front slip).
        let (k10, k30) = (g.at(10.0), g.at(30.0));
        assert!(k10 > 0.0 && k30 > k10, "k(10) {k10}, k(30) {k30}");
        // Interpolation and clamping.
        let mid = g.at(11.25);
        assert!((mid - 0.5 * (g.at(10.0) + g.at(12.5))).abs() < 1e-9 * mid.abs());
        assert_eq!(g.at(1e3), g.at(70.0));
        assert_eq!(g.at(-5.0), g.at(0.0));
        assert_eq!(g.at(f64::NAN), g.at(0.0));
    }

    #[test]
    fn gradient_matches_the_chassis_at_a_larger_offset_in_the_linear_range() {
        // Linear range: the force at 3x the probe offset is 3x the force at the probe offset,
        // within 2 %.
        let p = PlantConfig::embedded_default().chassis;
        let g = RackLoadGradient::from_chassis(&p);
        let speed = 22.0;
        let x = 3.0 * PROBE_OFFSET;
        let f = steady_tie_rod_force(&p, speed, x);
        let predicted = g.at(speed) * x;
        assert!(
            (f - predicted).abs() < 0.02 * f.abs(),
            "chassis {f} N vs gradient {predicted} N"
        );
    }

    #[test]
    fn stand_in_holds_the_force_at_its_rack_position_and_adds_the_spring() {
        let p = PlantConfig::embedded_default().chassis;
        let g = RackLoadGradient::from_chassis(&p);
        let mut s = RackLoadStandIn::new(g, 0.0);
        s.hold(1500.0, 0.003);
        assert_eq!(s.force(0.003, 22.0), 1500.0);
        let k = g.at(22.0);
        assert!((s.force(0.004, 22.0) - (1500.0 + k * 0.001)).abs() < 1e-6);
        assert_eq!(s.force(f64::NAN, 22.0), 1500.0);
    }
}
