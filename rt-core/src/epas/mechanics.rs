//! 3-DOF EPAS mechanics (paper eqs 1-5) with LuGre friction on column and rack.
//!
//! State `x` (see the `IDX_*` constants):
//! `[delta_s, omega_s, delta_m, omega_m, x_r, v_r, z_c, z_r]` = column (steering wheel) angle
//! and rate, motor angle and rate, rack position and velocity, column and rack bristle states.
//!
//! ```text
//! T_tb   = k_tb (delta_s - x_r/r_p) + c_tb (omega_s - v_r/r_p)          torsion bar (T_pinion)
//! T_belt = k_b (delta_m - N x_r) + c_b (omega_m - N v_r),  N = i_belt 2 pi / lead   [rad/m]
//! J_c  domega_s/dt = T_s - T_tb - T_cfric                                            (1)
//! J_m  domega_m/dt = T_motor - T_belt - c_m omega_m                                  (2)
//! m_r  dv_r/dt     = T_tb/r_p + N T_belt - F_rod - F_rfric - F_housing               (3-5)
//! ```
//! `F_housing` is the elastic end stop beyond `+-stroke` (spring-damper, never pulling).
//!
//! # Integration (why this scheme)
//! The belt mode (rack, 30 kg, against the motor reflected to the rack, J_m N^2 ~ 2300 kg) sits
//! at a few hundred Hz, 10x stiffer at about 1 kHz; the rack bristles add sigma1/m ~ 7000 1/s
//! in stick and sigma0|v|/g up to 1e6 1/s in fast sliding. An explicit method would need
//! microsecond steps. `step` therefore uses a fixed number of linearly implicit TR-BDF2
//! sub-steps ([`crate::solver::trbdf2_step`]) with the analytic Jacobian (one 8x8 LU, two
//! evaluations of the derivatives per sub-step):
//! - L-stable: the stiff modes (belt, rack bristles in stick, bristle relaxation in sliding)
//!   are damped rather than rung. A first version used the trapezoidal rule on the mechanics
//!   (theta = 1/2, energy-exact) with backward Euler on the bristles; the stiff rack mode
//!   (sigma1 / m_rack ~ 6000 1/s) then alternated in sign from step to step, and through the
//!   |v| kink of eq 6 this grew into a blow-up in stick-slip at 1 ms.
//! - Second order; for the slow oscillatory modes (torsion bar ~60 rad/s: h omega = 0.06) its
//!   numerical dissipation is 0.0074 (h omega)^4 per step, i.e. < 0.1 % of energy in 10 s.
//! - The bristle rows get the same L-stable treatment: with v frozen, z' = v - lambda z is
//!   stable for any lambda h, as design.md asks.
//!
//! The discrete bristle state is kept in the LuGre invariant set |z| <= Fs/sigma0.
//! Accuracy against a 1 us RK4 reference is measured in `tests/epas_accuracy.rs`.

use super::lugre::{sign, LuGre};
use super::params::EpasParams;
use super::{EpasInput, EpasOutput, EpasVector, EPAS_STATES};
use nalgebra::SMatrix;

pub const IDX_SWA: usize = 0;
pub const IDX_SWA_RATE: usize = 1;
pub const IDX_MOTOR_ANGLE: usize = 2;
pub const IDX_MOTOR_SPEED: usize = 3;
pub const IDX_RACK_POS: usize = 4;
pub const IDX_RACK_VEL: usize = 5;
pub const IDX_Z_COLUMN: usize = 6;
pub const IDX_Z_RACK: usize = 7;

/// Jacobian matrix of the continuous dynamics.
pub type EpasMatrix = SMatrix<f64, EPAS_STATES, EPAS_STATES>;

/// Pre-computed constants of the mechanics (all `Copy`).
#[derive(Clone, Copy, Debug)]
struct Consts {
    j_c: f64,
    k_tb: f64,
    c_tb: f64,
    r_p: f64,
    m_r: f64,
    j_m: f64,
    c_m: f64,
    n: f64,
    k_b: f64,
    c_b: f64,
    stroke: f64,
    k_h: f64,
    c_h: f64,
    col: LuGre,
    rack: LuGre,
    substeps: u32,
}

/// The 3-DOF EPAS mechanics. Fixed-cost, allocation-free `step`.
#[derive(Clone, Debug)]
pub struct EpasMechanics {
    c: Consts,
    x: EpasVector,
    last_input: EpasInput,
}

