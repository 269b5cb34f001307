//! The simulator side of the link: [`DriveEmulator`] sends DRIVER_TORQUE at 1 kHz from a
//! scenario (sine, chirp, step, a scenario file, or a CSV of `time_s,torque_nm[,speed_kmh]`),
//! VEHICLE_SPEED (and ADAS_REQUEST when the scenario has an external request) every 10 ms,
//! receives the plant's frames and keeps a [`PlantView`] of them. What `steerplant drive`
//! runs over SocketCAN, and what tests and the soak helper run over the loopback.
//!
//! In vehicle-model mode ([`DriveConfig::vehicle`], the plant with `runtime.chassis = "can"`)
//! it also runs the simulator's vehicle model ([`VehicleModel`]) and sends RACK_LOAD; with a
//! [`FrictionProfile`] it sends ROAD_FRICTION every 10 ms.
//!
//! Fault injection from another thread goes through a [`FaultHandle`]: cut the torque stream
//! for a while, corrupt CRCs, jump the alive counter, send a wrong DLC, a burst of unknown
//! ids, or an out-of-range torque; on the rack-load stream: pause it, corrupt CRCs, jump its
//! counter, send out-of-range forces.

use super::ecu::{Ecu, EcuStats};
use super::vehicle::{FrictionProfile, VehicleModel, VehicleStats};
use anyhow::{bail, Context, Result};
use io_can::candump::Direction;
use io_can::link::RecordSink;
use io_can::{
    fault, monotonic_ns, Database, DriverEncoder, Frame, PlantDecoder, PlantMessage, Transport,
};
use rt_core::runtime::timer::PeriodicTimer;
use rt_core::runtime::{spawn_rt, RtSpec, RtThread};
use rt_core::scenario::Scenario;
use std::sync::atomic::{AtomicBool, AtomicI64, AtomicU32, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

/// Where the driver's torque comes from.
#[derive(Clone, Debug, PartialEq)]
pub enum TorqueSource {
    /// A scenario (embedded name or TOML file).
    Scenario(Scenario),
    /// A CSV of `time_s,torque_nm[,speed_kmh]`, linearly interpolated, held after its end.
    Csv {
        /// File name.
        name: String,
        /// (t, torque, speed km/h or NaN).
        points: Vec<(f64, f64, f64)>,
    },
    /// A pure sine of the driver's torque at a constant speed, with a constant lane-keeping
    /// request when `lane_keep_nm` is given (the soak's source: periodic, so a fault-free
    /// period is the reference for the next).
    Sine {
        /// Name for status lines.
        name: String,
        /// s.
        period_s: f64,
        /// Nm.
        amplitude_nm: f64,
        /// km/h.
        speed_kmh: f64,
        /// The external request, Nm, held active.
        lane_keep_nm: Option<f64>,
    },
}

/// One instant of the source.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct SourceSample {
    /// Nm.
    pub torque_nm: f64,
    /// m/s, when the source gives a speed.
    pub speed_mps: Option<f64>,
    /// External request (Nm, enabled), when the source has one.
    pub adas: Option<(f64, bool)>,
}

impl TorqueSource {
    /// `NAME` (sine, chirp, step), a scenario `.toml` file, or a `.csv` file.
    pub fn resolve(name_or_file: &str) -> Result<TorqueSource> {
        if name_or_file.ends_with(".csv") {
            let text = std::fs::read_to_string(name_or_file)
                .with_context(|| format!("reading {name_or_file}"))?;
            return Self::from_csv(name_or_file, &text);
        }
        Ok(TorqueSource::Scenario(
            Scenario::resolve(name_or_file).map_err(|e| anyhow::anyhow!("{e}"))?,
        ))
    }

    /// Parses `time_s,torque_nm[,speed_kmh]` lines (a non-numeric first line is a header;
    /// `#` starts a comment). Times must increase.
    pub fn from_csv(name: &str, text: &str) -> Result<TorqueSource> {
        let mut points = Vec::new();
        for (i, line) in text.lines().enumerate() {
            let l = line.split('#').next().unwrap_or("").trim();
            if l.is_empty() {
                continue;
            }
            let cols: Vec<&str> = l.split(',').map(str::trim).collect();
            let nums: Result<Vec<f64>, _> = cols.iter().map(|c| c.parse::<f64>()).collect();
            let nums = match nums {
                Ok(n) => n,
                Err(_) if points.is_empty() && i == 0 => continue, // header
                Err(_) => bail!("{name} line {}: not numbers: {line:?}", i + 1),
            };
            if nums.len() < 2 || nums.len() > 3 || nums.iter().any(|v| !v.is_finite()) {
                bail!(
                    "{name} line {}: want time_s,torque_nm[,speed_kmh], got {line:?}",
                    i + 1
                );
            }
            if let Some(&(t, _, _)) = points.last() {
                if nums[0] <= t {
                    bail!("{name} line {}: time does not increase", i + 1);
                }
            }
            points.push((nums[0], nums[1], nums.get(2).copied().unwrap_or(f64::NAN)));
        }
        if points.is_empty() {
            bail!("{name}: no samples");
        }
        Ok(TorqueSource::Csv {
            name: name.to_string(),
            points,
        })
    }

    /// Name for status lines.
    pub fn name(&self) -> &str {
        match self {
            TorqueSource::Scenario(s) => &s.name,
            TorqueSource::Csv { name, .. } | TorqueSource::Sine { name, .. } => name,
        }
    }

    /// Length, s.
    pub fn duration_s(&self) -> f64 {
        match self {
            TorqueSource::Scenario(s) => s.duration_s,
            TorqueSource::Csv { points, .. } => points.last().map_or(0.0, |p| p.0),
            TorqueSource::Sine { period_s, .. } => *period_s,
        }
    }

