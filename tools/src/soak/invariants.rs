//! The soak's verdict, as pure functions of what was measured: per-fault detection and
//! recovery ([`judge_event`]) and the whole-run invariants ([`evaluate`]), each PASS or FAIL
//! with its figure.

use super::monitor::{
    DiagSample, OutputCheck, StatusSample, WireCounts, DIAG_BITS, DIAG_NAMES, NEAR_TIMEOUT_NS,
};
use super::schedule::{FaultEvent, FaultKind, FaultSchedule, Timing};
use io_can::fault as can_fault;
use io_can::BridgeStats;
use serde::Serialize;
use std::time::Duration;

/// PLANT_STATUS PS_PlantFaults bit of a stale chassis (rt-core's `plant::fault::CHASSIS_STALE`).
pub const PLANT_CHASSIS_STALE: u16 = rt_core::runtime::plant::fault::CHASSIS_STALE as u16;
/// PS_PlantFaults bits that report timing, not a fault: the EPAS model catching up after a
/// late tick (`plant::fault::MODEL_LAG`). Overruns are judged by their own invariant; these
/// bits do not make a fault "not cleared".
pub const PLANT_TIMING_BITS: u16 = rt_core::runtime::plant::fault::MODEL_LAG as u16;

/// One line of the verdict; `pass: None` = not judged (the figure says why).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Invariant {
    pub name: String,
    pub pass: Option<bool>,
    pub figure: String,
}

fn inv(name: &str, pass: bool, figure: String) -> Invariant {
    Invariant {
        name: name.into(),
        pass: Some(pass),
        figure,
    }
}

/// The bridge's counters minus what was counted before the first fault (start-up), taken from a
/// PLANT_DIAG frame; the counters PLANT_DIAG does not carry are kept whole.
pub fn bridge_since(stats: &BridgeStats, base: &DiagSample) -> BridgeStats {
    let mut c = stats.diag_counters();
    for (c, b) in c.iter_mut().zip(base.counters) {
        *c = c.saturating_sub(u64::from(b));
    }
    stats.with_diag_counters(c)
}

/// What the simulator emulator reports it injected.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub struct InjectedCounts {
    pub crc: u64,
    pub counter_jumps: u64,
    pub dlc: u64,
    pub unknown: u64,
    pub range: u64,
    pub cuts: u64,
}

impl std::fmt::Display for InjectedCounts {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{} bad-CRC frames, {} counter jumps, {} short frames, {} unknown ids, {} out-of-range \
             torques, {} stream cuts",
            self.crc, self.counter_jumps, self.dlc, self.unknown, self.range, self.cuts
        )
    }
}

/// What a schedule must make the bridge count.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub struct Expected {
    /// Injected (what the emulator must report).
    pub injected: InjectedCounts,
    /// Per PLANT_DIAG counter (link-lost, crc, counter, dlc, unknown, range, dropped).
    pub diag: [u64; 7],
    /// Frames the bridge must see lost through counter jumps.
    pub lost_frames: u64,
}

/// What the link does with the faults.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub struct LinkEnv {
    /// The bridge's DRIVER_TORQUE timeout (link-lost).
    pub link_timeout: Duration,
    /// Unknown ids never reach the bridge (SocketCAN: the kernel filter drops them).
    pub unknown_filtered: bool,
}

impl Default for LinkEnv {
    fn default() -> Self {
        Self {
            link_timeout: Duration::from_millis(50),
            unknown_filtered: false,
        }
    }
}

/// The PLANT_DIAG deltas one fault must cause.
pub fn expected_delta(kind: &FaultKind, env: &LinkEnv) -> [u64; 7] {
    match *kind {
        FaultKind::Cut(d) => [u64::from(d > env.link_timeout), 0, 0, 0, 0, 0, 0],
        FaultKind::Unknown(_) if env.unknown_filtered => [0; 7],
        // The corrupted frames consumed counter values: one jump after the burst.
        FaultKind::Crc(n) => [0, n.into(), 1, 0, 0, 0, n.into()],
        FaultKind::Counter(_) => [0, 0, 1, 0, 0, 0, 0],
        FaultKind::Dlc(n) => [0, 0, 1, n.into(), 0, 0, n.into()],
        FaultKind::Unknown(n) => [0, 0, 0, 0, n.into(), 0, n.into()],
        FaultKind::Range(n) => [0, 0, 0, 0, 0, n.into(), 0],
        // Every RACK_LOAD of a pause is missing, none is bad: no counter.
        FaultKind::Chassis(_) | FaultKind::Load(_) | FaultKind::RackLoad(_) => [0; 7],
    }
}

/// The frames a fault makes the bridge see lost (counter values skipped).
pub fn expected_lost(kind: &FaultKind) -> u64 {
    match *kind {
        FaultKind::Crc(n) | FaultKind::Dlc(n) => n.into(),
        FaultKind::Counter(k) => k.into(),
        _ => 0,
    }
}

/// Sums [`expected_delta`] and the injections over a schedule.
pub fn expected(s: &FaultSchedule, env: &LinkEnv) -> Expected {
    let mut e = Expected::default();
    for ev in &s.events {
        let d = expected_delta(&ev.kind, env);
        for (a, b) in e.diag.iter_mut().zip(d) {
            *a += b;
        }
        e.lost_frames += expected_lost(&ev.kind);
        let i = &mut e.injected;
        match ev.kind {
            FaultKind::Cut(_) => i.cuts += 1,
            FaultKind::Crc(n) => i.crc += u64::from(n),
            FaultKind::Counter(_) => i.counter_jumps += 1,
            FaultKind::Dlc(n) => i.dlc += u64::from(n),
            FaultKind::Unknown(n) => i.unknown += u64::from(n),
            FaultKind::Range(n) => i.range += u64::from(n),
            FaultKind::Chassis(_) | FaultKind::Load(_) | FaultKind::RackLoad(_) => {}
        }
    }
    e
}

/// Counter increase between two PLANT_DIAG samples, modulo each field's size.
pub fn diag_delta(before: &[u8; 7], after: &[u8; 7]) -> [u64; 7] {
    let mut d = [0u64; 7];
    for i in 0..7 {
        let m = 1u64 << DIAG_BITS[i];
        d[i] = (u64::from(after[i]) + m - u64::from(before[i]) % m) % m;
    }
    d
}

/// The PLANT_STATUS bits (PS_CanFaults, PS_PlantFaults) a fault must raise; `None`: a stress
/// the plant must ride through without a fault (CPU load).
pub fn detection_bits(kind: &FaultKind, env: &LinkEnv) -> Option<(u16, u16)> {
    match kind {
        FaultKind::Unknown(_) if env.unknown_filtered => None,
        FaultKind::Cut(_) => Some((can_fault::LINK_LOST, 0)),
        FaultKind::Crc(_) => Some((can_fault::CRC_ERROR, 0)),
        FaultKind::Counter(_) => Some((can_fault::COUNTER_ERROR, 0)),
        FaultKind::Dlc(_) => Some((can_fault::DLC_ERROR, 0)),
        FaultKind::Unknown(_) => Some((can_fault::UNKNOWN_ID, 0)),
        FaultKind::Range(_) => Some((can_fault::RANGE_ERROR, 0)),
        FaultKind::Chassis(_) => Some((0, PLANT_CHASSIS_STALE)),
        // The bridge's timeout and the EPAS's staleness fault, both.
        FaultKind::RackLoad(_) => Some((can_fault::RACK_LOAD_STALE, PLANT_CHASSIS_STALE)),
        FaultKind::Load(_) => None,
    }
}

