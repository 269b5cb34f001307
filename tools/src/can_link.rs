//! The plant's CAN link: frames from a transport (SocketCAN, the in-memory loopback or a
//! candump replay) through [`io_can::Bridge`] onto the plant bus, and the EPAS state from the
//! plant bus back out as frames.
//!
//! # Threads
//! * `can-link`: its own iceoryx2 node and ports (built inside the thread: ports are not
//!   `Send`). SCHED_FIFO between the EPAS and the chassis priority on the chassis core when
//!   the rights allow (degrades to a normal thread like the runtime's loops). It waits for
//!   frames with a nanosecond `ppoll` timeout until its next deadline; every received frame
//!   goes through `Bridge::on_frame` and the resulting [`DriverCommand`] is written to the bus
//!   at once (so the next EPAS tick samples it). Right after each EPAS tick it encodes
//!   STEERING_STATE / RACK_STATE / PLANT_STATUS / PLANT_DIAG from the newest
//!   [`EpasStatePayload`] / [`PlantStatusPayload`] / [`ChassisStatePayload`] and sends them.
//! * `can-e2e`: non-RT; receives the end-to-end histogram of each interval (a preallocated
//!   pool of histograms circulates over two bounded channels, no allocation on the link
//!   thread) and serialises it into an HdrHistogram interval log (V2 deflate, values in ns).
//! * `can-record` (with `--record`): writes candump log lines from a bounded queue.
//! * `can-sim` (iface `loopback` through [`start`] only): a [`DriveEmulator`] on the other
//!   end of the in-memory link.
//!
//! # Finding "right after the EPAS tick"
//! The EPAS loop runs on an absolute grid (`start + k * period`) and stamps its payload with
//! its step, but its start time is not on the bus. The link learns it: while calibrating it
//! polls the EPAS topic every 50 µs and takes the earliest `t_seen - step * period` over 100
//! fresh payloads as the grid base. It then wakes at `base + k * period + 200 µs`; a payload
//! that is not there yet is re-checked every 50 µs up to half a period (counted as
//! `late_epas`). Fifty late first looks in a row (the EPAS restarted on another grid)
//! recalibrate. While no EPAS publishes, the outputs still go out every period from the
//! default payloads (PS_Mode 0 INIT), so the simulator sees PLANT_STATUS and link-lost.
//!
//! # End-to-end latency
//! The link writes the kernel receive time of the newest accepted DRIVER_TORQUE into
//! `DriverCommand::rx_time_ns`; the EPAS loop copies it into
//! `EpasStatePayload::source_rx_time_ns`. The first output frame sent from a payload with a
//! new `source_rx_time_ns` records `sent - source_rx_time_ns`: frame received to the output
//! frame carrying the tick that consumed it.

pub mod emulator;

pub use emulator::{
    DriveConfig, DriveEmulator, DriveSummary, DriveThread, FaultHandle, PlantView, TorqueSource,
};

use anyhow::{anyhow, bail, Context, Result};
use hdrhistogram::serialization::interval_log::IntervalLogWriterBuilder;
use hdrhistogram::serialization::V2DeflateSerializer;
use hdrhistogram::Histogram;
use io_can::candump::{self, CandumpWriter, Direction, Replay};
use io_can::{
    loopback_pair, monotonic_ns, realtime_ns, Bridge, BridgeConfig, BridgeStats, BusLoad, Database,
    Frame, InboundUpdate, LoopbackEnd, RxFilter, SocketCanTransport, Transport, TransportError,
    MAX_OUTPUT_FRAMES,
};
use rt_core::bus::{
    Bus, BusReader, BusWriter, ChassisStatePayload, DriverCommand, EpasStatePayload,
    PlantStatusPayload,
};
use rt_core::can_params::CanParams;
use rt_core::config::PlantConfig;
use rt_core::runtime::stats::{new_histogram, write_percentile_distribution};
use rt_core::runtime::timer::{Clock, MonotonicClock};
use rt_core::runtime::{alloc, reporter, spawn_rt, Percentiles, RtSpec, RtStatus};
use std::fs::File;
use std::io::{self, BufWriter, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc::{sync_channel, Receiver, SyncSender, TryRecvError};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::{Duration, SystemTime};

/// The `--can` value that selects the in-memory transport.
pub const LOOPBACK: &str = "loopback";
/// Frames each direction of the loopback holds.
pub const LOOPBACK_CAPACITY: usize = 4096;
/// How far after the EPAS tick (as learnt) the outputs are sent, ns.
pub const OUTPUT_OFFSET_NS: u64 = 200_000;
/// Re-check interval while waiting for an EPAS payload (and calibration poll), ns.
const RECHECK_NS: u64 = 50_000;
/// Fresh EPAS payloads sampled before the grid is locked.
const CALIBRATION_SAMPLES: u32 = 100;
/// Late first looks in a row that trigger a recalibration.
const RECALIBRATE_AFTER: u32 = 50;
/// Iterations before the allocation count starts.
const WARMUP_ITERATIONS: u64 = 500;
/// End-to-end histogram interval, ns.
const E2E_INTERVAL_NS: u64 = 1_000_000_000;
/// Histograms circulating between the link and its e2e writer.
const E2E_POOL: usize = 4;
/// Records the candump queue holds (about 4 s of a 1 kHz link each way).
const RECORD_QUEUE: usize = 16_384;

/// What the CAN side of `steerplant run` uses.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct CanOptions {
    /// `loopback` (in-memory, with a simulator emulator on the other end) or a SocketCAN
    /// interface name (`vcan0`, `can0`). With `replay` the interface only carries the outputs.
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
        None => Database::parse(io_can::DEFAULT_DBC).context("parsing the embedded DBC"),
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

/// Plant status older than this turns PS_Mode into FAULT, ns.
const PLANT_STALE_NS: u64 = 100_000_000;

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
    /// 1 once the grid of the EPAS loop is locked.
    pub locked: AtomicU64,
    /// 1 once the replay has played every record.
    pub replay_done: AtomicU64,
}

