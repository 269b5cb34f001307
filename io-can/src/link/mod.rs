//! The plant's CAN link: frames from a transport (SocketCAN, the in-memory loopback or a
//! candump replay) through [`crate::Bridge`] onto the plant bus, and each EPAS tick's state
//! from the plant bus back out as frames, as soon as the tick has published.
//!
//! # Threads
//! * `can-link`: its own iceoryx2 node and ports (built inside the thread: ports are not
//!   `Send`), SCHED_FIFO between the EPAS and the chassis priority on the EPAS core when
//!   the rights allow (see `link_spec` for why that core). It sleeps in one `ppoll` on the transport's descriptor and the EPAS's
//!   tick event ([`rt_core::runtime::TickSync`]):
//!   - tick event: it reads the new [`EpasStatePayload`], sends STEERING_STATE / RACK_STATE
//!     (and PLANT_STATUS / PLANT_DIAG when due), then writes the newest [`DriverCommand`];
//!   - frames: every frame goes through `Bridge::on_frame` and the command is written at once,
//!     so the next EPAS tick samples it.
//!
//!   Without a tick event (no EPAS in this process) it looks at the EPAS topic every 100 µs.
//!   While no EPAS publishes, the outputs still go out every two periods from the default
//!   payloads (PS_Mode 0 INIT), so the simulator sees PLANT_STATUS and link-lost.
//! * `can-latency`: non-RT; writes the histograms of each interval into interval logs.
//! * `can-record` (with `--record`): writes candump log lines from a bounded queue.
//!
//! # Latency
//! The link writes the receive time of the newest accepted DRIVER_TORQUE into
//! `DriverCommand::rx_time_ns`; the EPAS copies it into `EpasStatePayload::source_rx_time_ns`
//! and stamps the payload with its tick's grid instant (`tick_scheduled_ns`). The link
//! records `e2e` (frame received -> first output frame of the tick that used it sent) and
//! `tick_to_wire` (grid instant -> that tick's STEERING_STATE sent), and feeds the phase lock
//! ([`phase_lock`]) with each frame's lead before its tick.

mod chassis;
mod latency;
pub mod phase_lock;
mod record;
mod worker;

pub use chassis::CanChassisStats;
pub use latency::{Series, SeriesLog};
pub use phase_lock::{LockState, PhaseLock, PhaseLockConfig};
pub use record::{RecordSink, Recorder};

use crate::candump::{self, Direction, Replay};
use crate::profile::{self, CarEps, CarEpsSummary};
use crate::udp::{self, UdpCanTransport};
use crate::{
    loopback_pair, BridgeConfig, BridgeStats, BusLoad, Database, LoopbackEnd, RxFilter,
    SocketCanTransport, Transport,
};
use anyhow::{anyhow, bail, Context, Result};
use hdrhistogram::Histogram;
use rt_core::can_params::CanParams;
use rt_core::config::{Layered, PlantConfig, Source};
use rt_core::runtime::stats::write_percentile_distribution;
use rt_core::runtime::thread::spawn_rt_after_setup;
use rt_core::runtime::{
    reporter, ChassisProvider, GridSync, Percentiles, RtSpec, RtStatus, TickSync, TimerFd,
};
use std::fs::File;
use std::io::{self, BufWriter, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc::sync_channel;
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::Duration;

/// The `--can` value that selects the in-memory transport.
pub const LOOPBACK: &str = "loopback";
/// Frames each direction of the loopback holds.
pub const LOOPBACK_CAPACITY: usize = 4096;

/// What the CAN side of a run uses.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct CanOptions {
    /// `loopback` (in-memory, with a simulator on the other end) or a SocketCAN interface
    /// name (`vcan0`, `can0`). With `replay` the interface only carries the outputs.
    pub iface: Option<String>,
    /// Write every frame in and out to this candump log (`(sec.usec) iface ID#DATA R|T`).
    pub record: Option<PathBuf>,
    /// Drive the plant from this candump log at its recorded timing (its inbound frames
    /// only) instead of a live bus.
    pub replay: Option<PathBuf>,
    /// The DBC; the embedded configs/steerplant.dbc when absent.
    pub dbc: Option<PathBuf>,
}

impl CanOptions {
    /// The DBC these options select.
    pub fn database(&self) -> Result<Database> {
        load_dbc(self.dbc.as_deref())
    }
}

