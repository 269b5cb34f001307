//! The chassis slot with an imported FMU (`runtime.chassis = "fmu:PATH"`).
//!
//! - The exported steerplant_chassis.fmu (FMI 2.0 and 3.0) in the slot reproduces the native
//!   chassis bit for bit: offline `cosim::run` CS-3 on the sine (every EPAS and chassis value
//!   of every 1 ms sample), and the RT plant (SWA and rack velocity of every EPAS step of a
//!   2 s run without stale steps, retried at most 3 times on a noisy VM). Also printed: the FMU
//!   step time against the native step, and allocations across the FMU calls.
//! - A chassis FMU nobody here wrote: PythonFMU (PyPI) builds an FMI 2.0 rack spring/damper
//!   (`tie_rod_force = K x + C v`) from tests/rack_spring.py; in the slot its output is the
//!   formula; its NaN output and its failed doStep are stale steps (NonFinite, then Failed
//!   and no further calls). One whose initialisation fails is refused naming the call and
//!   freed without fmi2Terminate. In worker processes (`fmu:`) its segfault and its hang are
//!   stale steps and a fresh worker takes over; `steerplant run` with one that crashes after
//!   20 steps reports the restarts and the latched fault (summary, --json, verdict, report);
//!   `steerplant soak` with one whose force jumps beyond the chassis' physical bound fails,
//!   naming the model fault.
//! - Refusals name what is wrong: missing variable, Model Exchange only, no x86-64 Linux
//!   binary, wrong causality, unreadable archive.

use io_fmi::import::archive::Archive;
use io_fmi::import::{ArchiveLimits, FmuChassis};
use io_fmi::package::ZipWriter;
use rt_core::chassis::slot::{ChassisModel, SlotInput, StepFault};
use rt_core::config::PlantConfig;
use rt_core::cosim::{self, Coupling};
use rt_core::runtime::alloc::{self, CountingAllocator};
use rt_core::runtime::plant::{run_plant, step_recorder, PlantRunOptions, PlantSetup};
use rt_core::scenario::Scenario;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::Mutex;
use std::time::{Duration, Instant};
use test_support::ScratchDir;

#[global_allocator]
static ALLOC: CountingAllocator = CountingAllocator;

/// RT runs share two cores: one at a time.
static SERIAL: Mutex<()> = Mutex::new(());

const DT2: f64 = 10_000_f64 * 1e-6;