/// A running CAN link.
pub struct CanLink {
    iface: String,
    stop: Arc<AtomicBool>,
    live: Arc<LinkLive>,
    status: RtStatus,
    link: rt_core::runtime::RtThread<Result<LinkSummary>>,
    e2e: JoinHandle<io::Result<E2eLog>>,
    recorder: Option<Recorder>,
    sim: Option<DriveThread>,
}

/// Everything the link measured; `CanLink::join` returns it.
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
    /// Output deadlines at which the EPAS payload was not yet fresh at the first look.
    pub late_epas: u64,
    /// Output rounds sent without a fresh EPAS payload (no EPAS running, or it was late).
    pub stale_outputs: u64,
    /// Times the EPAS grid was (re)calibrated.
    pub calibrations: u64,
    /// End-to-end latency over the whole run, ns.
    pub e2e: Histogram<u64>,
    /// Its percentiles, ns.
    pub e2e_percentiles: Percentiles,
    /// The interval log (`.hlog`, V2 deflate, ns) of the end-to-end latency.
    pub e2e_hlog: Vec<u8>,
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
    /// The loopback's simulator emulator, when `start` ran one.
    pub sim: Option<DriveSummary>,
}

impl CanLinkReport {
    /// A human-readable summary with the end-to-end percentile table (µs), like the
    /// runtime's `summary.txt`.
    pub fn table(&self) -> String {
        let p = &self.e2e_percentiles;
        let b = &self.bridge;
        let mut s = reporter::percentile_header();
        s.push_str(&reporter::percentile_row("can", "e2e", p));
        s.push_str(&format!(
            "can {}: frames in {} out {}, bus load {:.1} % at {} bit/s; link-lost events {}; \
             crc {} counter {} (repeated {} lost {}) dlc {} unknown-id {} range {} dropped {}; \
             out clamped {} nan {} tx errors {}; rx errors {}; late EPAS {} stale outputs {} \
             calibrations {}; recorded {} (dropped {}), replayed {}; allocations {}\n",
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
            self.late_epas,
            self.stale_outputs,
            self.calibrations,
            self.recorded,
            self.record_dropped,
            self.replayed,
            self.allocations
        ));
        s
    }

    /// Writes `can.e2e.hlog`, `can.e2e.percentiles.txt` (µs) and `can.summary.txt` into `dir`.
    pub fn write_files(&self, dir: &Path) -> Result<()> {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
        let hlog = dir.join("can.e2e.hlog");
        std::fs::write(&hlog, &self.e2e_hlog)
            .with_context(|| format!("writing {}", hlog.display()))?;
        let pct = dir.join("can.e2e.percentiles.txt");
        let mut f = BufWriter::new(
            File::create(&pct).with_context(|| format!("creating {}", pct.display()))?,
        );
        write_percentile_distribution(&self.e2e, 1000.0, &mut f)?;
        f.flush()?;
        let sum = dir.join("can.summary.txt");
        std::fs::write(&sum, self.table()).with_context(|| format!("writing {}", sum.display()))?;
        Ok(())
    }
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
    /// What the real-time setup of the link thread achieved.
    pub fn rt_status(&self) -> &RtStatus {
        &self.status
    }
    /// True once a replay has played every record.
    pub fn replay_finished(&self) -> bool {
        self.live.replay_done.load(Ordering::Relaxed) != 0
    }
    /// Asks the link (and its loopback emulator) to stop.
    pub fn request_stop(&self) {
        self.stop.store(true, Ordering::Release);
    }
    /// The loopback emulator's fault hooks, when [`start`] runs one.
    pub fn sim_faults(&self) -> Option<FaultHandle> {
        self.sim.as_ref().map(|s| s.faults())
    }

