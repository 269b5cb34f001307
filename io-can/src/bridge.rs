//! The bridge between CAN frames and the plant: a pure state machine.
//!
//! It owns no transport, no clock and no thread: the caller hands it frames with their
//! (CLOCK_MONOTONIC) receive time, calls [`Bridge::poll`] at each EPAS tick to sample the
//! latest inputs (with the link-lost timeout applied), and [`Bridge::encode_outputs`] right
//! after the tick to get the frames that are due. After [`Bridge::new`] nothing allocates,
//! nothing locks, nothing panics, whatever the frames contain.

use std::time::Duration;

use crate::codec::{Database, DbcError, PackStatus, SignalDesc};
use crate::e2e::{E2e, E2eCheck};
use crate::frame::Frame;
use crate::layout::{names, Layout, MsgLayout, Scaled};

/// PS_CanFaults bits.
pub mod fault {
    /// No valid DRIVER_TORQUE within the link timeout (state).
    pub const LINK_LOST: u16 = 1 << 0;
    /// A frame failed its CRC since the last PLANT_STATUS (event).
    pub const CRC_ERROR: u16 = 1 << 1;
    /// An alive counter repeated or jumped (event).
    pub const COUNTER_ERROR: u16 = 1 << 2;
    /// A frame had the wrong data length (event).
    pub const DLC_ERROR: u16 = 1 << 3;
    /// A frame with an unconfigured id arrived (event).
    pub const UNKNOWN_ID: u16 = 1 << 4;
    /// An inbound value was outside its DBC range and was clamped (event).
    pub const RANGE_ERROR: u16 = 1 << 5;
    /// ADAS_REQUEST was received and then stopped for longer than its timeout (state).
    pub const ADAS_STALE: u16 = 1 << 6;
    /// VEHICLE_SPEED was received and then stopped for longer than its timeout (state).
    pub const SPEED_STALE: u16 = 1 << 7;
    /// An outbound value was out of range or NaN and was clamped (event).
    pub const OUTPUT_CLAMPED: u16 = 1 << 8;
    /// The transport failed to send a frame (event, reported by the caller).
    pub const TX_ERROR: u16 = 1 << 9;
    /// RACK_LOAD was received and then stopped for longer than its timeout (state).
    pub const RACK_LOAD_STALE: u16 = 1 << 10;
    /// ROAD_FRICTION was received and then stopped for longer than its timeout (state).
    pub const FRICTION_STALE: u16 = 1 << 11;
    /// Bits that describe a current state rather than an event.
    pub const STATE_BITS: u16 =
        LINK_LOST | ADAS_STALE | SPEED_STALE | RACK_LOAD_STALE | FRICTION_STALE;
}

/// Timing and limits of the bridge.
#[derive(Clone, Debug, PartialEq)]
pub struct BridgeConfig {
    /// Bus bitrate; `None` = the DBC's `Baudrate` attribute, else 1 Mbit/s.
    pub bitrate: Option<u32>,
    /// No valid DRIVER_TORQUE for this long raises link-lost (default 50 ms).
    pub link_timeout: Duration,
    /// After link-lost the last driver torque fades linearly to zero over this (default 100 ms).
    pub fade_time: Duration,
    /// ADAS_REQUEST older than this is ignored (default 100 ms).
    pub adas_timeout: Duration,
    /// VEHICLE_SPEED older than this is ignored (default 100 ms).
    pub speed_timeout: Duration,
    /// RACK_LOAD older than this is no fresh rack load (default 30 ms).
    pub rack_load_timeout: Duration,
    /// ROAD_FRICTION older than this is ignored (default 100 ms).
    pub friction_timeout: Duration,
    /// Per-message period overrides by message name (default: the DBC's GenMsgCycleTime).
    /// Inbound periods only enter the bus-load figure; outbound ones set the send rate.
    pub periods: Vec<(String, Duration)>,
    /// Refuse a configuration whose worst-case bus load exceeds this (default 0.8).
    pub max_bus_load: f64,
    /// An output is sent at the first `encode_outputs` call at or after its due time minus
    /// this slack (capped at half its period), so that a tick a little early does not skip a
    /// frame. Default 0.5 ms: half the 1 kHz EPAS tick.
    pub tx_slack: Duration,
}

