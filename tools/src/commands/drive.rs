//! `steerplant drive`: a simulator emulator on a SocketCAN interface, the example client for
//! integrators. Sends DRIVER_TORQUE at 1 kHz from a scenario (sine, chirp, step, a scenario
//! TOML, or a CSV of `time_s,torque_nm[,speed_kmh]`) and VEHICLE_SPEED every 10 ms, receives
//! the plant's frames, prints a status line periodically and a summary at the end.
//!
//! `--vehicle-model`: the simulator's own vehicle model for a plant run with
//! `runtime.chassis = "can"`: the reduced chassis of the configuration (`--config`/`--set`, as
//! the plant's) steps on each of the plant's chassis steps from RACK_STATE and sends RACK_LOAD.
//! `--road-friction`: ROAD_FRICTION every 10 ms from a profile.
//! `--ecu PROFILE`: also the car's lane-keeping ECU (tools/src/can_link/ecu.rs) for a plant
//! with that `can.profile`; `--ecu-only`: the ECU alone, beside another simulator.

use crate::can_link::{
    self, DriveConfig, DriveEmulator, FrictionProfile, Recorder, TorqueSource, VehicleModel,
};
use crate::duration;
use anyhow::{bail, Context, Result};
use io_can::udp::UdpCanTransport;
use io_can::{RxFilter, SocketCanTransport, Transport};
use rt_core::config::PlantConfig;
use std::path::PathBuf;
use std::time::Duration;

#[derive(clap::Args)]
pub struct DriveArgs {
    /// SocketCAN interface (e.g. vcan0, can0), or `udp:LOCAL,PEER` (SocketCAN frames over
    /// UDP, as `run --can udp:...`: this side at LOCAL, the plant at PEER). (`loopback` only
    /// exists inside a `run` process: `steerplant run --can loopback` runs this emulator itself.)
    #[arg(long, value_name = "IFACE")]
    pub can: String,
    /// Scenario: sine, chirp, step, lane_keep, a scenario .toml file, or a .csv of
    /// time_s,torque_nm[,speed_kmh].
    #[arg(long, default_value = "step", value_name = "NAME|FILE")]
    pub scenario: String,
    /// Run this long: `3`, `3s`, `1m30s` (default: the scenario's duration; forever with
    /// --repeat).
    #[arg(long, value_name = "D", value_parser = duration::positive, allow_hyphen_values = true)]
    pub duration: Option<Duration>,
    /// Start the scenario over at its end.
    #[arg(long)]
    pub repeat: bool,
    /// Record every frame in and out (candump log format).
    #[arg(long, value_name = "FILE")]
    pub record: Option<PathBuf>,
    /// DBC (default: the embedded configs/steerplant.dbc).
    #[arg(long, value_name = "FILE")]
    pub dbc: Option<PathBuf>,
    /// Do not send VEHICLE_SPEED.
    #[arg(long)]
    pub no_speed: bool,
    /// Cut the torque stream at this time from the start: `2`, `2s`, `1500ms` (the plant
    /// should raise link-lost).
    #[arg(long, value_name = "T", value_parser = duration::non_negative, allow_hyphen_values = true)]
    pub cut_at: Option<Duration>,
    /// Length of the cut: `0.2`, `200ms`.
    #[arg(long, value_name = "D", default_value = "200ms", value_parser = duration::positive, allow_hyphen_values = true)]
    pub cut_for: Duration,
    /// Status line interval: `500ms`, `1s` (0: none), the one duration syntax of every option.
    #[arg(long, value_name = "D", default_value = "500ms", value_parser = duration::non_negative, allow_hyphen_values = true)]
    pub status: Duration,
    /// Write the summary as JSON here.
    #[arg(long, value_name = "FILE")]
    pub json: Option<PathBuf>,
    /// Run the simulator's vehicle model (the configuration's reduced chassis) and send
    /// RACK_LOAD: the chassis of a plant with `runtime.chassis = "can"`.
    #[arg(long)]
    pub vehicle_model: bool,
    /// Send ROAD_FRICTION: `0.4` (constant) or `T:MU,...` in scenario seconds, e.g.
    /// `0:1,2:0.3,3.5:1` (a scale on the tyres' friction, 1 = the configured road).
    #[arg(long, value_name = "PROFILE")]
    pub road_friction: Option<String>,
    /// Also play a car's lane-keeping ECU (toyota_tss2, hyundai_classic; the plant's
    /// `can.profile`): the scenario's external_request goes out as the car's torque request
    /// (STEERING_LKA 0x2E4 / LKAS11 0x340, with its counter, checksum and 100 Hz rate) instead
    /// of ADAS_REQUEST, and the car's EPS frames are read and reported. As openpilot does, the
    /// ECU withdraws its request while the EPS reports a steering fault, and disengages last.
    #[arg(long, value_name = "PROFILE")]
    pub ecu: Option<String>,
    /// With --ecu: send only the ECU's frames (no DRIVER_TORQUE, VEHICLE_SPEED,
    /// ROAD_FRICTION), beside another simulator on the bus.
    #[arg(long, requires = "ecu")]
    pub ecu_only: bool,
}

