//! Discrete EPAS controller at 1 kHz (paper section 2.3, Fig 5).
//!
//! All functions work in handwheel-equivalent torque (Nm at the pinion); the sum is converted
//! to motor torque by the assist path's reduction `motor_per_pinion`, saturated, and realised
//! by the motor electrics and current loop ([`super::electrics`]); `s` is
//! `assist_gain_scale`, the live steering-feel knob:
//! ```text
//! T_tb   = k_sensor * torsion_bar_angle
//! w_p    = motor_speed / motor_per_pinion                      pinion speed estimate
//! T_hw   = s A(T_tb, v) - c(v) w_p + J_comp dw_p/dt|filtered + T_f tanh(w_p / w_f) + T_ext
//! T_cmd  = sat(T_hw / motor_per_pinion, +-T_max)
//! T_mot  = mean over the tick of k_t i_q (PMSM + PI current loop at its own rate)
//! ```
//! The external request is clamped to +-max_torque and rate-limited (magnitude growing at
//! `rate_up`, shrinking at `rate_down`); with `external_enable == false` it ramps to zero.

use super::electrics::{ElectricsState, MotorElectrics};
use super::params::{AssistParams, ControllerParams};

/// Controller inputs, sampled once per tick.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct ControllerInput {
    /// Vehicle speed [m/s].
    pub vehicle_speed: f64,
    /// Torsion-bar twist (column minus pinion angle) [rad].
    pub torsion_bar_angle: f64,
    /// Motor speed [rad/s].
    pub motor_speed: f64,
    /// External (lane keeping) torque request [Nm handwheel-equivalent].
    pub external_request: f64,
    /// Whether the external request is active.
    pub external_enable: bool,
}

/// Diagnostic breakdown of the last controller step [Nm handwheel-equivalent, motor Nm].
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct ControllerTerms {
    pub assist: f64,
    pub damping: f64,
    pub inertia: f64,
    pub friction: f64,
    pub external: f64,
    /// Saturated motor torque command to the electrics [Nm at the motor].
    pub command: f64,
    /// Motor torque the electrics delivered, mean over the tick [Nm at the motor].
    pub motor_torque: f64,
    /// Electrics at the tick's end.
    pub electrics: ElectricsState,
}

/// The EPAS controller. `step` is allocation-free and fixed-cost.
#[derive(Clone, Debug)]
pub struct EpasController {
    p: ControllerParams,
    electrics: MotorElectrics,
    external: f64,
    motor_torque: f64,
    prev_pinion_speed: f64,
    accel_filtered: f64,
    primed: bool,
    terms: ControllerTerms,
    /// Filter coefficients for the `dt` of the last step (they only depend on `dt` and the
    /// parameters; recomputed when `dt` changes).
    coef: Coefficients,
}

/// `1 - exp(-dt / T)` of the inertia-compensation filter at `dt`.
#[derive(Clone, Copy, Debug)]
struct Coefficients {
    dt: f64,
    inertia: f64,
}

impl Coefficients {
    fn at(p: &ControllerParams, dt: f64) -> Self {
        Self {
            dt,
            inertia: 1.0 - (-std::f64::consts::TAU * p.inertia.filter_hz * dt).exp(),
        }
    }
}

impl EpasController {
    pub fn new(p: &ControllerParams) -> Self {
        Self {
            p: p.clone(),
            electrics: MotorElectrics::new(&p.electrics),
            external: 0.0,
            motor_torque: 0.0,
            prev_pinion_speed: 0.0,
            accel_filtered: 0.0,
            primed: false,
            terms: ControllerTerms::default(),
            coef: Coefficients::at(p, 1e-3),
        }
    }

    pub fn params(&self) -> &ControllerParams {
        &self.p
    }

    /// The parameters, to change them between ticks (live tuning). Allocation-free; the
    /// cached filter coefficient is recomputed at the next step.
    pub fn params_mut(&mut self) -> &mut ControllerParams {
        self.coef.dt = f64::NAN;
        &mut self.p
    }

