//! The short soak CI runs: `steerplant soak` with its defaults (90 s of the full plant: EPAS
//! and chassis loops, CAN link, simulator emulator over the loopback, the default schedule
//! with every fault kind once, cyclictest beside the EPAS loop), then every invariant of
//! `soak.json` must pass, every fault must have been detected, counted exactly and recovered
//! from, and the report must exist. Takes about 95 s. And a soak stopped by SIGINT says
//! INTERRUPTED everywhere, judges what ran and exits non-zero (about 17 s). A soak without
//! SCHED_FIFO rights fails on every real-time thread, each chassis incarnation's included, and
//! leaves their set-up in platform.json (about 20 s). With a car profile (Toyota, then
//! Hyundai), the faults of its ECU's stream are judged on the EPS's own frames (about 50 s
//! each).

use serde_json::Value;
use std::process::Command;
use std::sync::Mutex;
use std::time::{Duration, Instant};

// The soaks share the EPAS core: one at a time.
static SERIAL: Mutex<()> = Mutex::new(());

fn run_soak(dir: &std::path::Path) -> (std::process::Output, Value) {
    // VmRSS steps up at the CPU-load fault (70 s) and the chassis restart (81 s), both in
    // the last third of this 90 s run: +1448 to +2324 KiB in four runs at load 5-11 (not
    // traced further; a leak would keep growing); the margin is 30 %.
    run_soak_with(dir, &["--rss-tolerance-kib", "3072"])
}

fn run_soak_with(dir: &std::path::Path, extra: &[&str]) -> (std::process::Output, Value) {
    let _ = std::fs::remove_dir_all(dir);
    let out = Command::new(env!("CARGO_BIN_EXE_steerplant"))
        .args(["soak", "--status-every", "15s"])
        // CI runs on shared, non-real-time VMs: the latency verdicts are kept as smoke checks
        // with CI's margins (5x the cyclictest floor measured beside the loop, 100 us EPAS /
        // 500 us chassis compute p99.9, 3 ticks per loop past their period; measured here:
        // EPAS compute p99.9 16-93 us, chassis 34-194 us, and the VM takes the vCPU away
        // mid-tick for 1-17 ms: 5 such ticks in a 30-minute soak, ~0.25 expected in 90 s).
        // The configured 1.2x / 20 us / 100 us / 0 targets are for the long soak on a quiet
        // machine.
        .args(["--set", "runtime.wakeup_vs_baseline_factor=5"])
        .args(["--set", "runtime.allowed_compute_overruns=3"])
        // A shared machine misses deadlines in host stalls (235 of 90172 in a 90 s soak beside
        // other builds); the limit is raised knowingly: this test judges fault handling, and
        // run_cli's hog test judges the deadline rule.
        .args(["--set", "runtime.epas_allowed_deadline_misses=1000"])
        .args(["--set", "runtime.chassis_allowed_deadline_misses=100"])
        .args(["--set", "runtime.epas_compute_budget_us=100"])
        .args(["--set", "runtime.chassis_compute_budget_us=500"])
        .args(extra)
        .arg("--out")
        .arg(dir)
        .output()
        .expect("running steerplant soak");
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    println!("{stdout}\n{stderr}");
    let text = std::fs::read_to_string(dir.join("soak.json"))
        .unwrap_or_else(|e| panic!("no soak.json ({e}); stderr: {stderr}"));
    (out, serde_json::from_str(&text).unwrap())
}

