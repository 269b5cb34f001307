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
    rk4_step_from(x, &k1, h, f)
}

/// [`rk4_step`] with `k1 = f(x)` supplied by the caller (a model that already evaluated its
/// derivatives at `x`). Same arithmetic.
#[inline]
pub fn rk4_step_from<const N: usize, F>(
    x: &SVector<f64, N>,
    k1: &SVector<f64, N>,
    h: f64,
    mut f: F,
) -> SVector<f64, N>
where
    F: FnMut(&SVector<f64, N>) -> SVector<f64, N>,
{
    let k1 = *k1;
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
    #[test]
    fn dopri5_meets_tolerance_on_a_stiffish_oscillator() {
        // Damped oscillator, w = 1000 rad/s: x(t) known in closed form.
        let (w, z) = (1000.0f64, 0.05f64);
        let f = |x: &Vector2<f64>| Vector2::new(x[1], -w * w * x[0] - 2.0 * z * w * x[1]);
        let mut h = 1e-5;
        let t = 0.01;
        let (x, steps) = dopri5(
            &Vector2::new(1.0, 0.0),
            t,
            &mut h,
            1e-10,
            &Vector2::new(1e-12, 1e-9),
            f,
        );
        let wd = w * (1.0 - z * z).sqrt();
        let exact = (-z * w * t).exp() * ((wd * t).cos() + z * w / wd * (wd * t).sin());
        assert!((x[0] - exact).abs() < 1e-7, "{} vs {exact}", x[0]);
        assert!(steps > 10);
    }
}

/// Adaptive Dormand-Prince 5(4) integration of `dx/dt = f(x)` over `duration`, starting with
/// step `h` (updated in place so consecutive calls keep a good step). Mixed absolute/relative
/// error control per component: `|err_i| <= atol_i + rtol |x_i|`. Returns the state and the
/// number of accepted steps. Used offline for reference solutions only (it is not fixed-cost).
pub fn dopri5<const N: usize, F>(
    x: &SVector<f64, N>,
    duration: f64,
    h: &mut f64,
    rtol: f64,
    atol: &SVector<f64, N>,
    mut f: F,
) -> (SVector<f64, N>, usize)
where
    F: FnMut(&SVector<f64, N>) -> SVector<f64, N>,
{
    const C: [[f64; 6]; 6] = [
        [1.0 / 5.0, 0.0, 0.0, 0.0, 0.0, 0.0],
        [3.0 / 40.0, 9.0 / 40.0, 0.0, 0.0, 0.0, 0.0],
        [44.0 / 45.0, -56.0 / 15.0, 32.0 / 9.0, 0.0, 0.0, 0.0],
        [
            19372.0 / 6561.0,
            -25360.0 / 2187.0,
            64448.0 / 6561.0,
            -212.0 / 729.0,
            0.0,
            0.0,
        ],
        [
            9017.0 / 3168.0,
            -355.0 / 33.0,
            46732.0 / 5247.0,
            49.0 / 176.0,
            -5103.0 / 18656.0,
            0.0,
        ],
        [
            35.0 / 384.0,
            0.0,
            500.0 / 1113.0,
            125.0 / 192.0,
            -2187.0 / 6784.0,
            11.0 / 84.0,
        ],
    ];
    // Difference between the 5th- and 4th-order weights (stage 7 is FSAL).
    const E: [f64; 7] = [
        71.0 / 57600.0,
        0.0,
        -71.0 / 16695.0,
        71.0 / 1920.0,
        -17253.0 / 339200.0,
        22.0 / 525.0,
        -1.0 / 40.0,
    ];
    let mut state = *x;
    let mut t = 0.0;
    let mut accepted = 0;
    let mut k = [SVector::<f64, N>::zeros(); 7];
    k[0] = f(&state);
    while t < duration {
        let step = (*h).min(duration - t);
        let last = step >= duration - t;
        for s in 0..6 {
            let mut xs = state;
            for (j, kj) in k.iter().enumerate().take(s + 1) {
                if C[s][j] != 0.0 {
                    xs += kj * (C[s][j] * step);
                }
            }
            k[s + 1] = f(&xs);
        }
        // Stage 6's argument is the 5th-order solution.
        let mut x_new = state;
        for (j, kj) in k.iter().enumerate().take(6) {
            x_new += kj * (C[5][j] * step);
        }
        let mut err = 0.0f64;
        for i in 0..N {
            let mut e = 0.0;
            for (j, kj) in k.iter().enumerate() {
                e += E[j] * kj[i];
            }
            let scale = atol[i] + rtol * state[i].abs().max(x_new[i].abs());
            err = err.max((e * step / scale).abs());
        }
        if err <= 1.0 || step <= 1e-12 {
            state = x_new;
            t = if last { duration } else { t + step };
            k[0] = k[6];
            accepted += 1;
            *h = step * (0.9 * err.max(1e-10).powf(-0.2)).clamp(0.2, 5.0);
        } else {
            *h = step * (0.9 * err.powf(-0.25)).clamp(0.1, 0.9);
        }
        if !err.is_finite() {
            break;
        }
    }
    (state, accepted)
}

/// LU factorisation with partial pivoting of a fixed-size matrix (no allocation, no panic).
#[derive(Clone, Copy, Debug)]
pub struct Lu<const N: usize> {
    lu: nalgebra::SMatrix<f64, N, N>,
    perm: [usize; N],
}

