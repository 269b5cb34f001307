//! The co-simulation study's claims, checked on the default vehicle (paper section 5 and the
//! coupling extensions). Oracles are the truth reference and the paper's qualitative findings.

use rt_core::config::PlantConfig;
use rt_core::cosim::{
    self, metrics::nrmse, Case, Coupling, Scheme, Trace, STUDY_SIGNALS, TABLE2, TRUTH,
};
use rt_core::scenario::Scenario;

/// The paper's coupling: the chassis integrates the rack velocity alone.
fn config() -> PlantConfig {
    let mut c = PlantConfig::embedded_default();
    c.runtime.anchor_chassis_rack_position = false;
    c
}

/// The paper's sine manoeuvre, shortened to 3 s (1.5 periods) to keep the suite quick.
fn sine() -> Scenario {
    let mut s = Scenario::resolve("sine").unwrap();
    s.duration_s = 3.0;
    s
}

fn jacobi(dt2_ms: u32, coupling: Coupling) -> Case {
    Case {
        name: "test",
        scheme: Scheme::Jacobi {
            dt1_us: 1000,
            dt2_us: dt2_ms * 1000,
            coupling,
        },
    }
}

fn errors(run: &Trace, reference: &Trace) -> [f64; 4] {
    STUDY_SIGNALS.map(|(_, pick)| nrmse(&run.signal(pick), &reference.signal(pick)))
}

fn mean(e: &[f64; 4]) -> f64 {
    e.iter().sum::<f64>() / 4.0
}

#[test]
fn mono_reference_converges_to_the_truth() {
    let (c, s) = (config(), sine());
    let truth = cosim::run(&c, &s, &TRUTH);
    let ref1 = cosim::run(&c, &s, &TABLE2[0]);
    let e = errors(&ref1, &truth);
    println!(
        "Ref-1 (rtol {}) vs truth (rtol {}): {e:?}",
        cosim::REF_RTOL,
        cosim::TRUTH_RTOL
    );
    assert!(e.iter().all(|v| *v < 1e-3), "{e:?}");
    assert!(!truth.diverged && !ref1.diverged);
    // And the truth is a real manoeuvre: about 3-4 m/s^2 at 80 km/h (the scenario's design).
    let ay = truth
        .samples
        .iter()
        .map(|s| s.chassis.lateral_acceleration.abs())
        .fold(0.0, f64::max);
    assert!((2.5..4.5).contains(&ay), "peak lateral acceleration {ay}");
}

#[test]
fn zero_order_hold_error_grows_with_the_chassis_step() {
    let (c, s) = (config(), sine());
    let truth = cosim::run(&c, &s, &TRUTH);
    let e: Vec<f64> = [1, 5, 10, 20]
        .iter()
        .map(|&dt2| {
            mean(&errors(
                &cosim::run(&c, &s, &jacobi(dt2, Coupling::ZeroOrderHold)),
                &truth,
            ))
        })
        .collect();
    println!("mean NRMSE at dt2 = 1, 5, 10, 20 ms: {e:?}");
    assert!(e.windows(2).all(|w| w[1] > w[0]), "{e:?}");
    assert!(
        e[0] < 0.01,
        "CS-1 should be within 1 % of the truth: {}",
        e[0]
    );
}

#[test]
fn best_coupling_at_20_ms_is_as_good_as_zero_order_hold_at_5_ms() {
    let (c, s) = (config(), sine());
    let truth = cosim::run(&c, &s, &TRUTH);
    let zoh_5 = errors(
        &cosim::run(&c, &s, &jacobi(5, Coupling::ZeroOrderHold)),
        &truth,
    );
    let best_20 = Coupling::ALL
        .iter()
        .filter(|c| **c != Coupling::ZeroOrderHold)
        .map(|k| (k, errors(&cosim::run(&c, &s, &jacobi(20, *k)), &truth)))
        .inspect(|(k, e)| println!("{:>28} at 20 ms: {e:?}", k.name()))
        .min_by(|a, b| mean(&a.1).total_cmp(&mean(&b.1)))
        .unwrap();
    println!(
        "zero-order hold at 5 ms: {zoh_5:?}; best at 20 ms: {}",
        best_20.0.name()
    );
    for i in 0..4 {
        assert!(
            best_20.1[i] <= zoh_5[i],
            "state {}: {} > {}",
            STUDY_SIGNALS[i].0,
            best_20.1[i],
            zoh_5[i]
        );
    }
}

#[test]
fn energy_correction_reduces_the_accumulated_energy_residual() {
    let (c, s) = (config(), Scenario::resolve("sine").unwrap());
    for dt2 in [10, 20] {
        let residual = |k| cosim::run(&c, &s, &jacobi(dt2, k)).energy_residual.abs();
        let (zoh, linear, corrected) = (
            residual(Coupling::ZeroOrderHold),
            residual(Coupling::Linear),
            residual(Coupling::EnergyCorrected),
        );
        println!("dt2 {dt2} ms: |residual| zoh {zoh:.3} J, linear {linear:.3} J, energy-corrected {corrected:.3} J");
        assert!(corrected < 0.5 * zoh && corrected < linear, "dt2 {dt2}");
    }
}

#[test]
fn no_coupling_option_goes_unstable_on_chirp_or_step() {
    let c = config();
    for name in ["step", "chirp"] {
        let s = Scenario::resolve(name).unwrap();
        for coupling in Coupling::ALL {
            for dt2 in [1, 5, 10, 15, 20] {
                let trace = cosim::run(&c, &s, &jacobi(dt2, coupling));
                assert!(
                    !trace.diverged,
                    "{} at {dt2} ms diverged on {name}",
                    coupling.name()
                );
                let peak = trace
                    .samples
                    .iter()
                    .map(|x| x.epas.swa.abs())
                    .fold(0.0, f64::max);
                assert!(
                    peak < 3.0,
                    "{} at {dt2} ms on {name}: |SWA| {peak} rad",
                    coupling.name()
                );
            }
        }
    }
}

#[test]
fn instability_is_detected_and_the_run_stopped() {
    // Far beyond Table 2: a 200 ms chassis step with quadratic extrapolation amplifies every
    // rack reversal. The run must report it, not return garbage.
    let (c, s) = (config(), Scenario::resolve("step").unwrap());
    let trace = cosim::run(&c, &s, &jacobi(200, Coupling::Quadratic));
    println!(
        "diverged: {}, samples: {}",
        trace.diverged,
        trace.samples.len()
    );
    assert!(trace.diverged);
    assert!(trace
        .samples
        .iter()
        .all(|x| x.epas.swa.is_finite() || x.t == trace.samples.last().unwrap().t));
}

#[test]
fn jacobi_runs_are_deterministic() {
    let (c, s) = (config(), sine());
    let a = cosim::run(&c, &s, &jacobi(10, Coupling::Quadratic));
    let b = cosim::run(&c, &s, &jacobi(10, Coupling::Quadratic));
    assert!(a.samples.iter().zip(&b.samples).all(|(x, y)| x == y));
}