    /// The inputs at `t` (s). No allocation.
    pub fn sample(&self, t: f64) -> SourceSample {
        match self {
            TorqueSource::Scenario(s) => {
                let d = s.sample(t);
                SourceSample {
                    torque_nm: d.steering_torque,
                    speed_mps: Some(d.vehicle_speed),
                    adas: s
                        .external_request
                        .map(|_| (d.external_request, d.external_enable)),
                }
            }
            TorqueSource::Csv { points, .. } => {
                let i = points.partition_point(|p| p.0 <= t);
                let (torque, speed) = if i == 0 {
                    (points[0].1, points[0].2)
                } else if i >= points.len() {
                    let p = points[points.len() - 1];
                    (p.1, p.2)
                } else {
                    let (a, b) = (points[i - 1], points[i]);
                    let k = (t - a.0) / (b.0 - a.0);
                    let speed = if a.2.is_nan() || b.2.is_nan() {
                        a.2
                    } else {
                        a.2 + k * (b.2 - a.2)
                    };
                    (a.1 + k * (b.1 - a.1), speed)
                };
                SourceSample {
                    torque_nm: torque,
                    speed_mps: (!speed.is_nan()).then_some(speed / 3.6),
                    adas: None,
                }
            }
            TorqueSource::Sine {
                period_s,
                amplitude_nm,
                speed_kmh,
                lane_keep_nm,
                ..
            } => SourceSample {
                torque_nm: amplitude_nm * (std::f64::consts::TAU * t / period_s).sin(),
                speed_mps: Some(speed_kmh / 3.6),
                adas: lane_keep_nm.map(|nm| (nm, true)),
            },
        }
    }
}

/// How the emulator runs.
#[derive(Clone, Debug)]
pub struct DriveConfig {
    /// The torque source.
    pub source: TorqueSource,
    /// Stop after this long (`None`: the source's duration, or forever when `repeat`).
    pub duration: Option<Duration>,
    /// Start the source over at its end.
    pub repeat: bool,
    /// Send VEHICLE_SPEED when the source gives a speed.
    pub send_speed: bool,
    /// DRIVER_TORQUE period (the DBC's 1 ms).
    pub torque_period: Duration,
    /// VEHICLE_SPEED and ADAS_REQUEST period.
    pub slow_period: Duration,
    /// A scheduled torque cut: (at, for), from the emulator's start.
    pub cut: Option<(Duration, Duration)>,
    /// Call the status callback this often.
    pub status_every: Duration,
    /// Vehicle-model mode: the simulator's own chassis, RACK_LOAD sent (plant with
    /// `runtime.chassis = "can"`).
    pub vehicle: Option<VehicleModel>,
    /// Longest time without a RACK_LOAD in vehicle-model mode: the last force is sent again
    /// (a simulator sends at its rate even while the plant's frames pause).
    pub rack_load_keepalive: Duration,
    /// ROAD_FRICTION to send (every `slow_period`), in the source's time.
    pub friction: Option<FrictionProfile>,
    /// Hold the source at its start (zero torque) until PLANT_STATUS reports a running plant:
    /// runs that start at different times then see the same inputs from the plant's start.
    pub start_with_plant: bool,
    /// Record a [`TraceSample`] every tick once the source runs.
    pub trace: bool,
    /// Play this car profile's lane-keeping ECU ([`Ecu`]): the source's external request goes
    /// out as the car's torque request at the car's rate, instead of ADAS_REQUEST.
    pub ecu: Option<&'static io_can::profile::CarProfile>,
    /// Send the simulator's own frames (DRIVER_TORQUE, VEHICLE_SPEED, ROAD_FRICTION,
    /// ADAS_REQUEST); off for an ECU alone beside another simulator on the bus.
    pub send_simulator: bool,
}

/// One tick of a traced drive: what the simulator saw.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct TraceSample {
    /// Source time, s.
    pub t_s: f64,
    /// SS_SWA, rad.
    pub swa_rad: f64,
    /// RS_Force, N.
    pub rack_force_n: f64,
    /// RS_Position, m.
    pub rack_position_m: f64,
}

impl DriveConfig {
    /// Defaults: the source's duration, speed sent, 1 ms / 10 ms, status every 500 ms.
    pub fn new(source: TorqueSource) -> DriveConfig {
        DriveConfig {
            source,
            duration: None,
            repeat: false,
            send_speed: true,
            torque_period: Duration::from_millis(1),
            slow_period: Duration::from_millis(10),
            cut: None,
            status_every: Duration::from_millis(500),
            vehicle: None,
            rack_load_keepalive: Duration::from_millis(10),
            friction: None,
            start_with_plant: false,
            trace: false,
            ecu: None,
            send_simulator: true,
        }
    }
}

#[derive(Debug, Default)]
struct FaultState {
    cut_until_ns: AtomicU64,
    crc: AtomicU32,
    skip: AtomicU32,
    dlc: AtomicU32,
    unknown: AtomicU32,
    unknown_id: AtomicU32,
    range: AtomicU32,
    range_raw: AtomicI64,
    injected_crc: AtomicU64,
    injected_skip: AtomicU64,
    injected_dlc: AtomicU64,
    injected_unknown: AtomicU64,
    injected_range: AtomicU64,
    cuts: AtomicU64,
    rl_pause_until_ns: AtomicU64,
    rl_crc: AtomicU32,
    rl_skip: AtomicU32,
    rl_range: AtomicU32,
    rl_range_raw: AtomicI64,
    injected_rl_crc: AtomicU64,
    injected_rl_skip: AtomicU64,
    injected_rl_range: AtomicU64,
    rl_pauses: AtomicU64,
    ecu_cut_until_ns: AtomicU64,
    ecu_crc: AtomicU32,
    ecu_skip: AtomicU32,
    injected_ecu_crc: AtomicU64,
    injected_ecu_skip: AtomicU64,
    ecu_cuts: AtomicU64,
}

