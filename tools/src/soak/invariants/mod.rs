//! The soak's verdict, as pure functions of what was measured: per-fault detection and
//! recovery ([`judge_event`]) and the whole-run invariants ([`evaluate`]), each PASS or FAIL
//! with its figure.
//!
//! - [`expected`]: what a schedule must make the link count and the plant show, per fault kind;
//! - [`events`]: the judgement of one fault;
//! - the whole-run families, in the verdict's order: `wire` (what was sent, injected and
//!   counted), `response` (detected, recovered), `resources` (memory, allocations) and
//!   `timing` (overruns, compute, wake-up latency).

pub mod events;
pub mod expected;
mod resources;
mod response;
mod timing;
mod wire;

pub use events::{judge_event, reference_pairs, EventData, EventResult, StreamGaps, Tolerance};
pub use expected::{bridge_since, expected, CarExpected, Expected, InjectedCounts, LinkEnv};

use super::monitor::{OutputCheck, WireCounts};
use io_can::profile::CarEpsStats;
use io_can::BridgeStats;
use serde::Serialize;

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

/// With a car profile: what the car EPS counted (the CAN link's report) and what its ECU sent.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct CarFacts {
    pub profile: String,
    /// Torque requests the ECU sent, as the wire showed them.
    pub requests_on_wire: u64,
    /// Requests the ECU sent inactive while the EPS reported a fault.
    pub requests_withheld: u64,
    /// The EPS's counters (requests received, errors, faults per cause).
    #[serde(flatten)]
    pub eps: CarEpsStats,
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
    /// With a car profile: the gaps of its ECU's requests beyond the EPS's dropout time.
    pub ecu_gaps: StreamGaps,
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
    /// With a car profile.
    pub car: Option<CarFacts>,
}

/// The whole-run invariants that add up every injected fault: not judgeable when a fault was
/// still in its window at an interrupt (part of it may have reached the wire).
pub const FAULT_TOTAL_INVARIANTS: [&str; 4] = [
    "faults injected as scheduled",
    "every injected fault counted exactly",
    "no frame lost that was not injected lost",
    CAR_EPS_INVARIANT,
];

/// Name of the car EPS's whole-run invariant.
pub const CAR_EPS_INVARIANT: &str = "the car EPS faulted only at the ECU stream's faults";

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

/// The whole-run invariants (the car EPS's with a car profile).
pub fn evaluate(f: &RunFacts, e: &Expected) -> Vec<Invariant> {
    let mut invs = vec![
        wire::no_bad_output(f),
        wire::injected_as_scheduled(f, e),
        wire::counted_exactly(f, e),
    ];
    invs.extend(f.car.as_ref().map(|c| wire::car_eps_counted(f, c, &e.car)));
    invs.extend([
        response::detected(f),
        response::recovered(f),
        wire::no_unexplained_loss(f, e),
        resources::memory(f),
        resources::allocations(f),
        timing::compute_overruns(f),
        timing::compute_budget(f),
        timing::wakeup(f),
    ]);
    invs
}

#[cfg(test)]
mod tests;
