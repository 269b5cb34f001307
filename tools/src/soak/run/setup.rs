//! The soak's set-up before anything runs: the fault schedule checked against the chassis
//! provider, the output directory, the plant's set-up on a bus prefix of its own, and the
//! monitor that sees every frame of the simulator.

use super::options::SoakOptions;
use crate::can_link::{self, LOOPBACK};
use crate::soak::invariants::LinkEnv;
use crate::soak::monitor::Monitor;
use crate::soak::schedule::{FaultKind, FaultSchedule, Timing};
use anyhow::{anyhow, bail, Context, Result};
use io_can::Database;
use rt_core::config::PlantConfig;
use rt_core::runtime::plant::{DriverMode, PlantSetup};
use rt_core::runtime::platform::iso8601;
use rt_core::runtime::verdict::{Limits, RunFacts, PLATFORM_JSON};
use rt_core::runtime::{signal, ChassisProvider, PlatformFacts, RtStatus};
use rt_core::scenario::Scenario;
use std::cell::RefCell;
use std::sync::{Arc, Mutex};
use std::time::Duration;

/// What the soak knows before any of its roles runs.
pub(super) struct Plan<'a> {
    pub(super) config: &'a PlantConfig,
    pub(super) opts: &'a SoakOptions,
    pub(super) platform: PlatformFacts,
    /// The simulator on the in-memory loopback, not on a SocketCAN interface.
    pub(super) loopback: bool,
    /// `runtime.chassis = "can"`: the simulator's vehicle model is the chassis (the emulator
    /// in vehicle-model mode, the link publishes the chassis state); no chassis loop runs.
    pub(super) over_can: bool,
    pub(super) env: LinkEnv,
    /// The logs' comment: the command line and the kernel.
    pub(super) comment: String,
    pub(super) setup: PlantSetup,
    pub(super) db: Database,
    pub(super) mon: Arc<Mutex<Monitor>>,
    /// `DIR/platform.json`, written at the start and again as each real-time thread starts
    /// (a soak killed later keeps it).
    pub(super) facts: RefCell<RunFacts>,
}

impl Plan<'_> {
    /// Records a real-time thread's set-up in `platform.json`.
    pub(super) fn note_thread(&self, name: &str, status: &RtStatus) {
        let mut facts = self.facts.borrow_mut();
        facts.threads.push((name.to_string(), status.clone()));
        write_facts(&facts, self.opts);
    }
}

fn write_facts(facts: &RunFacts, opts: &SoakOptions) {
    if let Err(e) = facts.write(&opts.out) {
        let path = opts.out.join(PLATFORM_JSON);
        eprintln!("soak: warning: writing {}: {e}", path.display());
    }
}

/// Checks the schedule, creates the output directory, installs the stop handler and builds
/// the plant's set-up and the monitor.
pub(super) fn prepare<'a>(config: &'a PlantConfig, opts: &'a SoakOptions) -> Result<Plan<'a>> {
    opts.schedule
        .check(opts.duration, &opts.timing)
        .map_err(|e| anyhow!("fault schedule: {e}"))?;
    std::fs::create_dir_all(&opts.out)
        .with_context(|| format!("creating {}", opts.out.display()))?;
    signal::install_stop_handler().context("installing the SIGINT/SIGTERM handler")?;
    let platform = PlatformFacts::detect();
    let loopback = opts.can == LOOPBACK;
    let over_can = config.runtime.chassis_provider() == ChassisProvider::Can;
    check_fault_kinds(&opts.schedule, over_can, opts.ecu.is_some())?;
    let env = LinkEnv {
        link_timeout: can_link::bridge_config(&config.can).link_timeout,
        unknown_filtered: !loopback,
    };
    let comment = format!(
        "{} on kernel {} (PREEMPT_RT {})",
        opts.command, platform.kernel, platform.preempt_rt
    );
    let setup = plant_setup(config)?;
    let db = can_link::load_dbc(None)?;
    let history = monitor_history(&opts.schedule, &opts.timing) + Duration::from_secs(5);
    let mut monitor = Monitor::new(&db, history, env.link_timeout)?;
    if let Some(p) = opts.ecu {
        monitor = monitor
            .with_car(p, history)
            .map_err(|e| anyhow!("car profile {}: {e}", p.name))?;
    }
    let mon = Arc::new(Mutex::new(monitor));
    let facts = RunFacts {
        start_time: iso8601(std::time::SystemTime::now()),
        command: comment.clone(),
        platform: platform.clone(),
        threads: Vec::new(),
        limits: Limits::of(&config.runtime, &config.can),
    };
    write_facts(&facts, opts);
    Ok(Plan {
        config,
        opts,
        platform,
        loopback,
        over_can,
        env,
        comment,
        setup,
        db,
        mon,
        facts: RefCell::new(facts),
    })
}

/// A chassis fault needs a chassis loop; a rack-load pause needs the simulator's vehicle
/// model; a fault in the ECU's stream needs a car profile.
fn check_fault_kinds(schedule: &FaultSchedule, over_can: bool, ecu: bool) -> Result<()> {
    for e in &schedule.events {
        if e.kind.in_ecu_stream() && !ecu {
            bail!(
                "fault schedule: {} is a fault in a car ECU's torque requests, and no car \
                 profile is set: give can.profile (e.g. --set can.profile=toyota_tss2)",
                e.kind
            );
        }
        match (e.kind, over_can) {
            (FaultKind::Chassis(_), true) => bail!(
                "fault schedule: {} needs a chassis loop; with runtime.chassis = \"can\" pause \
                 the simulator's rack load instead (rackload<D>)",
                e.kind
            ),
            (FaultKind::RackLoad(_), false) => bail!(
                "fault schedule: {} pauses the simulator's RACK_LOAD, which only a plant with \
                 runtime.chassis = \"can\" uses",
                e.kind
            ),
            _ => {}
        }
    }
    Ok(())
}

/// The plant's set-up: bus driver (the CAN link writes the driver command), own bus prefix.
fn plant_setup(config: &PlantConfig) -> Result<PlantSetup> {
    let mut setup = PlantSetup::new(
        config.clone(),
        Scenario::resolve("sine").map_err(|e| anyhow!("{e}"))?,
    );
    setup.driver = DriverMode::Bus;
    setup.bus_prefix = format!("{}/soak{}", config.runtime.bus_prefix, std::process::id());
    setup.chassis_factory = io_fmi::import::chassis_factory_rt();
    Ok(setup)
}

/// The longest reference-to-check span of the schedule: the monitor's history must cover it.
fn monitor_history(schedule: &FaultSchedule, t: &Timing) -> Duration {
    schedule
        .events
        .iter()
        .map(|e| {
            let w = e.windows(t);
            w.check_end + 2 * t.period - w.ref_start
        })
        .max()
        .unwrap_or(Duration::ZERO)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn each_fault_kind_needs_what_it_disturbs() {
        let s = |spec: &str| FaultSchedule::parse(spec).unwrap();
        let e = check_fault_kinds(&s("ecucut@10s"), false, false).unwrap_err();
        assert!(e.to_string().contains("give can.profile"), "{e}");
        check_fault_kinds(&s("ecucut@10s,ecucrc@20s,ecucounter@30s"), false, true).unwrap();
        check_fault_kinds(&s("ecucrc@10s"), true, true).unwrap();
        assert!(check_fault_kinds(&s("chassis@10s"), true, false).is_err());
        assert!(check_fault_kinds(&s("rackload@10s"), false, false).is_err());
        check_fault_kinds(&s("cut@10s,rackload@20s"), true, false).unwrap();
    }
}
