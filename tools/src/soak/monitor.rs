//! The soak's view of the wire: every frame the simulator sends and every frame the plant
//! sends back goes through a [`Monitor`] (via [`Tap`], a transport wrapper around the
//! simulator's end of the link). It decodes and checks each output frame (CRC, DLC, range,
//! alive counter), accounts for what was injected on the wire, and keeps the recent SWA,
//! PLANT_STATUS and PLANT_DIAG history in preallocated rings (so a long soak's memory stays
//! flat) for the per-fault detection and recovery checks. With a car profile it also reads
//! the EPS's frames as the car's code does (checksums, counters, the EPS state) and counts
//! the ECU's torque requests.

use io_can::profile::{CarProfile, EpsReader, EpsState};
use io_can::{Database, Frame, Layout, RxFrame, Transport, TransportError};
use std::sync::{Arc, Mutex};
use std::time::Duration;

/// A fixed-capacity ring (allocated once; pushing overwrites the oldest element).
#[derive(Debug, Clone)]
pub struct Ring<T: Copy + Default> {
    buf: Vec<T>,
    next: usize,
    len: usize,
}

impl<T: Copy + Default> Ring<T> {
    /// A ring of `cap` elements (at least 1).
    pub fn new(cap: usize) -> Self {
        Self {
            buf: vec![T::default(); cap.max(1)],
            next: 0,
            len: 0,
        }
    }
    /// Appends, overwriting the oldest when full.
    pub fn push(&mut self, v: T) {
        let cap = self.buf.len();
        self.buf[self.next] = v;
        self.next = (self.next + 1) % cap;
        self.len = (self.len + 1).min(cap);
    }
    /// Oldest to newest.
    pub fn iter(&self) -> impl Iterator<Item = &T> {
        let cap = self.buf.len();
        let start = (self.next + cap - self.len) % cap;
        (0..self.len).map(move |i| &self.buf[(start + i) % cap])
    }
}

/// One decoded PLANT_STATUS.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct StatusSample {
    /// Receive time, monotonic ns.
    pub t_ns: u64,
    /// PS_Mode.
    pub mode: u8,
    /// PS_CanFaults.
    pub can_faults: u16,
    /// PS_PlantFaults.
    pub plant_faults: u16,
    /// PS_Overruns.
    pub overruns: u16,
}

/// One decoded PLANT_DIAG: link-lost, crc, counter, dlc, unknown, range, dropped.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct DiagSample {
    /// Receive time, monotonic ns.
    pub t_ns: u64,
    /// The counters (modulo their field sizes, [`DIAG_BITS`]).
    pub counters: [u8; 7],
}

/// The EPS state as the car's code read it from an EPS frame.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct EpsSample {
    /// Receive time, monotonic ns.
    pub t_ns: u64,
    /// The newest state the EPS's frames reported.
    pub state: EpsState,
}

/// Field sizes of the PLANT_DIAG counters (default DBC).
pub const DIAG_BITS: [u32; 7] = [4, 8, 8, 8, 8, 8, 8];
/// Names of the PLANT_DIAG counters.
pub const DIAG_NAMES: [&str; 7] = [
    "link_lost",
    "crc",
    "counter",
    "dlc",
    "unknown_id",
    "range",
    "dropped",
];