/// SWA in a window against the same phase of a reference period.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct Comparison {
    /// Samples compared.
    pub samples: usize,
    /// RMS difference, rad.
    pub rms: f64,
    /// Largest difference, rad.
    pub max: f64,
    /// Peak-to-peak of the reference, rad.
    pub ref_pp: f64,
}

/// Pairs each sample at `t` in `window` with the sample nearest `t - k period` inside
/// `reference` (within half a millisecond): (t, value, reference value). `swa` is sorted by
/// time.
pub fn reference_pairs(
    swa: &[(u64, f64)],
    window: (u64, u64),
    reference: (u64, u64),
    period_ns: u64,
) -> Vec<(u64, f64, f64)> {
    let (r0, r1) = reference;
    let refs: &[(u64, f64)] = {
        let a = swa.partition_point(|s| s.0 < r0);
        let b = swa.partition_point(|s| s.0 <= r1);
        &swa[a..b]
    };
    let mut out = Vec::new();
    if refs.is_empty() || period_ns == 0 {
        return out;
    }
    for &(t, v) in swa.iter().filter(|s| s.0 >= window.0 && s.0 <= window.1) {
        if t < r1 {
            continue;
        }
        let k = (t - r1).div_ceil(period_ns);
        let Some(tr) = t.checked_sub(k * period_ns) else {
            continue;
        };
        if tr < r0 {
            continue;
        }
        let i = refs.partition_point(|s| s.0 < tr);
        let best = [i.checked_sub(1), Some(i)]
            .into_iter()
            .flatten()
            .filter_map(|j| refs.get(j))
            .min_by_key(|s| s.0.abs_diff(tr));
        let Some(&(ts, vr)) = best else { continue };
        if ts.abs_diff(tr) > 500_000 {
            continue;
        }
        out.push((t, v, vr));
    }
    out
}

/// [`reference_pairs`] summarised: RMS and largest difference, and the reference's
/// peak-to-peak.
pub fn compare_periodic(
    swa: &[(u64, f64)],
    window: (u64, u64),
    reference: (u64, u64),
    period_ns: u64,
) -> Comparison {
    let mut c = Comparison::default();
    let (r0, r1) = reference;
    let (lo, hi) = swa
        .iter()
        .filter(|s| s.0 >= r0 && s.0 <= r1)
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), s| {
            (lo.min(s.1), hi.max(s.1))
        });
    if lo.is_finite() {
        c.ref_pp = hi - lo;
    }
    let pairs = reference_pairs(swa, window, reference, period_ns);
    let mut sum2 = 0.0;
    for (_, v, vr) in &pairs {
        let d = (v - vr).abs();
        sum2 += d * d;
        c.max = c.max.max(d);
    }
    c.samples = pairs.len();
    if c.samples > 0 {
        c.rms = (sum2 / c.samples as f64).sqrt();
    }
    c
}

/// How close the outputs must come back: RMS SWA difference <= rel x reference peak-to-peak +
/// abs.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Tolerance {
    pub rel: f64,
    pub abs_rad: f64,
}

impl Default for Tolerance {
    fn default() -> Self {
        Self {
            rel: 0.03,
            abs_rad: 1.0f64.to_radians(),
        }
    }
}

/// What one fault did, judged.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct EventResult {
    /// `kind@time` as injected (actual time from the soak's start).
    pub spec: String,
    pub kind: String,
    pub at_s: f64,
    /// The fault showed in PLANT_STATUS (None: not expected to).
    pub detected: Option<bool>,
    /// From injection to the first PLANT_STATUS showing it, ms.
    pub detect_ms: Option<f64>,
    /// No fault bit and mode RUN in every PLANT_STATUS after the settle time.
    pub cleared: bool,
    /// PLANT_STATUS frames in the cleared window.
    pub status_samples: usize,
    /// OR of PS_CanFaults / PS_PlantFaults and the PS_Mode values seen in the cleared window.
    pub residual_can_faults: u16,
    pub residual_plant_faults: u16,
    pub residual_modes: Vec<u8>,
    /// SWA against the reference period.
    pub rms_deg: f64,
    pub max_deg: f64,
    pub tol_deg: f64,
    pub ref_pp_deg: f64,
    pub samples: usize,
    /// SWA within tolerance (with enough samples).
    pub within_tolerance: bool,
    /// Cleared and within tolerance in some check window up to `slide_to`.
    pub recovered: bool,
    /// RMS of the first (unslid) check window, deg.
    pub first_window_rms_deg: f64,
    /// How much later than planned the first passing window started, s (0: recovered in
    /// the planned window).
    pub recovery_delay_s: Option<f64>,
    /// The check window shown (the passing one, else the first), s from the start.
    pub window_s: (f64, f64),
    /// PLANT_DIAG deltas over the event equal the expected ones (None: no PLANT_DIAG).
    pub counts_ok: Option<bool>,
    pub diag_delta: [u64; 7],
    pub diag_expected: [u64; 7],
    /// The platform stalled inside the event's span (its reference period to the end of its
    /// check): what happened. Its recovery and counts are reported, not judged.
    pub disturbed_by: Option<String>,
}

impl EventResult {
    /// Judged and failed (detection, counts or recovery), the platform not to blame.
    pub fn failed(&self) -> bool {
        self.disturbed_by.is_none()
            && (!self.recovered || self.detected == Some(false) || self.counts_ok != Some(true))
    }
}

/// The simulator's stream as the wire showed it against the schedule.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct StreamGaps {
    /// Scheduled cuts with their gap on the wire.
    pub scheduled_seen: u64,
    /// Gaps that no scheduled cut explains: the platform stalled (the simulator emulator runs
    /// SCHED_FIFO; only the machine can silence it). (start s from the soak's start, length
    /// ms), including those near the link timeout.
    pub unscheduled: Vec<(f64, f64)>,
    /// Of those, gaps longer than the link timeout by more than the near band: the bridge must
    /// have raised link-lost for each.
    pub unscheduled_over: u64,
    /// Of those, gaps within the near band of the timeout: the bridge may or may not have.
    pub unscheduled_near: u64,
}

impl StreamGaps {
    /// Sorts the monitor's long gaps into scheduled cuts and platform stalls. A gap belongs to
    /// a cut when its last frame before the silence is within 20 ms before the cut's injection
    /// or inside the cut.
    pub fn classify(
        long_gaps: &[(u64, u64)],
        link_timeout: Duration,
        t0_ns: u64,
        injected: &[FaultEvent],
    ) -> Self {
        let timeout = link_timeout.as_nanos() as u64;
        let mut g = StreamGaps::default();
        for &(start, len) in long_gaps {
            let at = start.saturating_sub(t0_ns) as f64 * 1e-9;
            let cut = injected.iter().any(|e| match e.kind {
                FaultKind::Cut(d) => {
                    let c = e.at.as_secs_f64();
                    at >= c - 0.02 && at <= c + d.as_secs_f64()
                }
                _ => false,
            });
            if cut {
                g.scheduled_seen += u64::from(len > timeout);
                continue;
            }
            g.unscheduled.push((at, len as f64 / 1e6));
            if len.abs_diff(timeout) < NEAR_TIMEOUT_NS {
                g.unscheduled_near += 1;
            } else if len > timeout {
                g.unscheduled_over += 1;
            }
        }
        g
    }

    /// Platform stalls that certainly or possibly raised link-lost.
    pub fn unscheduled_count(&self) -> u64 {
        self.unscheduled_over + self.unscheduled_near
    }

    /// The first platform stall inside `span` (s from the start), described.
    pub fn within(&self, span: (f64, f64)) -> Option<String> {
        self.unscheduled
            .iter()
            .find(|(at, len)| *at <= span.1 && at + len / 1e3 >= span.0)
            .map(|(at, len)| format!("simulator silent {len:.0} ms at {at:.2} s (platform stall)"))
    }
}

