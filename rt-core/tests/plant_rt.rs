//! The plant in real time (issue 4): both loops on real SCHED_FIFO threads over the bus.
//! - Bit-exactness: a 2 s RT run of the built-in sine at CS-3 timing, with no stale chassis
//!   step, reproduces `cosim::run(config, sine, CS-3)` bit for bit (SWA and rack velocity of
//!   every EPAS step), for every coupling option. A noisy VM may cost a run its freshness:
//!   then it is retried, at most 3 times, and the test fails naming the counts.
//! - Staleness: the chassis loop stopped mid-run -> the EPAS keeps ticking, holds F_rod, raises
//!   the fault after `chassis_stale_steps`; a new chassis joining the running grid clears it.
//! - Every run: zero allocations in the RT threads after warm-up (counting allocator).

use rt_core::config::PlantConfig;
use rt_core::cosim::{self, Coupling};
use rt_core::epas::EpasOutput;
use rt_core::runtime::alloc::{self, CountingAllocator};
use rt_core::runtime::plant::{
    fault, run_plant, spawn_chassis, spawn_epas, step_recorder, ChassisCounters, ChassisStart,
    EpasCounters, EpasObserver, PlantRunOptions, PlantRunReport, PlantSetup, StepRecord,
};
use rt_core::runtime::timer::monotonic_now_ns;
use rt_core::runtime::LoopHandle;
use rt_core::scenario::Scenario;
use std::sync::atomic::Ordering;
use std::sync::mpsc::Receiver;
use std::sync::Arc;
use std::sync::Mutex;
use std::time::Duration;

#[global_allocator]
static ALLOC: CountingAllocator = CountingAllocator;

/// The RT tests share two cores: one at a time.
static SERIAL: Mutex<()> = Mutex::new(());

fn lock() -> std::sync::MutexGuard<'static, ()> {
    SERIAL.lock().unwrap_or_else(|e| e.into_inner())
}

fn prefix(name: &str) -> String {
    format!("sp-test-{}-{name}", std::process::id())
}

/// Records every step ([`step_recorder`]); with `stall`, the EPAS thread sleeps `stall.1`
/// after step `stall.0` (a platform stall, injected).
fn recorder(
    capacity: usize,
    stall: Option<(u64, Duration)>,
) -> (EpasObserver, Receiver<Vec<StepRecord>>) {
    let (mut record, rx) = step_recorder(capacity);
    let obs: EpasObserver = Box::new(move |stamp: u64, o: &EpasOutput| {
        if let Some((at, d)) = stall {
            if stamp == at {
                std::thread::sleep(d);
            }
        }
        record(stamp, o);
    });
    (obs, rx)
}

fn rt_run(
    coupling: Coupling,
    seconds: f64,
    stall: Option<(u64, Duration)>,
) -> (PlantRunReport, Vec<StepRecord>) {
    let config = PlantConfig::embedded_default();
    let scenario = Scenario::resolve("sine").unwrap();
    let mut setup = PlantSetup::new(config, scenario);
    setup.coupling = coupling;
    setup.bus_prefix = prefix(&format!("exact-{}", coupling.name()));
    let mut opts = PlantRunOptions::new(setup, Duration::from_secs_f64(seconds));
    let (obs, rx) = recorder(10_000, stall);
    opts.observer = Some(obs);
    let report = run_plant(opts).expect("plant run");
    let rec = rx.recv_timeout(Duration::from_secs(5)).expect("recording");
    (report, rec)
}

fn check_bit_exact(coupling: Coupling) {
    check_bit_exact_with(coupling, None);
}

