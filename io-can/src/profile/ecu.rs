//! The lane-keeping ECU's side of a profile: [`RequestEncoder`] packs its torque request
//! frames (what `steerplant drive --ecu` sends, and what tests inject faults into);
//! [`EpsReader`] reads the EPS's frames back as the ECU's car code does (checksums, counters,
//! the applied torque, the state, the override bit). Neither allocates after `new`.

use super::{finite, CarProfile, CompiledMsg, EpsState, Role, MAX_PROFILE_OUTPUTS};
use crate::frame::Frame;

/// Packs a profile's torque request frames.
#[derive(Clone, Copy, Debug)]
pub struct RequestEncoder {
    profile: &'static CarProfile,
    msg: CompiledMsg,
    counter: u8,
}

impl RequestEncoder {
    /// The encoder of `profile`'s request message.
    pub fn new(profile: &'static CarProfile) -> Result<RequestEncoder, String> {
        Ok(RequestEncoder {
            profile,
            msg: CompiledMsg::new(&profile.request)?,
            counter: 0,
        })
    }

    /// The request's period, ns (the car's rate).
    pub fn period_ns(&self) -> u64 {
        self.msg.period_ns()
    }

    /// The next request frame for a handwheel torque of `nm`: the car's command units
    /// (rounded to the field's step), clamped to the car's maximum as its ECU does.
    pub fn encode_nm(&mut self, nm: f64, active: bool) -> Frame {
        let b = &self.profile.behaviour;
        let units = (finite(nm) / b.request_nm_per_unit)
            .round()
            .clamp(-b.max_request_units, b.max_request_units);
        self.encode(units, active)
    }

    /// The next request frame: `units` of torque command, the request bit `active`; the
    /// counter advances by one per frame.
    pub fn encode(&mut self, units: f64, active: bool) -> Frame {
        let mut f = Frame {
            id: self.msg.spec.id,
            extended: false,
            dlc: self.msg.spec.dlc,
            data: [0; 8],
        };
        for (role, desc) in &self.msg.sigs {
            let Some(d) = desc else { continue };
            match role {
                Role::TorqueRequest => {
                    d.encode(&mut f.data, finite(units));
                }
                Role::SteerRequest => d.set_raw_bits(&mut f.data, u64::from(active)),
                Role::Counter => d.set_raw_bits(&mut f.data, u64::from(self.counter)),
                Role::Constant(v) => {
                    d.encode(&mut f.data, *v);
                }
                _ => {}
            }
        }
        self.counter = self.counter.wrapping_add(1);
        if let Some(c) = self.msg.checksum {
            let sum = self.msg.spec.checksum.compute(&f);
            c.set_raw_bits(&mut f.data, u64::from(sum));
        }
        f
    }

    /// Reads a request frame back (an observer on the bus): (handwheel Nm, request bit), or
    /// `None` when it is not this request or its length or checksum is wrong.
    pub fn read(&self, f: &Frame) -> Option<(f64, bool)> {
        let m = &self.msg;
        if f.extended || f.id != m.spec.id || f.dlc != m.spec.dlc {
            return None;
        }
        if let Some(c) = m.checksum {
            if c.raw_bits(&f.data) != u64::from(m.spec.checksum.compute(f)) {
                return None;
            }
        }
        let units = m.signal(Role::TorqueRequest)?.decode(&f.data).value;
        let active = m.signal(Role::SteerRequest)?.raw_bits(&f.data) != 0;
        Some((units * self.profile.behaviour.request_nm_per_unit, active))
    }

    /// Skips `n` counter values (fault injection: a counter jump).
    pub fn skip(&mut self, n: u8) {
        self.counter = self.counter.wrapping_add(n);
    }

    /// Breaks `f`'s checksum (fault injection: the EPS must drop the frame). A profile
    /// without a checksum leaves the frame as it is and returns false.
    pub fn corrupt_checksum(&self, f: &mut Frame) -> bool {
        let Some(c) = self.msg.checksum else {
            return false;
        };
        let good = c.raw_bits(&f.data);
        c.set_raw_bits(&mut f.data, good ^ 1);
        true
    }
}