/// What [`judge_event`] looks at.
#[derive(Debug, Clone)]
pub struct EventData<'a> {
    /// The fault with its actual injection time (from the soak's start).
    pub event: FaultEvent,
    /// Monotonic time of the soak's start, ns.
    pub t0_ns: u64,
    /// SWA samples (t ns, rad) covering reference and check windows, sorted.
    pub swa: &'a [(u64, f64)],
    /// PLANT_STATUS samples covering the detection and check windows.
    pub status: &'a [StatusSample],
    /// PLANT_DIAG before the fault and at the end of the check window.
    pub diag_before: Option<DiagSample>,
    pub diag_after: Option<DiagSample>,
    /// The check window may slide until its end reaches this (from the soak's start); `None`:
    /// no sliding.
    pub slide_to: Option<Duration>,
}

#[derive(Debug, Clone)]
struct Window {
    shift: Duration,
    cleared: bool,
    status_samples: usize,
    residual_can: u16,
    residual_plant: u16,
    modes: Vec<u8>,
    c: Comparison,
    tol_rad: f64,
    within: bool,
}

fn judge_window(
    d: &EventData<'_>,
    t: &Timing,
    tol: &Tolerance,
    w: &super::schedule::Windows,
    shift: Duration,
    run_mode: u8,
) -> Window {
    let abs = |x: Duration| d.t0_ns + x.as_nanos() as u64;
    let (cs, ce) = (w.check_start + shift, w.check_end + shift);
    let clear_from = abs((w.end + t.settle).max(cs));
    let clear: Vec<&StatusSample> = d
        .status
        .iter()
        .filter(|s| s.t_ns >= clear_from && s.t_ns <= abs(ce))
        .collect();
    let mut modes: Vec<u8> = clear.iter().map(|s| s.mode).collect();
    modes.sort_unstable();
    modes.dedup();
    let cleared = !clear.is_empty()
        && clear.iter().all(|s| {
            s.can_faults == 0 && s.plant_faults & !PLANT_TIMING_BITS == 0 && s.mode == run_mode
        });
    let c = compare_periodic(
        d.swa,
        (abs(cs), abs(ce)),
        (abs(w.ref_start), abs(w.ref_end)),
        t.period.as_nanos() as u64,
    );
    let tol_rad = tol.rel * c.ref_pp + tol.abs_rad;
    let want = (ce - cs).as_secs_f64() * 1000.0 * 0.8;
    Window {
        shift,
        cleared,
        status_samples: clear.len(),
        residual_can: clear.iter().fold(0, |a, s| a | s.can_faults),
        residual_plant: clear.iter().fold(0, |a, s| a | s.plant_faults),
        modes,
        c,
        tol_rad,
        within: c.samples as f64 >= want && c.rms <= tol_rad,
    }
}

/// Judges one fault: detection in PLANT_STATUS, faults cleared, SWA back within tolerance of
/// the reference period, PLANT_DIAG counting exactly.
pub fn judge_event(
    d: &EventData<'_>,
    t: &Timing,
    tol: &Tolerance,
    env: &LinkEnv,
    run_mode: u8,
) -> EventResult {
    let w = d.event.windows(t);
    let abs = |x: Duration| d.t0_ns + x.as_nanos() as u64;
    let (detected, detect_ms) = match detection_bits(&d.event.kind, env) {
        None => (None, None),
        Some((cb, pb)) => {
            let hit = d.status.iter().find(|s| {
                s.t_ns >= abs(w.start)
                    && s.t_ns <= abs(w.detect_end)
                    && (s.can_faults & cb != 0 || s.plant_faults & pb != 0)
            });
            (
                Some(hit.is_some()),
                hit.map(|s| (s.t_ns.saturating_sub(abs(w.start))) as f64 / 1e6),
            )
        }
    };
    // The check window slides by a quarter period until it passes or reaches `slide_to`:
    // a platform stall (or a slow friction memory) inside the first window delays the
    // recovery instead of hiding it; the delay is reported.
    let len = w.check_end - w.check_start;
    let step = t.period / 4;
    let limit = d.slide_to.unwrap_or(w.check_end).max(w.check_end);
    let mut first: Option<Window> = None;
    let mut pass: Option<Window> = None;
    let mut shift = Duration::ZERO;
    while w.check_end + shift <= limit {
        let win = judge_window(d, t, tol, &w, shift, run_mode);
        let ok = win.cleared && win.within;
        first.get_or_insert_with(|| win.clone());
        if ok {
            pass = Some(win);
            break;
        }
        shift += step;
    }
    let first = first.unwrap_or_else(|| judge_window(d, t, tol, &w, Duration::ZERO, run_mode));
    let shown = pass.clone().unwrap_or_else(|| first.clone());
    let c = shown.c;
    let expected = expected_delta(&d.event.kind, env);
    let (counts_ok, delta) = match (d.diag_before, d.diag_after) {
        (Some(b), Some(a)) => {
            let delta = diag_delta(&b.counters, &a.counters);
            (Some(delta == expected), delta)
        }
        _ => (None, [0; 7]),
    };
    EventResult {
        spec: format!("{}@{:.3}s", d.event.kind, d.event.at.as_secs_f64()),
        kind: d.event.kind.name().into(),
        at_s: d.event.at.as_secs_f64(),
        detected,
        detect_ms,
        cleared: shown.cleared,
        status_samples: shown.status_samples,
        residual_can_faults: shown.residual_can,
        residual_plant_faults: shown.residual_plant,
        residual_modes: shown.modes.clone(),
        rms_deg: c.rms.to_degrees(),
        max_deg: c.max.to_degrees(),
        tol_deg: shown.tol_rad.to_degrees(),
        ref_pp_deg: c.ref_pp.to_degrees(),
        samples: c.samples,
        within_tolerance: shown.within,
        recovered: pass.is_some(),
        first_window_rms_deg: first.c.rms.to_degrees(),
        recovery_delay_s: pass.map(|p| p.shift.as_secs_f64()),
        window_s: (
            (w.check_start + shown.shift).as_secs_f64(),
            (w.check_start + shown.shift + len).as_secs_f64(),
        ),
        counts_ok,
        diag_delta: delta,
        diag_expected: expected,
        disturbed_by: None,
    }
}

/// One RT loop's figures.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct LoopFacts {
    pub name: String,
    pub ticks: u64,
    pub overruns: u64,
    pub skipped: u64,
    pub compute_overruns: u64,
    pub compute_p999_ns: u64,
    pub compute_budget_ns: u64,
    pub wakeup_p50_ns: u64,
    pub wakeup_p99_ns: u64,
    pub wakeup_max_ns: u64,
}

/// cyclictest's figures beside the EPAS loop's, or why there are none.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub enum BaselineFacts {
    Measured {
        p50_ns: u64,
        p99_ns: u64,
        max_ns: u64,
    },
    Missing(String),
}

/// Everything the whole-run invariants are judged on.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RunFacts {
    pub duration_s: f64,
    pub warmup_s: f64,
    pub out: OutputCheck,
    pub wire: WireCounts,
    /// Bridge counters since the warm-up (start-up counts removed).
    pub bridge: BridgeStats,
    pub injected: InjectedCounts,
    /// Simulator send failures (loopback full or closed).
    pub sim_tx_errors: u64,
    /// The simulator's stream gaps, scheduled and not.
    pub gaps: StreamGaps,
    /// Receive errors of the link's transport.
    pub link_rx_errors: u64,
    pub events: Vec<EventResult>,
    /// (t s, VmRSS KiB).
    pub rss: Vec<(f64, u64)>,
    /// RSS growth is measured from the first sample at or after this time: the end of the
    /// warm-up, or later once the soak's own first-time allocations (the first fault's
    /// judgement) are done.
    pub rss_from_s: f64,
    pub rss_tolerance_kib: u64,
    pub allocator_installed: bool,
    /// Allocations on the marked RT threads after warm-up (EPAS, chassis).
    pub rt_allocations: u64,
    /// Allocations on the CAN link thread after its warm-up.
    pub link_allocations: u64,
    pub loops: Vec<LoopFacts>,
    pub baseline: BaselineFacts,
    pub wakeup_factor: f64,
    /// Ticks per loop allowed past their period (`runtime.allowed_compute_overruns`).
    pub allowed_compute_overruns: u64,
}