/// Parses the DBC at `path`, or the embedded default.
pub fn load_dbc(path: Option<&Path>) -> Result<Database> {
    match path {
        Some(p) => Database::from_file(p).with_context(|| format!("reading DBC {}", p.display())),
        None => Database::parse(crate::DEFAULT_DBC).context("parsing the embedded DBC"),
    }
}

/// PS_Mode values (the DBC's VAL_ table).
pub mod mode {
    /// No plant status on the bus yet.
    pub const INIT: u8 = 0;
    /// Running.
    pub const RUN: u8 = 1;
    /// Running with a fault.
    pub const DEGRADED: u8 = 2;
    /// The plant stopped publishing its status.
    pub const FAULT: u8 = 3;
    /// Driven from a recorded log.
    pub const REPLAY: u8 = 4;
}

/// The bridge's configuration from the `[can]` section (validated: finite, in range).
pub fn bridge_config(can: &CanParams) -> BridgeConfig {
    let ms = |v: f64| Duration::from_secs_f64(v / 1e3);
    BridgeConfig {
        bitrate: (can.bitrate != 0).then_some(can.bitrate),
        link_timeout: ms(can.link_timeout_ms),
        fade_time: ms(can.fade_ms),
        adas_timeout: ms(can.adas_timeout_ms),
        speed_timeout: ms(can.speed_timeout_ms),
        rack_load_timeout: ms(can.rack_load_timeout_ms),
        friction_timeout: ms(can.road_friction_timeout_ms),
        periods: can
            .periods_ms
            .iter()
            .map(|(name, v)| (name.clone(), ms(*v)))
            .collect(),
        max_bus_load: can.max_bus_load,
        ..BridgeConfig::default()
    }
}

/// The car EPS that `can.profile` selects (`None`: the plant's own dialect only). Its torque
/// goes through the controller's external request path, whose own clamp and ramp
/// ([controller.external]) then apply on top: they must not cut the car's.
pub fn car_eps(config: &PlantConfig) -> Result<Option<CarEps>> {
    let name = config.can.profile.as_str();
    if name == rt_core::can_params::OWN_DIALECT {
        return Ok(None);
    }
    let Some(p) = profile::by_name(name) else {
        let known: Vec<&str> = profile::PROFILES.iter().map(|p| p.name).collect();
        bail!(
            "can.profile = {name:?}: no such car profile (known: {}, {})",
            rt_core::can_params::OWN_DIALECT,
            known.join(", ")
        );
    };
    let ext = &config.controller.external;
    if !ext.enabled {
        bail!("can.profile = {name:?} needs controller.external.enabled = true");
    }
    if p.max_torque_nm() > ext.max_torque + 1e-9 {
        bail!(
            "can.profile = {name:?}: the EPS applies up to {:.3} Nm, above controller.external.max_torque = {} Nm",
            p.max_torque_nm(),
            ext.max_torque
        );
    }
    if p.slew_nm_per_s() > ext.rate_up.min(ext.rate_down) + 1e-9 {
        bail!(
            "can.profile = {name:?}: the EPS ramps at {:.3} Nm/s, faster than controller.external.rate_up/rate_down = {}/{} Nm/s",
            p.slew_nm_per_s(),
            ext.rate_up,
            ext.rate_down
        );
    }
    CarEps::new(p)
        .map(Some)
        .map_err(|e| anyhow!("can.profile = {name:?}: {e}"))
}

/// The key a car profile sets when the configuration leaves it at its default.
pub const PROFILE_RATE_KEY: &str = "controller.external.rate_up";

/// Sets what `can.profile`'s EPS needs of the plant where the configuration left the
/// default: `controller.external.rate_up` up to the EPS's own ramp (Toyota 3.6 Nm/s from the
/// panda's 1800 units/s real-time limit, Hyundai 3.9 Nm/s; see the profiles), which the
/// plant's lane-keeping limiter (2 Nm/s by default) would otherwise cut. A value the user set
/// is kept (and [`car_eps`] refuses it, naming the key, when it is too low). Returns a note
/// of what was set.
pub fn apply_profile_defaults(layered: &mut Layered<PlantConfig>) -> Option<String> {
    let p = profile::by_name(&layered.config.can.profile)?;
    let ext = &mut layered.config.controller.external;
    let need = p.slew_nm_per_s();
    if layered.sources.get(PROFILE_RATE_KEY) != Some(&Source::Default) || ext.rate_up >= need {
        return None;
    }
    let was = ext.rate_up;
    ext.rate_up = need;
    Some(format!(
        "can.profile = {}: {PROFILE_RATE_KEY} = {need} Nm/s, the EPS's own ramp (default {was})",
        p.name
    ))
}

