//! Fixed-step integrators on nalgebra fixed-size vectors.
//!
//! Pure and allocation-free: the state lives on the stack. Models expose continuous-time
//! derivatives `f(x) -> dx/dt` (inputs frozen over the step, i.e. zero-order hold), and these
//! helpers advance them. Stiff parts (LuGre bristles, belt) have their own updates in the models.

use nalgebra::SVector;

/// One classical Runge-Kutta 4 step of `dx/dt = f(x)` over `h`.
#[inline]
pub fn rk4_step<const N: usize, F>(x: &SVector<f64, N>, h: f64, mut f: F) -> SVector<f64, N>
where
    F: FnMut(&SVector<f64, N>) -> SVector<f64, N>,
{
    let k1 = f(x);
    let k2 = f(&(x + k1 * (0.5 * h)));
    let k3 = f(&(x + k2 * (0.5 * h)));
    let k4 = f(&(x + k3 * h));
    x + (k1 + k2 * 2.0 + k3 * 2.0 + k4) * (h / 6.0)
}

/// Advances `dx/dt = f(x)` over `duration` with `substeps` equal RK4 steps.
#[inline]
pub fn rk4_substeps<const N: usize, F>(
    x: &SVector<f64, N>,
    duration: f64,
    substeps: usize,
    mut f: F,
) -> SVector<f64, N>
where
    F: FnMut(&SVector<f64, N>) -> SVector<f64, N>,
{
    let h = duration / substeps.max(1) as f64;
    let mut state = *x;
    for _ in 0..substeps.max(1) {
        state = rk4_step(&state, h, &mut f);
    }
    state
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Vector2;

    #[test]
    fn rk4_harmonic_oscillator_is_fourth_order() {
        // x'' = -x from (1, 0): exact x(t) = cos t. Halving h must cut the error ~16x.
        let f = |x: &Vector2<f64>| Vector2::new(x[1], -x[0]);
        let err = |n: usize| {
            let x = rk4_substeps(&Vector2::new(1.0, 0.0), 1.0, n, f);
            (x[0] - 1.0_f64.cos()).abs()
        };
        let ratio = err(20) / err(40);
        assert!((12.0..20.0).contains(&ratio), "convergence ratio {ratio}");
    }
}
