//! Vehicle-level steering tests on the coupled EPAS + chassis, and the metrics steering
//! engineers read from them:
//! - [`weave`]: ISO 13674-1 on-centre weave (0.2 Hz sine steering at 100 km/h, 0.2 g peak).
//! - [`steady_state`]: ISO 4138 steady-state circular driving, constant-speed method (a slow
//!   steering ramp at 100 km/h).
//! - [`step_steer`]: ISO 7401 step steer (80 km/h, 4 m/s^2 steady state).
//!
//! A steering robot drives the steering-wheel angle (PID on the angle, 1 kHz) and the
//! measured steering torque is the robot's torque on the wheel, as on a test track. EPAS and
//! chassis are coupled every 1 ms ([`crate::cosim::EpasStepper`] and
//! [`crate::cosim::ChassisStepper`], zero-order hold), so the coupling step does not colour the
//! metrics. Offline only (allocates its recordings).

use crate::chassis::ChassisOutput;
use crate::config::PlantConfig;
use crate::cosim::{ChassisStepper, Coupling, EpasStepper};
use crate::epas::EpasOutput;
use crate::scenario::DriverSample;

/// Tick of the closed loop [s].
pub const DT: f64 = 1e-3;
const G: f64 = 9.80665;

/// One recorded instant.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Record {
    pub t: f64,
    /// Steering-wheel angle [deg].
    pub swa_deg: f64,
    /// Steering torque the robot applies [Nm].
    pub torque_nm: f64,
    /// Lateral acceleration [g].
    pub ay_g: f64,
    /// Yaw rate [deg/s].
    pub yaw_rate_deg_s: f64,
    /// Mean road-wheel angle [deg].
    pub road_wheel_deg: f64,
}

/// EPAS + chassis at constant speed with a steering robot on the wheel.
struct Vehicle {
    epas: EpasStepper,
    chassis: ChassisStepper,
    chassis_out: ChassisOutput,
    chassis_energy: f64,
    speed: f64,
    integral: f64,
    t: f64,
}

/// Robot gains: stiff against the column (0.04 kg m^2, torsion bar 115 Nm/rad) and well
/// damped at 1 kHz; the integral removes the steady tracking error under the aligning load.
const ROBOT_KP: f64 = 60.0; // Nm/rad
const ROBOT_KD: f64 = 2.0; // Nm s/rad
const ROBOT_KI: f64 = 300.0; // Nm/(rad s)

impl Vehicle {
    fn new(config: &PlantConfig, kmh: f64) -> Self {
        let epas = EpasStepper::new(config, Coupling::ZeroOrderHold, DT, DT);
        let chassis = ChassisStepper::new(config, Coupling::ZeroOrderHold, DT);
        let chassis_out = chassis.output();
        Self {
            epas,
            chassis,
            chassis_out,
            chassis_energy: 0.0,
            speed: kmh / 3.6,
            integral: 0.0,
            t: 0.0,
        }
    }

    /// One tick with the robot tracking `swa_ref` [rad] at rate `swa_rate_ref` [rad/s].
    fn tick(&mut self, swa_ref: f64, swa_rate_ref: f64) -> Record {
        let y: EpasOutput = self.epas.output();
        let error = swa_ref - y.swa;
        self.integral += error * DT;
        let torque =
            ROBOT_KP * error + ROBOT_KD * (swa_rate_ref - y.swa_rate) + ROBOT_KI * self.integral;
        self.epas
            .on_boundary(self.chassis_out.tie_rod_force, self.chassis_energy);
        let boundary = self.epas.output();
        // The native chassis does not fail a step.
        let (out, energy) = self
            .chassis
            .macro_step(
                boundary.rack_velocity,
                boundary.rack_position,
                self.speed,
                1.0,
            )
            .unwrap_or((self.chassis_out, 0.0));
        self.chassis_energy = energy;
        let driver = DriverSample {
            steering_torque: torque,
            external_request: 0.0,
            external_enable: false,
            vehicle_speed: self.speed,
            road_friction: 1.0,
        };
        let (e, _) = self.epas.tick(0, &driver);
        self.chassis_out = out;
        self.t += DT;
        Record {
            t: self.t,
            swa_deg: e.swa.to_degrees(),
            torque_nm: torque,
            ay_g: out.lateral_acceleration / G,
            yaw_rate_deg_s: out.yaw_rate.to_degrees(),
            road_wheel_deg: (0.5 * (out.road_wheel_angle_left + out.road_wheel_angle_right))
                .to_degrees(),
        }
    }
}

