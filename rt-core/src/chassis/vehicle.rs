//! The nonlinear planar (lateral + yaw) vehicle with per-wheel Magic-Formula tyres.

use super::kinematics::SteeringKinematics;
use super::params::ChassisParams;
use super::tyre::Tyre;
use super::{idx, ChassisInput, ChassisOutput, ChassisVector};
use crate::solver::rk4_substeps;

/// Fixed number of fixed-point passes of the steady-state load transfer (lateral acceleration
/// -> wheel loads -> tyre forces -> lateral acceleration). The loop contracts by roughly
/// `h / t * (dK/dFz) alpha / m`, far below 0.1, so two passes leave an error well under 1 %
/// of the transfer itself; a fixed count keeps the cost fixed.
pub const LOAD_TRANSFER_PASSES: usize = 2;

/// Most RK4 sub-steps one `step` takes (bounds the cost for absurd `dt`).
pub const MAX_SUBSTEPS: usize = 64;

/// Wheel order of the per-wheel arrays: front left, front right, rear left, rear right.
const FL: usize = 0;
const FR: usize = 1;
const RL: usize = 2;
const RR: usize = 3;

/// The reduced chassis: parameters, precomputed tyres and kinematics, and the state.
#[derive(Debug, Clone)]
pub struct Chassis {
    p: ChassisParams,
    kin: SteeringKinematics,
    tyres: [Tyre; 4],
    /// Wheel positions relative to the CG (x forward, y left), m.
    pos: [(f64, f64); 4],
    x: ChassisVector,
    last_input: ChassisInput,
}

/// Everything one evaluation of the model computes (derivatives and outputs share it).
#[derive(Debug, Clone, Copy, Default)]
struct Eval {
    dx: ChassisVector,
    out: ChassisOutput,
}

impl Chassis {
    /// A chassis at rest on the straight line (all states zero). `p` must be validated.
    pub fn new(p: &ChassisParams) -> Self {
        let lf = p.cg_to_front_axle;
        let lr = p.cg_to_rear_axle;
        let fz_f = p.static_wheel_load_front();
        let fz_r = p.static_wheel_load_rear();
        let kf = 0.5 * p.tyre.front_axle_cornering_stiffness;
        let kr = 0.5 * p.tyre.rear_axle_cornering_stiffness;
        let front = Tyre::new(&p.tyre, fz_f, kf);
        let rear = Tyre::new(&p.tyre, fz_r, kr);
        Self {
            p: p.clone(),
            kin: SteeringKinematics::new(&p.steering),
            tyres: [front, front, rear, rear],
            pos: [
                (lf, 0.5 * p.track_front),
                (lf, -0.5 * p.track_front),
                (-lr, 0.5 * p.track_rear),
                (-lr, -0.5 * p.track_rear),
            ],
            x: ChassisVector::zeros(),
            last_input: ChassisInput::default(),
        }
    }

    /// The parameters the chassis was built from.
    pub fn params(&self) -> &ChassisParams {
        &self.p
    }

    /// The steering kinematics table.
    pub fn kinematics(&self) -> &SteeringKinematics {
        &self.kin
    }

    /// The tyres, in the order front left, front right, rear left, rear right.
    pub fn tyres(&self) -> &[Tyre; 4] {
        &self.tyres
    }

    /// Advances the state over `dt` (s) with the input held constant (zero-order hold):
    /// `ceil(dt / max_substep)` classical RK4 sub-steps (at most [`MAX_SUBSTEPS`]). Fixed cost
    /// for a given `dt`, no allocation. A non-finite or non-positive `dt`, or a step that would
    /// leave the state non-finite, leaves the state unchanged.
    pub fn step(&mut self, input: &ChassisInput, dt: f64) -> ChassisOutput {
        self.last_input = *input;
        if dt.is_finite() && dt > 0.0 {
            let n = ((dt / self.p.max_substep).ceil() as usize).clamp(1, MAX_SUBSTEPS);
            let next = rk4_substeps(&self.x, dt, n, |x| self.derivatives(x, input));
            if next.iter().all(|v| v.is_finite()) {
                self.x = next;
            }
        }
        self.output()
    }

    /// The outputs at the current state and the last input.
    pub fn output(&self) -> ChassisOutput {
        self.output_of(&self.x, &self.last_input)
    }

    /// The state vector (layout: [`idx`]).
    pub fn state(&self) -> ChassisVector {
        self.x
    }

    /// Replaces the state vector (layout: [`idx`]).
    pub fn set_state(&mut self, x: &ChassisVector) {
        self.x = *x;
    }

    /// Continuous-time derivatives `dx/dt` at state `x` and input `input`.
    pub fn derivatives(&self, x: &ChassisVector, input: &ChassisInput) -> ChassisVector {
        self.eval(x, input).dx
    }

    /// The outputs at state `x` and input `input`.
    pub fn output_of(&self, x: &ChassisVector, input: &ChassisInput) -> ChassisOutput {
        self.eval(x, input).out
    }

