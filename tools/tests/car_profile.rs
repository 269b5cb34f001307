//! openpilot's car code on the plant as a car's EPS (docs/car-profiles.md): `steerplant run
//! --can udp:... --set can.profile=toyota_tss2` against tests/opendbc/car_ecu.py, where
//! opendbc's (PyPI) CarInterface parses the plant's EPS frames, its CarController sends the
//! steering request frames, and the panda's safety rules (opendbc's C, compiled by the
//! script) judge both directions. The frames cross as SocketCAN `struct can_frame`s over UDP
//! (io-can/src/udp.rs): this machine may have no CAN modules, and the vcan guest has no
//! Python for opendbc.
//!
//! Asserts, for both cars: the panda's safety accepts every plant frame and finds its RX checks
//! valid, allows CarController's requests; CarState's precise angle is the plant's SWA within
//! the signal's resolution; steeringPressed exactly while the simulator's driver torque is
//! above the car's threshold; an injected checksum error raises steerFaultTemporary, which
//! clears after the fault's hold; the SWA follows the torque request's sign.
//!
//! Without Python: `steerplant drive --ecu PROFILE` plays the car's ECU over the same UDP
//! transport, and `steerplant run --can loopback` with the profile plays it in-process; the
//! plant's SWA follows the ECU's request both ways and the EPS frames report the torque.

use std::net::UdpSocket;
use std::path::Path;
use std::process::{Command, Stdio};

fn missing() -> Vec<String> {
    let ok = Command::new("python3")
        .args(["-c", "import opendbc.car, cffi"])
        .output()
        .is_ok_and(|o| o.status.success());
    let mut m = Vec::new();
    if !ok {
        m.push("python3 modules opendbc and cffi not importable".to_string());
    }
    m.extend(test_support::missing_commands(&["cc"]));
    m
}