fn new_bridge(db: &Database, can: &CanParams) -> Result<crate::Bridge> {
    crate::Bridge::new(db, &bridge_config(can))
        .context("building the CAN bridge ([can] and the DBC)")
}

/// Live counters of a running link (relaxed atomics, for progress lines).
#[derive(Debug, Default)]
pub struct LinkLive {
    /// Frames received (bridge `rx_frames`).
    pub frames_in: AtomicU64,
    /// Frames sent.
    pub frames_out: AtomicU64,
    /// 1 while link-lost.
    pub link_lost: AtomicU64,
    /// Link-lost events so far.
    pub link_lost_events: AtomicU64,
    /// CRC errors so far.
    pub crc_errors: AtomicU64,
    /// Frames dropped by the bridge so far.
    pub dropped: AtomicU64,
    /// End-to-end samples so far.
    pub e2e_samples: AtomicU64,
    /// 1 while the grid is phase-locked to the simulator's frames.
    pub locked: AtomicU64,
    /// 1 once the replay has played every record.
    pub replay_done: AtomicU64,
}

/// What the phase lock did over the run.
#[derive(Debug, Clone, Default)]
#[cfg_attr(feature = "serde", derive(serde::Serialize))]
pub struct SyncReport {
    /// `runtime.sync`: "free" or "can".
    pub mode: &'static str,
    /// Where the lock ended.
    pub state: &'static str,
    /// Transitions into locked.
    pub acquisitions: u64,
    /// Transitions out of locked.
    pub losses: u64,
    /// From the first frame to the first lock, ms.
    pub time_to_lock_ms: Option<f64>,
    /// The last window's median of `lead - margin`, µs.
    pub last_phase_error_us: f64,
    /// |lead - margin| of every frame while locked, µs: p50, p99, max.
    pub locked_phase_error_us: [f64; 3],
    /// The grid's offset from its start at the end, µs.
    pub grid_offset_us: f64,
    /// Periods in which the grid moved.
    pub slewed_periods: u64,
    /// Sum of the grid's moves, µs.
    pub slewed_total_us: f64,
    /// The configured margin and slew limit, µs.
    pub margin_us: u64,
    /// The most the grid moves in one period, µs.
    pub max_slew_us: u64,
    /// Published ticks that had to wake the link with an `eventfd` write on the EPAS thread
    /// (the link was waiting for a tick already due); the others cost the EPAS no system call.
    pub ticks_signalled: u64,
}

/// Everything the link measured; [`CanLink::join`] returns it.
#[derive(Debug, Clone)]
pub struct CanLinkReport {
    /// Interface name (`loopback`, `vcan0`, or `replay` without an interface).
    pub iface: String,
    /// Frames received (every frame handed to the bridge, incl. replayed ones).
    pub frames_in: u64,
    /// Frames sent successfully.
    pub frames_out: u64,
    /// Every counter of the bridge (CRC, counter, DLC, unknown id, range, link-lost, ...).
    pub bridge: BridgeStats,
    /// Transitions into link-lost.
    pub link_lost_events: u64,
    /// Worst-case bus load of the configured rates.
    pub bus_load: BusLoad,
    /// Receive errors of the transport (other than "nothing waiting").
    pub rx_errors: u64,
    /// Times a running EPAS missed at least two ticks and then came back (a skipped period).
    pub epas_gaps: u64,
    /// Output rounds sent from the last state during those gaps.
    pub stale_outputs: u64,
    /// Output rounds sent while no EPAS was running (before its first tick, after its last).
    pub idle_outputs: u64,
    /// EPAS ticks answered.
    pub ticks_answered: u64,
    /// EPAS ticks published while the link was still busy with an earlier one: answered
    /// together, with the newest state (a late link thread).
    pub ticks_coalesced: u64,
    /// Frame received -> answering frame sent, ns.
    pub e2e: SeriesLog,
    /// Its percentiles, ns.
    pub e2e_percentiles: Percentiles,
    /// EPAS tick grid instant -> its STEERING_STATE sent, ns.
    pub tick_to_wire: SeriesLog,
    /// Its percentiles, ns.
    pub tick_to_wire_percentiles: Percentiles,
    /// The phase lock.
    pub sync: SyncReport,
    /// Frames written to the record file.
    pub recorded: u64,
    /// Frames the record queue had to drop (the writer fell behind).
    pub record_dropped: u64,
    /// Records replayed.
    pub replayed: u64,
    /// Allocations on the link thread after warm-up (0 unless the counting allocator is the
    /// global allocator, see `rt_core::runtime::alloc`).
    pub allocations: u64,
    /// What the real-time setup of the link thread achieved.
    pub rt_status: RtStatus,
    /// `runtime.chassis = "can"`: the chassis steps the link published from RACK_LOAD.
    pub chassis: Option<CanChassisStats>,
    /// `can.profile`: what the car EPS did.
    pub car: Option<CarEpsSummary>,
}