#[test]
fn soak_short_every_fault_once_all_invariants_pass() {
    // Without cyclictest the soak leaves its wake-up verdict "not judged": say so, fail in CI.
    let missing: Vec<String> = match rt_core::runtime::baseline::cyclictest_path() {
        Some(_) => Vec::new(),
        None => vec!["cyclictest not found".into()],
    };
    let _ = test_support::prerequisites(
        "the soak's wake-up verdict (vs cyclictest) in soak_short",
        &missing,
        "apt-get install rt-tests, as .ci/run does",
    );
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let dir = std::env::temp_dir().join(format!("steerplant-soak-short-{}", std::process::id()));
    let (mut out, mut j) = run_soak(&dir);
    if worth_another_run(&j) {
        println!(
            "first soak disturbed by the platform (stalls {}; failed: {:?}), running it again",
            j["platform_stalls"],
            failed_invariants(&j)
        );
        (out, j) = run_soak(&dir);
    }

    // The default schedule: every kind once (the cut twice: 100 ms and 1 s), each injected and
    // judged.
    let faults = j["faults"].as_array().unwrap();
    let kinds: std::collections::BTreeSet<&str> =
        faults.iter().map(|f| f["kind"].as_str().unwrap()).collect();
    assert_eq!(
        kinds.into_iter().collect::<Vec<_>>(),
        ["chassis", "counter", "crc", "cut", "dlc", "load", "range", "unknown"]
    );
    assert_eq!(faults.len(), 9);
    // A platform stall inside a fault's span leaves it reported but not judged (the soak's
    // "recovered" invariant fails when that is more than half of them).
    let mut not_judged = 0;
    for f in faults {
        assert_ne!(f["detected"], false, "{} not detected", f["spec"]);
        if !f["disturbed_by"].is_null() {
            not_judged += 1;
            eprintln!(
                "soak_short: {} not judged: {}",
                f["spec"], f["disturbed_by"]
            );
            continue;
        }
        assert_eq!(f["counts_ok"], true, "{} miscounted: {f}", f["spec"]);
        assert_eq!(f["recovered"], true, "{} did not recover: {f}", f["spec"]);
    }
    assert!(
        2 * not_judged <= faults.len(),
        "{not_judged} faults not judged"
    );
    let failed = failed_invariants(&j);
    assert!(
        failed.is_empty(),
        "failed invariants:\n{}",
        failed.join("\n")
    );
    assert_eq!(j["verdict"], "PASS");
    assert!(out.status.success(), "soak exited with {}", out.status);
    // cyclictest ran beside the EPAS loop, and the soak said so once it ran.
    let stdout = String::from_utf8_lossy(&out.stdout);
    if j["baseline"]["error"].is_null() {
        assert!(
            stdout.contains("soak: cyclictest beside the EPAS loop"),
            "{stdout}"
        );
    }
    // The run's files and the report.
    for f in [
        "epas.wakeup.hlog",
        "chassis.compute.hlog",
        "can.e2e.hlog",
        "report.html",
        "report.md",
        "epas.wakeup.hgrm",
    ] {
        assert!(dir.join(f).is_file(), "{f} missing");
    }
    let html = std::fs::read_to_string(dir.join("report.html")).unwrap();
    assert!(html.contains("Soak invariants"));
    // Every real-time thread's set-up, each chassis incarnation's too (the schedule kills it
    // once).
    let facts: Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("platform.json")).unwrap()).unwrap();
    let names: Vec<&str> = facts["threads"]
        .as_array()
        .unwrap()
        .iter()
        .map(|t| t[0].as_str().unwrap())
        .collect();
    assert_eq!(names, ["CAN link", "epas", "chassis", "chassis-2"]);
    let _ = std::fs::remove_dir_all(&dir);
}

/// A shared, non-real-time machine can stall on its own (the simulator silent for more than
/// the 50 ms link timeout, the EPAS loop tens of periods late): such a run says so in
/// `platform_stalls`. It, or a run whose only failures are the platform's latency verdicts
/// (wake-up vs cyclictest, compute budget and overruns: wall time, which the VM stretches),
/// is repeated once; the second run has to pass whole.
fn worth_another_run(j: &Value) -> bool {
    let failed: Vec<String> = j["invariants"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|i| i["pass"] == false)
        .map(|i| i["name"].as_str().unwrap_or_default().to_string())
        .collect();
    let platform_only = !failed.is_empty()
        && failed.iter().all(|n| {
            ["wake-up", "caused by compute", "within budget"]
                .iter()
                .any(|p| n.contains(p))
        });
    j["verdict"] != "PASS" && (j["platform_stalls"]["disturbed"] == true || platform_only)
}

/// The failed invariants of a soak.json, with their figures.
fn failed_invariants(j: &Value) -> Vec<String> {
    j["invariants"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|i| i["pass"] == false)
        .map(|i| {
            format!(
                "{}: {}",
                i["name"].as_str().unwrap_or_default(),
                i["figure"]
            )
        })
        .collect()
}

