//! The soak's fault schedule: parsing `--faults SPEC`, the default schedule (every kind once,
//! spread over the run), and the time windows each fault is judged in.
//!
//! # SPEC
//! A comma-separated list of `KIND[ARG]@TIME`, TIME from the start of the soak:
//!
//! | kind | ARG | fault |
//! |---|---|---|
//! | `cut<D>` | duration (default 100ms) | DRIVER_TORQUE stream stopped for D (link-lost when D > 50 ms) |
//! | `crc[xN]` | frames (default 5) | N consecutive DRIVER_TORQUE frames with a corrupted CRC |
//! | `counter[xK]` | values skipped (default 3, 1..=13) | one alive-counter jump of K + 1 |
//! | `dlc[xN]` | frames (default 3) | N DRIVER_TORQUE frames one byte short |
//! | `unknown[xN]` | frames (default 20) | a burst of N frames with an id not in the DBC |
//! | `range[xN]` | frames (default 3) | N DRIVER_TORQUE frames at 30 Nm (DBC range +-25 Nm) |
//! | `chassis[<D>]` | down time (default 500ms) | the chassis loop stopped, restarted after D |
//! | `load[<D>]` | duration (default 2s) | a busy thread pinned to the EPAS core for D |
//! | `rackload[<D>]` | pause (default 500ms) | `runtime.chassis = "can"`: the simulator's RACK_LOAD stream stopped for D (stale after `can.rack_load_timeout_ms`) |
//! | `ecucut[<D>]` | duration (default 200ms, at least 100ms) | `can.profile`: the car ECU's torque requests stopped for D (the EPS's dropout fault) |
//! | `ecucrc[xN]` | frames (default 3, at most 15) | `can.profile`: N torque requests with a broken checksum (the EPS's checksum fault) |
//! | `ecucounter[xK]` | values skipped (default 3, 1..=15) | `can.profile`: one jump of the torque request's counter (the EPS's counter fault) |
//!
//! With `runtime.chassis = "can"` there is no chassis loop to stop: the default schedule has
//! `rackload` in place of `chassis`. With `can.profile` the default round also has the three
//! faults of the car ECU's stream ([`FaultKind::default_round`]).
//!
//! Durations: a number with `ms`, `s`, `m` or `h` (`100ms`, `1.5s`, `1m30s`); a bare number is
//! seconds. `none` is the empty schedule; `default` the default one. Example:
//! `cut100ms@10s,cut1s@20s,crc@30s,counterx5@34s,dlc@38s,unknownx50@42s,range@46s,chassis@50s,load3s@56s`.

use std::fmt;
use std::time::Duration;

/// Default frames / values of the count faults.
pub const DEFAULT_CRC: u32 = 5;
pub const DEFAULT_COUNTER_SKIP: u8 = 3;
pub const DEFAULT_DLC: u32 = 3;
pub const DEFAULT_UNKNOWN: u32 = 20;
pub const DEFAULT_RANGE: u32 = 3;
/// Raw DT_Torque of an out-of-range frame (1 mNm/bit: 30 Nm, the DBC allows +-25 Nm).
pub const RANGE_RAW: i64 = 30_000;
/// Identifier of the unknown-id burst (not in the default DBC).
pub const UNKNOWN_ID: u32 = 0x7A0;
/// Default frames / values / length of the car ECU's stream faults.
pub const DEFAULT_ECU_CRC: u32 = 3;
pub const DEFAULT_ECU_COUNTER_SKIP: u8 = 3;
pub const DEFAULT_ECU_CUT: Duration = Duration::from_millis(200);
/// The shortest ECU cut: twice the EPS's dropout time (5 request periods of 10 ms in both
/// profiles), so the EPS faults whatever the phase of the cut.
pub const MIN_ECU_CUT: Duration = Duration::from_millis(100);
/// The car ECU's request period (both profiles send their request at 100 Hz).
pub const ECU_PERIOD: Duration = Duration::from_millis(10);
/// Time after an ECU-stream fault until the lane-keeping torque is back: the EPS's temporary
/// fault holds 1 s (both profiles), the ECU asks again at the EPS's next "ready" frame
/// (Toyota EPS_STATUS every 40 ms, Hyundai MDPS12 every 20 ms) and the EPS ramps the request
/// in (1 Nm at 3.6 / 3.9 Nm/s: 0.28 s).
pub const ECU_RECOVERY: Duration = Duration::from_millis(1500);
/// Extra time a chassis restart takes beyond its down time (stop at a period boundary, join
/// the running grid 100 ms ahead).
pub const CHASSIS_RESTART_SLACK: Duration = Duration::from_millis(250);
/// Extra time after a RACK_LOAD pause until the chassis steps are fresh again: the EPAS waits
/// 3 chassis steps (30 ms) before it holds, then catches up 4 model steps per tick.
pub const RACK_LOAD_RESUME_SLACK: Duration = Duration::from_millis(100);