/// Fault-injection hooks of a running [`DriveEmulator`] (`Send`, `Clone`). Each hook takes
/// effect at the emulator's next tick.
#[derive(Clone, Debug, Default)]
pub struct FaultHandle(Arc<FaultState>);

/// Faults injected so far.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Injected {
    /// DRIVER_TORQUE frames sent with a corrupted CRC.
    pub crc: u64,
    /// Counter jumps.
    pub counter_jumps: u64,
    /// Frames with a wrong DLC.
    pub dlc: u64,
    /// Unknown-id frames.
    pub unknown: u64,
    /// Out-of-range torque frames.
    pub range: u64,
    /// Torque cuts.
    pub cuts: u64,
    /// RACK_LOAD frames sent with a corrupted CRC.
    pub rack_load_crc: u64,
    /// RACK_LOAD counter jumps.
    pub rack_load_counter_jumps: u64,
    /// Out-of-range RACK_LOAD frames.
    pub rack_load_range: u64,
    /// RACK_LOAD pauses.
    pub rack_load_pauses: u64,
    /// Car-profile torque requests sent with a broken checksum.
    pub ecu_crc: u64,
    /// Car-profile torque request counter jumps.
    pub ecu_counter_jumps: u64,
    /// Car-profile torque request stream cuts.
    pub ecu_cuts: u64,
}

impl FaultHandle {
    /// Stops sending DRIVER_TORQUE for `d` from now (the plant should raise link-lost after
    /// its timeout and fade the torque to zero).
    pub fn cut_torque(&self, d: Duration) {
        Self::open_window(&self.0.cut_until_ns, &self.0.cuts, d);
    }
    /// Ends a cut now.
    pub fn resume_torque(&self) {
        self.0.cut_until_ns.store(0, Ordering::Relaxed);
    }
    /// True while the torque stream is cut.
    pub fn torque_cut(&self) -> bool {
        Self::window_open(&self.0.cut_until_ns)
    }
    /// The next `n` DRIVER_TORQUE frames go out with a broken CRC (the plant drops them).
    pub fn corrupt_crc(&self, n: u32) {
        self.0.crc.fetch_add(n, Ordering::Relaxed);
    }
    /// Skips `k` alive-counter values once (a jump of k + 1: counted, frame accepted).
    pub fn jump_counter(&self, k: u8) {
        self.0.skip.store(u32::from(k), Ordering::Relaxed);
    }
    /// The next `n` DRIVER_TORQUE frames go out one byte short (the plant drops them).
    pub fn wrong_dlc(&self, n: u32) {
        self.0.dlc.fetch_add(n, Ordering::Relaxed);
    }
    /// Sends `n` frames with identifier `id` (not in the DBC) at the next tick. Over
    /// SocketCAN the plant's kernel filter drops them before the bridge sees them.
    pub fn burst_unknown(&self, n: u32, id: u32) {
        self.0.unknown_id.store(id, Ordering::Relaxed);
        self.0.unknown.fetch_add(n, Ordering::Relaxed);
    }
    /// The next `n` DRIVER_TORQUE frames carry the raw torque value `raw` (1 mNm/bit in the
    /// default DBC; e.g. 30000 = 30 Nm, outside the +-25 Nm range: clamped and counted).
    pub fn out_of_range_torque(&self, n: u32, raw: i64) {
        self.0.range_raw.store(raw, Ordering::Relaxed);
        self.0.range.fetch_add(n, Ordering::Relaxed);
    }
    /// Stops sending RACK_LOAD for `d` from now (vehicle-model mode; the model keeps
    /// stepping). Longer than the plant's rack-load timeout: a stale chassis.
    pub fn pause_rack_load(&self, d: Duration) {
        Self::open_window(&self.0.rl_pause_until_ns, &self.0.rl_pauses, d);
    }
    /// True while the rack-load stream is paused.
    pub fn rack_load_paused(&self) -> bool {
        Self::window_open(&self.0.rl_pause_until_ns)
    }
    /// The next `n` RACK_LOAD frames go out with a broken CRC (the plant drops them).
    pub fn corrupt_rack_load_crc(&self, n: u32) {
        self.0.rl_crc.fetch_add(n, Ordering::Relaxed);
    }
    /// Skips `k` RACK_LOAD alive-counter values once (a jump of k + 1).
    pub fn jump_rack_load_counter(&self, k: u8) {
        self.0.rl_skip.store(u32::from(k), Ordering::Relaxed);
    }
    /// The next `n` RACK_LOAD frames carry the raw force `raw` (0.5 N/bit in the default DBC;
    /// 32767 = 16.4 kN, outside the +-16 kN range: clamped and counted).
    pub fn out_of_range_rack_load(&self, n: u32, raw: i64) {
        self.0.rl_range_raw.store(raw, Ordering::Relaxed);
        self.0.rl_range.fetch_add(n, Ordering::Relaxed);
    }
    /// Stops the car ECU's torque requests for `d` from now (its counter does not advance:
    /// the ECU is silent, its frames are not lost). Longer than the EPS's dropout time: a
    /// temporary steering fault.
    pub fn cut_ecu(&self, d: Duration) {
        Self::open_window(&self.0.ecu_cut_until_ns, &self.0.ecu_cuts, d);
    }
    /// True while the car ECU's requests are cut.
    pub fn ecu_cut(&self) -> bool {
        Self::window_open(&self.0.ecu_cut_until_ns)
    }
    /// The next `n` car-profile torque requests go out with a broken checksum (the EPS drops
    /// them, and faults if it was engaged).
    pub fn corrupt_ecu_checksum(&self, n: u32) {
        self.0.ecu_crc.fetch_add(n, Ordering::Relaxed);
    }
    /// Skips `k` values of the car-profile request counter once (a jump of k + 1).
    pub fn jump_ecu_counter(&self, k: u8) {
        self.0.ecu_skip.store(u32::from(k), Ordering::Relaxed);
    }
    /// What was injected so far.
    pub fn injected(&self) -> Injected {
        let s = &self.0;
        Injected {
            crc: s.injected_crc.load(Ordering::Relaxed),
            counter_jumps: s.injected_skip.load(Ordering::Relaxed),
            dlc: s.injected_dlc.load(Ordering::Relaxed),
            unknown: s.injected_unknown.load(Ordering::Relaxed),
            range: s.injected_range.load(Ordering::Relaxed),
            cuts: s.cuts.load(Ordering::Relaxed),
            rack_load_crc: s.injected_rl_crc.load(Ordering::Relaxed),
            rack_load_counter_jumps: s.injected_rl_skip.load(Ordering::Relaxed),
            rack_load_range: s.injected_rl_range.load(Ordering::Relaxed),
            rack_load_pauses: s.rl_pauses.load(Ordering::Relaxed),
            ecu_crc: s.injected_ecu_crc.load(Ordering::Relaxed),
            ecu_counter_jumps: s.injected_ecu_skip.load(Ordering::Relaxed),
            ecu_cuts: s.ecu_cuts.load(Ordering::Relaxed),
        }
    }