/// What the checks of the plant's output frames found.
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize)]
pub struct OutputCheck {
    /// Frames per message: STEERING_STATE, RACK_STATE, PLANT_STATUS, PLANT_DIAG.
    pub frames: [u64; 4],
    /// Frames with an id the DBC does not define as an output.
    pub unknown_ids: u64,
    /// Frames with a bad CRC.
    pub bad_crc: u64,
    /// Frames with a wrong DLC.
    pub bad_dlc: u64,
    /// Values outside the DBC range or at its clamp limit.
    pub out_of_range: u64,
    /// Decoded values that were not finite.
    pub non_finite: u64,
    /// Alive-counter gaps per message (frames lost between plant and simulator).
    pub counter_gaps: [u64; 4],
    /// Repeated alive counters per message.
    pub counter_repeats: [u64; 4],
    /// Largest gap between consecutive STEERING_STATE frames, ns.
    pub steering_gap_max_ns: u64,
    /// Smallest / largest SWA, rad.
    pub swa_min: f64,
    pub swa_max: f64,
    /// Smallest / largest rack force, N.
    pub force_min: f64,
    pub force_max: f64,
    /// With a car profile: the EPS's frames, and of them those with a wrong length, a bad
    /// checksum or a counter that did not advance by one.
    pub car_frames: u64,
    pub car_bad: u64,
}

impl OutputCheck {
    /// Frames decoded in total.
    pub fn total(&self) -> u64 {
        self.frames.iter().sum()
    }
    /// Frames or values that break the "valid output" invariant.
    pub fn bad(&self) -> u64 {
        self.unknown_ids
            + self.bad_crc
            + self.bad_dlc
            + self.out_of_range
            + self.non_finite
            + self.car_bad
    }
}

/// A gap this close to the link timeout may be seen on either side of it by the bridge, whose
/// receive times lag the wire's by its poll period and the platform's stalls, ns.
pub const NEAR_TIMEOUT_NS: u64 = 10_000_000;
/// Long gaps the monitor keeps with their times (one per cut or platform stall: a few per
/// minute at most).
pub const MAX_LONG_GAPS: usize = 100_000;

/// What went on the wire from the simulator (counted exactly as the bridge should see it).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct WireCounts {
    /// DRIVER_TORQUE frames sent (any).
    pub torque_frames: u64,
    /// DRIVER_TORQUE with a bad CRC (right DLC).
    pub bad_crc: u64,
    /// DRIVER_TORQUE with a wrong DLC.
    pub bad_dlc: u64,
    /// Frames with an id the plant does not take.
    pub unknown_ids: u64,
    /// Valid DRIVER_TORQUE with a torque outside the DBC range.
    pub out_of_range: u64,
    /// Counter jumps between consecutive valid DRIVER_TORQUE frames.
    pub counter_jumps: u64,
    /// Counter values skipped by those jumps.
    pub counter_skipped: u64,
    /// Repeated counters.
    pub counter_repeats: u64,
    /// Gaps between valid DRIVER_TORQUE frames longer than the link timeout.
    pub gaps_over_timeout: u64,
    /// Largest gap between valid DRIVER_TORQUE frames after the first, ns.
    pub max_gap_ns: u64,
    /// Gaps within [`NEAR_TIMEOUT_NS`] of the link timeout or longer (those the bridge may
    /// count differently, its receive times being a little later than the wire's).
    pub near_gaps: u64,
    /// Other inbound frames (VEHICLE_SPEED, ADAS_REQUEST).
    pub other_inbound: u64,
    /// With a car profile: the ECU's torque requests.
    pub ecu_requests: u64,
}