/// Forces of one evaluation, shared by `derivatives`, `output_of` and the Jacobian.
#[derive(Clone, Copy, Debug, Default)]
struct Forces {
    t_tb: f64,
    tb_angle: f64,
    t_belt: f64,
    col: super::lugre::LuGreEval,
    rack: super::lugre::LuGreEval,
    f_h: f64,
    /// dF_h/dx, dF_h/dv (zero out of contact or when the stop would pull)
    dfh_dx: f64,
    dfh_dv: f64,
}

impl EpasMechanics {
    pub fn new(p: &EpasParams) -> Self {
        let c = Consts {
            j_c: p.column.inertia,
            k_tb: p.column.torsion_bar_stiffness,
            c_tb: p.column.torsion_bar_damping,
            r_p: p.rack.pinion_radius,
            m_r: p.rack.mass,
            j_m: p.motor.inertia,
            c_m: p.motor.damping,
            n: p.belt.motor_rad_per_rack_m(),
            k_b: p.belt.stiffness,
            c_b: p.belt.damping,
            stroke: p.housing.stroke,
            k_h: p.housing.stiffness,
            c_h: p.housing.damping,
            col: LuGre::new(&p.column_friction),
            rack: LuGre::new(&p.rack_friction),
            substeps: p.integration.substeps.max(1),
        };
        Self {
            c,
            x: EpasVector::zeros(),
            last_input: EpasInput::default(),
        }
    }

    /// Motor angle per rack displacement N [rad/m].
    pub fn motor_rad_per_rack_m(&self) -> f64 {
        self.c.n
    }

    /// Pinion radius [m].
    pub fn pinion_radius(&self) -> f64 {
        self.c.r_p
    }

    /// Column and rack friction elements (for oracles).
    pub fn friction_elements(&self) -> (LuGre, LuGre) {
        (self.c.col, self.c.rack)
    }

    #[inline]
    fn forces(&self, x: &EpasVector) -> Forces {
        let c = &self.c;
        let tb_angle = x[IDX_SWA] - x[IDX_RACK_POS] / c.r_p;
        let tb_rate = x[IDX_SWA_RATE] - x[IDX_RACK_VEL] / c.r_p;
        let t_tb = c.k_tb * tb_angle + c.c_tb * tb_rate;
        let t_belt = c.k_b * (x[IDX_MOTOR_ANGLE] - c.n * x[IDX_RACK_POS])
            + c.c_b * (x[IDX_MOTOR_SPEED] - c.n * x[IDX_RACK_VEL]);
        let col = c.col.eval(x[IDX_SWA_RATE], x[IDX_Z_COLUMN]);
        let rack = c.rack.eval(x[IDX_RACK_VEL], x[IDX_Z_RACK]);
        let xr = x[IDX_RACK_POS];
        let v = x[IDX_RACK_VEL];
        let pen = if xr > c.stroke {
            xr - c.stroke
        } else if xr < -c.stroke {
            xr + c.stroke
        } else {
            0.0
        };
        let (mut f_h, mut dfh_dx, mut dfh_dv) = (0.0, 0.0, 0.0);
        if pen != 0.0 {
            let f = c.k_h * pen + c.c_h * v;
            // A stop pushes, never pulls: clip the damper's share when separating fast.
            if sign(f) == sign(pen) {
                f_h = f;
                dfh_dx = c.k_h;
                dfh_dv = c.c_h;
            }
        }
        Forces {
            t_tb,
            tb_angle,
            t_belt,
            col,
            rack,
            f_h,
            dfh_dx,
            dfh_dv,
        }
    }

    #[inline]
    fn rates(&self, x: &EpasVector, u: &EpasInput, f: &Forces) -> EpasVector {
        let c = &self.c;
        let mut d = EpasVector::zeros();
        d[IDX_SWA] = x[IDX_SWA_RATE];
        d[IDX_SWA_RATE] = (u.steering_torque - f.t_tb - f.col.force) / c.j_c;
        d[IDX_MOTOR_ANGLE] = x[IDX_MOTOR_SPEED];
        d[IDX_MOTOR_SPEED] = (u.motor_torque - f.t_belt - c.c_m * x[IDX_MOTOR_SPEED]) / c.j_m;
        d[IDX_RACK_POS] = x[IDX_RACK_VEL];
        d[IDX_RACK_VEL] =
            (f.t_tb / c.r_p + c.n * f.t_belt - u.tie_rod_force - f.rack.force - f.f_h) / c.m_r;
        d[IDX_Z_COLUMN] = f.col.z_rate;
        d[IDX_Z_RACK] = f.rack.z_rate;
        d
    }