    /// Waits for the link's end (set the stop flag first) and returns what it measured.
    pub fn join(self) -> Result<CanLinkReport> {
        let summary = self.link.join()?;
        let log = self
            .e2e
            .join()
            .map_err(|_| anyhow!("the CAN e2e writer panicked"))?
            .context("writing the end-to-end interval log")?;
        let (recorded, record_dropped) = match self.recorder {
            Some(r) => r.finish()?,
            None => (0, 0),
        };
        let sim = match self.sim {
            Some(s) => {
                s.stop();
                Some(s.join()?)
            }
            None => None,
        };
        let e2e_percentiles = Percentiles::of(&log.total);
        Ok(CanLinkReport {
            iface: self.iface,
            frames_in: summary.bridge.rx_frames,
            frames_out: summary.frames_out,
            bridge: summary.bridge,
            link_lost_events: summary.bridge.link_lost_events,
            bus_load: summary.bus_load,
            rx_errors: summary.rx_errors,
            late_epas: summary.late_epas,
            stale_outputs: summary.stale_outputs,
            calibrations: summary.calibrations,
            e2e: log.total,
            e2e_percentiles,
            e2e_hlog: log.hlog,
            recorded,
            record_dropped,
            replayed: summary.replayed,
            allocations: summary.allocations,
            rt_status: self.status,
            sim,
        })
    }
}

/// Starts the CAN link for `steerplant run`: `options.iface` `loopback` (with a
/// [`DriveEmulator`] running the `sine` scenario on the other end, repeated) or a SocketCAN
/// interface, and/or `options.replay`. Stops when `stop` is set.
pub fn start(
    config: &PlantConfig,
    bus_prefix: &str,
    options: &CanOptions,
    stop: Arc<AtomicBool>,
) -> Result<CanLink> {
    let db = options.database()?;
    match options.iface.as_deref() {
        Some(LOOPBACK) => {
            let (link, sim_end) = start_loopback(config, bus_prefix, options, stop.clone())?;
            let mut cfg = DriveConfig::new(TorqueSource::resolve("sine")?);
            cfg.repeat = true;
            let sim = DriveEmulator::new(&db, sim_end, cfg, LOOPBACK)?.spawn(stop)?;
            Ok(CanLink {
                sim: Some(sim),
                ..link
            })
        }
        Some(iface) => {
            let bridge = new_bridge(&db, &config.can)?;
            let ids: Vec<(u32, bool)> = bridge.inbound_ids().into_iter().flatten().collect();
            let port = SocketCanTransport::open(iface, RxFilter::Exact(&ids))
                .with_context(|| format!("opening CAN interface {iface}"))?;
            start_with(
                config,
                bus_prefix,
                options,
                Some(Box::new(port)),
                iface,
                stop,
            )
        }
        None if options.replay.is_some() => {
            start_with(config, bus_prefix, options, None, "replay", stop)
        }
        None => bail!("the CAN link needs an interface (--can IFACE|loopback) or --replay FILE"),
    }
}