fn export(dir: &Path, fmi: &str) -> PathBuf {
    let out = dir.join(format!("fmi{fmi}"));
    let o = Command::new(env!("CARGO_BIN_EXE_steerplant"))
        .args(["fmu", "export", "--fmi", fmi, "--out"])
        .arg(&out)
        .output()
        .expect("running steerplant fmu export");
    assert!(
        o.status.success(),
        "fmu export failed: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    out.join("steerplant_chassis.fmu")
}

/// The worker processes of `fmu:` chassis are this build's steerplant (a test binary does
/// not serve the worker command).
fn use_steerplant_workers() {
    io_fmi::import::isolated::set_worker_executable(env!("CARGO_BIN_EXE_steerplant").into());
}

#[test]
fn exported_chassis_fmu_in_the_slot_is_bit_exact_offline() {
    let dir = ScratchDir::new("slot-offline");
    let config = PlantConfig::embedded_default();
    let sine = Scenario::resolve("sine").unwrap();
    let case = cosim::case_by_name("CS-3").unwrap();
    let native = cosim::run(&config, &sine, &case);
    assert!(!native.diverged);
    for fmi in ["2", "3"] {
        let path = export(dir.path(), fmi);
        let model = FmuChassis::load(&path, DT2).unwrap();
        assert_eq!(
            model.info().fmi_version,
            if fmi == "2" { "2.0" } else { "3.0" }
        );
        let fmu = cosim::run_with_chassis(&config, &sine, &case, model).unwrap();
        assert_eq!(fmu.stale_chassis_steps, 0);
        assert_eq!(fmu.samples.len(), native.samples.len());
        for (k, (a, b)) in native.samples.iter().zip(&fmu.samples).enumerate() {
            let pairs = [
                ("swa", a.epas.swa, b.epas.swa),
                ("rack velocity", a.epas.rack_velocity, b.epas.rack_velocity),
                ("rack position", a.epas.rack_position, b.epas.rack_position),
                ("F_rod seen", a.tie_rod_force_seen, b.tie_rod_force_seen),
                ("F_rod", a.chassis.tie_rod_force, b.chassis.tie_rod_force),
                ("yaw rate", a.chassis.yaw_rate, b.chassis.yaw_rate),
                ("vy", a.chassis.lateral_velocity, b.chassis.lateral_velocity),
                (
                    "ay",
                    a.chassis.lateral_acceleration,
                    b.chassis.lateral_acceleration,
                ),
            ];
            for (name, x, y) in pairs {
                assert_eq!(
                    x.to_bits(),
                    y.to_bits(),
                    "FMI {fmi}: {name} differs at sample {k}: native {x} FMU {y}"
                );
            }
        }
        // The power-bond energy differs: the native chassis evaluates the force at the step's
        // start after anchoring, an FMU gives its previous output (bounded, not equal).
        eprintln!(
            "FMI {fmi}: bit-exact over {} samples; energy residual native {:.6e} J, FMU {:.6e} J",
            native.samples.len(),
            native.energy_residual,
            fmu.energy_residual
        );
        step_cost_and_allocations(&config, &path, fmi);
    }
}

/// Prints the FMU's step time against the native chassis' (no assert: a shared VM) and
/// checks that the importer's side of the FMU calls allocates nothing on the calling thread.
fn step_cost_and_allocations(config: &PlantConfig, path: &Path, fmi: &str) {
    const N: u32 = 2000;
    let input = |k: u32| SlotInput {
        rack_velocity: 0.01 * (k as f64 * 0.01).sin(),
        rack_position: 0.002 * (k as f64 * 0.01).cos(),
        vehicle_speed: 22.0,
        road_friction: 1.0,
    };
    let mut native = rt_core::chassis::factory::native_model(config);
    let mut fmu = FmuChassis::load(path, DT2).unwrap();
    let t = Instant::now();
    for k in 0..N {
        native.step(&input(k), DT2).unwrap();
    }
    let native_us = t.elapsed().as_secs_f64() * 1e6 / N as f64;
    // SAFETY: mallinfo2 only reads the allocator's statistics.
    let heap_before = unsafe { libc::mallinfo2() };
    let allocs_before = alloc::thread_allocations();
    let t = Instant::now();
    for k in 0..N {
        fmu.step(&input(k), DT2).unwrap();
    }
    let fmu_us = t.elapsed().as_secs_f64() * 1e6 / N as f64;
    let allocs = alloc::thread_allocations() - allocs_before;
    let heap_after = unsafe { libc::mallinfo2() };
    eprintln!(
        "FMI {fmi}: step {fmu_us:.2} us (FMU) vs {native_us:.2} us (native), mean of {N}; longest \
         FMU doStep {:.1} us; allocations through this process's allocator across {N} FMU steps: \
         {allocs}; malloc heap in use {} -> {} bytes (the FMU library's own allocator)",
        fmu.max_step_ns as f64 / 1e3,
        heap_before.uordblks,
        heap_after.uordblks
    );
    assert!(alloc::is_installed());
    assert_eq!(allocs, 0, "the importer allocates in a step");
    // In real time a doStep over the deadline is a stale step; the FMU itself went on.
    fmu.set_step_deadline(Some(0));
    assert_eq!(fmu.step(&input(N), DT2), Err(StepFault::Overran));
    fmu.set_step_deadline(None);
    assert!(fmu.step(&input(N + 1), DT2).is_ok());
}

#[test]
fn exported_chassis_fmu_in_the_rt_slot_is_bit_exact() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let dir = ScratchDir::new("slot-rt");
    let sine = Scenario::resolve("sine").unwrap();
    let case = cosim::case_by_name("CS-3").unwrap();
    let offline = cosim::run(&PlantConfig::embedded_default(), &sine, &case);
    use_steerplant_workers();
    for (fmi, placement) in [
        ("2", "fmu-inproc"),
        ("3", "fmu-inproc"),
        ("2", "fmu"),
        ("3", "fmu"),
    ] {
        let path = export(dir.path(), fmi);
        let mut last = String::new();
        let mut passed = false;
        for attempt in 1..=3 {
            let mut config = PlantConfig::embedded_default();
            config.runtime.chassis = format!("{placement}:{}", path.display());
            let mut setup = PlantSetup::new(config, sine.clone());
            setup.coupling = Coupling::ZeroOrderHold;
            setup.bus_prefix = format!(
                "sp-test-{}-slot{fmi}{placement}-{attempt}",
                std::process::id()
            );
            setup.chassis_factory = io_fmi::import::chassis_factory_rt();
            let mut opts = PlantRunOptions::new(setup, Duration::from_secs(2));
            let (obs, rx) = step_recorder(10_000);
            opts.observer = Some(obs);
            let r = run_plant(opts).expect("plant run with the FMU chassis");
            let rec = rx.recv_timeout(Duration::from_secs(5)).unwrap();
            let e = r.epas_plant.unwrap();
            let c = r.chassis_plant.unwrap();
            // The exported FMU never fails a step; one over its deadline is the platform's.
            assert_eq!(c.failed_steps + c.non_finite_steps, 0, "FMI {fmi}: {c:?}");
            eprintln!(
                "FMI {fmi} {placement} attempt {attempt}: {} EPAS steps, chassis compute p50/p99.9/max {:?} ns, \
                 RT allocations {}",
                rec.len(),
                r.chassis.as_ref().map(|l| {
                    let p = l.report.compute_percentiles();
                    (p.p50, p.p999, p.max)
                }),
                r.rt_allocations
            );
            assert_eq!(r.rt_allocations, 0, "FMI {fmi}: RT allocations");
            // A missed deadline that cost a fresh chassis value changes the trajectory
            // legitimately: retry. (Late EPAS ticks catch their model steps up exactly.)
            if e.stale_chassis_steps > 0 || c.lost_steps > 0 || c.overran_steps > 0 {
                last = format!(
                    "stale {} lost {} overran {} catch-up {}",
                    e.stale_chassis_steps, c.lost_steps, c.overran_steps, e.catch_up_steps
                );
                continue;
            }
            assert!(rec.len() >= 1900, "FMI {fmi}: only {} steps", rec.len());
            for &(stamp, swa, v) in &rec {
                let s = &offline.samples[stamp as usize];
                assert_eq!(swa, s.epas.swa.to_bits(), "FMI {fmi}: SWA at step {stamp}");
                assert_eq!(
                    v,
                    s.epas.rack_velocity.to_bits(),
                    "FMI {fmi}: rack velocity at step {stamp}"
                );
            }
            passed = true;
            break;
        }
        assert!(passed, "FMI {fmi}: no clean RT run in 3 attempts ({last})");
    }
}