/// Streaming monitor of both directions; see the module documentation.
#[derive(Debug, Clone)]
pub struct Monitor {
    layout: Layout,
    link_timeout_ns: u64,
    /// Output checks so far.
    pub out: OutputCheck,
    /// Wire accounting of the inputs so far.
    pub wire: WireCounts,
    /// SWA (t ns, rad) of recent STEERING_STATE frames.
    pub swa: Ring<(u64, f64)>,
    /// Recent PLANT_STATUS.
    pub status: Ring<StatusSample>,
    /// Recent PLANT_DIAG.
    pub diag: Ring<DiagSample>,
    /// (start, length) ns of every gap longer than the link timeout minus [`NEAR_TIMEOUT_NS`]
    /// (the scheduled cuts and any the platform caused).
    pub long_gaps: Vec<(u64, u64)>,
    /// Newest PLANT_STATUS.
    pub last_status: StatusSample,
    /// Newest SWA, rad.
    pub last_swa: f64,
    /// A description of the first bad output frame.
    pub first_bad: Option<String>,
    /// With a car profile: the EPS's frames read as the car's code reads them.
    pub car: Option<EpsReader>,
    /// Recent EPS states (one per EPS frame).
    pub eps: Ring<EpsSample>,
    /// (start, length) ns of every gap between the ECU's requests longer than the EPS's
    /// dropout time minus [`NEAR_TIMEOUT_NS`] (the scheduled ECU cuts and platform stalls).
    pub ecu_long_gaps: Vec<(u64, u64)>,
    /// The EPS's dropout time, ns (its request period times its dropout periods).
    ecu_dropout_ns: u64,
    last_ecu_request_ns: Option<u64>,
    last_out_counter: [Option<u8>; 4],
    last_steering_ns: Option<u64>,
    last_in_counter: Option<u8>,
    last_valid_torque_ns: Option<u64>,
}

fn at_limit(v: f64, sig: &io_can::SignalDesc) -> bool {
    let half = sig.factor.abs() * 0.5;
    v <= sig.min + half || v >= sig.max - half
}

impl Monitor {
    /// A monitor for `db`'s layout keeping `history` of SWA (1 kHz), status (100 Hz) and
    /// diag (10 Hz) frames; `link_timeout` as the bridge's.
    pub fn new(db: &Database, history: Duration, link_timeout: Duration) -> anyhow::Result<Self> {
        let s = history.as_secs_f64().max(1.0);
        Ok(Self {
            layout: Layout::from_db(db)?,
            link_timeout_ns: link_timeout.as_nanos() as u64,
            out: OutputCheck::default(),
            wire: WireCounts::default(),
            swa: Ring::new((s * 1100.0) as usize),
            status: Ring::new((s * 120.0) as usize),
            diag: Ring::new((s * 15.0) as usize),
            long_gaps: Vec::new(),
            last_status: StatusSample::default(),
            last_swa: 0.0,
            first_bad: None,
            car: None,
            eps: Ring::new(1),
            ecu_long_gaps: Vec::new(),
            ecu_dropout_ns: 0,
            last_ecu_request_ns: None,
            last_out_counter: [None; 4],
            last_steering_ns: None,
            last_in_counter: None,
            last_valid_torque_ns: None,
        })
    }

    /// Reads `profile`'s EPS frames too, keeping `history` of their states.
    pub fn with_car(
        mut self,
        profile: &'static CarProfile,
        history: Duration,
    ) -> Result<Self, String> {
        let frames_per_s: f64 = profile.outputs.iter().map(|m| 1e3 / m.period_ms).sum();
        let s = history.as_secs_f64().max(1.0);
        self.eps = Ring::new((s * frames_per_s * 1.2) as usize);
        self.car = Some(EpsReader::new(profile)?);
        self.ecu_dropout_ns = self.ecu_dropout().as_nanos() as u64;
        Ok(self)
    }

    /// The car EPS's dropout time (zero without a car profile).
    pub fn ecu_dropout(&self) -> Duration {
        self.car.as_ref().map_or(Duration::ZERO, |r| {
            let p = r.profile();
            Duration::from_secs_f64(p.behaviour.dropout_periods * p.request.period_ms * 1e-3)
        })
    }

    /// An ECU request sent at `t_ns`: its gap since the previous one, kept when long.
    fn on_ecu_request(&mut self, t_ns: u64) {
        self.wire.ecu_requests += 1;
        if let Some(p) = self.last_ecu_request_ns {
            let gap = t_ns.saturating_sub(p);
            if gap + NEAR_TIMEOUT_NS > self.ecu_dropout_ns
                && self.ecu_long_gaps.len() < MAX_LONG_GAPS
            {
                self.ecu_long_gaps.push((p, gap));
            }
        }
        self.last_ecu_request_ns = Some(t_ns);
    }