/// Starts the link on an in-memory loopback and returns the simulator's end, for a
/// [`DriveEmulator`] (e.g. with fault injection) in the same process. `options.iface` is
/// ignored.
pub fn start_loopback(
    config: &PlantConfig,
    bus_prefix: &str,
    options: &CanOptions,
    stop: Arc<AtomicBool>,
) -> Result<(CanLink, LoopbackEnd)> {
    let (plant_end, sim_end) = loopback_pair(LOOPBACK_CAPACITY);
    let link = start_with(
        config,
        bus_prefix,
        options,
        Some(Box::new(plant_end)),
        LOOPBACK,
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
    stop: Arc<AtomicBool>,
) -> Result<CanLink> {
    let db = options.database()?;
    let bridge = new_bridge(&db, &config.can)?;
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
    let prio = rt.chassis_priority + (rt.epas_priority.saturating_sub(rt.chassis_priority)) / 2;
    // On the chassis core (the chassis loop is light: 100 Hz) when the machine has it.
    let cpus = std::thread::available_parallelism().map_or(1, |n| n.get());
    let core = (rt.chassis_core < cpus).then_some(rt.chassis_core);
    let mut spec = RtSpec::new("can-link", core, Some(prio.max(1)));
    spec.lock_memory = rt.lock_memory;
    spec.prefault_stack_bytes = rt.prefault_stack_kib as usize * 1024;

    let live = Arc::new(LinkLive::default());
    let (full_tx, full_rx) = sync_channel::<E2eInterval>(E2E_POOL);
    let (empty_tx, empty_rx) = sync_channel::<Box<Histogram<u64>>>(E2E_POOL);
    for _ in 0..E2E_POOL - 1 {
        empty_tx
            .send(Box::new(new_histogram()))
            .map_err(|_| anyhow!("e2e pool"))?;
    }
    let e2e = std::thread::Builder::new()
        .name("can-e2e".into())
        .spawn(move || e2e_writer(full_rx, empty_tx))?;

    let (ready_tx, ready_rx) = sync_channel::<Result<(), String>>(1);
    let prefix = bus_prefix.to_string();
    let node = format!("{}-can", prefix.replace('/', "-"));
    let sink = recorder.as_ref().map(|r| r.sink());
    let live2 = live.clone();
    let stop2 = stop.clone();
    let thread = spawn_rt(spec, move |_status: &RtStatus| -> Result<LinkSummary> {
        let ports = (|| -> Result<Ports> {
            let bus = Bus::with_node_name(&prefix, &node)?;
            Ok(Ports {
                cmd: bus.writer::<DriverCommand>()?,
                epas: bus.reader::<EpasStatePayload>()?,
                status: bus.reader::<PlantStatusPayload>()?,
                chassis: bus.reader::<ChassisStatePayload>()?,
                _bus: bus,
            })
        })();
        let ports = match ports {
            Ok(p) => {
                let _ = ready_tx.send(Ok(()));
                p
            }
            Err(e) => {
                let _ = ready_tx.send(Err(format!("{e:#}")));
                return Err(e.context("CAN link bus setup"));
            }
        };
        let link = Link::new(
            bridge, port, replay, sink, ports, period_ns, live2, full_tx, empty_rx,
        );
        link.run(&stop2)
    })?;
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
        link: thread,
        e2e,
        recorder,
        sim: None,
    })
}

fn new_bridge(db: &Database, can: &CanParams) -> Result<Bridge> {
    Bridge::new(db, &bridge_config(can)).context("building the CAN bridge ([can] and the DBC)")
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
        periods: can
            .periods_ms
            .iter()
            .map(|(name, v)| (name.clone(), ms(*v)))
            .collect(),
        max_bus_load: can.max_bus_load,
        ..BridgeConfig::default()
    }
}

// ------------------------------------------------------------------ recording

#[derive(Clone, Copy, Debug)]
struct Rec {
    t_mono_ns: u64,
    frame: Frame,
    dir: Direction,
}

/// Writes candump log lines on its own thread from a bounded, preallocated queue, so the
/// thread that hands it frames never blocks or allocates.
pub struct Recorder {
    tx: Option<SyncSender<Rec>>,
    dropped: Arc<AtomicU64>,
    handle: JoinHandle<io::Result<u64>>,
}

/// The sending side of a [`Recorder`] (`Send`, cheap to clone).
#[derive(Clone)]
pub struct RecordSink {
    tx: SyncSender<Rec>,
    dropped: Arc<AtomicU64>,
}

impl RecordSink {
    /// Queues one frame (time on CLOCK_MONOTONIC); counts it as dropped when the queue is full.
    #[inline]
    pub fn push(&self, t_mono_ns: u64, frame: &Frame, dir: Direction) {
        let r = Rec {
            t_mono_ns,
            frame: *frame,
            dir,
        };
        if self.tx.try_send(r).is_err() {
            self.dropped.fetch_add(1, Ordering::Relaxed);
        }
    }
}

impl Recorder {
    /// Creates `path` now (so that a bad path fails at start) and starts the writer thread.
    /// Lines carry `iface` and the wall-clock time of each frame.
    pub fn create(path: &Path, iface: &str) -> Result<Recorder> {
        let file = File::create(path).with_context(|| format!("creating {}", path.display()))?;
        let (tx, rx) = sync_channel::<Rec>(RECORD_QUEUE);
        let iface = iface.to_string();
        // CLOCK_REALTIME - CLOCK_MONOTONIC, fixed for the recording.
        let offset = realtime_ns().wrapping_sub(monotonic_ns());
        let handle = std::thread::Builder::new()
            .name("can-record".into())
            .spawn(move || -> io::Result<u64> {
                let mut w = CandumpWriter::new(BufWriter::new(file));
                let mut n = 0u64;
                loop {
                    match rx.try_recv() {
                        Ok(r) => {
                            w.write_dir(
                                r.t_mono_ns.wrapping_add(offset),
                                &iface,
                                &r.frame,
                                Some(r.dir),
                            )?;
                            n += 1;
                        }
                        // Polling rather than blocking: a blocked receiver would make every
                        // push a futex wake-up (a syscall) on the sender's thread.
                        Err(TryRecvError::Empty) => {
                            w.flush()?;
                            std::thread::sleep(Duration::from_millis(10));
                        }
                        Err(TryRecvError::Disconnected) => break,
                    }
                }
                w.flush()?;
                Ok(n)
            })?;
        Ok(Recorder {
            tx: Some(tx),
            dropped: Arc::new(AtomicU64::new(0)),
            handle,
        })
    }

