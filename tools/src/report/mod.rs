//! `steerplant report DIR`: turns a run's HdrHistogram interval logs (`<loop>.<metric>.hlog`)
//! and whatever JSON/summary the run wrote into a self-contained report:
//!
//! - `DIR/report.html`: tables and inline SVG charts (one file, no external references);
//! - `DIR/report.md`: the same content, charts as `DIR/plots/*.svg`;
//! - `DIR/report.json`: the figures in ns (for tests and scripts);
//! - `DIR/<loop>.<metric>.hgrm`: HdrHistogram percentile distributions (`Value Percentile
//!   TotalCount 1/(1-Percentile)`, the format of HistogramLogProcessor's `.hgrm`, values in µs).
//!
//! Charts: the percentile distribution of every metric on HdrHistogram's log-scale 1/(1-p) axis
//! (ticks 0 %, 90 %, 99 %, 99.9 %, ...), the cyclictest baseline beside the wake-up latency,
//! and per-interval p50/p99/max over time of every loop and metric. File discovery is generic:
//! any `<loop>.<metric>.hlog` (e.g. `can.e2e.hlog`) gets its section.

pub mod hlog;

use crate::plot::{Chart, Series};
use anyhow::{Context, Result};
use hdrhistogram::Histogram;
use hlog::HlogSeries;
use rt_core::runtime::RuntimeParams;
use serde::Serialize;
use serde_json::Value;
use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

/// What the report judges against.
#[derive(Debug, Clone)]
pub struct Budgets {
    /// (loop, compute p99.9 budget ns).
    pub compute_p999_ns: Vec<(String, u64)>,
    /// Allowed ratio of the loop's wake-up p50/p99 to cyclictest's.
    pub wakeup_vs_baseline_factor: f64,
    /// Ticks per loop allowed past their period (`runtime.allowed_compute_overruns`).
    pub allowed_compute_overruns: u64,
    /// Loops measured against the cyclictest baseline (same interval, priority, core).
    pub baseline_loops: Vec<String>,
}

impl Budgets {
    /// The budgets of a `[runtime]` configuration.
    pub fn from_runtime(r: &RuntimeParams) -> Self {
        Self {
            compute_p999_ns: vec![
                ("epas".into(), r.epas_compute_budget_us * 1000),
                ("chassis".into(), r.chassis_compute_budget_us * 1000),
            ],
            wakeup_vs_baseline_factor: r.wakeup_vs_baseline_factor,
            allowed_compute_overruns: r.allowed_compute_overruns,
            baseline_loops: vec!["epas".into()],
        }
    }
}

/// Percentiles of one histogram, ns.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct Quantiles {
    pub count: u64,
    pub min: u64,
    pub p50: u64,
    pub p90: u64,
    pub p99: u64,
    pub p999: u64,
    pub p9999: u64,
    pub max: u64,
    pub mean: f64,
}

impl Quantiles {
    /// Read off `h` (highest equivalent values, as HdrHistogram reports them).
    pub fn of(h: &Histogram<u64>) -> Self {
        if h.is_empty() {
            return Self::default();
        }
        Self {
            count: h.len(),
            min: h.min(),
            p50: h.value_at_quantile(0.5),
            p90: h.value_at_quantile(0.9),
            p99: h.value_at_quantile(0.99),
            p999: h.value_at_quantile(0.999),
            p9999: h.value_at_quantile(0.9999),
            max: h.max(),
            mean: h.mean(),
        }
    }
}

/// One check of the verdict; `pass: None` = not applicable / information only.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Check {
    pub name: String,
    pub pass: Option<bool>,
    pub figure: String,
}

/// cyclictest's figures as a run recorded them (ns).
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct Baseline {
    pub count: u64,
    pub p50_ns: u64,
    pub p90_ns: u64,
    pub p99_ns: u64,
    pub p999_ns: u64,
    pub max_ns: u64,
}

/// Loop counters a run recorded (JSON or summary.txt).
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct Counters(pub BTreeMap<String, u64>);

/// Everything besides the histograms the run left in its directory.
#[derive(Debug, Clone, Default)]
pub struct RunInfo {
    /// JSON files read.
    pub sources: Vec<String>,
    /// `platform` object.
    pub platform: Option<Value>,
    /// cyclictest figures, when measured.
    pub baseline: Option<Baseline>,
    /// Why there is no baseline, when the run said so.
    pub baseline_note: Option<String>,
    /// Per-loop counters (ticks, overruns, compute_overruns, ...).
    pub counters: BTreeMap<String, Counters>,
    /// A soak's invariants ({name, pass, figure}).
    pub invariants: Vec<Check>,
    /// A soak's per-fault results, as table rows.
    pub faults: Vec<Vec<String>>,
    /// The run was stopped by a signal before its end (a soak's `soak.interrupted`): its
    /// verdict is INTERRUPTED, never PASS.
    pub interrupted: bool,
}