impl CanLinkReport {
    /// A human-readable summary with the latency percentile tables (µs), like the runtime's
    /// `summary.txt`.
    pub fn table(&self) -> String {
        let b = &self.bridge;
        let mut s = reporter::percentile_header();
        s.push_str(&reporter::percentile_row(
            "can",
            "e2e",
            &self.e2e_percentiles,
        ));
        s.push_str(&reporter::percentile_row(
            "can",
            "tick_to_wire",
            &self.tick_to_wire_percentiles,
        ));
        let y = &self.sync;
        s.push_str(&format!(
            "can {}: frames in {} out {}, bus load {:.1} % at {} bit/s; link-lost events {}; \
             crc {} counter {} (repeated {} lost {}) dlc {} unknown-id {} range {} dropped {}; \
             out clamped {} nan {} tx errors {}; rx errors {}; EPAS ticks answered {} (coalesced \
             {}), gaps {} ({} stale rounds), idle rounds {}; recorded {} (dropped {}), replayed {}; \
             allocations on the link thread {}\n",
            self.iface,
            self.frames_in,
            self.frames_out,
            self.bus_load.total * 100.0,
            self.bus_load.bitrate,
            self.link_lost_events,
            b.crc_errors,
            b.counter_errors,
            b.repeated_frames,
            b.lost_frames,
            b.dlc_errors,
            b.unknown_ids,
            b.range_errors,
            b.dropped,
            b.out_clamped,
            b.out_nan,
            b.tx_errors,
            self.rx_errors,
            self.ticks_answered,
            self.ticks_coalesced,
            self.epas_gaps,
            self.stale_outputs,
            self.idle_outputs,
            self.recorded,
            self.record_dropped,
            self.replayed,
            self.allocations
        ));
        if let Some(c) = &self.chassis {
            s.push_str(&format!(
                "can chassis (runtime.chassis = can): RACK_LOAD frames {}, chassis steps \
                 published {}, boundaries without a fresh RACK_LOAD {}, EPAS restarts {}; rack \
                 load age at use mean {:.2} ms, max {:.2} ms; ROAD_FRICTION frames {}\n",
                b.rack_load_frames,
                c.steps_published,
                c.boundaries_missed,
                c.restarts,
                c.mean_age_ms,
                c.max_age_ms,
                b.friction_frames
            ));
        }
        if let Some(car) = &self.car {
            s.push_str(&format!("can {}\n", car.text()));
        }
        s.push_str(&format!(
            "can sync {}: {}; locked {} times, lost {}; time to lock {}; phase error while \
             locked p50 {:.1} / p99 {:.1} / max {:.1} us (margin {} us); grid offset {:.1} us \
             after {} slewed periods ({:.1} us moved, at most {} us per period); ticks that \
             had to signal the link: {} of {}\n",
            y.mode,
            y.state,
            y.acquisitions,
            y.losses,
            y.time_to_lock_ms
                .map_or("never".to_string(), |t| format!("{t:.1} ms")),
            y.locked_phase_error_us[0],
            y.locked_phase_error_us[1],
            y.locked_phase_error_us[2],
            y.margin_us,
            y.grid_offset_us,
            y.slewed_periods,
            y.slewed_total_us,
            y.max_slew_us,
            y.ticks_signalled,
            self.ticks_answered + self.ticks_coalesced
        ));
        s
    }