    /// An EPS frame of the car profile (true), read and checked; false for any other frame.
    fn on_car_output(&mut self, t_ns: u64, f: &Frame) -> bool {
        let Some(reader) = self.car.as_mut() else {
            return false;
        };
        if !reader.on_frame(f) {
            return false;
        }
        let r = *reader.report();
        let bad = r.dlc_errors + r.checksum_errors + r.counter_errors;
        self.out.car_frames = r.frames;
        if bad > self.out.car_bad {
            self.out.car_bad = bad;
            self.bad(t_ns, f, "car EPS frame: wrong length, checksum or counter");
        }
        if let Some(state) = r.state {
            self.eps.push(EpsSample { t_ns, state });
        }
        true
    }

    fn bad(&mut self, t_ns: u64, f: &Frame, why: &str) {
        if self.first_bad.is_none() {
            self.first_bad = Some(format!(
                "t {} ns: id {:#x} dlc {} data {:02x?}: {why}",
                t_ns, f.id, f.dlc, f.data
            ));
        }
    }

    fn value(&mut self, t_ns: u64, f: &Frame, s: &io_can::layout::Scaled, what: &str) -> f64 {
        let d = s.sig.decode(&f.data);
        if !d.value.is_finite() {
            self.out.non_finite += 1;
            self.bad(t_ns, f, &format!("{what} not finite"));
        } else if !d.in_range || at_limit(d.value, &s.sig) {
            self.out.out_of_range += 1;
            self.bad(t_ns, f, &format!("{what} = {} out of range", d.value));
        }
        d.value * s.si
    }

    /// A frame the plant sent, received at `t_ns`.
    pub fn on_output(&mut self, t_ns: u64, f: &Frame) {
        if self.on_car_output(t_ns, f) {
            return;
        }
        let l = self.layout;
        let which = [
            l.steering.map(|m| m.msg),
            l.rack.map(|m| m.msg),
            l.status.map(|m| m.msg),
            l.diag.map(|m| m.msg),
        ]
        .iter()
        .position(|m| m.is_some_and(|m| m.matches(f)));
        let Some(i) = which else {
            self.out.unknown_ids += 1;
            self.bad(t_ns, f, "id not an output of the DBC");
            return;
        };
        self.out.frames[i] += 1;
        let msg = match i {
            0 => l.steering.map(|m| m.msg),
            1 => l.rack.map(|m| m.msg),
            2 => l.status.map(|m| m.msg),
            _ => l.diag.map(|m| m.msg),
        }
        .expect("matched above");
        if f.dlc != msg.dlc {
            self.out.bad_dlc += 1;
            self.bad(t_ns, f, "wrong DLC");
            return;
        }
        if let Some(e2e) = msg.e2e {
            match e2e.check(f) {
                io_can::e2e::E2eCheck::BadCrc => {
                    self.out.bad_crc += 1;
                    self.bad(t_ns, f, "bad CRC");
                    return;
                }
                io_can::e2e::E2eCheck::Ok(c) => {
                    if let Some(last) = self.last_out_counter[i] {
                        match e2e.delta(last, c) {
                            1 => {}
                            0 => self.out.counter_repeats[i] += 1,
                            d => self.out.counter_gaps[i] += u64::from(d - 1),
                        }
                    }
                    self.last_out_counter[i] = Some(c);
                }
            }
        }
        match i {
            0 => {
                let s = l.steering.expect("matched");
                let swa = self.value(t_ns, f, &s.swa, "SS_SWA");
                self.value(t_ns, f, &s.rate, "SS_SWARate");
                if self.out.frames[0] == 1 {
                    (self.out.swa_min, self.out.swa_max) = (swa, swa);
                }
                self.out.swa_min = self.out.swa_min.min(swa);
                self.out.swa_max = self.out.swa_max.max(swa);
                if let Some(p) = self.last_steering_ns {
                    self.out.steering_gap_max_ns =
                        self.out.steering_gap_max_ns.max(t_ns.saturating_sub(p));
                }
                self.last_steering_ns = Some(t_ns);
                self.last_swa = swa;
                self.swa.push((t_ns, swa));
            }
            1 => {
                let r = l.rack.expect("matched");
                self.value(t_ns, f, &r.position, "RS_Position");
                let force = self.value(t_ns, f, &r.force, "RS_Force");
                if self.out.frames[1] == 1 {
                    (self.out.force_min, self.out.force_max) = (force, force);
                }
                self.out.force_min = self.out.force_min.min(force);
                self.out.force_max = self.out.force_max.max(force);
            }
            2 => {
                let s = l.status.expect("matched");
                let st = StatusSample {
                    t_ns,
                    mode: s.mode.raw_bits(&f.data) as u8,
                    can_faults: s.can_faults.raw_bits(&f.data) as u16,
                    plant_faults: s.plant_faults.raw_bits(&f.data) as u16,
                    overruns: s.overruns.raw_bits(&f.data) as u16,
                };
                self.last_status = st;
                self.status.push(st);
            }
            _ => {
                let d = l.diag.expect("matched");
                let r = |s: &io_can::SignalDesc| s.raw_bits(&f.data) as u8;
                self.diag.push(DiagSample {
                    t_ns,
                    counters: [
                        r(&d.link_lost),
                        r(&d.crc),
                        r(&d.counter),
                        r(&d.dlc),
                        r(&d.unknown),
                        r(&d.range),
                        r(&d.dropped),
                    ],
                });
            }
        }
    }

