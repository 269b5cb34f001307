//! Bus semantics: default before the first write, last value wins, sequence numbers, isolation
//! by prefix, ports on different threads, one writer per topic.

use rt_core::bus::{Bus, ChassisStatePayload, DriverCommand, PlantStatusPayload};

fn prefix(tag: &str) -> String {
    format!("steerplant-test-{}-{tag}", std::process::id())
}

#[test]
fn bus_roundtrip_last_value_and_seq() {
    let p = prefix("rt");
    let bus = Bus::new(&p).unwrap();
    let mut r = bus.reader::<DriverCommand>().unwrap();
    let v = r.read();
    assert_eq!(v.seq, 0, "never written");
    assert!(r.read_new().is_none());
    let mut w = bus.writer::<DriverCommand>().unwrap();
    for step in 0..3 {
        w.publish(DriverCommand {
            step,
            steering_torque: 1.5 * step as f64,
            external_enable: 1,
            ..Default::default()
        });
    }
    let v = r.read_new().unwrap();
    assert_eq!(
        (v.step, v.seq, v.steering_torque, v.external_enable),
        (2, 3, 3.0, 1)
    );
    assert!(r.read_new().is_none(), "nothing new");
    assert_eq!(
        bus.service_name::<DriverCommand>(),
        format!("{p}/driver_command")
    );
}

#[test]
fn bus_roundtrip_across_threads_and_prefix_isolation() {
    let p = prefix("thr");
    let p2 = p.clone();
    let (tx, rx) = std::sync::mpsc::channel();
    let writer = std::thread::spawn(move || {
        // Ports are built on the thread that uses them.
        let bus = Bus::with_node_name(&p2, "writer-thread").unwrap();
        let mut w = bus.writer::<ChassisStatePayload>().unwrap();
        tx.send(()).unwrap();
        for step in 1..=100 {
            w.publish(ChassisStatePayload {
                step,
                tie_rod_force: step as f64 * 10.0,
                ..Default::default()
            });
            std::thread::sleep(std::time::Duration::from_micros(200));
        }
    });
    rx.recv().unwrap();
    let bus = Bus::new(&p).unwrap();
    let mut r = bus.reader::<ChassisStatePayload>().unwrap();
    let other = Bus::new(&prefix("other")).unwrap();
    let mut r_other = other.reader::<ChassisStatePayload>().unwrap();
    let mut last = 0;
    while last < 100 {
        if let Some(v) = r.read_new() {
            assert!(v.step > last, "steps only increase");
            assert_eq!(v.tie_rod_force, v.step as f64 * 10.0, "never torn");
            last = v.step;
        }
    }
    writer.join().unwrap();
    assert_eq!(r_other.read().seq, 0, "another prefix is another bus");
}

#[test]
fn bus_roundtrip_single_writer_per_topic() {
    let p = prefix("single");
    let bus = Bus::new(&p).unwrap();
    let _w = bus.writer::<PlantStatusPayload>().unwrap();
    let t0 = std::time::Instant::now();
    assert!(bus.writer::<PlantStatusPayload>().is_err());
    assert!(t0.elapsed() < std::time::Duration::from_secs(3));
}

#[test]
fn bus_roundtrip_read_at_holds_and_defers_future_values() {
    let bus = Bus::new(&prefix("zoh")).unwrap();
    let mut w = bus.writer::<ChassisStatePayload>().unwrap();
    let mut r = bus.reader::<ChassisStatePayload>().unwrap();
    assert!(r.read_at(0).is_none(), "nothing seen yet");
    let put = |w: &mut rt_core::bus::BusWriter<ChassisStatePayload>, step: u64| {
        w.publish(ChassisStatePayload {
            step,
            tie_rod_force: step as f64,
            ..Default::default()
        });
    };
    put(&mut w, 0);
    assert_eq!(r.read_at(0).unwrap().step, 0);
    assert_eq!(r.read_at(0).unwrap().step, 0, "held");
    // The producer runs ahead: step 1 is published while the consumer still needs step 0.
    put(&mut w, 1);
    assert_eq!(r.read_at(0).unwrap().step, 0, "future value deferred");
    assert_eq!(
        r.read_at(1).unwrap().step,
        1,
        "and used when its step comes"
    );
    // A missed producer step: the consumer holds the last one (stale by one step).
    assert_eq!(r.read_at(2).unwrap().step, 1);
    put(&mut w, 3);
    assert_eq!(r.read_at(3).unwrap().step, 3);
}