impl Default for BridgeConfig {
    fn default() -> Self {
        BridgeConfig {
            bitrate: None,
            link_timeout: Duration::from_millis(50),
            fade_time: Duration::from_millis(100),
            adas_timeout: Duration::from_millis(100),
            speed_timeout: Duration::from_millis(100),
            rack_load_timeout: Duration::from_millis(30),
            friction_timeout: Duration::from_millis(100),
            periods: Vec::new(),
            max_bus_load: 0.8,
            tx_slack: Duration::from_micros(500),
        }
    }
}

/// Why a bridge could not be built.
#[derive(Debug, thiserror::Error)]
pub enum BridgeError {
    /// The DBC lacks something the bridge needs.
    #[error(transparent)]
    Dbc(#[from] DbcError),
    /// The configured rates overload the bus.
    #[error("bus load {:.1} % at {bitrate} bit/s exceeds the {:.0} % limit ({detail})", .load * 100.0, .limit * 100.0)]
    BusLoad {
        /// Worst-case load, 0..
        load: f64,
        /// The limit.
        limit: f64,
        /// Bitrate used.
        bitrate: u32,
        /// Per-message contributions.
        detail: String,
    },
    /// A configuration value is unusable.
    #[error("bridge configuration: {0}")]
    Config(String),
}

/// Worst-case length in bits of a classic data frame with `dlc` bytes, including the
/// maximum number of stuff bits, the end of frame and the 3-bit interframe space
/// (Davis et al., "CAN schedulability analysis: refuted, revisited and revised", 2007):
/// standard `8 n + 47 + floor((34 + 8 n - 1) / 4)`, extended `8 n + 67 + floor((54 + 8 n - 1) / 4)`.
/// 135 bits for an 8-byte standard frame.
pub fn worst_case_frame_bits(dlc: u8, extended: bool) -> u32 {
    let n = u32::from(dlc.min(8));
    if extended {
        8 * n + 67 + (54 + 8 * n - 1) / 4
    } else {
        8 * n + 47 + (34 + 8 * n - 1) / 4
    }
}

/// Bus load implied by the configured rates.
#[derive(Clone, Debug, PartialEq)]
pub struct BusLoad {
    /// Bitrate used, bit/s.
    pub bitrate: u32,
    /// Total worst-case load (fraction of the bus time).
    pub total: f64,
    /// (message, period, load) for each configured message.
    pub messages: Vec<(String, Duration, f64)>,
}

impl BusLoad {
    fn detail(&self) -> String {
        self.messages
            .iter()
            .map(|(n, p, l)| format!("{n} every {:?}: {:.1} %", p, l * 100.0))
            .collect::<Vec<_>>()
            .join(", ")
    }
}

/// What an accepted inbound frame changed.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum InboundUpdate {
    /// New driver torque (Nm, clamped to the DBC range).
    DriverTorque {
        /// Nm.
        torque_nm: f64,
    },
    /// New external torque request.
    AdasRequest {
        /// Nm, handwheel-equivalent.
        torque_nm: f64,
        /// Request active.
        enabled: bool,
    },
    /// New speed override (None when the sender marks it invalid).
    VehicleSpeed {
        /// m/s.
        speed_mps: Option<f64>,
    },
    /// New rack load from the simulator's vehicle model (N, clamped to the DBC range).
    RackLoad {
        /// Tie-rod force along the rack, N (positive opposes positive rack motion).
        force_n: f64,
    },
    /// New road friction (None when the sender marks it invalid).
    RoadFriction {
        /// Scale on the tyres' friction coefficient (1 = the configured road).
        friction: Option<f64>,
    },
}

/// Why an inbound frame was dropped.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Reject {
    /// Not a configured inbound id.
    UnknownId,
    /// Wrong data length.
    Dlc,
    /// CRC mismatch.
    Crc,
    /// Alive counter did not advance (stale, repeated frame).
    RepeatedCounter,
}