fn cfg_ecu_words(args: &DriveArgs) -> String {
    match (&args.ecu, args.ecu_only) {
        (Some(p), false) => format!(", and the {p} ECU"),
        (Some(p), true) => format!(", as the {p} ECU only"),
        (None, _) => String::new(),
    }
}

pub fn run(config: &PlantConfig, args: &DriveArgs) -> Result<()> {
    if args.can == can_link::LOOPBACK {
        bail!(
            "--can loopback is in-process only: use `steerplant run --can loopback`, which runs \
             this emulator on the other end of its in-memory link"
        );
    }
    let db = can_link::load_dbc(args.dbc.as_deref())?;
    let source = TorqueSource::resolve(&args.scenario)?;
    let mut cfg = DriveConfig::new(source);
    cfg.duration = args.duration;
    cfg.repeat = args.repeat;
    cfg.send_speed = !args.no_speed;
    if let Some(at) = args.cut_at {
        cfg.cut = Some((at, args.cut_for));
    }
    if !args.status.is_zero() {
        cfg.status_every = args.status;
    }
    if args.vehicle_model {
        cfg.vehicle = Some(VehicleModel::new(
            config,
            config.runtime.coupling(),
            cfg.torque_period.as_secs_f64(),
        ));
    }
    if let Some(p) = &args.road_friction {
        cfg.friction =
            Some(FrictionProfile::parse(p).map_err(|e| anyhow::anyhow!("--road-friction: {e}"))?);
    }
    if let Some(name) = &args.ecu {
        let known = || {
            let names: Vec<&str> = io_can::profile::PROFILES.iter().map(|p| p.name).collect();
            names.join(", ")
        };
        cfg.ecu = Some(io_can::profile::by_name(name).ok_or_else(|| {
            anyhow::anyhow!("--ecu {name:?}: no such car profile (known: {})", known())
        })?);
        cfg.send_simulator = !args.ecu_only;
    }
    let mut rx_ids: Vec<(u32, bool)> = io_can::Layout::from_db(&db)?
        .outbound()
        .map(|(_, m)| (m.id, m.extended))
        .collect();
    if let Some(p) = cfg.ecu {
        rx_ids.extend(p.outputs.iter().map(|m| (m.id, false)));
    }
    let port: Box<dyn Transport + Send> = match args.can.strip_prefix(io_can::udp::UDP_PREFIX) {
        Some(spec) => Box::new(
            UdpCanTransport::open(spec)
                .with_context(|| format!("opening the CAN-over-UDP link {}", args.can))?,
        ),
        None => Box::new(
            SocketCanTransport::open(&args.can, RxFilter::Exact(&rx_ids))
                .with_context(|| format!("opening CAN interface {}", args.can))?,
        ),
    };
    let recorder = match &args.record {
        Some(p) => Some(Recorder::create(p, &args.can)?),
        None => None,
    };
    let mut emu = DriveEmulator::new(&db, port, cfg, &args.can)?;
    if let Some(r) = &recorder {
        emu = emu.with_record(r.sink());
    }
    let stop = rt_core::runtime::signal::install_stop_handler()?;
    println!(
        "drive: {}{} on {} ({}{})",
        args.scenario,
        cfg_ecu_words(args),
        args.can,
        args.duration
            .map_or_else(|| "scenario length".to_string(), duration::display),
        if args.repeat { ", repeated" } else { "" }
    );
    let quiet = args.status.is_zero();
    let summary = emu.run(stop, &mut |t, v| {
        if !quiet {
            println!("{}", v.status_line(t));
        }
    })?;
    drop(emu);
    let recorded = match recorder {
        Some(r) => Some(r.finish()?),
        None => None,
    };
    println!("{}", summary.text());
    if let (Some((n, dropped)), Some(p)) = (recorded, &args.record) {
        println!("recorded {n} frames to {} ({dropped} dropped)", p.display());
    }
    if let Some(path) = &args.json {
        let v = &summary.view;
        let json = serde_json::json!({
            "source": summary.source,
            "duration_s": summary.duration_s,
            "ticks": summary.ticks,
            "skipped": summary.skipped,
            "sent_torque": summary.sent[0],
            "sent_speed": summary.sent[1],
            "sent_rack_load": summary.sent_rack_load,
            "sent_road_friction": summary.sent_friction,
            "vehicle": summary.vehicle,
            "tx_errors": summary.tx_errors,
            "swa_deg": v.swa_rad.to_degrees(),
            "swa_min_deg": v.swa_min_rad.to_degrees(),
            "swa_max_deg": v.swa_max_rad.to_degrees(),
            "rack_mm": v.rack_position_m * 1000.0,
            "rack_force_n": v.rack_force_n,
            "mode": v.mode,
            "can_faults": v.can_faults,
            "can_faults_seen": v.can_faults_seen,
            "plant_faults": v.plant_faults,
            "frames": v.frames,
            "bad_crc": v.bad_crc,
            "link_lost_rises": v.link_lost_rises,
            "link_lost_after_cut_ms": v.link_lost_after_cut_ns.map(|d| d as f64 / 1e6),
            "diag": v.diag,
            "ecu": summary.ecu.map(|e| e.json()),
        });
        std::fs::write(path, serde_json::to_string_pretty(&json)?)
            .with_context(|| format!("writing {}", path.display()))?;
    }
    Ok(())
}