/// One kind of fault with its parameter.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum FaultKind {
    /// Torque stream cut for the duration.
    Cut(Duration),
    /// Frames with a corrupted CRC.
    Crc(u32),
    /// One counter jump skipping this many values.
    Counter(u8),
    /// Frames with a wrong DLC.
    Dlc(u32),
    /// Frames with an unknown id.
    Unknown(u32),
    /// Frames with an out-of-range torque.
    Range(u32),
    /// Chassis down for the duration.
    Chassis(Duration),
    /// CPU load on the EPAS core for the duration.
    Load(Duration),
    /// RACK_LOAD stream paused for the duration (`runtime.chassis = "can"`).
    RackLoad(Duration),
    /// The car ECU's torque requests stopped for the duration (`can.profile`).
    EcuCut(Duration),
    /// Car ECU torque requests with a broken checksum.
    EcuChecksum(u32),
    /// One jump of the car ECU's request counter, skipping this many values.
    EcuCounter(u8),
}

fn fmt_duration(d: Duration) -> String {
    let ms = d.as_millis();
    if ms.is_multiple_of(1000) {
        format!("{}s", ms / 1000)
    } else if d.subsec_nanos().is_multiple_of(1_000_000) {
        format!("{ms}ms")
    } else {
        format!("{}s", d.as_secs_f64())
    }
}

impl fmt::Display for FaultKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            FaultKind::Cut(d) => write!(f, "cut{}", fmt_duration(*d)),
            FaultKind::Crc(n) => write!(f, "crcx{n}"),
            FaultKind::Counter(k) => write!(f, "counterx{k}"),
            FaultKind::Dlc(n) => write!(f, "dlcx{n}"),
            FaultKind::Unknown(n) => write!(f, "unknownx{n}"),
            FaultKind::Range(n) => write!(f, "rangex{n}"),
            FaultKind::Chassis(d) => write!(f, "chassis{}", fmt_duration(*d)),
            FaultKind::Load(d) => write!(f, "load{}", fmt_duration(*d)),
            FaultKind::RackLoad(d) => write!(f, "rackload{}", fmt_duration(*d)),
            FaultKind::EcuCut(d) => write!(f, "ecucut{}", fmt_duration(*d)),
            FaultKind::EcuChecksum(n) => write!(f, "ecucrcx{n}"),
            FaultKind::EcuCounter(k) => write!(f, "ecucounterx{k}"),
        }
    }
}

