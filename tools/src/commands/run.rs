//! `steerplant run`: the real-time plant. Both loops (EPAS 1 kHz, chassis 100 Hz) and the
//! reporter in one process by default, or one role per process on a shared bus prefix
//! (`--role epas|chassis`). Prints the latency summary, writes the .hlog/percentile files and,
//! with `--json`, the machine-readable summary; `--baseline` runs cyclictest beside each loop
//! through the run (see [`rt_core::runtime::baseline`]). Exit status: 0 when the budget held,
//! 1 when the run ended but a budget verdict failed (the failed lines are printed), 2 on an
//! error.

use crate::can_link::{self, CanOptions};
use crate::commands::baseline::print_cyclictest;
use crate::duration;
use anyhow::{anyhow, Context, Result};
use io_can::link::LinkLive;
use rt_core::config::PlantConfig;
use rt_core::cosim::Coupling;
use rt_core::runtime::baseline::{ConcurrentCyclictest, CyclictestResult, CyclictestSpec};
use rt_core::runtime::plant::{
    ensure_no_live_plant, fault, run_plant, DriverMode, PlantLoopResult, PlantRunOptions,
    PlantRunReport, PlantSetup, Role,
};
use rt_core::runtime::platform::iso8601;
use rt_core::runtime::reporter::{LiveView, LiveViews};
use rt_core::runtime::thread::keep_off_core;
use rt_core::runtime::thread::spawn_non_rt;
use rt_core::runtime::verdict::{
    judge, CanMeasured, Floor, Limits, LoopMeasured, RunFacts, Verdict, VerdictFile, VerdictInput,
    PLATFORM_JSON, VERDICT_JSON,
};
use rt_core::runtime::{shutdown, signal, Percentiles, PlatformFacts, RtStatus};
use rt_core::scenario::Scenario;
use serde_json::{json, Value};
use std::io::IsTerminal;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Duration;
use steerplant::chassis_slot;

/// Exit status of a run that ended but whose verdict failed (2 is an error: it did not run).
pub const EXIT_VERDICT_FAILED: i32 = 1;

#[derive(clap::Args, Debug)]
#[command(after_long_help = RUN_HELP)]
pub struct RunArgs {
    /// Run time: `10`, `10s`, `1m30s`, `500ms` (the scenario repeats when it is shorter), or
    /// `forever`: until SIGINT/SIGTERM, then the full summary and exit status 0.
    #[arg(long, default_value = "10s", value_parser = duration::positive_or_forever, allow_hyphen_values = true)]
    pub duration: Duration,
    /// Write the machine-readable summary here.
    #[arg(long)]
    pub json: Option<PathBuf>,
    #[arg(long, help = steerplant::chassis_slot::HELP)]
    pub chassis: Option<String>,
    /// Directory of the .hlog interval logs and percentile tables.
    /// A relative path, the default too, is taken from the current directory, not the
    /// repository's: `out/run` means ./out/run of wherever steerplant runs.
    #[arg(long, default_value = "out/run")]
    pub out: PathBuf,
    /// Built-in driver: embedded scenario name (sine, chirp, step) or a scenario TOML file.
    #[arg(long, default_value = "sine")]
    pub scenario: String,
    /// Which loops this process runs: all, epas, chassis.
    #[arg(long, default_value = "all")]
    pub role: String,
    /// Bus service-name prefix (default: runtime.bus_prefix).
    #[arg(long)]
    pub bus_prefix: Option<String>,
    /// Driver source: scenario (built-in) or bus (DriverCommand from a CAN bridge). Default:
    /// bus when a CAN link is attached (--can/--replay), else scenario.
    #[arg(long)]
    pub driver: Option<String>,
    /// Coupling predictor (default: runtime.coupling): zoh, linear, quadratic,
    /// extrapolated-interpolation, energy-corrected.
    #[arg(long)]
    pub coupling: Option<String>,
    /// Run cyclictest beside each loop through the run (its core and interval, one priority
    /// below, half a period off its grid) and judge the wake-up latency against it. `0` skips
    /// it; any other D is accepted and ignored (the floor covers the whole run), as on `soak`.
    #[arg(long, value_name = "D", value_parser = duration::non_negative, allow_negative_numbers = true)]
    pub baseline: Option<Option<Duration>>,
    /// Exit with status 1 when the verdict fails (for scripts and soak loops).
    #[arg(long)]
    pub strict: bool,
    /// No status line while the run goes on (there is none either when stdout is not a
    /// terminal).
    #[arg(long)]
    pub quiet: bool,
    /// Attach the CAN link: a SocketCAN interface or `loopback`.
    #[arg(long, value_name = "IFACE")]
    pub can: Option<String>,
    /// Record every CAN frame in and out to this candump log.
    #[arg(long)]
    pub record: Option<PathBuf>,
    /// Drive the plant from this candump log.
    #[arg(long)]
    pub replay: Option<PathBuf>,
    /// Chassis role: how long to wait for a running EPAS (`10s`, `1m`).
    #[arg(long, default_value = "10s", value_parser = duration::non_negative, allow_hyphen_values = true)]
    pub align_timeout: Duration,
    #[command(flatten)]
    pub zenoh: steerplant::zenoh_link::ZenohArgs,
}

