//! `steerplant report DIR` on .hlog files written by the runtime's own reporter from ticks with
//! known latencies, plus a hand-written `can.e2e.hlog`: the report's percentiles must be the
//! input histograms' (exactly, against the in-memory histograms; within HdrHistogram's 3
//! significant digits, against the known values), its .hgrm files the percentile distribution
//! of the input, and its verdict must fail where the input breaks the budget.

use hdrhistogram::serialization::interval_log::IntervalLogWriterBuilder;
use hdrhistogram::serialization::V2DeflateSerializer;
use hdrhistogram::Histogram;
use rt_core::runtime::reporter::{spawn_reporter, ReporterConfig};
use rt_core::runtime::stats::{new_histogram, stats_channel, write_percentile_distribution};
use rt_core::runtime::timer::{monotonic_now_ns, Tick};
use serde_json::Value;
use std::path::Path;
use std::process::Command;
use std::time::{Duration, SystemTime};
use test_support::ScratchDir;

/// Feeds `n` ticks through a real stats channel and reporter: wake-up latency i % 100 + 1 µs,
/// compute 5 µs except every 200th tick at `slow_compute_ns`. Returns the reporter's histograms.
fn write_loop_logs(dir: &Path, n: u64, slow_compute_ns: u64) -> (Histogram<u64>, Histogram<u64>) {
    let period = 1_000_000;
    let (mut stats, rx) = stats_channel(64, 1_000_000_000, period, 20_000);
    let rep = spawn_reporter(
        ReporterConfig {
            out_dir: Some(dir.to_path_buf()),
            poll_interval: Duration::from_millis(5),
            comment: "report test: synthetic ticks".into(),
            close_timeout: Duration::from_secs(5),
            bus_prefix: None,
        },
        vec![("epas".into(), rx)],
    )
    .unwrap();
    let t0 = monotonic_now_ns() + 1_000_000;
    for i in 0..n {
        let latency = (i % 100 + 1) * 1000;
        let scheduled = t0 + i * period;
        let tick = Tick {
            step: i,
            scheduled_ns: scheduled,
            woke_ns: scheduled + latency,
            latency_ns: latency,
            skipped: 0,
        };
        let compute = if i % 200 == 199 {
            slow_compute_ns
        } else {
            5_000
        };
        stats.record(&tick, compute);
        // An interval every 1000 ticks (1 s of this synthetic clock).
        if i % 1000 == 999 {
            while !stats.handoff(scheduled + latency + compute) {
                std::thread::sleep(Duration::from_millis(1));
            }
        }
    }
    stats.finish(t0 + n * period);
    let reports = rep.finish().unwrap();
    assert_eq!(reports.len(), 1);
    (reports[0].wakeup.clone(), reports[0].compute.clone())
}

fn write_e2e_log(dir: &Path) -> Histogram<u64> {
    let mut total = new_histogram();
    let mut f = std::fs::File::create(dir.join("can.e2e.hlog")).unwrap();
    let mut ser = V2DeflateSerializer::new();
    let t = SystemTime::now();
    let mut w = IntervalLogWriterBuilder::new()
        .with_start_time(t)
        .with_base_time(t)
        .with_max_value_divisor(1e6)
        .begin_log_with(&mut f, &mut ser)
        .unwrap();
    for k in 0..3u64 {
        let mut h = new_histogram();
        for v in 0..1000u64 {
            h.record(200_000 + v * 100 + k).unwrap();
        }
        total.add(&h).unwrap();
        w.write_histogram(&h, Duration::from_secs(k), Duration::from_secs(1), None)
            .unwrap();
    }
    total
}

fn run_report(dir: &Path) -> Value {
    let out = Command::new(env!("CARGO_BIN_EXE_steerplant"))
        .arg("report")
        .arg(dir)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "report failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = std::fs::read_to_string(dir.join("report.json")).unwrap();
    serde_json::from_str(&text).unwrap()
}

fn quantiles<'a>(j: &'a Value, l: &str, m: &str) -> &'a Value {
    j["series"]
        .as_array()
        .unwrap()
        .iter()
        .find(|s| s["loop"] == l && s["metric"] == m)
        .unwrap_or_else(|| panic!("no series {l}.{m}"))
        .get("quantiles_ns")
        .unwrap()
}