    /// A stream stopped for `d` from now (`until`: its end, monotonic ns), counted in `count`.
    fn open_window(until: &AtomicU64, count: &AtomicU64, d: Duration) {
        let end = monotonic_ns().saturating_add(d.as_nanos() as u64);
        until.store(end, Ordering::Relaxed);
        count.fetch_add(1, Ordering::Relaxed);
    }

    /// True until the window's end.
    fn window_open(until: &AtomicU64) -> bool {
        until.load(Ordering::Relaxed) > monotonic_ns()
    }

    fn take(a: &AtomicU32) -> bool {
        a.fetch_update(Ordering::Relaxed, Ordering::Relaxed, |v| v.checked_sub(1))
            .is_ok()
    }
}

/// The plant as the simulator sees it (the newest value of each output frame).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct PlantView {
    /// SS_SWA, rad.
    pub swa_rad: f64,
    /// SS_SWARate, rad/s.
    pub swa_rate_rad_s: f64,
    /// Smallest and largest SWA seen, rad.
    pub swa_min_rad: f64,
    /// Largest SWA seen, rad.
    pub swa_max_rad: f64,
    /// RS_Position, m.
    pub rack_position_m: f64,
    /// RS_Force, N.
    pub rack_force_n: f64,
    /// RS_Velocity, m/s.
    pub rack_velocity_mps: f64,
    /// PS_Mode.
    pub mode: u8,
    /// PS_CanFaults of the newest PLANT_STATUS.
    pub can_faults: u16,
    /// Every PS_CanFaults bit seen so far (OR).
    pub can_faults_seen: u16,
    /// PS_PlantFaults.
    pub plant_faults: u16,
    /// PS_Overruns.
    pub overruns: u16,
    /// PLANT_DIAG counters, when received: link-lost, crc, counter, dlc, unknown, range,
    /// dropped (modulo their field size).
    pub diag: Option<[u8; 7]>,
    /// Frames received per message: steering, rack, status, diag.
    pub frames: [u64; 4],
    /// Other frames received.
    pub other_frames: u64,
    /// Plant frames with a bad CRC.
    pub bad_crc: u64,
    /// Rising edges of the link-lost bit.
    pub link_lost_rises: u64,
    /// Monotonic time of the last link-lost rising edge, ns.
    pub link_lost_at_ns: u64,
    /// Monotonic time the last torque cut started, ns (0: never).
    pub cut_started_ns: u64,
    /// Delay from the last cut's start to the first link-lost rise after it, ns.
    pub link_lost_after_cut_ns: Option<u64>,
    /// Monotonic time of the newest plant frame, ns.
    pub last_rx_ns: u64,
    /// DRIVER_TORQUE frames sent.
    pub torque_frames: u64,
    /// The torque of the newest DRIVER_TORQUE, Nm.
    pub torque_nm: f64,
    /// The car ECU's view, when the emulator plays one.
    pub ecu: Option<EcuStats>,
}

impl PlantView {
    /// One status line: t, torque, SWA, rack, force, mode and faults.
    pub fn status_line(&self, t_s: f64) -> String {
        format!(
            "t {:7.3} s  torque {:+6.2} Nm  SWA {:+8.2} deg  rack {:+7.2} mm  force {:+8.0} N  \
             mode {}  can faults {:#06x}  plant faults {:#06x}  overruns {}  rx {}",
            t_s,
            self.torque_nm,
            self.swa_rad.to_degrees(),
            self.rack_position_m * 1000.0,
            self.rack_force_n,
            self.mode,
            self.can_faults,
            self.plant_faults,
            self.overruns,
            self.frames.iter().sum::<u64>() + self.other_frames,
        ) + &self.ecu.map_or(String::new(), |e| {
            format!(
                "  EPS {:?} {:+.2} Nm {:+.2} deg",
                e.eps.state, e.eps.eps_torque_nm, e.eps.angle_deg
            )
        })
    }