/// The inputs the plant samples at its tick.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct PlantInputs {
    /// Driver's steering-wheel torque, Nm (faded towards zero while link-lost).
    pub driver_torque_nm: f64,
    /// External torque request, Nm handwheel-equivalent (0 when disabled or stale).
    pub adas_torque_nm: f64,
    /// The external request is active and fresh.
    pub adas_enabled: bool,
    /// Vehicle-speed override, m/s, when valid and fresh.
    pub speed_override_mps: Option<f64>,
    /// The newest RACK_LOAD, when fresh (within the rack-load timeout).
    pub rack_load: Option<RackLoadSample>,
    /// Road-friction scale, when valid and fresh.
    pub road_friction: Option<f64>,
    /// Link-lost state.
    pub link_lost: bool,
    /// Current PS_CanFaults bits (state bits and events not yet reported).
    pub can_faults: u16,
}

/// A RACK_LOAD value with its receive time.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct RackLoadSample {
    /// Tie-rod force along the rack, N (positive opposes positive rack motion).
    pub force_n: f64,
    /// Receive time (CLOCK_MONOTONIC), ns.
    pub rx_ns: u64,
}

/// The plant values the bridge sends; the runtime maps its model outputs into this.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct PlantOutputs {
    /// Steering-wheel angle, rad (positive = left).
    pub swa_rad: f64,
    /// Steering-wheel angular rate, rad/s.
    pub swa_rate_rad_s: f64,
    /// Rack position, m (positive = left turn).
    pub rack_position_m: f64,
    /// Rack (tie-rod) force, N.
    pub rack_force_n: f64,
    /// Rack velocity, m/s (positive = towards a left turn).
    pub rack_velocity_mps: f64,
    /// The chassis step (macro-step boundary) of the state (sent modulo its field).
    pub macro_step: u64,
    /// Plant mode (PS_Mode: 0 INIT, 1 RUN, 2 DEGRADED, 3 FAULT, 4 REPLAY).
    pub mode: u8,
    /// Plant fault bits (PS_PlantFaults).
    pub plant_faults: u16,
    /// RT overruns so far (sent modulo 2^16).
    pub overruns: u64,
}

/// Counters of everything the bridge saw. Never reset; all saturating-free u64.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize))]
pub struct BridgeStats {
    /// Frames handed to `on_frame`.
    pub rx_frames: u64,
    /// Frames accepted.
    pub rx_accepted: u64,
    /// CRC mismatches (dropped).
    pub crc_errors: u64,
    /// Counter errors: repeated (dropped) plus jumps (accepted).
    pub counter_errors: u64,
    /// Repeated counters (dropped).
    pub repeated_frames: u64,
    /// Frames missing according to counter jumps.
    pub lost_frames: u64,
    /// Wrong data length (dropped).
    pub dlc_errors: u64,
    /// Unconfigured ids (dropped).
    pub unknown_ids: u64,
    /// Inbound values outside their range (clamped, frame accepted).
    pub range_errors: u64,
    /// Transitions into link-lost.
    pub link_lost_events: u64,
    /// Frames dropped (CRC, DLC, unknown id, repeated counter).
    pub dropped: u64,
    /// Frames produced by `encode_outputs`.
    pub tx_frames: u64,
    /// Send failures reported through `note_tx_error`.
    pub tx_errors: u64,
    /// RACK_LOAD frames accepted.
    pub rack_load_frames: u64,
    /// ROAD_FRICTION frames accepted.
    pub friction_frames: u64,
    /// Outbound values clamped (out of range).
    pub out_clamped: u64,
    /// Outbound NaN values (sent as 0).
    pub out_nan: u64,
}
impl BridgeStats {
    /// The counters PLANT_DIAG carries, in its signal order: link-lost events, CRC, counter,
    /// DLC, unknown-id and range errors, dropped frames.
    pub fn diag_counters(&self) -> [u64; 7] {
        [
            self.link_lost_events,
            self.crc_errors,
            self.counter_errors,
            self.dlc_errors,
            self.unknown_ids,
            self.range_errors,
            self.dropped,
        ]
    }

    /// These counters with the PLANT_DIAG ones replaced by `c` (in [`Self::diag_counters`]'s
    /// order), e.g. to rebase them on a PLANT_DIAG seen earlier.
    pub fn with_diag_counters(mut self, c: [u64; 7]) -> Self {
        [
            self.link_lost_events,
            self.crc_errors,
            self.counter_errors,
            self.dlc_errors,
            self.unknown_ids,
            self.range_errors,
            self.dropped,
        ] = c;
        self
    }
}

/// Which inbound message a frame is.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Inbound {
    Driver,
    Adas,
    Speed,
    RackLoad,
    Friction,
}