const FAULT_HEADER: [&str; 8] = [
    "fault",
    "detected",
    "after (ms)",
    "cleared",
    "SWA rms vs reference (deg)",
    "tolerance (deg)",
    "check window (s)",
    "counted exactly",
];

fn fault_row(f: &Value) -> Vec<String> {
    let b = |v: &Value| match v.as_bool() {
        Some(true) => "yes".to_string(),
        Some(false) => "NO".to_string(),
        None => "n/a".to_string(),
    };
    let num = |v: &Value, d: usize| v.as_f64().map_or("-".into(), |x| format!("{x:.d$}"));
    let w = &f["window_s"];
    vec![
        f["spec"].as_str().unwrap_or("?").to_string(),
        b(&f["detected"]),
        num(&f["detect_ms"], 1),
        b(&f["cleared"]),
        format!(
            "{}{}",
            num(&f["rms_deg"], 3),
            if f["recovered"] == false {
                " NOT recovered"
            } else {
                ""
            }
        ),
        num(&f["tol_deg"], 2),
        format!("{}-{}", num(&w[0], 2), num(&w[1], 2)),
        b(&f["counts_ok"]),
    ]
}

/// What [`generate`] produced.
#[derive(Debug, Clone)]
pub struct ReportSummary {
    pub series: Vec<(String, String, Quantiles)>,
    pub checks: Vec<Check>,
    pub pass: bool,
    pub files: Vec<PathBuf>,
}

const UNIT_RATIO: f64 = 1000.0; // ns recorded, µs shown

fn us(ns: u64) -> String {
    let v = ns as f64 / UNIT_RATIO;
    if v < 10.0 {
        format!("{v:.2}")
    } else if v < 1000.0 {
        format!("{v:.1}")
    } else {
        format!("{v:.0}")
    }
}

fn u64_at(v: &Value, k: &str) -> Option<u64> {
    v.get(k).and_then(|x| {
        x.as_u64()
            .or_else(|| x.as_f64().filter(|f| *f >= 0.0).map(|f| f as u64))
    })
}

fn baseline_of(v: &Value) -> Option<Baseline> {
    let p50 = u64_at(v, "p50_ns")?;
    Some(Baseline {
        count: u64_at(v, "count").unwrap_or(0),
        p50_ns: p50,
        p90_ns: u64_at(v, "p90_ns").unwrap_or(p50),
        p99_ns: u64_at(v, "p99_ns")?,
        p999_ns: u64_at(v, "p999_ns").unwrap_or(0),
        max_ns: u64_at(v, "max_ns").unwrap_or(0),
    })
}

/// Collects platform facts, baseline, counters and invariants from `dir/*.json` (except
/// report.json) and `dir/summary.txt`.
pub fn read_run_info(dir: &Path) -> Result<RunInfo> {
    let mut info = RunInfo::default();
    let mut jsons: Vec<PathBuf> = std::fs::read_dir(dir)?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| {
            p.extension().is_some_and(|e| e == "json")
                && p.file_name().is_some_and(|n| n != "report.json")
        })
        .collect();
    jsons.sort();
    for p in jsons {
        let text = std::fs::read_to_string(&p)?;
        let Ok(v) = serde_json::from_str::<Value>(&text) else {
            continue;
        };
        info.sources
            .push(p.file_name().unwrap().to_string_lossy().into_owned());
        if let Some(pf) = v.get("platform") {
            info.platform.get_or_insert_with(|| pf.clone());
        }
        for cand in [
            v.get("baseline"),
            v.get("cyclictest"),
            v.pointer("/platform/baseline"),
            v.pointer("/platform/cyclictest"),
        ]
        .into_iter()
        .flatten()
        {
            if let Some(b) = baseline_of(cand) {
                info.baseline.get_or_insert(b);
            } else if let Some(s) = cand
                .get("error")
                .or_else(|| cand.get("note"))
                .and_then(|s| s.as_str())
                .or_else(|| cand.as_str())
            {
                info.baseline_note.get_or_insert_with(|| s.to_string());
            }
        }
        if let Some(obj) = v.as_object() {
            for (k, lv) in obj {
                let Some(lo) = lv.as_object() else { continue };
                if !lo.contains_key("ticks") || lo.get("present") == Some(&Value::Bool(false)) {
                    continue;
                }
                let c = info.counters.entry(k.clone()).or_default();
                for (ck, cv) in lo {
                    if let Some(n) = cv.as_u64() {
                        c.0.entry(ck.clone()).or_insert(n);
                    }
                }
            }
        }
        if v.pointer("/soak/interrupted") == Some(&Value::Bool(true)) {
            info.interrupted = true;
        }
        if let Some(fs) = v.get("faults").and_then(|i| i.as_array()) {
            info.faults.extend(fs.iter().map(fault_row));
        }
        if let Some(inv) = v.get("invariants").and_then(|i| i.as_array()) {
            for i in inv {
                info.invariants.push(Check {
                    name: i
                        .get("name")
                        .and_then(|s| s.as_str())
                        .unwrap_or("?")
                        .to_string(),
                    pass: i.get("pass").and_then(|b| b.as_bool()),
                    figure: i
                        .get("figure")
                        .and_then(|s| s.as_str())
                        .unwrap_or("")
                        .to_string(),
                });
            }
        }
    }
    if let Ok(text) = std::fs::read_to_string(dir.join("summary.txt")) {
        for (name, c) in parse_summary_counters(&text) {
            let e = info.counters.entry(name).or_default();
            for (k, v) in c.0 {
                e.0.entry(k).or_insert(v);
            }
        }
    }
    Ok(info)
}