/// What the EPS's frames said so far, as the ECU reads them.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct EpsReport {
    /// EPS frames received (of the profile's outbound ids).
    pub frames: u64,
    /// Of them, per outbound message in the profile's order.
    pub per_message: [u64; MAX_PROFILE_OUTPUTS],
    /// Frames with a wrong length, a bad checksum, or a counter that did not advance by one.
    pub dlc_errors: u64,
    /// See `dlc_errors`.
    pub checksum_errors: u64,
    /// See `dlc_errors`.
    pub counter_errors: u64,
    /// The newest steering angle, deg (the finest angle field of the profile).
    pub angle_deg: f64,
    /// Its smallest and largest value so far, deg (0 until one arrived).
    pub angle_min_deg: f64,
    /// See `angle_min_deg`.
    pub angle_max_deg: f64,
    /// The lane-keeping torque the EPS reports applying, handwheel Nm.
    pub eps_torque_nm: f64,
    /// Its smallest and largest value so far, Nm (0 until one arrived).
    pub eps_torque_min_nm: f64,
    /// See `eps_torque_min_nm`.
    pub eps_torque_max_nm: f64,
    /// The driver torque the EPS reports, Nm.
    pub driver_torque_nm: f64,
    /// The override bit.
    pub driver_override: bool,
    /// Frames with the override bit set.
    pub override_frames: u64,
    /// The newest state, once a frame carrying it arrived.
    pub state: Option<EpsState>,
    /// Every state seen (bit = [`EpsState`] as u8).
    pub states_seen: u8,
}

/// Reads a profile's EPS frames.
#[derive(Clone, Debug)]
pub struct EpsReader {
    profile: &'static CarProfile,
    msgs: [Option<CompiledMsg>; MAX_PROFILE_OUTPUTS],
    last_counter: [Option<u64>; MAX_PROFILE_OUTPUTS],
    /// Angle resolution of each message's angle field (the finest one wins), deg.
    angle_step: [f64; MAX_PROFILE_OUTPUTS],
    finest_angle: f64,
    /// Whether an angle / an EPS torque arrived yet (their ranges start at the first one).
    angle_seen: bool,
    torque_seen: bool,
    report: EpsReport,
}

/// The range `(lo, hi)` widened to `v`; the range of `v` alone when nothing was `seen` yet.
fn widen(seen: bool, (lo, hi): (f64, f64), v: f64) -> (f64, f64) {
    if seen {
        (lo.min(v), hi.max(v))
    } else {
        (v, v)
    }
}

impl EpsReader {
    /// The reader of `profile`'s outbound messages.
    pub fn new(profile: &'static CarProfile) -> Result<EpsReader, String> {
        let mut msgs = [None; MAX_PROFILE_OUTPUTS];
        let mut angle_step = [f64::INFINITY; MAX_PROFILE_OUTPUTS];
        if profile.outputs.len() > MAX_PROFILE_OUTPUTS {
            return Err(format!(
                "profile {}: more than {MAX_PROFILE_OUTPUTS} outbound messages",
                profile.name
            ));
        }
        for (i, m) in profile.outputs.iter().enumerate() {
            let c = CompiledMsg::new(m)?;
            if let Some(d) = c.signal(Role::SteeringAngleDeg) {
                angle_step[i] = d.factor.abs();
            }
            msgs[i] = Some(c);
        }
        let finest_angle = angle_step.iter().copied().fold(f64::INFINITY, f64::min);
        Ok(EpsReader {
            profile,
            msgs,
            last_counter: [None; MAX_PROFILE_OUTPUTS],
            angle_step,
            finest_angle,
            angle_seen: false,
            torque_seen: false,
            report: EpsReport::default(),
        })
    }

