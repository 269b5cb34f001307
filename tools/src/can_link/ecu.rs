//! The lane-keeping ECU of a car profile, played by the simulator emulator (`steerplant drive
//! --ecu PROFILE`, and `steerplant run --can loopback` with `can.profile`): the scenario's
//! external request goes out as the car's torque request (STEERING_LKA 0x2E4, LKAS11 0x340)
//! with the car's counter, checksum and rate, and the EPS's frames are read back as the car's
//! code reads them (io-can's [`EpsReader`]).
//!
//! As openpilot's controlsd does (`CC.latActive = ... and not CS.steerFaultTemporary and not
//! CS.steerFaultPermanent`), the ECU withdraws its request (request bit clear, zero torque)
//! while the EPS reports a steering fault, and asks again once the EPS reports it ready: a
//! temporary fault then clears after the EPS's hold.
//!
//! It also measures, once, from the first active request of at least [`STEP_NM`]: the time to
//! the first EPS frame that reports the torque applied, and the time until the EPS's angle
//! has moved [`MOVED_DEG`] (the torque-to-angle latency as the ECU sees it).

use io_can::profile::{CarProfile, EpsReader, EpsReport, EpsState, RequestEncoder};
use io_can::Frame;

/// The request that starts the latency measurement, Nm.
pub const STEP_NM: f64 = 0.1;
/// The EPS torque that counts as shown, Nm (above every profile's field step).
pub const SHOWN_NM: f64 = 0.02;
/// The angle change that counts as moved, deg.
pub const MOVED_DEG: f64 = 0.5;

/// What the ECU did and read.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct EcuStats {
    /// The profile's name.
    pub profile: &'static str,
    /// Request frames sent.
    pub requests_sent: u64,
    /// Of them with the request bit set.
    pub requests_active: u64,
    /// The largest |request| sent, Nm.
    pub request_max_nm: f64,
    /// Requests sent inactive because the EPS reported a steering fault.
    pub requests_withheld: u64,
    /// The EPS's frames as read.
    pub eps: EpsReport,
    /// First active request of at least [`STEP_NM`] -> first EPS frame reporting the torque, ns.
    pub request_to_eps_frame_ns: Option<u64>,
    /// The same request -> the EPS's angle moved [`MOVED_DEG`], ns.
    pub request_to_angle_ns: Option<u64>,
}

#[derive(Clone, Copy, Debug)]
struct Step {
    sent_ns: u64,
    sign: f64,
    angle_deg: f64,
}

/// The ECU; see the module documentation.
#[derive(Clone, Debug)]
pub struct Ecu {
    enc: RequestEncoder,
    reader: EpsReader,
    next_due_ns: u64,
    step: Option<Step>,
    stats: EcuStats,
}

impl Ecu {
    /// The ECU of `profile`.
    pub fn new(profile: &'static CarProfile) -> Result<Ecu, String> {
        Ok(Ecu {
            enc: RequestEncoder::new(profile)?,
            reader: EpsReader::new(profile)?,
            next_due_ns: 0,
            step: None,
            stats: EcuStats {
                profile: profile.name,
                ..EcuStats::default()
            },
        })
    }

    /// The ids of the EPS's frames (for a receive filter).
    pub fn eps_ids(&self) -> Vec<(u32, bool)> {
        self.reader.ids().map(|id| (id, false)).collect()
    }

    /// The request frame due at `now_ns`, if one is: `request` = (Nm, request bit). Keeps the
    /// car's period on the caller's grid.
    pub fn due(&mut self, request: (f64, bool), now_ns: u64) -> Option<Frame> {
        let period = self.enc.period_ns();
        if now_ns + period / 4 < self.next_due_ns {
            return None;
        }
        self.next_due_ns = (self.next_due_ns + period).max(now_ns + period / 2);
        let faulted = self.reader.report().state.is_some_and(EpsState::is_fault);
        let (nm, active) = if faulted { (0.0, false) } else { request };
        self.stats.requests_withheld += u64::from(faulted && request.1);
        let f = self.enc.encode_nm(nm, active);
        let s = &mut self.stats;
        s.requests_sent += 1;
        s.requests_active += u64::from(active);
        s.request_max_nm = s.request_max_nm.max(nm.abs());
        if self.step.is_none() && active && nm.abs() >= STEP_NM {
            self.step = Some(Step {
                sent_ns: now_ns,
                sign: nm.signum(),
                angle_deg: self.reader.report().angle_deg,
            });
        }
        Some(f)
    }