const RACK_SPRING: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/rack_spring.py");
/// The spring and damper of tests/rack_spring.py, N/m and N s/m.
const K: f64 = 20000.0;
const C: f64 = 1500.0;

fn pythonfmu_missing() -> Vec<String> {
    let ok = Command::new("python3")
        .args(["-c", "import pythonfmu"])
        .output()
        .is_ok_and(|o| o.status.success());
    if ok {
        Vec::new()
    } else {
        vec!["python3 -c 'import pythonfmu' failed".into()]
    }
}

/// The shared libpython of the `python3` that has PythonFMU.
fn libpython() -> PathBuf {
    let o = Command::new("python3")
        .args([
            "-c",
            "import sysconfig as s; print(s.get_config_var('LIBDIR') + '/' + s.get_config_var('LDLIBRARY'))",
        ])
        .output()
        .unwrap();
    PathBuf::from(String::from_utf8_lossy(&o.stdout).trim())
}

#[test]
fn a_pythonfmu_chassis_fills_the_slot() {
    if !test_support::prerequisites(
        "a_pythonfmu_chassis_fills_the_slot",
        &pythonfmu_missing(),
        "python3 -m pip install pythonfmu==0.7.0",
    ) {
        return;
    }
    let dir = ScratchDir::new("slot-pythonfmu");
    pythonfmu_build(Path::new(RACK_SPRING), dir.path());
    let path = dir.path().join("RackSpring.fmu");
    // PythonFMU's binary embeds the interpreter without linking libpython: a host that is not
    // Python itself must have it loaded (globally) first.
    let libpython = libpython();
    let c_lib = std::ffi::CString::new(libpython.as_os_str().as_encoded_bytes()).unwrap();
    // SAFETY: a valid C string; the library stays loaded for the process.
    let h = unsafe { libc::dlopen(c_lib.as_ptr(), libc::RTLD_NOW | libc::RTLD_GLOBAL) };
    assert!(!h.is_null(), "cannot load {}", libpython.display());
    let mut fmu = FmuChassis::load(&path, DT2).unwrap();
    assert_eq!(fmu.info().fmi_version, "2.0");
    assert_eq!(fmu.info().model_name, "RackSpring");
    for k in 0..50 {
        let x = 0.004 * (k as f64 * 0.3).sin();
        let v = 0.05 * (k as f64 * 0.3).cos();
        let step = fmu
            .step(
                &SlotInput {
                    rack_velocity: v,
                    rack_position: x,
                    vehicle_speed: 20.0,
                    road_friction: 1.0,
                },
                DT2,
            )
            .unwrap_or_else(|e| panic!("step {k}: {e:?}"));
        let expected = K * x + C * v;
        assert!(
            (step.output.tie_rod_force - expected).abs() <= 1e-12 * expected.abs().max(1.0),
            "step {k}: {} N, formula {expected} N",
            step.output.tie_rod_force
        );
        // Outputs the FMU does not have are zero.
        assert_eq!(step.output.yaw_rate, 0.0);
    }
    let t = Instant::now();
    for _ in 0..200 {
        let input = SlotInput {
            rack_velocity: 0.01,
            rack_position: 0.001,
            vehicle_speed: 20.0,
            road_friction: 1.0,
        };
        fmu.step(&input, DT2).unwrap();
    }
    eprintln!(
        "PythonFMU rack spring: {:.1} us per step (mean of 200; longest doStep {:.1} us)",
        t.elapsed().as_secs_f64() * 1e6 / 200.0,
        fmu.max_step_ns as f64 / 1e3
    );
    let bad = |speed: f64| SlotInput {
        rack_velocity: 0.0,
        rack_position: 0.0,
        vehicle_speed: speed,
        road_friction: 1.0,
    };
    // A NaN output: a stale step, the FMU goes on.
    assert_eq!(fmu.step(&bad(-1.0), DT2), Err(StepFault::NonFinite));
    assert!(fmu.step(&bad(20.0), DT2).is_ok());
    // A failed doStep: stale, and the instance is not called again.
    assert_eq!(fmu.step(&bad(2000.0), DT2), Err(StepFault::Failed));
    assert_eq!(fmu.step(&bad(20.0), DT2), Err(StepFault::Failed));

    // The same FMU through the CLI: `sim --chassis fmu:...` runs and names it.
    let o = Command::new(env!("CARGO_BIN_EXE_steerplant"))
        .env("LD_PRELOAD", &libpython)
        .args(["sim", "--case", "CS-3", "--out"])
        .arg(dir.path().join("sim"))
        .arg("--chassis")
        .arg(format!("fmu:{}", path.display()))
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(
        o.status.success(),
        "{stdout}{}",
        String::from_utf8_lossy(&o.stderr)
    );
    assert!(stdout.contains("fmu `RackSpring` (FMI 2.0"), "{stdout}");

    isolated_workers_contain_crashes_and_hangs(&path, &libpython);
    a_run_reports_restarts_and_the_latched_fault(dir.path(), &libpython);
    a_soak_with_a_diverging_chassis_fails_naming_the_model_fault(dir.path(), &libpython);

    // An FMU whose initialisation fails is refused naming the call, and is freed without
    // fmi2Terminate (FMI 2.0 allows it only once initialised).
    let marker = dir.path().join("terminate-called");
    let script = dir.path().join("fails_init.py");
    std::fs::write(&script, fails_init_script(&marker)).unwrap();
    pythonfmu_build(&script, dir.path());
    let e = refusal(&dir.path().join("FailsInit.fmu"));
    assert!(
        e.contains("fmi2ExitInitializationMode returned status"),
        "{e}"
    );
    assert!(
        !marker.exists(),
        "fmi2Terminate was called after a failed initialisation"
    );
}