#[derive(Clone, Copy, Debug, Default)]
struct InState {
    last_counter: Option<u8>,
    last_rx_ns: Option<u64>,
    stale: bool,
}

#[derive(Clone, Copy, Debug, Default)]
struct OutState {
    period_ns: u64,
    slack_ns: u64,
    next_due_ns: Option<u64>,
    counter: u8,
}

const OUT_STEERING: usize = 0;
const OUT_RACK: usize = 1;
const OUT_STATUS: usize = 2;
const OUT_DIAG: usize = 3;
/// Most frames one `encode_outputs` call can produce.
pub const MAX_OUTPUT_FRAMES: usize = 4;
/// Inbound messages the bridge knows (DRIVER_TORQUE, ADAS_REQUEST, VEHICLE_SPEED, RACK_LOAD,
/// ROAD_FRICTION).
pub const MAX_INBOUND: usize = 5;

/// The CAN bridge state machine.
#[derive(Clone, Debug)]
pub struct Bridge {
    layout: Layout,
    bus_load: BusLoad,
    link_timeout_ns: u64,
    fade_ns: u64,
    adas_timeout_ns: u64,
    speed_timeout_ns: u64,
    rack_load_timeout_ns: u64,
    friction_timeout_ns: u64,
    start_ns: Option<u64>,
    driver: InState,
    adas: InState,
    speed: InState,
    rack_load: InState,
    friction: InState,
    rack_load_n: f64,
    friction_value: Option<f64>,
    driver_torque_nm: f64,
    torque_at_loss_nm: f64,
    adas_torque_nm: f64,
    adas_enabled: bool,
    speed_mps: Option<f64>,
    link_lost: bool,
    events: u16,
    stats: BridgeStats,
    out: [OutState; MAX_OUTPUT_FRAMES],
}

fn ns(d: Duration) -> u64 {
    u64::try_from(d.as_nanos()).unwrap_or(u64::MAX)
}

impl Bridge {
    /// Builds the bridge from a parsed DBC; refuses a bus load above `cfg.max_bus_load`.
    pub fn new(db: &Database, cfg: &BridgeConfig) -> Result<Bridge, BridgeError> {
        let layout = Layout::from_db(db)?;
        for (name, _) in &cfg.periods {
            if db.message(name).is_none() {
                return Err(BridgeError::Config(format!(
                    "period given for message {name}, which the DBC does not define"
                )));
            }
        }
        let bitrate = cfg.bitrate.or(db.bitrate).unwrap_or(1_000_000);
        if bitrate == 0 {
            return Err(BridgeError::Config("bitrate must be positive".into()));
        }
        let period_of = |name: &str| -> Result<Duration, BridgeError> {
            if let Some((_, p)) = cfg.periods.iter().find(|(n, _)| n == name) {
                if p.is_zero() {
                    return Err(BridgeError::Config(format!(
                        "period of {name} must be positive"
                    )));
                }
                return Ok(*p);
            }
            match db.message(name).and_then(|m| m.cycle_time_ms) {
                Some(ms) if ms > 0.0 && ms.is_finite() => Ok(Duration::from_secs_f64(ms / 1000.0)),
                _ => Err(BridgeError::Dbc(db.error(
                    name,
                    None,
                    "no positive GenMsgCycleTime and no configured period",
                ))),
            }
        };
        let mut messages = Vec::new();
        let mut total = 0.0;
        let mut out = [OutState::default(); MAX_OUTPUT_FRAMES];
        let all: Vec<(&str, MsgLayout)> = layout.inbound().chain(layout.outbound()).collect();
        for (name, m) in all {
            let p = period_of(name)?;
            let load = f64::from(worst_case_frame_bits(m.dlc, m.extended))
                / (f64::from(bitrate) * p.as_secs_f64());
            total += load;
            messages.push((name.to_owned(), p, load));
            let slot = match name {
                names::STEERING_STATE => Some(OUT_STEERING),
                names::RACK_STATE => Some(OUT_RACK),
                names::PLANT_STATUS => Some(OUT_STATUS),
                names::PLANT_DIAG => Some(OUT_DIAG),
                _ => None,
            };
            if let Some(i) = slot {
                out[i].period_ns = ns(p);
                out[i].slack_ns = ns(cfg.tx_slack).min(ns(p) / 2);
            }
        }
        let bus_load = BusLoad {
            bitrate,
            total,
            messages,
        };
        if !(cfg.max_bus_load.is_finite() && total <= cfg.max_bus_load) {
            return Err(BridgeError::BusLoad {
                load: total,
                limit: cfg.max_bus_load,
                bitrate,
                detail: bus_load.detail(),
            });
        }
        Ok(Bridge {
            layout,
            bus_load,
            link_timeout_ns: ns(cfg.link_timeout),
            fade_ns: ns(cfg.fade_time),
            adas_timeout_ns: ns(cfg.adas_timeout),
            speed_timeout_ns: ns(cfg.speed_timeout),
            rack_load_timeout_ns: ns(cfg.rack_load_timeout),
            friction_timeout_ns: ns(cfg.friction_timeout),
            start_ns: None,
            driver: InState::default(),
            adas: InState::default(),
            speed: InState::default(),
            rack_load: InState::default(),
            friction: InState::default(),
            rack_load_n: 0.0,
            friction_value: None,
            driver_torque_nm: 0.0,
            torque_at_loss_nm: 0.0,
            adas_torque_nm: 0.0,
            adas_enabled: false,
            speed_mps: None,
            link_lost: false,
            events: 0,
            stats: BridgeStats::default(),
            out,
        })
    }

