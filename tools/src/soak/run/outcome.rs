//! The soak's end: its roles stopped in order, the whole-run invariants and the real-time
//! rules judged, `soak.json` written, the verdict printed and the report generated.

use super::roles::Roles;
use super::sampling::Progress;
use super::setup::Plan;
use super::words::{fmt_t, stall_line, verdict_word};
use crate::can_link::{CanLinkReport, DriveSummary};
use crate::report::{self, Budgets};
use crate::soak::invariants::{
    self, bridge_since, BaselineFacts, Expected, InjectedCounts, Invariant, LoopFacts, StreamGaps,
};
use crate::soak::monitor::Monitor;
use crate::soak::schedule::FaultSchedule;
use anyhow::{anyhow, bail, Context, Result};
use io_can::BridgeStats;
use rt_core::runtime::baseline::CyclictestResult;
use rt_core::runtime::plant::EpasCounters;
use rt_core::runtime::timer::monotonic_now_ns;
use rt_core::runtime::verdict::{self, CanMeasured, Limits, LoopMeasured, RunFacts, VerdictInput};
use rt_core::runtime::{alloc, LoopReport, LoopSummary, Percentiles};
use serde_json::{json, Value};
use std::sync::atomic::Ordering;
use std::sync::Arc;
use std::time::Duration;

/// What the stopped roles measured.
pub(super) struct Ended {
    /// The soak's time zero, monotonic ns.
    pub(super) t0: u64,
    pub(super) elapsed: Duration,
    pub(super) baseline: Result<CyclictestResult, String>,
    pub(super) sim: DriveSummary,
    pub(super) link: CanLinkReport,
    pub(super) epas_summary: LoopSummary,
    pub(super) epas_report: LoopReport,
    pub(super) epas_counters: Arc<EpasCounters>,
    pub(super) chassis: super::chassis::Incarnations,
    /// Allocations in the RT threads since the roles started.
    pub(super) rt_allocations: u64,
    /// Time the CPU-load fault's worker spun, ms.
    pub(super) load_ms: u64,
}

/// Stops the floor (with the run it measured beside), the simulator (its port stays open),
/// at once the link (well before its 50 ms link-lost timeout), then the loops.
pub(super) fn stop_roles(roles: Roles, p: &mut Progress) -> Result<Ended> {
    let elapsed = Duration::from_nanos(monotonic_now_ns() - roles.t0);
    let baseline = match roles.floor {
        None => Err("not requested (--baseline 0)".to_string()),
        Some(Err(e)) => Err(e),
        Some(Ok(c)) => c.finish().map_err(|e| e.to_string()),
    };
    roles.sim.stop.store(true, Ordering::Release);
    let sim = roles.sim.thread.join();
    roles.link.stop.store(true, Ordering::Release);
    let link = roles.link.link.join();
    drop(roles.sim.keep);
    roles.epas.stop.store(true, Ordering::Release);
    let epas_summary = roles.epas.handle.join().map_err(|e| anyhow!(e));
    let mut chassis = roles.chassis;
    chassis.kill()?;
    let epas_reports = roles.epas.reporter.finish()?;
    let rt_allocations = alloc::rt_allocations() - roles.alloc_before;
    let load_ms = roles.load.finish();
    if let Some(e) = p.setup_error.take() {
        return Err(e);
    }
    let epas_report = epas_reports
        .into_iter()
        .find(|r| r.name == "epas")
        .ok_or_else(|| anyhow!("no EPAS report"))?;
    Ok(Ended {
        t0: roles.t0,
        elapsed,
        baseline,
        sim: sim?,
        link: link?,
        epas_summary: epas_summary?,
        epas_report,
        epas_counters: roles.epas.counters,
        chassis,
        rt_allocations,
        load_ms,
    })
}

/// What the soak judged.
pub(super) struct Judged {
    pub(super) invariants: Vec<Invariant>,
    pub(super) pass: bool,
    pub(super) expected: Expected,
    /// The monitor at the end.
    pub(super) monitor: Monitor,
    /// The link's bridge counters since the warm-up.
    pub(super) bridge: BridgeStats,
}