fn free_port() -> u16 {
    UdpSocket::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

/// One closed loop at a time: two plants and two 100 Hz Python loops at once overload a
/// 2-core machine (the loops miss the panda's and opendbc's rate checks).
static ONE_AT_A_TIME: std::sync::Mutex<()> = std::sync::Mutex::new(());

/// `steerplant run` with `can.profile = profile` at UDP port `plant`, its peer at `ecu`, on
/// a bus prefix of its own, for `seconds`.
fn spawn_plant(
    profile: &str,
    plant: u16,
    ecu: u16,
    seconds: f64,
    dir: &test_support::ScratchDir,
) -> std::process::Child {
    Command::new(env!("CARGO_BIN_EXE_steerplant"))
        .args(["run", "--quiet", "--can"])
        .arg(format!("udp:127.0.0.1:{plant},127.0.0.1:{ecu}"))
        .arg("--bus-prefix")
        .arg(format!("car-{profile}-{plant}-{}", std::process::id()))
        // the profile alone: it raises controller.external.rate_up to the car's ramp itself
        .args(["--set", &format!("can.profile={profile}")])
        .args(["--duration", &format!("{seconds}")])
        .arg("--out")
        .arg(dir.path().join("run"))
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap()
}

/// Runs the plant's peer `peer` (named `what` in a failure) to its end, then stops the plant
/// `child`; the peer must succeed (both stderrs shown when it does not).
fn beside_plant(mut child: std::process::Child, peer: &mut Command, what: &str) {
    let out = peer.output().unwrap();
    let _ = child.kill();
    let plant_out = child.wait_with_output().unwrap();
    assert!(
        out.status.success(),
        "{what}: {}\nplant: {}",
        String::from_utf8_lossy(&out.stderr),
        String::from_utf8_lossy(&plant_out.stderr)
    );
}

fn run_profile(profile: &str, duration_s: f64) -> serde_json::Value {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let dir = test_support::ScratchDir::new(&format!("car-{profile}"));
    let (plant, ecu) = (free_port(), free_port());
    let child = spawn_plant(profile, plant, ecu, duration_s + 8.0, &dir);
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/opendbc/car_ecu.py");
    let report = dir.path().join("report.json");
    // the script waits (bounded) for the plant's first frame
    beside_plant(
        child,
        Command::new("python3")
            .arg(&script)
            .arg(format!("127.0.0.1:{plant}"))
            .arg(format!("127.0.0.1:{ecu}"))
            .arg(profile)
            .arg(&report)
            .arg(format!("{duration_s}")),
        &script.display().to_string(),
    );
    let text = std::fs::read_to_string(&report).unwrap();
    let mut r: serde_json::Value = serde_json::from_str(&text).unwrap();
    r.as_object_mut().unwrap().remove("log");
    eprintln!("{profile}: {r}");
    r
}

fn f(r: &serde_json::Value, k: &str) -> f64 {
    r[k].as_f64()
        .unwrap_or_else(|| panic!("{k} missing or null in {r}"))
}

#[test]
fn openpilot_toyota_code_closes_its_loop_through_the_plant() {
    if !test_support::prerequisites(
        "opendbc closed loop (Toyota TSS2)",
        &missing(),
        "python3 -m pip install opendbc cffi (and a C compiler)",
    ) {
        return;
    }
    let r = run_profile("toyota_tss2", 9.0);
    assert!(f(&r, "eps_frames") > 500.0, "EPS frames: {r}");
    assert_eq!(f(&r, "rx_rejected_by_safety"), 0.0);
    // The panda's real-time torque checks run on the script's clock: on a loaded machine its
    // 100 Hz loop bunches frames and the panda blocks some (0 at a quiet moment, 79 of 890
    // at load average 20); an EPS whose torque report did not follow blocks nearly all.
    // RX checks (0x260 checksum and rate, and the rest of the car) hold nearly all the run;
    // a loaded machine may stall the script's loop past the panda's lag limit once.
    // CarState's precise angle (0x260) vs the plant's own SWA of the same tick: half the
    // 0.0573 deg step plus half the plant's 0.05 deg step.
    the_car_code_accepts_the_plant(&r, 0.0573 / 2.0 + 0.025);
    // The learned offset within the coarse sensor's 0.1 deg step.
    assert!(f(&r, "angle_offset_max_deg") <= 0.1 + 1e-6, "{r}");
    assert!(f(&r, "request_to_eps_frame_s") < 0.5);
}

/// What both profiles' closed loops with opendbc must show (`r`: the script's result):
/// the panda allows CarController's requests (at most 15 % blocked on the script's clock)
/// and finds the plant's frames valid nearly all the run; CarState's angle within
/// `angle_bound_deg` of the plant's SWA; +1 then -1 torque requests turn the SWA both ways;
/// steeringPressed exactly at the threshold; the injected EPS fault seen within 0.2 s and
/// cleared; opendbc's parser accepting every message.
fn the_car_code_accepts_the_plant(r: &serde_json::Value, angle_bound_deg: f64) {
    let (allowed, blocked) = (f(r, "tx_allowed"), f(r, "tx_blocked"));
    assert!(
        blocked <= 0.15 * (allowed + blocked),
        "the panda blocked CarController: {r}"
    );
    assert!(allowed > 600.0, "{r}");
    assert!(f(r, "safety_valid_fraction") > 0.9, "{r}");
    assert!(f(r, "angle_samples") > 100.0);
    assert!(f(r, "angle_err_max_deg") <= angle_bound_deg + 1e-6, "{r}");
    assert!(
        f(r, "swa_max_deg") > 1.0 && f(r, "swa_min_deg") < -1.0,
        "{r}"
    );
    assert!(f(r, "pressed_seen") > 50.0);
    assert_eq!(
        f(r, "pressed_wrong"),
        0.0,
        "steeringPressed off the threshold"
    );
    let (injected, seen) = (f(r, "fault_injected_at"), f(r, "fault_seen_at"));
    assert!(seen >= injected && seen - injected < 0.2, "{r}");
    assert_eq!(r["fault_cleared"], true);
    for (id, ok) in r["parser_valid"].as_object().unwrap() {
        assert_eq!(ok, true, "opendbc's parser rejects {id}");
    }
}

/// Hyundai: the same engine with the other profile's tables. The panda's Hyundai safety
/// checks the plant's MDPS12 (0x251) for its 50 Hz rate (no checksum or counter for it) and
/// the rest of the car's counters and checksums, which the script fills as the panda computes
/// them (EMS16, WHL_SPD11, TCS13, SCC12, CLU11).
#[test]
fn openpilot_hyundai_code_closes_its_loop_through_the_plant() {
    if !test_support::prerequisites(
        "opendbc closed loop (Hyundai classic CAN)",
        &missing(),
        "python3 -m pip install opendbc cffi (and a C compiler)",
    ) {
        return;
    }
    let r = run_profile("hyundai_classic", 9.0);
    assert!(f(&r, "eps_frames") > 1000.0, "EPS frames: {r}");
    assert_eq!(f(&r, "rx_rejected_by_safety"), 0.0);
    // the panda's safety: the plant's MDPS12 and the rest of the car valid, CarController's
    // LKAS11 allowed (its rate checks run on the script's clock, as Toyota's)
    // SAS11's 0.1 deg step: half of it plus half the plant's 0.05 deg step
    the_car_code_accepts_the_plant(&r, 0.05 + 0.025);
}

/// The EPS frames' expected rate of each outbound message, Hz (the profile's).
fn rates(profile: &str) -> Vec<f64> {
    let p = io_can::profile::by_name(profile).unwrap();
    p.outputs.iter().map(|m| 1000.0 / m.period_ms).collect()
}

/// What an ECU run must show, from `steerplant drive --ecu`'s or `run --can loopback`'s
/// `ecu` object: every request at the car's rate, every EPS frame valid and at its rate, the
/// EPS reporting the request's full torque both ways, its angle following both ways, never a
/// fault, and both latencies measured.
fn check_ecu(profile: &str, ecu: &serde_json::Value, seconds: f64) {
    eprintln!("{profile} ecu: {ecu}");
    assert_eq!(ecu["profile"], profile);
    // 100 Hz requests (the drive's 1 kHz loop may skip ticks on a loaded machine, the
    // request keeps its own time grid)
    assert!(f(ecu, "requests_sent") > 0.8 * 100.0 * seconds, "{ecu}");
    for k in [
        "eps_dlc_errors",
        "eps_checksum_errors",
        "eps_counter_errors",
    ] {
        assert_eq!(f(ecu, k), 0.0, "{k}: {ecu}");
    }
    // each EPS message at its own rate: counts in the ratio of the rates (within 10 %), and
    // at least 70 % of rate x time
    let counts: Vec<f64> = ecu["eps_frames_per_message"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_f64().unwrap())
        .collect();
    let rates = rates(profile);
    for (i, r) in rates.iter().enumerate() {
        assert!(
            counts[i] > 0.7 * r * seconds,
            "message {i}: {counts:?} at {r} Hz"
        );
        let ratio = (counts[i] / counts[0]) / (r / rates[0]);
        assert!(
            (ratio - 1.0).abs() < 0.1,
            "message {i}: {counts:?} vs {rates:?}"
        );
    }
    // the lane_keep request reaches the car's 3 Nm maximum both ways; the EPS reports it
    assert!(f(ecu, "request_max_nm") > 2.99, "{ecu}");
    assert!(f(ecu, "eps_torque_max_nm") > 2.9, "{ecu}");
    assert!(f(ecu, "eps_torque_min_nm") < -2.9, "{ecu}");
    // the plant steers with it, as the car's own angle field reports
    assert!(f(ecu, "eps_angle_max_deg") > 1.0, "{ecu}");
    assert!(f(ecu, "eps_angle_min_deg") < -1.0, "{ecu}");
    // active, never faulted (Ready = bit 0, Active = bit 1, faults bits 2 and 3)
    let seen = f(ecu, "eps_states_seen") as u64;
    assert!(
        seen & 0b10 != 0 && seen & 0b1100 == 0,
        "states {seen:#b}: {ecu}"
    );
    assert_eq!(ecu["eps_state"], "Active");
    assert!(f(ecu, "request_to_eps_frame_ms") >= 0.0);
    assert!(f(ecu, "request_to_angle_moved_ms") > 0.0);
}

/// `steerplant drive --ecu` as each car's lane-keeping ECU against `steerplant run` with the
/// profile, over UDP: no Python, no CAN interface.
#[test]
fn drive_plays_each_cars_ecu_and_the_plant_follows() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    const SECONDS: f64 = 7.0;
    for profile in ["toyota_tss2", "hyundai_classic"] {
        let dir = test_support::ScratchDir::new(&format!("ecu-{profile}"));
        let (plant, ecu) = (free_port(), free_port());
        let child = spawn_plant(profile, plant, ecu, SECONDS + 6.0, &dir);
        let json = dir.path().join("drive.json");
        // The drive starts at once; the plant answers from its start (the request's first
        // second is zero, the scenario's lead-in).
        beside_plant(
            child,
            Command::new(env!("CARGO_BIN_EXE_steerplant"))
                .args(["drive", "--status", "0", "--scenario", "lane_keep", "--can"])
                .arg(format!("udp:127.0.0.1:{ecu},127.0.0.1:{plant}"))
                .args(["--ecu", profile, "--duration", &format!("{SECONDS}")])
                .arg("--json")
                .arg(&json),
            "drive",
        );
        let d: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
        check_ecu(profile, &d["ecu"], SECONDS - 1.5);
        // the plant's own STEERING_STATE agrees: the SWA went both ways
        assert!(
            f(&d, "swa_max_deg") > 1.0 && f(&d, "swa_min_deg") < -1.0,
            "{d}"
        );
        // the ECU replaced ADAS_REQUEST
        assert!(d["sent_torque"].as_u64().unwrap() > 0);
    }
}

/// `steerplant run --can loopback` with a car profile: its in-process simulator plays the
/// car's ECU too, and the run's JSON reports what the ECU read.
#[test]
fn a_loopback_run_with_a_profile_plays_the_cars_ecu() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    const SECONDS: f64 = 7.0;
    let profile = "hyundai_classic";
    let dir = test_support::ScratchDir::new("ecu-loopback");
    let json = dir.path().join("run.json");
    let out = Command::new(env!("CARGO_BIN_EXE_steerplant"))
        .args(["run", "--quiet", "--can", "loopback"])
        .arg("--bus-prefix")
        .arg(format!("ecu-loopback-{}", std::process::id()))
        .args(["--set", &format!("can.profile={profile}")])
        .args(["--duration", &format!("{SECONDS}")])
        .arg("--out")
        .arg(dir.path().join("run"))
        .arg("--json")
        .arg(&json)
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(stdout.contains("ecu hyundai_classic:"), "{stdout}");
    let r: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&json).unwrap())
        .unwrap_or_else(|e| panic!("{e}: {stdout}"));
    check_ecu(profile, &r["can"]["ecu"], SECONDS - 0.5);
}
