//! Coupling-signal predictors for the explicit parallel (Jacobi) scheme.
//!
//! At each macro-step boundary `T_k` a model receives the other's output `y_k`; over the next
//! macro step `[T_k, T_k + H)` it needs the signal at `T_k + tau`. The paper holds `y_k`
//! (zero-order hold); section 5.2 names better explicit couplings as future work:
//! polynomial extrapolation, extrapolated interpolation (continuous input, no jumps at
//! boundaries), and a nearly-energy-preserving correction (NEPCE, Benedikt et al. 2013) that
//! feeds the energy residual of the power bond back into the next step's input.
//!
//! Allocation-free: the history is a fixed array, so the same predictor runs in the RT loop.

use serde::{Deserialize, Serialize};

/// The coupling option of a Jacobi run.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Coupling {
    /// Hold the last received value (the paper's choice).
    ZeroOrderHold,
    /// Extrapolate the line through the last two values.
    Linear,
    /// Extrapolate the parabola through the last three values.
    Quadratic,
    /// Ramp from the value used at the end of the previous step to the linearly extrapolated
    /// value at the end of this one: a continuous input, no jump at the boundary.
    ExtrapolatedInterpolation,
    /// Linear extrapolation plus a bounded, filtered correction that returns the power-bond
    /// energy residual of the last step (net of the correction's own share) over the next.
    EnergyCorrected,
}

impl Coupling {
    pub const ALL: [Coupling; 5] = [
        Coupling::ZeroOrderHold,
        Coupling::Linear,
        Coupling::Quadratic,
        Coupling::ExtrapolatedInterpolation,
        Coupling::EnergyCorrected,
    ];

    /// The name used on the command line and in reports.
    pub fn name(&self) -> &'static str {
        match self {
            Coupling::ZeroOrderHold => "zoh",
            Coupling::Linear => "linear",
            Coupling::Quadratic => "quadratic",
            Coupling::ExtrapolatedInterpolation => "extrapolated-interpolation",
            Coupling::EnergyCorrected => "energy-corrected",
        }
    }

    /// Parses a name as printed by [`Coupling::name`].
    pub fn from_name(name: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|c| c.name() == name)
    }
}

/// The energy residual is returned over about this time, s: in one macro step when steps are
/// long, spread over several when they are short (returning it all within 1 ms kicks the stiff
/// rack-belt dynamics into ringing).
const ENERGY_RETURN_TIME: f64 = 0.01;
/// Below this flow (m/s of rack velocity) the correction fades out: dividing the residual by a
/// vanishing velocity would ask for unbounded forces at every direction change.
const FLOW_REGULARISATION: f64 = 0.02;
/// Each new correction is blended into the last one with this weight: the residual responds to
/// the correction through the rack dynamics within one step, and an unfiltered correction can
/// lock into a period-2 oscillation (seen at dt2 = 5 ms near rack reversals).
const CORRECTION_BLEND: f64 = 0.3;

/// Predicts one coupling signal over a macro step from the values received at boundaries.
#[derive(Clone, Copy, Debug)]
pub struct CouplingPredictor {
    coupling: Coupling,
    macro_step: f64,
    /// `history[0]` is the newest value.
    history: [f64; 3],
    received: usize,
    /// Value used at the end of the previous macro step (extrapolated interpolation).
    last_used_end: f64,
    /// Start and end of the current interpolation ramp.
    ramp: (f64, f64),
    /// Additive correction over the current step (energy-corrected coupling).
    correction: f64,
    /// The other side's flow signal at the boundary (for the energy correction), e.g. the
    /// rack velocity when this predictor carries the tie-rod force.
    flow: f64,
}

impl CouplingPredictor {
    /// Forgets every received value (as new), e.g. when its model restarts.
    pub fn reset(&mut self) {
        *self = Self::new(self.coupling, self.macro_step);
    }

    pub fn new(coupling: Coupling, macro_step: f64) -> Self {
        Self {
            coupling,
            macro_step,
            history: [0.0; 3],
            received: 0,
            last_used_end: 0.0,
            ramp: (0.0, 0.0),
            correction: 0.0,
            flow: 0.0,
        }
    }

    pub fn coupling(&self) -> Coupling {
        self.coupling
    }

    /// Receives the value at the start of a new macro step.
    pub fn push(&mut self, value: f64) {
        // Non-finite input is held out: the last good value stays (the plant must never
        // propagate NaN from a broken peer).
        let value = if value.is_finite() {
            value
        } else {
            self.history[0]
        };
        self.history = [value, self.history[0], self.history[1]];
        self.received = (self.received + 1).min(3);
        if self.coupling == Coupling::ExtrapolatedInterpolation {
            let start = if self.received == 1 {
                value
            } else {
                self.last_used_end
            };
            let end = self.extrapolate(1.0);
            self.ramp = (start, end);
            self.last_used_end = end;
        }
    }

    /// Sets the flow the energy correction divides by (the partner signal of the power bond).
    pub fn set_flow(&mut self, flow: f64) {
        self.flow = if flow.is_finite() { flow } else { 0.0 };
    }

    /// The additive energy correction in force over the current macro step (0 unless
    /// energy-corrected).
    pub fn correction(&self) -> f64 {
        self.correction
    }

