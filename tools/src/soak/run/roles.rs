//! The soak's roles, started in order: the CPU-load worker, the CAN link (it sends
//! PLANT_STATUS INIT until the EPAS runs), cyclictest beside the EPAS loop, the EPAS loop and
//! its reporter, the chassis loop, and the simulator on the other end of the link.

use super::chassis::Incarnations;
use super::load::LoadWorker;
use super::options::SoakOptions;
use super::setup::Plan;
use super::words::fmt_t;
use crate::can_link::{self, CanLink, CanOptions, DriveConfig, DriveEmulator, DriveSummary};
use crate::can_link::{FaultHandle, TorqueSource, VehicleModel};
use crate::soak::monitor::Tap;
use anyhow::{Context, Result};
use io_can::{RxFilter, SocketCanTransport, Transport};
use rt_core::runtime::baseline::{aligned_grid_start, ConcurrentCyclictest, CyclictestSpec};
use rt_core::runtime::plant::{spawn_epas, EpasCounters};
use rt_core::runtime::spawn_reporter;
use rt_core::runtime::timer::monotonic_now_ns;
use rt_core::runtime::verdict::CAN_LINK;
use rt_core::runtime::{alloc, spawn_rt, LoopHandle, Reporter, ReporterConfig, RtThread};
use std::sync::atomic::AtomicBool;
use std::sync::{Arc, Mutex};
use std::time::Duration;

/// The plant's side of the CAN link.
pub(super) struct LinkRole {
    pub(super) stop: Arc<AtomicBool>,
    pub(super) link: CanLink,
}

/// The EPAS loop, its reporter and its plant counters.
pub(super) struct EpasRole {
    pub(super) handle: LoopHandle,
    pub(super) stop: Arc<AtomicBool>,
    pub(super) reporter: Reporter,
    pub(super) counters: Arc<EpasCounters>,
}

/// The simulator: its thread, its fault injector, and its end of the link kept open after it
/// stops (so the link sees no closed transport).
pub(super) struct SimulatorRole {
    pub(super) faults: FaultHandle,
    pub(super) stop: Arc<AtomicBool>,
    pub(super) thread: RtThread<Result<DriveSummary>>,
    pub(super) keep: Arc<Mutex<Vec<Box<dyn Transport + Send>>>>,
}

/// Everything that runs during the soak.
pub(super) struct Roles {
    pub(super) load: LoadWorker,
    /// The RT allocation count before the roles started.
    pub(super) alloc_before: u64,
    pub(super) link: LinkRole,
    /// The loops' step grid start (on whole chassis periods), ns.
    pub(super) grid: u64,
    /// cyclictest beside the EPAS loop (`None`: not requested).
    pub(super) floor: Option<Result<ConcurrentCyclictest, String>>,
    pub(super) epas: EpasRole,
    pub(super) chassis: Incarnations,
    pub(super) sim: SimulatorRole,
    /// The soak's time zero (the simulator started), monotonic ns.
    pub(super) t0: u64,
}

/// Starts every role (see the module documentation).
pub(super) fn start_roles(plan: &mut Plan) -> Result<Roles> {
    let rt = &plan.config.runtime;
    let load = LoadWorker::spawn(rt.epas_core)?;
    let alloc_before = alloc::rt_allocations();
    let (link, sim_port) = start_link(plan)?;
    plan.note_thread(CAN_LINK, link.link.rt_status());
    // On whole chassis periods, as `run` does: the floor below knows the grid's phase.
    let grid = aligned_grid_start(monotonic_now_ns() + 200_000_000, rt.chassis_period_ns());
    let floor = plan.opts.baseline.then(|| start_floor(plan, grid));
    let epas = start_epas(plan, grid)?;
    plan.note_thread("epas", epas.handle.status());
    let chassis = Incarnations::start(plan, grid)?;
    let sim = start_simulator(plan, sim_port)?;
    let t0 = monotonic_now_ns();
    let o = plan.opts;
    println!(
        "soak: {} on {} with {} faults ({}), output {}",
        fmt_t(o.duration),
        o.can,
        o.schedule.events.len(),
        o.schedule,
        o.out.display()
    );
    Ok(Roles {
        load,
        alloc_before,
        link,
        grid,
        floor,
        epas,
        chassis,
        sim,
        t0,
    })
}

