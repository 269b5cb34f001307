//! LuGre friction element (paper eqs 6-8; Astrom & Canudas de Wit 2008).
//!
//! ```text
//! dz/dt = v - sigma0 |v| z / g(v)                     (6)
//! g(v)  = Fc + (Fs - Fc) exp(-(v/vs)^2)               (7)
//! F     = sigma0 z + sigma1 dz/dt + sigma2 v          (8)
//! ```
//! The bristle equation is stiff: its rate `lambda = sigma0 |v| / g(v)` reaches 1e5..1e6 1/s at
//! rack speeds of a few dm/s. [`LuGre::bristle_step`] is the implicit (backward Euler, v frozen)
//! update `z+ = (z + h v) / (1 + h lambda)`: unconditionally stable, monotone, and exact in its
//! fixed point (`z = sign(v) g(v) / sigma0`). The mechanics treat the `z` rows the same way inside
//! their linearly implicit step.

use super::params::LuGreParams;

/// Force and partial derivatives of one LuGre element at (v, z).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct LuGreEval {
    /// Friction force F (eq 8), opposing positive `v` when positive.
    pub force: f64,
    /// Bristle rate dz/dt (eq 6).
    pub z_rate: f64,
    /// d(dz/dt)/dz = -lambda.
    pub dzr_dz: f64,
    /// d(dz/dt)/dv.
    pub dzr_dv: f64,
    /// dF/dz.
    pub df_dz: f64,
    /// dF/dv.
    pub df_dv: f64,
}

/// A LuGre friction element with pre-computed constants. `Copy`, allocation-free.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LuGre {
    pub enabled: bool,
    pub fc: f64,
    pub fs: f64,
    pub vs: f64,
    pub sigma0: f64,
    pub sigma1: f64,
    pub sigma2: f64,
    /// |z| never exceeds Fs/sigma0 in the continuous model; the discrete state is kept there.
    pub z_bound: f64,
    /// Above this `(v/vs)^2` the Stribeck term `(Fs - Fc) exp(-(v/vs)^2)` is below 1e-20 of
    /// `Fc` (and its share of dg/dv as small): `g` rounds to `Fc` exactly, so `exp` is skipped.
    /// Infinite (never skipped) without a positive Coulomb level.
    r2_cut: f64,
}

impl LuGre {
    pub fn new(p: &LuGreParams) -> Self {
        Self {
            enabled: p.enabled,
            fc: p.coulomb,
            fs: p.static_level,
            vs: p.stribeck_velocity,
            sigma0: p.sigma0,
            sigma1: p.sigma1,
            sigma2: p.sigma2,
            z_bound: p.static_level.max(p.coulomb) / p.sigma0,
            r2_cut: stribeck_cutoff(p.coulomb, p.static_level),
        }
    }

    /// Stribeck curve g(v) (eq 7) and its derivative dg/dv.
    #[inline]
    pub fn g(&self, v: f64) -> (f64, f64) {
        let r = v / self.vs;
        let r2 = r * r;
        if r2 > self.r2_cut {
            return (self.fc, 0.0);
        }
        let e = (-r2).exp();
        let g = self.fc + (self.fs - self.fc) * e;
        let dg = (self.fs - self.fc) * e * (-2.0 * r / self.vs);
        (g, dg)
    }

    /// Steady-state sliding friction g(v) sign(v) + sigma2 v (the oracle of the tests).
    pub fn steady_state_force(&self, v: f64) -> f64 {
        if !self.enabled {
            return 0.0;
        }
        self.g(v).0 * sign(v) + self.sigma2 * v
    }

    /// Steady-state bristle deflection at sliding velocity v.
    pub fn steady_state_z(&self, v: f64) -> f64 {
        sign(v) * self.g(v).0 / self.sigma0
    }

    /// Force, bristle rate and their partial derivatives at (v, z).
    #[inline]
    pub fn eval(&self, v: f64, z: f64) -> LuGreEval {
        if !self.enabled {
            return LuGreEval::default();
        }
        let (g, dg) = self.g(v);
        let abs_v = v.abs();
        let lambda = self.sigma0 * abs_v / g;
        let z_rate = v - lambda * z;
        // d(|v|/g)/dv = sign(v)/g - |v| g'/g^2
        let dlam_dv = self.sigma0 * (sign(v) / g - abs_v * dg / (g * g));
        let dzr_dv = 1.0 - dlam_dv * z;
        let dzr_dz = -lambda;
        LuGreEval {
            force: self.sigma0 * z + self.sigma1 * z_rate + self.sigma2 * v,
            z_rate,
            dzr_dz,
            dzr_dv,
            df_dz: self.sigma0 + self.sigma1 * dzr_dz,
            df_dv: self.sigma1 * dzr_dv + self.sigma2,
        }
    }