    fn on_frame(&mut self, dec: &PlantDecoder, f: &Frame, now: u64) {
        self.last_rx_ns = now;
        let Some(d) = dec.decode(f) else {
            self.other_frames += 1;
            return;
        };
        if !d.crc_ok {
            self.bad_crc += 1;
            return;
        }
        match d.msg {
            PlantMessage::SteeringState {
                swa_rad,
                swa_rate_rad_s,
            } => {
                if self.frames[0] == 0 {
                    self.swa_min_rad = swa_rad;
                    self.swa_max_rad = swa_rad;
                }
                self.frames[0] += 1;
                self.swa_rad = swa_rad;
                self.swa_rate_rad_s = swa_rate_rad_s;
                self.swa_min_rad = self.swa_min_rad.min(swa_rad);
                self.swa_max_rad = self.swa_max_rad.max(swa_rad);
            }
            PlantMessage::RackState {
                position_m,
                force_n,
                velocity_mps,
                ..
            } => {
                self.frames[1] += 1;
                self.rack_position_m = position_m;
                self.rack_force_n = force_n;
                self.rack_velocity_mps = velocity_mps;
            }
            PlantMessage::PlantStatus {
                mode,
                can_faults,
                plant_faults,
                overruns,
            } => {
                self.frames[2] += 1;
                let rise = can_faults & fault::LINK_LOST != 0
                    && (self.can_faults & fault::LINK_LOST == 0 || self.frames[2] == 1);
                if rise {
                    self.link_lost_rises += 1;
                    self.link_lost_at_ns = now;
                    if self.cut_started_ns != 0 && self.link_lost_after_cut_ns.is_none() {
                        self.link_lost_after_cut_ns = Some(now.saturating_sub(self.cut_started_ns));
                    }
                }
                self.mode = mode;
                self.can_faults = can_faults;
                self.can_faults_seen |= can_faults;
                self.plant_faults = plant_faults;
                self.overruns = overruns;
            }
            PlantMessage::PlantDiag {
                link_lost,
                crc_errors,
                counter_errors,
                dlc_errors,
                unknown_ids,
                range_errors,
                dropped,
            } => {
                self.frames[3] += 1;
                self.diag = Some([
                    link_lost,
                    crc_errors,
                    counter_errors,
                    dlc_errors,
                    unknown_ids,
                    range_errors,
                    dropped,
                ]);
            }
        }
    }
}

/// Hands a RACK_STATE frame (good CRC) to the vehicle model.
fn feed_vehicle(vm: &mut VehicleModel, dec: &PlantDecoder, f: &Frame) {
    if let Some(d) = dec.decode(f).filter(|d| d.crc_ok) {
        if let PlantMessage::RackState {
            position_m,
            velocity_mps,
            macro_step,
            ..
        } = d.msg
        {
            vm.on_rack_state(position_m, velocity_mps, macro_step);
        }
    }
}

/// What a drive did.
#[derive(Clone, Debug, Default)]
pub struct DriveSummary {
    /// Source name.
    pub source: String,
    /// Ticks run.
    pub ticks: u64,
    /// Periods the 1 kHz timer skipped (the emulator was late).
    pub skipped: u64,
    /// The longest time between two of the emulator's wake-ups, ns: a platform stall of the
    /// simulator shows here (a DRIVER_TORQUE gap that long may be a link-lost nobody caused).
    pub longest_gap_ns: u64,
    /// DRIVER_TORQUE / VEHICLE_SPEED / ADAS_REQUEST frames sent.
    pub sent: [u64; 3],
    /// Send failures.
    pub tx_errors: u64,
    /// Receive failures.
    pub rx_errors: u64,
    /// The faults injected.
    pub injected: Injected,
    /// The plant at the end.
    pub view: PlantView,
    /// Seconds run.
    pub duration_s: f64,
    /// RACK_LOAD frames sent.
    pub sent_rack_load: u64,
    /// ROAD_FRICTION frames sent.
    pub sent_friction: u64,
    /// The vehicle model, in vehicle-model mode.
    pub vehicle: Option<VehicleStats>,
    /// Source time of the first tick the source ran (after the plant started, with
    /// `start_with_plant`), s from the emulator's start.
    pub source_started_s: Option<f64>,
    /// Every tick once the source ran (with `trace`).
    pub trace: Vec<TraceSample>,
    /// The car ECU, when the emulator played one.
    pub ecu: Option<EcuStats>,
}

impl DriveSummary {
    /// A few lines for the terminal.
    pub fn text(&self) -> String {
        let v = &self.view;
        format!(
            "drive {}: {:.2} s, {} ticks ({} skipped); sent torque {} speed {} adas {} \
             (tx errors {}, rx errors {})\n{}\
             plant: SWA now {:+.2} deg (min {:+.2}, max {:+.2}), rack {:+.2} mm, force {:+.0} N, \
             mode {}, can faults {:#06x} (seen {:#06x}), plant faults {:#06x}, overruns {}\n\
             received: steering {} rack {} status {} diag {} other {} bad crc {}; link-lost rises \
             {}{}; diag {:?}\n\
             sent rack load {} road friction {}{}\n\
             injected: {:?}",
            self.source,
            self.duration_s,
            self.ticks,
            self.skipped,
            self.sent[0],
            self.sent[1],
            self.sent[2],
            self.tx_errors,
            self.rx_errors,
            self.ecu.map(|e| e.text() + "\n").unwrap_or_default(),
            v.swa_rad.to_degrees(),
            v.swa_min_rad.to_degrees(),
            v.swa_max_rad.to_degrees(),
            v.rack_position_m * 1000.0,
            v.rack_force_n,
            v.mode,
            v.can_faults,
            v.can_faults_seen,
            v.plant_faults,
            v.overruns,
            v.frames[0],
            v.frames[1],
            v.frames[2],
            v.frames[3],
            v.other_frames,
            v.bad_crc,
            v.link_lost_rises,
            v.link_lost_after_cut_ns
                .map(|d| format!(" ({:.1} ms after the cut)", d as f64 / 1e6))
                .unwrap_or_default(),
            v.diag,
            self.sent_rack_load,
            self.sent_friction,
            self.vehicle
                .map(|m| format!(
                    "; vehicle model: {} steps ({} plant steps missed), force {:+.0} N",
                    m.steps, m.missed, m.force_n
                ))
                .unwrap_or_default(),
            self.injected,
        )
    }
}

