//! Mechanics plus controller: one 1 ms tick of the EPAS plant.

use super::controller::{ControllerInput, EpasController};
use super::mechanics::EpasMechanics;
use super::params::{ControllerParams, EpasParams};
use super::{EpasInput, EpasOutput};

/// Inputs of one plant tick.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct PlantInput {
    /// Driver torque on the steering wheel [Nm].
    pub steering_torque: f64,
    /// Tie-rod force along the rack [N], positive opposing positive rack motion.
    pub tie_rod_force: f64,
    /// Vehicle speed [m/s].
    pub vehicle_speed: f64,
    /// External (lane keeping) request [Nm handwheel-equivalent].
    pub external_request: f64,
    pub external_enable: bool,
}

/// The EPAS plant: the controller samples the current measurements, then the mechanics advance.
#[derive(Clone, Debug)]
pub struct EpasPlant {
    pub mechanics: EpasMechanics,
    pub controller: EpasController,
}

impl EpasPlant {
    pub fn new(p: &EpasParams, c: &ControllerParams) -> Self {
        Self {
            mechanics: EpasMechanics::new(p),
            controller: EpasController::new(c),
        }
    }

    /// One tick: controller from the measurements at the start of the tick (torsion-bar angle,
    /// motor speed), then the mechanics over `dt` with that motor torque held.
    pub fn tick(&mut self, u: &PlantInput, dt: f64) -> EpasOutput {
        let motor_torque = self.controller_torque(u, dt);
        self.mechanics.step(
            &EpasInput {
                steering_torque: u.steering_torque,
                tie_rod_force: u.tie_rod_force,
                motor_torque,
            },
            dt,
        )
    }

    /// Runs only the controller part of a tick and returns the motor torque (for reference
    /// solvers that integrate the mechanics themselves).
    pub fn controller_torque(&mut self, u: &PlantInput, dt: f64) -> f64 {
        let y = self.mechanics.output();
        self.controller.step(
            &ControllerInput {
                vehicle_speed: u.vehicle_speed,
                torsion_bar_angle: y.torsion_bar_angle,
                motor_speed: y.motor_speed,
                external_request: u.external_request,
                external_enable: u.external_enable,
            },
            dt,
        )
    }
}
