//! Live tuning during a real-time run (issue 15): a parameter change sent over the bus while
//! both loops run on SCHED_FIFO threads is
//! - acknowledged with the model step it starts at, which lies between the plant's step when
//!   the request was sent and its step when the answer came;
//! - recorded (tuning_changes.csv beside the .hlog files, and the run report) with that step,
//!   the old and the new value;
//! - reproduced bit for bit offline: the EPAS/chassis steppers of `cosim::run` with the
//!   recorded changes applied at their steps ([`TuningSchedule`]) give the RT run's SWA and
//!   rack velocity at every step, while the run without the changes departs from it right
//!   after the change's step;
//! - re-checked by the loop: a value out of range sent raw is refused, nothing changes;
//! - with zero allocations on the RT threads after warm-up (counting allocator).

use rt_core::bus::{Bus, PlantStatusPayload};
use rt_core::chassis::slot::{sane_road_friction, ChassisModel};
use rt_core::chassis::ChassisOutput;
use rt_core::config::PlantConfig;
use rt_core::cosim::{self, ChassisStepper, Coupling, EpasStepper};
use rt_core::runtime::alloc::CountingAllocator;
use rt_core::runtime::plant::{run_plant, step_recorder, PlantRunOptions, PlantSetup};
use rt_core::runtime::tuning::{
    self, source, validate_changes, ParamChange, TuningChange, TuningClient, TuningError,
    TuningSchedule,
};
use rt_core::scenario::Scenario;
use std::time::{Duration, Instant};

#[global_allocator]
static ALLOC: CountingAllocator = CountingAllocator;

/// The offline Jacobi run of `cosim::run` (ZOH, CS-3 timing), built from the same steppers,
/// with `changes` applied before the model steps they were recorded at. (swa, rack velocity)
/// bits after each step.
fn replay(
    config: &PlantConfig,
    scenario: &Scenario,
    changes: Vec<TuningChange>,
) -> Vec<(u64, u64)> {
    let (dt1, dt2, n) = (1e-3, 1e-2, 10usize);
    let coupling = Coupling::ZeroOrderHold;
    let mut epas = EpasStepper::new(config, coupling, dt1, dt2);
    let mut chassis = ChassisStepper::new(config, coupling, dt2);
    let mut schedule = TuningSchedule::new(&epas, tuning::ramp_steps(config), changes);
    let mut chassis_out: ChassisOutput = chassis.model.output();
    let mut chassis_energy = 0.0;
    let macro_steps = (scenario.duration_s / dt2).round() as usize;
    let mut out = Vec::with_capacity(macro_steps * n);
    // The chassis takes the road friction of the last tick before its boundary, as in
    // `cosim::run` and the RT loops.
    let mut road_friction = sane_road_friction(scenario.road_friction(0.0));
    for k in 0..macro_steps {
        epas.on_boundary(chassis_out.tie_rod_force, chassis_energy);
        let b = epas.output();
        let (next, energy) = chassis
            .macro_step(
                b.rack_velocity,
                b.rack_position,
                scenario.vehicle_speed(),
                road_friction,
            )
            .expect("the native chassis never fails a step");
        chassis_energy = energy;
        for j in 0..n {
            let step = k * n + j;
            schedule.before_step(step as u64, &mut epas);
            let driver = scenario.sample(step as f64 * dt1);
            road_friction = sane_road_friction(driver.road_friction);
            let (o, _) = epas.tick(j, &driver);
            out.push((o.swa.to_bits(), o.rack_velocity.to_bits()));
        }
        chassis_out = next;
    }
    out
}

fn status_step(status: &mut rt_core::bus::BusReader<PlantStatusPayload>) -> u64 {
    status.read().step
}