/// The rack spring in worker processes (`fmu:`): a segfault and a doStep that never returns
/// are stale steps, the worker is killed within the timeout and a fresh one takes over (the
/// plant process lives on); three failures within the window latch the chassis off.
fn isolated_workers_contain_crashes_and_hangs(path: &Path, libpython: &Path) {
    use io_fmi::import::isolated::{IsolatedChassis, STEP_TIMEOUT_PERIODS};
    use_steerplant_workers();
    // The workers embed Python like the test process: libpython preloaded (set before any
    // worker starts; only spawn reads it).
    // SAFETY: the tests of this binary that spawn processes do not read LD_PRELOAD.
    unsafe { std::env::set_var("LD_PRELOAD", libpython) };
    // A 100 ms period (a 300 ms step timeout), not the chassis' 10 ms: what is judged is
    // containment, and a Python worker's first steps on a loaded machine can take tens of ms.
    let period_ns = 100_000_000;
    let mut c = IsolatedChassis::start(path, DT2, Some((0, -1, period_ns))).unwrap();
    let input = |speed: f64| SlotInput {
        rack_velocity: 0.01,
        rack_position: 0.001,
        vehicle_speed: speed,
        road_friction: 1.0,
    };
    let ok = c.step(&input(20.0), DT2).unwrap();
    assert!((ok.output.tie_rod_force - (K * 0.001 + C * 0.01)).abs() < 1e-9);
    let back_within = |c: &mut IsolatedChassis| {
        let t = Instant::now();
        loop {
            match c.step(&input(20.0), DT2) {
                Ok(_) => return t.elapsed(),
                Err(StepFault::Failed) if t.elapsed() < Duration::from_secs(30) => {
                    std::thread::sleep(Duration::from_millis(10))
                }
                other => panic!("no fresh worker: {other:?}"),
            }
        }
    };
    // A segfault in doStep: this process lives on.
    assert_eq!(c.step(&input(4000.0), DT2), Err(StepFault::Failed));
    let back = back_within(&mut c);
    assert_eq!(c.restarts(), 1);
    // A doStep that never returns: killed after the timeout.
    let t = Instant::now();
    assert_eq!(c.step(&input(3000.0), DT2), Err(StepFault::Overran));
    let waited = t.elapsed();
    assert!(
        waited >= Duration::from_nanos(STEP_TIMEOUT_PERIODS * period_ns),
        "gave up after {waited:?}"
    );
    back_within(&mut c);
    assert_eq!(c.restarts(), 2);
    eprintln!(
        "isolated chassis FMU: back {back:?} after a crash, a hung step given up after {waited:?}"
    );
    // The third failure within the window latches the chassis off.
    assert_eq!(c.step(&input(4000.0), DT2), Err(StepFault::Failed));
    assert!(c.latched());
    std::thread::sleep(Duration::from_millis(200));
    assert_eq!(c.step(&input(20.0), DT2), Err(StepFault::Failed));
    assert_eq!(c.restarts(), 2);
}

