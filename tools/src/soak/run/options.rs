//! What a soak is asked to do ([`SoakOptions`]) and what it produced ([`SoakOutcome`]).

use crate::soak::invariants::{self, Tolerance};
use crate::soak::schedule::{FaultSchedule, Timing};
use std::path::PathBuf;
use std::time::Duration;

/// How a soak runs.
#[derive(Debug, Clone)]
pub struct SoakOptions {
    /// Length of the run.
    pub duration: Duration,
    /// The faults.
    pub schedule: FaultSchedule,
    /// Windows of the recovery check.
    pub timing: Timing,
    /// How close the SWA must come back.
    pub tolerance: Tolerance,
    /// Output directory (soak.json, hlogs, report).
    pub out: PathBuf,
    /// `loopback` or a SocketCAN interface.
    pub can: String,
    /// Period of the status line.
    pub status_every: Duration,
    /// cyclictest beside the EPAS loop through the soak (`false`: not run).
    pub baseline: bool,
    /// Allowed VmRSS growth after the warm-up, KiB.
    pub rss_tolerance_kib: u64,
    /// Amplitude of the driver's sine torque, Nm.
    pub amplitude_nm: f64,
    /// Vehicle speed, km/h.
    pub speed_kmh: f64,
    /// `can.profile`: the simulator plays the car's lane-keeping ECU too.
    pub ecu: Option<&'static io_can::profile::CarProfile>,
    /// The ECU's constant lane-keeping request, handwheel Nm.
    pub lane_keep_nm: f64,
    /// The command line, for the logs' comments.
    pub command: String,
    /// Test knob: the EPAS loop made slower by this much per tick (see
    /// [`rt_core::runtime::LoopSpec::extra_compute_ns`]); 0 in a real soak.
    pub test_slow_epas: Duration,
}

/// What a soak produced.
#[derive(Debug, Clone)]
pub struct SoakOutcome {
    pub invariants: Vec<invariants::Invariant>,
    /// Every judged invariant passed (an interrupted soak may pass what ran).
    pub pass: bool,
    /// Stopped by SIGINT/SIGTERM before its end: never a PASS.
    pub interrupted: bool,
    pub json: PathBuf,
}
