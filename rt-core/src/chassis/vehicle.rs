//! The nonlinear planar (lateral + yaw) vehicle with per-wheel Magic-Formula tyres.

use super::kinematics::SteeringKinematics;
use super::params::ChassisParams;
use super::tyre::Tyre;
use super::{idx, ChassisInput, ChassisOutput, ChassisVector};
use crate::solver::{rk4_step, rk4_step_from};

/// How the algebraic loop of the steady-state load transfer (lateral acceleration -> wheel
/// loads -> tyre forces -> lateral acceleration) is closed.
///
/// `Secant` (the model): two tyre evaluations, at the static loads (giving `a0`) and at the
/// loads of `a0` (giving `a1`). A load transfer `dFz ~ a` changes each wheel's force to first
/// order (opposite on left and right) and the axle's to second order, so along the ray
/// `a = l a0` each axle's force pair is modelled as `F0 + odd l + even l^2` (odd/even: half
/// the difference/sum of the two wheels' changes). Then `a(l) = a0 + (a1 - a0) l^2` and the fixed
/// point `l a0 = a(l)` is `l = 2 / (1 + sqrt(1 - 4 s))`, `s = (a1 - a0) / a0` (stable for
/// small `s`, clamped to `s <= 0.2`). Fixed cost, smooth, within 1e-4 of the converged loop
/// at 3.5 m/s^2 (tested against `Passes(12)`).
/// `Passes(n)`: plain fixed-point iteration (reference for the tests).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum LoadTransferLoop {
    Secant,
    Passes(usize),
}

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
    /// 1 / relaxation length per wheel, 1/m.
    inv_relaxation: [f64; 4],
    /// Scrub radius x sin(kingpin inclination), m, and x sin(caster), m.
    jack_kpi: f64,
    jack_caster: f64,
    x: ChassisVector,
    last_input: ChassisInput,
    /// Scale on every tyre's friction coefficient (1.0 = the configured road).
    road_friction: f64,
    /// `eval(x, last_input)`, kept in step with both: `output` returns it, and the next step's
    /// first RK4 stage reuses its derivatives when the vehicle speed is unchanged (the rack
    /// velocity enters only `d rack / dt`).
    at_x: Eval,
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
        let mut c = Self {
            p: p.clone(),
            kin: SteeringKinematics::new(&p.steering),
            tyres: [front, front, rear, rear],
            pos: [
                (lf, 0.5 * p.track_front),
                (lf, -0.5 * p.track_front),
                (-lr, 0.5 * p.track_rear),
                (-lr, -0.5 * p.track_rear),
            ],
            inv_relaxation: [
                1.0 / p.tyre.front_relaxation_length,
                1.0 / p.tyre.front_relaxation_length,
                1.0 / p.tyre.rear_relaxation_length,
                1.0 / p.tyre.rear_relaxation_length,
            ],
            jack_kpi: p.steering.scrub_radius * p.steering.kingpin_inclination.sin(),
            jack_caster: p.steering.scrub_radius * p.steering.caster_angle.sin(),
            x: ChassisVector::zeros(),
            last_input: ChassisInput::default(),
            road_friction: 1.0,
            at_x: Eval::default(),
        };
        c.at_x = c.eval(&c.x, &c.last_input);
        c
    }

    /// Back at rest on the straight line, as [`Chassis::new`] builds it, without allocating.
    pub fn reset_to_rest(&mut self) {
        self.apply_road_friction(1.0);
        self.x = ChassisVector::zeros();
        self.last_input = ChassisInput::default();
        self.at_x = self.eval(&self.x, &self.last_input);
    }

    /// Puts every tyre on a road of `scale` times the configured friction coefficient (1.0:
    /// the configured road; the caller bounds it, see [`super::slot::sane_road_friction`]).
    /// Takes effect from the current state on.
    pub fn set_road_friction(&mut self, scale: f64) {
        if scale != self.road_friction {
            self.apply_road_friction(scale);
            self.at_x = self.eval(&self.x, &self.last_input);
        }
    }

    /// The current road friction scale.
    pub fn road_friction(&self) -> f64 {
        self.road_friction
    }

    fn apply_road_friction(&mut self, scale: f64) {
        self.road_friction = scale;
        for t in &mut self.tyres {
            t.set_road_friction(scale);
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
    /// `ceil(dt / max_substep)` classical RK4 sub-steps (at most [`MAX_SUBSTEPS`]). Bounded
    /// cost for a given `dt` (`4 n + 1` model evaluations, one fewer when the vehicle speed is
    /// the previous step's), no allocation. A non-finite or non-positive `dt`, or a step that would
    /// leave the state non-finite, leaves the state unchanged.
    pub fn step(&mut self, input: &ChassisInput, dt: f64) -> ChassisOutput {
        let same_speed = input.vehicle_speed == self.last_input.vehicle_speed;
        self.last_input = *input;
        if dt.is_finite() && dt > 0.0 {
            let n = ((dt / self.p.max_substep).ceil() as usize).clamp(1, MAX_SUBSTEPS);
            let h = dt / n as f64;
            let f = |x: &ChassisVector| self.derivatives(x, input);
            // k1 of the first sub-step: the cached evaluation at x if only the rack velocity
            // changed (bit-identical to evaluating again)
            let mut next = if same_speed {
                let mut k1 = self.at_x.dx;
                k1[idx::RACK_POSITION] = input.rack_velocity;
                rk4_step_from(&self.x, &k1, h, f)
            } else {
                rk4_step(&self.x, h, f)
            };
            for _ in 1..n {
                next = rk4_step(&next, h, f);
            }
            if next.iter().all(|v| v.is_finite()) {
                self.x = next;
            }
        }
        self.at_x = self.eval(&self.x, input);
        self.at_x.out
    }

    /// The outputs at the current state and the last input.
    pub fn output(&self) -> ChassisOutput {
        self.at_x.out
    }

    /// The state vector (layout: [`idx`]).
    pub fn state(&self) -> ChassisVector {
        self.x
    }

    /// Replaces the state vector (layout: [`idx`]).
    pub fn set_state(&mut self, x: &ChassisVector) {
        self.x = *x;
        self.at_x = self.eval(x, &self.last_input);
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
        self.eval_with(x, input, LoadTransferLoop::Secant)
    }

    #[inline]
    fn eval_with(&self, x: &ChassisVector, input: &ChassisInput, lt: LoadTransferLoop) -> Eval {
        let p = &self.p;
        let tp = &p.tyre;
        let sp = &p.steering;
        let u = input.vehicle_speed;
        let vy = x[idx::LATERAL_VELOCITY];
        let r = x[idx::YAW_RATE];
        let rack = x[idx::RACK_POSITION];
        let wa = self.kin.at(rack);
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
            let rate = vxw.abs().max(tp.relaxation_min_speed) * self.inv_relaxation[w];
            dx[idx::SLIP_FL + w] = rate * (alpha_kin - a);
        }

        // Tyre forces with the steady-state lateral load transfer (see `LoadTransferLoop`).
        let body =
            |fy: &[f64; 4]| -> f64 { (0..4).map(|w| fy[w] * cos_d[w]).sum::<f64>() / p.mass };
        let forces = |fz: &[f64; 4]| -> [f64; 4] {
            let mut fy = [0.0; 4];
            for w in 0..4 {
                fy[w] = self.tyres[w].lateral_force(alpha[w], fz[w]);
            }
            fy
        };
        let fz0 = self.wheel_loads(0.0);
        let fy0 = forces(&fz0);
        let a0 = body(&fy0);
        let (fz, fy) = match lt {
            LoadTransferLoop::Secant => {
                let fy1 = forces(&self.wheel_loads(a0));
                let a1 = body(&fy1);
                let s = if a0.abs() > 1e-12 {
                    ((a1 - a0) / a0).clamp(-1.0, 0.2)
                } else {
                    0.0
                };
                let l = 2.0 / (1.0 + (1.0 - 4.0 * s).sqrt());
                let mut fy = [0.0; 4];
                for (left, right) in [(FL, FR), (RL, RR)] {
                    let dl = fy1[left] - fy0[left];
                    let dr = fy1[right] - fy0[right];
                    let (odd, even) = (0.5 * (dl - dr), 0.5 * (dl + dr));
                    fy[left] = fy0[left] + odd * l + even * l * l;
                    fy[right] = fy0[right] - odd * l + even * l * l;
                }
                (self.wheel_loads(a0 * l), fy)
            }
            LoadTransferLoop::Passes(n) => {
                let (mut fz, mut fy) = (fz0, fy0);
                for _ in 0..n {
                    fz = self.wheel_loads(body(&fy));
                    fy = forces(&fz);
                }
                (fz, fy)
            }
        };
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
        let kingpin = |w: usize, side: f64| -> f64 {
            let trail = sp.mechanical_trail + self.tyres[w].pneumatic_trail(alpha[w]);
            let lateral = -fy[w] * trail;
            let jacking = fz[w] * (side * self.jack_caster * cos_d[w] - self.jack_kpi * sin_d[w]);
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::{load, PlantConfig};

    #[test]
    fn secant_load_transfer_matches_the_converged_loop() {
        let p = load::<PlantConfig>(None, &[]).unwrap().chassis;
        let mut c = Chassis::new(&p);
        let mut x = ChassisVector::zeros();
        x[idx::RACK_POSITION] = 0.005; // about 3.5 m/s^2 at 80 km/h (8 mm pinion table)
        c.set_state(&x);
        let input = ChassisInput {
            rack_velocity: 0.0,
            vehicle_speed: 80.0 / 3.6,
        };
        for _ in 0..800 {
            c.step(&input, 0.01);
        }
        let x = c.state();
        let fine = c.eval_with(&x, &input, LoadTransferLoop::Passes(12)).out;
        assert!(fine.lateral_acceleration > 3.0);
        for (lt, tol) in [
            (LoadTransferLoop::Secant, 1e-4),
            (LoadTransferLoop::Passes(1), 1e-2),
            (LoadTransferLoop::Passes(0), 0.1),
        ] {
            let coarse = c.eval_with(&x, &input, lt).out;
            let e_ay = (coarse.lateral_acceleration / fine.lateral_acceleration - 1.0).abs();
            let e_f = (coarse.tie_rod_force / fine.tie_rod_force - 1.0).abs();
            println!("{lt:?}: ay error {e_ay:.2e}, tie-rod force error {e_f:.2e}");
            assert!(e_ay < tol && e_f < tol, "{lt:?}: {e_ay:e} {e_f:e}");
        }
    }
}