    /// The profile.
    pub fn profile(&self) -> &'static CarProfile {
        self.profile
    }

    /// The outbound ids (for a receive filter).
    pub fn ids(&self) -> impl Iterator<Item = u32> + '_ {
        self.profile.outputs.iter().map(|m| m.id)
    }

    /// What was read so far.
    pub fn report(&self) -> &EpsReport {
        &self.report
    }

    /// Reads `f` if it is one of the EPS's frames; returns whether it was.
    pub fn on_frame(&mut self, f: &Frame) -> bool {
        if f.extended {
            return false;
        }
        let Some(i) = self.profile.outputs.iter().position(|m| m.id == f.id) else {
            return false;
        };
        let Some(m) = self.msgs[i] else { return false };
        let r = &mut self.report;
        r.frames += 1;
        r.per_message[i] += 1;
        if f.dlc != m.spec.dlc {
            r.dlc_errors += 1;
            return true;
        }
        if let Some(c) = m.checksum {
            if c.raw_bits(&f.data) != u64::from(m.spec.checksum.compute(f)) {
                r.checksum_errors += 1;
                return true;
            }
        }
        if let Some(c) = m.counter {
            let now = c.raw_bits(&f.data);
            let modulus = 1u64 << c.len;
            if self.last_counter[i].is_some_and(|last| (last + 1) % modulus != now) {
                r.counter_errors += 1;
            }
            self.last_counter[i] = Some(now);
        }
        self.read_signals(i, &m, f);
        true
    }

    fn read_signals(&mut self, i: usize, m: &CompiledMsg, f: &Frame) {
        let b = &self.profile.behaviour;
        let r = &mut self.report;
        let mut flags: Option<u8> = None;
        for (role, desc) in &m.sigs {
            let Some(d) = desc else { continue };
            let v = d.decode(&f.data).value;
            match *role {
                Role::SteeringAngleDeg if self.angle_step[i] <= self.finest_angle => {
                    (r.angle_min_deg, r.angle_max_deg) =
                        widen(self.angle_seen, (r.angle_min_deg, r.angle_max_deg), v);
                    self.angle_seen = true;
                    r.angle_deg = v;
                }
                Role::EpsTorque => {
                    let nm = v / b.eps_units_per_nm;
                    (r.eps_torque_min_nm, r.eps_torque_max_nm) = widen(
                        self.torque_seen,
                        (r.eps_torque_min_nm, r.eps_torque_max_nm),
                        nm,
                    );
                    self.torque_seen = true;
                    r.eps_torque_nm = nm;
                }
                Role::DriverTorque => r.driver_torque_nm = v / b.driver_units_per_nm,
                Role::DriverOverride => {
                    r.driver_override = v != 0.0;
                    r.override_frames += u64::from(r.driver_override);
                }
                Role::StateCode => {
                    let code = d.raw_bits(&f.data);
                    let state = b
                        .state_codes
                        .iter()
                        .position(|c| u64::from(*c) == code)
                        .map(state_of_index);
                    if let Some(s) = state {
                        r.state = Some(s);
                        r.states_seen |= 1 << s as u8;
                    }
                }
                Role::StateFlag(mask) => {
                    let set = d.raw_bits(&f.data) != 0;
                    *flags.get_or_insert(0) |= if set { mask } else { 0 };
                }
                _ => {}
            }
        }
        if let Some(flags) = flags {
            // The highest state whose flag is up (permanent over temporary over active).
            let s = (0..4u8)
                .rev()
                .find(|s| flags & (1 << s) != 0)
                .map_or(EpsState::Ready, |s| state_of_index(usize::from(s)));
            r.state = Some(s);
            r.states_seen |= 1 << s as u8;
        }
    }
}

fn state_of_index(i: usize) -> EpsState {
    match i {
        0 => EpsState::Ready,
        1 => EpsState::Active,
        2 => EpsState::TemporaryFault,
        _ => EpsState::PermanentFault,
    }
}
