//! Vehicle-model mode of the simulator emulator (`runtime.chassis = "can"` on the plant): the
//! simulator side runs a vehicle model, rt-core's reduced chassis ([`ChassisStepper`], the
//! plant's own, with its configuration), from the RACK_STATE frames it receives and sends the
//! tie-rod force back as RACK_LOAD, as a simulator backend with its own vehicle model does.
//!
//! It steps on the first RACK_STATE of each of the plant's chassis steps (RS_MacroStep
//! changes), from that frame's rack position and velocity, and the RACK_LOAD goes out at once:
//! the plant's own Jacobi coupling, chassis step `j` from the EPAS state at boundary `j n`, its
//! force used at boundary `(j + 1) n`. A DBC without RS_MacroStep: it steps on its own
//! period from the newest RACK_STATE.

use rt_core::chassis::slot::ChassisModel;
use rt_core::config::PlantConfig;
use rt_core::cosim::{ChassisStepper, Coupling};

/// The simulator's vehicle model; see the module documentation.
#[derive(Clone, Debug)]
pub struct VehicleModel {
    stepper: ChassisStepper,
    /// RS_MacroStep of the last step.
    last_macro: Option<u8>,
    /// Rack (position, velocity) of the boundary frame not yet stepped from.
    boundary: Option<(f64, f64)>,
    /// Steps due (more than 1: frames were missed).
    pending: u32,
    /// The newest rack state (position, velocity), for a DBC without RS_MacroStep.
    newest: (f64, f64),
    /// Emulator ticks per model step without RS_MacroStep.
    period_ticks: u64,
    ticks: u64,
    force: f64,
    steps: u64,
    missed: u64,
}

/// What the vehicle model did.
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize)]
pub struct VehicleStats {
    /// Model steps computed.
    pub steps: u64,
    /// Plant chassis steps whose boundary frame never arrived (jumps of RS_MacroStep).
    pub missed: u64,
    /// The newest tie-rod force, N.
    pub force_n: f64,
}

impl VehicleModel {
    /// The plant's reduced chassis with `config` (its `[chassis]` and chassis period), its
    /// rack-velocity input predicted with `coupling`; `tick`: the emulator's tick, s.
    pub fn new(config: &PlantConfig, coupling: Coupling, tick_s: f64) -> Self {
        let dt2 = config.runtime.chassis_period_us as f64 * 1e-6;
        let stepper = ChassisStepper::new(config, coupling, dt2);
        let force = stepper.model.output().tie_rod_force;
        Self {
            stepper,
            last_macro: None,
            boundary: None,
            pending: 0,
            newest: (0.0, 0.0),
            period_ticks: ((dt2 / tick_s).round() as u64).max(1),
            ticks: 0,
            force,
            steps: 0,
            missed: 0,
        }
    }

    /// A RACK_STATE frame: rack position (m), velocity (m/s), RS_MacroStep (modulo 16).
    pub fn on_rack_state(&mut self, position: f64, velocity: f64, macro_step: Option<u8>) {
        self.newest = (position, velocity);
        let Some(k) = macro_step else {
            return;
        };
        let steps = match self.last_macro {
            None => 1,
            Some(l) => u32::from(k.wrapping_sub(l) & 0x0F),
        };
        self.last_macro = Some(k);
        if steps > 0 {
            self.pending += steps;
            self.boundary = Some((position, velocity));
        }
    }

    /// One emulator tick after its frames: steps when due, at `speed` (m/s) on a road of
    /// friction scale `road_friction` (-, 1 = the configured road). Returns the new force (N)
    /// when it stepped.
    pub fn tick(&mut self, speed: f64, road_friction: f64) -> Option<f64> {
        let (x, v) = if self.last_macro.is_some() {
            let b = self.boundary.take()?;
            // Steps missed between boundaries: the plant's chassis steps on regardless, the
            // model takes one step from the newest boundary (counted).
            self.missed += u64::from(self.pending.saturating_sub(1));
            self.pending = 0;
            b
        } else {
            self.ticks += 1;
            if self.ticks < self.period_ticks {
                return None;
            }
            self.ticks = 0;
            self.newest
        };
        // The native model never fails a step; were it to, the previous force stands.
        if let Ok((out, _energy)) = self.stepper.macro_step(v, x, speed, road_friction) {
            self.force = out.tie_rod_force;
        }
        self.steps += 1;
        Some(self.force)
    }