const RUN_HELP: &str = "\
The verdict (printed last, in --json `verdict`, in DIR/verdict.json; `steerplant report DIR`
judges the same way) FAILS when any of these broke, each named in one line:
  - a real-time loop did not run under SCHED_FIFO at its runtime.*_priority, pinned to its
    runtime.*_core (no CAP_SYS_NICE, RLIMIT_RTPRIO too low, no such core);
  - memory was not locked (mlockall refused: RLIMIT_MEMLOCK / CAP_IPC_LOCK; or
    runtime.lock_memory = false);
  - a loop missed more deadlines than runtime.epas_allowed_deadline_misses /
    runtime.chassis_allowed_deadline_misses (default 0): a tick that ended after its period
    ended, or a period skipped;
  - compute p99.9 over its budget, or more ticks computing past their period than
    runtime.allowed_compute_overruns;
  - with --baseline, a wake-up p50/p99 over runtime.wakeup_vs_baseline_factor x cyclictest's;
  - an allocation in a real-time thread after warm-up;
  - with CAN, tick-to-wire p99 over can.tick_to_wire_budget_us.
Exit status: 0 when the run ended, whatever its verdict, unless --strict: then 1 when the
verdict failed (also after SIGINT/SIGTERM). 2: an error, the plant did not run.
`budget misses N` counts the ticks whose compute exceeded the budget; the verdict judges the
compute p99.9, which N ticks of the run may exceed as long as they are under 0.1 % of them.
On a terminal a status line every few seconds shows the run's progress (--quiet: none).";

fn loop_json(r: Option<&PlantLoopResult>) -> Value {
    match r {
        None => json!({
            "present": false, "ticks": 0, "overruns": 0,
            "wakeup_ns": json!(&Percentiles::default()),
            "compute_ns": json!(&Percentiles::default()),
        }),
        Some(r) => {
            let c = &r.summary.counters;
            json!({
                "present": true,
                "ticks": c.ticks,
                "overruns": c.overruns,
                "wakeup_ns": json!(&r.report.wakeup_percentiles()),
                "compute_ns": json!(&r.report.compute_percentiles()),
                "period_ns": json!(&r.report.period_percentiles()),
                "skipped": c.skipped,
                "compute_overruns": c.compute_overruns,
                "budget_misses": c.budget_misses,
                "late_ticks": c.late_ticks,
                "worst_lateness_ns": c.worst_lateness_ns,
                "missed_deadlines": c.missed_deadlines(),
                "rt_allocations": r.summary.rt_allocations,
                "last_step": r.summary.last_step,
                "rt_status": r.summary.status,
            })
        }
    }
}

/// The CAN link thread's entry of `platform.json`, when a link runs.
fn can_thread(status: Option<&RtStatus>) -> Vec<(String, RtStatus)> {
    status
        .map(|t| (rt_core::runtime::verdict::CAN_LINK.to_string(), t.clone()))
        .into_iter()
        .collect()
}

/// What the run measured, as the verdict judges it ([`rt_core::runtime::verdict`]).
fn verdict_input(
    config: &PlantConfig,
    r: &PlantRunReport,
    floors: [Option<&CyclictestResult>; 2],
    can: Option<CanMeasured>,
) -> VerdictInput {
    let floor = |b: Option<&CyclictestResult>| {
        b.map(|b| Floor {
            p50_ns: b.p50_ns,
            p99_ns: b.p99_ns,
        })
    };
    let loops = [
        (r.epas.as_ref(), floors[0]),
        (r.chassis.as_ref(), floors[1]),
    ]
    .into_iter()
    .filter_map(|(l, b)| l.map(|l| LoopMeasured::of(&l.summary, &l.report, floor(b))))
    .collect();
    VerdictInput {
        limits: Limits::of(&config.runtime, &config.can),
        loops,
        rt_allocations: r.allocator_installed.then_some(r.rt_allocations),
        can,
        model_fault: r
            .epas_plant
            .and_then(|e| e.model_fault)
            .map(|f| f.to_string()),
        chassis_model_fault: r
            .chassis_plant
            .and_then(|c| c.model_fault)
            .map(|f| f.to_string()),
        chassis_supervision: r.chassis_plant.and_then(|c| c.supervision),
    }
}