fn check_bit_exact_with(coupling: Coupling, stall: Option<(u64, Duration)>) {
    let _g = lock();
    let config = PlantConfig::embedded_default();
    let scenario = Scenario::resolve("sine").unwrap();
    let case = cosim::case_by_name("CS-3").unwrap().with_coupling(coupling);
    let offline = cosim::run(&config, &scenario, &case);
    assert!(!offline.diverged);
    let mut last = String::new();
    for attempt in 1..=3 {
        let (r, rec) = rt_run(coupling, 2.0, stall);
        assert!(r.allocator_installed);
        assert_eq!(
            r.rt_allocations, 0,
            "allocations in the RT threads after warm-up"
        );
        let e = r.epas_plant.unwrap();
        let c = r.chassis_plant.unwrap();
        let eo = r.epas.as_ref().unwrap().summary.counters;
        let co = r.chassis.as_ref().unwrap().summary.counters;
        let missed = format!(
            "attempt {attempt}: {} stale chassis steps, {} lost chassis steps, EPAS overruns {} \
             (skipped {}), chassis overruns {}, model catch-up steps {}",
            e.stale_chassis_steps,
            c.lost_steps,
            eo.overruns,
            eo.skipped,
            co.overruns,
            e.catch_up_steps
        );
        eprintln!("{}: {missed}", coupling.name());
        if e.stale_chassis_steps > 0 || c.lost_steps > 0 {
            // A missed deadline cost the run a fresh chassis value: its trajectory is
            // legitimately different. Retry.
            last = missed;
            continue;
        }
        // Fresh at every boundary (late EPAS ticks catch their model steps up, so overruns
        // alone do not change the trajectory): bit for bit.
        assert!(rec.len() >= 1900, "only {} steps recorded", rec.len());
        for (i, &(stamp, swa, v)) in rec.iter().enumerate() {
            assert_eq!(stamp, i as u64 + 1, "steps are consecutive");
            let s = &offline.samples[stamp as usize];
            assert_eq!(
                (swa, v),
                (s.epas.swa.to_bits(), s.epas.rack_velocity.to_bits()),
                "{}: step {stamp}: RT swa {} v {} vs offline swa {} v {}",
                coupling.name(),
                f64::from_bits(swa),
                f64::from_bits(v),
                s.epas.swa,
                s.epas.rack_velocity
            );
        }
        assert!(e.fault_bits & fault::CHASSIS_STALE as u64 == 0);
        assert!(e.energy_residual_j.is_finite());
        eprintln!(
            "{}: {} steps bit-exact; energy residual {:.3e} J (offline {:.3e} J)",
            coupling.name(),
            rec.len(),
            e.energy_residual_j,
            offline.energy_residual
        );
        if let Some((_, d)) = stall {
            // The stall happened: the EPAS skipped its periods and caught its model up, the
            // chassis computed the steps it missed from the EPAS's boundary history.
            let periods = d.as_millis() as u64 * 1000 / config.runtime.period_us;
            assert!(eo.skipped + 2 >= periods, "{missed}");
            assert!(c.catch_up_steps >= 1, "the chassis never caught up: {c:?}");
        }
        return;
    }
    panic!(
        "{}: no RT run without missed deadlines in 3 attempts; last: {last}",
        coupling.name()
    );
}

#[test]
fn plant_rt_bit_exact_zoh() {
    check_bit_exact(Coupling::ZeroOrderHold);
}

#[test]
fn plant_rt_bit_exact_through_a_25_ms_stall() {
    // The EPAS thread stalls for 25 ms (2.5 chassis steps) after step 1003: it catches its
    // model up, the chassis finds the boundaries it missed in the EPAS's history, and the EPAS
    // waits for the chassis' late steps instead of holding a force: still the offline run.
    check_bit_exact_with(
        Coupling::ZeroOrderHold,
        Some((1003, Duration::from_millis(25))),
    );
}

#[test]
fn plant_rt_bit_exact_energy_corrected() {
    check_bit_exact(Coupling::EnergyCorrected);
}

#[test]
fn plant_rt_bit_exact_linear() {
    check_bit_exact(Coupling::Linear);
}

#[test]
fn plant_rt_bit_exact_quadratic() {
    check_bit_exact(Coupling::Quadratic);
}

#[test]
fn plant_rt_bit_exact_extrapolated_interpolation() {
    check_bit_exact(Coupling::ExtrapolatedInterpolation);
}

fn wait_until(what: &str, timeout: Duration, mut f: impl FnMut() -> bool) {
    let end = std::time::Instant::now() + timeout;
    while !f() {
        assert!(std::time::Instant::now() < end, "timed out waiting: {what}");
        std::thread::sleep(Duration::from_millis(5));
    }
}