    /// A sender for another thread.
    pub fn sink(&self) -> RecordSink {
        RecordSink {
            tx: self.tx.clone().expect("recorder not finished"),
            dropped: self.dropped.clone(),
        }
    }

    /// Closes the queue (every sink must be gone for the writer to end), waits for the writer
    /// and returns (frames written, frames dropped).
    pub fn finish(mut self) -> Result<(u64, u64)> {
        drop(self.tx.take());
        let n = self
            .handle
            .join()
            .map_err(|_| anyhow!("the record thread panicked"))?
            .context("writing the candump record")?;
        Ok((n, self.dropped.load(Ordering::Relaxed)))
    }
}

// ------------------------------------------------------------------ e2e log

type E2eInterval = (u64, u64, Box<Histogram<u64>>);

struct E2eLog {
    total: Histogram<u64>,
    hlog: Vec<u8>,
}

fn e2e_writer(
    full: Receiver<E2eInterval>,
    empty: SyncSender<Box<Histogram<u64>>>,
) -> io::Result<E2eLog> {
    let base_mono = monotonic_ns();
    let base_wall = SystemTime::now();
    let mut total = new_histogram();
    let mut hlog = Vec::new();
    let mut ser = V2DeflateSerializer::new();
    {
        let mut builder = IntervalLogWriterBuilder::new();
        builder
            .add_comment("steerplant CAN end-to-end latency (frame received -> output frame sent), values in nanoseconds")
            .with_start_time(base_wall)
            .with_base_time(base_wall)
            .with_max_value_divisor(1e6);
        let mut w = builder.begin_log_with(&mut hlog, &mut ser)?;
        loop {
            match full.try_recv() {
                Ok((start, end, mut h)) => {
                    total
                        .add(&*h)
                        .map_err(|e| io::Error::other(e.to_string()))?;
                    let s = Duration::from_nanos(start.saturating_sub(base_mono));
                    let len = Duration::from_nanos(end.saturating_sub(start));
                    w.write_histogram(&h, s, len, None)
                        .map_err(|e| io::Error::other(format!("{e:?}")))?;
                    h.reset();
                    let _ = empty.try_send(h);
                }
                Err(TryRecvError::Empty) => std::thread::sleep(Duration::from_millis(50)),
                Err(TryRecvError::Disconnected) => break,
            }
        }
    }
    Ok(E2eLog { total, hlog })
}

struct E2ePipe {
    cur: Box<Histogram<u64>>,
    start_ns: u64,
    full: SyncSender<E2eInterval>,
    empty: Receiver<Box<Histogram<u64>>>,
}

impl E2ePipe {
    #[inline]
    fn record(&mut self, v: u64) {
        self.cur.saturating_record(v.max(1));
    }

    /// Hands the interval over when it is due and a spare histogram is available (else the
    /// interval simply gets longer). No allocation.
    #[inline]
    fn maybe_handoff(&mut self, now: u64) {
        if now.saturating_sub(self.start_ns) < E2E_INTERVAL_NS {
            return;
        }
        if let Ok(next) = self.empty.try_recv() {
            let old = std::mem::replace(&mut self.cur, next);
            let _ = self.full.try_send((self.start_ns, now, old));
            self.start_ns = now;
        }
    }

    fn finish(mut self, now: u64) {
        if !self.cur.is_empty() {
            let h = std::mem::replace(
                &mut self.cur,
                Box::new(Histogram::new(1).expect("1 sigfig")),
            );
            let _ = self.full.send((self.start_ns, now, h));
        }
    }
}

// ------------------------------------------------------------------ the link

struct Ports {
    cmd: BusWriter<DriverCommand>,
    epas: BusReader<EpasStatePayload>,
    status: BusReader<PlantStatusPayload>,
    chassis: BusReader<ChassisStatePayload>,
    _bus: Bus,
}