/// The counter lines of the runtime's summary.txt: `<loop> ticks N overruns N ...`.
pub fn parse_summary_counters(text: &str) -> Vec<(String, Counters)> {
    let mut out = Vec::new();
    for line in text.lines() {
        let t: Vec<&str> = line.split_whitespace().collect();
        if t.len() < 3 || t[1] != "ticks" || t.len().is_multiple_of(2) {
            continue;
        }
        let mut c = Counters::default();
        for kv in t[1..].chunks(2) {
            if let Ok(n) = kv[1].parse::<u64>() {
                c.0.insert(kv[0].to_string(), n);
            }
        }
        out.push((t[0].to_string(), c));
    }
    out
}

/// The checks of the budget verdict.
pub fn verdict(series: &[HlogSeries], info: &RunInfo, b: &Budgets) -> Vec<Check> {
    let mut checks = Vec::new();
    let find = |l: &str, m: &str| {
        series
            .iter()
            .find(|s| s.loop_name == l && s.metric == m)
            .map(|s| Quantiles::of(&s.total))
    };
    for (l, budget) in &b.compute_p999_ns {
        if let Some(q) = find(l, "compute") {
            checks.push(Check {
                name: format!("{l} compute p99.9 <= {} us", us(*budget)),
                pass: Some(q.p999 <= *budget),
                figure: format!("p99.9 {} us, max {} us", us(q.p999), us(q.max)),
            });
        }
    }
    for (l, c) in &info.counters {
        if let Some(&n) = c.0.get("compute_overruns") {
            let allowed = b.allowed_compute_overruns;
            checks.push(Check {
                name: if allowed == 0 {
                    format!("{l} overruns caused by compute = 0")
                } else {
                    format!("{l} overruns caused by compute <= {allowed}")
                },
                pass: Some(n <= allowed),
                figure: format!("{n} of {} ticks", c.0.get("ticks").copied().unwrap_or(0)),
            });
        }
        if let Some(&n) = c.0.get("overruns") {
            checks.push(Check {
                name: format!("{l} overruns (scheduler, information)"),
                pass: None,
                figure: format!(
                    "{n} overruns, {} periods skipped, of {} ticks",
                    c.0.get("skipped").copied().unwrap_or(0),
                    c.0.get("ticks").copied().unwrap_or(0)
                ),
            });
        }
    }
    for l in &b.baseline_loops {
        let Some(q) = find(l, "wakeup") else { continue };
        match &info.baseline {
            Some(base) => {
                let f = b.wakeup_vs_baseline_factor;
                for (name, v, bv) in [("p50", q.p50, base.p50_ns), ("p99", q.p99, base.p99_ns)] {
                    let ratio = v as f64 / (bv.max(1) as f64);
                    checks.push(Check {
                        name: format!("{l} wake-up {name} <= {f}x cyclictest's"),
                        pass: Some(v as f64 <= f * bv as f64),
                        figure: format!("{} us vs {} us ({ratio:.2}x)", us(v), us(bv)),
                    });
                }
            }
            None => checks.push(Check {
                name: format!("{l} wake-up vs cyclictest baseline"),
                pass: None,
                figure: format!(
                    "no baseline in the run ({}); p50 {} us, p99 {} us",
                    info.baseline_note.as_deref().unwrap_or("not measured"),
                    us(q.p50),
                    us(q.p99)
                ),
            }),
        }
    }
    checks
}

