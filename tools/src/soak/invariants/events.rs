//! Per-fault judgement ([`judge_event`]): detection in PLANT_STATUS (a fault in the car ECU's
//! stream: in the car EPS's own frames), the faults cleared (with a car profile: the EPS
//! engaged again), SWA back within tolerance of the same phase of a reference period,
//! PLANT_DIAG and the EPS's faults counting exactly; and the simulator's stream gaps that make
//! a fault's recovery unjudgeable.

use super::expected::{car_delta, detection_bits, diag_delta, expected_delta, LinkEnv};
use super::PLANT_TIMING_BITS;
use crate::soak::monitor::{DiagSample, EpsSample, StatusSample, NEAR_TIMEOUT_NS};
use crate::soak::schedule::{FaultEvent, FaultKind, Timing, Windows};
use io_can::profile::EpsState;
use serde::Serialize;
use std::time::Duration;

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
    /// With a car profile: the EPS engaged (Active) in every EPS frame of the cleared window.
    pub eps_engaged: Option<bool>,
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
    /// SWA against the reference while the fault was active (its start to its end): how far
    /// the fault moved the outputs, RMS and largest difference, deg.
    pub during_rms_deg: f64,
    pub during_max_deg: f64,
    /// How much later than planned the first passing window started, s (0: recovered in
    /// the planned window).
    pub recovery_delay_s: Option<f64>,
    /// The check window shown (the passing one, else the first), s from the start.
    pub window_s: (f64, f64),
    /// PLANT_DIAG deltas over the event equal the expected ones (None: no PLANT_DIAG).
    pub counts_ok: Option<bool>,
    pub diag_delta: [u64; 7],
    pub diag_expected: [u64; 7],
    /// With a car profile: the EPS's steering faults (transitions into a fault state, read
    /// from its frames) from the fault's start to the end of the window shown, and how many
    /// the fault must cause.
    pub eps_faults: Option<u64>,
    pub eps_faults_expected: u64,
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
    /// Sorts the monitor's long gaps of the simulator's DRIVER_TORQUE stream into scheduled
    /// cuts and platform stalls (`timeout`: the link's).
    pub fn classify(
        long_gaps: &[(u64, u64)],
        link_timeout: Duration,
        t0_ns: u64,
        injected: &[FaultEvent],
    ) -> Self {
        Self::classify_stream(
            long_gaps,
            link_timeout,
            t0_ns,
            injected,
            FaultKind::driver_cut,
        )
    }

    /// The same for the car ECU's requests (`dropout`: the EPS's dropout time).
    pub fn classify_ecu(
        long_gaps: &[(u64, u64)],
        dropout: Duration,
        t0_ns: u64,
        injected: &[FaultEvent],
    ) -> Self {
        Self::classify_stream(long_gaps, dropout, t0_ns, injected, FaultKind::ecu_cut)
    }

    /// A gap belongs to a scheduled cut (`cut_of` gives a kind's cut of this stream) when its
    /// last frame before the silence is within 20 ms before the cut's injection or inside the
    /// cut; the others are the platform's.
    fn classify_stream(
        long_gaps: &[(u64, u64)],
        timeout: Duration,
        t0_ns: u64,
        injected: &[FaultEvent],
        cut_of: fn(&FaultKind) -> Option<Duration>,
    ) -> Self {
        let timeout = timeout.as_nanos() as u64;
        let mut g = StreamGaps::default();
        for &(start, len) in long_gaps {
            let at = start.saturating_sub(t0_ns) as f64 * 1e-9;
            let cut = injected.iter().any(|e| {
                cut_of(&e.kind).is_some_and(|d| {
                    let c = e.at.as_secs_f64();
                    at >= c - 0.02 && at <= c + d.as_secs_f64()
                })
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
    /// With a car profile: the EPS states read from its frames over the reference and check
    /// windows, sorted.
    pub eps: Option<&'a [EpsSample]>,
}

/// The times of the EPS's transitions into a fault state in `[from, to]` (the sample before
/// `from` gives the state it starts in).
fn eps_fault_rises(eps: &[EpsSample], from: u64, to: u64) -> Vec<u64> {
    let mut rises = Vec::new();
    let mut prev: Option<EpsState> = None;
    for s in eps.iter().filter(|s| s.t_ns <= to) {
        if s.t_ns >= from && s.state.is_fault() && !prev.is_some_and(EpsState::is_fault) {
            rises.push(s.t_ns);
        }
        prev = Some(s.state);
    }
    rises
}

#[derive(Debug, Clone)]
struct Window {
    shift: Duration,
    cleared: bool,
    status_samples: usize,
    residual_can: u16,
    residual_plant: u16,
    modes: Vec<u8>,
    eps_engaged: Option<bool>,
    c: Comparison,
    tol_rad: f64,
    within: bool,
}

fn judge_window(
    d: &EventData<'_>,
    t: &Timing,
    tol: &Tolerance,
    w: &Windows,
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
    // With a car profile the EPS must be engaged again: the ECU's lane-keeping torque back.
    let eps_engaged = d.eps.map(|eps| {
        let mut window = eps
            .iter()
            .filter(|s| s.t_ns >= clear_from && s.t_ns <= abs(ce))
            .peekable();
        window.peek().is_some() && window.all(|s| s.state == EpsState::Active)
    });
    let cleared = !clear.is_empty()
        && eps_engaged != Some(false)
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
        eps_engaged,
        c,
        tol_rad,
        within: c.samples as f64 >= want && c.rms <= tol_rad,
    }
}

/// Whether the fault showed in its detection window, and how long after its start: in
/// PLANT_STATUS, or a fault in the car ECU's stream as a new steering fault in the EPS's
/// frames. (None, None): not expected to show.
fn detection(d: &EventData<'_>, w: &Windows, env: &LinkEnv) -> (Option<bool>, Option<f64>) {
    let abs = |x: Duration| d.t0_ns + x.as_nanos() as u64;
    let (from, to) = (abs(w.start), abs(w.detect_end));
    let first = match detection_bits(&d.event.kind, env) {
        None if d.event.kind.in_ecu_stream() => d
            .eps
            .and_then(|eps| eps_fault_rises(eps, from, to).first().copied()),
        None => return (None, None),
        Some((cb, pb)) => d
            .status
            .iter()
            .find(|s| {
                s.t_ns >= from
                    && s.t_ns <= to
                    && (s.can_faults & cb != 0 || s.plant_faults & pb != 0)
            })
            .map(|s| s.t_ns),
    };
    (
        Some(first.is_some()),
        first.map(|t| t.saturating_sub(from) as f64 / 1e6),
    )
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
    let (detected, detect_ms) = detection(d, &w, env);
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
    let during = compare_periodic(
        d.swa,
        (abs(w.start), abs(w.end)),
        (abs(w.ref_start), abs(w.ref_end)),
        t.period.as_nanos() as u64,
    );
    let eps_expected = car_delta(&d.event.kind).temporary_faults;
    let shown_end = abs(w.check_start + shown.shift + len);
    let eps_faults = d
        .eps
        .map(|eps| eps_fault_rises(eps, abs(w.start), shown_end).len() as u64);
    let eps_ok = eps_faults.is_none_or(|n| n == eps_expected);
    let (counts_ok, delta) = match (d.diag_before, d.diag_after) {
        (Some(b), Some(a)) => {
            let delta = diag_delta(&b.counters, &a.counters);
            (Some(delta == expected && eps_ok), delta)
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
        eps_engaged: shown.eps_engaged,
        rms_deg: c.rms.to_degrees(),
        max_deg: c.max.to_degrees(),
        tol_deg: shown.tol_rad.to_degrees(),
        ref_pp_deg: c.ref_pp.to_degrees(),
        samples: c.samples,
        within_tolerance: shown.within,
        recovered: pass.is_some(),
        first_window_rms_deg: first.c.rms.to_degrees(),
        during_rms_deg: during.rms.to_degrees(),
        during_max_deg: during.max.to_degrees(),
        recovery_delay_s: pass.map(|p| p.shift.as_secs_f64()),
        window_s: (
            (w.check_start + shown.shift).as_secs_f64(),
            (w.check_start + shown.shift + len).as_secs_f64(),
        ),
        counts_ok,
        diag_delta: delta,
        diag_expected: expected,
        eps_faults,
        eps_faults_expected: eps_expected,
        disturbed_by: None,
    }
}