/// The simulator emulator; see the module documentation.
pub struct DriveEmulator<T: Transport> {
    port: T,
    iface: String,
    enc: DriverEncoder,
    dec: PlantDecoder,
    cfg: DriveConfig,
    faults: FaultHandle,
    view: Arc<Mutex<PlantView>>,
    record: Option<RecordSink>,
    extra_stop: Option<Arc<AtomicBool>>,
    ecu: Option<Ecu>,
}

/// A [`DriveEmulator`] on its own thread.
pub struct DriveThread {
    stop: Arc<AtomicBool>,
    faults: FaultHandle,
    view: Arc<Mutex<PlantView>>,
    handle: RtThread<Result<DriveSummary>>,
}

impl DriveThread {
    /// The fault hooks.
    pub fn faults(&self) -> FaultHandle {
        self.faults.clone()
    }
    /// A snapshot of the plant as seen so far.
    pub fn view(&self) -> PlantView {
        self.view.lock().map(|v| *v).unwrap_or_default()
    }
    /// Asks the emulator to stop at its next tick.
    pub fn stop(&self) {
        self.stop.store(true, Ordering::Release);
    }
    /// True when the emulator has ended (its duration is over).
    pub fn is_finished(&self) -> bool {
        self.handle.is_finished()
    }
    /// Waits for the end.
    pub fn join(self) -> Result<DriveSummary> {
        self.handle.join()
    }
}

impl<T: Transport> DriveEmulator<T> {
    /// An emulator on `port` (labelled `iface` in records), with the plant's DBC.
    pub fn new(db: &Database, port: T, cfg: DriveConfig, iface: &str) -> Result<Self> {
        let ecu = match cfg.ecu {
            Some(p) => {
                if cfg.source.sample(0.0).adas.is_none() {
                    bail!(
                        "the ECU of {} sends the scenario's external_request, and {} has none",
                        p.name,
                        cfg.source.name()
                    );
                }
                Some(Ecu::new(p).map_err(|e| anyhow::anyhow!("car profile {}: {e}", p.name))?)
            }
            None => None,
        };
        Ok(DriveEmulator {
            ecu,
            port,
            iface: iface.to_string(),
            enc: DriverEncoder::new(db)?,
            dec: PlantDecoder::new(db)?,
            cfg,
            faults: FaultHandle::default(),
            view: Arc::new(Mutex::new(PlantView::default())),
            record: None,
            extra_stop: None,
        })
    }

    /// Records every frame in and out.
    pub fn with_record(mut self, sink: RecordSink) -> Self {
        self.record = Some(sink);
        self
    }

    /// The interface label.
    pub fn iface(&self) -> &str {
        &self.iface
    }

    /// The fault hooks (usable from other threads while `run` runs).
    pub fn faults(&self) -> FaultHandle {
        self.faults.clone()
    }

    /// The shared plant view (updated every tick).
    pub fn view_handle(&self) -> Arc<Mutex<PlantView>> {
        self.view.clone()
    }