/// A straight-line fit of one branch near a point: value and slope there.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BranchFit {
    pub value: f64,
    pub slope: f64,
}

/// Least-squares lines through the rising and the falling branch of a loop `(x, y)` (branch by
/// the sign of x's change between consecutive samples), over the samples with
/// `|x - x0| <= half_window`; `None` when a branch has fewer than 3 samples there.
pub fn branches_at(
    points: &[(f64, f64)],
    x0: f64,
    half_window: f64,
) -> Option<(BranchFit, BranchFit)> {
    let mut sums = [[0.0f64; 5]; 2]; // n, sx, sy, sxx, sxy (x relative to x0)
    for w in points.windows(2) {
        let (x, y) = w[1];
        let dx = w[1].0 - w[0].0;
        if dx == 0.0 || (x - x0).abs() > half_window {
            continue;
        }
        let b = usize::from(dx < 0.0);
        let u = x - x0;
        let s = &mut sums[b];
        s[0] += 1.0;
        s[1] += u;
        s[2] += y;
        s[3] += u * u;
        s[4] += u * y;
    }
    let fit = |s: &[f64; 5]| {
        let (n, sx, sy, sxx, sxy) = (s[0], s[1], s[2], s[3], s[4]);
        let det = n * sxx - sx * sx;
        if n < 3.0 || det.abs() < 1e-300 {
            return None;
        }
        let slope = (n * sxy - sx * sy) / det;
        Some(BranchFit {
            value: (sy - slope * sx) / n,
            slope,
        })
    };
    Some((fit(&sums[0])?, fit(&sums[1])?))
}

/// ISO 13674-1 weave results [units in the names].
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct WeaveMetrics {
    pub speed_kmh: f64,
    pub frequency_hz: f64,
    pub swa_amplitude_deg: f64,
    pub peak_lateral_acceleration_g: f64,
    /// Slope of steering torque over lateral acceleration at 0 g, mean of both branches.
    pub torque_gradient_0g_nm_per_g: f64,
    /// The same at +-0.1 g (mean of four branch slopes).
    pub torque_gradient_0_1g_nm_per_g: f64,
    /// Steering torque at 0 g: half the torque width of the torque/ay loop there.
    pub torque_at_0g_nm: f64,
    /// Torque deadband: the steering-angle width of the torque/SWA loop at zero torque.
    pub torque_deadband_deg: f64,
    /// Torque width of the torque/SWA loop at zero SWA (torque hysteresis).
    pub torque_hysteresis_nm: f64,
    /// Steering sensitivity at 0.1 g: lateral acceleration per 100 deg of SWA.
    pub steering_sensitivity_0_1g_g_per_100deg: f64,
    /// Steering-angle width of the SWA/ay loop at 0 g (steering hysteresis).
    pub swa_hysteresis_0g_deg: f64,
}