struct LinkSummary {
    bridge: BridgeStats,
    bus_load: BusLoad,
    frames_out: u64,
    rx_errors: u64,
    late_epas: u64,
    stale_outputs: u64,
    calibrations: u64,
    replayed: u64,
    allocations: u64,
}

/// Where the EPAS loop's grid is believed to be.
#[derive(Clone, Copy, Debug)]
enum Grid {
    /// Learning it: the earliest `seen - step * period` so far and how many samples.
    Calibrating { min: u64, samples: u32 },
    /// Base time of EPAS step 0 (when its payload can first be seen).
    Locked { base: u64 },
}

struct Link {
    bridge: Bridge,
    port: Option<Box<dyn Transport + Send>>,
    port_closed: bool,
    replay: Option<Replay>,
    replay_t0: u64,
    record: Option<RecordSink>,
    ports: Ports,
    period: u64,
    live: Arc<LinkLive>,
    e2e: E2ePipe,
    out: [Frame; MAX_OUTPUT_FRAMES],
    counter_sig: Option<io_can::SignalDesc>,
    alive: u8,
    grid: Grid,
    misses_in_row: u32,
    last_epas_seq: u64,
    last_epas_step: u64,
    last_fresh_ns: u64,
    last_output_ns: u64,
    last_e2e_rx: u64,
    last_status_seq: u64,
    last_status_ns: u64,
    frames_out: u64,
    rx_errors: u64,
    late_epas: u64,
    stale_outputs: u64,
    calibrations: u64,
    replayed: u64,
    clock: MonotonicClock,
}

impl Link {
    #[allow(clippy::too_many_arguments)]
    fn new(
        bridge: Bridge,
        port: Option<Box<dyn Transport + Send>>,
        replay: Option<Replay>,
        record: Option<RecordSink>,
        ports: Ports,
        period: u64,
        live: Arc<LinkLive>,
        full: SyncSender<E2eInterval>,
        empty: Receiver<Box<Histogram<u64>>>,
    ) -> Link {
        let counter_sig = bridge.layout().driver.msg.e2e.map(|e| e.counter);
        let now = monotonic_ns();
        Link {
            bridge,
            port,
            port_closed: false,
            replay,
            replay_t0: now,
            record,
            ports,
            period,
            live,
            e2e: E2ePipe {
                cur: Box::new(new_histogram()),
                start_ns: now,
                full,
                empty,
            },
            out: [Frame::default(); MAX_OUTPUT_FRAMES],
            counter_sig,
            alive: 0,
            grid: Grid::Calibrating {
                min: u64::MAX,
                samples: 0,
            },
            misses_in_row: 0,
            last_epas_seq: 0,
            last_epas_step: 0,
            last_fresh_ns: 0,
            last_output_ns: now,
            last_e2e_rx: 0,
            last_status_seq: 0,
            last_status_ns: 0,
            frames_out: 0,
            rx_errors: 0,
            late_epas: 0,
            stale_outputs: 0,
            calibrations: 1,
            replayed: 0,
            clock: MonotonicClock,
        }
    }

    fn run(mut self, stop: &AtomicBool) -> Result<LinkSummary> {
        let mut iterations = 0u64;
        let mut alloc_base = None;
        let mut next = monotonic_ns() + self.period;
        let mut first_look = true;
        while !stop.load(Ordering::Acquire) {
            self.service_until(next);
            let now = monotonic_ns();
            self.publish_command(now);
            let fresh = self.check_epas(now);
            let epas_active = self.last_fresh_ns != 0
                && now.saturating_sub(self.last_fresh_ns) < 20 * self.period;
            next = match self.grid {
                Grid::Calibrating { .. } => {
                    if fresh {
                        self.send_outputs(now);
                    } else if now.saturating_sub(self.last_output_ns) >= 2 * self.period {
                        self.stale_outputs += 1;
                        self.send_outputs(now);
                    }
                    if epas_active {
                        now + RECHECK_NS
                    } else {
                        now + self.period
                    }
                }
                Grid::Locked { base } => {
                    let deadline = self.deadline_at_or_before(base, now);
                    if fresh {
                        self.misses_in_row = 0;
                        self.send_outputs(now);
                        first_look = true;
                        self.deadline_after(base, now)
                    } else {
                        if first_look {
                            self.late_epas += 1;
                            self.misses_in_row += 1;
                            first_look = false;
                        }
                        if self.misses_in_row >= RECALIBRATE_AFTER {
                            self.recalibrate();
                            first_look = true;
                            now + RECHECK_NS
                        } else if epas_active && now < deadline + self.period / 2 {
                            now + RECHECK_NS
                        } else {
                            // Give up on this tick: send what we have, wait for the next.
                            self.stale_outputs += 1;
                            self.send_outputs(now);
                            first_look = true;
                            self.deadline_after(base, now)
                        }
                    }
                }
            };
            self.e2e.maybe_handoff(now);
            self.update_live();
            iterations += 1;
            if iterations == WARMUP_ITERATIONS {
                alloc_base = Some(alloc::thread_allocations());
            }
        }
        let allocations = alloc_base.map_or(0, |b| alloc::thread_allocations() - b);
        self.update_live();
        let now = monotonic_ns();
        let summary = LinkSummary {
            bridge: *self.bridge.stats(),
            bus_load: self.bridge.bus_load().clone(),
            frames_out: self.frames_out,
            rx_errors: self.rx_errors,
            late_epas: self.late_epas,
            stale_outputs: self.stale_outputs,
            calibrations: self.calibrations,
            replayed: self.replayed,
            allocations,
        };
        self.e2e.finish(now);
        Ok(summary)
    }