    /// Clears all internal states (filters, limiter, electrics).
    pub fn reset(&mut self) {
        self.electrics.reset();
        self.external = 0.0;
        self.motor_torque = 0.0;
        self.prev_pinion_speed = 0.0;
        self.accel_filtered = 0.0;
        self.primed = false;
        self.terms = ControllerTerms::default();
    }

    /// Breakdown of the last step.
    pub fn terms(&self) -> ControllerTerms {
        self.terms
    }

    /// Current rate-limited external torque [Nm handwheel-equivalent].
    pub fn external_torque(&self) -> f64 {
        self.external
    }

    /// Assist torque of the map at torsion-bar torque `t_tb` [Nm] and speed `v` [m/s]
    /// (unscaled: `assist_gain_scale` applies on top).
    pub fn assist_map(&self, t_tb: f64, v: f64) -> f64 {
        assist_lookup(&self.p.assist, t_tb, v * 3.6)
    }

    /// One controller tick: returns the motor torque [Nm at the motor shaft].
    pub fn step(&mut self, u: &ControllerInput, dt: f64) -> f64 {
        let dt = if dt.is_finite() && dt > 0.0 { dt } else { 0.0 };
        if dt != self.coef.dt {
            self.coef = Coefficients::at(&self.p, dt);
        }
        let coef = self.coef;
        let p = &self.p;
        let speed = if u.vehicle_speed.is_finite() {
            u.vehicle_speed.abs()
        } else {
            0.0
        };
        let w_p = finite_or_zero(u.motor_speed) / p.motor_per_pinion;
        let t_tb = p.torsion_bar_stiffness * finite_or_zero(u.torsion_bar_angle);

        // rate-limited external request (kept running so a later enable ramps correctly)
        let target = if u.external_enable && p.external.enabled {
            finite_or_zero(u.external_request).clamp(-p.external.max_torque, p.external.max_torque)
        } else {
            0.0
        };
        self.external = rate_limit(
            self.external,
            target,
            p.external.rate_up * dt,
            p.external.rate_down * dt,
        );

        // filtered pinion acceleration for inertia compensation
        if dt > 0.0 {
            if self.primed {
                let raw = (w_p - self.prev_pinion_speed) / dt;
                self.accel_filtered += coef.inertia * (raw - self.accel_filtered);
            }
            self.prev_pinion_speed = w_p;
            self.primed = true;
        }

        if !p.enabled {
            self.electrics.reset();
            self.motor_torque = 0.0;
            self.terms = ControllerTerms::default();
            return 0.0;
        }

        let mut terms = ControllerTerms::default();
        if p.assist.enabled {
            terms.assist = p.assist_gain_scale * assist_lookup(&p.assist, t_tb, speed * 3.6);
        }
        if p.damping.enabled {
            terms.damping = -(p.damping.gain + p.damping.gain_per_speed * speed) * w_p;
        }
        if p.inertia.enabled {
            terms.inertia = p.inertia.inertia * self.accel_filtered;
        }
        if p.friction.enabled {
            terms.friction = p.friction.torque * (w_p / p.friction.speed_scale).tanh();
        }
        terms.external = self.external;
        let hw = terms.assist + terms.damping + terms.inertia + terms.friction + terms.external;
        let cmd = (hw / p.motor_per_pinion).clamp(-p.motor_torque_limit, p.motor_torque_limit);
        let cmd = if cmd.is_finite() { cmd } else { 0.0 };
        if p.electrics.enabled {
            let (torque, state) = self.electrics.step(cmd, finite_or_zero(u.motor_speed), dt);
            self.motor_torque = torque;
            terms.electrics = state;
        } else {
            self.motor_torque = cmd;
        }
        terms.command = cmd;
        terms.motor_torque = self.motor_torque;
        self.terms = terms;
        self.motor_torque
    }
}

#[inline]
fn finite_or_zero(v: f64) -> f64 {
    if v.is_finite() {
        v
    } else {
        0.0
    }
}