    /// The roles found in the DBC.
    pub fn layout(&self) -> &Layout {
        &self.layout
    }

    /// The worst-case bus load of the configuration.
    pub fn bus_load(&self) -> &BusLoad {
        &self.bus_load
    }

    /// Everything counted so far.
    pub fn stats(&self) -> &BridgeStats {
        &self.stats
    }

    /// Inbound ids (id, extended): what the transport's kernel filter should pass.
    pub fn inbound_ids(&self) -> [Option<(u32, bool)>; MAX_INBOUND] {
        let mut ids = [None; MAX_INBOUND];
        for (slot, (_, m)) in ids.iter_mut().zip(self.layout.inbound()) {
            *slot = Some((m.id, m.extended));
        }
        ids
    }

    /// The newest accepted RACK_LOAD, fresh or not (None before the first).
    pub fn last_rack_load(&self) -> Option<RackLoadSample> {
        self.rack_load.last_rx_ns.map(|rx_ns| RackLoadSample {
            force_n: self.rack_load_n,
            rx_ns,
        })
    }

    /// The newest RACK_LOAD when it is fresh at `now_ns` (within the rack-load timeout).
    /// Pure: unlike [`Bridge::poll`] it changes no state.
    pub fn rack_load_at(&self, now_ns: u64) -> Option<RackLoadSample> {
        self.last_rack_load()
            .filter(|s| now_ns.saturating_sub(s.rx_ns) <= self.rack_load_timeout_ns)
    }

    /// Receive time of the last accepted DRIVER_TORQUE (for end-to-end latency).
    pub fn last_driver_rx_ns(&self) -> Option<u64> {
        self.driver.last_rx_ns
    }

    /// The link-lost state as of the last `poll`.
    pub fn link_lost(&self) -> bool {
        self.link_lost
    }

    /// The caller could not send a frame: counted and flagged in PLANT_STATUS.
    pub fn note_tx_error(&mut self) {
        self.stats.tx_errors += 1;
        self.events |= fault::TX_ERROR;
    }

    fn touch(&mut self, now_ns: u64) {
        if self.start_ns.is_none() {
            self.start_ns = Some(now_ns);
        }
    }

    fn reject(&mut self, r: Reject) -> Result<InboundUpdate, Reject> {
        self.stats.dropped += 1;
        match r {
            Reject::UnknownId => {
                self.stats.unknown_ids += 1;
                self.events |= fault::UNKNOWN_ID;
            }
            Reject::Dlc => {
                self.stats.dlc_errors += 1;
                self.events |= fault::DLC_ERROR;
            }
            Reject::Crc => {
                self.stats.crc_errors += 1;
                self.events |= fault::CRC_ERROR;
            }
            Reject::RepeatedCounter => {
                self.stats.counter_errors += 1;
                self.stats.repeated_frames += 1;
                self.events |= fault::COUNTER_ERROR;
            }
        }
        Err(r)
    }