/// Builds the PythonFMU `script` into `dir` (PyPI pythonfmu).
fn pythonfmu_build(script: &Path, dir: &Path) {
    let o = Command::new("python3")
        .args(["-m", "pythonfmu", "build", "-f"])
        .arg(script)
        .arg("-d")
        .arg(dir)
        .output()
        .expect("running pythonfmu");
    assert!(
        o.status.success(),
        "pythonfmu build failed: {}{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    );
}

/// The rack spring as the FMU `class` whose doStep first runs `step_prefix` (Python lines
/// indented for the method body), built into `dir`; its path.
fn rack_spring_variant(dir: &Path, class: &str, step_prefix: &str) -> PathBuf {
    const DO_STEP: &str = "    def do_step(self, current_time, step_size):\n";
    let spring = std::fs::read_to_string(RACK_SPRING).unwrap();
    let script = dir.join(format!("{class}.py"));
    std::fs::write(
        &script,
        spring
            .replace("class RackSpring", &format!("class {class}"))
            .replace(DO_STEP, &format!("{DO_STEP}{step_prefix}")),
    )
    .unwrap();
    pythonfmu_build(&script, dir);
    dir.join(format!("{class}.fmu"))
}

/// `steerplant soak --chassis fmu:` with a chassis FMU whose tie-rod force jumps to 1e7 N
/// (finite, beyond the chassis' physical bound) at its 301st step, 3 s in: the model-fault
/// watchdog latches, and the soak's verdict is FAIL naming the step and the value (a soak of
/// a diverged model is never a PASS).
fn a_soak_with_a_diverging_chassis_fails_naming_the_model_fault(dir: &Path, libpython: &Path) {
    use rt_core::runtime::verdict::CHASSIS_MODEL_FAULT_RULE;
    let fmu = rack_spring_variant(
        dir,
        "DivergingSpring",
        "        self.steps = getattr(self, \"steps\", 0) + 1\n\
         \x20       if self.steps > 300:\n\
         \x20           self.tie_rod_force = 1e7\n\
         \x20           return True\n",
    );
    let out = dir.join("diverging-soak");
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let o = Command::new(env!("CARGO_BIN_EXE_steerplant"))
        .env("LD_PRELOAD", libpython)
        .args([
            "soak",
            "--duration",
            "14s",
            "--faults",
            "none",
            "--baseline",
            "0",
        ])
        // A Python worker's steps are slow: the compute budget is not what is judged here.
        .args(["--set", "runtime.chassis_compute_budget_us=5000"])
        .arg("--chassis")
        .arg(format!("fmu:{}", fmu.display()))
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&o.stdout);
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(1), "{stdout}{stderr}");
    assert!(!stdout.contains("PASS after"), "{stdout}");
    let j: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("soak.json")).unwrap()).unwrap();
    assert_eq!(j["verdict"], "FAIL");
    let rule = j["invariants"]
        .as_array()
        .unwrap()
        .iter()
        .find(|i| i["name"] == CHASSIS_MODEL_FAULT_RULE)
        .unwrap_or_else(|| panic!("no `{CHASSIS_MODEL_FAULT_RULE}` in {}", j["invariants"]));
    assert_eq!(rule["pass"], false, "{rule}");
    let figure = rule["figure"].as_str().unwrap();
    // The 301st step of the worker (later, had the supervisor replaced it).
    let step: u64 = figure
        .split("model fault at step ")
        .nth(1)
        .and_then(|r| r.split(':').next())
        .and_then(|n| n.parse().ok())
        .unwrap_or_else(|| panic!("no step in {figure}"));
    assert!(step >= 301, "{figure}");
    assert!(figure.contains("tie_rod_force_n = 10000000.0"), "{figure}");
    assert!(stderr.contains(CHASSIS_MODEL_FAULT_RULE), "{stderr}");
}

