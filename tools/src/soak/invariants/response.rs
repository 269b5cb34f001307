//! The plant's response to the faults: each one shown in PLANT_STATUS, and recovered from
//! (faults cleared, SWA back within tolerance) unless a platform stall made it unjudgeable.

use super::{inv, EventResult, Invariant, RunFacts};

/// Every fault with a detection to show was shown in PLANT_STATUS.
pub(super) fn detected(f: &RunFacts) -> Invariant {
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
    inv(
        "every injected fault detected",
        missed.is_empty(),
        format!(
            "{}/{} shown in PLANT_STATUS{}{}{}",
            det.len() - missed.len(),
            det.len(),
            if f.car.is_some() {
                " (the ECU stream's faults: as a steering fault in the car EPS's frames)"
            } else {
                ""
            },
            worst
                .map(|(m, s)| format!(", slowest {s} after {m:.1} ms"))
                .unwrap_or_default(),
            if missed.is_empty() {
                String::new()
            } else {
                format!("; missed {}", missed.join(", "))
            }
        ),
    )
}

/// Every judgeable fault recovered; more than half must be judgeable.
pub(super) fn recovered(f: &RunFacts) -> Invariant {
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
                         {}{}",
                        r.residual_can_faults,
                        r.residual_plant_faults,
                        r.residual_modes
                            .iter()
                            .map(|m| m.to_string())
                            .collect::<Vec<_>>()
                            .join(", "),
                        if r.eps_engaged == Some(false) {
                            ", the car EPS not engaged in every frame"
                        } else {
                            ""
                        }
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
    inv(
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
    )
}