/// ISO 4138 results.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct SteadyStateMetrics {
    pub speed_kmh: f64,
    /// d(road-wheel angle - L r / u)/d(ay) over 0.05-0.3 g.
    pub understeer_gradient_road_wheel_deg_per_g: f64,
    /// d(SWA / steering ratio - L r / u)/d(ay): includes the torsion-bar twist.
    pub understeer_gradient_swa_deg_per_g: f64,
    /// d(SWA)/d(ay) over 0.05-0.3 g.
    pub steering_wheel_angle_gradient_deg_per_g: f64,
    /// d(steering torque)/d(ay) over 0.05-0.3 g.
    pub steering_torque_gradient_nm_per_g: f64,
    /// The linear single-track model's gradient from the configured tyres, for comparison.
    pub single_track_understeer_gradient_deg_per_g: f64,
    /// Overall steering ratio at the centre (SWA per road-wheel angle, EPAS pinion + table).
    pub steering_ratio: f64,
    pub max_lateral_acceleration_g: f64,
}

/// ISO 7401 step-steer results.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct StepMetrics {
    pub speed_kmh: f64,
    pub swa_step_deg: f64,
    pub steady_lateral_acceleration_g: f64,
    pub steady_yaw_rate_deg_s: f64,
    /// From 50 % of the SWA step to 90 % of the steady yaw rate.
    pub yaw_rate_response_time_s: f64,
    /// From 50 % of the SWA step to the yaw rate's peak.
    pub yaw_rate_peak_response_time_s: f64,
    /// (peak - steady) / steady yaw rate.
    pub yaw_rate_overshoot_percent: f64,
    /// From 50 % of the SWA step to 90 % of the steady lateral acceleration.
    pub lateral_acceleration_response_time_s: f64,
}

fn sine_weave(config: &PlantConfig, kmh: f64, hz: f64, amp_deg: f64, cycles: f64) -> Vec<Record> {
    let mut v = Vehicle::new(config, kmh);
    let w = std::f64::consts::TAU * hz;
    let amp = amp_deg.to_radians();
    let n = (cycles / hz / DT).round() as usize;
    (0..n)
        .map(|k| {
            let t = k as f64 * DT;
            v.tick(amp * (w * t).sin(), amp * w * (w * t).cos())
        })
        .collect()
}

/// ISO 13674-1 weave at `kmh` (100) and 0.2 Hz, SWA amplitude scaled to `peak_g` (0.2 g) peak
/// lateral acceleration; 4 cycles, metrics over the last 3. Returns the metrics and the run.
pub fn weave(config: &PlantConfig, kmh: f64, peak_g: f64) -> (WeaveMetrics, Vec<Record>) {
    let hz = 0.2;
    let peak = |r: &[Record]| r.iter().map(|x| x.ay_g.abs()).fold(0.0, f64::max);
    // the gain is nearly linear at 0.2 g: two corrections of a first guess settle the amplitude
    let mut amp = 20.0;
    for _ in 0..2 {
        let run = sine_weave(config, kmh, hz, amp, 1.5);
        amp *= peak_g / peak(&run[run.len() / 3..]).max(1e-6);
    }
    let run = sine_weave(config, kmh, hz, amp, 4.0);
    let steady = &run[(1.0 / hz / DT) as usize..];
    let pts = |f: fn(&Record) -> (f64, f64)| steady.iter().map(f).collect::<Vec<_>>();
    let torque_ay = pts(|r| (r.ay_g, r.torque_nm));
    let swa_ay = pts(|r| (r.ay_g, r.swa_deg));
    let swa_torque = pts(|r| (r.torque_nm, r.swa_deg));
    let torque_swa = pts(|r| (r.swa_deg, r.torque_nm));
    let nan = (
        BranchFit {
            value: f64::NAN,
            slope: f64::NAN,
        },
        BranchFit {
            value: f64::NAN,
            slope: f64::NAN,
        },
    );
    let at = |p: &[(f64, f64)], x0: f64, w: f64| branches_at(p, x0, w).unwrap_or(nan);
    let width = |b: (BranchFit, BranchFit)| (b.0.value - b.1.value).abs();
    let mean_slope = |b: (BranchFit, BranchFit)| 0.5 * (b.0.slope + b.1.slope);
    let t0 = at(&torque_ay, 0.0, 0.02);
    let t_plus = at(&torque_ay, 0.1, 0.02);
    let t_minus = at(&torque_ay, -0.1, 0.02);
    let torque_range = steady.iter().map(|r| r.torque_nm.abs()).fold(0.0, f64::max);
    let swa_range = amp;
    let s_plus = at(&swa_ay, 0.1, 0.02);
    let s_minus = at(&swa_ay, -0.1, 0.02);
    let metrics = WeaveMetrics {
        speed_kmh: kmh,
        frequency_hz: hz,
        swa_amplitude_deg: amp,
        peak_lateral_acceleration_g: peak(steady),
        torque_gradient_0g_nm_per_g: mean_slope(t0),
        torque_gradient_0_1g_nm_per_g: 0.5 * (mean_slope(t_plus) + mean_slope(t_minus)),
        torque_at_0g_nm: 0.5 * width(t0),
        torque_deadband_deg: width(at(&swa_torque, 0.0, 0.05 * torque_range)),
        torque_hysteresis_nm: width(at(&torque_swa, 0.0, 0.05 * swa_range)),
        steering_sensitivity_0_1g_g_per_100deg: 100.0
            / (0.5 * (mean_slope(s_plus) + mean_slope(s_minus))),
        swa_hysteresis_0g_deg: width(at(&swa_ay, 0.0, 0.02)),
    };
    (metrics, run)
}

