//! The gateway thread: reads the plant's blackboards, publishes them on zenoh at a fixed rate,
//! and (only when commands are accepted) writes remote driver commands to the bus.
//!
//! It is an ordinary thread (SCHED_OTHER, never real-time) that inherits the caller's CPU mask
//! (`steerplant run` keeps main off the EPAS core first), as do the zenoh runtime's threads it
//! starts. It touches the RT loops only through the lock-free blackboards: reading one never
//! makes its writer wait, and the driver-command writer is the same one-writer blackboard the
//! CAN link uses. It may allocate, block on the network or be descheduled: the loops do not
//! notice.

use crate::codec::{
    ChassisStateV1, DriverCommandV1, EpasStateV1, GatewayStatusV1, RemoteDriverState, StatusV1,
};
use crate::config::SessionConfig;
use crate::keys::{Keys, PrefixError};
use crate::remote_driver::RemoteDriver;
use crate::tuning::TuningForwarder;
use rt_core::bus::{
    Bus, BusError, BusReader, BusWriter, ChassisStatePayload, DriverCommand, EpasStatePayload,
    PlantStatusPayload,
};
use rt_core::config::PlantConfig;
use rt_core::runtime::timer::monotonic_now_ns;
use serde::Serialize;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{mpsc, Arc};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};
use zenoh::bytes::Encoding;
use zenoh::handlers::FifoChannelHandler;
use zenoh::pubsub::{Publisher, Subscriber};
use zenoh::qos::CongestionControl;
use zenoh::sample::Sample;
use zenoh::{Session, Wait};

/// The default publish rate, Hz: the chassis' rate, ten EPAS steps per sample.
pub const DEFAULT_RATE_HZ: f64 = 100.0;
/// The highest publish rate, Hz: the EPAS rate; faster would repeat samples.
pub const MAX_RATE_HZ: f64 = 1000.0;
/// How often the bus command is rewritten while commands are accepted (the fade's resolution
/// and what keeps the plant's driver-stale fault off), ns.
const COMMAND_PERIOD: Duration = Duration::from_millis(5);
/// The longest sleep between looks at the stop flag.
const STOP_POLL: Duration = Duration::from_millis(50);

/// What the gateway is asked to do.
#[derive(Debug)]
pub struct GatewayOptions {
    /// The plant's bus prefix (also the second chunk of every key).
    pub bus_prefix: String,
    /// The zenoh session's configuration (`--zenoh [CONFIG]`).
    pub session: SessionConfig,
    /// Publish rate, Hz (`--zenoh-rate`).
    pub rate_hz: f64,
    /// Subscribe to commands and write the driver commands to the bus
    /// (`--zenoh-accept-commands`).
    pub accept_commands: bool,
    /// The plant's configuration: parameter changes are checked against its ranges.
    pub plant_config: PlantConfig,
}