    /// A frame the simulator sent at `t_ns`.
    pub fn on_input(&mut self, t_ns: u64, f: &Frame) {
        let request_id = self.car.as_ref().map(|r| r.profile().request.id);
        if !f.extended && request_id == Some(f.id) {
            self.on_ecu_request(t_ns);
            return;
        }
        let l = self.layout;
        if l.driver.msg.matches(f) {
            self.wire.torque_frames += 1;
            if f.dlc != l.driver.msg.dlc {
                self.wire.bad_dlc += 1;
                return;
            }
            let mut counter = None;
            if let Some(e2e) = l.driver.msg.e2e {
                match e2e.check(f) {
                    io_can::e2e::E2eCheck::BadCrc => {
                        self.wire.bad_crc += 1;
                        return;
                    }
                    io_can::e2e::E2eCheck::Ok(c) => counter = Some((e2e, c)),
                }
            }
            // The bridge forgets the counter when the link was lost.
            if let Some(p) = self.last_valid_torque_ns {
                let gap = t_ns.saturating_sub(p);
                self.wire.max_gap_ns = self.wire.max_gap_ns.max(gap);
                if gap + NEAR_TIMEOUT_NS > self.link_timeout_ns {
                    if self.long_gaps.len() < MAX_LONG_GAPS {
                        self.long_gaps.push((p, gap));
                    }
                    if gap.abs_diff(self.link_timeout_ns) < NEAR_TIMEOUT_NS {
                        self.wire.near_gaps += 1;
                    }
                }
                if gap > self.link_timeout_ns {
                    self.wire.gaps_over_timeout += 1;
                    self.last_in_counter = None;
                }
            }
            if let Some((e2e, c)) = counter {
                if let Some(last) = self.last_in_counter {
                    match e2e.delta(last, c) {
                        1 => {}
                        0 => {
                            self.wire.counter_repeats += 1;
                            return; // dropped by the bridge: neither time nor counter count
                        }
                        d => {
                            self.wire.counter_jumps += 1;
                            self.wire.counter_skipped += u64::from(d - 1);
                        }
                    }
                }
                self.last_in_counter = Some(c);
            }
            self.last_valid_torque_ns = Some(t_ns);
            if !l.driver.torque.sig.decode(&f.data).in_range {
                self.wire.out_of_range += 1;
            }
        } else if l.inbound().any(|(_, m)| m.matches(f)) {
            self.wire.other_inbound += 1;
        } else {
            self.wire.unknown_ids += 1;
        }
    }