    /// Energy residual of the macro step just finished, J: (power seen - power produced) x dt,
    /// *excluding* what the previous correction itself contributed (feeding that back too
    /// makes the correction chase its own tail: a period-2 oscillation at the bound).
    /// The next step's value is corrected so that the residual is paid back (bounded).
    pub fn feed_energy_residual(&mut self, residual: f64) {
        if self.coupling != Coupling::EnergyCorrected || !residual.is_finite() {
            self.correction = 0.0;
            return;
        }
        // Correction dF such that dF * v * H = -residual, regularised near v = 0 and bounded to
        // a fraction of the signal so that it can never dominate it.
        let v = self.flow;
        let v_eps = FLOW_REGULARISATION;
        let gain = self.macro_step / (self.macro_step + ENERGY_RETURN_TIME);
        let raw = -gain * residual * v / ((v * v + v_eps * v_eps) * self.macro_step);
        let bound = 0.1 * self.history[0].abs() + 100.0;
        self.correction += CORRECTION_BLEND * (raw.clamp(-bound, bound) - self.correction);
    }

    /// The signal's mean over the current macro step, for a consumer that takes one constant
    /// input per step (the chassis): Simpson's rule, exact for every predictor here (all are
    /// polynomials of degree <= 2 in time). For a velocity input this makes the integrated
    /// position at the step's end exact, at the cost of one chassis step per macro step.
    pub fn mean(&self) -> f64 {
        let h = self.macro_step;
        (self.predict(0.0) + 4.0 * self.predict(0.5 * h) + self.predict(h)) / 6.0
    }

    /// The signal at `tau` seconds after the current macro step's start.
    pub fn predict(&self, tau: f64) -> f64 {
        let s = tau / self.macro_step;
        match self.coupling {
            Coupling::ZeroOrderHold => self.history[0],
            Coupling::EnergyCorrected => self.extrapolate(s) + self.correction,
            Coupling::Linear | Coupling::Quadratic => self.extrapolate(s),
            Coupling::ExtrapolatedInterpolation => {
                let (a, b) = self.ramp;
                a + (b - a) * s.clamp(0.0, 1.0)
            }
        }
    }

    /// Polynomial extrapolation at `s` macro steps past the newest value, using as many points
    /// as the option's order allows and the history holds.
    fn extrapolate(&self, s: f64) -> f64 {
        let [y0, y1, y2] = self.history;
        let order = match self.coupling {
            Coupling::Quadratic => 2,
            Coupling::Linear | Coupling::ExtrapolatedInterpolation | Coupling::EnergyCorrected => 1,
            _ => 0,
        }
        .min(self.received.saturating_sub(1));
        match order {
            0 => y0,
            1 => y0 + s * (y0 - y1),
            // Lagrange through (0, y0), (-1, y1), (-2, y2).
            _ => y0 + s * (3.0 * y0 - 4.0 * y1 + y2) / 2.0 + s * s * (y0 - 2.0 * y1 + y2) / 2.0,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn fed(c: Coupling, f: impl Fn(f64) -> f64, h: f64) -> CouplingPredictor {
        let mut p = CouplingPredictor::new(c, h);
        for k in 0..5 {
            p.push(f(k as f64 * h));
        }
        p
    }

    #[test]
    fn each_extrapolation_is_exact_on_polynomials_of_its_order() {
        let h = 0.01;
        let t4 = 4.0 * h;
        let constant = |_t: f64| 3.0;
        let line = |t: f64| 2.0 - 50.0 * t;
        let parabola = |t: f64| 1.0 + 3.0 * t - 400.0 * t * t;
        for tau in [0.0, 0.3 * h, h] {
            let zoh = fed(Coupling::ZeroOrderHold, constant, h).predict(tau);
            assert_eq!(zoh, 3.0);
            let lin = fed(Coupling::Linear, line, h).predict(tau);
            assert!((lin - line(t4 + tau)).abs() < 1e-12, "{lin}");
            let quad = fed(Coupling::Quadratic, parabola, h).predict(tau);
            assert!((quad - parabola(t4 + tau)).abs() < 1e-12, "{quad}");
        }
        // And not exact one order up: linear misses the parabola.
        let lin = fed(Coupling::Linear, parabola, h).predict(h);
        assert!((lin - parabola(t4 + h)).abs() > 1e-3);
    }

    #[test]
    fn extrapolated_interpolation_is_continuous_across_boundaries() {
        let h = 0.01;
        let f = |t: f64| (5.0 * t).sin();
        let mut p = CouplingPredictor::new(Coupling::ExtrapolatedInterpolation, h);
        p.push(f(0.0));
        let mut end_of_previous = p.predict(h);
        for k in 1..20 {
            p.push(f(k as f64 * h));
            assert!((p.predict(0.0) - end_of_previous).abs() < 1e-15);
            end_of_previous = p.predict(h);
        }
        // A line is still reproduced exactly once the ramp has caught up with it.
        let line = |t: f64| 1.0 + 2.0 * t;
        let p = fed(Coupling::ExtrapolatedInterpolation, line, h);
        assert!((p.predict(h) - line(5.0 * h)).abs() < 1e-12);
    }

    #[test]
    fn energy_correction_opposes_the_residual_and_is_bounded() {
        let mut p = CouplingPredictor::new(Coupling::EnergyCorrected, 0.01);
        p.push(1000.0);
        p.set_flow(0.05);
        // The EPAS saw more power than the chassis produced: lower the force it sees next.
        p.feed_energy_residual(0.2);
        assert!(p.predict(0.0) < 1000.0);
        p.feed_energy_residual(1e9);
        assert!(p.predict(0.0) >= 750.0 - 1e-9);
        p.feed_energy_residual(f64::NAN);
        assert_eq!(p.predict(0.0), 1000.0);
    }

    #[test]
    fn non_finite_input_holds_the_last_good_value() {
        let mut p = CouplingPredictor::new(Coupling::Linear, 0.01);
        p.push(1.0);
        p.push(f64::NAN);
        assert!(p.predict(0.005).is_finite());
    }
}