impl FaultKind {
    /// The kind's name (`cut`, `crc`, ...).
    pub fn name(&self) -> &'static str {
        match self {
            FaultKind::Cut(_) => "cut",
            FaultKind::Crc(_) => "crc",
            FaultKind::Counter(_) => "counter",
            FaultKind::Dlc(_) => "dlc",
            FaultKind::Unknown(_) => "unknown",
            FaultKind::Range(_) => "range",
            FaultKind::Chassis(_) => "chassis",
            FaultKind::Load(_) => "load",
            FaultKind::RackLoad(_) => "rackload",
            FaultKind::EcuCut(_) => "ecucut",
            FaultKind::EcuChecksum(_) => "ecucrc",
            FaultKind::EcuCounter(_) => "ecucounter",
        }
    }

    /// The length of a cut of the simulator's DRIVER_TORQUE stream.
    pub fn driver_cut(&self) -> Option<Duration> {
        match *self {
            FaultKind::Cut(d) => Some(d),
            _ => None,
        }
    }

    /// The length of a cut of the car ECU's requests.
    pub fn ecu_cut(&self) -> Option<Duration> {
        match *self {
            FaultKind::EcuCut(d) => Some(d),
            _ => None,
        }
    }

    /// A fault in the car ECU's stream (needs `can.profile`).
    pub fn in_ecu_stream(&self) -> bool {
        matches!(
            self,
            FaultKind::EcuCut(_) | FaultKind::EcuChecksum(_) | FaultKind::EcuCounter(_)
        )
    }

    /// How long the fault is active (frame faults: one frame per 1 ms torque period).
    pub fn active(&self) -> Duration {
        match *self {
            FaultKind::Cut(d) | FaultKind::Load(d) => d,
            FaultKind::Chassis(d) => d + CHASSIS_RESTART_SLACK,
            // The EPAS catches up on the steps it waited for the chassis (model lag).
            FaultKind::RackLoad(d) => d + RACK_LOAD_RESUME_SLACK,
            FaultKind::Crc(n) | FaultKind::Dlc(n) | FaultKind::Range(n) => {
                Duration::from_millis(u64::from(n))
            }
            FaultKind::Counter(_) | FaultKind::Unknown(_) => Duration::from_millis(1),
            // The EPS faults, holds its fault, and the ECU's torque comes back.
            FaultKind::EcuCut(_) | FaultKind::EcuChecksum(_) | FaultKind::EcuCounter(_) => {
                self.ecu_break().unwrap_or_default() + ECU_RECOVERY
            }
        }
    }

    /// How long an ECU-stream fault breaks the requests (the cut, the bad frames, the one
    /// frame of a counter jump): the EPS faults within it, its dropout time after a cut.
    pub fn ecu_break(&self) -> Option<Duration> {
        match *self {
            FaultKind::EcuCut(d) => Some(d),
            FaultKind::EcuChecksum(n) => Some(ECU_PERIOD * n),
            FaultKind::EcuCounter(_) => Some(ECU_PERIOD),
            _ => None,
        }
    }

    /// True when the fault is expected to move the outputs (torque lost, a torque kick, the
    /// chassis force held, the lane-keeping torque withdrawn). The others (dropped single frames, unknown ids, CPU load) must not:
    /// the outputs are checked against the reference during the fault too.
    pub fn disturbs_outputs(&self) -> bool {
        matches!(
            self,
            FaultKind::Cut(_)
                | FaultKind::Range(_)
                | FaultKind::Chassis(_)
                | FaultKind::RackLoad(_)
        ) || self.in_ecu_stream()
    }

    /// The default round: [`FaultKind::defaults`]; for a plant whose chassis is the
    /// simulator's (`over_can`, `runtime.chassis = "can"`) the RACK_LOAD pause in place of
    /// the chassis restart; with a car profile (`ecu`) the three faults of the ECU's stream
    /// after them.
    pub fn default_round(over_can: bool, ecu: bool) -> Vec<FaultKind> {
        let mut kinds: Vec<FaultKind> = Self::defaults()
            .into_iter()
            .map(|k| match k {
                FaultKind::Chassis(d) if over_can => FaultKind::RackLoad(d),
                k => k,
            })
            .collect();
        if ecu {
            kinds.extend([
                FaultKind::EcuCut(DEFAULT_ECU_CUT),
                FaultKind::EcuChecksum(DEFAULT_ECU_CRC),
                FaultKind::EcuCounter(DEFAULT_ECU_COUNTER_SKIP),
            ]);
        }
        kinds
    }

    /// Every kind once with its default parameter (both cut lengths), in the default order.
    pub fn defaults() -> Vec<FaultKind> {
        vec![
            FaultKind::Cut(Duration::from_millis(100)),
            FaultKind::Crc(DEFAULT_CRC),
            FaultKind::Counter(DEFAULT_COUNTER_SKIP),
            FaultKind::Dlc(DEFAULT_DLC),
            FaultKind::Unknown(DEFAULT_UNKNOWN),
            FaultKind::Range(DEFAULT_RANGE),
            FaultKind::Cut(Duration::from_secs(1)),
            FaultKind::Load(Duration::from_secs(2)),
            FaultKind::Chassis(Duration::from_millis(500)),
        ]
    }
}

/// A fault at a time.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct FaultEvent {
    /// From the soak's start.
    pub at: Duration,
    /// What.
    pub kind: FaultKind,
}

/// The time constants of the recovery check.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Timing {
    /// Period of the (periodic) driver torque: outputs are compared with the same phase one or
    /// more periods earlier.
    pub period: Duration,
    /// Time allowed after the fault's end before the outputs must be back.
    pub settle: Duration,
    /// Room a schedule leaves after each check window: a platform stall inside it delays the
    /// check (the window slides by up to this) instead of failing it.
    pub slack: Duration,
    /// Gap between the reference window and the fault.
    pub margin: Duration,
    /// Time from the start before the first fault (start-up, link calibration, one reference
    /// period).
    pub warmup: Duration,
    /// How long after the fault's end its detection may show in PLANT_STATUS.
    pub detect_after: Duration,
}