/// The whole-run invariants, the real-time rules, and whether every fault was judged.
pub(super) fn judge(plan: &Plan, e: &Ended, p: &Progress) -> Result<Judged> {
    let m = plan
        .mon
        .lock()
        .map_err(|_| anyhow!("monitor poisoned"))?
        .clone();
    let bridge = match &p.startup_diag {
        Some(d) => bridge_since(&e.link.bridge, d),
        None => e.link.bridge,
    };
    let injected = FaultSchedule {
        events: p.injected.clone(),
    };
    let expected = invariants::expected(&injected, &plan.env);
    let facts = whole_run_facts(plan, e, p, &m, bridge);
    let mut invs = invariants::evaluate(&facts, &expected);
    invs.extend(realtime_invariants(plan, e));
    completeness(plan, p, e.elapsed, &mut invs);
    let pass = invs.iter().all(|i| i.pass != Some(false));
    Ok(Judged {
        invariants: invs,
        pass,
        expected,
        monitor: m,
        bridge,
    })
}

fn whole_run_facts(
    plan: &Plan,
    e: &Ended,
    p: &Progress,
    m: &Monitor,
    bridge: BridgeStats,
) -> invariants::RunFacts {
    let (rt, t, inj) = (&plan.config.runtime, &plan.opts.timing, &e.sim.injected);
    invariants::RunFacts {
        duration_s: e.elapsed.as_secs_f64(),
        warmup_s: t.warmup.as_secs_f64(),
        out: m.out,
        wire: m.wire,
        bridge,
        injected: InjectedCounts {
            crc: inj.crc,
            counter_jumps: inj.counter_jumps,
            dlc: inj.dlc,
            unknown: inj.unknown,
            range: inj.range,
            cuts: inj.cuts,
            ecu_crc: inj.ecu_crc,
            ecu_counter_jumps: inj.ecu_counter_jumps,
            ecu_cuts: inj.ecu_cuts,
        },
        sim_tx_errors: e.sim.tx_errors,
        gaps: StreamGaps::classify(&m.long_gaps, plan.env.link_timeout, e.t0, &p.injected),
        ecu_gaps: StreamGaps::classify_ecu(&m.ecu_long_gaps, m.ecu_dropout(), e.t0, &p.injected),
        link_rx_errors: e.link.rx_errors,
        events: p.judged.clone(),
        rss: p.rss.clone(),
        rss_from_s: p.rss_from.unwrap_or(t.warmup.as_secs_f64()),
        rss_tolerance_kib: plan.opts.rss_tolerance_kib,
        allocator_installed: alloc::is_installed(),
        rt_allocations: e.rt_allocations,
        link_allocations: e.link.allocations,
        loops: loop_facts(plan, e),
        baseline: match &e.baseline {
            Ok(b) => BaselineFacts::Measured {
                p50_ns: b.p50_ns,
                p99_ns: b.p99_ns,
                max_ns: b.max_ns,
            },
            Err(e) => BaselineFacts::Missing(e.clone()),
        },
        wakeup_factor: rt.wakeup_vs_baseline_factor,
        allowed_compute_overruns: rt.allowed_compute_overruns,
        car: car_facts(e, m),
    }
}

/// The car EPS's counters from the link and its ECU's from the simulator (`can.profile`).
fn car_facts(e: &Ended, m: &Monitor) -> Option<invariants::CarFacts> {
    let car = e.link.car?;
    Some(invariants::CarFacts {
        profile: car.profile.to_string(),
        requests_on_wire: m.wire.ecu_requests,
        requests_withheld: e.sim.ecu.map_or(0, |u| u.requests_withheld),
        eps: car.stats,
    })
}

/// The loops' counters and percentiles; with runtime.chassis = "can" no chassis loop ran
/// (the simulator's model is the chassis).
fn loop_facts(plan: &Plan, e: &Ended) -> Vec<LoopFacts> {
    let rt = &plan.config.runtime;
    let fact = |name: &str, c: &rt_core::runtime::LoopCounters, cp: Percentiles, wp, budget| {
        let wp: Percentiles = wp;
        LoopFacts {
            name: name.into(),
            ticks: c.ticks,
            overruns: c.overruns,
            skipped: c.skipped,
            compute_overruns: c.compute_overruns,
            compute_p999_ns: cp.p999,
            compute_budget_ns: budget,
            wakeup_p50_ns: wp.p50,
            wakeup_p99_ns: wp.p99,
            wakeup_max_ns: wp.max,
        }
    };
    let mut loops = vec![fact(
        "epas",
        &e.epas_summary.counters,
        e.epas_report.compute_percentiles(),
        e.epas_report.wakeup_percentiles(),
        rt.epas_compute_budget_us * 1000,
    )];
    if !plan.over_can {
        let ch = &e.chassis.done;
        loops.push(fact(
            "chassis",
            &ch.counters,
            Percentiles::of(&ch.compute),
            Percentiles::of(&ch.wakeup),
            rt.chassis_compute_budget_us * 1000,
        ));
    }
    loops
}

