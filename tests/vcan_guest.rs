//! The real SocketCAN test: boots Debian's kernel in qemu (TCG; KVM guests hang on these
//! hosts) with an initramfs built by tools/vcan-guest/build.sh, creates vcan0 and runs the
//! guest-side checks (tests/vcan_check.rs), whose results come back on the serial console.
//!
//! Prerequisites: `.ci/vcan-deps.sh` (qemu-system-x86, busybox-static, can-utils, the
//! unpacked kernel image in $STEERPLANT_VCAN_DIR or /var/cache/steerplant-vcan). Missing
//! prerequisites skip the test with a loud message on stderr; with `CI` set they fail it.
//!
//! To run more binaries in the guest (e.g. `steerplant run --can vcan0` and
//! `steerplant drive`), build a [`Guest`] with `.bin(path)` for each binary and a `.script`
//! that runs them and prints `VCAN-CHECK <name> PASS|FAIL <detail>` lines.

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};

fn workspace() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .expect("workspace root")
        .to_path_buf()
}

fn in_ci() -> bool {
    std::env::var("CI").is_ok_and(|v| !v.is_empty() && v != "0" && v != "false")
}

fn kernel_dir() -> PathBuf {
    let base = std::env::var_os("STEERPLANT_VCAN_DIR")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from("/var/cache/steerplant-vcan"));
    base.join("current")
}

fn which(cmd: &str) -> Option<PathBuf> {
    std::env::var_os("PATH").and_then(|p| {
        std::env::split_paths(&p)
            .map(|d| d.join(cmd))
            .find(|c| c.is_file())
    })
}

/// What is missing to run the guest, if anything.
fn missing_prerequisites() -> Vec<String> {
    let mut missing = Vec::new();
    for cmd in [
        "qemu-system-x86_64",
        "cansend",
        "candump",
        "cpio",
        "modinfo",
    ] {
        if which(cmd).is_none() && !Path::new("/sbin").join(cmd).is_file() {
            missing.push(format!("{cmd} not in PATH"));
        }
    }
    if !Path::new("/bin/busybox").is_file() && which("busybox").is_none() {
        missing.push("busybox (busybox-static) not installed".into());
    }
    let boot = kernel_dir().join("boot");
    let has_kernel = std::fs::read_dir(&boot)
        .map(|d| {
            d.flatten()
                .any(|e| e.file_name().to_string_lossy().starts_with("vmlinuz-"))
        })
        .unwrap_or(false);
    if !has_kernel {
        missing.push(format!(
            "no Debian kernel image unpacked in {}",
            boot.display()
        ));
    }
    missing
}

/// Skips (outside CI) or fails (in CI) when prerequisites are missing. True = go on.
fn prerequisites_or_skip(test: &str) -> bool {
    let missing = missing_prerequisites();
    if missing.is_empty() {
        return true;
    }
    let why = missing.join("; ");
    if in_ci() {
        panic!("{test}: prerequisites missing in CI (run .ci/vcan-deps.sh): {why}");
    }
    // Straight to fd 2, not eprintln!: the test harness captures eprintln! output of passing
    // tests, and a skipped test passes. This must be seen.
    let banner = format!(
        "\n################################################################\n\
         ## SKIPPED {test}: the real SocketCAN test did NOT run.\n\
         ## Missing: {why}\n\
         ## Install with: sudo bash .ci/vcan-deps.sh (with CI set, this fails)\n\
         ################################################################\n\n"
    );
    use std::io::Write;
    let _ = std::io::stderr().write_all(banner.as_bytes());
    false
}

/// A guest to boot: binaries, files and the script it runs once vcan0 is up.
pub struct Guest {
    name: String,
    bins: Vec<PathBuf>,
    files: Vec<(PathBuf, String)>,
    script: String,
    timeout: Duration,
}

/// What came back on the serial console.
pub struct GuestRun {
    /// Every console line.
    pub lines: Vec<String>,
    /// `VCAN-CHECK` results: (name, passed, detail).
    pub checks: Vec<(String, bool, String)>,
    /// Exit status of the guest's script, if reported.
    pub exit: Option<i32>,
    /// Host wall time from qemu start to "VCAN-GUEST ready".
    pub ready_after: Option<Duration>,
    /// Host wall time of the whole boot.
    pub total: Duration,
}

impl Guest {
    pub fn new(name: &str) -> Guest {
        Guest {
            name: name.into(),
            bins: Vec::new(),
            files: Vec::new(),
            script: String::new(),
            timeout: Duration::from_secs(300),
        }
    }

    /// A host binary for the guest's /bin (its shared libraries come along).
    pub fn bin(mut self, path: impl Into<PathBuf>) -> Guest {
        self.bins.push(path.into());
        self
    }

    /// A host file copied to `dest` in the guest.
    pub fn file(mut self, src: impl Into<PathBuf>, dest: &str) -> Guest {
        self.files.push((src.into(), dest.into()));
        self
    }

    /// The shell script (busybox sh) the guest runs after vcan0 is up.
    pub fn script(mut self, s: &str) -> Guest {
        self.script = s.into();
        self
    }