/// A car's EPS on the plant, the simulator also playing its lane-keeping ECU (a constant
/// 1 Nm request): each fault in the ECU's stream (a 200 ms request cut, 3 requests with a
/// broken checksum, a counter jump) is seen in the EPS's own frames as a temporary steering
/// fault, withdraws the lane-keeping torque (the SWA moves: 3.6-4.5 deg measured), and is
/// recovered from once the EPS engages again; a 1 s cut of the driver's stream must not fault
/// the EPS; the EPS counts exactly what was injected. Both profiles, about 50 s each.
#[test]
fn soak_with_a_car_profile_judges_the_faults_of_its_ecu_stream() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    for profile in ["toyota_tss2", "hyundai_classic"] {
        let dir =
            std::env::temp_dir().join(format!("steerplant-soak-{profile}-{}", std::process::id()));
        let set = format!("can.profile={profile}");
        let args = [
            "--set",
            set.as_str(),
            "--duration",
            "50s",
            "--faults",
            "ecucut@10s,ecucrc@20s,ecucounter@30s,cut1s@40s",
        ];
        let (mut out, mut j) = run_soak_with(&dir, &args);
        if worth_another_run(&j) || j["platform_stalls"]["disturbed"] == true {
            println!(
                "{profile}: first soak disturbed by the platform (stalls {}; failed: {:?}), \
                 running it again",
                j["platform_stalls"],
                failed_invariants(&j)
            );
            (out, j) = run_soak_with(&dir, &args);
        }
        let faults = j["faults"].as_array().unwrap();
        assert_eq!(faults.len(), 4, "{profile}");
        for f in faults {
            let ecu = f["kind"].as_str().unwrap().starts_with("ecu");
            if !f["disturbed_by"].is_null() {
                eprintln!("{profile}: {} not judged: {}", f["spec"], f["disturbed_by"]);
                continue;
            }
            assert_eq!(f["detected"], true, "{profile}: {f}");
            assert_eq!(f["counts_ok"], true, "{profile}: {f}");
            assert_eq!(f["recovered"], true, "{profile}: {f}");
            assert_eq!(f["eps_engaged"], true, "{profile}: {f}");
            assert_eq!(f["eps_faults"], u64::from(ecu), "{profile}: {f}");
            if ecu {
                let moved = f["during_max_deg"].as_f64().unwrap();
                assert!(moved > 1.5, "{profile}: the lane-keeping torque withdrawn moved the SWA by only {moved} deg: {f}");
            }
        }
        let failed = failed_invariants(&j);
        assert!(
            failed.is_empty(),
            "{profile}: failed invariants:\n{}",
            failed.join("\n")
        );
        assert_eq!(j["verdict"], "PASS", "{profile}");
        assert!(
            out.status.success(),
            "{profile}: soak exited with {}",
            out.status
        );
        let car = &j["car"];
        assert_eq!(car["eps"]["profile"], profile);
        assert_eq!(car["eps"]["permanent_faults"], 0, "{profile}: {car}");
        // A stall that silenced the ECU beyond the EPS's dropout time may add a fault (the
        // invariant above allows it); the exact figures only hold without one.
        if j["platform_stalls"]["ecu_request_gaps_unscheduled"] == 0 {
            // The ECU disengaged at its end: not a dropout.
            assert_eq!(car["eps_state_at_end"], "Ready", "{profile}: {car}");
            assert_eq!(car["eps"]["temporary_faults"], 3, "{profile}: {car}");
            assert_eq!(car["eps"]["dropouts"], 1, "{profile}: {car}");
            // Each fault's 1 s hold withdraws about 100 requests at 100 Hz.
            let withheld = car["ecu"]["requests_withheld"].as_u64().unwrap();
            assert!(
                (250..=400).contains(&withheld),
                "{profile}: {withheld} requests withheld"
            );
        }
        let _ = std::fs::remove_dir_all(&dir);
    }
}