    /// Validates DLC, CRC and counter of `st`'s message; Ok when the frame may be used.
    fn check(
        msg: &MsgLayout,
        st: &mut InState,
        f: &Frame,
        stats: &mut BridgeStats,
        events: &mut u16,
    ) -> Result<(), Reject> {
        if f.dlc != msg.dlc {
            return Err(Reject::Dlc);
        }
        if let Some(e2e) = msg.e2e {
            let c = match e2e.check(f) {
                E2eCheck::Ok(c) => c,
                E2eCheck::BadCrc => return Err(Reject::Crc),
            };
            Self::counter(&e2e, st, c, stats, events)?;
        }
        Ok(())
    }

    fn counter(
        e2e: &E2e,
        st: &mut InState,
        c: u8,
        stats: &mut BridgeStats,
        events: &mut u16,
    ) -> Result<(), Reject> {
        if let Some(last) = st.last_counter {
            match e2e.delta(last, c) {
                0 => return Err(Reject::RepeatedCounter),
                1 => {}
                d => {
                    stats.counter_errors += 1;
                    stats.lost_frames += u64::from(d - 1);
                    *events |= fault::COUNTER_ERROR;
                }
            }
        }
        st.last_counter = Some(c);
        Ok(())
    }

    fn value(&mut self, s: &Scaled, data: &[u8; 8]) -> f64 {
        let d = s.sig.decode(data);
        if !d.in_range {
            self.stats.range_errors += 1;
            self.events |= fault::RANGE_ERROR;
        }
        d.clamped(&s.sig) * s.si
    }

    /// Handles one received frame (received at `now_ns`, CLOCK_MONOTONIC). Returns the
    /// update it caused, or why it was dropped; every error is counted.
    pub fn on_frame_verdict(&mut self, f: &Frame, now_ns: u64) -> Result<InboundUpdate, Reject> {
        self.touch(now_ns);
        self.stats.rx_frames += 1;
        let l = self.layout;
        let (which, msg, st) = if l.driver.msg.matches(f) {
            (Inbound::Driver, l.driver.msg, &mut self.driver)
        } else if let Some(a) = l.adas.filter(|a| a.msg.matches(f)) {
            (Inbound::Adas, a.msg, &mut self.adas)
        } else if let Some(s) = l.speed.filter(|s| s.msg.matches(f)) {
            (Inbound::Speed, s.msg, &mut self.speed)
        } else if let Some(r) = l.rack_load.filter(|r| r.msg.matches(f)) {
            (Inbound::RackLoad, r.msg, &mut self.rack_load)
        } else if let Some(r) = l.friction.filter(|r| r.msg.matches(f)) {
            (Inbound::Friction, r.msg, &mut self.friction)
        } else {
            return self.reject(Reject::UnknownId);
        };
        if let Err(r) = Self::check(&msg, st, f, &mut self.stats, &mut self.events) {
            return self.reject(r);
        }
        self.stats.rx_accepted += 1;
        let upd = match (which, l.adas, l.speed, l.rack_load, l.friction) {
            (Inbound::RackLoad, _, _, Some(r), _) => {
                let force_n = self.value(&r.force, &f.data);
                self.rack_load.last_rx_ns = Some(now_ns);
                self.rack_load.stale = false;
                self.rack_load_n = force_n;
                self.stats.rack_load_frames += 1;
                InboundUpdate::RackLoad { force_n }
            }
            (Inbound::Friction, _, _, _, Some(r)) => {
                // An invalid value is not a value: no range check on it.
                let valid = r.valid.raw_bits(&f.data) != 0;
                let friction = valid.then(|| self.value(&r.friction, &f.data));
                self.friction.last_rx_ns = Some(now_ns);
                self.friction.stale = false;
                self.friction_value = friction;
                self.stats.friction_frames += 1;
                InboundUpdate::RoadFriction { friction }
            }
            (Inbound::Adas, Some(a), _, _, _) => {
                let t = self.value(&a.torque, &f.data);
                let en = a.enable.raw_bits(&f.data) != 0;
                self.adas.last_rx_ns = Some(now_ns);
                self.adas.stale = false;
                self.adas_torque_nm = t;
                self.adas_enabled = en;
                InboundUpdate::AdasRequest {
                    torque_nm: t,
                    enabled: en,
                }
            }
            (Inbound::Speed, _, Some(s), _, _) => {
                let v = self.value(&s.speed, &f.data);
                let valid = s.valid.raw_bits(&f.data) != 0;
                self.speed.last_rx_ns = Some(now_ns);
                self.speed.stale = false;
                self.speed_mps = valid.then_some(v);
                InboundUpdate::VehicleSpeed {
                    speed_mps: self.speed_mps,
                }
            }
            _ => {
                let t = self.value(&l.driver.torque, &f.data);
                self.driver.last_rx_ns = Some(now_ns);
                self.driver_torque_nm = t;
                self.link_lost = false;
                InboundUpdate::DriverTorque { torque_nm: t }
            }
        };
        Ok(upd)
    }