/// HdrHistogram percentile-distribution text (HistogramLogProcessor's `.hgrm` format), µs.
pub fn percentile_distribution(h: &Histogram<u64>) -> String {
    let mut buf = Vec::new();
    rt_core::runtime::stats::write_percentile_distribution(h, UNIT_RATIO, &mut buf)
        .expect("writing to a Vec cannot fail");
    String::from_utf8(buf).expect("ASCII")
}

/// (1/(1-p), value µs) points of the percentile distribution; the 100 % point is placed at
/// x = count (one sample in `count`).
pub fn percentile_points(h: &Histogram<u64>) -> Vec<(f64, f64)> {
    let mut pts: Vec<(f64, f64)> = Vec::new();
    if h.is_empty() {
        return pts;
    }
    for v in h.iter_quantiles(5) {
        let q = v.quantile_iterated_to();
        if q < 1.0 {
            pts.push((1.0 / (1.0 - q), v.value_iterated_to() as f64 / UNIT_RATIO));
        }
    }
    let last_x = pts.last().map_or(1.0, |p| p.0);
    pts.push((last_x.max(h.len() as f64), h.max() as f64 / UNIT_RATIO));
    pts
}

/// x ticks of a 1/(1-p) axis: 0 %, 90 %, 99 %, 99.9 %, ... up to `max_x`.
pub fn percentile_ticks(max_x: f64) -> Vec<(f64, String)> {
    let mut t = vec![(1.0, "0%".to_string())];
    let mut k = 1;
    while 10f64.powi(k - 1) < max_x.max(10.0) && k <= 9 {
        let x = 10f64.powi(k);
        let nines = 100.0 - 100.0 / x;
        let label = format!("{:.*}%", (k - 2).max(0) as usize, nines);
        t.push((x, label));
        k += 1;
    }
    t
}

fn metric_title(m: &str) -> String {
    match m {
        "wakeup" => "Wake-up latency (actual - scheduled)".into(),
        "compute" => "Compute time per tick".into(),
        "period" => "Period (time between wake-ups)".into(),
        "e2e" => "End-to-end CAN latency (frame in to frame out)".into(),
        other => format!("Metric `{other}`"),
    }
}

enum Block {
    Heading(u8, String),
    Para(String),
    Table(Vec<String>, Vec<Vec<String>>),
    Chart(String, String),
    /// A chart already written under `faults/`.
    FaultChart(String, String),
    Pre(String),
}

fn pass_str(p: Option<bool>) -> String {
    match p {
        Some(true) => "PASS".into(),
        Some(false) => "FAIL".into(),
        None => "info".into(),
    }
}

fn md_cell(s: &str) -> String {
    s.replace('|', "\\|")
}

fn html_escape(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
}

fn render_md(blocks: &[Block]) -> String {
    let mut s = String::new();
    for b in blocks {
        match b {
            Block::Heading(l, t) => {
                let _ = writeln!(s, "{} {t}\n", "#".repeat(*l as usize));
            }
            Block::Para(t) => {
                let _ = writeln!(s, "{t}\n");
            }
            Block::Table(h, rows) => {
                let _ = writeln!(s, "| {} |", h.join(" | "));
                let _ = writeln!(s, "|{}", "---|".repeat(h.len()));
                for r in rows {
                    let cells: Vec<String> = r.iter().map(|c| md_cell(c)).collect();
                    let _ = writeln!(s, "| {} |", cells.join(" | "));
                }
                s.push('\n');
            }
            Block::Chart(file, _) => {
                let _ = writeln!(s, "![{file}](plots/{file}.svg)\n");
            }
            Block::FaultChart(file, _) => {
                let _ = writeln!(s, "![{file}](faults/{file}.svg)\n");
            }
            Block::Pre(t) => {
                let _ = writeln!(s, "```\n{t}\n```\n");
            }
        }
    }
    s
}