/// Least-squares slope of y over x for the records with `lo <= |ay| <= hi` on the rising part.
fn slope_over_ay(run: &[Record], lo: f64, hi: f64, y: impl Fn(&Record) -> f64) -> f64 {
    let (mut n, mut sx, mut sy, mut sxx, mut sxy) = (0.0, 0.0, 0.0, 0.0, 0.0);
    for r in run.iter().filter(|r| (lo..=hi).contains(&r.ay_g)) {
        let (x, v) = (r.ay_g, y(r));
        n += 1.0;
        sx += x;
        sy += v;
        sxx += x * x;
        sxy += x * v;
    }
    (n * sxy - sx * sy) / (n * sxx - sx * sx)
}

/// ISO 4138 constant-speed method at `kmh` (100): the steering wheel turned slowly (2 deg/s,
/// quasi-steady: 0.03 g/s) from straight ahead; gradients fitted over 0.05-0.3 g.
pub fn steady_state(config: &PlantConfig, kmh: f64) -> (SteadyStateMetrics, Vec<Record>) {
    let rate = 2f64.to_radians();
    let mut v = Vehicle::new(config, kmh);
    let u = kmh / 3.6;
    let mut run = Vec::new();
    let mut t = 0.0;
    while t < 60.0 {
        let r = v.tick(rate * t, rate);
        t += DT;
        let done = r.ay_g > 0.5;
        run.push(r);
        if done {
            break;
        }
    }
    let l = config.chassis.wheelbase();
    let ackermann = |r: &Record| (l * r.yaw_rate_deg_s.to_radians() / u).to_degrees();
    let chassis = crate::chassis::Chassis::new(&config.chassis);
    let ratio = chassis
        .kinematics()
        .overall_ratio(config.epas.rack.pinion_radius);
    let k_rw = slope_over_ay(&run, 0.05, 0.3, |r| r.road_wheel_deg - ackermann(r));
    let swa_gradient = slope_over_ay(&run, 0.05, 0.3, |r| r.swa_deg);
    let k_swa = slope_over_ay(&run, 0.05, 0.3, |r| r.swa_deg / ratio - ackermann(r));
    let k_lin = crate::chassis::understeer_gradient(&config.chassis).to_degrees() * G;
    let metrics = SteadyStateMetrics {
        speed_kmh: kmh,
        understeer_gradient_road_wheel_deg_per_g: k_rw,
        understeer_gradient_swa_deg_per_g: k_swa,
        steering_wheel_angle_gradient_deg_per_g: swa_gradient,
        steering_torque_gradient_nm_per_g: slope_over_ay(&run, 0.05, 0.3, |r| r.torque_nm),
        single_track_understeer_gradient_deg_per_g: k_lin,
        steering_ratio: ratio,
        max_lateral_acceleration_g: run.iter().map(|r| r.ay_g).fold(0.0, f64::max),
    };
    (metrics, run)
}

