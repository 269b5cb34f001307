//! A role killed with `kill -9` leaves stale iceoryx2 resources (its node, its writer port).
//! The restarted role's `Bus::new` removes them, and it can write the topic again while the
//! surviving reader keeps its port and sees the new values.

use iceoryx2::node::NodeView;
use iceoryx2::prelude::*;
use rt_core::bus::{cleanup_dead_nodes, Bus, ChassisStatePayload};
use std::io::{BufRead, BufReader};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

/// Helper: attach as the chassis role, write the chassis state every ms until killed.
#[test]
#[ignore = "helper, run by bus_cleanup_restart_after_kill_9_works"]
fn helper_chassis_writer() {
    let Ok(prefix) = std::env::var("STEERPLANT_BUS_PREFIX") else {
        return;
    };
    let bus = Bus::with_node_name(&prefix, "chassis-helper").unwrap();
    let mut w = bus.writer::<ChassisStatePayload>().unwrap();
    println!(
        "READY pid={} removed={} slot={}",
        std::process::id(),
        bus.cleanup_report().removed,
        w.slot()
    );
    let base: u64 = std::env::var("STEERPLANT_STEP_BASE")
        .unwrap()
        .parse()
        .unwrap();
    for step in base.. {
        w.publish(ChassisStatePayload {
            step,
            tie_rod_force: -(step as f64),
            ..Default::default()
        });
        std::thread::sleep(Duration::from_millis(1));
    }
}

fn start_helper(prefix: &str, base: u64) -> (Child, String) {
    let mut child = Command::new(std::env::current_exe().unwrap())
        .args([
            "--exact",
            "helper_chassis_writer",
            "--ignored",
            "--nocapture",
        ])
        .env("STEERPLANT_BUS_PREFIX", prefix)
        .env("STEERPLANT_STEP_BASE", base.to_string())
        .stdout(Stdio::piped())
        .spawn()
        .unwrap();
    let mut lines = BufReader::new(child.stdout.take().unwrap()).lines();
    let ready = loop {
        let l = lines.next().expect("helper ended early").unwrap();
        if l.starts_with("READY") {
            break l;
        }
    };
    // Keep draining the helper's stdout so it never blocks on a full pipe.
    std::thread::spawn(move || for _ in lines {});
    (child, ready)
}

fn wait_for_step(r: &mut rt_core::bus::BusReader<ChassisStatePayload>, min: u64) -> (u64, u64) {
    let t0 = Instant::now();
    loop {
        let v = r.read();
        if v.step >= min {
            assert_eq!(v.tie_rod_force, -(v.step as f64));
            return (v.step, v.seq);
        }
        assert!(t0.elapsed() < Duration::from_secs(5), "no data: {v:?}");
        std::thread::sleep(Duration::from_millis(1));
    }
}

#[test]
fn bus_cleanup_restart_after_kill_9_works() {
    let prefix = format!("steerplant-test-{}-kill", std::process::id());
    // The EPAS side: a reader that survives the chassis crash.
    let bus = Bus::new(&prefix).unwrap();
    let mut r = bus.reader::<ChassisStatePayload>().unwrap();

    let (mut child, ready) = start_helper(&prefix, 1000);
    let pid = child.id();
    assert!(ready.contains(&format!("pid={pid}")));
    assert!(ready.contains("slot=0"), "{ready}");
    let (_, seq1) = wait_for_step(&mut r, 1010);

    // kill -9: no destructor runs, the node and the writer port stay behind.
    unsafe { libc::kill(pid as i32, libc::SIGKILL) };
    child.wait().unwrap();

    let mut dead_pids = Vec::new();
    Node::<ipc::Service>::list(Config::global_config(), |s| {
        if let iceoryx2::node::NodeState::Dead(v) = &s {
            if let Some(d) = v.details() {
                dead_pids.push(d.process_id().value() as u32);
            }
        }
        CallbackProgression::Continue
    })
    .unwrap();
    assert!(
        dead_pids.contains(&pid),
        "the killed node is listed as dead: {dead_pids:?}"
    );

    // The held value stays readable (hold-last-value) and does not advance.
    let held = r.read();
    std::thread::sleep(Duration::from_millis(20));
    assert_eq!(r.read(), held);

    // Restart: the new process's Bus::new removes the stale resources and writes again.
    let (mut child2, ready2) = start_helper(&prefix, 5000);
    let (step2, seq2) = wait_for_step(&mut r, 5005);
    assert!(step2 >= 5005);
    assert!(
        seq2 > seq1,
        "sequence continues across restarts ({seq1} -> {seq2})"
    );
    eprintln!("restart: {ready2}");
    // The killed writer's slot stays taken (iceoryx2 0.10 keeps its has_producer flag); the
    // restarted writer took the next one and its dead node was removed on attach.
    assert!(
        ready2.contains("slot=1") && ready2.contains("removed=1"),
        "{ready2}"
    );
    unsafe { libc::kill(child2.id() as i32, libc::SIGKILL) };
    child2.wait().unwrap();
    // Clean up after ourselves; nothing of this test stays dead.
    let rep = cleanup_dead_nodes().unwrap();
    eprintln!("final cleanup: {rep:?}");
    let mut still_dead = Vec::new();
    Node::<ipc::Service>::list(Config::global_config(), |s| {
        if let iceoryx2::node::NodeState::Dead(v) = &s {
            if let Some(d) = v.details() {
                still_dead.push(d.process_id().value() as u32);
            }
        }
        CallbackProgression::Continue
    })
    .unwrap();
    assert!(!still_dead.contains(&pid) && !still_dead.contains(&child2.id()));
}
