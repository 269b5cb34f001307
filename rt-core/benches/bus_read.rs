//! What a loop pays per tick to read a bus topic: the newest value when nothing new was
//! published (the common case at 1 kHz for the tuning request and at the EPAS ticks between
//! chassis boundaries), and when a writer has just published.

use criterion::{criterion_group, criterion_main, Criterion};
use rt_core::bus::{Bus, ChassisStatePayload, EpasStatePayload, TuningRequestPayload};
use std::hint::black_box;

fn bus_read(c: &mut Criterion) {
    let prefix = format!("steerplant-bench-{}", std::process::id());
    let bus = Bus::new(&prefix).unwrap();
    let mut requests = bus.reader::<TuningRequestPayload>().unwrap();
    c.bench_function("read_new_tuning_request_nothing_new", |b| {
        b.iter(|| black_box(requests.read_new()))
    });

    let mut chassis_w = bus.writer::<ChassisStatePayload>().unwrap();
    let mut chassis_r = bus.reader::<ChassisStatePayload>().unwrap();
    chassis_w.publish(ChassisStatePayload::default());
    c.bench_function("read_chassis_state_unchanged", |b| {
        b.iter(|| black_box(chassis_r.read()))
    });

    let mut epas_w = bus.writer::<EpasStatePayload>().unwrap();
    let mut epas_r = bus.reader::<EpasStatePayload>().unwrap();
    c.bench_function("publish_then_read_epas_state", |b| {
        b.iter(|| {
            epas_w.publish(EpasStatePayload::default());
            black_box(epas_r.read())
        })
    });
}

criterion_group!(benches, bus_read);
criterion_main!(benches);