fn stall_list(g: &StreamGaps) -> String {
    if g.unscheduled.is_empty() {
        return String::new();
    }
    let l: Vec<String> = g
        .unscheduled
        .iter()
        .map(|(at, len)| format!("{len:.0} ms at {at:.2} s"))
        .collect();
    format!(": {}", l.join(", "))
}

fn us(ns: u64) -> String {
    format!("{:.1} us", ns as f64 / 1000.0)
}

/// The whole-run invariants that add up every injected fault: not judgeable when a fault was
/// still in its window at an interrupt (part of it may have reached the wire).
pub const FAULT_TOTAL_INVARIANTS: [&str; 3] = [
    "faults injected as scheduled",
    "every injected fault counted exactly",
    "no frame lost that was not injected lost",
];

/// An interrupted soak judges what ran: the faults whose window completed (already the only
/// ones in `invs`), the whole-run invariants over the time it ran. The fault totals are not
/// judged when faults were still in their window (`in_flight`: their specs), nor a memory
/// trend with too few samples; the line "every scheduled fault injected and judged" says what
/// did not run.
pub fn mark_interrupted(
    invs: &mut Vec<Invariant>,
    at_s: f64,
    duration_s: f64,
    scheduled: usize,
    injected: usize,
    judged: usize,
    in_flight: &[String],
) {
    for i in invs.iter_mut() {
        if !in_flight.is_empty() && FAULT_TOTAL_INVARIANTS.contains(&i.name.as_str()) {
            i.pass = None;
            i.figure = format!(
                "not judged: {} still in its window at the interrupt; {}",
                in_flight.join(", "),
                i.figure
            );
        }
        if i.name == RSS_INVARIANT && i.pass == Some(false) && i.figure.starts_with("only ") {
            i.pass = None;
            i.figure = format!("not judged: {}", i.figure);
        }
    }
    invs.retain(|i| i.name != ALL_JUDGED_INVARIANT);
    invs.push(Invariant {
        name: ALL_JUDGED_INVARIANT.into(),
        pass: None,
        figure: format!(
            "INTERRUPTED at {at_s:.1} s of {duration_s:.1} s: {judged} of {scheduled} scheduled \
             faults judged, {} in their window not judged, {} not injected",
            injected - judged,
            scheduled - injected
        ),
    });
}

/// Name of the invariant about the schedule as a whole.
pub const ALL_JUDGED_INVARIANT: &str = "every scheduled fault injected and judged";
const RSS_INVARIANT: &str = "resident memory does not grow after warm-up";