/// `budget misses N` in words: ticks over the budget, against the p99.9 the verdict judges.
fn budget_misses_line(name: &str, ticks: u64, misses: u64, budget_us: u64) -> String {
    let allowed = ticks / 1000;
    format!(
        "{name}: budget misses {misses} = ticks whose compute exceeded the {budget_us} us budget \
         ({:.3} % of {ticks}); the verdict judges the compute p99.9, so up to {allowed} such \
         ticks (0.1 %) still hold it",
        if ticks == 0 {
            0.0
        } else {
            100.0 * misses as f64 / ticks as f64
        }
    )
}

fn print_summary(
    setup: &PlantSetup,
    role: Role,
    platform: &PlatformFacts,
    sched_fifo: bool,
    r: &PlantRunReport,
    bases: [Option<&CyclictestResult>; 2],
    v: &Verdict,
) {
    let [base, chassis_base] = bases;
    let us = |v: u64| v as f64 / 1000.0;
    println!(
        "steerplant run: {}, scenario `{}` ({} s, repeated), driver {}, coupling {}, {:.1} s on \
         bus `{}`{}",
        role_words(role),
        setup.scenario.name,
        setup.scenario.duration_s,
        driver_words(setup),
        setup.coupling.name(),
        r.elapsed_s,
        setup.bus_prefix,
        if r.interrupted {
            " (stopped by signal)"
        } else {
            ""
        }
    );
    println!("{}", platform_line(platform, sched_fifo, r));
    println!(
        "{:<8} {:<8} {:>9} {:>9} {:>9} {:>9}",
        "loop", "metric", "p50_us", "p99_us", "p99.9_us", "max_us"
    );
    let row = |name: &str, metric: &str, p: &Percentiles| {
        println!(
            "{:<8} {:<8} {:>9.1} {:>9.1} {:>9.1} {:>9.1}",
            name,
            metric,
            us(p.p50),
            us(p.p99),
            us(p.p999),
            us(p.max)
        );
    };
    for (name, l) in [("epas", r.epas.as_ref()), ("chassis", r.chassis.as_ref())] {
        if let Some(l) = l {
            row(name, "wakeup", &l.report.wakeup_percentiles());
            row(name, "compute", &l.report.compute_percentiles());
        }
    }
    // cyclictest beside each loop (same core and interval, one priority below, half a period
    // off the grid), measured through the run.
    for (name, b) in [("epas", base), ("chassis", chassis_base)] {
        let Some(b) = b else { continue };
        let p = Percentiles {
            count: b.count,
            p50: b.p50_ns,
            p99: b.p99_ns,
            p999: b.p999_ns,
            max: b.max_ns,
            ..Percentiles::default()
        };
        row(name, "cyclictest", &p);
    }
    let rt = &setup.config.runtime;
    for (name, l, budget_us) in [
        ("epas", r.epas.as_ref(), rt.epas_compute_budget_us),
        ("chassis", r.chassis.as_ref(), rt.chassis_compute_budget_us),
    ] {
        if let Some(l) = l {
            let c = &l.summary.counters;
            println!(
                "{name}: ticks {}, overruns {} (periods skipped {}), compute overruns {}, budget \
                 misses {}, rt allocations {}",
                c.ticks,
                c.overruns,
                c.skipped,
                c.compute_overruns,
                c.budget_misses,
                l.summary.rt_allocations
            );
            println!(
                "  {}",
                budget_misses_line(name, c.ticks, c.budget_misses, budget_us)
            );
        }
    }
    if let Some(e) = &r.epas_plant {
        println!(
            "coupling: stale chassis steps {} (longest run {}, staleness fault raised {} / cleared {}, active {}), \
             energy residual {:.3e} J (sum of |.| {:.3e} J), model catch-up steps {}",
            e.stale_chassis_steps,
            e.stale_consecutive_max,
            e.stale_fault_raised,
            e.stale_fault_cleared,
            e.fault_bits & fault::CHASSIS_STALE as u64 != 0,
            e.energy_residual_j,
            e.energy_residual_abs_j,
            e.catch_up_steps
        );
    }
    if let Some(c) = &r.chassis_plant {
        println!(
            "chassis plant: first step {}, macro steps {}, input waits {} ({:.1} us waiting for \
             late EPAS boundaries, not counted as compute), lost steps {}, followed {} EPAS \
             restart(s) onto a new grid",
            c.first_step,
            c.macro_steps,
            c.input_waits,
            c.wait_ns as f64 / 1e3,
            c.lost_steps,
            c.rejoins
        );
        println!(
            "chassis slot: {}; stale model steps {} (failed {}, non-finite {}, over the period {})",
            chassis_slot::provider_words(&setup.config),
            c.stale_model_steps(),
            c.failed_steps,
            c.non_finite_steps,
            c.overran_steps
        );
    }
    println!(
        "allocations in RT threads after warm-up: {}{}",
        r.rt_allocations,
        if r.allocator_installed {
            ""
        } else {
            " (counting allocator NOT installed)"
        }
    );
    print_verdict(v);
}