    /// Runs until the duration is over or `stop` is set. `on_status(t, view)` is called every
    /// `cfg.status_every`.
    pub fn run(
        &mut self,
        stop: &AtomicBool,
        on_status: &mut dyn FnMut(f64, &PlantView),
    ) -> Result<DriveSummary> {
        let period = self.cfg.torque_period.as_nanos().max(1) as u64;
        let slow = (self.cfg.slow_period.as_nanos() as u64 / period).max(1);
        let status_every = (self.cfg.status_every.as_nanos() as u64 / period).max(1);
        let src_len = self.cfg.source.duration_s();
        let duration_ns = match self.cfg.duration {
            Some(d) => Some(d.as_nanos() as u64),
            None if self.cfg.repeat => None,
            None => Some((src_len * 1e9) as u64),
        };
        let mut timer = PeriodicTimer::monotonic(period);
        let mut t0 = None;
        let mut summary = DriveSummary {
            source: self.cfg.source.name().to_string(),
            ..DriveSummary::default()
        };
        let mut view = PlantView::default();
        let mut cut_done = false;
        let mut was_cut = false;
        let mut n: u64 = 0;
        let mut last_t = 0.0;
        let mut vehicle = self.cfg.vehicle.take();
        let keepalive_ns = self.cfg.rack_load_keepalive.as_nanos() as u64;
        let mut last_rack_load_ns = 0u64;
        // The source's own clock (it waits for the plant with `start_with_plant`).
        let mut src_t0: Option<u64> = None;
        let mut last_woke_ns = 0u64;
        if self.cfg.trace {
            if let Some(d) = duration_ns {
                summary.trace.reserve((d / period) as usize + 16);
            }
        }
        while !stop.load(Ordering::Acquire)
            && !self
                .extra_stop
                .as_ref()
                .is_some_and(|s| s.load(Ordering::Acquire))
        {
            let tick = timer.wait();
            summary.skipped += tick.skipped;
            if last_woke_ns != 0 {
                summary.longest_gap_ns = summary.longest_gap_ns.max(tick.woke_ns - last_woke_ns);
            }
            last_woke_ns = tick.woke_ns;
            let t0 = *t0.get_or_insert(tick.scheduled_ns);
            let t_ns = tick.scheduled_ns - t0;
            let plant_running = view.frames[2] > 0
                && (view.mode == crate::can_link::mode::RUN
                    || view.mode == crate::can_link::mode::DEGRADED);
            if src_t0.is_none() && (!self.cfg.start_with_plant || plant_running) {
                src_t0 = Some(tick.scheduled_ns);
                summary.source_started_s = Some(t_ns as f64 * 1e-9);
            }
            let src_ns = src_t0.map(|s0| tick.scheduled_ns - s0);
            // The duration counts in the source's time when it waits for the plant.
            let elapsed = if self.cfg.start_with_plant {
                src_ns.unwrap_or(0)
            } else {
                t_ns
            };
            if duration_ns.is_some_and(|d| elapsed > d) {
                break;
            }
            let t = t_ns as f64 * 1e-9;
            last_t = t;
            let t_src = src_ns.unwrap_or(0) as f64 * 1e-9;
            let ts = if self.cfg.repeat && src_len > 0.0 {
                t_src % src_len
            } else {
                t_src
            };
            // Plant frames.
            loop {
                match self.port.try_recv() {
                    Ok(Some(rx)) => {
                        if let Some(r) = &self.record {
                            r.push(rx.timestamp_ns, &rx.frame, Direction::Rx);
                        }
                        let car = self.ecu.as_mut();
                        if car.is_some_and(|e| e.on_frame(&rx.frame, rx.timestamp_ns)) {
                            continue;
                        }
                        view.on_frame(&self.dec, &rx.frame, rx.timestamp_ns);
                        if let Some(vm) = vehicle.as_mut() {
                            feed_vehicle(vm, &self.dec, &rx.frame);
                        }
                    }
                    Ok(None) => break,
                    Err(_) => {
                        summary.rx_errors += 1;
                        break;
                    }
                }
            }
            if let Some((at, len)) = self.cfg.cut {
                if !cut_done && t_ns >= at.as_nanos() as u64 {
                    cut_done = true;
                    self.faults.cut_torque(len);
                }
            }
            let s = self.cfg.source.sample(ts);
            let now = monotonic_ns();
            let cut = self.faults.0.cut_until_ns.load(Ordering::Relaxed) > now;
            if cut && !was_cut {
                view.cut_started_ns = now;
                view.link_lost_after_cut_ns = None;
            }
            was_cut = cut;
            if let Some(f) = self.ecu_request(s.adas) {
                self.send(&f, &mut summary);
            }
            if !cut && self.cfg.send_simulator {
                let f = self.torque_frame(s.torque_nm);
                view.torque_nm = s.torque_nm;
                view.torque_frames += 1;
                summary.sent[0] += 1;
                self.send(&f, &mut summary);
            }
            let st = self.faults.0.clone();
            let bursts = st.unknown.swap(0, Ordering::Relaxed);
            if bursts > 0 {
                let id = st.unknown_id.load(Ordering::Relaxed);
                for i in 0..bursts {
                    let f = if id > 0x7FF {
                        Frame::with_format(id & 0x1FFF_FFFF, true, &[i as u8; 8])
                    } else {
                        Frame::new(id, &[i as u8; 8])
                    };
                    if let Some(f) = f {
                        self.send(&f, &mut summary);
                        st.injected_unknown.fetch_add(1, Ordering::Relaxed);
                    }
                }
            }
            if let Some(vm) = vehicle.as_mut() {
                // The simulator's road: the friction profile it sends, else the configured one.
                let mu = self.cfg.friction.as_ref().map_or(1.0, |p| p.at(ts));
                let stepped = vm.tick(s.speed_mps.unwrap_or(0.0), mu).is_some();
                let now = monotonic_ns();
                let due = stepped || now >= last_rack_load_ns.saturating_add(keepalive_ns);
                if due && !self.faults.rack_load_paused() {
                    if let Some(f) = self.rack_load_frame(vm.force()) {
                        summary.sent_rack_load += 1;
                        last_rack_load_ns = now;
                        self.send(&f, &mut summary);
                    }
                }
            }
            if n.is_multiple_of(slow) && self.cfg.send_simulator {
                if let Some(p) = &self.cfg.friction {
                    if let Some(f) = self.enc.road_friction(Some(p.at(ts))) {
                        summary.sent_friction += 1;
                        self.send(&f, &mut summary);
                    }
                }
                if self.cfg.send_speed {
                    if let Some(v) = s.speed_mps {
                        if let Some(f) = self.enc.vehicle_speed(Some(v)) {
                            summary.sent[1] += 1;
                            self.send(&f, &mut summary);
                        }
                    }
                }
                if let Some((tq, en)) = s.adas.filter(|_| self.ecu.is_none()) {
                    if let Some(f) = self.enc.adas_request(tq, en) {
                        summary.sent[2] += 1;
                        self.send(&f, &mut summary);
                    }
                }
            }
            view.ecu = self.ecu.as_ref().map(Ecu::stats);
            if let Ok(mut v) = self.view.lock() {
                *v = view;
            }
            if self.cfg.trace && src_ns.is_some() && duration_ns.is_some() {
                summary.trace.push(TraceSample {
                    t_s: t_src,
                    swa_rad: view.swa_rad,
                    rack_force_n: view.rack_force_n,
                    rack_position_m: view.rack_position_m,
                });
            }
            if n.is_multiple_of(status_every) && n > 0 {
                on_status(t, &view);
            }
            n += 1;
        }
        if let Some(f) = self.ecu.as_mut().map(Ecu::disengage) {
            self.send(&f, &mut summary);
        }
        summary.ticks = n;
        summary.duration_s = last_t;
        summary.injected = self.faults.injected();
        summary.view = view;
        summary.vehicle = vehicle.as_ref().map(VehicleModel::stats);
        summary.ecu = self.ecu.as_ref().map(Ecu::stats);
        self.cfg.vehicle = vehicle;
        Ok(summary)
    }

