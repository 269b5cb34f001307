//! The soak's faults offline (rt_core::cosim::faults): what the plant should do after a torque
//! cut or a chassis outage, on the default plant and the 0.5 Hz sine of the soak.
//!
//! - Without faults the harness is the Jacobi run itself (bit for bit).
//! - Chassis outage of 500 ms, then a cold chassis joins: with the stale-chassis stand-in the
//!   steering stays near the fault-free path and returns to it; with the held force alone the
//!   rack runs off and the plant ends at the lock (why the stand-in exists).
//! - Torque cut of 1 s: the deviation decays to nothing (with the chassis' rack position anchored
//!   to the EPAS's; integrated alone it drifts and leaves a lasting offset).

use rt_core::config::PlantConfig;
use rt_core::cosim::faults::{run_with_faults, ChassisOutage, OfflineFaults, TorqueCut};
use rt_core::cosim::{self, Case};
use rt_core::scenario::Scenario;

fn rms_deg(a: &[f64], b: &[f64]) -> f64 {
    let s: f64 = a.iter().zip(b).map(|(x, y)| (x - y) * (x - y)).sum();
    (s / a.len() as f64).sqrt().to_degrees()
}

fn max_deg(a: &[f64], b: &[f64]) -> f64 {
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f64::max)
        .to_degrees()
}

fn swa(out: &[rt_core::epas::EpasOutput]) -> Vec<f64> {
    out.iter().map(|o| o.swa).collect()
}

/// SWA of `run` against `clean` between `t0` and `t1` s (1 ms samples).
fn window(run: &[f64], clean: &[f64], t0: f64, t1: f64) -> (f64, f64) {
    let (i, j) = ((t0 * 1e3) as usize, (t1 * 1e3) as usize);
    (
        rms_deg(&run[i..j], &clean[i..j]),
        max_deg(&run[i..j], &clean[i..j]),
    )
}

/// SWA of 56 s of the sine without faults and with the link's torque cut for 1 s at 41 s.
fn clean_and_one_second_cut(config: &PlantConfig) -> (Vec<f64>, Vec<f64>) {
    let sine = Scenario::resolve("sine").unwrap();
    let cut = OfflineFaults {
        torque_cut: Some(TorqueCut {
            start: 41.0,
            duration: 1.0,
            link_timeout: config.can.link_timeout_ms * 1e-3,
            fade: config.can.fade_ms * 1e-3,
        }),
        ..OfflineFaults::default()
    };
    let clean = swa(&run_with_faults(
        config,
        &sine,
        56.0,
        &OfflineFaults::default(),
    ));
    (clean, swa(&run_with_faults(config, &sine, 56.0, &cut)))
}

#[test]
fn without_faults_the_harness_is_the_jacobi_run() {
    let config = PlantConfig::embedded_default();
    let sine = Scenario::resolve("sine").unwrap();
    let case = cosim::case_by_name("CS-3")
        .unwrap()
        .with_coupling(config.runtime.coupling());
    assert_eq!(
        case.dt2_ms(),
        Some(config.runtime.chassis_period_us as f64 / 1e3)
    );
    let reference: Case = case;
    let trace = cosim::run(&config, &sine, &reference);
    let run = run_with_faults(&config, &sine, sine.duration_s, &OfflineFaults::default());
    assert_eq!(run.len() + 1, trace.samples.len());
    for (k, (o, s)) in run.iter().zip(&trace.samples[1..]).enumerate() {
        assert_eq!(
            o.swa.to_bits(),
            s.epas.swa.to_bits(),
            "SWA differs at tick {k}"
        );
        assert_eq!(o.rack_velocity.to_bits(), s.epas.rack_velocity.to_bits());
    }
}

fn outage(stand_in: bool) -> OfflineFaults {
    let config = PlantConfig::embedded_default();
    OfflineFaults {
        chassis_outage: Some(ChassisOutage {
            start: 14.0,
            duration: 0.5,
            stand_in,
            stale_steps: config.runtime.chassis_stale_steps,
        }),
        ..OfflineFaults::default()
    }
}