/// Moves `current` toward `target`, magnitude growing by at most `up`, shrinking by at most
/// `down` per call; a sign change first shrinks to zero.
pub fn rate_limit(current: f64, target: f64, up: f64, down: f64) -> f64 {
    if current == target {
        return current;
    }
    if current == 0.0 || (current > 0.0) == (target > 0.0) && target != 0.0 {
        // same side (or from zero): grow or shrink in magnitude
        let (c, t) = (current.abs(), target.abs());
        let s = if current != 0.0 {
            current.signum()
        } else {
            target.signum()
        };
        let m = if t > c {
            (c + up).min(t)
        } else {
            (c - down).max(t)
        };
        s * m
    } else {
        // towards zero (release or sign change)
        current.signum() * (current.abs() - down).max(0.0)
    }
}

/// Bilinear interpolation in the assist table, odd in torque, clamped at the table's edges.
pub fn assist_lookup(a: &AssistParams, t_tb: f64, speed_kmh: f64) -> f64 {
    let s = if t_tb < 0.0 { -1.0 } else { 1.0 };
    let (i, fi) = bracket(&a.torque_nm, t_tb.abs());
    let (j, fj) = bracket(&a.speed_kmh, speed_kmh);
    let (Some(r0), Some(r1)) = (a.assist_nm.get(j), a.assist_nm.get(j + 1)) else {
        return 0.0;
    };
    let cell = |r: &Vec<f64>, k: usize| r.get(k).copied().unwrap_or(0.0);
    let lo = cell(r0, i) + fi * (cell(r0, i + 1) - cell(r0, i));
    let hi = cell(r1, i) + fi * (cell(r1, i + 1) - cell(r1, i));
    s * (lo + fj * (hi - lo))
}

/// Interval index `i` (so that `x` lies in `[bp[i], bp[i+1]]`) and the fraction, clamped.
fn bracket(bp: &[f64], x: f64) -> (usize, f64) {
    let n = bp.len();
    if n < 2 || !x.is_finite() {
        return (0, 0.0);
    }
    if x <= bp[0] {
        return (0, 0.0);
    }
    if x >= bp[n - 1] {
        return (n - 2, 1.0);
    }
    let mut i = 0;
    while i + 2 < n && x > bp[i + 1] {
        i += 1;
    }
    (i, (x - bp[i]) / (bp[i + 1] - bp[i]))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rate_limiter_rises_slowly_and_releases_fast() {
        let mut c = 0.0;
        for _ in 0..500 {
            c = rate_limit(c, 3.0, 0.002, 0.005);
        }
        assert!((c - 1.0).abs() < 1e-9, "{c}");
        for _ in 0..100 {
            c = rate_limit(c, 0.0, 0.002, 0.005);
        }
        assert!((c - 0.5).abs() < 1e-9, "{c}");
        // sign change: down to zero at the release rate, then up at the rise rate
        for _ in 0..100 {
            c = rate_limit(c, -1.0, 0.002, 0.005);
        }
        assert!(c.abs() < 0.005 + 1e-9, "{c}");
        for _ in 0..100 {
            c = rate_limit(c, -1.0, 0.002, 0.005);
        }
        assert!((c + 0.2).abs() < 0.0021, "{c}");
    }

    #[test]
    fn assist_table_is_bilinear_and_odd() {
        let a = AssistParams {
            enabled: true,
            torque_nm: vec![0.0, 2.0, 4.0],
            speed_kmh: vec![0.0, 100.0],
            assist_nm: vec![vec![0.0, 10.0, 30.0], vec![0.0, 2.0, 6.0]],
        };
        assert!((assist_lookup(&a, 1.0, 0.0) - 5.0).abs() < 1e-12);
        assert!((assist_lookup(&a, 3.0, 50.0) - 0.5 * (20.0 + 4.0)).abs() < 1e-12);
        assert!((assist_lookup(&a, -3.0, 50.0) + 12.0).abs() < 1e-12);
        assert!((assist_lookup(&a, 9.0, 500.0) - 6.0).abs() < 1e-12);
    }
}