fn within_hdr(v: u64, exact: u64) -> bool {
    (v as f64 - exact as f64).abs() <= exact as f64 * 1e-3 + 1.0
}

#[test]
fn report_percentiles_match_input_histograms() {
    let dir = ScratchDir::new("report-ok");
    let (wakeup, compute) = write_loop_logs(&dir, 10_000, 12_000);
    let e2e = write_e2e_log(&dir);
    std::fs::write(
        dir.join("run.json"),
        r#"{"platform": {"kernel": "6.1.0-test", "preempt_rt": false, "sched_fifo": true},
            "baseline": {"count": 10000, "p50_ns": 50000, "p90_ns": 80000, "p99_ns": 99000,
                         "p999_ns": 150000, "max_ns": 900000},
            "epas": {"ticks": 10000, "overruns": 0, "skipped": 0, "compute_overruns": 0}}"#,
    )
    .unwrap();
    let j = run_report(&dir);

    // Exact agreement with the histograms the reporter held in memory.
    for (m, h) in [("wakeup", &wakeup), ("compute", &compute)] {
        let q = quantiles(&j, "epas", m);
        assert_eq!(q["count"], h.len(), "{m}");
        assert_eq!(q["p50"], h.value_at_quantile(0.5), "{m}");
        assert_eq!(q["p99"], h.value_at_quantile(0.99), "{m}");
        assert_eq!(q["p999"], h.value_at_quantile(0.999), "{m}");
        assert_eq!(q["max"], h.max(), "{m}");
    }
    // And with the values fed in: wake-up uniform on 1..=100 µs.
    let q = quantiles(&j, "epas", "wakeup");
    assert!(within_hdr(q["p50"].as_u64().unwrap(), 50_000), "{q}");
    assert!(within_hdr(q["p99"].as_u64().unwrap(), 99_000), "{q}");
    assert!(within_hdr(q["max"].as_u64().unwrap(), 100_000), "{q}");
    let q = quantiles(&j, "epas", "compute");
    assert!(within_hdr(q["p99"].as_u64().unwrap(), 5_000), "{q}");
    assert!(within_hdr(q["max"].as_u64().unwrap(), 12_000), "{q}");
    // The generic discovery picked up can.e2e.hlog (3 intervals summed).
    let q = quantiles(&j, "can", "e2e");
    assert_eq!(q["count"], 3000);
    assert_eq!(q["p99"], e2e.value_at_quantile(0.99));
    assert!(within_hdr(q["min"].as_u64().unwrap(), 200_000));

    // The .hgrm file is the percentile distribution of the input histogram, to the byte.
    let mut want = Vec::new();
    write_percentile_distribution(&wakeup, 1000.0, &mut want).unwrap();
    let got = std::fs::read_to_string(dir.join("epas.wakeup.hgrm")).unwrap();
    assert_eq!(got, String::from_utf8(want).unwrap());
    assert!(got.contains("1/(1-Percentile)"));

    // Verdict: compute 12 µs <= 20 µs, wake-up p50 50 µs vs 50 µs, p99 99 µs vs 99 µs.
    assert_eq!(j["verdict"], "PASS", "{}", j["checks"]);
    assert_eq!(j["platform"]["kernel"], "6.1.0-test");

    // Self-contained HTML with inline SVG and the 1/(1-p) ticks; Markdown with SVG files.
    let html = std::fs::read_to_string(dir.join("report.html")).unwrap();
    assert!(html.matches("<svg").count() >= 6, "charts missing");
    assert!(html.contains(">99.9%<") && html.contains(">0%<"));
    assert!(
        !html.contains("src="),
        "html must not reference external files"
    );
    assert!(html.contains("6.1.0-test") && html.contains("cyclictest"));
    let md = std::fs::read_to_string(dir.join("report.md")).unwrap();
    assert!(md.contains("plots/percentiles-wakeup.svg"));
    assert!(md.contains("End-to-end CAN latency"));
    assert!(dir.join("plots/percentiles-e2e.svg").is_file());
    assert!(dir.join("plots/epas-wakeup-over-time.svg").is_file());
}