    /// [`Bridge::on_frame_verdict`] without the reason for a drop.
    pub fn on_frame(&mut self, f: &Frame, now_ns: u64) -> Option<InboundUpdate> {
        self.on_frame_verdict(f, now_ns).ok()
    }

    fn stale(st: &mut InState, now: u64, timeout: u64) -> bool {
        match st.last_rx_ns {
            Some(t) if now.saturating_sub(t) > timeout => {
                st.stale = true;
                st.last_counter = None;
                true
            }
            _ => st.stale,
        }
    }

    /// Applies the timeouts at `now_ns` and returns the inputs the plant should use now.
    pub fn poll(&mut self, now_ns: u64) -> PlantInputs {
        self.touch(now_ns);
        let since =
            now_ns.saturating_sub(self.driver.last_rx_ns.or(self.start_ns).unwrap_or(now_ns));
        let driver_torque_nm = if since > self.link_timeout_ns {
            if !self.link_lost {
                self.link_lost = true;
                self.stats.link_lost_events += 1;
                self.torque_at_loss_nm = if self.driver.last_rx_ns.is_some() {
                    self.driver_torque_nm
                } else {
                    0.0
                };
                self.driver.last_counter = None;
            }
            let t = since - self.link_timeout_ns;
            let k = if self.fade_ns == 0 {
                0.0
            } else {
                (1.0 - t as f64 / self.fade_ns as f64).clamp(0.0, 1.0)
            };
            self.torque_at_loss_nm * k
        } else {
            self.driver_torque_nm
        };
        let adas_stale = Self::stale(&mut self.adas, now_ns, self.adas_timeout_ns);
        let speed_stale = Self::stale(&mut self.speed, now_ns, self.speed_timeout_ns);
        let rack_load_stale = Self::stale(&mut self.rack_load, now_ns, self.rack_load_timeout_ns);
        let friction_stale = Self::stale(&mut self.friction, now_ns, self.friction_timeout_ns);
        let adas_on = self.adas_enabled && !adas_stale && self.adas.last_rx_ns.is_some();
        PlantInputs {
            driver_torque_nm,
            adas_torque_nm: if adas_on { self.adas_torque_nm } else { 0.0 },
            adas_enabled: adas_on,
            speed_override_mps: if speed_stale { None } else { self.speed_mps },
            rack_load: if rack_load_stale {
                None
            } else {
                self.last_rack_load()
            },
            road_friction: if friction_stale {
                None
            } else {
                self.friction_value
            },
            link_lost: self.link_lost,
            can_faults: self.can_faults(),
        }
    }

    /// PS_CanFaults as it would be sent now.
    pub fn can_faults(&self) -> u16 {
        let mut f = self.events & !fault::STATE_BITS;
        if self.link_lost {
            f |= fault::LINK_LOST;
        }
        if self.adas.stale {
            f |= fault::ADAS_STALE;
        }
        if self.speed.stale {
            f |= fault::SPEED_STALE;
        }
        if self.rack_load.stale {
            f |= fault::RACK_LOAD_STALE;
        }
        if self.friction.stale {
            f |= fault::FRICTION_STALE;
        }
        f
    }

    fn due(&self, i: usize, now: u64) -> bool {
        let o = &self.out[i];
        match o.next_due_ns {
            None => true,
            // A tick that comes a little early still sends.
            Some(d) => now.saturating_add(o.slack_ns) >= d,
        }
    }