    /// Writes `can.<series>.hlog`, `can.<series>.percentiles.txt` (µs) for both series and
    /// `can.summary.txt` into `dir`.
    pub fn write_files(&self, dir: &Path) -> Result<()> {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
        for (series, log) in [
            (Series::E2e, &self.e2e),
            (Series::TickToWire, &self.tick_to_wire),
        ] {
            let hlog = dir.join(format!("can.{}.hlog", series.name()));
            std::fs::write(&hlog, &log.hlog)
                .with_context(|| format!("writing {}", hlog.display()))?;
            let pct = dir.join(format!("can.{}.percentiles.txt", series.name()));
            let mut f = BufWriter::new(
                File::create(&pct).with_context(|| format!("creating {}", pct.display()))?,
            );
            write_percentile_distribution(&log.total, 1000.0, &mut f)?;
            f.flush()?;
        }
        let sum = dir.join("can.summary.txt");
        std::fs::write(&sum, self.table()).with_context(|| format!("writing {}", sum.display()))?;
        Ok(())
    }
}

/// A running CAN link.
pub struct CanLink {
    iface: String,
    stop: Arc<AtomicBool>,
    live: Arc<LinkLive>,
    status: RtStatus,
    sync: Option<Arc<TickSync>>,
    link: rt_core::runtime::RtThread<Box<Result<worker::LinkSummary>>>,
    latency: JoinHandle<io::Result<[SeriesLog; 2]>>,
    recorder: Option<Recorder>,
}

impl CanLink {
    /// The interface label.
    pub fn iface(&self) -> &str {
        &self.iface
    }
    /// Live counters.
    pub fn live(&self) -> &LinkLive {
        &self.live
    }
    /// Live counters, to read from another thread (a status line).
    pub fn live_handle(&self) -> Arc<LinkLive> {
        self.live.clone()
    }
    /// What the real-time setup of the link thread achieved.
    pub fn rt_status(&self) -> &RtStatus {
        &self.status
    }
    /// True once a replay has played every record.
    pub fn replay_finished(&self) -> bool {
        self.live.replay_done.load(Ordering::Relaxed) != 0
    }
    /// Asks the link to stop.
    pub fn request_stop(&self) {
        self.stop.store(true, Ordering::Release);
    }

    /// Stops the link (if not yet asked to) and returns what it measured.
    pub fn join(self) -> Result<CanLinkReport> {
        self.request_stop();
        let summary = (*self.link.join())?;
        let [e2e, tick_to_wire] = self
            .latency
            .join()
            .map_err(|_| anyhow!("the CAN latency writer panicked"))?
            .context("writing the CAN latency interval logs")?;
        let (recorded, record_dropped) = match self.recorder {
            Some(r) => r.finish()?,
            None => (0, 0),
        };
        let mut sync = summary.sync;
        if let Some(s) = &self.sync {
            sync.grid_offset_us = s.applied_offset() as f64 / 1e3;
            sync.slewed_periods = s.slewed_periods();
            sync.slewed_total_us = s.slewed_total_ns() as f64 / 1e3;
            sync.ticks_signalled = s.wakes_sent();
        }
        Ok(CanLinkReport {
            iface: self.iface,
            frames_in: summary.bridge.rx_frames,
            frames_out: summary.frames_out,
            bridge: summary.bridge,
            link_lost_events: summary.bridge.link_lost_events,
            bus_load: summary.bus_load,
            rx_errors: summary.rx_errors,
            epas_gaps: summary.epas_gaps,
            stale_outputs: summary.stale_outputs,
            idle_outputs: summary.idle_outputs,
            ticks_answered: summary.ticks_answered,
            ticks_coalesced: summary.ticks_coalesced,
            e2e_percentiles: Percentiles::of(&e2e.total),
            e2e,
            tick_to_wire_percentiles: Percentiles::of(&tick_to_wire.total),
            tick_to_wire,
            sync,
            recorded,
            record_dropped,
            replayed: summary.replayed,
            allocations: summary.allocations,
            rt_status: self.status,
            chassis: summary.chassis,
            car: summary.car,
        })
    }
}

/// The tick event and phase lock for a plant in this process: hand the same `Arc` to the
/// EPAS (`PlantSetup::tick_sync`) and to [`start`].
pub fn tick_sync_for(config: &PlantConfig) -> Result<Arc<TickSync>> {
    Ok(Arc::new(
        TickSync::new(config.runtime.sync_max_slew_us * 1000).context("creating the tick event")?,
    ))
}

