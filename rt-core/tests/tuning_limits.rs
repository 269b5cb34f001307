//! Every live-tunable parameter at either end of its live range (`runtime::tuning::TUNABLES`)
//! leaves a stable plant: a driver-torque step (1 Nm at 0 and 10 km/h, 3 Nm at 100 km/h, 6 s,
//! CS-3) does not diverge, ends in no oscillation (the steering-wheel rate reverses at most
//! twice above 1 deg/s over the last 1.5 s; a limit cycle reverses it every half period), and
//! keeps the motor torque within its limit. Physical oracle: damping and compensation change
//! how fast the wheel moves, not whether it comes to rest. (At 0 km/h the wheel runs into its
//! end stop and rebounds a few times before it rests: hence 6 s, not 4.)
//!
//! It fails on the ranges the live table had before: inertia compensation from 0.06 kg m^2
//! (of the configuration's 0 ..= 1) and friction compensation from 4 Nm (of 0 ..= 10) make
//! limit cycles here (11-56 reversals; `EXPLORE=HI` runs eleven values from the low end to HI
//! for every tunable and lists every failure). At the caps now (30x the default dampings,
//! 0.03 kg m^2, 1.5 Nm): no reversal; at 10 km/h the wheel is still creeping at 6 s.

use rt_core::config::PlantConfig;
use rt_core::cosim;
use rt_core::runtime::tuning::TUNABLES;
use rt_core::scenario::Scenario;

fn torque_step(speed_kmh: f64, torque_nm: f64) -> Scenario {
    Scenario::from_toml(
        &format!(
            "name = \"torque_step\"\ndescription = \"driver torque step\"\nduration_s = 6.0\n\
             vehicle_speed_kmh = {speed_kmh}\n[steering_torque]\nkind = \"step\"\n\
             amplitude = {torque_nm}\nstart_s = 0.5\nrise_s = 0.1\n"
        ),
        "tuning_limits",
    )
    .unwrap()
}

#[test]
fn every_tunable_at_either_end_of_its_live_range_leaves_a_stable_plant() {
    let base = PlantConfig::embedded_default();
    let case = cosim::case_by_name("CS-3").unwrap();
    let motor_limit = base.controller.motor_torque_limit;
    let mut failures = Vec::new();
    let values = |t: &rt_core::runtime::tuning::Tunable| -> Vec<f64> {
        if std::env::var("EXPLORE").is_ok() {
            let hi: f64 = std::env::var("EXPLORE").unwrap().parse().unwrap_or(t.hi);
            (0..=10)
                .map(|i| t.lo + (hi - t.lo) * i as f64 / 10.0)
                .collect()
        } else {
            vec![t.lo, t.hi]
        }
    };
    for t in TUNABLES.iter() {
        for value in values(t) {
            // Exploring may go past what the configuration takes.
            let Ok(config) = base.with_values(&[(t.key, toml::Value::Float(value))]) else {
                continue;
            };
            for (speed, torque) in [(0.0, 1.0), (10.0, 1.0), (100.0, 3.0)] {
                let what = format!("{} = {value} at {speed} km/h", t.key);
                let trace = cosim::run(&config, &torque_step(speed, torque), &case);
                assert!(!trace.diverged, "{what}: diverged");
                let rates: Vec<f64> = trace
                    .samples
                    .iter()
                    .filter(|s| s.t > 4.5)
                    .map(|s| s.epas.swa_rate.to_degrees())
                    .collect();
                let reversals = rates
                    .windows(2)
                    .filter(|w| w[0].signum() != w[1].signum() && w[0].abs().max(w[1].abs()) > 1.0)
                    .count();
                if reversals > 2 {
                    failures.push(format!("{what}: {reversals} rate reversals (oscillating)"));
                }
                let motor = trace
                    .samples
                    .iter()
                    .map(|s| s.motor_torque.abs())
                    .fold(0.0, f64::max);
                // The electrics' current loop may overshoot the commanded limit slightly.
                if motor > 1.01 * motor_limit {
                    failures.push(format!("{what}: motor torque {motor} Nm"));
                }
                assert!(
                    trace.samples.iter().all(|s| s.epas.swa.is_finite()),
                    "{what}"
                );
            }
        }
    }
    assert!(failures.is_empty(), "{}", failures.join("\n"));
}
