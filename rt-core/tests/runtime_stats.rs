//! Stats hand-off and the reporter's files: .hlog readable back (V2 deflate), percentile
//! distribution and table.

use hdrhistogram::serialization::interval_log::{IntervalLogIterator, LogEntry};
use hdrhistogram::serialization::Deserializer;
use hdrhistogram::Histogram;
use rt_core::runtime::reporter::{spawn_reporter, ReporterConfig};
use rt_core::runtime::stats::stats_channel;
use rt_core::runtime::timer::Tick;

fn tick(step: u64, latency: u64) -> Tick {
    let scheduled = 1_000_000_000 + step * 1_000_000;
    Tick {
        step,
        scheduled_ns: scheduled,
        woke_ns: scheduled + latency,
        latency_ns: latency,
        skipped: 0,
    }
}

#[test]
fn runtime_stats_handoff_round_trips_and_recycles_buffers() {
    // 100 ms intervals of 1 ms ticks, 3 buffers.
    let (mut stats, mut rx) = stats_channel(3, 100_000_000, 1_000_000, 20_000);
    let mut handed = 0;
    let mut received = 0u64;
    let mut ticks_seen = 0u64;
    for step in 0..1000 {
        let t = tick(step, 10_000 + step);
        let compute = if step == 500 { 2_000_000 } else { 5_000 };
        stats.record(&t, compute);
        if stats.maybe_handoff(t.woke_ns + compute) {
            handed += 1;
        }
        // The reporter keeps up every 50 steps.
        if step % 50 == 0 {
            while let Some(iv) = rx.try_recv() {
                received += 1;
                ticks_seen += iv.counters.ticks;
                assert_eq!(iv.wakeup.len(), iv.counters.ticks);
                assert!(iv.end_ns > iv.start_ns);
            }
        }
    }
    let totals = stats.finish(2_100_000_000);
    while let Some(iv) = rx.try_recv() {
        received += 1;
        ticks_seen += iv.counters.ticks;
    }
    assert!(rx.is_closed());
    assert_eq!(handed, 9);
    assert_eq!(received, 10);
    assert_eq!(ticks_seen, 1000);
    assert_eq!(totals.ticks, 1000);
    assert_eq!(totals.compute_overruns, 1);
    assert_eq!(totals.budget_misses, 1);
    assert_eq!(totals.delayed_handoffs, 0);
}

#[test]
fn runtime_stats_slow_reporter_delays_but_loses_nothing() {
    let (mut stats, mut rx) = stats_channel(2, 10_000_000, 1_000_000, 0);
    for step in 0..100 {
        let t = tick(step, 1000);
        stats.record(&t, 100);
        stats.maybe_handoff(t.woke_ns + 100);
    }
    // Only one spare buffer: one hand-off succeeded, later ones were delayed.
    let totals = stats.totals();
    assert!(totals.delayed_handoffs > 0);
    stats.finish(2_000_000_000);
    let mut n = 0;
    while let Some(iv) = rx.try_recv() {
        n += iv.counters.ticks;
    }
    assert_eq!(n, 100);
}

#[test]
fn runtime_stats_reporter_writes_hlog_and_percentiles() {
    let dir = std::env::temp_dir().join(format!("steerplant-stats-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let (mut stats, rx) = stats_channel(4, 100_000_000, 1_000_000, 0);
    let rep = spawn_reporter(
        ReporterConfig {
            out_dir: Some(dir.clone()),
            comment: "test run".into(),
            ..ReporterConfig::default()
        },
        vec![("epas".into(), rx)],
    )
    .unwrap();
    let base = rt_core::runtime::timer::monotonic_now_ns();
    for step in 0..500u64 {
        let mut t = tick(step, 1000 + (step % 100) * 1000); // 1..100 us
        t.scheduled_ns = base + step * 1_000_000;
        t.woke_ns = t.scheduled_ns + t.latency_ns;
        stats.record(&t, 3000);
        stats.maybe_handoff(t.woke_ns + 3000);
        if step % 100 == 99 {
            std::thread::sleep(std::time::Duration::from_millis(60));
        }
    }
    stats.finish(base + 500_000_000);
    let reports = rep.finish().unwrap();
    assert_eq!(reports.len(), 1);
    let r = &reports[0];
    assert_eq!(r.counters.ticks, 500);
    assert_eq!(r.wakeup.len(), 500);
    let p = r.wakeup_percentiles();
    assert!((49_000..=51_100).contains(&p.p50), "{p:?}");
    assert!(p.max >= 100_000 && p.max < 100_100, "{p:?}");

    // The .hlog reads back with the Rust reader and V2 deflate deserialiser.
    let text = std::fs::read(dir.join("epas.wakeup.hlog")).unwrap();
    let s = String::from_utf8_lossy(&text);
    assert!(s.contains("#[BaseTime:") && s.contains("#test run"), "{s}");
    let mut de = Deserializer::new();
    let mut total = 0;
    let mut intervals = 0;
    for e in IntervalLogIterator::new(&text) {
        if let Ok(LogEntry::Interval(ilh)) = e {
            let bytes = base64_decode(ilh.encoded_histogram());
            let h: Histogram<u64> = de.deserialize(&mut &bytes[..]).unwrap();
            total += h.len();
            intervals += 1;
            assert!(ilh.duration().as_secs_f64() > 0.0);
        }
    }
    assert_eq!(total, 500);
    assert_eq!(intervals, r.intervals);
    for f in [
        "epas.compute.hlog",
        "epas.period.hlog",
        "epas.wakeup.percentiles.txt",
        "epas.compute.percentiles.txt",
        "summary.txt",
    ] {
        assert!(dir.join(f).is_file(), "{f} missing");
    }
    let pd = std::fs::read_to_string(dir.join("epas.wakeup.percentiles.txt")).unwrap();
    assert!(pd.contains("Value") && pd.contains("1/(1-Percentile)"));
    assert!(pd.contains("#[Max     ="));
    let last_data = pd
        .lines()
        .rfind(|l| !l.starts_with('#') && !l.trim().is_empty())
        .unwrap();
    assert!(last_data.contains("1.000000000000"), "{last_data}");
    let table = std::fs::read_to_string(dir.join("summary.txt")).unwrap();
    assert!(table.contains("p99.9_us") && table.contains("epas"));
    let _ = std::fs::remove_dir_all(&dir);
}

fn base64_decode(s: &str) -> Vec<u8> {
    // Minimal standard-alphabet decoder (keeps the test free of another dependency).
    let val = |c: u8| -> u32 {
        match c {
            b'A'..=b'Z' => (c - b'A') as u32,
            b'a'..=b'z' => (c - b'a' + 26) as u32,
            b'0'..=b'9' => (c - b'0' + 52) as u32,
            b'+' => 62,
            b'/' => 63,
            _ => 0,
        }
    };
    let b = s.trim().as_bytes();
    let mut out = Vec::new();
    for chunk in b.chunks(4) {
        let n = chunk.iter().fold(0u32, |acc, &c| (acc << 6) | val(c));
        let pad = chunk.iter().filter(|&&c| c == b'=').count();
        let bytes = [(n >> 16) as u8, (n >> 8) as u8, n as u8];
        out.extend_from_slice(&bytes[..3 - pad]);
    }
    out
}