/// Starts the link on a SocketCAN interface (`options.iface`) and/or a replay
/// (`options.replay`). `sync`: the EPAS's tick event when the EPAS runs in this process.
pub fn start(
    config: &PlantConfig,
    bus_prefix: &str,
    options: &CanOptions,
    sync: Option<Arc<TickSync>>,
    stop: Arc<AtomicBool>,
) -> Result<CanLink> {
    let port: Option<Box<dyn Transport + Send>> = match options.iface.as_deref() {
        Some(LOOPBACK) => {
            bail!("the loopback needs a simulator on its other end: use link::start_loopback")
        }
        Some(iface) if iface.starts_with(udp::UDP_PREFIX) => Some(Box::new(
            UdpCanTransport::open(&iface[udp::UDP_PREFIX.len()..])
                .with_context(|| format!("opening the CAN-over-UDP link {iface}"))?,
        )),
        Some(iface) => {
            let bridge = new_bridge(&options.database()?, &config.can)?;
            let mut ids: Vec<(u32, bool)> = bridge.inbound_ids().into_iter().flatten().collect();
            if let Some(car) = car_eps(config)? {
                ids.push((car.profile().request.id, false));
            }
            Some(Box::new(
                SocketCanTransport::open(iface, RxFilter::Exact(&ids))
                    .with_context(|| format!("opening CAN interface {iface}"))?,
            ))
        }
        None if options.replay.is_some() => None,
        None => bail!("the CAN link needs an interface (--can IFACE|loopback) or --replay FILE"),
    };
    let label = options.iface.as_deref().unwrap_or("replay");
    start_with(config, bus_prefix, options, port, label, sync, stop)
}

/// Starts the link on an in-memory loopback and returns the simulator's end.
/// `options.iface` is ignored.
pub fn start_loopback(
    config: &PlantConfig,
    bus_prefix: &str,
    options: &CanOptions,
    sync: Option<Arc<TickSync>>,
    stop: Arc<AtomicBool>,
) -> Result<(CanLink, LoopbackEnd)> {
    let (plant_end, sim_end) = loopback_pair(LOOPBACK_CAPACITY);
    let link = start_with(
        config,
        bus_prefix,
        options,
        Some(Box::new(plant_end)),
        LOOPBACK,
        sync,
        stop,
    )?;
    Ok((link, sim_end))
}