#[test]
fn plant_rt_live_change_applies_at_its_tick_and_replays_bit_for_bit() {
    let config = PlantConfig::embedded_default();
    let scenario = Scenario::resolve("sine").unwrap();

    // The replay loop is cosim::run's Jacobi run: without changes, the same bits.
    let offline = cosim::run(&config, &scenario, &cosim::case_by_name("CS-3").unwrap());
    let unchanged = replay(&config, &scenario, Vec::new());
    for (i, &(swa, v)) in unchanged.iter().enumerate() {
        let s = &offline.samples[i + 1];
        assert_eq!(
            (swa, v),
            (s.epas.swa.to_bits(), s.epas.rack_velocity.to_bits())
        );
    }

    let targets = [
        ParamChange::new("controller.assist_gain_scale", 1.3).unwrap(),
        ParamChange::new("controller.damping.gain", 0.08).unwrap(),
        ParamChange::new("epas.column.torsion_bar_damping", 0.05).unwrap(),
    ];
    validate_changes(&config, &targets).expect("valid changes");
    let mut last = String::new();
    for attempt in 1..=3 {
        let dir = std::env::temp_dir().join(format!("sp-tuning-{}-{attempt}", std::process::id()));
        let bus_prefix = format!("sp-test-{}-tuning-{attempt}", std::process::id());
        let mut setup = PlantSetup::new(config.clone(), scenario.clone());
        setup.bus_prefix = bus_prefix.clone();
        let mut opts = PlantRunOptions::new(setup, Duration::from_secs(2));
        opts.out_dir = Some(dir.clone());
        let (obs, rx) = step_recorder(10_000);
        opts.observer = Some(obs);
        let run = std::thread::spawn(move || run_plant(opts));

        // Wait for the plant to be ~0.6 s into its run, then change the feel.
        let probe = Bus::with_node_name(&bus_prefix, "sp-test-probe").unwrap();
        let mut status = probe.reader::<PlantStatusPayload>().unwrap();
        let end = Instant::now() + Duration::from_secs(10);
        while status_step(&mut status) < 600 {
            assert!(Instant::now() < end, "the plant did not start");
            std::thread::sleep(Duration::from_millis(5));
        }
        let mut client =
            TuningClient::connect(&bus_prefix, "sp-test-tuner", source::CLI).expect("connect");
        assert_eq!(client.state().tunables as usize, tuning::TUNABLES.len());
        // A value out of range, sent raw past the sender's check: the loop refuses it whole.
        let bad = [
            ParamChange::new("controller.damping.gain", 0.1).unwrap(),
            ParamChange::new("controller.assist_gain_scale", 5.0).unwrap(),
        ];
        match client.submit(&bad, Duration::from_secs(2)) {
            Err(TuningError::Rejected { reason, .. }) => {
                assert!(reason.contains("out of range"), "{reason}");
                assert!(reason.contains("controller.assist_gain_scale"), "{reason}");
            }
            other => panic!("an out-of-range value was not refused: {other:?}"),
        }
        let before = status_step(&mut status);
        let ack = client
            .submit(&targets, Duration::from_secs(2))
            .expect("ack");
        let after = status_step(&mut status);
        drop(client);
        let report = run.join().unwrap().expect("plant run");
        let rec = rx.recv_timeout(Duration::from_secs(5)).expect("recording");

        assert!(report.allocator_installed);
        assert_eq!(
            report.rt_allocations, 0,
            "allocations in the RT threads after warm-up"
        );
        // Applied at the first model step of the first tick after the request.
        assert!(
            (before..=after + 1).contains(&ack.applied_step),
            "applied at step {} outside [{before}, {}]",
            ack.applied_step,
            after + 1
        );
        assert_eq!(
            ack.ramp_steps, 500,
            "controller.tuning_ramp_ms = 500 at 1 ms"
        );
        let changes = &report.tuning_changes;
        assert_eq!(changes.len(), targets.len(), "{changes:?}");
        for (c, t) in changes.iter().zip(&targets) {
            assert_eq!((c.id, c.new, c.step), (t.id, t.value, ack.applied_step));
            assert_eq!(c.request_seq, ack.request_seq);
        }
        assert_eq!(changes[0].old, 1.0);
        assert_eq!(changes[1].old, config.controller.damping.gain);
        // The CSV beside the .hlog files holds the same changes, value bits included.
        let csv = std::fs::read_to_string(dir.join(tuning::CHANGES_CSV)).unwrap();
        let from_csv = tuning::parse_changes_csv(&csv).unwrap();
        assert_eq!(from_csv.len(), changes.len());
        for (a, b) in from_csv.iter().zip(changes) {
            assert_eq!(
                (a.step, a.id, a.old.to_bits(), a.new.to_bits(), a.ramp_steps),
                (b.step, b.id, b.old.to_bits(), b.new.to_bits(), b.ramp_steps)
            );
        }
        let _ = std::fs::remove_dir_all(&dir);

        let e = report.epas_plant.unwrap();
        let lost = report.chassis_plant.unwrap().lost_steps;
        if e.stale_chassis_steps > 0 || lost > 0 {
            // A missed deadline cost the run a fresh chassis value: another trajectory. Retry.
            last = format!(
                "attempt {attempt}: {} stale, {lost} lost chassis steps",
                e.stale_chassis_steps
            );
            eprintln!("{last}");
            continue;
        }
        let replayed = replay(&config, &scenario, from_csv);
        assert!(rec.len() >= 1900, "only {} steps recorded", rec.len());
        let at = ack.applied_step;
        let mut departed = None;
        for (i, &(stamp, swa, v)) in rec.iter().enumerate() {
            assert_eq!(stamp, i as u64 + 1, "steps are consecutive");
            let k = stamp as usize - 1;
            assert_eq!(
                (swa, v),
                replayed[k],
                "step {stamp}: the RT run and the replay of its changes differ"
            );
            if (swa, v) != unchanged[k] && departed.is_none() {
                departed = Some(stamp);
            }
        }
        // State `at` is the last one computed before the change; `at + 1` uses it.
        assert_eq!(
            departed,
            Some(at + 1),
            "the change must act from step {at} on, not before"
        );
        eprintln!(
            "change at step {at} (sent at {before}, acknowledged by {after}); {} steps \
             bit-exact with the replay",
            rec.len()
        );
        return;
    }
    panic!("no RT run without missed chassis deadlines in 3 attempts; last: {last}");
}