    fn recalibrate(&mut self) {
        self.grid = Grid::Calibrating {
            min: u64::MAX,
            samples: 0,
        };
        self.misses_in_row = 0;
        self.calibrations += 1;
        self.live.locked.store(0, Ordering::Relaxed);
    }

    /// The output deadline of the current period: the latest `base + k P + offset <= now`.
    fn deadline_at_or_before(&self, base: u64, now: u64) -> u64 {
        let first = base + OUTPUT_OFFSET_NS;
        if now < first {
            return first;
        }
        first + (now - first) / self.period * self.period
    }

    /// The first output deadline after `now`.
    fn deadline_after(&self, base: u64, now: u64) -> u64 {
        let first = base + OUTPUT_OFFSET_NS;
        if now < first {
            return first;
        }
        first + ((now - first) / self.period + 1) * self.period
    }

    /// Receives frames (and plays replay records) until `until`; each batch is handed to the
    /// bridge and the resulting command written at once.
    fn service_until(&mut self, until: u64) {
        loop {
            let now = monotonic_ns();
            if now >= until {
                return;
            }
            let mut wake = until;
            if let Some(r) = &mut self.replay {
                if let Some(off) = r.next_offset_ns() {
                    wake = wake.min(self.replay_t0 + off);
                }
            }
            let mut got = self.play_replay(now);
            match self.port.as_mut() {
                Some(port) if !self.port_closed => {
                    let wait = if got { 0 } else { wake.saturating_sub(now) };
                    match port.recv_timeout(Duration::from_nanos(wait)) {
                        Ok(Some(rx)) => {
                            self.on_rx(&rx.frame, rx.timestamp_ns);
                            got = true;
                            // Drain whatever else is waiting before writing the command.
                            for _ in 0..64 {
                                let Some(port) = self.port.as_mut() else {
                                    break;
                                };
                                match port.try_recv() {
                                    Ok(Some(rx)) => self.on_rx(&rx.frame, rx.timestamp_ns),
                                    Ok(None) => break,
                                    Err(e) => {
                                        self.on_rx_error(&e);
                                        break;
                                    }
                                }
                            }
                        }
                        Ok(None) => {}
                        Err(e) => {
                            self.on_rx_error(&e);
                            if !got {
                                self.clock.sleep_until_ns(wake);
                            }
                        }
                    }
                }
                _ => {
                    if !got {
                        self.clock.sleep_until_ns(wake);
                    }
                }
            }
            if got {
                self.publish_command(monotonic_ns());
            }
        }
    }

    fn on_rx_error(&mut self, e: &TransportError) {
        self.rx_errors += 1;
        if matches!(e, TransportError::Closed) {
            self.port_closed = true;
        }
    }

    /// Injects the replay records due now; true when any was.
    fn play_replay(&mut self, now: u64) -> bool {
        let Some(r) = self.replay.as_mut() else {
            return false;
        };
        let elapsed = now.saturating_sub(self.replay_t0);
        let mut any = false;
        let mut buf = [Frame::default(); 16];
        let mut n = 0;
        while n < buf.len() {
            match r.due(elapsed) {
                Some(rec) => {
                    buf[n] = rec.frame;
                    n += 1;
                }
                None => break,
            }
        }
        if r.is_done() {
            self.live.replay_done.store(1, Ordering::Relaxed);
        }
        for f in &buf[..n] {
            self.replayed += 1;
            self.on_rx(f, now);
            any = true;
        }
        any
    }

    #[inline]
    fn on_rx(&mut self, f: &Frame, t: u64) {
        if let Some(r) = &self.record {
            r.push(t, f, Direction::Rx);
        }
        if let Some(InboundUpdate::DriverTorque { .. }) = self.bridge.on_frame(f, t) {
            if let Some(c) = self.counter_sig {
                self.alive = c.raw_bits(&f.data) as u8;
            }
        }
    }