fn ramp_step(config: &PlantConfig, kmh: f64, step_deg: f64, duration: f64) -> Vec<Record> {
    // ISO 7401: the step reaches its value within 0.15 s; here a 0.1 s ramp from t = 0.5 s
    let (start, rise) = (0.5, 0.1);
    let amp = step_deg.to_radians();
    let mut v = Vehicle::new(config, kmh);
    let n = (duration / DT).round() as usize;
    (0..n)
        .map(|k| {
            let t = k as f64 * DT;
            let f = ((t - start) / rise).clamp(0.0, 1.0);
            let rate = if (0.0..1.0).contains(&((t - start) / rise)) {
                amp / rise
            } else {
                0.0
            };
            v.tick(amp * f, rate)
        })
        .collect()
}

/// ISO 7401 step steer at `kmh` (80) to `steady_g` (0.41 g = 4 m/s^2) steady state.
pub fn step_steer(config: &PlantConfig, kmh: f64, steady_g: f64) -> (StepMetrics, Vec<Record>) {
    let duration = 5.0;
    let mut amp = 20.0;
    let mut run = ramp_step(config, kmh, amp, duration);
    for _ in 0..2 {
        let ay = run.last().map_or(1.0, |r| r.ay_g).max(1e-6);
        amp *= steady_g / ay;
        run = ramp_step(config, kmh, amp, duration);
    }
    let last = run.last().copied().unwrap_or_default();
    let swa_50 = run
        .iter()
        .find(|r| r.swa_deg >= 0.5 * amp)
        .map_or(f64::NAN, |r| r.t);
    let first_at =
        |f: &dyn Fn(&Record) -> bool| run.iter().find(|r| f(r)).map_or(f64::NAN, |r| r.t);
    let peak = run
        .iter()
        .max_by(|a, b| a.yaw_rate_deg_s.total_cmp(&b.yaw_rate_deg_s))
        .copied()
        .unwrap_or_default();
    let metrics = StepMetrics {
        speed_kmh: kmh,
        swa_step_deg: amp,
        steady_lateral_acceleration_g: last.ay_g,
        steady_yaw_rate_deg_s: last.yaw_rate_deg_s,
        yaw_rate_response_time_s: first_at(&|r| r.yaw_rate_deg_s >= 0.9 * last.yaw_rate_deg_s)
            - swa_50,
        yaw_rate_peak_response_time_s: peak.t - swa_50,
        yaw_rate_overshoot_percent: 100.0 * (peak.yaw_rate_deg_s / last.yaw_rate_deg_s - 1.0),
        lateral_acceleration_response_time_s: first_at(&|r| r.ay_g >= 0.9 * last.ay_g) - swa_50,
    };
    (metrics, run)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn branches_of_a_parallelogram_loop() {
        // rising branch y = 2x + 1, falling branch y = 2x - 1
        let mut p = Vec::new();
        for i in -50..=50 {
            p.push((i as f64 * 0.01, 2.0 * i as f64 * 0.01 + 1.0));
        }
        for i in (-50..50).rev() {
            p.push((i as f64 * 0.01, 2.0 * i as f64 * 0.01 - 1.0));
        }
        let (up, down) = branches_at(&p, 0.0, 0.1).unwrap();
        assert!((up.value - 1.0).abs() < 1e-12 && (down.value + 1.0).abs() < 1e-12);
        assert!((up.slope - 2.0).abs() < 1e-9 && (down.slope - 2.0).abs() < 1e-9);
    }
}
