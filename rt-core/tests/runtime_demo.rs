//! The demo of issue 4's runtime without the models: a 1 kHz loop (core 0, SCHED_FIFO 80) and a
//! 100 Hz loop (core 1, SCHED_FIFO 70) on one step grid exchange payloads over the iceoryx2 bus
//! for 2 s with a trivial closure. Checks: no allocation after warm-up (counting allocator), no
//! compute overrun, every stats file written, data flowed both ways with consistent steps.
//! Prints the wake-up latency beside cyclictest's on the same interval, priority and core.

use rt_core::bus::{Bus, BusError, ChassisStatePayload, EpasStatePayload, PlantStatusPayload};
use rt_core::runtime::alloc::{self, CountingAllocator};
use rt_core::runtime::baseline::{run_cyclictest, CyclictestSpec};
use rt_core::runtime::timer::monotonic_now_ns;
use rt_core::runtime::{
    spawn_loop, spawn_reporter, Control, LoopSpec, Percentiles, ReporterConfig, RtSpec, Tick,
};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;

#[global_allocator]
static ALLOC: CountingAllocator = CountingAllocator;

fn us(p: &Percentiles) -> String {
    format!(
        "p50 {:7.1} p99 {:7.1} p99.9 {:7.1} max {:8.1} us",
        p.p50 as f64 / 1e3,
        p.p99 as f64 / 1e3,
        p.p999 as f64 / 1e3,
        p.max as f64 / 1e3
    )
}