    /// SWA samples with `from <= t <= to` (allocates; off the hot path).
    pub fn swa_between(&self, from: u64, to: u64) -> Vec<(u64, f64)> {
        self.swa
            .iter()
            .filter(|(t, _)| *t >= from && *t <= to)
            .copied()
            .collect()
    }
    /// Status samples with `from <= t <= to`.
    pub fn status_between(&self, from: u64, to: u64) -> Vec<StatusSample> {
        self.status
            .iter()
            .filter(|s| s.t_ns >= from && s.t_ns <= to)
            .copied()
            .collect()
    }
    /// EPS states with `from <= t <= to`.
    pub fn eps_between(&self, from: u64, to: u64) -> Vec<EpsSample> {
        self.eps
            .iter()
            .filter(|s| s.t_ns >= from && s.t_ns <= to)
            .copied()
            .collect()
    }
    /// The newest diag sample at or before `t`.
    pub fn diag_at(&self, t: u64) -> Option<DiagSample> {
        self.diag.iter().filter(|d| d.t_ns <= t).last().copied()
    }
}

/// A transport that shows every frame to a [`Monitor`] (sent: `on_input`, received:
/// `on_output`) and otherwise passes through.
pub struct Tap<T: Send + 'static> {
    inner: Option<T>,
    mon: Arc<Mutex<Monitor>>,
    keep: Option<Arc<Mutex<Vec<T>>>>,
}

impl<T: Send + 'static> Tap<T> {
    /// Wraps `inner`.
    pub fn new(inner: T, mon: Arc<Mutex<Monitor>>) -> Self {
        Self {
            inner: Some(inner),
            mon,
            keep: None,
        }
    }
    /// When the tap is dropped, its transport goes into `keep` instead of being closed (so
    /// the other end does not see a closed link while it is still running).
    pub fn keep_alive_in(mut self, keep: Arc<Mutex<Vec<T>>>) -> Self {
        self.keep = Some(keep);
        self
    }
    fn port(&mut self) -> &mut T {
        self.inner.as_mut().expect("present until drop")
    }
    fn seen(&self, r: &Result<Option<RxFrame>, TransportError>) {
        if let Ok(Some(rx)) = r {
            if let Ok(mut m) = self.mon.lock() {
                m.on_output(rx.timestamp_ns, &rx.frame);
            }
        }
    }
}

impl<T: Send + 'static> Drop for Tap<T> {
    fn drop(&mut self) {
        if let (Some(k), Some(p)) = (&self.keep, self.inner.take()) {
            if let Ok(mut k) = k.lock() {
                k.push(p);
            }
        }
    }
}