    /// The request that disengages the ECU (request bit clear, zero torque): sent last, so the
    /// EPS does not take the ECU's silence for a dropout.
    pub fn disengage(&mut self) -> Frame {
        self.stats.requests_sent += 1;
        self.enc.encode_nm(0.0, false)
    }

    /// Skips `n` values of the request counter (fault injection).
    pub fn skip_counter(&mut self, n: u8) {
        self.enc.skip(n);
    }

    /// Breaks `f`'s checksum (fault injection); false when the profile's request has none.
    pub fn corrupt_checksum(&self, f: &mut Frame) -> bool {
        self.enc.corrupt_checksum(f)
    }

    /// Reads a received frame at `rx_ns`; returns whether it was one of the EPS's.
    pub fn on_frame(&mut self, f: &Frame, rx_ns: u64) -> bool {
        if !self.reader.on_frame(f) {
            return false;
        }
        let r = *self.reader.report();
        if let Some(step) = self.step {
            let after = rx_ns.saturating_sub(step.sent_ns);
            if self.stats.request_to_eps_frame_ns.is_none()
                && r.eps_torque_nm * step.sign >= SHOWN_NM
            {
                self.stats.request_to_eps_frame_ns = Some(after);
            }
            if self.stats.request_to_angle_ns.is_none()
                && (r.angle_deg - step.angle_deg) * step.sign >= MOVED_DEG
            {
                self.stats.request_to_angle_ns = Some(after);
            }
        }
        true
    }

    /// What the ECU did and read so far.
    pub fn stats(&self) -> EcuStats {
        EcuStats {
            eps: *self.reader.report(),
            ..self.stats
        }
    }
}

impl EcuStats {
    /// One line for the terminal.
    pub fn text(&self) -> String {
        let e = &self.eps;
        let ms =
            |v: Option<u64>| v.map_or("-".to_string(), |v| format!("{:.1} ms", v as f64 / 1e6));
        format!(
            "ecu {}: requests sent {} ({} active, max {:.2} Nm, {} withheld at an EPS fault); \
             EPS frames {} (dlc {} checksum {} counter errors {}), state {:?} (seen {:#06b}), EPS \
             torque {:+.2} Nm (min {:+.2}, max {:+.2}), angle {:+.2} deg ({:+.2}..{:+.2}), \
             override frames {}; request -> EPS frame {}, -> angle moved {MOVED_DEG} deg {}",
            self.profile,
            self.requests_sent,
            self.requests_active,
            self.request_max_nm,
            self.requests_withheld,
            e.frames,
            e.dlc_errors,
            e.checksum_errors,
            e.counter_errors,
            e.state,
            e.states_seen,
            e.eps_torque_nm,
            e.eps_torque_min_nm,
            e.eps_torque_max_nm,
            e.angle_deg,
            e.angle_min_deg,
            e.angle_max_deg,
            e.override_frames,
            ms(self.request_to_eps_frame_ns),
            ms(self.request_to_angle_ns),
        )
    }

    /// The JSON object of `drive --json` (and `run --json`'s `can.ecu`).
    pub fn json(&self) -> serde_json::Value {
        let e = &self.eps;
        let ms = |v: Option<u64>| v.map(|v| v as f64 / 1e6);
        serde_json::json!({
            "profile": self.profile,
            "requests_sent": self.requests_sent,
            "requests_active": self.requests_active,
            "request_max_nm": self.request_max_nm,
            "requests_withheld": self.requests_withheld,
            "eps_frames": e.frames,
            "eps_frames_per_message": e.per_message,
            "eps_dlc_errors": e.dlc_errors,
            "eps_checksum_errors": e.checksum_errors,
            "eps_counter_errors": e.counter_errors,
            "eps_state": e.state.map(|s| format!("{s:?}")),
            "eps_states_seen": e.states_seen,
            "eps_torque_nm": e.eps_torque_nm,
            "eps_torque_min_nm": e.eps_torque_min_nm,
            "eps_torque_max_nm": e.eps_torque_max_nm,
            "eps_angle_deg": e.angle_deg,
            "eps_angle_min_deg": e.angle_min_deg,
            "eps_angle_max_deg": e.angle_max_deg,
            "eps_driver_torque_nm": e.driver_torque_nm,
            "eps_override_frames": e.override_frames,
            "request_to_eps_frame_ms": ms(self.request_to_eps_frame_ns),
            "request_to_angle_moved_ms": ms(self.request_to_angle_ns),
        })
    }
}