#[test]
fn runtime_demo_two_loops_over_the_bus() {
    assert!(alloc::is_installed());
    let prefix = format!("steerplant-test-{}-demo", std::process::id());
    let out = std::path::Path::new(env!("CARGO_TARGET_TMPDIR")).join("runtime_demo");
    let _ = std::fs::remove_dir_all(&out);
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    let chassis_core = if cores > 1 { 1 } else { 0 };

    let period = 1_000_000u64;
    let ratio = 10u64;
    let start = monotonic_now_ns() + 200_000_000; // both loops on one step grid
    let mut epas_spec = LoopSpec::new(RtSpec::new("epas", Some(0), Some(80)), period);
    epas_spec.compute_budget_ns = 20_000;
    epas_spec.max_ticks = 2000;
    epas_spec.warmup_ticks = 100;
    epas_spec.start_at_ns = Some(start);
    let mut ch_spec = LoopSpec::new(
        RtSpec::new("chassis", Some(chassis_core), Some(70)),
        period * ratio,
    );
    ch_spec.compute_budget_ns = 100_000;
    ch_spec.max_ticks = 200;
    ch_spec.warmup_ticks = 10;
    ch_spec.start_at_ns = Some(start);

    let chassis_seen = Arc::new(AtomicU64::new(0));
    let epas_seen = Arc::new(AtomicU64::new(0));
    let step_errors = Arc::new(AtomicU64::new(0));

    let (cs, se) = (chassis_seen.clone(), step_errors.clone());
    let p1 = prefix.clone();
    let (epas, epas_rx) = spawn_loop(epas_spec, move |_status| {
        // Built on the RT thread, before the first tick.
        let bus = Bus::with_node_name(&p1, "demo-epas")?;
        let mut state = bus.writer::<EpasStatePayload>()?;
        let mut status = bus.writer::<PlantStatusPayload>()?;
        let mut chassis = bus.reader::<ChassisStatePayload>()?;
        let mut force = 0.0;
        let mut x = 0.0f64;
        let mut last_chassis_step = u64::MAX;
        Ok::<_, BusError>(move |t: &Tick| {
            // Zero-order hold on the step grid: chassis step j is valid for EPAS steps
            // 10j..10j+9, even when this tick runs late and the chassis already published j+1.
            if let Some(c) = chassis.read_at(t.step / ratio) {
                if c.step > t.step / ratio {
                    se.fetch_add(1, Ordering::Relaxed);
                }
                if c.step != last_chassis_step {
                    cs.fetch_add(1, Ordering::Relaxed);
                    last_chassis_step = c.step;
                }
                force = c.tie_rod_force;
            }
            x = 0.999 * x + 1e-3 * force; // trivial "model"
            state.publish(EpasStatePayload {
                step: t.step,
                rack_position: x,
                ..Default::default()
            });
            status.publish(PlantStatusPayload {
                step: t.step,
                stale_chassis_steps: 0,
                ..Default::default()
            });
            Control::Continue
        })
    })
    .unwrap();
    let p2 = prefix.clone();
    let es2 = epas_seen.clone();
    let (chassis, ch_rx) = spawn_loop(ch_spec, move |_status| {
        let bus = Bus::with_node_name(&p2, "demo-chassis")?;
        let mut state = bus.writer::<ChassisStatePayload>()?;
        let mut epas = bus.reader::<EpasStatePayload>()?;
        Ok::<_, BusError>(move |t: &Tick| {
            let e = epas.read_new();
            if e.is_some() {
                es2.fetch_add(1, Ordering::Relaxed);
            }
            let rack = e.map_or(0.0, |e| e.rack_position);
            state.publish(ChassisStatePayload {
                step: t.step,
                tie_rod_force: 100.0 - rack,
                rack_position: rack,
                ..Default::default()
            });
            Control::Continue
        })
    })
    .unwrap();
    let reporter = spawn_reporter(
        ReporterConfig {
            out_dir: Some(out.clone()),
            comment: "runtime_demo".into(),
            ..ReporterConfig::default()
        },
        vec![("epas".into(), epas_rx), ("chassis".into(), ch_rx)],
    )
    .unwrap();
    let rt_ok = epas.status().is_realtime() && chassis.status().is_realtime();
    let e = epas.join().unwrap();
    let c = chassis.join().unwrap();
    let reports = reporter.finish().unwrap();

    eprintln!("epas:    {:?}", e.counters);
    eprintln!("chassis: {:?}", c.counters);
    for r in &reports {
        eprintln!("{:8} wakeup  {}", r.name, us(&r.wakeup_percentiles()));
        eprintln!("{:8} compute {}", r.name, us(&r.compute_percentiles()));
    }
    assert_eq!(e.counters.ticks, 2000);
    assert_eq!(c.counters.ticks, 200);
    assert_eq!(e.rt_allocations, 0, "EPAS loop allocated after warm-up");
    assert_eq!(c.rt_allocations, 0, "chassis loop allocated after warm-up");
    assert_eq!(alloc::rt_allocations(), 0);
    assert_eq!(e.counters.compute_overruns, 0);
    assert_eq!(c.counters.compute_overruns, 0);
    assert_eq!(step_errors.load(Ordering::Relaxed), 0);
    assert!(chassis_seen.load(Ordering::Relaxed) >= 150);
    assert!(epas_seen.load(Ordering::Relaxed) >= 150);
    assert_eq!(reports[0].counters.ticks, e.counters.ticks);
    assert_eq!(reports[1].counters.ticks, c.counters.ticks);
    for f in [
        "epas.wakeup.hlog",
        "epas.compute.hlog",
        "epas.period.hlog",
        "chassis.wakeup.hlog",
        "epas.wakeup.percentiles.txt",
        "chassis.compute.percentiles.txt",
        "summary.txt",
    ] {
        assert!(out.join(f).is_file(), "{f}");
    }
    eprintln!(
        "{}",
        std::fs::read_to_string(out.join("summary.txt")).unwrap()
    );
    if rt_ok {
        if let Ok(b) = run_cyclictest(&CyclictestSpec::new(1000, 80, 0, 2)) {
            eprintln!(
                "cyclictest wakeup p50 {:7.1} p99 {:7.1} p99.9 {:7.1} max {:8.1} us",
                b.p50_ns as f64 / 1e3,
                b.p99_ns as f64 / 1e3,
                b.p999_ns as f64 / 1e3,
                b.max_ns as f64 / 1e3
            );
        }
    }
}