/// The verdict in lines: per loop the headline, every rule, the limits raised, then PASS or
/// FAIL and every reason it failed, one line each.
fn verdict_lines(v: &Verdict) -> Vec<String> {
    let mut out = v.headline.clone();
    for r in &v.rules {
        let word = match r.pass {
            Some(true) => "PASS",
            Some(false) => "FAIL",
            None => "-",
        };
        out.push(format!("  {word:<4} {}: {}", r.name, r.figure));
    }
    for l in &v.raised_limits {
        out.push(format!("limit raised: {l}"));
    }
    if v.held {
        out.push("verdict: PASS (every rule above held)".into());
    } else {
        out.push("verdict: FAIL because:".into());
        out.extend(v.reasons.iter().map(|f| format!("  - {f}")));
    }
    out
}

fn print_verdict(v: &Verdict) {
    for l in verdict_lines(v) {
        println!("{l}");
    }
}

/// Appends the platform line and the verdict to the reporter's summary.txt, so that the file
/// says what the run printed.
fn append_to_summary(dir: &std::path::Path, platform: &str, v: &Verdict) -> Result<()> {
    use std::io::Write;
    let path = dir.join("summary.txt");
    let mut f = std::fs::OpenOptions::new()
        .append(true)
        .create(true)
        .open(&path)
        .with_context(|| format!("writing {}", path.display()))?;
    writeln!(f, "{platform}")?;
    for l in verdict_lines(v) {
        writeln!(f, "{l}")?;
    }
    Ok(())
}

/// `platform: kernel ..., PREEMPT_RT no, 2 CPUs, SCHED_FIFO yes, memory locked yes`.
fn platform_line(platform: &PlatformFacts, sched_fifo: bool, r: &PlantRunReport) -> String {
    let locked = [r.epas.as_ref(), r.chassis.as_ref()]
        .into_iter()
        .flatten()
        .all(|l| l.summary.status.memory_locked);
    let yes = |b: bool| if b { "yes" } else { "NO" };
    format!(
        "platform: kernel {}, PREEMPT_RT {}, {} CPUs, SCHED_FIFO {}, memory locked {}",
        platform.kernel,
        if platform.preempt_rt { "yes" } else { "no" },
        platform.cpus,
        yes(sched_fifo),
        yes(locked)
    )
}

/// The live parameter changes of the run (`time_s` from the grid start), as in
/// `tuning_changes.csv`.
fn tuning_json(report: &PlantRunReport) -> Value {
    report
        .tuning_changes
        .iter()
        .map(|c| {
            json!({
                "time_s": c.time_ns.saturating_sub(report.grid_start_ns) as f64 * 1e-9,
                "step": c.step,
                "request_seq": c.request_seq,
                "key": c.key(),
                "old": c.old,
                "new": c.new,
                "ramp_steps": c.ramp_steps,
            })
        })
        .collect()
}

fn role_words(role: Role) -> &'static str {
    match role {
        Role::All => "both loops (EPAS and chassis) in this process",
        Role::Epas => "the EPAS loop only (chassis in another process)",
        Role::Chassis => "the chassis loop only (EPAS in another process)",
    }
}

fn driver_words(setup: &PlantSetup) -> &'static str {
    match (setup.driver, setup.driver_hold.is_some()) {
        (DriverMode::Scenario, _) => "the built-in scenario",
        (DriverMode::Bus, true) => "DriverCommand from the bus (zenoh peers, through the gateway)",
        (DriverMode::Bus, false) => "DriverCommand from the bus (CAN link)",
    }
}