/// Both loops on one new grid, on their own bus.
struct Pair {
    setup: PlantSetup,
    grid: u64,
    epas: LoopHandle,
    ec: Arc<EpasCounters>,
    ch: LoopHandle,
    cc: Arc<ChassisCounters>,
}

fn start_pair(config: &PlantConfig, bus: &str) -> Pair {
    let scenario = Scenario::resolve("sine").unwrap();
    let mut setup = PlantSetup::new(config.clone(), scenario);
    setup.bus_prefix = prefix(bus);
    let grid = monotonic_now_ns() + 150_000_000;
    let mut espec = config.runtime.epas_loop_spec();
    espec.start_at_ns = Some(grid);
    let (epas, _erx, ec) = spawn_epas(&setup, espec, None).unwrap();
    let (ch, _crx, cc) = spawn_chassis(
        &setup,
        config.runtime.chassis_loop_spec(),
        ChassisStart::at_grid(grid),
    )
    .unwrap();
    Pair {
        setup,
        grid,
        epas,
        ec,
        ch,
        cc,
    }
}

#[test]
fn plant_rt_chassis_follows_an_epas_restarted_on_a_new_grid() {
    let _g = lock();
    let config = PlantConfig::embedded_default();
    let Pair {
        setup,
        grid,
        epas,
        ec,
        ch,
        cc,
    } = start_pair(&config, "follow");
    wait_until("30 fresh chassis steps", Duration::from_secs(5), || {
        ec.fresh_chassis.load(Ordering::Relaxed) >= 30
    });
    assert_eq!(
        cc.rejoins.load(Ordering::Relaxed),
        0,
        "no rejoin on its own grid"
    );

    // The EPAS stops; a new one starts on a grid of another phase (3.7 ms off the old one's
    // 10 ms chassis grid), as a restarted EPAS process does.
    epas.request_stop();
    let e1 = epas.join().unwrap();
    let grid2 = monotonic_now_ns() + 100_000_000 + 3_700_000;
    assert_ne!((grid2 - grid) % config.runtime.chassis_period_ns(), 0);
    let mut espec2 = config.runtime.epas_loop_spec();
    espec2.start_at_ns = Some(grid2);
    let (epas2, _erx2, ec2) = spawn_epas(&setup, espec2, None).unwrap();
    wait_until(
        "the chassis follows the new grid",
        Duration::from_secs(3),
        || cc.rejoins.load(Ordering::Relaxed) == 1,
    );
    wait_until(
        "fresh chassis steps on the new EPAS",
        Duration::from_secs(3),
        || ec2.fresh_chassis.load(Ordering::Relaxed) >= 50,
    );
    let stale = || ec2.fault_bits.load(Ordering::Relaxed) & fault::CHASSIS_STALE as u64 != 0;
    assert!(!stale(), "the new EPAS has its chassis");
    // The chassis' steps are those of the new grid (which starts at step 0): its newest stamp
    // is the new grid's current step, far below the old grid's.
    let stamp = cc.model_step.load(Ordering::Relaxed);
    let elapsed_steps = (monotonic_now_ns() - grid2) / config.runtime.chassis_period_ns();
    assert!(
        stamp >= 50 && stamp <= elapsed_steps + 1,
        "stamp {stamp} vs {elapsed_steps} steps of the new grid"
    );
    assert_eq!(cc.rejoins.load(Ordering::Relaxed), 1);
    ch.request_stop();
    epas2.request_stop();
    let c = ch.join().unwrap();
    let e2 = epas2.join().unwrap();
    // Following the new grid allocated nothing in the loop.
    assert_eq!(c.rt_allocations, 0);
    assert_eq!(e1.rt_allocations + e2.rt_allocations, 0);
}