    /// Boots the guest and collects its console output.
    pub fn boot(&self) -> GuestRun {
        let dir = workspace()
            .join("target")
            .join("vcan-guest")
            .join(&self.name);
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).expect("guest dir");
        let script = dir.join("run.sh");
        std::fs::write(&script, format!("#!/bin/sh\n{}\n", self.script)).expect("script");

        let mut build = Command::new("bash");
        build
            .arg(workspace().join("tools/vcan-guest/build.sh"))
            .arg("--out")
            .arg(&dir)
            .arg("--kernel-dir")
            .arg(kernel_dir())
            .arg("--run")
            .arg(&script);
        for b in &self.bins {
            build.arg("--bin").arg(b);
        }
        for (src, dest) in &self.files {
            build.arg("--file").arg(format!("{}:{dest}", src.display()));
        }
        let out = build.output().expect("running build.sh");
        assert!(
            out.status.success(),
            "build.sh failed:\n{}{}",
            String::from_utf8_lossy(&out.stdout),
            String::from_utf8_lossy(&out.stderr)
        );
        eprint!("{}", String::from_utf8_lossy(&out.stdout));

        let start = Instant::now();
        let mut child = Command::new("qemu-system-x86_64")
            .args(["-accel", "tcg", "-cpu", "max", "-m", "512", "-smp", "1"])
            .args([
                "-nodefaults",
                "-no-user-config",
                "-display",
                "none",
                "-monitor",
                "none",
            ])
            .args(["-serial", "stdio", "-no-reboot"])
            .arg("-kernel")
            .arg(dir.join("vmlinuz"))
            .arg("-initrd")
            .arg(dir.join("initramfs.cpio.gz"))
            .args([
                "-append",
                "console=ttyS0 rdinit=/init panic=-1 quiet loglevel=3",
            ])
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .expect("starting qemu-system-x86_64");
        let stdout = child.stdout.take().expect("qemu stdout");
        let (tx, rx) = mpsc::channel::<String>();
        let reader = std::thread::spawn(move || {
            for line in BufReader::new(stdout).lines().map_while(Result::ok) {
                if tx.send(line).is_err() {
                    break;
                }
            }
        });
        let mut lines = Vec::new();
        let mut ready_after = None;
        let deadline = start + self.timeout;
        loop {
            let left = deadline.saturating_duration_since(Instant::now());
            match rx.recv_timeout(left.min(Duration::from_secs(1))) {
                Ok(l) => {
                    let l = l.trim_end_matches('\r').to_string();
                    if l.starts_with("VCAN-GUEST ready") {
                        ready_after = Some(start.elapsed());
                    }
                    eprintln!("guest| {l}");
                    lines.push(l);
                }
                Err(mpsc::RecvTimeoutError::Disconnected) => break,
                Err(mpsc::RecvTimeoutError::Timeout) => {
                    if Instant::now() >= deadline {
                        let _ = child.kill();
                        let _ = child.wait();
                        panic!(
                            "guest {} did not power off within {:?}; console:\n{}",
                            self.name,
                            self.timeout,
                            lines.join("\n")
                        );
                    }
                }
            }
        }
        let status = child.wait().expect("qemu exit");
        let _ = reader.join();
        let mut err = String::new();
        if let Some(mut e) = child.stderr.take() {
            use std::io::Read;
            let _ = e.read_to_string(&mut err);
        }
        let total = start.elapsed();
        std::fs::write(dir.join("console.log"), lines.join("\n")).ok();
        assert!(status.success(), "qemu failed ({status}): {err}");

        let mut checks = Vec::new();
        let mut exit = None;
        for l in &lines {
            if let Some(rest) = l.strip_prefix("VCAN-CHECK ") {
                let mut it = rest.splitn(3, ' ');
                let name = it.next().unwrap_or("").to_string();
                let verdict = it.next().unwrap_or("");
                let detail = it.next().unwrap_or("").to_string();
                checks.push((name, verdict == "PASS", detail));
            } else if let Some(rest) = l.strip_prefix("VCAN-GUEST exit ") {
                exit = rest.split_whitespace().next().and_then(|s| s.parse().ok());
            }
        }
        GuestRun {
            lines,
            checks,
            exit,
            ready_after,
            total,
        }
    }
}

#[test]
fn socketcan_in_a_qemu_guest() {
    if !prerequisites_or_skip("socketcan_in_a_qemu_guest") {
        return;
    }
    let run = Guest::new("io-can")
        .bin(env!("CARGO_BIN_EXE_vcan_check"))
        .script("vcan_check vcan0")
        .boot();
    eprintln!(
        "guest: ready after {:?}, powered off after {:?}",
        run.ready_after, run.total
    );
    let console = run.lines.join("\n");
    assert!(
        run.lines.iter().any(|l| l.starts_with("VCAN-GUEST ready")),
        "vcan0 was not created:\n{console}"
    );
    let want = [
        "roundtrip",
        "timestamps",
        "filter",
        "cansend",
        "candump",
        "link_lost",
    ];
    for name in want {
        match run.checks.iter().find(|(n, _, _)| n == name) {
            Some((_, true, _)) => {}
            Some((_, false, d)) => panic!("guest check {name} failed: {d}\n{console}"),
            None => panic!("guest check {name} did not report:\n{console}"),
        }
    }
    assert_eq!(run.exit, Some(0), "guest script exit status:\n{console}");
}