fn render_html(title: &str, blocks: &[Block]) -> String {
    let mut s = format!(
        "<!DOCTYPE html>\n<html><head><meta charset=\"utf-8\"><title>{}</title><style>\
         body{{font-family:sans-serif;max-width:1000px;margin:2em auto}}\
         table{{border-collapse:collapse;margin:1em 0}}td,th{{border:1px solid #bbb;\
         padding:3px 8px;text-align:right}}td:first-child,th:first-child{{text-align:left}}\
         .PASS{{color:#070;font-weight:bold}}.FAIL{{color:#b00;font-weight:bold}}\
         </style></head><body>\n",
        html_escape(title)
    );
    for b in blocks {
        match b {
            Block::Heading(l, t) => {
                let _ = writeln!(s, "<h{l}>{}</h{l}>", html_escape(t));
            }
            Block::Para(t) => {
                let _ = writeln!(s, "<p>{}</p>", html_escape(t).replace('`', ""));
            }
            Block::Table(h, rows) => {
                s.push_str("<table><tr>");
                for c in h {
                    let _ = write!(s, "<th>{}</th>", html_escape(c));
                }
                s.push_str("</tr>\n");
                for r in rows {
                    s.push_str("<tr>");
                    for c in r {
                        let class = if c == "PASS" || c == "FAIL" {
                            format!(" class=\"{c}\"")
                        } else {
                            String::new()
                        };
                        let _ = write!(s, "<td{class}>{}</td>", html_escape(c));
                    }
                    s.push_str("</tr>\n");
                }
                s.push_str("</table>\n");
            }
            Block::Chart(_, svg) | Block::FaultChart(_, svg) => {
                let _ = writeln!(s, "<div>{svg}</div>");
            }
            Block::Pre(t) => {
                let _ = writeln!(s, "<pre>{}</pre>", html_escape(t));
            }
        }
    }
    s.push_str("</body></html>\n");
    s
}

fn checks_table(checks: &[Check]) -> Block {
    Block::Table(
        vec!["check".into(), "result".into(), "figure".into()],
        checks
            .iter()
            .map(|c| vec![c.name.clone(), pass_str(c.pass), c.figure.clone()])
            .collect(),
    )
}

