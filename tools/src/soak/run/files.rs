//! What a soak writes beside `soak.json`: per fault, the SWA around it against its reference
//! (`faults/NN-kind.csv` and `.svg`); and the percentiles as JSON.

use crate::soak::invariants;
use crate::soak::schedule::{FaultEvent, Timing};
use anyhow::Result;
use std::path::Path;
use std::time::Duration;

/// `DIR/faults/NN-kind.csv` and `.svg`: the SWA around a fault beside its reference (the same
/// phase of the clean period before it).
pub(super) fn write_event_files(
    dir: &Path,
    index: usize,
    ev: &FaultEvent,
    t: &Timing,
    t0: u64,
    swa: &[(u64, f64)],
) -> Result<()> {
    let d = dir.join("faults");
    std::fs::create_dir_all(&d)?;
    let w = ev.windows(t);
    let abs = |x: Duration| t0 + x.as_nanos() as u64;
    let pairs = invariants::reference_pairs(
        swa,
        (abs(w.ref_end), abs(w.check_end)),
        (abs(w.ref_start), abs(w.ref_end)),
        t.period.as_nanos() as u64,
    );
    let name = format!("{:02}-{}", index + 1, ev.kind.name());
    let ts = |x: u64| (x - t0) as f64 * 1e-9;
    let mut csv = String::from("t_s,swa_deg,reference_deg\n");
    for (x, v, r) in &pairs {
        csv.push_str(&format!(
            "{:.4},{:.3},{:.3}\n",
            ts(*x),
            v.to_degrees(),
            r.to_degrees()
        ));
    }
    std::fs::write(d.join(format!("{name}.csv")), csv)?;
    let mut chart = crate::plot::Chart::new(
        &format!(
            "{} at {:.2} s: SWA vs the period before (fault {:.2}-{:.2} s, checked {:.2}-{:.2} s)",
            ev.kind,
            ev.at.as_secs_f64(),
            w.start.as_secs_f64(),
            w.end.as_secs_f64(),
            w.check_start.as_secs_f64(),
            w.check_end.as_secs_f64()
        ),
        "time since the soak's start (s)",
        "SWA (deg)",
    );
    chart = chart
        .with(crate::plot::Series::new(
            "SWA",
            pairs.iter().map(|p| (ts(p.0), p.1.to_degrees())).collect(),
        ))
        .with(crate::plot::Series::new(
            "reference",
            pairs.iter().map(|p| (ts(p.0), p.2.to_degrees())).collect(),
        ))
        .with(crate::plot::Series::new(
            "difference",
            pairs
                .iter()
                .map(|p| (ts(p.0), (p.1 - p.2).to_degrees()))
                .collect(),
        ));
    std::fs::write(d.join(format!("{name}.svg")), chart.to_svg())?;
    Ok(())
}