impl Default for Timing {
    fn default() -> Self {
        Self {
            period: Duration::from_secs(2),
            // The default plant's free response after a disturbance is slow (the steering-yaw
            // mode, then the friction's memory). Offline, same plant and sine, the fault at 8
            // phases of the period (cargo run -p rt-core --example fault_recovery),
            // worst SWA RMS against the fault-free run over a 2 s window starting 2.5 s / 4 s
            // after the fault's end: cut 1 s 2.1 / 0.95 deg, chassis 500 ms 1.6 / 0.9 deg,
            // cut 100 ms 0.4 / 0.4 deg, against a tolerance of about 1.9 deg. 4 s leaves half
            // of it to the real-time run's own jitter.
            settle: Duration::from_secs(4),
            slack: Duration::from_secs(2),
            margin: Duration::from_millis(100),
            // From rest the plant needs a few periods to reach its periodic steady state (the
            // first reference period must be clean of that transient).
            warmup: Duration::from_secs(8),
            detect_after: Duration::from_millis(500),
        }
    }
}

/// The windows an event is judged in (from the soak's start).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Windows {
    /// Fault start.
    pub start: Duration,
    /// Fault end (start + active).
    pub end: Duration,
    /// Detection must show in [start, detect_end].
    pub detect_end: Duration,
    /// Outputs compared with the reference in [check_start, check_end]. For a fault that
    /// disturbs the outputs check_start = end + settle, else check_start = start.
    pub check_start: Duration,
    /// End of the check window (end + settle + one period).
    pub check_end: Duration,
    /// The reference: one clean period before the fault, [ref_start, ref_end].
    pub ref_start: Duration,
    /// End of the reference period (start - margin).
    pub ref_end: Duration,
}

impl FaultEvent {
    /// Its windows under `t`.
    pub fn windows(&self, t: &Timing) -> Windows {
        let end = self.at + self.kind.active();
        let check_end = end + t.settle + t.period;
        let ref_end = self.at.saturating_sub(t.margin);
        Windows {
            start: self.at,
            end,
            // An ECU-stream fault shows as soon as the requests break, not after the EPS's
            // recovery that `end` includes.
            detect_end: match self.kind.ecu_break() {
                Some(b) => self.at + b + t.detect_after,
                None => end + t.detect_after,
            },
            check_start: if self.kind.disturbs_outputs() {
                end + t.settle
            } else {
                self.at
            },
            check_end,
            ref_start: ref_end.saturating_sub(t.period),
            ref_end,
        }
    }
}

/// Time an event needs before the next one may start: active + settle + the check period +
/// the slack + the next event's reference margin (the next reference period may overlap this
/// check).
pub fn need(kind: &FaultKind, t: &Timing) -> Duration {
    kind.active() + t.settle + t.period + t.slack + t.margin
}

/// Parses `100ms`, `1.5s`, `2m`, `1h`, `1m30s`, or a bare number of seconds: the command
/// line's one duration syntax.
pub use crate::duration::parse_duration;

fn parse_count(kind: &str, arg: &str, default: u32) -> Result<u32, String> {
    if arg.is_empty() {
        return Ok(default);
    }
    let n = arg
        .strip_prefix('x')
        .ok_or_else(|| format!("`{kind}{arg}`: the count is written `{kind}xN`"))?;
    let n: u32 = n
        .parse()
        .map_err(|_| format!("`{kind}{arg}`: bad count `{n}`"))?;
    if n == 0 || n > 1000 {
        return Err(format!("`{kind}{arg}`: count must be 1..=1000"));
    }
    Ok(n)
}