    /// Continuous-time derivatives dx/dt (eq 6 for the bristles), inputs frozen.
    pub fn derivatives(&self, x: &EpasVector, input: &EpasInput) -> EpasVector {
        let f = self.forces(x);
        self.rates(x, input, &f)
    }

    /// Analytic Jacobian d(dx/dt)/dx at `x` (inputs do not enter it).
    pub fn jacobian(&self, x: &EpasVector) -> EpasMatrix {
        let f = self.forces(x);
        self.jacobian_of(&f)
    }

    #[inline]
    fn jacobian_of(&self, f: &Forces) -> EpasMatrix {
        let c = &self.c;
        let mut j = EpasMatrix::zeros();
        let (r, n) = (c.r_p, c.n);
        j[(IDX_SWA, IDX_SWA_RATE)] = 1.0;
        j[(IDX_MOTOR_ANGLE, IDX_MOTOR_SPEED)] = 1.0;
        j[(IDX_RACK_POS, IDX_RACK_VEL)] = 1.0;
        // column, eq 1
        let ic = 1.0 / c.j_c;
        j[(IDX_SWA_RATE, IDX_SWA)] = -c.k_tb * ic;
        j[(IDX_SWA_RATE, IDX_SWA_RATE)] = -(c.c_tb + f.col.df_dv) * ic;
        j[(IDX_SWA_RATE, IDX_RACK_POS)] = c.k_tb / r * ic;
        j[(IDX_SWA_RATE, IDX_RACK_VEL)] = c.c_tb / r * ic;
        j[(IDX_SWA_RATE, IDX_Z_COLUMN)] = -f.col.df_dz * ic;
        // motor, eq 2
        let im = 1.0 / c.j_m;
        j[(IDX_MOTOR_SPEED, IDX_MOTOR_ANGLE)] = -c.k_b * im;
        j[(IDX_MOTOR_SPEED, IDX_MOTOR_SPEED)] = -(c.c_b + c.c_m) * im;
        j[(IDX_MOTOR_SPEED, IDX_RACK_POS)] = c.k_b * n * im;
        j[(IDX_MOTOR_SPEED, IDX_RACK_VEL)] = c.c_b * n * im;
        // rack, eq 3
        let ir = 1.0 / c.m_r;
        j[(IDX_RACK_VEL, IDX_SWA)] = c.k_tb / r * ir;
        j[(IDX_RACK_VEL, IDX_SWA_RATE)] = c.c_tb / r * ir;
        j[(IDX_RACK_VEL, IDX_MOTOR_ANGLE)] = n * c.k_b * ir;
        j[(IDX_RACK_VEL, IDX_MOTOR_SPEED)] = n * c.c_b * ir;
        j[(IDX_RACK_VEL, IDX_RACK_POS)] = -(c.k_tb / (r * r) + n * n * c.k_b + f.dfh_dx) * ir;
        j[(IDX_RACK_VEL, IDX_RACK_VEL)] =
            -(c.c_tb / (r * r) + n * n * c.c_b + f.rack.df_dv + f.dfh_dv) * ir;
        j[(IDX_RACK_VEL, IDX_Z_RACK)] = -f.rack.df_dz * ir;
        // bristles, eq 6
        j[(IDX_Z_COLUMN, IDX_SWA_RATE)] = f.col.dzr_dv;
        j[(IDX_Z_COLUMN, IDX_Z_COLUMN)] = f.col.dzr_dz;
        j[(IDX_Z_RACK, IDX_RACK_VEL)] = f.rack.dzr_dv;
        j[(IDX_Z_RACK, IDX_Z_RACK)] = f.rack.dzr_dz;
        j
    }