/// Reads every `<loop>.<metric>.hlog` in `dir` and writes the report files.
pub fn generate(dir: &Path, budgets: &Budgets) -> Result<ReportSummary> {
    let found = hlog::discover(dir)?;
    if found.is_empty() {
        anyhow::bail!("no <loop>.<metric>.hlog files in {}", dir.display());
    }
    let mut series = Vec::new();
    for (l, m, p) in &found {
        series.push(hlog::read(l, m, p)?);
    }
    let info = read_run_info(dir)?;
    let checks = verdict(&series, &info, budgets);
    let all_pass = checks
        .iter()
        .chain(info.invariants.iter())
        .all(|c| c.pass != Some(false));
    let verdict_word = match (info.interrupted, all_pass) {
        (true, _) => "INTERRUPTED",
        (false, true) => "PASS",
        (false, false) => "FAIL",
    };

    let plots = dir.join("plots");
    std::fs::create_dir_all(&plots)?;
    let mut files = Vec::new();

    // Percentile distribution text files.
    for s in &series {
        let p = dir.join(format!("{}.{}.hgrm", s.loop_name, s.metric));
        std::fs::write(&p, percentile_distribution(&s.total))
            .with_context(|| format!("writing {}", p.display()))?;
        files.push(p);
    }

    let title = format!("steerplant latency report: {}", dir.display());
    let mut blocks = vec![Block::Heading(1, title.clone())];
    blocks.push(Block::Para(format!(
        "From {} interval logs ({}){}.",
        series.len(),
        series
            .iter()
            .map(|s| s
                .path
                .file_name()
                .unwrap_or_default()
                .to_string_lossy()
                .into_owned())
            .collect::<Vec<_>>()
            .join(", "),
        if info.sources.is_empty() {
            String::new()
        } else {
            format!(" and {}", info.sources.join(", "))
        }
    )));
    blocks.push(Block::Heading(2, format!("Verdict: {verdict_word}")));
    if info.interrupted {
        blocks.push(Block::Para(format!(
            "The run was stopped by SIGINT/SIGTERM before its end: what ran is judged below \
             ({}), what did not run is not.",
            if all_pass {
                "all of it passed"
            } else {
                "some of it FAILED"
            }
        )));
    }
    blocks.push(checks_table(&checks));
    if !info.invariants.is_empty() {
        blocks.push(Block::Heading(2, "Soak invariants".into()));
        blocks.push(checks_table(&info.invariants));
    }
    let mut fault_plots: Vec<(String, String)> = Vec::new();
    if let Ok(rd) = std::fs::read_dir(dir.join("faults")) {
        for e in rd.flatten() {
            let p = e.path();
            if p.extension().is_some_and(|x| x == "svg") {
                if let (Some(n), Ok(svg)) = (p.file_stem(), std::fs::read_to_string(&p)) {
                    fault_plots.push((n.to_string_lossy().into_owned(), svg));
                }
            }
        }
    }
    fault_plots.sort();
    if !info.faults.is_empty() {
        blocks.push(Block::Heading(2, "Faults".into()));
        blocks.push(Block::Para(
            "Each fault is judged against the clean period of the periodic driver input right \
             before it: detection in PLANT_STATUS, fault bits cleared and SWA within tolerance \
             after the settle time, PLANT_DIAG counters increased exactly as injected."
                .into(),
        ));
        blocks.push(Block::Table(
            FAULT_HEADER.map(String::from).to_vec(),
            info.faults.clone(),
        ));
        for (n, svg) in &fault_plots {
            blocks.push(Block::FaultChart(n.clone(), svg.clone()));
        }
    }

    tuning_blocks(dir, &mut blocks)?;

    // Platform.
    blocks.push(Block::Heading(2, "Platform".into()));
    match &info.platform {
        Some(Value::Object(o)) => {
            let rows = o
                .iter()
                .map(|(k, v)| {
                    let v = match v {
                        Value::String(s) => s.clone(),
                        other => other.to_string(),
                    };
                    vec![k.clone(), v]
                })
                .collect();
            blocks.push(Block::Table(vec!["fact".into(), "value".into()], rows));
            let rt = o.get("preempt_rt").and_then(|v| v.as_bool());
            blocks.push(Block::Para(match rt {
                Some(true) => "PREEMPT_RT kernel.".into(),
                Some(false) => "Not a PREEMPT_RT kernel: latency figures mean something only \
                                beside the platform's own floor (cyclictest) below."
                    .into(),
                None => "PREEMPT_RT: unknown.".into(),
            }));
        }
        _ => blocks.push(Block::Para(
            "The run recorded no platform facts (no JSON with a `platform` object).".into(),
        )),
    }
    if let Some(t) = series.iter().find_map(|s| s.start_time_s) {
        blocks.push(Block::Para(format!(
            "Run started at {t:.3} s since the Unix epoch (the logs' StartTime)."
        )));
    }
    let comments: Vec<&String> = series
        .first()
        .map(|s| s.comments.iter().collect())
        .unwrap_or_default();
    if !comments.is_empty() {
        blocks.push(Block::Pre(
            comments
                .iter()
                .map(|c| c.as_str())
                .collect::<Vec<_>>()
                .join("\n"),
        ));
    }
    match &info.baseline {
        Some(b) => {
            blocks.push(Block::Para(
                "cyclictest baseline (the loop's core and interval, one priority below it, half a \
                 period off its grid, through the run), us:"
                    .into(),
            ));
            blocks.push(Block::Table(
                ["count", "p50", "p90", "p99", "p99.9", "max"]
                    .map(String::from)
                    .to_vec(),
                vec![vec![
                    b.count.to_string(),
                    us(b.p50_ns),
                    us(b.p90_ns),
                    us(b.p99_ns),
                    us(b.p999_ns),
                    us(b.max_ns),
                ]],
            ));
        }
        None => blocks.push(Block::Para(format!(
            "No cyclictest baseline: {}.",
            info.baseline_note
                .as_deref()
                .unwrap_or("the run did not measure one")
        ))),
    }

    // Percentile table.
    blocks.push(Block::Heading(2, "Percentiles (us)".into()));
    let mut rows = Vec::new();
    let mut summary_series = Vec::new();
    for s in &series {
        let q = Quantiles::of(&s.total);
        rows.push(vec![
            s.loop_name.clone(),
            s.metric.clone(),
            q.count.to_string(),
            us(q.p50),
            us(q.p90),
            us(q.p99),
            us(q.p999),
            us(q.p9999),
            us(q.max),
            format!("{:.2}", q.mean / UNIT_RATIO),
            s.intervals.len().to_string(),
        ]);
        summary_series.push((s.loop_name.clone(), s.metric.clone(), q));
    }
    blocks.push(Block::Table(
        [
            "loop",
            "metric",
            "count",
            "p50",
            "p90",
            "p99",
            "p99.9",
            "p99.99",
            "max",
            "mean",
            "intervals",
        ]
        .map(String::from)
        .to_vec(),
        rows,
    ));
    for (c, v) in &info.counters {
        let line =
            v.0.iter()
                .map(|(k, n)| format!("{k} {n}"))
                .collect::<Vec<_>>()
                .join(", ");
        blocks.push(Block::Para(format!("{c}: {line}.")));
    }

    // One section per metric, in a fixed order for the known ones.
    let mut metrics: Vec<String> = Vec::new();
    for m in ["wakeup", "compute", "period", "e2e"] {
        if series.iter().any(|s| s.metric == m) {
            metrics.push(m.into());
        }
    }
    for s in &series {
        if !metrics.contains(&s.metric) {
            metrics.push(s.metric.clone());
        }
    }
    let mut charts: Vec<(String, String)> = Vec::new();
    for m in &metrics {
        blocks.push(Block::Heading(2, metric_title(m)));
        let mut chart = Chart::new(
            &format!("{}: percentile distribution", metric_title(m)),
            "percentile, on a log scale of 1/(1-p) (%)",
            &format!("{} (us)", metric_title(m)),
        )
        .log_x()
        .log_y();
        let mut max_x: f64 = 10.0;
        for s in series.iter().filter(|s| &s.metric == m) {
            let pts = percentile_points(&s.total);
            max_x = pts.iter().map(|p| p.0).fold(max_x, f64::max);
            chart = chart.with(Series::new(&s.loop_name, pts));
        }
        if m == "wakeup" {
            if let Some(b) = &info.baseline {
                let pts = vec![
                    (2.0, b.p50_ns as f64 / UNIT_RATIO),
                    (10.0, b.p90_ns as f64 / UNIT_RATIO),
                    (100.0, b.p99_ns as f64 / UNIT_RATIO),
                    (1000.0, b.p999_ns as f64 / UNIT_RATIO),
                    ((b.count as f64).max(1000.0), b.max_ns as f64 / UNIT_RATIO),
                ];
                chart = chart.with(Series::new("cyclictest", pts));
            }
        }
        chart.x_ticks = Some(percentile_ticks(max_x));
        let name = format!("percentiles-{m}");
        let svg = chart.to_svg();
        blocks.push(Block::Chart(name.clone(), svg.clone()));
        charts.push((name, svg));
        for s in series.iter().filter(|s| &s.metric == m) {
            let mut p50 = Vec::new();
            let mut p99 = Vec::new();
            let mut max = Vec::new();
            for iv in &s.intervals {
                if iv.hist.is_empty() {
                    continue;
                }
                let t = iv.start_s + iv.duration_s / 2.0;
                p50.push((t, iv.hist.value_at_quantile(0.5) as f64 / UNIT_RATIO));
                p99.push((t, iv.hist.value_at_quantile(0.99) as f64 / UNIT_RATIO));
                max.push((t, iv.hist.max() as f64 / UNIT_RATIO));
            }
            let chart = Chart::new(
                &format!("{} {}: per interval", s.loop_name, metric_title(m)),
                "time since start (s)",
                &format!("{} (us)", metric_title(m)),
            )
            .log_y()
            .with(Series::new("p50", p50))
            .with(Series::new("p99", p99))
            .with(Series::new("max", max));
            let name = format!("{}-{}-over-time", s.loop_name, m);
            let svg = chart.to_svg();
            blocks.push(Block::Chart(name.clone(), svg.clone()));
            charts.push((name, svg));
        }
    }
    blocks.push(Block::Heading(2, "Files".into()));
    blocks.push(Block::Para(format!(
        "Percentile distributions (HistogramLogProcessor format, us): {}.",
        series
            .iter()
            .map(|s| format!("{}.{}.hgrm", s.loop_name, s.metric))
            .collect::<Vec<_>>()
            .join(", ")
    )));

    for (name, svg) in &charts {
        let p = plots.join(format!("{name}.svg"));
        std::fs::write(&p, svg)?;
        files.push(p);
    }
    let md = dir.join("report.md");
    std::fs::write(&md, render_md(&blocks))?;
    let html = dir.join("report.html");
    std::fs::write(&html, render_html(&title, &blocks))?;
    let json = serde_json::json!({
        "verdict": verdict_word,
        "series": summary_series.iter().map(|(l, m, q)| serde_json::json!({
            "loop": l, "metric": m, "quantiles_ns": q,
        })).collect::<Vec<_>>(),
        "checks": checks,
        "invariants": info.invariants,
        "platform": info.platform,
        "baseline": info.baseline,
    });
    let jp = dir.join("report.json");
    std::fs::write(&jp, serde_json::to_string_pretty(&json)?)?;
    files.extend([md, html, jp]);
    Ok(ReportSummary {
        series: summary_series,
        checks,
        pass: all_pass,
        files,
    })
}