fn parse_kind(s: &str) -> Result<FaultKind, String> {
    let name_len = s.find(|c: char| !c.is_ascii_lowercase()).unwrap_or(s.len());
    let (name, arg) = s.split_at(name_len);
    let dur = |default_ms: u64| -> Result<Duration, String> {
        if arg.is_empty() {
            Ok(Duration::from_millis(default_ms))
        } else {
            parse_duration(arg)
        }
    };
    // "counter" contains letters only, but "x3" after a name would be absorbed by the
    // lower-case scan: split "counterx3" as "counter" + "x3".
    let (name, arg) = match name.strip_suffix('x') {
        Some(n) if arg.chars().next().is_some_and(|c| c.is_ascii_digit()) => (n, &s[n.len()..]),
        _ => (name, arg),
    };
    let k = match name {
        "cut" => FaultKind::Cut(dur(100)?),
        "crc" => FaultKind::Crc(parse_count(name, arg, DEFAULT_CRC)?),
        "counter" => {
            let k = parse_count(name, arg, u32::from(DEFAULT_COUNTER_SKIP))?;
            // A jump of 16 (a 4-bit counter) would look like a repeated frame, 17 like none.
            if !(1..=13).contains(&k) {
                return Err(format!("`{s}`: counter skip must be 1..=13"));
            }
            FaultKind::Counter(k as u8)
        }
        "dlc" => FaultKind::Dlc(parse_count(name, arg, DEFAULT_DLC)?),
        "unknown" => FaultKind::Unknown(parse_count(name, arg, DEFAULT_UNKNOWN)?),
        "range" => FaultKind::Range(parse_count(name, arg, DEFAULT_RANGE)?),
        "chassis" => FaultKind::Chassis(dur(500)?),
        "load" => FaultKind::Load(dur(2000)?),
        "rackload" => FaultKind::RackLoad(dur(500)?),
        "ecucut" => FaultKind::EcuCut(dur(DEFAULT_ECU_CUT.as_millis() as u64)?),
        "ecucrc" => FaultKind::EcuChecksum(parse_count(name, arg, DEFAULT_ECU_CRC)?),
        "ecucounter" => {
            let k = parse_count(name, arg, u32::from(DEFAULT_ECU_COUNTER_SKIP))?;
            // A skip of 16 would look like no jump to Hyundai's 4-bit LKAS11 counter.
            if !(1..=15).contains(&k) {
                return Err(format!("`{s}`: counter skip must be 1..=15"));
            }
            FaultKind::EcuCounter(k as u8)
        }
        _ => {
            return Err(format!(
                "unknown fault `{s}` (cut<D>, crc[xN], counter[xK], dlc[xN], unknown[xN], \
                 range[xN], chassis[<D>], load[<D>], rackload[<D>], ecucut[<D>], ecucrc[xN], \
                 ecucounter[xK])"
            ))
        }
    };
    match k {
        FaultKind::Cut(d) | FaultKind::Chassis(d) | FaultKind::Load(d) | FaultKind::RackLoad(d)
            if d.is_zero() =>
        {
            Err(format!("`{s}`: the duration must be positive"))
        }
        FaultKind::Crc(n) | FaultKind::Dlc(n) if n >= 40 => Err(format!(
            "`{s}`: at most 39 frames (40 ms without a valid frame would be a cut)"
        )),
        FaultKind::EcuCut(d) if d < MIN_ECU_CUT => Err(format!(
            "`{s}`: at least {} ms (twice the EPS's 50 ms dropout time, so that it faults)",
            MIN_ECU_CUT.as_millis()
        )),
        // After the burst the first good frame's counter must jump (a multiple of 16 frames
        // would not, to Hyundai's 4-bit counter), within the EPS's 1 s fault hold.
        FaultKind::EcuChecksum(n) if n > 15 => Err(format!(
            "`{s}`: at most 15 frames (the counter after them must jump: Hyundai's has 4 bits)"
        )),
        _ => Ok(k),
    }
}

/// The faults of a soak, in time order.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct FaultSchedule {
    /// Events sorted by time.
    pub events: Vec<FaultEvent>,
}

impl fmt::Display for FaultSchedule {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if self.events.is_empty() {
            return write!(f, "none");
        }
        let parts: Vec<String> = self
            .events
            .iter()
            .map(|e| format!("{}@{}", e.kind, fmt_duration(e.at)))
            .collect();
        write!(f, "{}", parts.join(","))
    }
}

impl FaultSchedule {
    /// Parses a SPEC (see the module documentation); the result is sorted by time.
    pub fn parse(spec: &str) -> Result<Self, String> {
        let spec = spec.trim();
        if spec.is_empty() || spec == "none" {
            return Ok(Self::default());
        }
        let mut events = Vec::new();
        for item in spec.split(',').map(str::trim).filter(|s| !s.is_empty()) {
            let (k, at) = item
                .split_once('@')
                .ok_or_else(|| format!("`{item}`: expected KIND@TIME, e.g. cut100ms@10s"))?;
            events.push(FaultEvent {
                at: parse_duration(at).map_err(|e| format!("`{item}`: {e}"))?,
                kind: parse_kind(k.trim())?,
            });
        }
        events.sort_by_key(|e| e.at);
        Ok(Self { events })
    }