/// Why the gateway did not start.
#[derive(Debug, thiserror::Error)]
pub enum GatewayError {
    #[error(transparent)]
    Prefix(#[from] PrefixError),
    #[error("--zenoh-rate {0} Hz: must be above 0 and at most {MAX_RATE_HZ} Hz (the EPAS rate)")]
    Rate(f64),
    #[error("zenoh gateway, plant bus: {0}")]
    Bus(#[from] BusError),
    #[error("zenoh gateway: {what} ({session}): {detail}")]
    Zenoh {
        what: String,
        session: String,
        detail: String,
    },
    #[error("zenoh gateway: the thread ended during set-up")]
    Thread,
    #[error("zenoh gateway: starting the tuning thread: {0}")]
    TuningThread(String),
}

/// What the gateway did, returned by [`Gateway::join`].
#[derive(Debug, Clone, Default, Serialize)]
pub struct GatewayReport {
    /// The session configuration in words.
    pub session: String,
    pub key_base: String,
    pub rate_hz: f64,
    pub accept_commands: bool,
    pub epas_samples: u64,
    pub chassis_samples: u64,
    pub status_samples: u64,
    pub put_errors: u64,
    pub driver_commands_accepted: u64,
    pub driver_commands_rejected: u64,
    pub param_changes_accepted: u64,
    pub param_changes_rejected: u64,
    pub last_rejection: Option<String>,
    pub link_lost_events: u64,
    /// Bus driver commands written (at receipt and every 5 ms).
    pub bus_commands: u64,
}

impl GatewayReport {
    /// One line for the run's summary.
    pub fn summary_line(&self) -> String {
        format!(
            "zenoh gateway ({}) on {}/*: published {} epas, {} chassis, {} status samples at {} \
             Hz ({} put errors); commands {}{}",
            self.session,
            self.key_base,
            self.epas_samples,
            self.chassis_samples,
            self.status_samples,
            self.rate_hz,
            self.put_errors,
            if self.accept_commands {
                format!(
                    "accepted: {} driver commands ({} refused), {} parameter changes ({} refused), \
                     {} timeouts",
                    self.driver_commands_accepted,
                    self.driver_commands_rejected,
                    self.param_changes_accepted,
                    self.param_changes_rejected,
                    self.link_lost_events
                )
            } else {
                "not accepted (--zenoh-accept-commands)".into()
            },
            match &self.last_rejection {
                Some(r) => format!("; last refused: {r}"),
                None => String::new(),
            }
        )
    }
}

/// The running gateway.
pub struct Gateway {
    thread: JoinHandle<GatewayReport>,
    stop: Arc<AtomicBool>,
}

impl Gateway {
    /// Starts the gateway thread and waits until its bus ports and zenoh session are up (an
    /// endpoint in use, a bad prefix or a second driver-command writer fail here).
    pub fn start(opts: GatewayOptions) -> Result<Gateway, GatewayError> {
        let keys = Keys::new(&opts.bus_prefix)?;
        if !(opts.rate_hz > 0.0 && opts.rate_hz <= MAX_RATE_HZ) {
            return Err(GatewayError::Rate(opts.rate_hz));
        }
        let stop = Arc::new(AtomicBool::new(false));
        let (ready_tx, ready_rx) = mpsc::channel();
        let stop_t = stop.clone();
        let thread = std::thread::Builder::new()
            .name("zenoh-gateway".into())
            .spawn(move || match Worker::open(opts, keys) {
                Ok(w) => {
                    let _ = ready_tx.send(Ok(()));
                    w.run(&stop_t)
                }
                Err(e) => {
                    let _ = ready_tx.send(Err(e));
                    GatewayReport::default()
                }
            })
            .map_err(|_| GatewayError::Thread)?;
        match ready_rx.recv() {
            Ok(Ok(())) => Ok(Gateway { thread, stop }),
            Ok(Err(e)) => {
                let _ = thread.join();
                Err(e)
            }
            Err(_) => Err(GatewayError::Thread),
        }
    }

    /// Stops the gateway, closes its session and returns its report.
    pub fn join(self) -> GatewayReport {
        self.stop.store(true, Ordering::Release);
        self.thread.join().unwrap_or_default()
    }
}

struct Worker {
    report: GatewayReport,
    keys: Keys,
    epas_r: BusReader<EpasStatePayload>,
    chassis_r: BusReader<ChassisStatePayload>,
    status_r: BusReader<PlantStatusPayload>,
    cmd_w: Option<BusWriter<DriverCommand>>,
    epas_p: Publisher<'static>,
    chassis_p: Publisher<'static>,
    status_p: Publisher<'static>,
    commands: Option<Subscriber<FifoChannelHandler<Sample>>>,
    param_result_p: Publisher<'static>,
    tuning: Option<TuningForwarder>,
    remote: RemoteDriver,
    last_epas_step: u64,
    last_seq: [u64; 3],
    session: Session,
    _bus: Bus,
}

impl Worker {
    fn open(opts: GatewayOptions, keys: Keys) -> Result<Worker, GatewayError> {
        let bus = Bus::with_node_name(
            &opts.bus_prefix,
            &format!("{}-zenoh", opts.bus_prefix.replace('/', "-")),
        )?;
        // The one writer of the driver command: refused at once when the CAN link (or another
        // gateway) already writes it.
        let cmd_w = opts
            .accept_commands
            .then(|| bus.writer::<DriverCommand>())
            .transpose()?;
        let words = opts.session.words.clone();
        let zerr = |what: &str| {
            let (what, words) = (what.to_string(), words.clone());
            move |e: zenoh::Error| GatewayError::Zenoh {
                what,
                session: words,
                detail: e.to_string(),
            }
        };
        let session = zenoh::open(opts.session.config)
            .wait()
            .map_err(zerr("opening the session (is the endpoint in use?)"))?;
        let publisher = |key: String| {
            session
                .declare_publisher(key)
                .encoding(Encoding::APPLICATION_JSON)
                // A slow or gone subscriber drops samples; it never holds the gateway up.
                .congestion_control(CongestionControl::Drop)
                .wait()
                .map_err(zerr("declaring a publisher"))
        };
        let epas_p = publisher(keys.epas_state())?;
        let chassis_p = publisher(keys.chassis_state())?;
        let status_p = publisher(keys.status())?;
        let param_result_p = publisher(keys.param_result())?;
        let tuning = opts
            .accept_commands
            .then(|| TuningForwarder::start(&opts.bus_prefix, opts.plant_config.clone()))
            .transpose()
            .map_err(|e| GatewayError::TuningThread(e.to_string()))?;
        let commands = if opts.accept_commands {
            Some(
                session
                    .declare_subscriber(format!("{}/cmd/*", keys.base()))
                    .wait()
                    .map_err(zerr("subscribing to commands"))?,
            )
        } else {
            None
        };
        Ok(Worker {
            report: GatewayReport {
                session: words,
                key_base: keys.base().to_string(),
                rate_hz: opts.rate_hz,
                accept_commands: opts.accept_commands,
                ..GatewayReport::default()
            },
            keys,
            epas_r: bus.reader()?,
            chassis_r: bus.reader()?,
            status_r: bus.reader()?,
            cmd_w,
            epas_p,
            chassis_p,
            status_p,
            commands,
            param_result_p,
            tuning,
            remote: RemoteDriver::default(),
            last_epas_step: 0,
            last_seq: [0; 3],
            session,
            _bus: bus,
        })
    }

    fn run(mut self, stop: &AtomicBool) -> GatewayReport {
        let period = Duration::from_secs_f64(1.0 / self.report.rate_hz);
        let mut next_pub = Instant::now();
        let mut next_cmd = Instant::now();
        while !stop.load(Ordering::Acquire) {
            let now = Instant::now();
            if now >= next_pub {
                self.publish_states();
                next_pub = (next_pub + period).max(now);
            }
            if self.cmd_w.is_some() && now >= next_cmd {
                self.write_command();
                next_cmd = (next_cmd + COMMAND_PERIOD).max(now);
            }
            let mut deadline = next_pub.min(now + STOP_POLL);
            if self.cmd_w.is_some() {
                deadline = deadline.min(next_cmd);
            }
            match &self.commands {
                Some(sub) => match sub.recv_deadline(deadline) {
                    Ok(Some(sample)) => self.on_command(&sample),
                    Ok(None) => {}
                    // The session is gone (closed under us): nothing more to receive.
                    Err(_) => std::thread::sleep(deadline.saturating_duration_since(now)),
                },
                None => std::thread::sleep(deadline.saturating_duration_since(now)),
            }
            self.take_param_results();
        }
        if self.cmd_w.is_some() {
            // Leave zero torque behind, flagged lost: whoever reads the bus next sees no driver.
            let cmd = DriverCommand {
                step: self.last_epas_step,
                link_lost: 1,
                road_friction: 1.0,
                ..DriverCommand::default()
            };
            if let Some(w) = self.cmd_w.as_mut() {
                w.publish(cmd);
            }
        }
        self.report.link_lost_events = self.remote.link_lost_events();
        // Waits for a submit in flight, then the last answers.
        drop(self.tuning.take());
        let report = self.report.clone();
        let _ = self.session.close().wait();
        report
    }

    fn put<T: Serialize>(report: &mut GatewayReport, p: &Publisher<'static>, v: &T) -> bool {
        let text = serde_json::to_string(v).expect("state payloads serialise");
        let ok = p.put(text).wait().is_ok();
        if !ok {
            report.put_errors += 1;
        }
        ok
    }

    fn publish_states(&mut self) {
        let e = self.epas_r.read();
        self.last_epas_step = self.last_epas_step.max(e.step);
        if e.seq != 0 && e.seq != self.last_seq[0] {
            self.last_seq[0] = e.seq;
            let v = EpasStateV1::from_bus(&e, monotonic_now_ns());
            if Self::put(&mut self.report, &self.epas_p, &v) {
                self.report.epas_samples += 1;
            }
        }
        let c = self.chassis_r.read();
        if c.seq != 0 && c.seq != self.last_seq[1] {
            self.last_seq[1] = c.seq;
            let v = ChassisStateV1::from_bus(&c, monotonic_now_ns());
            if Self::put(&mut self.report, &self.chassis_p, &v) {
                self.report.chassis_samples += 1;
            }
        }
        let s = self.status_r.read();
        if s.seq != 0 && s.seq != self.last_seq[2] {
            self.last_seq[2] = s.seq;
            let v = StatusV1::from_bus(&s, self.gateway_status(), monotonic_now_ns());
            if Self::put(&mut self.report, &self.status_p, &v) {
                self.report.status_samples += 1;
            }
        }
    }

    fn gateway_status(&mut self) -> GatewayStatusV1 {
        let remote_driver = if self.cmd_w.is_some() {
            self.remote.state(monotonic_now_ns())
        } else {
            RemoteDriverState::Off
        };
        let r = &self.report;
        GatewayStatusV1 {
            accept_commands: r.accept_commands,
            remote_driver,
            driver_commands_accepted: r.driver_commands_accepted,
            driver_commands_rejected: r.driver_commands_rejected,
            param_changes_accepted: r.param_changes_accepted,
            param_changes_rejected: r.param_changes_rejected,
            last_rejection: r.last_rejection.clone(),
            link_lost_events: self.remote.link_lost_events(),
            rate_hz: r.rate_hz,
        }
    }

    fn write_command(&mut self) {
        let mut cmd = self.remote.command(monotonic_now_ns());
        // The newest EPAS step seen: never ahead of the step that samples the command.
        cmd.step = self.last_epas_step.max(self.epas_r.read().step);
        if let Some(w) = self.cmd_w.as_mut() {
            w.publish(cmd);
            self.report.bus_commands += 1;
        }
    }

    /// The plant's answers to forwarded parameter changes: counted and published.
    fn take_param_results(&mut self) {
        while let Some(r) = self.tuning.as_ref().and_then(TuningForwarder::try_result) {
            if r.applied {
                self.report.param_changes_accepted += 1;
            } else {
                self.report.param_changes_rejected += 1;
                let why = r.error.clone().unwrap_or_default();
                self.reject(format!(
                    "{}: request {}: {why}",
                    self.keys.param_command(),
                    r.request
                ));
            }
            Self::put(&mut self.report, &self.param_result_p, &r);
        }
    }

    fn reject(&mut self, why: String) {
        self.report.last_rejection = Some(why);
    }

    fn on_command(&mut self, sample: &Sample) {
        let key = sample.key_expr().as_str().to_string();
        let payload = sample.payload().to_bytes();
        if key == self.keys.driver_command() {
            match DriverCommandV1::decode(&key, &payload) {
                Ok(c) => {
                    self.remote.on_command(c, monotonic_now_ns());
                    self.report.driver_commands_accepted += 1;
                    // At once, not at the next 5 ms round: the remote path's latency.
                    self.write_command();
                }
                Err(e) => {
                    self.report.driver_commands_rejected += 1;
                    self.reject(e.to_string());
                }
            }
        } else if key == self.keys.param_command() {
            let queued = match self.tuning.as_mut() {
                Some(t) => t.submit(&key, &payload),
                None => Err(format!("{key}: commands are not accepted")),
            };
            if let Err(e) = queued {
                self.report.param_changes_rejected += 1;
                self.reject(e);
            }
        } else {
            self.reject(format!(
                "{key}: not a command key (known: {}, {})",
                self.keys.driver_command(),
                self.keys.param_command()
            ));
        }
    }
}