#[test]
fn chassis_outage_with_the_stand_in_stays_near_the_path_and_recovers() {
    let config = PlantConfig::embedded_default();
    let sine = Scenario::resolve("sine").unwrap();
    let duration = 24.0;
    let clean = swa(&run_with_faults(
        &config,
        &sine,
        duration,
        &OfflineFaults::default(),
    ));
    let held = swa(&run_with_faults(&config, &sine, duration, &outage(false)));
    let stood = swa(&run_with_faults(&config, &sine, duration, &outage(true)));
    let amplitude = clean[10_000..12_000]
        .iter()
        .fold(0.0f64, |a, x| a.max(x.abs()))
        .to_degrees();

    // During the outage and the cold chassis' first second (14-15.5 s): within half the
    // manoeuvre's amplitude (the new chassis starts without yaw rate or lateral velocity, so
    // its front slip first equals the road-wheel angle and the tie-rod force overshoots).
    let (_, during) = window(&stood, &clean, 14.0, 15.5);
    assert!(
        during < 0.5 * amplitude,
        "stand-in: SWA up to {during:.1} deg off during the outage (amplitude {amplitude:.1} deg)"
    );
    // Back on the fault-free path 4 s after the join (the soak's settle): within 0.3 deg RMS
    // over a period.
    let (after, _) = window(&stood, &clean, 18.5, 20.5);
    assert!(
        after < 0.3,
        "stand-in: {after:.3} deg RMS 4 s after the join"
    );

    // The held force alone: the rack runs off during the outage and the rejoined plant does not
    // come back (the front tyres are past their peak when the chassis joins).
    let (_, held_during) = window(&held, &clean, 14.0, 14.5);
    let (held_after, _) = window(&held, &clean, 18.5, 20.5);
    eprintln!(
        "amplitude {amplitude:.1} deg; stand-in: max {during:.1} deg during, {after:.3} deg RMS \
         after; held force: max {held_during:.1} deg during, {held_after:.1} deg RMS after"
    );
    assert!(
        held_during > 2.0 * during && held_after > 10.0 * after.max(0.1),
        "the held force alone is expected to run off: max {held_during:.1} deg during, \
         {held_after:.1} deg RMS after"
    );
}

#[test]
fn torque_cut_deviation_decays_to_nothing() {
    let config = PlantConfig::embedded_default();
    let (clean, run) = clean_and_one_second_cut(&config);
    // 2 s windows (one period of the sine) starting every 0.5 s after the cut's end.
    let rms: Vec<f64> = (0..24)
        .map(|h| {
            let t0 = 42.0 + 0.5 * h as f64;
            window(&run, &clean, t0, t0 + 2.0).0
        })
        .collect();
    eprintln!(
        "torque cut 1 s: SWA RMS vs fault-free, 2 s windows from 42 s every 0.5 s: {rms:.3?}"
    );
    // Large while the plant is still off its path; under 0.3 deg (the soak's 4 s settle) from
    // 4 s after the cut; gone after 8 s: the coupled plant has one periodic orbit.
    assert!(rms[0] > 5.0, "{rms:?}");
    assert!(rms[8] < 0.3, "4 s after the cut: {rms:?}");
    assert!(
        rms[16..].iter().all(|x| *x < 0.01),
        "no lasting offset: {rms:?}"
    );
}

#[test]
fn unanchored_chassis_rack_position_leaves_a_lasting_offset() {
    // The paper's coupling (the chassis integrates the rack velocity alone): after the same cut
    // the run settles on another orbit, the chassis' rack position off the EPAS's for good.
    let mut config = PlantConfig::embedded_default();
    config.runtime.anchor_chassis_rack_position = false;
    let (clean, run) = clean_and_one_second_cut(&config);
    let (late, _) = window(&run, &clean, 53.0, 55.0);
    eprintln!("unanchored: {late:.3} deg RMS 11 s after the cut");
    assert!(late > 0.05, "{late}");
}