#[test]
fn plant_rt_chassis_stop_holds_force_raises_and_clears_staleness() {
    let _g = lock();
    let mut config = PlantConfig::embedded_default();
    // The held force alone (the stand-in's spring would move it with the rack): the force is
    // then bit-identical while stale. The stand-in is tested offline (tests/cosim_faults.rs)
    // and in the soak's chassis restart (tools/tests/soak_short.rs).
    config.runtime.stale_chassis_stand_in = false;
    let n_stale = config.runtime.chassis_stale_steps;
    let dt2 = config.runtime.chassis_period_ns();
    let Pair {
        setup,
        grid,
        epas,
        ec,
        ch,
        cc,
    } = start_pair(&config, "stale");
    let fresh = || ec.fresh_chassis.load(Ordering::Relaxed);
    let step = || ec.model_step.load(Ordering::Relaxed);
    let faulted = || ec.fault_bits.load(Ordering::Relaxed) & fault::CHASSIS_STALE as u64 != 0;
    wait_until("60 fresh chassis steps", Duration::from_secs(5), || {
        fresh() >= 60
    });
    assert!(!faulted(), "no fault while the chassis runs");
    assert!(cc.macro_steps.load(Ordering::Relaxed) >= 60);

    // Stop the chassis loop mid-run.
    ch.request_stop();
    let ch_summary = ch.join().unwrap();
    let fresh_at_stop = fresh();
    let step_at_stop = step();
    wait_until("staleness fault", Duration::from_secs(2), faulted);
    let stale_when_raised = ec.stale_consecutive.load(Ordering::Relaxed);
    assert!(
        stale_when_raised >= n_stale,
        "raised after {stale_when_raised} < {n_stale} stale steps"
    );
    let force = f64::from_bits(ec.tie_rod_force.load(Ordering::Relaxed));
    std::thread::sleep(Duration::from_millis(300));
    // The EPAS keeps its period and holds the force.
    let advanced = step() - step_at_stop;
    assert!(
        advanced >= 300,
        "EPAS advanced only {advanced} steps in >= 300 ms"
    );
    assert_eq!(
        f64::from_bits(ec.tie_rod_force.load(Ordering::Relaxed)).to_bits(),
        force.to_bits(),
        "tie-rod force held"
    );
    assert!(fresh() <= fresh_at_stop + 1);
    assert!(faulted());
    assert!(ec.stale_consecutive.load(Ordering::Relaxed) >= 30);

    // A chassis joins the running grid at the current step: the fault clears.
    let start = ChassisStart::join_grid(grid, dt2, Duration::from_millis(50));
    assert!(start.first_step > ch_summary.last_step);
    let (ch2, _crx2, cc2) =
        spawn_chassis(&setup, config.runtime.chassis_loop_spec(), start).unwrap();
    wait_until("staleness fault cleared", Duration::from_secs(2), || {
        !faulted()
    });
    let f2 = fresh();
    wait_until("fresh steps again", Duration::from_secs(2), || {
        fresh() >= f2 + 20
    });
    assert!(!faulted());
    let raised = ec.stale_fault_raised.load(Ordering::Relaxed);
    assert_eq!(
        ec.stale_fault_cleared.load(Ordering::Relaxed),
        raised,
        "every raise cleared"
    );
    // Once for the stop. A platform stall past the staleness limit after the rejoin raises it
    // again (seen on this VM under load): allowed only when a loop saw that stall.
    let stalled = cc2.overruns.load(Ordering::Relaxed) + ec.overruns.load(Ordering::Relaxed) > 0;
    assert!(
        raised == 1 || (raised > 1 && stalled),
        "staleness raised {raised} times without a platform stall"
    );
    assert!(
        cc2.first_step.load(Ordering::Relaxed) == start.first_step
            && cc2.macro_steps.load(Ordering::Relaxed) >= 20
    );
    assert_ne!(
        f64::from_bits(ec.tie_rod_force.load(Ordering::Relaxed)).to_bits(),
        force.to_bits(),
        "force follows the new chassis"
    );
    ch2.request_stop();
    epas.request_stop();
    let c2 = ch2.join().unwrap();
    let e = epas.join().unwrap();
    assert_eq!(e.rt_allocations, 0);
    assert_eq!(c2.rt_allocations, 0);
    assert_eq!(ch_summary.rt_allocations, 0);
    assert_eq!(alloc::rt_allocations(), 0);
    eprintln!(
        "stale steps {} (raised after {stale_when_raised}), EPAS {:?}",
        ec.stale_chassis_total.load(Ordering::Relaxed),
        e.counters
    );
}