/// The whole-run invariants.
pub fn evaluate(f: &RunFacts, e: &Expected) -> Vec<Invariant> {
    let mut v = Vec::new();
    let o = &f.out;
    let b = &f.bridge;

    v.push(inv(
        "no NaN or out-of-range value sent",
        o.total() > 0 && o.bad() == 0 && b.out_clamped == 0 && b.out_nan == 0,
        format!(
            "{} output frames decoded (steering {}, rack {}, status {}, diag {}): {} bad CRC, \
             {} wrong DLC, {} unknown id, {} out of range, {} non-finite; bridge clamped {}, \
             NaN {}; SWA {:+.1}..{:+.1} deg, rack force {:+.0}..{:+.0} N",
            o.total(),
            o.frames[0],
            o.frames[1],
            o.frames[2],
            o.frames[3],
            o.bad_crc,
            o.bad_dlc,
            o.unknown_ids,
            o.out_of_range,
            o.non_finite,
            b.out_clamped,
            b.out_nan,
            o.swa_min.to_degrees(),
            o.swa_max.to_degrees(),
            o.force_min,
            o.force_max
        ),
    ));

    let w = &f.wire;
    // On the wire every crc/dlc burst also shows as one counter jump. A platform stall longer
    // than the link timeout resets the counter check (as in the bridge): a fault inside one
    // shows fewer jumps.
    let wire_jumps_expected = e.diag[2];
    let disturbed_events = f.events.iter().filter(|r| r.disturbed_by.is_some()).count();
    let jumps_ok = if disturbed_events == 0 {
        w.counter_jumps == wire_jumps_expected && w.counter_skipped == e.lost_frames
    } else {
        w.counter_jumps <= wire_jumps_expected && w.counter_skipped <= e.lost_frames
    };
    let inj_ok = f.injected == e.injected
        && w.bad_crc == e.injected.crc
        && w.bad_dlc == e.injected.dlc
        && w.unknown_ids == e.injected.unknown
        && w.out_of_range == e.injected.range
        && jumps_ok
        && f.gaps.scheduled_seen == e.diag[0];
    v.push(inv(
        "faults injected as scheduled",
        inj_ok,
        format!(
            "the simulator sent {}; the wire showed {} bad CRCs, {} short frames, {} unknown ids, \
             {} out of range, {} counter jumps ({} values), {} gaps over the link timeout ({} \
             scheduled cuts, {} platform stalls{}); the schedule asked for {}",
            f.injected,
            w.bad_crc,
            w.bad_dlc,
            w.unknown_ids,
            w.out_of_range,
            w.counter_jumps,
            w.counter_skipped,
            w.gaps_over_timeout,
            f.gaps.scheduled_seen,
            f.gaps.unscheduled_count(),
            stall_list(&f.gaps),
            e.injected
        ),
    ));

    let got = b.diag_counters();
    // The bridge counts what the wire showed: the scheduled faults, every link loss the
    // platform caused (a gap near the timeout either way), the counter jumps seen.
    let mut want = e.diag;
    let lost_lo = e.diag[0] + f.gaps.unscheduled_over;
    let lost_hi = lost_lo + f.gaps.unscheduled_near;
    want[0] = got[0].clamp(lost_lo, lost_hi);
    want[2] = w.counter_jumps;
    let per_event_ok = f
        .events
        .iter()
        .all(|r| r.counts_ok == Some(true) || r.disturbed_by.is_some());
    let counted_ok = (lost_lo..=lost_hi).contains(&got[0])
        && got == want
        && b.lost_frames == w.counter_skipped
        && b.repeated_frames == 0;
    let pairs: Vec<String> = DIAG_NAMES
        .iter()
        .zip(got.iter().zip(want.iter()))
        .map(|(n, (g, x))| format!("{n} {g}/{x}"))
        .collect();
    let bad_events: Vec<&str> = f
        .events
        .iter()
        .filter(|r| r.counts_ok != Some(true) && r.disturbed_by.is_none())
        .map(|r| r.spec.as_str())
        .collect();
    v.push(inv(
        "every injected fault counted exactly",
        counted_ok && per_event_ok,
        format!(
            "bridge/expected: {}{}, lost frames {}/{}, repeated {}; per-event PLANT_DIAG deltas \
             {}",
            pairs.join(", "),
            if lost_hi > lost_lo {
                format!(" (link_lost {lost_lo}..={lost_hi}: stalls near the timeout)")
            } else {
                String::new()
            },
            b.lost_frames,
            w.counter_skipped,
            b.repeated_frames,
            if bad_events.is_empty() {
                "all exact".to_string()
            } else {
                format!("wrong for {}", bad_events.join(", "))
            }
        ),
    ));

    let det: Vec<&EventResult> = f.events.iter().filter(|r| r.detected.is_some()).collect();
    let missed: Vec<&str> = det
        .iter()
        .filter(|r| r.detected != Some(true))
        .map(|r| r.spec.as_str())
        .collect();
    let worst = det
        .iter()
        .filter_map(|r| r.detect_ms.map(|m| (m, r.spec.as_str())))
        .fold(None, |a: Option<(f64, &str)>, x| match a {
            Some(a) if a.0 >= x.0 => Some(a),
            _ => Some(x),
        });
    v.push(inv(
        "every injected fault detected",
        missed.is_empty(),
        format!(
            "{}/{} shown in PLANT_STATUS{}{}",
            det.len() - missed.len(),
            det.len(),
            worst
                .map(|(m, s)| format!(", slowest {s} after {m:.1} ms"))
                .unwrap_or_default(),
            if missed.is_empty() {
                String::new()
            } else {
                format!("; missed {}", missed.join(", "))
            }
        ),
    ));

    // A stall inside an event's span (reference to check) makes its recovery unjudgeable:
    // reported, not failed; but a platform that disturbs more than half the events leaves too
    // little judged for a pass.
    let disturbed: Vec<String> = f
        .events
        .iter()
        .filter_map(|r| {
            r.disturbed_by
                .as_ref()
                .map(|d| format!("{} ({d}; recovered {})", r.spec, r.recovered))
        })
        .collect();
    let judged = f.events.len() - disturbed.len();
    let not_rec: Vec<String> = f
        .events
        .iter()
        .filter(|r| !r.recovered && r.disturbed_by.is_none())
        .map(|r| {
            format!(
                "{} (cleared {}{}, SWA rms {:.2} deg vs {:.2}, {} samples)",
                r.spec,
                r.cleared,
                if r.cleared {
                    String::new()
                } else {
                    format!(
                        ": CAN fault bits {:#06x}, plant fault bits {:#06x} still set, modes seen \
                         {}",
                        r.residual_can_faults,
                        r.residual_plant_faults,
                        r.residual_modes
                            .iter()
                            .map(|m| m.to_string())
                            .collect::<Vec<_>>()
                            .join(", ")
                    )
                },
                r.rms_deg,
                r.tol_deg,
                r.samples
            )
        })
        .collect();
    let worst_rms = f
        .events
        .iter()
        .filter(|r| r.disturbed_by.is_none())
        .map(|r| (r.rms_deg / r.tol_deg.max(1e-9), r))
        .fold(None, |a: Option<(f64, &EventResult)>, x| match a {
            Some(a) if a.0 >= x.0 => Some(a),
            _ => Some(x),
        });
    v.push(inv(
        "recovered after every fault",
        not_rec.is_empty() && 2 * judged >= f.events.len(),
        format!(
            "{}/{} recovered (faults cleared, SWA within tolerance of the pre-fault period){}{}{}",
            judged - not_rec.len(),
            judged,
            if disturbed.is_empty() {
                String::new()
            } else {
                format!(
                    "; {} not judged, the platform stalled{}: {}",
                    disturbed.len(),
                    if 2 * judged < f.events.len() {
                        " in more than half: too few judged"
                    } else {
                        ""
                    },
                    disturbed.join("; ")
                )
            },
            worst_rms
                .map(|(_, r)| format!(
                    "; worst {}: rms {:.3} deg (max {:.2}) vs tolerance {:.2} deg",
                    r.spec, r.rms_deg, r.max_deg, r.tol_deg
                ))
                .unwrap_or_default(),
            if not_rec.is_empty() {
                String::new()
            } else {
                format!("; not: {}", not_rec.join("; "))
            }
        ),
    ));

    let gaps: u64 = o.counter_gaps.iter().sum::<u64>() + o.counter_repeats.iter().sum::<u64>();
    v.push(inv(
        "no frame lost that was not injected lost",
        gaps == 0
            && b.lost_frames == w.counter_skipped
            && jumps_ok
            && b.repeated_frames == 0
            && f.sim_tx_errors == 0
            && f.link_rx_errors == 0
            && b.tx_errors == 0,
        format!(
            "outputs: {gaps} alive-counter gaps/repeats over {} frames, longest STEERING_STATE \
             gap {:.2} ms; inputs: {} frames lost by counter vs {} injected; simulator send \
             errors {}, link rx errors {}, link tx errors {}",
            o.total(),
            o.steering_gap_max_ns as f64 / 1e6,
            b.lost_frames,
            e.lost_frames,
            f.sim_tx_errors,
            f.link_rx_errors,
            b.tx_errors
        ),
    ));

    // Growth from the first third of the run after the warm-up to the last third, peak to
    // peak: the allocator's pools and the soak's first-time allocations (a restarted thread's
    // arena, the first report files) settle in the first third; a leak keeps growing.
    let after: Vec<&(f64, u64)> = f.rss.iter().filter(|s| s.0 >= f.rss_from_s).collect();
    let third = after.len() / 3;
    let early = after[..third].iter().map(|s| s.1).max();
    let late = after[after.len() - third..].iter().map(|s| s.1).max();
    v.push(match (after.first(), early, late) {
        (Some(first), Some(early), Some(late)) if third >= 1 => {
            let growth = late.saturating_sub(early);
            let end = after.last().map_or(first.1, |s| s.1);
            inv(
                RSS_INVARIANT,
                growth <= f.rss_tolerance_kib,
                format!(
                    "VmRSS {:.1} MiB at {:.0} s, peak {:.1} MiB in the first third after it, \
                     {:.1} MiB in the last, end {:.1} MiB: +{} KiB (tolerance {} KiB, {} \
                     samples)",
                    first.1 as f64 / 1024.0,
                    first.0,
                    early as f64 / 1024.0,
                    late as f64 / 1024.0,
                    end as f64 / 1024.0,
                    growth,
                    f.rss_tolerance_kib,
                    after.len()
                ),
            )
        }
        _ => inv(
            RSS_INVARIANT,
            false,
            format!("only {} VmRSS samples after the warm-up", after.len()),
        ),
    });

    v.push(inv(
        "zero allocations in the RT threads",
        f.allocator_installed && f.rt_allocations == 0 && f.link_allocations == 0,
        if f.allocator_installed {
            format!(
                "{} in the EPAS/chassis loops after warm-up, {} on the CAN link thread",
                f.rt_allocations, f.link_allocations
            )
        } else {
            "counting allocator not installed: not measured".into()
        },
    ));

    let co: Vec<String> = f
        .loops
        .iter()
        .map(|l| {
            format!(
                "{}: {} compute overruns, {} overruns ({} periods skipped) in {} ticks",
                l.name, l.compute_overruns, l.overruns, l.skipped, l.ticks
            )
        })
        .collect();
    let allowed = f.allowed_compute_overruns;
    v.push(inv(
        "no overrun caused by compute",
        !f.loops.is_empty() && f.loops.iter().all(|l| l.compute_overruns <= allowed),
        if allowed == 0 {
            co.join("; ")
        } else {
            format!("{} (allowed {allowed} per loop)", co.join("; "))
        },
    ));
    let cb: Vec<String> = f
        .loops
        .iter()
        .map(|l| {
            format!(
                "{} p99.9 {} (budget {})",
                l.name,
                us(l.compute_p999_ns),
                us(l.compute_budget_ns)
            )
        })
        .collect();
    v.push(inv(
        "compute time within budget",
        !f.loops.is_empty()
            && f.loops
                .iter()
                .all(|l| l.compute_budget_ns == 0 || l.compute_p999_ns <= l.compute_budget_ns),
        cb.join("; "),
    ));
    let epas = f.loops.iter().find(|l| l.name == "epas");
    v.push(match (&f.baseline, epas) {
        (
            BaselineFacts::Measured {
                p50_ns,
                p99_ns,
                max_ns,
            },
            Some(l),
        ) => {
            let k = f.wakeup_factor;
            let ok = l.wakeup_p50_ns as f64 <= k * *p50_ns as f64
                && l.wakeup_p99_ns as f64 <= k * *p99_ns as f64;
            inv(
                "EPAS wake-up latency within the factor of cyclictest's",
                ok,
                format!(
                    "p50 {} vs {} of cyclictest beside the loop ({:.2}x), p99 {} vs {} ({:.2}x), \
                     max {} vs {}; allowed {k}x",
                    us(l.wakeup_p50_ns),
                    us(*p50_ns),
                    l.wakeup_p50_ns as f64 / (*p50_ns).max(1) as f64,
                    us(l.wakeup_p99_ns),
                    us(*p99_ns),
                    l.wakeup_p99_ns as f64 / (*p99_ns).max(1) as f64,
                    us(l.wakeup_max_ns),
                    us(*max_ns)
                ),
            )
        }
        (BaselineFacts::Missing(why), Some(l)) => Invariant {
            name: "EPAS wake-up latency within the factor of cyclictest's".into(),
            pass: None,
            figure: format!(
                "not judged: {why}; p50 {}, p99 {}, max {}",
                us(l.wakeup_p50_ns),
                us(l.wakeup_p99_ns),
                us(l.wakeup_max_ns)
            ),
        },
        (_, None) => inv(
            "EPAS wake-up latency within the factor of cyclictest's",
            false,
            "no EPAS loop figures".into(),
        ),
    });
    v
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: u64 = 1_000_000;

    fn sine(t_ns: u64) -> f64 {
        0.3 * (2.0 * std::f64::consts::PI * 0.5 * t_ns as f64 * 1e-9).sin()
    }

    /// 1 kHz SWA samples of a 0.5 Hz sine from 0 to `end_ms`, with `f` applied.
    fn swa(end_ms: u64, f: impl Fn(u64, f64) -> f64) -> Vec<(u64, f64)> {
        (0..end_ms)
            .map(|k| {
                let t = k * MS + 200_000;
                (t, f(t, sine(t)))
            })
            .collect()
    }

    fn status(end_ms: u64, f: impl Fn(u64) -> (u16, u16)) -> Vec<StatusSample> {
        (0..end_ms / 10)
            .map(|k| {
                let t = k * 10 * MS;
                let (c, p) = f(t);
                StatusSample {
                    t_ns: t,
                    mode: 1,
                    can_faults: c,
                    plant_faults: p,
                    overruns: 0,
                }
            })
            .collect()
    }

    fn diag(t: u64, c: [u8; 7]) -> Option<DiagSample> {
        Some(DiagSample {
            t_ns: t,
            counters: c,
        })
    }

    #[test]
    fn soak_bridge_since_subtracts_the_start_up_diag_in_its_order() {
        let stats = BridgeStats {
            link_lost_events: 10,
            crc_errors: 20,
            counter_errors: 30,
            dlc_errors: 40,
            unknown_ids: 50,
            range_errors: 60,
            dropped: 70,
            rx_frames: 1000,
            ..Default::default()
        };
        let base = diag(0, [1, 2, 3, 4, 5, 6, 7]).unwrap();
        let s = bridge_since(&stats, &base);
        assert_eq!(s.diag_counters(), [9, 18, 27, 36, 45, 54, 63]);
        assert_eq!(
            s.rx_frames, 1000,
            "counters PLANT_DIAG does not carry are kept whole"
        );
        // Never below zero.
        let s = bridge_since(&BridgeStats::default(), &base);
        assert_eq!(s.diag_counters(), [0; 7]);
    }

    fn cut_event() -> FaultEvent {
        FaultEvent {
            at: Duration::from_secs(10),
            kind: FaultKind::Cut(Duration::from_secs(1)),
        }
    }

    fn judge(
        ev: FaultEvent,
        s: &[(u64, f64)],
        st: &[StatusSample],
        before: [u8; 7],
        after: [u8; 7],
    ) -> EventResult {
        judge_event(
            &EventData {
                event: ev,
                t0_ns: 0,
                swa: s,
                status: st,
                diag_before: diag(9 * 1000 * MS, before),
                diag_after: diag(15 * 1000 * MS, after),
                slide_to: None,
            },
            &Timing::default(),
            &Tolerance::default(),
            &LinkEnv::default(),
            1,
        )
    }

    #[test]
    fn soak_compare_periodic_same_phase() {
        let s = swa(20_000, |_, v| v);
        let c = compare_periodic(
            &s,
            (13_000 * MS, 15_000 * MS),
            (7_900 * MS, 9_900 * MS),
            2_000 * MS,
        );
        assert!(c.samples >= 1990, "{c:?}");
        assert!(c.rms < 1e-9 && c.max < 1e-9);
        assert!((c.ref_pp - 0.6).abs() < 1e-3);
        // A constant offset shows as that RMS.
        let s2 = swa(20_000, |t, v| if t > 12_000 * MS { v + 0.01 } else { v });
        let c = compare_periodic(
            &s2,
            (13_000 * MS, 15_000 * MS),
            (7_900 * MS, 9_900 * MS),
            2_000 * MS,
        );
        assert!((c.rms - 0.01).abs() < 1e-9, "{c:?}");
    }

    #[test]
    fn soak_event_cut_detected_recovered_counted() {
        // Link-lost bit from 10.05 s to 11.0 s, SWA collapses during the cut, back after.
        let st = status(20_000, |t| {
            if (10_050 * MS..11_000 * MS).contains(&t) {
                (can_fault::LINK_LOST, 0)
            } else {
                (0, 0)
            }
        });
        let s = swa(20_000, |t, v| {
            if (10_000 * MS..12_000 * MS).contains(&t) {
                0.0
            } else {
                v
            }
        });
        let r = judge(
            cut_event(),
            &s,
            &st,
            [1, 0, 0, 0, 0, 0, 0],
            [2, 0, 0, 0, 0, 0, 0],
        );
        assert_eq!(r.detected, Some(true));
        assert!((r.detect_ms.unwrap() - 50.0).abs() < 1e-9);
        assert!(r.cleared && r.within_tolerance && r.recovered, "{r:?}");
        assert_eq!(r.counts_ok, Some(true));
    }

    #[test]
    fn soak_event_failures_are_caught() {
        let clean = status(20_000, |_| (0, 0));
        let s_ok = swa(20_000, |_, v| v);
        // Not detected: no LINK_LOST bit ever.
        let r = judge(cut_event(), &s_ok, &clean, [0; 7], [1, 0, 0, 0, 0, 0, 0]);
        assert_eq!(r.detected, Some(false));
        // Not recovered: the SWA stays offset by 3 deg after the cut.
        let s_bad = swa(20_000, |t, v| if t > 10_000 * MS { v + 0.05 } else { v });
        let r = judge(cut_event(), &s_bad, &clean, [0; 7], [1, 0, 0, 0, 0, 0, 0]);
        assert!(!r.within_tolerance && !r.recovered, "{r:?}");
        // Not cleared: the link-lost bit stays set.
        let stuck = status(20_000, |t| {
            if t > 10_050 * MS {
                (can_fault::LINK_LOST, 0)
            } else {
                (0, 0)
            }
        });
        let r = judge(cut_event(), &s_ok, &stuck, [0; 7], [1, 0, 0, 0, 0, 0, 0]);
        assert!(r.detected == Some(true) && !r.cleared && !r.recovered);
        // Miscounted: two link-lost events for one cut.
        let r = judge(cut_event(), &s_ok, &clean, [0; 7], [2, 0, 0, 0, 0, 0, 0]);
        assert_eq!(r.counts_ok, Some(false));
        // Too few samples to judge (outputs stopped): not within tolerance.
        let short: Vec<(u64, f64)> = s_ok.iter().copied().filter(|x| x.0 < 12_500 * MS).collect();
        let r = judge(cut_event(), &short, &clean, [0; 7], [1, 0, 0, 0, 0, 0, 0]);
        assert!(!r.within_tolerance);
    }

    #[test]
    fn soak_event_check_window_slides_up_to_its_limit() {
        let clean = status(24_000, |_| (0, 0));
        // Still 3 deg off until 14.7 s (the planned window is 13.5-15.5 s), back after.
        let s = swa(24_000, |t, v| {
            if (10_000 * MS..14_700 * MS).contains(&t) {
                v + 0.05
            } else {
                v
            }
        });
        let d = |slide: Option<Duration>| {
            judge_event(
                &EventData {
                    event: cut_event(),
                    t0_ns: 0,
                    swa: &s,
                    status: &clean,
                    diag_before: diag(9 * 1000 * MS, [0; 7]),
                    diag_after: diag(15 * 1000 * MS, [1, 0, 0, 0, 0, 0, 0]),
                    slide_to: slide,
                },
                // The windows below are worked out for a 2.5 s settle.
                &Timing {
                    settle: Duration::from_millis(2500),
                    ..Timing::default()
                },
                &Tolerance {
                    rel: 0.03,
                    abs_rad: 0.5f64.to_radians(),
                },
                &LinkEnv::default(),
                1,
            )
        };
        let r = d(None);
        assert!(!r.recovered);
        let r = d(Some(Duration::from_secs(20)));
        assert!(r.recovered, "{r:?}");
        // The window 14.5-16.5 s holds 0.2 s of the offset: 0.9 deg RMS, within tolerance.
        assert_eq!(r.recovery_delay_s, Some(1.0));
        assert!(r.first_window_rms_deg > 2.0 && r.rms_deg < 1.0, "{r:?}");
        // A limit too close still fails.
        assert!(!d(Some(Duration::from_millis(16_400))).recovered);
    }

    #[test]
    fn soak_event_benign_fault_checked_during_fault() {
        let ev = FaultEvent {
            at: Duration::from_secs(10),
            kind: FaultKind::Load(Duration::from_secs(2)),
        };
        let clean = status(20_000, |_| (0, 0));
        // A glitch during the load is caught although it is over before the settle time.
        let s = swa(20_000, |t, v| {
            if (10_500 * MS..11_500 * MS).contains(&t) {
                v + 0.2
            } else {
                v
            }
        });
        let r = judge(ev, &s, &clean, [0; 7], [0; 7]);
        assert_eq!(r.detected, None);
        assert!(!r.within_tolerance, "{r:?}");
        let r = judge(ev, &swa(20_000, |_, v| v), &clean, [0; 7], [0; 7]);
        assert!(r.recovered && r.counts_ok == Some(true));
    }

    #[test]
    fn soak_expected_counts_and_diag_wrap() {
        let s = FaultSchedule::parse("cut100ms@5s,cut30ms@10s,crcx5@15s,dlcx3@20s,counterx4@25s,unknownx20@30s,rangex3@35s,chassis@40s,load@45s").unwrap();
        let e = expected(&s, &LinkEnv::default());
        assert_eq!(e.diag, [1, 5, 3, 3, 20, 3, 28]);
        assert_eq!(e.lost_frames, 5 + 3 + 4);
        assert_eq!(e.injected.cuts, 2);
        assert_eq!(e.injected.counter_jumps, 1);
        assert_eq!(
            diag_delta(&[15, 250, 0, 0, 0, 0, 255], &[1, 4, 0, 0, 0, 0, 3]),
            [2, 10, 0, 0, 0, 0, 4]
        );
    }

    fn good_facts() -> (RunFacts, Expected) {
        let s = FaultSchedule::parse("crcx5@10s").unwrap();
        let e = expected(&s, &LinkEnv::default());
        let out = OutputCheck {
            frames: [1000, 1000, 100, 10],
            ..Default::default()
        };
        let f = RunFacts {
            duration_s: 20.0,
            warmup_s: 5.0,
            out,
            wire: WireCounts {
                torque_frames: 1000,
                bad_crc: 5,
                counter_jumps: 1,
                counter_skipped: 5,
                ..Default::default()
            },
            bridge: BridgeStats {
                crc_errors: 5,
                counter_errors: 1,
                lost_frames: 5,
                dropped: 5,
                ..Default::default()
            },
            injected: InjectedCounts {
                crc: 5,
                ..Default::default()
            },
            sim_tx_errors: 0,
            gaps: StreamGaps::default(),
            link_rx_errors: 0,
            events: vec![EventResult {
                spec: "crcx5@10s".into(),
                kind: "crc".into(),
                at_s: 10.0,
                detected: Some(true),
                detect_ms: Some(3.0),
                cleared: true,
                status_samples: 100,
                residual_can_faults: 0,
                residual_plant_faults: 0,
                residual_modes: vec![1],
                rms_deg: 0.1,
                max_deg: 0.2,
                tol_deg: 1.0,
                ref_pp_deg: 30.0,
                samples: 5000,
                within_tolerance: true,
                recovered: true,
                first_window_rms_deg: 0.1,
                recovery_delay_s: Some(0.0),
                window_s: (14.0, 16.0),
                counts_ok: Some(true),
                diag_delta: [0, 5, 1, 0, 0, 0, 5],
                diag_expected: [0, 5, 1, 0, 0, 0, 5],
                disturbed_by: None,
            }],
            rss: vec![(1.0, 30_000), (6.0, 40_000), (10.0, 40_100), (19.0, 40_050)],
            rss_from_s: 5.0,
            rss_tolerance_kib: 2048,
            allocator_installed: true,
            rt_allocations: 0,
            link_allocations: 0,
            loops: vec![LoopFacts {
                name: "epas".into(),
                ticks: 20_000,
                compute_p999_ns: 8_000,
                compute_budget_ns: 20_000,
                wakeup_p50_ns: 50_000,
                wakeup_p99_ns: 100_000,
                ..Default::default()
            }],
            baseline: BaselineFacts::Measured {
                p50_ns: 50_000,
                p99_ns: 100_000,
                max_ns: 1_000_000,
            },
            wakeup_factor: 1.2,
            allowed_compute_overruns: 0,
        };
        (f, e)
    }

    #[test]
    fn soak_invariants_all_pass_on_good_facts() {
        let (f, e) = good_facts();
        let v = evaluate(&f, &e);
        assert_eq!(v.len(), 11);
        for i in &v {
            assert_eq!(i.pass, Some(true), "{}: {}", i.name, i.figure);
        }
    }

    #[test]
    fn soak_stream_gaps_tell_cuts_from_platform_stalls() {
        let t0 = 1_000_000_000;
        let timeout = Duration::from_millis(50);
        let s = FaultSchedule::parse("cut1s@10s,crc@20s").unwrap();
        let gaps = [
            (t0 + 9_999_500_000, 1_000_500_000), // the cut: last frame 0.5 ms before it
            (t0 + 15_000_000_000, 74_000_000),   // nothing scheduled: a stall
            (t0 + 18_000_000_000, 52_000_000),   // a stall near the timeout
            (t0 + 19_000_000_000, 43_000_000),   // near, under it
        ];
        let g = StreamGaps::classify(&gaps, timeout, t0, &s.events);
        assert_eq!(g.scheduled_seen, 1);
        assert_eq!(g.unscheduled.len(), 3);
        assert_eq!((g.unscheduled_over, g.unscheduled_near), (1, 2));
        assert_eq!(g.unscheduled_count(), 3);
        assert!(
            (g.unscheduled[0].0 - 15.0).abs() < 1e-9 && (g.unscheduled[0].1 - 74.0).abs() < 1e-9
        );
        // Spans that hold a stall name it; others do not.
        assert!(g
            .within((14.0, 15.01))
            .unwrap()
            .contains("74 ms at 15.00 s"));
        assert!(
            g.within((15.05, 17.0)).is_some(),
            "overlaps its end (15.074 s)"
        );
        assert!(g.within((15.1, 17.9)).is_none());
    }

    #[test]
    fn soak_invariants_platform_stall_is_reported_not_failed() {
        let (mut f, e) = good_facts();
        // The stall: one extra link-lost on the wire, counted by the bridge; the event in it
        // not judged (even though it missed its tolerance), the other judged.
        let judged_one = f.events[0].clone();
        f.gaps.unscheduled.push((12.0, 74.0));
        f.gaps.unscheduled_over = 1;
        f.wire.gaps_over_timeout = 1;
        f.bridge.link_lost_events = 1;
        f.events[0].disturbed_by = Some("simulator silent 74 ms at 12.00 s".into());
        f.events[0].recovered = false;
        f.events[0].counts_ok = Some(false);
        f.events.push(judged_one.clone());
        let v = evaluate(&f, &e);
        for i in &v {
            assert_ne!(i.pass, Some(false), "{}: {}", i.name, i.figure);
        }
        // ... but only while at least half of the events are judged.
        let mut g = f.clone();
        g.events.push(f.events[0].clone());
        let v = evaluate(&g, &e);
        let rec = v.iter().find(|i| i.name.contains("recovered")).unwrap();
        assert_eq!(rec.pass, Some(false), "{}", rec.figure);
        assert!(rec.figure.contains("too few judged"), "{}", rec.figure);
        // The bridge must have counted the stall's link loss too.
        let mut h = f.clone();
        h.bridge.link_lost_events = 0;
        let v = evaluate(&h, &e);
        assert_eq!(
            v.iter()
                .find(|i| i.name.contains("counted exactly"))
                .unwrap()
                .pass,
            Some(false)
        );
    }

    #[test]
    fn soak_invariants_each_can_fail() {
        let fails = |f: &RunFacts, e: &Expected, name: &str| {
            let v = evaluate(f, e);
            let i = v.iter().find(|i| i.name.contains(name)).unwrap();
            assert_eq!(i.pass, Some(false), "{name}: {}", i.figure);
            assert_eq!(
                v.iter().filter(|i| i.pass == Some(false)).count(),
                1,
                "only `{name}` should fail: {v:#?}"
            );
        };
        let (g, e) = good_facts();
        let mut f = g.clone();
        f.out.out_of_range = 1;
        fails(&f, &e, "out-of-range");
        let mut f = g.clone();
        f.bridge.out_nan = 1;
        fails(&f, &e, "out-of-range");
        let mut f = g.clone();
        f.injected.crc = 4;
        fails(&f, &e, "injected as scheduled");
        let mut f = g.clone();
        f.bridge.crc_errors = 6;
        fails(&f, &e, "counted exactly");
        let mut f = g.clone();
        f.events[0].counts_ok = Some(false);
        fails(&f, &e, "counted exactly");
        let mut f = g.clone();
        f.events[0].detected = Some(false);
        fails(&f, &e, "detected");
        let mut f = g.clone();
        f.events[0].recovered = false;
        fails(&f, &e, "recovered");
        let mut f = g.clone();
        f.out.counter_gaps[0] = 1;
        fails(&f, &e, "frame lost");
        let mut f = g.clone();
        f.sim_tx_errors = 2;
        fails(&f, &e, "frame lost");
        let mut f = g.clone();
        f.rss.push((19.5, 45_000));
        fails(&f, &e, "resident memory");
        let mut f = g.clone();
        f.rt_allocations = 3;
        fails(&f, &e, "allocations");
        let mut f = g.clone();
        f.allocator_installed = false;
        fails(&f, &e, "allocations");
        let mut f = g.clone();
        f.loops[0].compute_overruns = 1;
        fails(&f, &e, "overrun caused by compute");
        f.allowed_compute_overruns = 1;
        assert!(evaluate(&f, &e).iter().all(|i| i.pass != Some(false)));
        f.loops[0].compute_overruns = 2;
        fails(&f, &e, "overrun caused by compute");
        let mut f = g.clone();
        f.loops[0].compute_p999_ns = 25_000;
        fails(&f, &e, "within budget");
        let mut f = g.clone();
        f.loops[0].wakeup_p99_ns = 130_000;
        fails(&f, &e, "wake-up latency");
        let mut f = g;
        f.baseline = BaselineFacts::Missing("cyclictest not installed".into());
        let v = evaluate(&f, &e);
        assert_eq!(v.last().unwrap().pass, None);
        assert!(v.last().unwrap().figure.contains("not installed"));
    }

    #[test]
    fn soak_interrupted_judges_what_ran_not_the_totals_of_a_fault_in_flight() {
        let (f, e) = good_facts();
        let mut v = evaluate(&f, &e);
        // The totals' names are the ones evaluate() writes.
        for n in FAULT_TOTAL_INVARIANTS {
            assert!(v.iter().any(|i| i.name == n), "no invariant `{n}`");
        }
        v[8].pass = Some(false); // a whole-run invariant that failed in what ran stays failed
        let failed_name = v[8].name.clone();
        mark_interrupted(
            &mut v,
            12.3,
            30.0,
            4,
            2,
            1,
            &["cut100ms injected at 12.2 s".into()],
        );
        for i in &v {
            if FAULT_TOTAL_INVARIANTS.contains(&i.name.as_str()) {
                assert_eq!(i.pass, None, "{}", i.name);
                assert!(i
                    .figure
                    .starts_with("not judged: cut100ms injected at 12.2 s still in its window"));
            }
        }
        assert_eq!(
            v.iter().find(|i| i.name == failed_name).unwrap().pass,
            Some(false)
        );
        let last = v.last().unwrap();
        assert_eq!(last.name, ALL_JUDGED_INVARIANT);
        assert_eq!(last.pass, None);
        assert_eq!(
            last.figure,
            "INTERRUPTED at 12.3 s of 30.0 s: 1 of 4 scheduled faults judged, 1 in their window \
             not judged, 2 not injected"
        );
        // Between faults (none in flight) the totals are judged.
        let mut v = evaluate(&f, &e);
        mark_interrupted(&mut v, 12.3, 30.0, 4, 1, 1, &[]);
        assert!(v
            .iter()
            .filter(|i| FAULT_TOTAL_INVARIANTS.contains(&i.name.as_str()))
            .all(|i| i.pass == Some(true)));
    }

    #[test]
    fn soak_messages_are_words_not_debug_output() {
        let (f, e) = good_facts();
        let v = evaluate(&f, &e);
        for i in &v {
            for raw in ["InjectedCounts", "{", "Some(", "[", "\\"] {
                assert!(
                    !i.figure.contains(raw),
                    "`{raw}` in {}: {}",
                    i.name,
                    i.figure
                );
            }
        }
        let injected = v
            .iter()
            .find(|i| i.name == "faults injected as scheduled")
            .unwrap();
        assert!(
            injected.figure.starts_with(&format!(
                "the simulator sent {} bad-CRC frames, {} counter jumps, {} short frames",
                f.injected.crc, f.injected.counter_jumps, f.injected.dlc
            )),
            "{}",
            injected.figure
        );
    }
}