impl<T: Transport + Send + 'static> Transport for Tap<T> {
    fn send(&mut self, frame: &Frame) -> Result<(), TransportError> {
        let r = self.port().send(frame);
        if r.is_ok() {
            if let Ok(mut m) = self.mon.lock() {
                m.on_input(io_can::monotonic_ns(), frame);
            }
        }
        r
    }
    fn try_recv(&mut self) -> Result<Option<RxFrame>, TransportError> {
        let r = self.port().try_recv();
        self.seen(&r);
        r
    }
    fn recv_timeout(&mut self, timeout: Duration) -> Result<Option<RxFrame>, TransportError> {
        let r = self.port().recv_timeout(timeout);
        self.seen(&r);
        r
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use io_can::{Bridge, BridgeConfig, DriverEncoder, PlantOutputs, MAX_OUTPUT_FRAMES};

    fn db() -> Database {
        Database::parse(io_can::DEFAULT_DBC).unwrap()
    }

    fn mon() -> Monitor {
        Monitor::new(&db(), Duration::from_secs(5), Duration::from_millis(50)).unwrap()
    }

    #[test]
    fn soak_ring_keeps_newest_in_order() {
        let mut r = Ring::<u32>::new(3);
        for v in 1..=5 {
            r.push(v);
        }
        assert_eq!(r.iter().copied().collect::<Vec<_>>(), vec![3, 4, 5]);
        assert_eq!(r.iter().count(), 3);
    }

    /// Frames from the real bridge pass; a corrupted one, a lost one and an out-of-range
    /// one are each caught.
    #[test]
    fn soak_monitor_checks_output_frames() {
        let db = db();
        let mut bridge = Bridge::new(&db, &BridgeConfig::default()).unwrap();
        let mut m = mon();
        let mut out = [Frame::default(); MAX_OUTPUT_FRAMES];
        let mut t = 1_000_000_000u64;
        let o = PlantOutputs {
            swa_rad: 0.3,
            rack_force_n: 1500.0,
            mode: 1,
            ..PlantOutputs::default()
        };
        let mut frames = Vec::new();
        for _ in 0..300 {
            let n = bridge.encode_outputs(&o, t, &mut out);
            for f in &out[..n] {
                frames.push((t, *f));
            }
            t += 1_000_000;
        }
        for (t, f) in &frames {
            m.on_output(*t, f);
        }
        assert_eq!(m.out.frames[0], 300);
        assert_eq!(m.out.frames[2], 30);
        assert_eq!(m.out.bad(), 0, "{:?}", m.first_bad);
        assert_eq!(m.out.counter_gaps, [0; 4]);
        assert!((m.last_swa - 0.3).abs() < 1e-3);
        assert_eq!(m.out.steering_gap_max_ns, 1_000_000);

        // Lose one STEERING_STATE, corrupt one, and send an SWA at the DBC's clamp limit.
        let mut m2 = mon();
        let mut lost = 0;
        let mut k = 0;
        for (t, f) in &frames {
            let mut f = *f;
            if f.id == 512 {
                k += 1;
                if k == 40 {
                    lost += 1;
                    continue;
                }
                if k == 80 {
                    f.data[0] ^= 1;
                }
            }
            m2.on_output(*t, &f);
        }
        assert_eq!(lost, 1);
        assert_eq!(m2.out.bad_crc, 1);
        // The lost frame and the corrupted one (its counter never seen) make gaps.
        assert_eq!(m2.out.counter_gaps[0], 2);
        let mut m3 = mon();
        let big = PlantOutputs {
            swa_rad: 100.0, // far beyond the DBC's 900 deg: the bridge clamps to the limit
            ..o
        };
        let mut b3 = Bridge::new(&db, &BridgeConfig::default()).unwrap();
        let n = b3.encode_outputs(&big, t, &mut out);
        for f in &out[..n] {
            m3.on_output(t, f);
        }
        assert_eq!(m3.out.out_of_range, 1);
        assert!(m3.first_bad.as_deref().unwrap().contains("SS_SWA"));
        m3.on_output(t, &Frame::new(0x7FF, &[0; 8]).unwrap());
        assert_eq!(m3.out.unknown_ids, 1);
    }

    /// Wire accounting agrees with what a real bridge counts for the same frames.
    #[test]
    fn soak_monitor_wire_counts_match_bridge() {
        let db = db();
        let mut enc = DriverEncoder::new(&db).unwrap();
        let mut bridge = Bridge::new(&db, &BridgeConfig::default()).unwrap();
        let mut m = mon();
        let mut t = 1_000_000_000u64;
        let send = |f: Frame, t: u64, m: &mut Monitor, b: &mut Bridge| {
            m.on_input(t, &f);
            b.on_frame(&f, t);
            b.poll(t);
        };
        for i in 0..2000u32 {
            t += 1_000_000;
            if (500..600).contains(&i) {
                bridge.poll(t); // a 100 ms cut
                continue;
            }
            let f = match i {
                700..=704 => {
                    let mut f = enc.driver_torque(1.0);
                    enc.corrupt_crc(&mut f);
                    f
                }
                800..=802 => {
                    let mut f = enc.driver_torque(1.0);
                    f.dlc -= 1;
                    f.data[usize::from(f.dlc)] = 0;
                    f
                }
                900 => {
                    enc.skip_driver_counter(3);
                    enc.driver_torque(1.0)
                }
                1000..=1002 => enc.driver_torque_raw(30_000),
                _ => enc.driver_torque(1.0),
            };
            send(f, t, &mut m, &mut bridge);
            if i == 1100 {
                for k in 0..20u8 {
                    send(Frame::new(0x7A0, &[k; 8]).unwrap(), t, &mut m, &mut bridge);
                }
            }
        }
        let s = *bridge.stats();
        let w = m.wire;
        assert_eq!(w.bad_crc, 5);
        assert_eq!(s.crc_errors, w.bad_crc);
        assert_eq!(s.dlc_errors, w.bad_dlc);
        assert_eq!(w.bad_dlc, 3);
        assert_eq!(s.unknown_ids, w.unknown_ids);
        assert_eq!(s.range_errors, w.out_of_range);
        assert_eq!(w.out_of_range, 3);
        assert_eq!(s.counter_errors, w.counter_jumps + w.counter_repeats);
        assert_eq!(w.counter_jumps, 3, "crc burst, dlc burst, the jump");
        assert_eq!(s.lost_frames, w.counter_skipped);
        assert_eq!(w.counter_skipped, 5 + 3 + 3);
        assert_eq!(s.link_lost_events, w.gaps_over_timeout);
        assert_eq!(w.gaps_over_timeout, 1);
    }

    /// With a car profile the EPS's frames are read as the car's code reads them (not as
    /// unknown outputs), a broken one is caught, the states are kept, and the ECU's requests
    /// are counted apart from the plant's own inputs.
    #[test]
    fn soak_monitor_reads_the_car_eps_frames_and_counts_the_ecu_requests() {
        use io_can::profile::{toyota, CarEps, EpsInputs, RequestEncoder};
        let p = &toyota::TSS2;
        let mut m = mon().with_car(p, Duration::from_secs(5)).unwrap();
        let mut eps = CarEps::new(p).unwrap();
        let mut ecu = RequestEncoder::new(p).unwrap();
        let mut out = [Frame::default(); 8];
        let mut frames = Vec::new();
        for ms in 0..1000u64 {
            let t = ms * 1_000_000;
            if ms % 10 == 0 {
                let f = ecu.encode(200.0, true);
                m.on_input(t, &f);
                eps.on_frame(&f, t).unwrap();
            }
            eps.torque_request(t);
            let n = eps.encode_outputs(&EpsInputs::default(), t, &mut out);
            frames.extend(out[..n].iter().map(|f| (t, *f)));
        }
        for (t, f) in &frames {
            m.on_output(*t, f);
        }
        assert_eq!(m.wire.ecu_requests, 100);
        assert_eq!(m.wire.unknown_ids, 0);
        assert_eq!(m.out.unknown_ids, 0);
        assert_eq!(m.out.car_frames, frames.len() as u64);
        assert_eq!((m.out.car_bad, m.out.bad()), (0, 0), "{:?}", m.first_bad);
        let states = m.eps_between(0, u64::MAX);
        assert!(!states.is_empty());
        assert_eq!(
            states.last().unwrap().state,
            io_can::profile::EpsState::Active
        );
        // A corrupted EPS_STATUS is a bad output.
        let (t, mut f) = *frames.iter().rev().find(|(_, f)| f.id == 0x262).unwrap();
        f.data[7] ^= 1;
        m.on_output(t + 1, &f);
        assert_eq!((m.out.car_bad, m.out.bad()), (1, 1));
        assert!(m.first_bad.as_deref().unwrap().contains("car EPS frame"));
    }
}