/// `steerplant run --chassis fmu:` with a chassis FMU that segfaults after its 20th step (each
/// fresh worker again): the worker restarts and the latch after three failures within the
/// window are in the run's summary, its --json (`plant.chassis.supervision`), its verdict
/// (FAIL, one line naming the latch) and `steerplant report` of its directory.
fn a_run_reports_restarts_and_the_latched_fault(dir: &Path, libpython: &Path) {
    use rt_core::runtime::verdict::CHASSIS_SUPERVISION_RULE;
    let fmu = rack_spring_variant(
        dir,
        "CrashingSpring",
        "        self.steps = getattr(self, \"steps\", 0) + 1\n\
         \x20       if self.steps > 20:\n\
         \x20           os.kill(os.getpid(), signal.SIGSEGV)\n",
    );
    let (out, json) = (dir.join("crash-run"), dir.join("crash-run.json"));
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let o = Command::new(env!("CARGO_BIN_EXE_steerplant"))
        .env("LD_PRELOAD", libpython)
        // Three workers of 20 steps each latch it within ~1 s of the start when their spares
        // load in time; 8 s leave a loaded machine room to load them (no timing is asserted).
        .args(["run", "--quiet", "--duration", "8s", "--baseline", "0"])
        .arg("--bus-prefix")
        .arg(format!("sp-supervision-{}", std::process::id()))
        .arg("--chassis")
        .arg(format!("fmu:{}", fmu.display()))
        .arg("--out")
        .arg(&out)
        .arg("--json")
        .arg(&json)
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&o.stdout);
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "{stdout}{stderr}");
    let j: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    let sup = &j["plant"]["chassis"]["supervision"];
    assert_eq!(sup["restarts"], 2, "{sup}\n{stdout}{stderr}");
    assert_eq!(sup["latched"]["failures"], 3, "{sup}");
    assert!(sup["latched"]["chassis_step"].as_u64() > Some(20), "{sup}");
    assert_eq!(j["verdict"]["held"], false);
    let reasons: Vec<&str> = j["verdict"]["reasons"]
        .as_array()
        .unwrap()
        .iter()
        .filter_map(|r| r.as_str())
        .filter(|r| r.contains("latched off"))
        .collect();
    assert_eq!(reasons.len(), 1, "{}", j["verdict"]);
    assert!(
        reasons[0].contains("3 failures within 10 s") && !reasons[0].contains('\n'),
        "{}",
        reasons[0]
    );
    let summary_line = format!("FAIL {CHASSIS_SUPERVISION_RULE}: latched off");
    assert!(
        stdout.contains(&summary_line),
        "`{summary_line}` missing:\n{stdout}"
    );
    let o = Command::new(env!("CARGO_BIN_EXE_steerplant"))
        .arg("report")
        .arg(&out)
        .output()
        .unwrap();
    let report = String::from_utf8_lossy(&o.stdout);
    assert!(
        o.status.success(),
        "{report}{}",
        String::from_utf8_lossy(&o.stderr)
    );
    assert!(
        report.contains(&format!("FAIL  {CHASSIS_SUPERVISION_RULE}: latched off")),
        "{report}"
    );
    assert!(report.contains("2 worker restart(s)"), "{report}");
}