    fn sent(&mut self, i: usize, now: u64) {
        let o = &mut self.out[i];
        let next = o
            .next_due_ns
            .map(|d| d.saturating_add(o.period_ns))
            .filter(|&d| d > now)
            .unwrap_or(now.saturating_add(o.period_ns));
        o.next_due_ns = Some(next);
        o.counter = o.counter.wrapping_add(1);
    }

    fn put(&mut self, s: &Scaled, data: &mut [u8; 8], si_value: f64) {
        let v = si_value / s.si;
        match s.sig.encode(data, v) {
            PackStatus::Exact => {}
            PackStatus::Clamped => {
                self.stats.out_clamped += 1;
                self.events |= fault::OUTPUT_CLAMPED;
            }
            PackStatus::NotANumber => {
                self.stats.out_nan += 1;
                self.events |= fault::OUTPUT_CLAMPED;
            }
        }
    }

    fn seal(&mut self, msg: &MsgLayout, i: usize, mut f: Frame) -> Frame {
        if let Some(e2e) = msg.e2e {
            let c = (u16::from(self.out[i].counter) % e2e.modulus()) as u8;
            e2e.seal(&mut f, c);
        }
        f
    }

    fn raw(sig: &SignalDesc, data: &mut [u8; 8], v: u64) {
        sig.set_raw_bits(data, v);
    }

    /// Writes the output frames due at `now_ns` into `out` (in priority order: STEERING_STATE,
    /// RACK_STATE, PLANT_STATUS, PLANT_DIAG) and returns how many. A frame that does not fit
    /// into `out` stays due for the next call. Alive counters advance per frame sent.
    pub fn encode_outputs(&mut self, o: &PlantOutputs, now_ns: u64, out: &mut [Frame]) -> usize {
        self.touch(now_ns);
        let l = self.layout;
        let mut n = 0;
        if let Some(s) = l.steering {
            if n < out.len() && self.due(OUT_STEERING, now_ns) {
                let mut f = s.msg.blank();
                self.put(&s.swa, &mut f.data, o.swa_rad);
                self.put(&s.rate, &mut f.data, o.swa_rate_rad_s);
                out[n] = self.seal(&s.msg, OUT_STEERING, f);
                self.sent(OUT_STEERING, now_ns);
                n += 1;
            }
        }
        if let Some(r) = l.rack {
            if n < out.len() && self.due(OUT_RACK, now_ns) {
                let mut f = r.msg.blank();
                self.put(&r.position, &mut f.data, o.rack_position_m);
                self.put(&r.force, &mut f.data, o.rack_force_n);
                if let Some(v) = &r.velocity {
                    self.put(v, &mut f.data, o.rack_velocity_mps);
                }
                if let Some(m) = &r.macro_step {
                    Self::raw(m, &mut f.data, o.macro_step);
                }
                out[n] = self.seal(&r.msg, OUT_RACK, f);
                self.sent(OUT_RACK, now_ns);
                n += 1;
            }
        }
        if let Some(s) = l.status {
            if n < out.len() && self.due(OUT_STATUS, now_ns) {
                let mut f = s.msg.blank();
                Self::raw(&s.mode, &mut f.data, u64::from(o.mode));
                Self::raw(&s.can_faults, &mut f.data, u64::from(self.can_faults()));
                Self::raw(&s.plant_faults, &mut f.data, u64::from(o.plant_faults));
                Self::raw(&s.overruns, &mut f.data, o.overruns);
                out[n] = self.seal(&s.msg, OUT_STATUS, f);
                self.sent(OUT_STATUS, now_ns);
                // Events have been reported once: clear them.
                self.events &= fault::STATE_BITS;
                n += 1;
            }
        }
        if let Some(d) = l.diag {
            if n < out.len() && self.due(OUT_DIAG, now_ns) {
                let mut f = d.msg.blank();
                let signals = [
                    &d.link_lost,
                    &d.crc,
                    &d.counter,
                    &d.dlc,
                    &d.unknown,
                    &d.range,
                    &d.dropped,
                ];
                for (signal, value) in signals.into_iter().zip(self.stats.diag_counters()) {
                    Self::raw(signal, &mut f.data, value);
                }
                out[n] = self.seal(&d.msg, OUT_DIAG, f);
                self.sent(OUT_DIAG, now_ns);
                n += 1;
            }
        }
        self.stats.tx_frames += n as u64;
        n
    }
}
