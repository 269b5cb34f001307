//! The wire invariants: what the plant sent is sane, the faults reached the wire as scheduled,
//! the bridge counted each exactly, and no frame was lost that was not injected lost.

use super::CAR_EPS_INVARIANT;
use super::{inv, CarExpected, CarFacts, Expected, Invariant, RunFacts, StreamGaps};
use crate::soak::monitor::DIAG_NAMES;
use io_can::profile::FaultCause;

/// Every output frame decoded, none bad, none clamped or NaN in the bridge.
pub(super) fn no_bad_output(f: &RunFacts) -> Invariant {
    let o = &f.out;
    let b = &f.bridge;
    inv(
        "no NaN or out-of-range value sent",
        o.total() > 0 && o.bad() == 0 && b.out_clamped == 0 && b.out_nan == 0,
        format!(
            "{} output frames decoded (steering {}, rack {}, status {}, diag {}): {} bad CRC, \
             {} wrong DLC, {} unknown id, {} out of range, {} non-finite; bridge clamped {}, \
             NaN {}; SWA {:+.1}..{:+.1} deg, rack force {:+.0}..{:+.0} N{}",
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
            o.force_max,
            if f.car.is_some() {
                format!(
                    "; car EPS frames {} ({} with a wrong length, checksum or counter)",
                    o.car_frames, o.car_bad
                )
            } else {
                String::new()
            }
        ),
    )
}

/// The car EPS received every request the ECU sent, counted the injected checksum and
/// counter errors exactly, and faulted once per ECU-stream fault (a platform stall that
/// silenced the ECU beyond the EPS's dropout time may add a dropout each), never
/// permanently.
pub(super) fn car_eps_counted(f: &RunFacts, c: &CarFacts, e: &CarExpected) -> Invariant {
    let stalls = f.ecu_gaps.unscheduled_count();
    let within = |got: u64, want: u64| (want..=want + stalls).contains(&got);
    // Faults of causes the schedule does not explain (a stall's dropout allowed).
    let unexplained: Vec<String> = FaultCause::ALL
        .iter()
        .filter_map(|cause| {
            let (got, want) = (
                c.eps.faults_by_cause[cause.index()],
                e.faults_by_cause[cause.index()],
            );
            let allowed = if *cause == FaultCause::Dropout {
                want + stalls
            } else {
                want
            };
            (got > allowed).then(|| format!("{} on {}", got - want, cause.words()))
        })
        .collect();
    let ok = c.requests_on_wire > 0
        && unexplained.is_empty()
        && c.eps.request_frames == c.requests_on_wire
        && c.eps.checksum_errors == e.checksum_errors
        && c.eps.counter_errors == e.counter_errors
        && c.eps.dlc_errors == 0
        && within(c.eps.dropouts, e.dropouts)
        && within(c.eps.temporary_faults, e.temporary_faults)
        && c.eps.permanent_faults == 0;
    inv(
        CAR_EPS_INVARIANT,
        ok,
        format!(
            "{}: the EPS received {} of the ECU's {} torque requests; EPS/expected: checksum \
             errors {}/{}, counter errors {}/{}, dlc errors {}/0, dropouts {}/{}, temporary \
             faults {}/{}, permanent faults {}/0{}; the ECU withheld {} requests while the EPS \
             reported a fault{}",
            c.profile,
            c.eps.request_frames,
            c.requests_on_wire,
            c.eps.checksum_errors,
            e.checksum_errors,
            c.eps.counter_errors,
            e.counter_errors,
            c.eps.dlc_errors,
            c.eps.dropouts,
            e.dropouts,
            c.eps.temporary_faults,
            e.temporary_faults,
            c.eps.permanent_faults,
            if stalls > 0 {
                format!(
                    " (the ECU silent beyond the dropout time {stalls} times unscheduled: a \
                     dropout each allowed{})",
                    stall_list(&f.ecu_gaps)
                )
            } else {
                String::new()
            },
            c.requests_withheld,
            if unexplained.is_empty() {
                String::new()
            } else {
                format!(
                    "; faults the schedule does not explain: {}",
                    unexplained.join(", ")
                )
            }
        ),
    )
}

/// The emulator injected what the schedule asked, and the wire showed it.
pub(super) fn injected_as_scheduled(f: &RunFacts, e: &Expected) -> Invariant {
    let w = &f.wire;
    let jumps_ok = counter_jumps_ok(f, e);
    // The ECU's faults are judged by the car EPS's invariant; here only their injection.
    let inj_ok = f.injected == e.injected
        && w.bad_crc == e.injected.crc
        && w.bad_dlc == e.injected.dlc
        && w.unknown_ids == e.injected.unknown
        && w.out_of_range == e.injected.range
        && jumps_ok
        && f.gaps.scheduled_seen == e.diag[0];
    inv(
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
    )
}

/// The bridge's PLANT_DIAG counters against the schedule, whole run and per fault.
pub(super) fn counted_exactly(f: &RunFacts, e: &Expected) -> Invariant {
    let b = &f.bridge;
    let w = &f.wire;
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
    inv(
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
    )
}

/// No gap in the outputs' alive counters, no input frame lost beyond the injected, no send
/// or receive error.
pub(super) fn no_unexplained_loss(f: &RunFacts, e: &Expected) -> Invariant {
    let o = &f.out;
    let b = &f.bridge;
    let w = &f.wire;
    let jumps_ok = counter_jumps_ok(f, e);
    let gaps: u64 = o.counter_gaps.iter().sum::<u64>() + o.counter_repeats.iter().sum::<u64>();
    inv(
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
    )
}

/// Counter jumps and the values they skipped on the wire as the schedule asks. On the wire
/// every crc/dlc burst also shows as one counter jump. A platform stall longer than the link
/// timeout resets the counter check (as in the bridge): a fault inside one shows fewer jumps.
fn counter_jumps_ok(f: &RunFacts, e: &Expected) -> bool {
    let w = &f.wire;
    let wire_jumps_expected = e.diag[2];
    let disturbed_events = f.events.iter().filter(|r| r.disturbed_by.is_some()).count();
    if disturbed_events == 0 {
        w.counter_jumps == wire_jumps_expected && w.counter_skipped == e.lost_frames
    } else {
        w.counter_jumps <= wire_jumps_expected && w.counter_skipped <= e.lost_frames
    }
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