/// Resolves the run's setup from the config and the flags.
pub fn setup_from_args(config: &PlantConfig, args: &RunArgs, can: bool) -> Result<PlantSetup> {
    let scenario = Scenario::resolve(&args.scenario)?;
    let mut config = config.clone();
    chassis_slot::apply(&mut config, args.chassis.as_deref())?;
    chassis_slot::check(&config)?;
    let mut setup = PlantSetup::new(config, scenario);
    setup.chassis_factory = io_fmi::import::chassis_factory_rt();
    if let Some(c) = &args.coupling {
        setup.coupling = Coupling::from_name(c).ok_or_else(|| {
            anyhow!(
                "unknown coupling `{c}` (known: {})",
                Coupling::ALL.map(|c| c.name()).join(", ")
            )
        })?;
    }
    if let Some(p) = &args.bus_prefix {
        setup.bus_prefix = p.clone();
    }
    setup.driver = match args.driver.as_deref() {
        None if can => DriverMode::Bus,
        None => DriverMode::Scenario,
        Some(d) => DriverMode::from_name(d)
            .ok_or_else(|| anyhow!("unknown driver `{d}` (known: scenario, bus)"))?,
    };
    Ok(setup)
}

pub fn run(config: &PlantConfig, args: &RunArgs) -> Result<()> {
    let role = Role::from_name(&args.role)
        .ok_or_else(|| anyhow!("unknown role `{}` (known: all, epas, chassis)", args.role))?;
    super::check_cores(config, role != Role::Chassis, role != Role::Epas)?;
    let can_opts = CanOptions {
        iface: args.can.clone(),
        record: args.record.clone(),
        replay: args.replay.clone(),
        ..CanOptions::default()
    };
    let want_can = args.can.is_some() || args.record.is_some() || args.replay.is_some();
    steerplant::zenoh_link::check_driver(&args.zenoh, want_can, args.driver.as_deref())?;
    let mut setup = setup_from_args(config, args, want_can || args.zenoh.drives())?;
    if args.zenoh.drives() {
        // The EPAS judges a remote command's age itself, by its arrival stamp.
        setup.driver_hold = Some(rt_core::runtime::driver_hold::REMOTE_DRIVER_HOLD);
    }
    let config = &setup.config.clone();
    signal::install_stop_handler().context("installing the SIGINT/SIGTERM handler")?;
    // Before this thread keeps off the EPAS core: the CPUs the run may use are the process's.
    let platform = PlatformFacts::detect();
    // Before the CAN link and its threads start: they inherit main's CPU mask, and a second
    // plant on a prefix in use is refused before anything real-time runs.
    if let Err(e) = keep_off_core(setup.config.runtime.epas_core) {
        eprintln!("warning: {e}");
    }
    if role != Role::Chassis {
        ensure_no_live_plant(&setup.bus_prefix).map_err(|e| anyhow!(e))?;
    }
    // Only a SocketCAN interface is checked: loopback and udp: peers are not kernel interfaces.
    let socketcan = |i: &&str| *i != "loopback" && !i.starts_with(io_can::udp::UDP_PREFIX);
    if let Some(iface) = args.can.as_deref().filter(socketcan) {
        if let Some(problem) = super::doctor::can_interface_problem(config, iface) {
            anyhow::bail!(
                "--can {iface}: {problem} (a name that exists but is not CAN, or a kernel \
                 without can-raw, cannot carry the plant's frames; `steerplant doctor --can \
                 {iface}` checks the rest)"
            );
        }
    }
    let can_stop = Arc::new(AtomicBool::new(false));
    let link = if want_can {
        // The link answers each EPAS tick as soon as it has published, and phase-locks the
        // grid, when the EPAS runs in this process.
        if role != Role::Chassis {
            setup.tick_sync = Some(can_link::tick_sync_for(config)?);
        }
        Some(can_link::start(
            config,
            &setup.bus_prefix,
            &can_opts,
            setup.tick_sync.clone(),
            can_stop.clone(),
        )?)
    } else {
        None
    };
    let gateway = steerplant::zenoh_link::start(&args.zenoh, &setup.bus_prefix, &setup.config)?;

    let mut opts = PlantRunOptions::new(setup.clone(), args.duration);
    opts.role = role;
    opts.out_dir = Some(args.out.clone());
    opts.align_timeout = args.align_timeout;
    opts.comment = format!(
        "steerplant run --role {} --scenario {} --coupling {} on kernel {} (PREEMPT_RT {})",
        args.role,
        setup.scenario.name,
        setup.coupling.name(),
        platform.kernel,
        platform.preempt_rt
    );
    // Before anything real-time: a run killed later still leaves its platform facts.
    let mut facts = RunFacts {
        start_time: iso8601(std::time::SystemTime::now()),
        command: opts.comment.clone(),
        platform: platform.clone(),
        threads: can_thread(link.as_ref().map(|l| l.link.rt_status())),
        limits: Limits::of(&config.runtime, &config.can),
    };
    facts
        .write(&args.out)
        .with_context(|| format!("writing {}", args.out.join(PLATFORM_JSON).display()))?;
    let floors = if args.baseline.is_some_and(|d| d != Some(Duration::ZERO)) {
        start_floors(config, role, args.duration.as_secs_f64())
    } else {
        [None, None]
    };
    // Once the loops run: platform.json gets their threads' set-up (a run killed later keeps
    // it), and on a terminal a status line every few seconds.
    let status_stop = Arc::new(AtomicBool::new(false));
    let status = Arc::new(std::sync::Mutex::new(None));
    {
        let (facts, out, status, stop) = (
            facts.clone(),
            args.out.clone(),
            status.clone(),
            status_stop.clone(),
        );
        let can_live = link.as_ref().map(|l| l.link.live_handle());
        let show = !args.quiet && std::io::stdout().is_terminal();
        let epas_core = config.runtime.epas_core;
        opts.on_started = Some(Box::new(move |started| {
            let mut facts = facts;
            facts.threads.extend(started.threads);
            if let Err(e) = facts.write(&out) {
                eprintln!(
                    "warning: writing {}: {e}",
                    out.join(PLATFORM_JSON).display()
                );
            }
            if show {
                let h = spawn_non_rt("status", Some(epas_core), move || {
                    status_lines(&started.live, can_live.as_deref(), &stop)
                });
                if let Ok(mut s) = status.lock() {
                    *s = h.ok();
                }
            }
        }));
    }
    let report = run_plant(opts).map_err(|e| anyhow!(e));
    status_stop.store(true, Ordering::Release);
    if let Some(h) = status.lock().ok().and_then(|mut s| s.take()) {
        let _ = h.join();
    }
    // Every phase from here on is bounded: a hung join ends the process, naming it.
    let [base, chassis_base] = shutdown::bounded(
        "stopping cyclictest beside the loops",
        shutdown::PHASE_BOUND,
        || floors.map(|f| f.and_then(finish_floor)),
    );
    can_stop.store(true, Ordering::Release);
    let can_report = shutdown::bounded("joining the CAN link", shutdown::PHASE_BOUND, || {
        link.map(|l| l.join())
    });
    let zenoh_report =
        shutdown::bounded("joining the zenoh gateway", shutdown::PHASE_BOUND, || {
            gateway.map(|g| g.join())
        });
    let report = report?;
    let can_measured = match &can_report {
        Some(Ok(r)) => Some(CanMeasured {
            thread: Some(r.link.rt_status.clone()),
            tick_to_wire: r.link.tick_to_wire_percentiles,
            e2e: r.link.e2e_percentiles,
            allocations: Some(r.link.allocations),
        }),
        _ => None,
    };
    let link_fifo = match &can_report {
        Some(Ok(r)) => r.link.rt_status.sched_fifo,
        _ => true,
    };
    let sched_fifo = link_fifo
        && [report.epas.as_ref(), report.chassis.as_ref()]
            .into_iter()
            .flatten()
            .all(|l| l.summary.status.sched_fifo);
    let link_status = match &can_report {
        Some(Ok(r)) => Some(&r.link.rt_status),
        _ => None,
    };
    facts.threads = can_thread(link_status);
    facts.threads.extend(
        [report.epas.as_ref(), report.chassis.as_ref()]
            .into_iter()
            .flatten()
            .map(|l| (l.summary.name.clone(), l.summary.status.clone())),
    );
    facts
        .write(&args.out)
        .with_context(|| format!("writing {}", args.out.join(PLATFORM_JSON).display()))?;
    let input = verdict_input(
        config,
        &report,
        [base.as_ref(), chassis_base.as_ref()],
        can_measured,
    );
    let v = judge(&input);
    print_summary(
        &setup,
        role,
        &platform,
        sched_fifo,
        &report,
        [base.as_ref(), chassis_base.as_ref()],
        &v,
    );
    for (name, b) in [("EPAS", &base), ("chassis", &chassis_base)] {
        if let Some(b) = b {
            print_cyclictest(&format!("beside the {name} loop"), b);
        }
    }
    let mut can_json = Value::Null;
    if let Some(r) = can_report {
        match r {
            Ok(r) => {
                // The loopback emulator's car ECU (with a car can.profile).
                let ecu = r.sim.as_ref().and_then(|s| s.ecu);
                let r = r.link;
                print!("{}", r.table());
                if let Some(e) = &ecu {
                    println!("{}", e.text());
                }
                r.write_files(&args.out)?;
                can_json = json!({
                    "iface": r.iface,
                    "frames_in": r.frames_in,
                    "frames_out": r.frames_out,
                    "rt_status": r.rt_status,
                    "e2e_ns": json!(&r.e2e_percentiles),
                    "tick_to_wire_ns": json!(&r.tick_to_wire_percentiles),
                    "sync": r.sync,
                    "ticks_answered": r.ticks_answered,
                    "epas_gaps": r.epas_gaps,
                    "stale_outputs": r.stale_outputs,
                    "idle_outputs": r.idle_outputs,
                    "tx_errors": r.bridge.tx_errors,
                    "rx_errors": r.rx_errors,
                    "allocations": r.allocations,
                    "ecu": ecu.map(|e| e.json()),
                });
            }
            Err(e) => eprintln!("CAN link: {}", steerplant::error_text::chain(&e)),
        }
    }
    if let Some(z) = &zenoh_report {
        println!("{}", z.summary_line());
    }
    for c in &report.tuning_changes {
        println!(
            "live change: {} {} -> {} from step {} (request {}, ramp {} steps)",
            c.key(),
            c.old,
            c.new,
            c.step,
            c.request_seq,
            c.ramp_steps
        );
    }

    if let Some(path) = &args.json {
        let j = json!({
            "platform": {
                "kernel": platform.kernel,
                "preempt_rt": platform.preempt_rt,
                "sched_fifo": sched_fifo,
                "sched_fifo_permitted": platform.sched_fifo,
                "cpus": platform.cpus,
            },
            "epas": loop_json(report.epas.as_ref()),
            "chassis": loop_json(report.chassis.as_ref()),
            "rt_allocations": report.rt_allocations,
            "allocator_installed": report.allocator_installed,
            "role": role,
            "scenario": setup.scenario.name,
            "driver": setup.driver,
            "coupling": setup.coupling.name(),
            "bus_prefix": setup.bus_prefix,
            "duration_s": args.duration.as_secs_f64(),
            "forever": args.duration == duration::FOREVER,
            "elapsed_s": report.elapsed_s,
            "interrupted": report.interrupted,
            "plant": {
                "epas": report.epas_plant,
                "chassis": report.chassis_plant,
            },
            "verdict": {
                "held": v.held,
                "word": v.word(),
                "reasons": v.reasons,
                "headline": v.headline,
                "rules": v.rules,
                "raised_limits": v.raised_limits,
            },
            "baseline": base,
            "baseline_chassis": chassis_base,
            "can": can_json,
            "zenoh": zenoh_report,
            "tuning_changes": tuning_json(&report),
        });
        let mut j = j;
        j["chassis"]["provider"] = chassis_slot::provider_json(&setup.config);
        if let Some(d) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(d).with_context(|| format!("creating {}", d.display()))?;
        }
        std::fs::write(path, serde_json::to_string_pretty(&j)?)
            .with_context(|| format!("writing {}", path.display()))?;
    }
    append_to_summary(
        &args.out,
        &platform_line(&platform, sched_fifo, &report),
        &v,
    )?;
    VerdictFile {
        input,
        verdict: v.clone(),
    }
    .write(&args.out)
    .with_context(|| format!("writing {}", args.out.join(VERDICT_JSON).display()))?;
    println!(
        "files: {} (.hlog interval logs, summary.txt, {PLATFORM_JSON}, {VERDICT_JSON}); the \
         report: steerplant report {}",
        args.out.display(),
        args.out.display()
    );
    if !v.held {
        let why = v.reasons.join("; ");
        if args.strict {
            eprintln!("steerplant run: verdict FAIL (exit status {EXIT_VERDICT_FAILED}): {why}");
            crate::commands::exit_flushed(EXIT_VERDICT_FAILED);
        }
        eprintln!(
            "steerplant run: verdict FAIL (--strict makes this exit status {EXIT_VERDICT_FAILED}): {why}"
        );
    }
    Ok(())
}