/// The CAN link on the loopback or the interface, and the simulator's port on its other end.
fn start_link(plan: &mut Plan) -> Result<(LinkRole, Box<dyn Transport + Send>)> {
    let stop = Arc::new(AtomicBool::new(false));
    let can_opts = CanOptions {
        iface: Some(plan.opts.can.clone()),
        ..CanOptions::default()
    };
    plan.setup.tick_sync = Some(can_link::tick_sync_for(plan.config)?);
    let sync = plan.setup.tick_sync.clone();
    let prefix = &plan.setup.bus_prefix;
    let (link, port): (_, Box<dyn Transport + Send>) = if plan.loopback {
        let (l, end) =
            io_can::link::start_loopback(plan.config, prefix, &can_opts, sync, stop.clone())?;
        (l, Box::new(end))
    } else {
        let l = io_can::link::start(plan.config, prefix, &can_opts, sync, stop.clone())?;
        let port = SocketCanTransport::open(&plan.opts.can, RxFilter::All)
            .with_context(|| format!("opening {} for the simulator side", plan.opts.can))?;
        (l, Box::new(port))
    };
    Ok((LinkRole { stop, link }, port))
}

/// The floor, through the whole soak beside the EPAS loop; its -D only bounds a soak that
/// dies without stopping it.
fn start_floor(plan: &Plan, grid: u64) -> Result<ConcurrentCyclictest, String> {
    let rt = &plan.config.runtime;
    let spec = CyclictestSpec::beside_loop(
        rt.period_us,
        rt.epas_priority,
        rt.epas_core,
        grid,
        plan.opts.duration.as_secs() + 120,
    );
    let floor = ConcurrentCyclictest::start(&spec).map_err(|e| e.to_string())?;
    // Only once it runs: a cyclictest that could not start is named by the baseline
    // invariant instead.
    println!(
        "soak: cyclictest beside the EPAS loop through the soak (core {}, interval {} us, \
         priority {}, wake-ups {} us after each EPAS period's start)",
        spec.core,
        spec.interval_us,
        spec.priority,
        spec.phase_us.unwrap_or(0) % spec.interval_us.max(1)
    );
    Ok(floor)
}

/// The EPAS loop on the grid, and its reporter writing into the output directory.
fn start_epas(plan: &Plan, grid: u64) -> Result<EpasRole> {
    let mut espec = plan.config.runtime.epas_loop_spec();
    espec.start_at_ns = Some(grid);
    espec.extra_compute_ns = plan.opts.test_slow_epas.as_nanos() as u64;
    if espec.extra_compute_ns > 0 {
        println!(
            "soak: TEST KNOB: the EPAS loop is made slower by {} us per tick on purpose",
            plan.opts.test_slow_epas.as_micros()
        );
    }
    let stop = espec.stop.clone();
    let (handle, erx, counters) = spawn_epas(&plan.setup, espec, None)?;
    let reporter = spawn_reporter(
        ReporterConfig {
            out_dir: Some(plan.opts.out.clone()),
            comment: plan.comment.clone(),
            ..ReporterConfig::default()
        },
        vec![("epas".into(), erx)],
    )?;
    Ok(EpasRole {
        handle,
        stop,
        reporter,
        counters,
    })
}

/// The simulator: a pure sine of the soak's period, repeated; with runtime.chassis = "can"
/// its vehicle model is the chassis. It runs as an ideal one (SCHED_FIFO on the chassis core,
/// below the chassis loop: `can_link::simulator_spec`), so its 1 kHz torque stream does not
/// depend on the load of this machine.
fn start_simulator(plan: &Plan, port: Box<dyn Transport + Send>) -> Result<SimulatorRole> {
    let o = plan.opts;
    let mut dcfg = DriveConfig::new(sine_source(o));
    dcfg.ecu = o.ecu;
    dcfg.repeat = true;
    dcfg.duration = None;
    dcfg.status_every = Duration::from_secs(3600);
    if plan.over_can {
        dcfg.vehicle = Some(VehicleModel::new(plan.config, plan.setup.coupling, 1e-3));
    }
    let keep: Arc<Mutex<Vec<Box<dyn Transport + Send>>>> = Arc::default();
    let tap = Tap::new(port, plan.mon.clone()).keep_alive_in(keep.clone());
    let mut emu = DriveEmulator::new(&plan.db, tap, dcfg, &o.can)?;
    let faults = emu.faults();
    let stop = Arc::new(AtomicBool::new(false));
    let stop2 = stop.clone();
    let spec = can_link::simulator_spec(plan.config);
    let thread = spawn_rt(spec, move |_status| emu.run(&stop2, &mut |_, _| {}))?;
    Ok(SimulatorRole {
        faults,
        stop,
        thread,
        keep,
    })
}

/// The soak's source: a pure sine of the soak's period, amplitude and speed; with a car
/// profile, the constant lane-keeping request its ECU sends.
fn sine_source(o: &SoakOptions) -> TorqueSource {
    let (p, a, v) = (o.timing.period.as_secs_f64(), o.amplitude_nm, o.speed_kmh);
    TorqueSource::Sine {
        name: format!("soak sine {a} Nm, {p} s, {v} km/h"),
        period_s: p,
        amplitude_nm: a,
        speed_kmh: v,
        lane_keep_nm: o.ecu.map(|_| o.lane_keep_nm),
    }
}