    /// Force and bristle rate at (v, z) without the partials: the same values as
    /// [`Self::eval`]'s `force` and `z_rate`.
    #[inline]
    pub fn force_and_rate(&self, v: f64, z: f64) -> (f64, f64) {
        if !self.enabled {
            return (0.0, 0.0);
        }
        let g = self.g(v).0;
        let lambda = self.sigma0 * v.abs() / g;
        let z_rate = v - lambda * z;
        (
            self.sigma0 * z + self.sigma1 * z_rate + self.sigma2 * v,
            z_rate,
        )
    }

    /// Implicit bristle update over `h` with `v` frozen: `z+ = (z + h v) / (1 + h lambda)`.
    /// Stable and monotone for every `h >= 0` and every `v`.
    #[inline]
    pub fn bristle_step(&self, z: f64, v: f64, h: f64) -> f64 {
        if !self.enabled {
            return 0.0;
        }
        let lambda = self.sigma0 * v.abs() / self.g(v).0;
        self.clamp_z((z + h * v) / (1.0 + h * lambda))
    }

    /// Keeps a discrete bristle state inside the continuous model's invariant set.
    #[inline]
    pub fn clamp_z(&self, z: f64) -> f64 {
        if !self.enabled {
            return 0.0;
        }
        z.clamp(-self.z_bound, self.z_bound)
    }
}

/// `(v/vs)^2` beyond which `(fs - fc) exp(-(v/vs)^2) < 1e-22 fc` (see `LuGre::r2_cut`):
/// `e^-50 = 2e-22`, and `r^2 e^-r^2` (the relative size of the dg/dv term in dlambda/dv)
/// falls below 1e-20 there too, far under the 1.1e-16 rounding of `fc + ...`.
fn stribeck_cutoff(fc: f64, fs: f64) -> f64 {
    if fc > 0.0 && fc.is_finite() && fs.is_finite() {
        50.0 + ((fs - fc).abs() / fc).max(1.0).ln()
    } else {
        f64::INFINITY
    }
}

/// sign with sign(0) = 0.
#[inline]
pub fn sign(v: f64) -> f64 {
    if v > 0.0 {
        1.0
    } else if v < 0.0 {
        -1.0
    } else {
        0.0
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn element() -> LuGre {
        LuGre::new(&LuGreParams {
            enabled: true,
            coulomb: 200.0,
            static_level: 250.0,
            stribeck_velocity: 1e-3,
            sigma0: 2e7,
            sigma1: 2e5,
            sigma2: 300.0,
        })
    }

    #[test]
    fn analytic_partials_match_finite_differences() {
        let f = element();
        for &(v, z) in &[(1e-3, 5e-6), (-3e-2, -1e-5), (0.2, 9e-6), (2e-4, -2e-6)] {
            let e = f.eval(v, z);
            let dv = 1e-7 * v.abs().max(1e-6);
            let dz = 1e-9;
            let fd_v = (f.eval(v + dv, z).force - f.eval(v - dv, z).force) / (2.0 * dv);
            let fd_z = (f.eval(v, z + dz).force - f.eval(v, z - dz).force) / (2.0 * dz);
            let fd_zr_v = (f.eval(v + dv, z).z_rate - f.eval(v - dv, z).z_rate) / (2.0 * dv);
            assert!(
                (fd_v - e.df_dv).abs() <= 1e-5 * e.df_dv.abs().max(1.0),
                "{fd_v} {e:?}"
            );
            assert!(
                (fd_z - e.df_dz).abs() <= 1e-5 * e.df_dz.abs().max(1.0),
                "{fd_z} {e:?}"
            );
            assert!((fd_zr_v - e.dzr_dv).abs() <= 1e-5 * e.dzr_dv.abs().max(1.0));
        }
    }

    #[test]
    fn bristle_step_is_bounded_for_huge_steps() {
        let f = element();
        let mut z = 0.0;
        for k in 0..1000 {
            let v = if k % 2 == 0 { 5.0 } else { -5.0 };
            z = f.bristle_step(z, v, 1e-3);
            assert!(z.abs() <= f.z_bound);
        }
    }
}