    /// The time one round of `one_round` takes after the warm-up.
    pub fn round_length(one_round: &[FaultKind], t: &Timing) -> Duration {
        one_round.iter().map(|k| need(k, t)).sum()
    }

    /// As many whole rounds of `one_round` (e.g. [`FaultKind::default_round`]) as fit in
    /// `duration` after the warm-up (a 90 s soak: one round of the 9 default kinds; 30
    /// minutes: 23 rounds, 207 faults), each fault with the time [`need`] says it takes,
    /// spread. Too short a `duration` for one round is an error that says how long is needed.
    pub fn rounds_of(
        one_round: Vec<FaultKind>,
        duration: Duration,
        t: &Timing,
    ) -> Result<Self, String> {
        let round: Duration = one_round.iter().map(|k| need(k, t)).sum();
        let rounds = if round.is_zero() {
            1
        } else {
            (duration.saturating_sub(t.warmup).as_secs_f64() / round.as_secs_f64()).floor() as usize
        };
        let kinds = one_round
            .iter()
            .copied()
            .cycle()
            .take(one_round.len() * rounds.max(1))
            .collect();
        Self::spread(kinds, duration, t)
    }

    /// `kinds` in order, spread over `duration` as [`FaultSchedule::rounds_of`] does.
    pub fn spread(kinds: Vec<FaultKind>, duration: Duration, t: &Timing) -> Result<Self, String> {
        let needed: Duration = kinds.iter().map(|k| need(k, t)).sum();
        let total = t.warmup + needed;
        if total > duration {
            return Err(format!(
                "the schedule needs {:.1} s ({:.1} s warm-up + {:.1} s for {} faults), the soak \
                 lasts {:.1} s: lengthen --duration or give --faults",
                total.as_secs_f64(),
                t.warmup.as_secs_f64(),
                needed.as_secs_f64(),
                kinds.len(),
                duration.as_secs_f64()
            ));
        }
        let spare = if kinds.is_empty() {
            Duration::ZERO
        } else {
            (duration - total) / kinds.len() as u32
        };
        let mut at = t.warmup;
        let mut events = Vec::new();
        for k in kinds {
            // Round to whole milliseconds for a readable SPEC.
            let ms = Duration::from_millis(at.as_millis() as u64);
            events.push(FaultEvent { at: ms, kind: k });
            at += need(&k, t) + spare;
        }
        Ok(Self { events })
    }