/// How often the status line comes.
const STATUS_EVERY: Duration = Duration::from_secs(3);

/// One status line: elapsed time, and per loop ticks, deadlines missed and the latest wake-up
/// so far; with CAN, frames in and out and the errors.
fn status_line(elapsed: Duration, views: &[LiveView], can: Option<&LinkLive>) -> String {
    let mut parts = Vec::new();
    for v in views {
        let c = &v.counters;
        parts.push(format!(
            "{} ticks {}, deadlines missed {}, worst wake-up {:.0} us",
            v.name,
            c.ticks,
            c.missed_deadlines(),
            v.worst_wakeup_ns as f64 / 1e3
        ));
    }
    if let Some(l) = can {
        let get = |a: &std::sync::atomic::AtomicU64| a.load(Ordering::Relaxed);
        parts.push(format!(
            "CAN in {} out {}, errors: crc {}, dropped {}, link lost {}",
            get(&l.frames_in),
            get(&l.frames_out),
            get(&l.crc_errors),
            get(&l.dropped),
            get(&l.link_lost_events)
        ));
    }
    format!("[{:>6.0} s] {}", elapsed.as_secs_f64(), parts.join("; "))
}

/// Prints a status line every [`STATUS_EVERY`] until `stop`.
fn status_lines(live: &LiveViews, can: Option<&LinkLive>, stop: &AtomicBool) {
    let start = std::time::Instant::now();
    let mut next = STATUS_EVERY;
    while !stop.load(Ordering::Acquire) {
        std::thread::sleep(Duration::from_millis(100));
        if start.elapsed() >= next {
            next += STATUS_EVERY;
            println!("{}", status_line(start.elapsed(), &live.snapshot(), can));
        }
    }
}

