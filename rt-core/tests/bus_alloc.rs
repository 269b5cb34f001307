//! Which iceoryx2 pattern allocates per sample? Measured with the counting allocator.
//! Blackboard `update_with_copy` / `get` (what the bus uses): must be 0.
//! Publish-subscribe `send_copy` / `loan_uninit` + `receive`: reported for the record.

use iceoryx2::prelude::*;
use rt_core::bus::{Bus, BusPayload, EpasStatePayload};
use rt_core::runtime::alloc::{thread_allocations, CountingAllocator};

#[global_allocator]
static ALLOC: CountingAllocator = CountingAllocator;

const N: u64 = 1000;

fn prefix(tag: &str) -> String {
    format!("steerplant-test-{}-{tag}", std::process::id())
}

#[test]
fn bus_alloc_blackboard_bus_ports_do_not_allocate() {
    let bus = Bus::new(&prefix("bb")).unwrap();
    let mut w = bus.writer::<EpasStatePayload>().unwrap();
    let mut r = bus.reader::<EpasStatePayload>().unwrap();
    // warm-up
    w.publish(EpasStatePayload::default());
    let _ = r.read_new();
    let before = thread_allocations();
    let mut sum = 0.0;
    for step in 0..N {
        w.publish(EpasStatePayload {
            step,
            swa: step as f64,
            ..Default::default()
        });
        let v = r.read_new().expect("fresh");
        assert_eq!(v.step, step);
        sum += v.swa;
    }
    let allocs = thread_allocations() - before;
    eprintln!("blackboard: {allocs} allocations for {N} update_with_copy + get");
    assert_eq!(allocs, 0);
    assert_eq!(sum, (0..N).map(|s| s as f64).sum::<f64>());
    assert_eq!(w.seq(), N + 1);
}

#[test]
fn bus_alloc_publish_subscribe_for_comparison() {
    let node = NodeBuilder::new()
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<ipc::Service>()
        .unwrap();
    let name = ServiceName::new(&format!("{}/pubsub", prefix("ps"))).unwrap();
    let svc = node
        .service_builder(&name)
        .publish_subscribe::<EpasStatePayload>()
        .open_or_create()
        .unwrap();
    let publisher = svc.publisher_builder().create().unwrap();
    let subscriber = svc.subscriber_builder().create().unwrap();
    // warm-up
    for _ in 0..10 {
        publisher.send_copy(EpasStatePayload::default()).unwrap();
        while let Some(s) = subscriber.receive().unwrap() {
            drop(s);
        }
    }
    let before = thread_allocations();
    for step in 0..N {
        publisher
            .send_copy(EpasStatePayload {
                step,
                ..Default::default()
            })
            .unwrap();
    }
    let send_allocs = thread_allocations() - before;
    let before = thread_allocations();
    let mut got = 0;
    while let Some(s) = subscriber.receive().unwrap() {
        got += 1;
        std::hint::black_box(s.payload().step());
    }
    let recv_allocs = thread_allocations() - before;
    let before = thread_allocations();
    for step in 0..N {
        let s = publisher.loan_uninit().unwrap();
        let s = s.write_payload(EpasStatePayload {
            step,
            ..Default::default()
        });
        s.send().unwrap();
        while let Some(s) = subscriber.receive().unwrap() {
            drop(s);
        }
    }
    let loan_allocs = thread_allocations() - before;
    eprintln!(
        "publish-subscribe: {send_allocs} allocations for {N} send_copy, {recv_allocs} for \
         {got} receive, {loan_allocs} for {N} loan_uninit+send+receive"
    );
}