/// tests/rack_spring.py's slave renamed `FailsInit`, whose exit from initialisation fails and
/// whose `terminate` leaves a marker file at `marker`.
fn fails_init_script(marker: &Path) -> String {
    let spring = std::fs::read_to_string(RACK_SPRING).unwrap();
    let renamed = spring.replace(
        "class RackSpring(Fmi2Slave):",
        "class FailsInit(Fmi2Slave):",
    );
    assert_ne!(
        renamed, spring,
        "tests/rack_spring.py no longer defines RackSpring"
    );
    format!(
        "{renamed}\n\
         \x20   def exit_initialization_mode(self):\n\
         \x20       raise RuntimeError(\"refusing to initialise\")\n\n\
         \x20   def terminate(self):\n\
         \x20       open({:?}, \"w\").close()\n",
        marker.display().to_string()
    )
}

/// The exported FMU's archive with `edit` applied to its entries.
fn edited_fmu(
    src: &Path,
    dst: &Path,
    edit: impl Fn(&str, Vec<u8>) -> Option<(String, Vec<u8>)>,
) -> PathBuf {
    let mut archive = Archive::open(src, ArchiveLimits::default()).unwrap();
    let mut zip = ZipWriter::default();
    for (i, name) in archive.names().to_vec().into_iter().enumerate() {
        let content = archive.read(i).unwrap();
        if let Some((name, content)) = edit(&name, content) {
            zip.add(&name, &content, name.ends_with(".so")).unwrap();
        }
    }
    std::fs::write(dst, zip.finish().unwrap()).unwrap();
    dst.to_path_buf()
}