/// Starts cyclictest beside each loop this process runs (see [`RunArgs::baseline`]); a floor
/// that cannot start is reported and left out.
fn start_floors(
    config: &PlantConfig,
    role: Role,
    duration_s: f64,
) -> [Option<ConcurrentCyclictest>; 2] {
    let rt = &config.runtime;
    // The grid is on whole chassis periods (run_plant): phase 0. The bound is only for a
    // process that dies without stopping it.
    let bound = (duration_s.ceil() as u64).saturating_add(60);
    let specs = [
        matches!(role, Role::All | Role::Epas).then(|| {
            CyclictestSpec::beside_loop(rt.period_us, rt.epas_priority, rt.epas_core, 0, bound)
        }),
        matches!(role, Role::All | Role::Chassis).then(|| {
            CyclictestSpec::beside_loop(
                rt.chassis_period_us,
                rt.chassis_priority,
                rt.chassis_core,
                0,
                bound,
            )
        }),
    ];
    specs.map(|s| {
        let s = s?;
        match ConcurrentCyclictest::start(&s) {
            Ok(c) => {
                // Only once it runs: a line about a floor that is not measured would mislead.
                eprintln!(
                    "cyclictest beside the loop on core {}: interval {} us, priority {}, \
                     wake-ups {} us after each period's start",
                    s.core,
                    s.interval_us,
                    s.priority,
                    s.phase_us.unwrap_or(0) % s.interval_us.max(1)
                );
                Some(c)
            }
            Err(e) => {
                eprintln!("baseline: {e}");
                None
            }
        }
    })
}