    /// Advances the state over `dt` with `substeps` linearly implicit TR-BDF2 sub-steps
    /// (module doc). Non-finite or non-positive `dt` leaves the state unchanged.
    pub fn step(&mut self, input: &EpasInput, dt: f64) -> EpasOutput {
        self.last_input = *input;
        if dt.is_finite() && dt > 0.0 {
            let h = dt / self.c.substeps as f64;
            for _ in 0..self.c.substeps {
                let f = self.forces(&self.x);
                let rates = self.rates(&self.x, input, &f);
                let jac = self.jacobian_of(&f);
                let mut next = crate::solver::trbdf2_step(&self.x, &rates, &jac, h, |x| {
                    self.derivatives(x, input)
                });
                next[IDX_Z_COLUMN] = self.c.col.clamp_z(next[IDX_Z_COLUMN]);
                next[IDX_Z_RACK] = self.c.rack.clamp_z(next[IDX_Z_RACK]);
                if next.iter().all(|v| v.is_finite()) {
                    self.x = next;
                }
            }
        }
        self.output()
    }

    /// Outputs at the current state (forces use the last input seen by `step`).
    pub fn output(&self) -> EpasOutput {
        self.output_of(&self.x, &self.last_input)
    }

    pub fn state(&self) -> EpasVector {
        self.x
    }

    pub fn set_state(&mut self, x: &EpasVector) {
        self.x = *x;
    }

    /// Outputs for an arbitrary state (for mono / reference solvers).
    pub fn output_of(&self, x: &EpasVector, _input: &EpasInput) -> EpasOutput {
        let f = self.forces(x);
        EpasOutput {
            swa: x[IDX_SWA],
            swa_rate: x[IDX_SWA_RATE],
            torsion_bar_angle: f.tb_angle,
            torsion_bar_torque: f.t_tb,
            rack_position: x[IDX_RACK_POS],
            rack_velocity: x[IDX_RACK_VEL],
            rack_force: f.t_tb / self.c.r_p + self.c.n * f.t_belt,
            motor_angle: x[IDX_MOTOR_ANGLE],
            motor_speed: x[IDX_MOTOR_SPEED],
        }
    }

    /// Kinetic energy plus the potential energy of torsion bar, belt, end stops and bristles [J].
    pub fn mechanical_energy(&self) -> f64 {
        self.energy_of(&self.x)
    }

    /// [`Self::mechanical_energy`] of an arbitrary state.
    pub fn energy_of(&self, x: &EpasVector) -> f64 {
        let c = &self.c;
        let tb = x[IDX_SWA] - x[IDX_RACK_POS] / c.r_p;
        let belt = x[IDX_MOTOR_ANGLE] - c.n * x[IDX_RACK_POS];
        let xr = x[IDX_RACK_POS];
        let pen = (xr.abs() - c.stroke).max(0.0);
        let mut e = 0.5 * c.j_c * x[IDX_SWA_RATE].powi(2)
            + 0.5 * c.j_m * x[IDX_MOTOR_SPEED].powi(2)
            + 0.5 * c.m_r * x[IDX_RACK_VEL].powi(2)
            + 0.5 * c.k_tb * tb * tb
            + 0.5 * c.k_b * belt * belt
            + 0.5 * c.k_h * pen * pen;
        if c.col.enabled {
            e += 0.5 * c.col.sigma0 * x[IDX_Z_COLUMN].powi(2);
        }
        if c.rack.enabled {
            e += 0.5 * c.rack.sigma0 * x[IDX_Z_RACK].powi(2);
        }
        e
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn analytic_jacobian_matches_finite_differences() {
        let p = EpasParams::default_config();
        let m = EpasMechanics::new(&p);
        let x = EpasVector::from_column_slice(&[0.27, 0.8, 4.72, 12.0, 0.0021, 0.005, 1e-4, 6e-6]);
        let u = EpasInput {
            steering_torque: 2.0,
            tie_rod_force: 300.0,
            motor_torque: 1.0,
        };
        let j = m.jacobian(&x);
        for col in 0..EPAS_STATES {
            let h = 1e-6 * x[col].abs().max(1e-4);
            let mut xp = x;
            let mut xm = x;
            xp[col] += h;
            xm[col] -= h;
            let fd = (m.derivatives(&xp, &u) - m.derivatives(&xm, &u)) / (2.0 * h);
            for row in 0..EPAS_STATES {
                let scale = j[(row, col)].abs().max(fd[row].abs()).max(1.0);
                assert!(
                    (fd[row] - j[(row, col)]).abs() < 1e-4 * scale,
                    "J[{row},{col}] = {} vs fd {}",
                    j[(row, col)],
                    fd[row]
                );
            }
        }
    }
}