    /// The car ECU's torque request due now, with the ECU-stream faults due applied; `None`
    /// while its stream is cut (or without an ECU).
    fn ecu_request(&mut self, request: Option<(f64, bool)>) -> Option<Frame> {
        let (ecu, request) = (self.ecu.as_mut()?, request?);
        if self.faults.ecu_cut() {
            return None;
        }
        let st = self.faults.0.clone();
        let k = st.ecu_skip.swap(0, Ordering::Relaxed);
        if k > 0 {
            ecu.skip_counter(k.min(255) as u8);
            st.injected_ecu_skip.fetch_add(1, Ordering::Relaxed);
        }
        let mut f = ecu.due(request, monotonic_ns())?;
        if FaultHandle::take(&st.ecu_crc) && ecu.corrupt_checksum(&mut f) {
            st.injected_ecu_crc.fetch_add(1, Ordering::Relaxed);
        }
        Some(f)
    }

    /// RACK_LOAD with `force_n`, with the rack-load faults due applied.
    fn rack_load_frame(&mut self, force_n: f64) -> Option<Frame> {
        let st = self.faults.0.clone();
        let k = st.rl_skip.swap(0, Ordering::Relaxed);
        if k > 0 {
            self.enc.skip_rack_load_counter(k.min(255) as u8);
            st.injected_rl_skip.fetch_add(1, Ordering::Relaxed);
        }
        let mut f = if FaultHandle::take(&st.rl_range) {
            st.injected_rl_range.fetch_add(1, Ordering::Relaxed);
            self.enc
                .rack_load_raw(i128::from(st.rl_range_raw.load(Ordering::Relaxed)))?
        } else {
            self.enc.rack_load(force_n)?
        };
        if FaultHandle::take(&st.rl_crc) {
            self.enc.corrupt_crc(&mut f);
            st.injected_rl_crc.fetch_add(1, Ordering::Relaxed);
        }
        Some(f)
    }

    fn torque_frame(&mut self, torque_nm: f64) -> Frame {
        let st = self.faults.0.clone();
        let k = st.skip.swap(0, Ordering::Relaxed);
        if k > 0 {
            self.enc.skip_driver_counter(k.min(255) as u8);
            st.injected_skip.fetch_add(1, Ordering::Relaxed);
        }
        let mut f = if FaultHandle::take(&st.range) {
            st.injected_range.fetch_add(1, Ordering::Relaxed);
            self.enc
                .driver_torque_raw(i128::from(st.range_raw.load(Ordering::Relaxed)))
        } else {
            self.enc.driver_torque(torque_nm)
        };
        if FaultHandle::take(&st.crc) {
            self.enc.corrupt_crc(&mut f);
            st.injected_crc.fetch_add(1, Ordering::Relaxed);
        }
        if FaultHandle::take(&st.dlc) {
            if f.dlc > 0 {
                f.dlc -= 1;
                f.data[usize::from(f.dlc)] = 0;
            }
            st.injected_dlc.fetch_add(1, Ordering::Relaxed);
        }
        f
    }

    fn send(&mut self, f: &Frame, summary: &mut DriveSummary) {
        match self.port.send(f) {
            Ok(()) => {
                if let Some(r) = &self.record {
                    r.push(monotonic_ns(), f, Direction::Tx);
                }
            }
            Err(_) => summary.tx_errors += 1,
        }
    }
}

impl<T: Transport + Send + 'static> DriveEmulator<T> {
    /// Runs the emulator on its own thread until its duration is over, [`DriveThread::stop`]
    /// or `also_stop` is set.
    pub fn spawn(self, also_stop: Arc<AtomicBool>) -> Result<DriveThread> {
        self.spawn_on(RtSpec::new("can-sim", None, None), also_stop)
    }

    /// As [`Self::spawn`], on a thread set up by `spec` (e.g. SCHED_FIFO below the plant's
    /// loops, off the EPAS core: a simulator whose frames keep their timing on a loaded
    /// machine).
    pub fn spawn_on(mut self, spec: RtSpec, also_stop: Arc<AtomicBool>) -> Result<DriveThread> {
        let stop = Arc::new(AtomicBool::new(false));
        let faults = self.faults();
        let view = self.view_handle();
        let stop2 = stop.clone();
        self.extra_stop = Some(also_stop);
        let handle = spawn_rt(spec, move |_status| self.run(&stop2, &mut |_, _| {}))?;
        Ok(DriveThread {
            stop,
            faults,
            view,
            handle,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn csv_source_interpolates_and_holds() {
        let s = TorqueSource::from_csv(
            "t.csv",
            "time_s,torque_nm,speed_kmh\n0,0,36\n1,2,72\n# end\n2,2,72\n",
        )
        .unwrap();
        assert_eq!(s.duration_s(), 2.0);
        let m = s.sample(0.5);
        assert!((m.torque_nm - 1.0).abs() < 1e-12);
        assert!((m.speed_mps.unwrap() - 15.0).abs() < 1e-9);
        assert_eq!(s.sample(5.0).torque_nm, 2.0);
        assert_eq!(s.sample(-1.0).torque_nm, 0.0);
        let no_speed = TorqueSource::from_csv("t.csv", "0,1\n1,1\n").unwrap();
        assert_eq!(no_speed.sample(0.5).speed_mps, None);
        assert!(TorqueSource::from_csv("t.csv", "0,1\n0,2\n").is_err());
        assert!(TorqueSource::from_csv("t.csv", "0,1\nx,2\n").is_err());
        assert!(TorqueSource::from_csv("t.csv", "").is_err());
    }
}