    /// The newest tie-rod force, N.
    pub fn force(&self) -> f64 {
        self.force
    }

    /// Counters.
    pub fn stats(&self) -> VehicleStats {
        VehicleStats {
            steps: self.steps,
            missed: self.missed,
            force_n: self.force,
        }
    }
}

/// A road-friction profile the emulator sends as ROAD_FRICTION: piecewise constant in the
/// source's time.
#[derive(Clone, Debug, PartialEq)]
pub struct FrictionProfile {
    /// (from time s, friction scale), times increasing.
    points: Vec<(f64, f64)>,
}

impl FrictionProfile {
    /// `0.4` (constant) or `T:MU,T:MU,...` (`0:1,2:0.3,3.5:1`: 1.0 from 0 s, 0.3 from 2 s,
    /// 1.0 again from 3.5 s). Scales must be finite and non-negative, times increasing.
    pub fn parse(s: &str) -> Result<Self, String> {
        let mut points = Vec::new();
        for item in s.split(',').map(str::trim).filter(|p| !p.is_empty()) {
            let (t, mu) = match item.split_once(':') {
                Some((t, mu)) => (t.trim(), mu.trim()),
                None => ("0", item),
            };
            let t: f64 = t
                .parse()
                .map_err(|_| format!("road friction `{item}`: bad time `{t}` (want T:MU)"))?;
            let mu: f64 = mu
                .parse()
                .map_err(|_| format!("road friction `{item}`: bad scale `{mu}`"))?;
            if !(t.is_finite() && t >= 0.0 && mu.is_finite() && mu >= 0.0) {
                return Err(format!(
                    "road friction `{item}`: time and scale must be finite and >= 0"
                ));
            }
            if points.last().is_some_and(|&(t0, _)| t <= t0) {
                return Err(format!("road friction `{item}`: times must increase"));
            }
            points.push((t, mu));
        }
        if points.is_empty() {
            return Err("road friction: no value (e.g. 0.4 or 0:1,2:0.3)".into());
        }
        Ok(Self { points })
    }

    /// The scale at `t` (s): the last point at or before it (the first before the first).
    pub fn at(&self, t: f64) -> f64 {
        let i = self.points.partition_point(|p| p.0 <= t);
        self.points[i.saturating_sub(1)].1
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn friction_profile_parses_and_holds() {
        let p = FrictionProfile::parse("0:1, 2:0.3,3.5:1").unwrap();
        assert_eq!(p.at(0.0), 1.0);
        assert_eq!(p.at(1.99), 1.0);
        assert_eq!(p.at(2.0), 0.3);
        assert_eq!(p.at(10.0), 1.0);
        assert_eq!(FrictionProfile::parse("0.4").unwrap().at(5.0), 0.4);
        for bad in ["", "x", "1:0.2,0.5:1", "0:-1", "0:nan"] {
            assert!(FrictionProfile::parse(bad).is_err(), "{bad}");
        }
    }

    #[test]
    fn vehicle_steps_once_per_plant_chassis_step_and_counts_missed_ones() {
        let config = PlantConfig::embedded_default();
        let mut v = VehicleModel::new(&config, Coupling::ZeroOrderHold, 1e-3);
        assert_eq!(v.tick(20.0, 1.0), None, "nothing received");
        v.on_rack_state(0.0, 0.0, Some(0));
        v.on_rack_state(0.0, 0.0, Some(0));
        assert!(v.tick(20.0, 1.0).is_some());
        assert_eq!(v.tick(20.0, 1.0), None, "same chassis step");
        // A left rack displacement: the road pushes back, positive force (opposing it).
        v.on_rack_state(0.005, 0.05, Some(1));
        v.on_rack_state(0.0051, 0.05, Some(1));
        let f = v.tick(20.0, 1.0).unwrap();
        assert!(f > 0.0, "{f}");
        // Two boundary frames lost: 1 -> 4 is three steps, one computed, two missed.
        v.on_rack_state(0.006, 0.0, Some(4));
        assert!(v.tick(20.0, 1.0).is_some());
        assert_eq!(v.stats().steps, 3);
        assert_eq!(v.stats().missed, 2);
        // Wrap-around 15 -> 0 is one step.
        v.on_rack_state(0.006, 0.0, Some(15));
        v.tick(20.0, 1.0);
        v.on_rack_state(0.006, 0.0, Some(0));
        v.tick(20.0, 1.0);
        assert_eq!(v.stats().missed, 2 + 10);
    }
}