    #[inline]
    fn publish_command(&mut self, now: u64) {
        let inp = self.bridge.poll(now);
        self.ports.cmd.publish(DriverCommand {
            // The newest EPAS step seen: never ahead of the step that samples the command.
            step: self.last_epas_step,
            seq: 0,
            steering_torque: inp.driver_torque_nm,
            external_request: inp.adas_torque_nm,
            vehicle_speed_override: inp.speed_override_mps.unwrap_or(0.0),
            external_enable: u8::from(inp.adas_enabled),
            speed_override_valid: u8::from(inp.speed_override_mps.is_some()),
            alive: self.alive,
            link_lost: u8::from(inp.link_lost),
            can_faults: inp.can_faults,
            _pad: [0; 2],
            rx_time_ns: self.bridge.last_driver_rx_ns().unwrap_or(0),
        });
    }

    /// True when a new EPAS payload is on the bus (and feeds the calibration).
    fn check_epas(&mut self, now: u64) -> bool {
        let e = self.ports.epas.read();
        if e.seq == 0 || e.seq == self.last_epas_seq {
            return false;
        }
        self.last_epas_seq = e.seq;
        self.last_epas_step = e.step;
        self.last_fresh_ns = now;
        let candidate = now.saturating_sub(e.step.saturating_mul(self.period));
        match &mut self.grid {
            Grid::Calibrating { min, samples } => {
                *min = (*min).min(candidate);
                *samples += 1;
                if *samples >= CALIBRATION_SAMPLES {
                    self.grid = Grid::Locked { base: *min };
                    self.live.locked.store(1, Ordering::Relaxed);
                }
            }
            Grid::Locked { base } => {
                // Seen earlier than believed possible: the grid is earlier than learnt.
                if candidate < *base {
                    *base = candidate;
                }
            }
        }
        true
    }

    fn send_outputs(&mut self, now: u64) {
        let epas = self.ports.epas.read();
        let status = self.ports.status.read();
        let chassis = self.ports.chassis.read();
        if status.seq != self.last_status_seq {
            self.last_status_seq = status.seq;
            self.last_status_ns = now;
        }
        let mut m = if status.seq == 0 {
            mode::INIT
        } else if now.saturating_sub(self.last_status_ns) > PLANT_STALE_NS {
            mode::FAULT
        } else {
            status.mode.min(15) as u8
        };
        if self.replay.is_some() && m == mode::RUN {
            m = mode::REPLAY;
        }
        let outputs = io_can::PlantOutputs {
            swa_rad: epas.swa,
            swa_rate_rad_s: epas.swa_rate,
            rack_position_m: epas.rack_position,
            rack_force_n: if chassis.seq != 0 {
                chassis.tie_rod_force
            } else {
                epas.rack_force
            },
            mode: m,
            plant_faults: (status.fault_bits & 0xFFFF) as u16,
            overruns: status.epas_overruns.saturating_add(status.chassis_overruns),
        };
        let n = self.bridge.encode_outputs(&outputs, now, &mut self.out);
        self.last_output_ns = now;
        if n == 0 {
            return;
        }
        for i in 0..n {
            let f = self.out[i];
            let ok = match self.port.as_mut() {
                Some(p) if !self.port_closed => p.send(&f).is_ok(),
                Some(_) => false,
                None => true, // replay without an interface: the outputs go nowhere
            };
            let t = monotonic_ns();
            if ok {
                self.frames_out += 1;
                if let Some(r) = &self.record {
                    r.push(t, &f, Direction::Tx);
                }
                if epas.source_rx_time_ns != 0 && epas.source_rx_time_ns > self.last_e2e_rx {
                    self.last_e2e_rx = epas.source_rx_time_ns;
                    self.e2e.record(t.saturating_sub(epas.source_rx_time_ns));
                    self.live.e2e_samples.fetch_add(1, Ordering::Relaxed);
                }
            } else {
                self.bridge.note_tx_error();
            }
        }
    }

    fn update_live(&self) {
        let s = self.bridge.stats();
        let l = &self.live;
        l.frames_in.store(s.rx_frames, Ordering::Relaxed);
        l.frames_out.store(self.frames_out, Ordering::Relaxed);
        l.link_lost
            .store(u64::from(self.bridge.link_lost()), Ordering::Relaxed);
        l.link_lost_events
            .store(s.link_lost_events, Ordering::Relaxed);
        l.crc_errors.store(s.crc_errors, Ordering::Relaxed);
        l.dropped.store(s.dropped, Ordering::Relaxed);
    }
}