impl<const N: usize> Lu<N> {
    /// Factors `a`; `None` if a pivot is zero or not finite.
    #[inline]
    pub fn new(mut a: nalgebra::SMatrix<f64, N, N>) -> Option<Self> {
        let mut perm = [0usize; N];
        for (i, p) in perm.iter_mut().enumerate() {
            *p = i;
        }
        for col in 0..N {
            let mut piv = col;
            let mut best = a[(col, col)].abs();
            for row in col + 1..N {
                let v = a[(row, col)].abs();
                if v > best {
                    best = v;
                    piv = row;
                }
            }
            if !(best > 0.0 && best.is_finite()) {
                return None;
            }
            if piv != col {
                a.swap_rows(piv, col);
                perm.swap(piv, col);
            }
            let inv = 1.0 / a[(col, col)];
            for row in col + 1..N {
                let factor = a[(row, col)] * inv;
                a[(row, col)] = factor;
                if factor != 0.0 {
                    for k in col + 1..N {
                        a[(row, k)] -= factor * a[(col, k)];
                    }
                }
            }
        }
        Some(Self { lu: a, perm })
    }

    /// Solves `a x = b`.
    #[inline]
    pub fn solve(&self, b: &SVector<f64, N>) -> SVector<f64, N> {
        let mut y = SVector::<f64, N>::zeros();
        for i in 0..N {
            let mut s = b[self.perm[i]];
            for k in 0..i {
                s -= self.lu[(i, k)] * y[k];
            }
            y[i] = s;
        }
        for i in (0..N).rev() {
            let mut s = y[i];
            for k in i + 1..N {
                s -= self.lu[(i, k)] * y[k];
            }
            y[i] = s / self.lu[(i, i)];
        }
        y
    }
}

/// `gamma = 2 - sqrt 2` of TR-BDF2.
pub const TRBDF2_GAMMA: f64 = 2.0 - std::f64::consts::SQRT_2;

/// The factor `w` of the TR-BDF2 iteration matrix `I - w J` for a step `h`:
/// `w = gamma h / 2` (= `(1 - gamma) / (2 - gamma) h` as well).
#[inline]
pub fn trbdf2_w(h: f64) -> f64 {
    0.5 * TRBDF2_GAMMA * h
}

/// One linearly implicit TR-BDF2 step (Bank et al. 1985; gamma = 2 - sqrt 2) of
/// `dx/dt = f(x)` over `h`, with the Jacobian `jac` at `x`:
/// a linearised trapezoidal stage to `t + gamma h`, then one Newton step of BDF2 to `t + h`.
/// Both stages share one LU of `I - (gamma/2) h J`. Second order, L-stable (stiff modes are
/// damped, not rung), and for oscillatory modes with `|h omega| << 1` nearly
/// energy-preserving (`1 - |R(i y)|^2 = 0.0074 y^4`). Needs two evaluations of `f`.
/// Falls back to explicit Euler if the matrix is singular.
#[inline]
pub fn trbdf2_step<const N: usize, F>(
    x: &SVector<f64, N>,
    f0: &SVector<f64, N>,
    jac: &nalgebra::SMatrix<f64, N, N>,
    h: f64,
    f: F,
) -> SVector<f64, N>
where
    F: FnMut(&SVector<f64, N>) -> SVector<f64, N>,
{
    let a = nalgebra::SMatrix::<f64, N, N>::identity() - jac * trbdf2_w(h);
    let Some(lu) = Lu::new(a) else {
        return x + f0 * h;
    };
    trbdf2_step_factored(x, f0, h, |r| lu.solve(r), f)
}

/// [`trbdf2_step`] with the linear solver supplied by the caller: `solve(r)` must return
/// `(I - w J)^-1 r` with `w = `[`trbdf2_w`]`(h)` (for models that exploit the structure of
/// their Jacobian). Same stages, same arithmetic.
#[inline]
pub fn trbdf2_step_factored<const N: usize, S, F>(
    x: &SVector<f64, N>,
    f0: &SVector<f64, N>,
    h: f64,
    mut solve: S,
    mut f: F,
) -> SVector<f64, N>
where
    S: FnMut(&SVector<f64, N>) -> SVector<f64, N>,
    F: FnMut(&SVector<f64, N>) -> SVector<f64, N>,
{
    let gamma = TRBDF2_GAMMA;
    let w = trbdf2_w(h);
    let xg = x + solve(&(f0 * (gamma * h)));
    let fg = f(&xg);
    let c = 1.0 / (gamma * (2.0 - gamma));
    let b = xg * c - x * ((1.0 - gamma) * (1.0 - gamma) * c);
    xg + solve(&(b - xg + fg * w))
}

#[cfg(test)]
mod trbdf2_tests {
    use super::*;
    use nalgebra::{Matrix2, Vector2};

    #[test]
    fn trbdf2_is_second_order_and_l_stable() {
        // x'' = -x: error ratio ~4 when halving h
        let jac = Matrix2::new(0.0, 1.0, -1.0, 0.0);
        let run = |n: usize| {
            let h = 1.0 / n as f64;
            let mut x = Vector2::new(1.0, 0.0);
            for _ in 0..n {
                let f0 = jac * x;
                x = trbdf2_step(&x, &f0, &jac, h, |y| jac * y);
            }
            (x[0] - 1.0_f64.cos()).abs()
        };
        let ratio = run(50) / run(100);
        assert!((3.5..4.5).contains(&ratio), "{ratio}");
        // very stiff decay: one step nearly kills it
        let j = Matrix2::new(-1e6, 0.0, 0.0, -1e6);
        let x = Vector2::new(1.0, 1.0);
        let x1 = trbdf2_step(&x, &(j * x), &j, 1e-3, |y| j * y);
        assert!(x1.amax() < 1e-2, "{x1}");
    }
}
