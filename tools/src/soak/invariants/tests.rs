//! The verdict's functions on built facts: each invariant and each per-fault judgement fails
//! on the regression it is there for.

use super::events::*;
use super::expected::*;
use super::*;
use crate::soak::monitor::{DiagSample, EpsSample, OutputCheck, StatusSample, WireCounts};
use crate::soak::schedule::{FaultEvent, FaultKind, FaultSchedule, Timing};
use io_can::fault as can_fault;
use io_can::profile::{CarEpsStats, EpsState, FaultCause};
use io_can::BridgeStats;
use std::time::Duration;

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
            eps: None,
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
                eps: None,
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
        ecu_gaps: StreamGaps::default(),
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
            eps_engaged: None,
            rms_deg: 0.1,
            max_deg: 0.2,
            tol_deg: 1.0,
            ref_pp_deg: 30.0,
            samples: 5000,
            within_tolerance: true,
            recovered: true,
            first_window_rms_deg: 0.1,
            during_rms_deg: 0.0,
            during_max_deg: 0.0,
            recovery_delay_s: Some(0.0),
            window_s: (14.0, 16.0),
            counts_ok: Some(true),
            diag_delta: [0, 5, 1, 0, 0, 0, 5],
            diag_expected: [0, 5, 1, 0, 0, 0, 5],
            eps_faults: None,
            eps_faults_expected: 0,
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
        car: None,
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
    assert!((g.unscheduled[0].0 - 15.0).abs() < 1e-9 && (g.unscheduled[0].1 - 74.0).abs() < 1e-9);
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
    // With a car profile: its EPS's invariant is one of the totals too.
    let (f, e) = car_facts();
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
    let (cf, ce) = car_facts();
    for i in v.iter().chain(&evaluate(&cf, &ce)) {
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

/// EPS states every 40 ms (EPS_STATUS) to `end_ms`, each from `f(t)`.
fn eps_states(end_ms: u64, f: impl Fn(u64) -> EpsState) -> Vec<EpsSample> {
    (0..end_ms / 40)
        .map(|k| {
            let t_ns = k * 40 * MS + 1_000_000;
            EpsSample {
                t_ns,
                state: f(t_ns),
            }
        })
        .collect()
}

fn judge_with_eps(ev: FaultEvent, s: &[(u64, f64)], eps: &[EpsSample]) -> EventResult {
    let clean = status(20_000, |_| (0, 0));
    judge_event(
        &EventData {
            event: ev,
            t0_ns: 0,
            swa: s,
            status: &clean,
            diag_before: diag(9 * 1000 * MS, [0; 7]),
            diag_after: diag(15 * 1000 * MS, [0; 7]),
            slide_to: None,
            eps: Some(eps),
        },
        &Timing::default(),
        &Tolerance::default(),
        &LinkEnv::default(),
        1,
    )
}

/// An ECU-stream fault is detected as a steering fault in the EPS's frames, cleared only
/// when the EPS is engaged again, and counted as exactly one EPS fault.
#[test]
fn soak_ecu_stream_fault_is_judged_on_the_car_eps_frames() {
    let ev = FaultEvent {
        at: Duration::from_secs(10),
        kind: FaultKind::EcuCut(Duration::from_millis(200)),
    };
    let fault = 10_050 * MS..11_100 * MS;
    // The lane-keeping torque withdrawn while the EPS is faulted: the SWA moves, then is back.
    let s = swa(20_000, |t, v| if fault.contains(&t) { v - 0.05 } else { v });
    let good = eps_states(20_000, |t| {
        if fault.contains(&t) {
            EpsState::TemporaryFault
        } else {
            EpsState::Active
        }
    });
    let r = judge_with_eps(ev, &s, &good);
    assert_eq!(r.detected, Some(true), "{r:?}");
    assert!(r.detect_ms.unwrap() < 100.0, "{r:?}");
    assert!(
        r.cleared && r.recovered && r.eps_engaged == Some(true),
        "{r:?}"
    );
    assert_eq!((r.eps_faults, r.eps_faults_expected), (Some(1), 1));
    assert_eq!(r.counts_ok, Some(true));
    assert!(
        r.during_max_deg > 2.5,
        "the SWA moved by {} deg",
        r.during_max_deg
    );

    // The EPS never engages again: not cleared, not recovered.
    let stuck = eps_states(20_000, |t| {
        if t >= fault.start {
            EpsState::TemporaryFault
        } else {
            EpsState::Active
        }
    });
    let r = judge_with_eps(ev, &s, &stuck);
    assert!(
        r.detected == Some(true) && !r.cleared && !r.recovered,
        "{r:?}"
    );
    assert_eq!(r.eps_engaged, Some(false));
    // It never faulted: not detected, miscounted.
    let never = eps_states(20_000, |_| EpsState::Active);
    let r = judge_with_eps(ev, &s, &never);
    assert_eq!(r.detected, Some(false));
    assert_eq!((r.eps_faults, r.counts_ok), (Some(0), Some(false)));
    // It faulted twice: miscounted.
    let twice = eps_states(20_000, |t| {
        if fault.contains(&t) || (12_000 * MS..12_100 * MS).contains(&t) {
            EpsState::TemporaryFault
        } else {
            EpsState::Active
        }
    });
    let r = judge_with_eps(ev, &s, &twice);
    assert_eq!((r.eps_faults, r.counts_ok), (Some(2), Some(false)));
    // A fault outside the ECU's stream must not fault the EPS.
    let cut = FaultEvent {
        at: Duration::from_secs(10),
        kind: FaultKind::Load(Duration::from_secs(1)),
    };
    let r = judge_with_eps(cut, &swa(20_000, |_, v| v), &twice);
    assert_eq!((r.eps_faults, r.eps_faults_expected), (Some(2), 0));
    assert_eq!(r.counts_ok, Some(false));
    let r = judge_with_eps(cut, &swa(20_000, |_, v| v), &never);
    assert!(r.recovered && r.counts_ok == Some(true), "{r:?}");
}

fn car_facts() -> (RunFacts, Expected) {
    // good_facts' schedule and the ECU stream's three faults.
    let s = FaultSchedule::parse("crcx5@10s,ecucut@20s,ecucrcx3@30s,ecucounter@40s").unwrap();
    let e = expected(&s, &LinkEnv::default());
    assert_eq!(
        e.car,
        CarExpected {
            checksum_errors: 3,
            counter_errors: 2,
            dropouts: 1,
            temporary_faults: 3,
            // Motion, Checksum, Counter, Dlc, Dropout, DriverTorque
            faults_by_cause: [0, 1, 1, 0, 1, 0],
        }
    );
    let (mut f, plain) = good_facts();
    assert_eq!(e.diag, plain.diag, "the plant's own dialect is untouched");
    f.injected.ecu_crc = 3;
    f.injected.ecu_counter_jumps = 1;
    f.injected.ecu_cuts = 1;
    f.car = Some(CarFacts {
        profile: "toyota_tss2".into(),
        requests_on_wire: 4000,
        eps: CarEpsStats {
            request_frames: 4000,
            checksum_errors: 3,
            counter_errors: 2,
            dropouts: 1,
            temporary_faults: 3,
            faults_by_cause: [0, 1, 1, 0, 1, 0],
            ..CarEpsStats::default()
        },
        ..CarFacts::default()
    });
    (f, e)
}

#[test]
fn soak_car_eps_invariant_fails_on_an_unexplained_fault_or_a_lost_request() {
    let judge = |f: &RunFacts, e: &Expected| {
        let c = f.car.as_ref().unwrap();
        wire::car_eps_counted(f, c, &e.car)
    };
    let (f, e) = car_facts();
    let i = judge(&f, &e);
    assert_eq!(i.pass, Some(true), "{}", i.figure);
    assert_eq!(i.name, CAR_EPS_INVARIANT);
    assert!(evaluate(&f, &e).iter().any(|i| i.name == CAR_EPS_INVARIANT));
    let (plain, _) = good_facts();
    assert!(!evaluate(&plain, &e)
        .iter()
        .any(|i| i.name == CAR_EPS_INVARIANT));
    // An unexplained fault is named by its cause.
    let (mut f, e) = car_facts();
    let c = f.car.as_mut().unwrap();
    c.eps.temporary_faults = 26;
    c.eps.faults_by_cause[FaultCause::Motion.index()] = 23;
    let i = judge(&f, &e);
    assert_eq!(i.pass, Some(false));
    assert!(
        i.figure
            .contains("does not explain: 23 on the steering motion"),
        "{}",
        i.figure
    );
    // A fault of the right count but the wrong cause is caught too.
    let (mut f, e) = car_facts();
    f.car.as_mut().unwrap().eps.faults_by_cause = [1, 1, 1, 0, 0, 0];
    assert_eq!(judge(&f, &e).pass, Some(false));
    let broken: [fn(&mut CarFacts); 6] = [
        |c| c.eps.temporary_faults += 1,
        |c| c.eps.permanent_faults = 1,
        |c| c.eps.request_frames -= 1,
        |c| c.eps.checksum_errors += 1,
        |c| c.eps.counter_errors -= 1,
        |c| c.eps.dlc_errors = 1,
    ];
    for (k, b) in broken.iter().enumerate() {
        let (mut f, e) = car_facts();
        b(f.car.as_mut().unwrap());
        assert_eq!(judge(&f, &e).pass, Some(false), "case {k}");
    }
    // A platform stall that silenced the ECU may add a dropout and its fault; one that
    // silenced only the driver's stream may not.
    let with_a_stall_and_a_dropout = |on_ecu: bool| {
        let (mut f, e) = car_facts();
        let gaps = if on_ecu { &mut f.ecu_gaps } else { &mut f.gaps };
        gaps.unscheduled.push((15.0, 80.0));
        gaps.unscheduled_over = 1;
        let c = f.car.as_mut().unwrap();
        c.eps.dropouts += 1;
        c.eps.temporary_faults += 1;
        c.eps.faults_by_cause[FaultCause::Dropout.index()] += 1;
        (f, e)
    };
    let (f, e) = with_a_stall_and_a_dropout(false);
    assert_eq!(judge(&f, &e).pass, Some(false));
    let (f, e) = with_a_stall_and_a_dropout(true);
    let i = judge(&f, &e);
    assert_eq!(i.pass, Some(true), "{}", i.figure);
    assert!(i.figure.contains("80 ms at 15.00 s"), "{}", i.figure);
}