#[test]
fn report_verdict_fails_when_budget_broken() {
    let dir = ScratchDir::new("report-fail");
    // Every 200th tick computes for 30 µs: p99.9 = 30 µs > the 20 µs EPAS budget.
    let _ = write_loop_logs(&dir, 10_000, 30_000);
    let j = run_report(&dir);
    assert_eq!(j["verdict"], "FAIL");
    let failed: Vec<&Value> = j["checks"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|c| c["pass"] == false)
        .collect();
    assert_eq!(failed.len(), 1, "{failed:?}");
    assert!(failed[0]["name"]
        .as_str()
        .unwrap()
        .contains("epas compute p99.9"));
    // Without a JSON the report says there is no baseline and no platform facts.
    let md = std::fs::read_to_string(dir.join("report.md")).unwrap();
    assert!(md.contains("No cyclictest baseline"));
}

/// HdrHistogram's own HistogramLogProcessor (Java, Debian's libhdrhistogram-java; `.ci/run`
/// installs it) on the reporter's .hlog files: the format is the reference implementation's,
/// not only what the Rust reader accepts. Every point of its overall distribution (value, count
/// at or below it) must lie on the recorded histogram's distribution, its count, max and mean
/// must be the histogram's, and it must see every interval. (Its rows are not the report's row
/// for row: at a percentile that falls exactly on a count, e.g. 30 % of 10 000, Java rounds the
/// count and the Rust crate takes the next value up: the same histogram, one bucket apart.)
#[test]
fn hdrhistogram_java_log_processor_reads_our_hlog() {
    let jar = std::env::var("STEERPLANT_HDRHISTOGRAM_JAR")
        .unwrap_or_else(|_| "/usr/share/java/hdrhistogram.jar".into());
    let mut missing = test_support::missing_commands(&["java"]);
    if !Path::new(&jar).is_file() {
        missing.push(format!(
            "HdrHistogram's jar not at {jar} (or set STEERPLANT_HDRHISTOGRAM_JAR)"
        ));
    }
    if !test_support::prerequisites(
        "hdrhistogram_java_log_processor_reads_our_hlog",
        &missing,
        "apt-get install default-jre-headless libhdrhistogram-java, as .ci/run does",
    ) {
        return;
    }
    let dir = ScratchDir::new("report-java");
    let (wakeup, compute) = write_loop_logs(&dir, 10_000, 12_000);
    for (metric, h) in [("wakeup", &wakeup), ("compute", &compute)] {
        let out = dir.join(format!("java-{metric}"));
        let run = Command::new("java")
            .args(["-cp", &jar, "org.HdrHistogram.HistogramLogProcessor", "-i"])
            .arg(dir.join(format!("epas.{metric}.hlog")))
            .arg("-o")
            .arg(&out)
            .args(["-outputValueUnitRatio", "1000"])
            .output()
            .expect("running java (install default-jre-headless, as .ci/run does)");
        assert!(
            run.status.success(),
            "HistogramLogProcessor failed on epas.{metric}.hlog: {}",
            String::from_utf8_lossy(&run.stderr)
        );
        let java = std::fs::read_to_string(out.with_extension("hgrm")).unwrap();
        let mut rows = 0;
        for line in java.lines().filter(|l| !l.starts_with('#')) {
            let f: Vec<&str> = line.split_whitespace().collect();
            let (Some(Ok(value_us)), Some(Ok(count))) = (
                f.first().map(|v| v.parse::<f64>()),
                f.get(2).map(|c| c.parse::<u64>()),
            ) else {
                continue;
            };
            let value_ns = (value_us * 1000.0).round() as u64;
            assert_eq!(
                h.count_between(0, value_ns),
                count,
                "{metric}: java's row `{line}` is not on the recorded distribution"
            );
            rows += 1;
        }
        assert!(rows > 20, "{metric}: java printed {rows} rows:\n{java}");
        let footer = format!(
            "#[Max     = {:12.3}, Total count    = {:12}]",
            h.max() as f64 / 1000.0,
            h.len()
        );
        assert!(
            java.contains(&footer),
            "{metric}: `{footer}` not in\n{java}"
        );
        let mean = format!("#[Mean    = {:12.3},", h.mean() / 1000.0);
        assert!(java.contains(&mean), "{metric}: `{mean}` not in\n{java}");
        // One line per interval (10 intervals of 1000 ticks).
        let intervals = std::fs::read_to_string(&out).unwrap();
        let n = intervals.lines().filter(|l| l.contains(" I:")).count();
        assert_eq!(n, 10, "{metric}: intervals\n{intervals}");
    }
}