/// "Live parameter changes": the run's `tuning_changes.csv` (written by `steerplant run`), one
/// row per change; nothing when the file is absent (older runs, chassis-only roles).
fn tuning_blocks(dir: &Path, blocks: &mut Vec<Block>) -> Result<()> {
    use rt_core::runtime::tuning;
    let path = dir.join(tuning::CHANGES_CSV);
    let Ok(text) = std::fs::read_to_string(&path) else {
        return Ok(());
    };
    let changes = tuning::parse_changes_csv(&text).map_err(anyhow::Error::msg)?;
    blocks.push(Block::Heading(2, "Live parameter changes".into()));
    if changes.is_empty() {
        blocks.push(Block::Para(
            "None: the run kept its configured parameters (`steerplant set` changes them live)."
                .into(),
        ));
        return Ok(());
    }
    blocks.push(Block::Para(format!(
        "{} change(s) from `steerplant set` or the gateway, each ramped linearly from the old \
         to the new value over its ramp, starting at the step given (the first model step \
         computed with it); from {}: replayable offline bit for bit (`TuningSchedule`).",
        changes.len(),
        tuning::CHANGES_CSV
    )));
    let rows = changes
        .iter()
        .map(|c| {
            vec![
                format!("{:.3}", c.time_ns as f64 * 1e-9),
                c.step.to_string(),
                c.request_seq.to_string(),
                c.key().to_string(),
                format!("{:?}", c.old),
                format!("{:?}", c.new),
                c.ramp_steps.to_string(),
            ]
        })
        .collect();
    blocks.push(Block::Table(
        [
            "time_s",
            "step",
            "request",
            "key",
            "old",
            "new",
            "ramp_steps",
        ]
        .map(String::from)
        .to_vec(),
        rows,
    ));
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn report_percentile_ticks_are_nines() {
        let t = percentile_ticks(20_000.0);
        let labels: Vec<&str> = t.iter().map(|x| x.1.as_str()).collect();
        assert_eq!(labels, ["0%", "90%", "99%", "99.9%", "99.99%", "99.999%"]);
        assert_eq!(t[3].0, 1000.0);
    }

    #[test]
    fn report_summary_counters_parse() {
        let text = "loop metric count\nepas ticks 10 overruns 2 skipped 3 compute_overruns 0 \
                    budget_misses 1 delayed_handoffs 0\n";
        let c = parse_summary_counters(text);
        assert_eq!(c.len(), 1);
        assert_eq!(c[0].0, "epas");
        assert_eq!(c[0].1 .0["overruns"], 2);
        assert_eq!(c[0].1 .0["compute_overruns"], 0);
    }

    #[test]
    fn report_percentile_points_end_at_max() {
        let mut h = rt_core::runtime::stats::new_histogram();
        for v in 1..=10_000u64 {
            h.record(v).unwrap();
        }
        let p = percentile_points(&h);
        assert_eq!(p.last().unwrap().1, h.max() as f64 / 1000.0);
        assert!(p.windows(2).all(|w| w[1].0 >= w[0].0 && w[1].1 >= w[0].1));
    }

    fn series_with(metric: &str, loop_name: &str, vals: &[u64]) -> HlogSeries {
        let mut h = rt_core::runtime::stats::new_histogram();
        for v in vals {
            h.record(*v).unwrap();
        }
        HlogSeries {
            loop_name: loop_name.into(),
            metric: metric.into(),
            path: PathBuf::new(),
            comments: vec![],
            start_time_s: None,
            intervals: vec![],
            total: h,
        }
    }

    #[test]
    fn report_verdict_fails_over_budget_and_against_baseline() {
        let b = Budgets {
            compute_p999_ns: vec![("epas".into(), 20_000)],
            wakeup_vs_baseline_factor: 1.2,
            allowed_compute_overruns: 0,
            baseline_loops: vec!["epas".into()],
        };
        let s = vec![
            series_with("compute", "epas", &[5_000; 1000]),
            series_with("wakeup", "epas", &[100_000; 1000]),
        ];
        let info = RunInfo {
            baseline: Some(Baseline {
                p50_ns: 50_000,
                p99_ns: 200_000,
                ..Default::default()
            }),
            ..Default::default()
        };
        let c = verdict(&s, &info, &b);
        assert_eq!(c[0].pass, Some(true)); // compute 5 us <= 20 us
        assert_eq!(c[1].pass, Some(false)); // p50 100 us > 1.2 x 50 us
        assert_eq!(c[2].pass, Some(true)); // p99 100 us <= 240 us
        let s = vec![series_with("compute", "epas", &[25_000; 1000])];
        assert_eq!(verdict(&s, &info, &b)[0].pass, Some(false));
    }
}