fn finish_floor(c: ConcurrentCyclictest) -> Option<CyclictestResult> {
    let core = c.spec().core;
    match c.finish() {
        Ok(b) => Some(b),
        Err(e) => {
            eprintln!("baseline (cyclictest on core {core}): {e}");
            None
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn run_budget_misses_line_explains_ticks_vs_p999() {
        assert_eq!(
            budget_misses_line("epas", 10_000, 7, 20),
            "epas: budget misses 7 = ticks whose compute exceeded the 20 us budget (0.070 % of \
             10000); the verdict judges the compute p99.9, so up to 10 such ticks (0.1 %) still \
             hold it"
        );
        assert!(budget_misses_line("chassis", 0, 0, 100).contains("(0.000 % of 0)"));
    }

    #[test]
    fn run_status_line_says_elapsed_ticks_deadlines_and_can_counts() {
        let mut v = LiveView {
            name: "epas".into(),
            worst_wakeup_ns: 51_400,
            ..LiveView::default()
        };
        v.counters.ticks = 12_000;
        v.counters.late_ticks = 1;
        v.counters.skipped = 2;
        let can = LinkLive::default();
        can.frames_in.store(12_000, Ordering::Relaxed);
        can.frames_out.store(24_000, Ordering::Relaxed);
        assert_eq!(
            status_line(Duration::from_secs(12), &[v], Some(&can)),
            "[    12 s] epas ticks 12000, deadlines missed 3, worst wake-up 51 us; CAN in \
             12000 out 24000, errors: crc 0, dropped 0, link lost 0"
        );
    }

    #[test]
    fn run_summary_names_role_and_driver_in_words() {
        assert_eq!(
            role_words(Role::All),
            "both loops (EPAS and chassis) in this process"
        );
        assert!(role_words(Role::Epas).starts_with("the EPAS loop only"));
        assert!(role_words(Role::Chassis).starts_with("the chassis loop only"));
        let mut setup = PlantSetup::new(
            PlantConfig::embedded_default(),
            Scenario::resolve("sine").unwrap(),
        );
        assert_eq!(driver_words(&setup), "the built-in scenario");
        setup.driver = DriverMode::Bus;
        assert!(driver_words(&setup).ends_with("(CAN link)"));
        setup.driver_hold = Some(rt_core::runtime::driver_hold::REMOTE_DRIVER_HOLD);
        assert!(driver_words(&setup).contains("zenoh"));
    }
}