/// The run's rules on real time itself (rt_core::runtime::verdict), judged as `run` does:
/// SCHED_FIFO at the configured priority and core (the CAN link thread's too; the chassis's in
/// every incarnation, from `platform.json` as the report reads it), memory locked, deadlines
/// within limit.
fn realtime_invariants(plan: &Plan, e: &Ended) -> Vec<Invariant> {
    let facts = plan.facts.borrow();
    let rt_input = VerdictInput {
        limits: Limits::of(&plan.config.runtime, &plan.config.can),
        loops: vec![
            LoopMeasured::of(&e.epas_summary, &e.epas_report, None),
            LoopMeasured {
                name: "chassis".into(),
                thread: facts.thread("chassis").cloned(),
                counters: Some(e.chassis.done.counters),
                ..LoopMeasured::default()
            },
        ],
        rt_allocations: None,
        can: Some(CanMeasured {
            thread: Some(e.link.rt_status.clone()),
            ..CanMeasured::default()
        }),
        model_fault: e
            .epas_counters
            .snapshot()
            .model_fault
            .map(|f| f.to_string()),
        chassis_model_fault: e.chassis.done.model_fault.map(|f| f.to_string()),
        chassis_supervision: e.chassis.done.supervision,
    };
    let chassis_words = incarnation_words(&facts);
    verdict::realtime_rules(&rt_input)
        .into_iter()
        .filter(|r| r.pass.is_some())
        .map(|r| Invariant {
            figure: match (r.reason.is_empty(), r.name.starts_with("chassis ran at")) {
                (true, _) => r.figure,
                (false, true) => format!("{}{chassis_words}", r.reason),
                (false, false) => r.reason,
            },
            name: r.name,
            pass: r.pass,
        })
        .collect()
}

/// How many chassis incarnations did not run real-time, when it was restarted: ` (2 of 3
/// chassis incarnations)`.
fn incarnation_words(facts: &RunFacts) -> String {
    let incarnations: Vec<_> = facts
        .threads
        .iter()
        .filter(|(n, _)| n == "chassis" || n.starts_with("chassis-"))
        .map(|(_, t)| t)
        .collect();
    if incarnations.len() < 2 {
        return String::new();
    }
    let not_rt = incarnations
        .iter()
        .filter(|t| !verdict::ran_as_requested(t))
        .count();
    format!(" ({not_rt} of {} chassis incarnations)", incarnations.len())
}

/// Interrupted: what was still in flight is not judged. Otherwise every scheduled fault must
/// have been judged.
fn completeness(plan: &Plan, p: &Progress, elapsed: Duration, invs: &mut Vec<Invariant>) {
    let scheduled = plan.opts.schedule.events.len();
    if p.interrupted {
        let in_flight: Vec<String> = p.injected[p.judged.len()..]
            .iter()
            .map(|e| format!("{} injected at {:.1} s", e.kind, e.at.as_secs_f64()))
            .collect();
        invariants::mark_interrupted(
            invs,
            elapsed.as_secs_f64(),
            plan.opts.duration.as_secs_f64(),
            scheduled,
            p.injected.len(),
            p.judged.len(),
            &in_flight,
        );
    } else if p.judged.len() < scheduled {
        invs.push(Invariant {
            name: invariants::ALL_JUDGED_INVARIANT.into(),
            pass: Some(false),
            figure: format!(
                "{} of {scheduled} injected, {} judged",
                p.injected.len(),
                p.judged.len(),
            ),
        });
    }
}