    /// Checks that every event fits: the first after the warm-up, each with its reference
    /// period clean of the previous event's disturbance, the last checked before the end.
    pub fn check(&self, duration: Duration, t: &Timing) -> Result<(), String> {
        let mut prev: Option<&FaultEvent> = None;
        for e in &self.events {
            let w = e.windows(t);
            if e.at < t.warmup {
                return Err(format!(
                    "{}@{}: faults start after the {:.1} s warm-up",
                    e.kind,
                    fmt_duration(e.at),
                    t.warmup.as_secs_f64()
                ));
            }
            if let Some(p) = prev {
                let pw = p.windows(t);
                let clean_from = pw.end + t.settle;
                if w.ref_start < clean_from {
                    return Err(format!(
                        "{}@{} comes too soon after {}@{}: it needs {:.2} s from it (fault, \
                         {:.1} s settle, {:.1} s reference period, {:.1} s margin)",
                        e.kind,
                        fmt_duration(e.at),
                        p.kind,
                        fmt_duration(p.at),
                        need(&p.kind, t).as_secs_f64(),
                        t.settle.as_secs_f64(),
                        t.period.as_secs_f64(),
                        t.margin.as_secs_f64()
                    ));
                }
            }
            if w.check_end > duration {
                return Err(format!(
                    "{}@{}: its recovery check ends at {:.1} s, after the soak's {:.1} s",
                    e.kind,
                    fmt_duration(e.at),
                    w.check_end.as_secs_f64(),
                    duration.as_secs_f64()
                ));
            }
            prev = Some(e);
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ms(v: u64) -> Duration {
        Duration::from_millis(v)
    }

    #[test]
    fn soak_schedule_durations_parse() {
        assert_eq!(parse_duration("100ms").unwrap(), ms(100));
        assert_eq!(parse_duration("1.5s").unwrap(), ms(1500));
        assert_eq!(parse_duration("1m30s").unwrap(), ms(90_000));
        assert_eq!(parse_duration("2h").unwrap(), ms(7_200_000));
        assert_eq!(parse_duration("60").unwrap(), ms(60_000));
        assert!(parse_duration("10x").is_err());
        assert!(parse_duration("s").is_err());
        assert!(parse_duration("").is_err());
        assert!(parse_duration("-1s").is_err());
    }

    #[test]
    fn soak_schedule_spec_parses_every_kind() {
        let s = FaultSchedule::parse(
            "cut1s@20s, cut100ms@10s,crc@30s,counterx5@34s,dlcx2@38s,unknownx50@42s,range@46s,\
             chassis@50s,load3s@56s,chassis1s@70s,crcx7@80s",
        )
        .unwrap();
        let kinds: Vec<FaultKind> = s.events.iter().map(|e| e.kind).collect();
        assert_eq!(
            kinds,
            vec![
                FaultKind::Cut(ms(100)),
                FaultKind::Cut(ms(1000)),
                FaultKind::Crc(DEFAULT_CRC),
                FaultKind::Counter(5),
                FaultKind::Dlc(2),
                FaultKind::Unknown(50),
                FaultKind::Range(DEFAULT_RANGE),
                FaultKind::Chassis(ms(500)),
                FaultKind::Load(ms(3000)),
                FaultKind::Chassis(ms(1000)),
                FaultKind::Crc(7),
            ]
        );
        assert_eq!(s.events[0].at, ms(10_000));
        // Display gives a SPEC that parses back to the same schedule.
        assert_eq!(FaultSchedule::parse(&s.to_string()).unwrap(), s);
        assert_eq!(FaultSchedule::parse("none").unwrap().events.len(), 0);
    }

    #[test]
    fn soak_schedule_rack_load_pause_over_can() {
        let s = FaultSchedule::parse("rackload@10s,rackload200ms@20s").unwrap();
        assert_eq!(s.events[0].kind, FaultKind::RackLoad(ms(500)));
        assert_eq!(s.events[1].kind, FaultKind::RackLoad(ms(200)));
        assert_eq!(FaultSchedule::parse(&s.to_string()).unwrap(), s);
        assert!(s.events[0].kind.disturbs_outputs());
        assert_eq!(s.events[0].kind.active(), ms(600));
        assert!(FaultSchedule::parse("rackload0s@10s").is_err());
        let t = Timing::default();
        let d = Duration::from_secs(90);
        let over_can =
            FaultSchedule::rounds_of(FaultKind::default_round(true, false), d, &t).unwrap();
        over_can.check(d, &t).unwrap();
        let kinds: Vec<&str> = over_can.events.iter().map(|e| e.kind.name()).collect();
        assert!(
            kinds.contains(&"rackload") && !kinds.contains(&"chassis"),
            "{kinds:?}"
        );
        assert_eq!(over_can.events.len(), 9);
    }

    #[test]
    fn soak_schedule_ecu_stream_faults_parse_and_fill_a_longer_default_round() {
        let s = FaultSchedule::parse(
            "ecucut@10s,ecucut1s@20s,ecucrc@30s,ecucrcx2@40s,ecucounterx5@50s",
        )
        .unwrap();
        let kinds: Vec<FaultKind> = s.events.iter().map(|e| e.kind).collect();
        assert_eq!(
            kinds,
            vec![
                FaultKind::EcuCut(ms(200)),
                FaultKind::EcuCut(ms(1000)),
                FaultKind::EcuChecksum(DEFAULT_ECU_CRC),
                FaultKind::EcuChecksum(2),
                FaultKind::EcuCounter(5),
            ]
        );
        assert_eq!(FaultSchedule::parse(&s.to_string()).unwrap(), s);
        assert!(kinds
            .iter()
            .all(|k| k.in_ecu_stream() && k.disturbs_outputs()));
        assert_eq!(kinds[0].active(), ms(1700));
        assert_eq!(kinds[3].active(), ms(1520));
        // Detected from the break of the requests on, not from after the EPS's recovery.
        let w = s.events[0].windows(&Timing::default());
        assert_eq!((w.end, w.detect_end), (ms(11_700), ms(10_700)));
        assert_eq!(
            FaultSchedule::parse("ecucrcx15@10s,ecucounterx15@30s")
                .unwrap()
                .events[0]
                .kind,
            FaultKind::EcuChecksum(15)
        );
        for bad in [
            "ecucut50ms@10s",
            "ecucrcx0@10s",
            "ecucrcx16@10s",
            "ecucounterx16@10s",
            "ecucrc3@10s",
        ] {
            assert!(FaultSchedule::parse(bad).is_err(), "{bad} should not parse");
        }
        let e = FaultSchedule::parse("ecucut99ms@10s").unwrap_err();
        assert!(e.contains("at least 100 ms"), "{e}");
        // With a car profile the default round has them after the others; 90 s holds none.
        let t = Timing::default();
        let round = FaultKind::default_round(false, true);
        assert_eq!(round.len(), 12);
        assert_eq!(round.iter().filter(|k| k.in_ecu_stream()).count(), 3);
        let length = FaultSchedule::round_length(&round, &t);
        assert!(FaultSchedule::rounds_of(round.clone(), Duration::from_secs(90), &t).is_err());
        let d = t.warmup + length + Duration::from_secs(1);
        let s = FaultSchedule::rounds_of(round, d, &t).unwrap();
        s.check(d, &t).unwrap();
        assert_eq!(s.events.len(), 12);
    }

    #[test]
    fn soak_schedule_spec_errors() {
        for bad in [
            "cut",           // no time
            "cut@",          // empty time
            "boom@1s",       // unknown kind
            "crc5@1s",       // count without x
            "counterx16@1s", // would look like a repeated frame
            "counterx0@1s",
            "crcx40@1s", // that is a cut
            "cut0s@1s",
            "load3q@1s",
        ] {
            assert!(FaultSchedule::parse(bad).is_err(), "{bad} should not parse");
        }
    }

    #[test]
    fn soak_schedule_default_fits_90s_and_passes_check() {
        let t = Timing::default();
        let d = Duration::from_secs(90);
        let s = FaultSchedule::rounds_of(FaultKind::defaults(), d, &t).unwrap();
        assert_eq!(s.events.len(), 9);
        let names: std::collections::BTreeSet<&str> =
            s.events.iter().map(|e| e.kind.name()).collect();
        assert_eq!(names.len(), 8, "every kind once (cut twice)");
        s.check(d, &t).unwrap();
        assert!(s.events[0].at >= t.warmup);
        // Spread: the last check ends within the run, not much before its end.
        let last = s.events.last().unwrap().windows(&t);
        assert!(last.check_end <= d && last.check_end > d - Duration::from_secs(3));
        // Too short a soak for the default schedule is an error that says why.
        let e = FaultSchedule::rounds_of(FaultKind::defaults(), Duration::from_secs(60), &t)
            .unwrap_err();
        assert!(e.contains("needs"), "{e}");
        // A long soak repeats the round as often as it fits, over the whole run.
        let long =
            FaultSchedule::rounds_of(FaultKind::defaults(), Duration::from_secs(1800), &t).unwrap();
        long.check(Duration::from_secs(1800), &t).unwrap();
        assert_eq!(long.events.len() % 9, 0);
        assert!(long.events.len() >= 9 * 15, "{} faults", long.events.len());
        let last = long.events.last().unwrap().windows(&t);
        assert!(last.check_end > Duration::from_secs(1780));
    }

    #[test]
    fn soak_schedule_check_rejects_crowded_and_late_events() {
        let t = Timing::default();
        let d = Duration::from_secs(60);
        // Second cut's reference period overlaps the first cut's settle time.
        let s = FaultSchedule::parse("cut1s@10s,crc@17s").unwrap();
        assert!(s.check(d, &t).unwrap_err().contains("too soon"));
        assert!(FaultSchedule::parse("cut1s@10s,crc@17.2s")
            .unwrap()
            .check(d, &t)
            .is_ok());
        assert!(FaultSchedule::parse("crc@2s")
            .unwrap()
            .check(d, &t)
            .is_err());
        assert!(FaultSchedule::parse("load@57s")
            .unwrap()
            .check(d, &t)
            .unwrap_err()
            .contains("after the soak"));
    }

    #[test]
    fn soak_schedule_windows() {
        let t = Timing::default();
        let e = FaultEvent {
            at: ms(10_000),
            kind: FaultKind::Cut(ms(1000)),
        };
        let w = e.windows(&t);
        assert_eq!(w.end, ms(11_000));
        assert_eq!(w.check_start, ms(15_000));
        assert_eq!(w.check_end, ms(17_000));
        assert_eq!((w.ref_start, w.ref_end), (ms(7_900), ms(9_900)));
        // A benign fault is checked from its start.
        let e = FaultEvent {
            at: ms(10_000),
            kind: FaultKind::Load(ms(2000)),
        };
        assert_eq!(e.windows(&t).check_start, ms(10_000));
    }
}