/// Starts the link on any transport (`None`: replay only, outputs go nowhere but are counted
/// and recorded). `iface` labels the record file and the report.
pub fn start_with(
    config: &PlantConfig,
    bus_prefix: &str,
    options: &CanOptions,
    port: Option<Box<dyn Transport + Send>>,
    iface: &str,
    sync: Option<Arc<TickSync>>,
    stop: Arc<AtomicBool>,
) -> Result<CanLink> {
    let db = options.database()?;
    let bridge = new_bridge(&db, &config.can)?;
    let car = car_eps(config)?;
    if let Some(c) = &car {
        if let Some(clash) = c.profile().ids().find(|id| db.message_by_id(*id).is_some()) {
            bail!(
                "can.profile = {:?}: id 0x{clash:X} is also in the plant's DBC",
                c.profile().name
            );
        }
    }
    let replay = match &options.replay {
        Some(path) => {
            let records = candump::read_file(path)
                .with_context(|| format!("reading the replay log {}", path.display()))?;
            let l = *bridge.layout();
            let inbound: Vec<_> = l.inbound().map(|(_, m)| m).collect();
            let replay = Replay::new(records).filter(|r| {
                r.direction != Some(Direction::Tx) && inbound.iter().any(|m| m.matches(&r.frame))
            });
            if replay.is_done() {
                bail!(
                    "the replay log {} holds no inbound frame of the DBC",
                    path.display()
                );
            }
            Some(replay)
        }
        None => None,
    };
    let recorder = match &options.record {
        Some(path) => Some(Recorder::create(path, iface)?),
        None => None,
    };
    let rt = &config.runtime;
    let period_ns = rt.period_ns();
    let spec = link_spec(config);

    let lock = match (rt.grid_sync(), &sync) {
        (GridSync::Can, Some(_)) => Some(PhaseLock::new(PhaseLockConfig::new(
            period_ns,
            rt.sync_margin_us * 1000,
        ))),
        _ => None,
    };
    let sync_report = SyncReport {
        mode: if lock.is_some() { "can" } else { "free" },
        margin_us: rt.sync_margin_us,
        max_slew_us: rt.sync_max_slew_us,
        ..SyncReport::default()
    };

    let chassis_ratio = rt.chassis_ratio().max(1);
    let chassis_over_can = rt.chassis_provider() == ChassisProvider::Can;
    let live = Arc::new(LinkLive::default());
    let prefix = bus_prefix.to_string();
    let (latency, latency_writer) = latency::start(
        crate::monotonic_ns(),
        rt.report_interval_ms * 1_000_000,
        Some((prefix.clone(), live.clone())),
    )
    .context("starting the CAN latency writer")?;
    let (ready_tx, ready_rx) = sync_channel::<Result<(), String>>(1);
    let node = format!("{}-can", prefix.replace('/', "-"));
    let sink = recorder.as_ref().map(|r| r.sink());
    let parts = worker::Parts {
        bridge,
        car,
        port,
        replay,
        record: sink,
        period_ns,
        live: live.clone(),
        latency,
        tick_timer: match &sync {
            Some(_) => Some(TimerFd::new().context("creating the link's tick timer")?),
            None => None,
        },
        sync: sync.clone(),
        lock,
        sync_report,
        chassis_ratio,
        chassis_over_can,
    };
    let stop2 = stop.clone();
    // Ports are built at normal priority: a second plant on the same prefix is refused before
    // this thread could take the CPU from a running one.
    let thread = spawn_rt_after_setup(
        spec,
        move |_spec| match worker::Ports::open(&prefix, &node, chassis_over_can) {
            Ok(p) => {
                let _ = ready_tx.send(Ok(()));
                Ok(p)
            }
            Err(e) => {
                let _ = ready_tx.send(Err(format!("{e:#}")));
                Err(Box::new(Err(e.context("CAN link bus setup"))))
            }
        },
        move |ports, _status: &RtStatus| Box::new(Ok(worker::Link::new(parts, ports).run(&stop2))),
    )?;
    match ready_rx.recv() {
        Ok(Ok(())) => {}
        Ok(Err(e)) => bail!("CAN link: {e}"),
        Err(_) => bail!("CAN link thread died during setup"),
    }
    Ok(CanLink {
        iface: iface.to_string(),
        stop,
        live,
        status: thread.status.clone(),
        sync,
        link: thread,
        latency: latency_writer,
        recorder,
    })
}

/// |x| percentiles in µs of a histogram in ns: p50, p99, max.
fn us3(h: &Histogram<u64>) -> [f64; 3] {
    if h.is_empty() {
        return [0.0; 3];
    }
    [
        h.value_at_quantile(0.5) as f64 / 1e3,
        h.value_at_quantile(0.99) as f64 / 1e3,
        h.max() as f64 / 1e3,
    ]
}

/// The link thread's placement: SCHED_FIFO between the chassis and the EPAS priority, on the
/// EPAS core when the machine has it. There the EPAS's tick event wakes the link without an
/// inter-processor interrupt (a VM exit on a virtual machine), and the link runs the moment
/// the EPAS loop sleeps. Measured on this 2-vCPU VM (run --can loopback, 10 s, back to back,
/// two runs each, load ~9): EPAS compute p50 6.1/5.2 us here vs 8.1/8.8 us with the link on
/// the chassis core, p99 9.5/8.0 vs 11.8/13.8 us; tick-to-wire p50 31.8/27.0 vs 39.0/39.1 us;
/// EPAS wake-up p50 13.6/11.1 vs 17.3/15.6 us.
fn link_spec(config: &PlantConfig) -> RtSpec {
    let rt = &config.runtime;
    let prio = rt.chassis_priority + (rt.epas_priority.saturating_sub(rt.chassis_priority)) / 2;
    let cpus = std::thread::available_parallelism().map_or(1, |n| n.get());
    let core = (rt.epas_core < cpus).then_some(rt.epas_core);
    let mut spec = RtSpec::new("can-link", core, Some(prio.max(1)));
    spec.lock_memory = rt.lock_memory;
    spec.prefault_stack_bytes = rt.prefault_stack_kib as usize * 1024;
    spec
}
