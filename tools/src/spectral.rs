//! Transfer-function estimation from simulated time series: Welch-averaged H1 estimator
//! (cross spectrum over input auto spectrum), Hann windows with 50 % overlap.

use rustfft::{num_complex::Complex64, FftPlanner};

/// Magnitude of an estimated frequency response at each frequency bin.
pub struct FrequencyResponse {
    pub frequency_hz: Vec<f64>,
    pub magnitude: Vec<f64>,
    /// Magnitude-squared coherence (1 = output fully explained by the input, linear).
    pub coherence: Vec<f64>,
}

impl FrequencyResponse {
    /// Log-interpolated magnitude at `f` (Hz), `None` outside the estimated band.
    pub fn magnitude_at(&self, f: f64) -> Option<f64> {
        let i = self.frequency_hz.iter().position(|&fi| fi >= f)?;
        if i == 0 {
            return (self.frequency_hz[0] == f).then(|| self.magnitude[0]);
        }
        let (f0, f1) = (self.frequency_hz[i - 1], self.frequency_hz[i]);
        let (m0, m1) = (self.magnitude[i - 1], self.magnitude[i]);
        let w = (f - f0) / (f1 - f0);
        Some(m0 * (m1 / m0).powf(w))
    }
}

/// H1 estimate of the response from `input` to `output`, both sampled at `sample_rate` Hz,
/// with Welch segments of `segment_len` samples (rounded down to even).
pub fn h1_estimate(
    input: &[f64],
    output: &[f64],
    sample_rate: f64,
    segment_len: usize,
) -> FrequencyResponse {
    let n = input.len().min(output.len());
    let seg = (segment_len.min(n) / 2) * 2;
    let hop = (seg / 2).max(1);
    let window: Vec<f64> = (0..seg)
        .map(|i| 0.5 - 0.5 * (2.0 * std::f64::consts::PI * i as f64 / seg as f64).cos())
        .collect();
    let fft = FftPlanner::new().plan_fft_forward(seg.max(1));
    let bins = seg / 2 + 1;
    let mut pxx = vec![0.0; bins];
    let mut pyy = vec![0.0; bins];
    let mut pyx = vec![Complex64::new(0.0, 0.0); bins];
    let mut start = 0;
    let mut bx = vec![Complex64::new(0.0, 0.0); seg];
    let mut by = bx.clone();
    while seg > 0 && start + seg <= n {
        let mean_x = input[start..start + seg].iter().sum::<f64>() / seg as f64;
        let mean_y = output[start..start + seg].iter().sum::<f64>() / seg as f64;
        for i in 0..seg {
            bx[i] = Complex64::new((input[start + i] - mean_x) * window[i], 0.0);
            by[i] = Complex64::new((output[start + i] - mean_y) * window[i], 0.0);
        }
        fft.process(&mut bx);
        fft.process(&mut by);
        for k in 0..bins {
            pxx[k] += bx[k].norm_sqr();
            pyy[k] += by[k].norm_sqr();
            pyx[k] += by[k] * bx[k].conj();
        }
        start += hop;
    }
    let df = sample_rate / seg.max(1) as f64;
    let mut out = FrequencyResponse {
        frequency_hz: Vec::new(),
        magnitude: Vec::new(),
        coherence: Vec::new(),
    };
    for k in 1..bins {
        if pxx[k] > 0.0 {
            out.frequency_hz.push(k as f64 * df);
            out.magnitude.push(pyx[k].norm() / pxx[k]);
            out.coherence
                .push(pyx[k].norm_sqr() / (pxx[k] * pyy[k]).max(f64::MIN_POSITIVE));
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn recovers_a_first_order_lag_from_broadband_input() {
        // y' = (x - y)/tau, tau = 0.1 s, driven by a deterministic pseudo-random sequence.
        let fs: f64 = 1000.0;
        let tau: f64 = 0.1;
        let n = 200_000;
        let mut state = 12345u64;
        let mut x = Vec::with_capacity(n);
        for _ in 0..n {
            state = state
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            x.push(((state >> 33) as f64 / (1u64 << 31) as f64) - 0.5);
        }
        // Exact discretisation of the lag for a zero-order-held input.
        let a = (-1.0 / (tau * fs)).exp();
        let mut y = vec![0.0; n];
        for i in 1..n {
            y[i] = a * y[i - 1] + (1.0 - a) * x[i - 1];
        }
        let h = h1_estimate(&x, &y, fs, 8192);
        for f in [0.5, 1.59, 5.0] {
            let expected = 1.0 / (1.0 + (2.0 * std::f64::consts::PI * f * tau).powi(2)).sqrt();
            let got = h.magnitude_at(f).unwrap();
            assert!(
                (got / expected - 1.0).abs() < 0.03,
                "at {f} Hz: {got} vs {expected}"
            );
        }
    }
}