/// Disturbances this platform caused on its own (not scheduled): the simulator silent for
/// longer than the link timeout (with a car profile: its ECU longer than the EPS's dropout
/// time), the EPAS loop stalled for many periods. Printed when there were any.
fn platform_stalls(e: &Ended, p: &Progress, j: &Judged) -> Value {
    let m = &j.monitor;
    let ecu_gaps = StreamGaps::classify_ecu(&m.ecu_long_gaps, m.ecu_dropout(), e.t0, &p.injected)
        .unscheduled_count();
    let scheduled_lost = j.expected.diag[0];
    let eplant = e.epas_counters.snapshot();
    let epas_wakeup_max = e.epas_report.wakeup_percentiles().max;
    let unscheduled_gaps = m.wire.gaps_over_timeout.saturating_sub(scheduled_lost);
    if let Some(line) = stall_line(
        unscheduled_gaps,
        m.wire.max_gap_ns,
        e.sim.skipped,
        eplant.max_lag_steps,
        epas_wakeup_max,
    ) {
        println!("soak: {line}");
    }
    json!({
        "simulator_gaps_unscheduled": unscheduled_gaps,
        "simulator_longest_gap_ms": m.wire.max_gap_ns as f64 / 1e6,
        "simulator_skipped_periods": e.sim.skipped,
        "epas_max_lag_steps": eplant.max_lag_steps,
        "epas_max_wakeup_ms": epas_wakeup_max as f64 / 1e6,
        "ecu_request_gaps_unscheduled": ecu_gaps,
        "disturbed": unscheduled_gaps > 0 || ecu_gaps > 0 || eplant.max_lag_steps >= 20,
    })
}

/// `soak.json`: the soak's set-up, the platform, each loop, the link, the simulator, the
/// monitor, the faults and the invariants.
pub(super) fn write_soak_json(
    plan: &Plan,
    e: &Ended,
    p: &Progress,
    j: &Judged,
) -> Result<std::path::PathBuf> {
    let stalls = platform_stalls(e, p, j);
    let m = &j.monitor;
    let doc = json!({
        "verdict": verdict_word(j.pass, p.interrupted),
        "soak": soak_section(plan, e, p),
        "platform": platform_section(plan, e),
        "epas": epas_section(e),
        "chassis": chassis_section(e),
        "rt_allocations": e.rt_allocations,
        "allocator_installed": alloc::is_installed(),
        "can": can_section(e, j),
        "simulator": {
            "ticks": e.sim.ticks,
            "skipped": e.sim.skipped,
            "sent": e.sim.sent,
            "tx_errors": e.sim.tx_errors,
            "rx_errors": e.sim.rx_errors,
        },
        "monitor": {"outputs": m.out, "wire": m.wire, "first_bad": m.first_bad},
        "car": car_section(e, m),
        "expected": j.expected,
        "faults": p.judged,
        "invariants": j.invariants,
        "baseline": match &e.baseline {
            Ok(b) => serde_json::to_value(b)?,
            Err(e) => json!({"error": e}),
        },
        "rss_kib": p.rss,
        "platform_stalls": stalls,
    });
    let path = plan.opts.out.join("soak.json");
    std::fs::write(&path, serde_json::to_string_pretty(&doc)?)
        .with_context(|| format!("writing {}", path.display()))?;
    Ok(path)
}

/// With a car profile: the EPS's counters (the link's, as judged), its state at the end and
/// last fault, and what its ECU sent and read.
fn car_section(e: &Ended, m: &Monitor) -> Value {
    let (Some(car), Some(facts)) = (e.link.car, car_facts(e, m)) else {
        return Value::Null;
    };
    json!({
        "eps": facts,
        "eps_state_at_end": format!("{:?}", car.state),
        "ecu": e.sim.ecu.map(|u| u.json()),
    })
}

fn soak_section(plan: &Plan, e: &Ended, p: &Progress) -> Value {
    let (o, t) = (plan.opts, &plan.opts.timing);
    json!({
        "command": o.command,
        "duration_s": o.duration.as_secs_f64(),
        "elapsed_s": e.elapsed.as_secs_f64(),
        "interrupted": p.interrupted,
        "can": o.can,
        "faults": o.schedule.to_string(),
        "timing": {
            "period_s": t.period.as_secs_f64(), "settle_s": t.settle.as_secs_f64(),
            "margin_s": t.margin.as_secs_f64(), "warmup_s": t.warmup.as_secs_f64(),
            "detect_after_s": t.detect_after.as_secs_f64(),
        },
        "tolerance": o.tolerance,
        "driver": {"amplitude_nm": o.amplitude_nm, "period_s": t.period.as_secs_f64(),
                   "speed_kmh": o.speed_kmh},
        "lane_keep_nm": o.ecu.map(|_| o.lane_keep_nm),
        "bus_prefix": plan.setup.bus_prefix,
        "chassis_incarnations": e.chassis.started,
        "chassis_provider": steerplant::chassis_slot::provider_json(&plan.setup.config),
        "load_ms": e.load_ms,
    })
}