    /// Axle cornering stiffnesses (front, rear), N/rad: the tyre model's slopes at zero slip
    /// and static load, summed over each axle's two wheels. The tyre model does not depend on
    /// speed; `speed` is accepted for the oracle's interface.
    pub fn linearised_single_track(&self, speed: f64) -> (f64, f64) {
        let _ = speed;
        let t = &self.tyres;
        (
            t[FL].cornering_stiffness(t[FL].fz0) + t[FR].cornering_stiffness(t[FR].fz0),
            t[RL].cornering_stiffness(t[RL].fz0) + t[RR].cornering_stiffness(t[RR].fz0),
        )
    }

    /// Wheel loads (FL, FR, RL, RR), N, for a lateral acceleration `ay` (steady-state lateral
    /// load transfer split by the roll-stiffness share; positive `ay` unloads the left wheels).
    #[inline]
    pub fn wheel_loads(&self, ay: f64) -> [f64; 4] {
        let p = &self.p;
        let total = p.mass * ay * p.cg_height;
        let df = p.front_roll_stiffness_share * total / p.track_front;
        let dr = (1.0 - p.front_roll_stiffness_share) * total / p.track_rear;
        let t = &self.tyres;
        [
            (t[FL].fz0 - df).max(0.0),
            (t[FR].fz0 + df).max(0.0),
            (t[RL].fz0 - dr).max(0.0),
            (t[RR].fz0 + dr).max(0.0),
        ]
    }

    #[inline]
    fn eval(&self, x: &ChassisVector, input: &ChassisInput) -> Eval {
        let p = &self.p;
        let tp = &p.tyre;
        let sp = &p.steering;
        let u = input.vehicle_speed;
        let vy = x[idx::LATERAL_VELOCITY];
        let r = x[idx::YAW_RATE];
        let rack = x[idx::RACK_POSITION];
        let wa = self.kin.at(rack);
        let delta = [wa.left, wa.right, 0.0, 0.0];
        let (sin_d, cos_d) = {
            let (sl, cl) = wa.left.sin_cos();
            let (sr, cr) = wa.right.sin_cos();
            ([sl, sr, 0.0, 0.0], [cl, cr, 1.0, 1.0])
        };
        let eps2 = tp.low_speed_regularisation * tp.low_speed_regularisation;

        // Kinematic slip and relaxation of each wheel.
        let mut dx = ChassisVector::zeros();
        let mut alpha = [0.0; 4];
        for w in 0..4 {
            let (px, py) = self.pos[w];
            let ux = u - r * py;
            let uy = vy + r * px;
            let vxw = ux * cos_d[w] + uy * sin_d[w];
            let vyw = -ux * sin_d[w] + uy * cos_d[w];
            let alpha_kin = -(vyw / (vxw * vxw + eps2).sqrt()).atan();
            let a = x[idx::SLIP_FL + w];
            alpha[w] = a;
            let rate = vxw.abs().max(tp.relaxation_min_speed) / tp.relaxation_length;
            dx[idx::SLIP_FL + w] = rate * (alpha_kin - a);
        }

        // Tyre forces with the steady-state lateral load transfer (fixed-point passes).
        let body =
            |fy: &[f64; 4]| -> f64 { (0..4).map(|w| fy[w] * cos_d[w]).sum::<f64>() / p.mass };
        let forces = |fz: &[f64; 4]| -> [f64; 4] {
            let mut fy = [0.0; 4];
            for w in 0..4 {
                fy[w] = self.tyres[w].lateral_force(alpha[w], fz[w]);
            }
            fy
        };
        let mut fz = self.wheel_loads(0.0);
        let mut fy = forces(&fz);
        for _ in 0..LOAD_TRANSFER_PASSES {
            fz = self.wheel_loads(body(&fy));
            fy = forces(&fz);
        }
        let ay = body(&fy);

        // Rigid-body lateral and yaw equations (speed prescribed, so the longitudinal
        // components only enter the yaw moment).
        let mut mz = 0.0;
        for w in 0..4 {
            let (px, py) = self.pos[w];
            let fx_b = -fy[w] * sin_d[w];
            let fy_b = fy[w] * cos_d[w];
            mz += px * fy_b - py * fx_b;
        }
        dx[idx::LATERAL_VELOCITY] = ay - u * r;
        dx[idx::YAW_RATE] = mz / p.yaw_inertia;
        dx[idx::RACK_POSITION] = input.rack_velocity;

        // Kingpin moments (positive steers left) and the tie-rod force along the rack.
        let (s_kpi, s_cas) = (sp.kingpin_inclination.sin(), sp.caster_angle.sin());
        let kingpin = |w: usize, side: f64| -> f64 {
            let trail = sp.mechanical_trail + self.tyres[w].pneumatic_trail(alpha[w]);
            let lateral = -fy[w] * trail;
            let jacking = -fz[w] * sp.scrub_radius * s_kpi * delta[w].sin()
                + side * fz[w] * sp.scrub_radius * s_cas * delta[w].cos();
            lateral + jacking
        };
        let m_left = kingpin(FL, 1.0);
        let m_right = kingpin(FR, -1.0);
        let tie_rod_force = -(m_left * wa.left_ratio + m_right * wa.right_ratio);

        Eval {
            dx,
            out: ChassisOutput {
                tie_rod_force,
                yaw_rate: r,
                lateral_velocity: vy,
                lateral_acceleration: ay,
                road_wheel_angle_left: wa.left,
                road_wheel_angle_right: wa.right,
                rack_position: rack,
            },
        }
    }
}