#[test]
fn soak_interrupted_by_sigint_says_so_judges_what_ran_exits_non_zero() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let dir = std::env::temp_dir().join(format!("steerplant-soak-int-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    // A 30 s soak of two faults: the CRC burst's window (8 s + 2 s settle + 2 s period) is
    // complete by 12.25 s; the cut at 12.2 s is still in its window at the SIGINT (14 s).
    let child = Command::new(env!("CARGO_BIN_EXE_steerplant"))
        .args([
            "soak",
            "--duration",
            "30s",
            "--faults",
            "crc@8s,cut100ms@12.2s",
            "--settle",
            "2s",
        ])
        .arg("--out")
        .arg(&dir)
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .expect("spawning steerplant soak");
    std::thread::sleep(Duration::from_secs(14));
    let sent = Command::new("kill")
        .args(["-INT", &child.id().to_string()])
        .status()
        .unwrap();
    assert!(sent.success());
    let t = Instant::now();
    let out = child.wait_with_output().unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    println!("{stdout}\n{stderr}");
    assert!(t.elapsed() < Duration::from_secs(20), "slow to stop");
    assert_eq!(out.status.code(), Some(130), "exit status");
    // Console, soak.json, report.md/html/json.
    assert!(
        stdout.contains("soak: INTERRUPTED after"),
        "console verdict:\n{stdout}"
    );
    assert!(!stdout.contains("PASS after"), "{stdout}");
    assert!(stderr.contains("INTERRUPTED (exit status 130)"), "{stderr}");
    let j: Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("soak.json")).unwrap()).unwrap();
    assert_eq!(j["verdict"], "INTERRUPTED");
    assert_eq!(j["soak"]["interrupted"], true);
    let elapsed = j["soak"]["elapsed_s"].as_f64().unwrap();
    assert!((12.5..20.0).contains(&elapsed), "elapsed {elapsed} s");
    // Judged: the CRC burst whose window completed, and only it.
    let faults = j["faults"].as_array().unwrap();
    assert_eq!(faults.len(), 1, "{faults:?}");
    assert_eq!(faults[0]["kind"], "crc");
    assert_eq!(faults[0]["detected"], true);
    let inv = |name: &str| -> Value {
        j["invariants"]
            .as_array()
            .unwrap()
            .iter()
            .find(|i| i["name"] == name)
            .unwrap_or_else(|| panic!("no invariant `{name}`"))
            .clone()
    };
    // The totals are not judged with the cut still in its window; the schedule line says
    // what did not run; whole-run invariants are judged over what ran.
    let counted = inv("every injected fault counted exactly");
    assert!(counted["pass"].is_null(), "{counted}");
    assert!(
        counted["figure"]
            .as_str()
            .unwrap()
            .starts_with("not judged: cut100ms injected at 12.2 s still in its window"),
        "{counted}"
    );
    let all = inv("every scheduled fault injected and judged");
    assert!(all["pass"].is_null());
    let fig = all["figure"].as_str().unwrap();
    assert!(
        fig.starts_with("INTERRUPTED at ")
            && fig.contains(
                "1 of 2 scheduled faults judged, 1 in their window not judged, 0 not injected"
            ),
        "{fig}"
    );
    assert_eq!(inv("every injected fault detected")["pass"], true);
    assert_eq!(inv("zero allocations in the RT threads")["pass"], true);
    for f in ["report.md", "report.html"] {
        let text = std::fs::read_to_string(dir.join(f)).unwrap();
        assert!(text.contains("Verdict: INTERRUPTED"), "{f}");
        assert!(!text.contains("Verdict: PASS"), "{f}");
    }
    let report: Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("report.json")).unwrap()).unwrap();
    assert_eq!(report["verdict"], "INTERRUPTED");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn soak_with_the_epas_loop_made_slower_fails_its_compute_verdict() {
    // A real regression, made on purpose: 150 us more per EPAS tick (wall time spun inside the
    // tick, so every tick's compute is at least that). With CI's 100 us budget the compute
    // verdict must fail, and only the latency verdicts may: the plant still works.
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let dir = std::env::temp_dir().join(format!("steerplant-soak-slow-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let out = Command::new(env!("CARGO_BIN_EXE_steerplant"))
        .args([
            "soak",
            "--duration",
            "12s",
            "--faults",
            "none",
            "--baseline",
            "0",
        ])
        .args(["--test-slow-epas-us", "150"])
        .args(["--set", "runtime.epas_compute_budget_us=100"])
        .args(["--set", "runtime.allowed_compute_overruns=3"])
        // A shared machine misses a few deadlines; the limit is raised knowingly, far below
        // what a stalled loop misses.
        .args(["--set", "runtime.epas_allowed_deadline_misses=1000"])
        .args(["--set", "runtime.chassis_allowed_deadline_misses=100"])
        .arg("--out")
        .arg(&dir)
        .output()
        .expect("running steerplant soak");
    let stdout = String::from_utf8_lossy(&out.stdout);
    println!("{stdout}\n{}", String::from_utf8_lossy(&out.stderr));
    assert_eq!(out.status.code(), Some(1), "exit status");
    // --baseline 0: no cyclictest runs, and none is announced.
    assert!(!stdout.contains("soak: cyclictest beside"), "{stdout}");
    let j: Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("soak.json")).unwrap()).unwrap();
    assert_eq!(j["verdict"], "FAIL");
    let failed: Vec<&str> = j["invariants"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|i| i["pass"] == false)
        .map(|i| i["name"].as_str().unwrap())
        .collect();
    assert!(
        failed.contains(&"compute time within budget"),
        "failed: {failed:?}"
    );
    assert!(
        failed
            .iter()
            .all(|n| n.contains("within budget") || n.contains("caused by compute")),
        "only the compute verdicts may fail: {failed:?}"
    );
    let p999_ns = j["epas"]["compute_ns"]["p999"].as_f64().unwrap();
    assert!(p999_ns >= 150e3, "EPAS compute p99.9 {p999_ns} ns");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn soak_without_sched_fifo_rights_fails_naming_every_real_time_thread_in_every_incarnation() {
    // Root with CAP_SYS_NICE dropped and RLIMIT_RTPRIO 0 (files stay accessible), one chassis
    // kill: the EPAS loop, the CAN link thread and both chassis incarnations run SCHED_OTHER.
    let mut missing = test_support::missing_root();
    missing.extend(test_support::missing_commands(&["setpriv"]));
    if !test_support::prerequisites(
        "soak_without_sched_fifo_rights_fails_naming_every_real_time_thread_in_every_incarnation",
        &missing,
        "run the tests as root; setpriv is in util-linux",
    ) {
        return;
    }
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let dir = std::env::temp_dir().join(format!("steerplant-soak-nofifo-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let cmd = format!(
        "ulimit -r 0; exec {} soak --duration 16s --faults chassis300ms@9s --settle 2s \
         --baseline 0 --status-every 60s --out {}",
        env!("CARGO_BIN_EXE_steerplant"),
        dir.display()
    );
    let out = Command::new("setpriv")
        .args(["--bounding-set", "-sys_nice", "--inh-caps", "-sys_nice"])
        .args(["sh", "-c", &cmd])
        .output()
        .expect("running steerplant soak under setpriv");
    let stdout = String::from_utf8_lossy(&out.stdout);
    println!("{stdout}\n{}", String::from_utf8_lossy(&out.stderr));
    assert_eq!(out.status.code(), Some(1), "exit status");
    let j: Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("soak.json")).unwrap()).unwrap();
    assert_eq!(j["verdict"], "FAIL");
    assert_eq!(j["chassis"]["incarnations"], 2);
    let failed = |name: &str| -> String {
        let i = j["invariants"]
            .as_array()
            .unwrap()
            .iter()
            .find(|i| i["name"] == name)
            .unwrap_or_else(|| panic!("no invariant `{name}` in {:#}", j["invariants"]));
        assert_eq!(i["pass"], false, "{i}");
        i["figure"].as_str().unwrap().to_string()
    };
    let epas = failed("epas ran at SCHED_FIFO 80 on core 0");
    assert!(
        epas.starts_with("the epas loop did not run real-time"),
        "{epas}"
    );
    let link = failed("CAN link ran at SCHED_FIFO 75 on core 0");
    assert!(
        link.starts_with("the CAN link thread did not run real-time: it ran SCHED_OTHER"),
        "{link}"
    );
    let chassis = failed("chassis ran at SCHED_FIFO 70 on core 1");
    assert!(
        chassis.ends_with("(2 of 2 chassis incarnations)"),
        "{chassis}"
    );
    assert!(stdout.contains(&link), "{link} not on stdout");
    // platform.json beside the logs: the machine, and every real-time thread as it started.
    let facts: Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("platform.json")).unwrap()).unwrap();
    assert!(
        facts["start_time"].as_str().unwrap().contains('T'),
        "{facts}"
    );
    let threads: Vec<(&str, bool)> = facts["threads"]
        .as_array()
        .unwrap()
        .iter()
        .map(|t| {
            (
                t[0].as_str().unwrap(),
                t[1]["sched_fifo"].as_bool().unwrap(),
            )
        })
        .collect();
    assert_eq!(
        threads,
        [
            ("CAN link", false),
            ("epas", false),
            ("chassis", false),
            ("chassis-2", false)
        ]
    );
    // The report judges the same threads from the same file.
    let report: Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("report.json")).unwrap()).unwrap();
    assert_eq!(report["verdict"], "FAIL");
    let reasons = report["reasons"].to_string();
    assert!(
        reasons.contains("the CAN link thread did not run real-time"),
        "{reasons}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}