fn platform_section(plan: &Plan, e: &Ended) -> Value {
    let platform = &plan.platform;
    json!({
        "kernel": platform.kernel,
        "kernel_version": platform.kernel_version,
        "preempt_rt": platform.preempt_rt,
        "sched_fifo": e.epas_summary.status.sched_fifo,
        "sched_fifo_permitted": platform.sched_fifo,
        "cpus": platform.cpus,
    })
}

fn epas_section(e: &Ended) -> Value {
    let (s, c) = (&e.epas_summary, &e.epas_summary.counters);
    with_counters(
        c,
        json!({
            "rt_allocations": s.rt_allocations,
            "wakeup_ns": json!(&e.epas_report.wakeup_percentiles()),
            "compute_ns": json!(&e.epas_report.compute_percentiles()),
            "rt_status": s.status,
            "plant": e.epas_counters.snapshot(),
        }),
    )
}

/// `section` with a loop's tick counters added.
fn with_counters(c: &rt_core::runtime::LoopCounters, mut section: Value) -> Value {
    if let Value::Object(m) = &mut section {
        for (k, v) in [
            ("ticks", c.ticks),
            ("overruns", c.overruns),
            ("skipped", c.skipped),
            ("compute_overruns", c.compute_overruns),
            ("budget_misses", c.budget_misses),
            ("late_ticks", c.late_ticks),
            ("worst_lateness_ns", c.worst_lateness_ns),
        ] {
            m.insert(k.into(), v.into());
        }
    }
    section
}

fn chassis_section(e: &Ended) -> Value {
    let ch = &e.chassis.done;
    with_counters(
        &ch.counters,
        json!({
            "rt_allocations": ch.rt_allocations,
            "lost_steps": ch.lost_steps,
            "incarnations": e.chassis.started,
            "supervision": ch.supervision,
            "model_fault": ch.model_fault,
            "wakeup_ns": json!(&Percentiles::of(&ch.wakeup)),
            "compute_ns": json!(&Percentiles::of(&ch.compute)),
        }),
    )
}

fn can_section(e: &Ended, j: &Judged) -> Value {
    let l = &e.link;
    json!({
        "iface": l.iface,
        "frames_in": l.frames_in,
        "frames_out": l.frames_out,
        "bridge": l.bridge,
        "bridge_since_warmup": j.bridge,
        "e2e_ns": json!(&l.e2e_percentiles),
        "tick_to_wire_ns": json!(&l.tick_to_wire_percentiles),
        "sync": l.sync,
        "epas_gaps": l.epas_gaps,
        "stale_outputs": l.stale_outputs,
        "idle_outputs": l.idle_outputs,
        "rx_errors": l.rx_errors,
        "allocations": l.allocations,
    })
}

/// The verdict and every invariant on stdout, then the report beside soak.json.
pub(super) fn print_verdict_and_report(
    plan: &Plan,
    e: &Ended,
    p: &Progress,
    j: &Judged,
) -> Result<()> {
    let o = plan.opts;
    println!(
        "soak: {} after {} of {}{}",
        verdict_word(j.pass, p.interrupted),
        fmt_t(e.elapsed),
        fmt_t(o.duration),
        if p.interrupted {
            format!(
                " (stopped by SIGINT/SIGTERM; judged what ran: {} of {} faults, {} of the \
                 invariants below failed)",
                p.judged.len(),
                o.schedule.events.len(),
                j.invariants
                    .iter()
                    .filter(|i| i.pass == Some(false))
                    .count()
            )
        } else {
            String::new()
        }
    );
    for i in &j.invariants {
        let word = match i.pass {
            Some(true) => "PASS",
            Some(false) => "FAIL",
            None => "n/a",
        };
        println!("  {word:<5} {}: {}", i.name, i.figure);
    }
    match report::generate(&o.out, &Budgets::from_config(plan.config)) {
        Ok(r) => println!(
            "soak: report {} (its verdict {})",
            o.out.join("report.html").display(),
            verdict_word(r.pass, p.interrupted)
        ),
        Err(e) => bail!("writing the report: {e:#}"),
    }
    Ok(())
}