fn edit_xml(f: impl Fn(String) -> String) -> impl Fn(&str, Vec<u8>) -> Option<(String, Vec<u8>)> {
    move |name, content| {
        if name == "modelDescription.xml" {
            let xml = String::from_utf8(content).unwrap();
            Some((name.into(), f(xml).into_bytes()))
        } else {
            Some((name.into(), content))
        }
    }
}

fn refusal(path: &Path) -> String {
    match FmuChassis::load(path, DT2) {
        Ok(_) => panic!("{} was accepted", path.display()),
        Err(e) => e,
    }
}

#[test]
fn wrong_fmus_are_refused_naming_what_is_wrong() {
    let dir = ScratchDir::new("slot-refusals");
    for fmi in ["2", "3"] {
        let good = export(dir.path(), fmi);
        let out = |n: &str| dir.path().join(format!("{n}-{fmi}.fmu"));

        let p = edited_fmu(
            &good,
            &out("missing"),
            edit_xml(|x| x.replace("name=\"tie_rod_force\"", "name=\"rod_force\"")),
        );
        let e = refusal(&p);
        assert!(e.contains("no variable `tie_rod_force`"), "{e}");

        let p = edited_fmu(
            &good,
            &out("me-only"),
            edit_xml(|x| x.replace("<CoSimulation ", "<ModelExchange ")),
        );
        let e = refusal(&p);
        assert!(
            e.contains("no Co-Simulation interface") && e.contains("ModelExchange"),
            "{e}"
        );

        let p = edited_fmu(&good, &out("platform"), |name, content| {
            let moved = name
                .replace("binaries/linux64/", "binaries/darwin64/")
                .replace("binaries/x86_64-linux/", "binaries/aarch64-darwin/");
            Some((moved, content))
        });
        let e = refusal(&p);
        assert!(
            e.contains("no binary for x86-64 Linux") && e.contains("darwin"),
            "{e}"
        );

        let p = edited_fmu(
            &good,
            &out("causality"),
            edit_xml(|x| {
                x.lines()
                    .map(|l| {
                        if l.contains("name=\"rack_velocity\"") {
                            l.replace("causality=\"input\"", "causality=\"local\"")
                        } else {
                            l.to_string()
                        }
                    })
                    .collect::<Vec<_>>()
                    .join("\n")
            }),
        );
        let e = refusal(&p);
        assert!(
            e.contains("`rack_velocity` has causality `local`") && e.contains("`input`"),
            "{e}"
        );
    }
    let junk = dir.path().join("junk.fmu");
    std::fs::write(&junk, b"not a zip").unwrap();
    let e = refusal(&junk);
    assert!(e.contains("not a readable FMU archive"), "{e}");
    let e = refusal(&dir.path().join("absent.fmu"));
    assert!(e.contains("cannot read FMU"), "{e}");
}

#[test]
fn offline_commands_refuse_the_can_provider() {
    for cmd in [&["sim"][..], &["paper"][..]] {
        let o = Command::new(env!("CARGO_BIN_EXE_steerplant"))
            .args(cmd)
            .args(["--chassis", "can", "--out"])
            .arg(std::env::temp_dir().join(format!("sp-slot-can-{}", std::process::id())))
            .output()
            .unwrap();
        let stderr = String::from_utf8_lossy(&o.stderr);
        assert!(!o.status.success(), "{cmd:?} accepted --chassis can");
        assert!(
            stderr.contains("runs offline") && stderr.contains("`can`"),
            "{cmd:?}: {stderr}"
        );
    }
}
