//! Car EPS profiles: the plant on the bus as a production car's electric power steering.
//!
//! A profile is data, not a code path per car: the subset of the car's DBC the EPS speaks
//! (ids, lengths, rates, every signal's bits and scaling), what each signal carries (a
//! [`Role`]), the checksum and counter kinds, and the EPS's documented behaviour as numbers
//! ([`EpsBehaviour`]: torque scaling, maximum, ramp, fault rules, state codes). [`CarEps`]
//! runs any profile: it takes the lane-keeping ECU's torque request frames, turns them into
//! the handwheel torque request the plant's controller adds (its external / lane-keeping
//! path), and sends the EPS's frames (angle, rate, driver and EPS torque, state) at the car's
//! rates, beside the plant's own dialect on the same bus (the simulator keeps sending
//! DRIVER_TORQUE as the driver).
//!
//! The layouts are written from the public facts in opendbc (the DBC files named in each
//! profile); `io-can/tests/opendbc.rs` loads opendbc's own DBC and compares every signal.
//! Behaviours cite their source in the profile; where a number is an assumption it says so.
//!
//! After [`CarEps::new`] nothing allocates, locks or panics (the link thread is RT).

mod ecu;
pub mod hyundai;
pub mod toyota;

pub use ecu::{EpsReader, EpsReport, RequestEncoder};

use crate::codec::{ByteOrder, SignalDesc};
use crate::frame::Frame;

/// The profiles this build knows, by their `can.profile` name.
pub const PROFILES: [&CarProfile; 2] = [&toyota::TSS2, &hyundai::CLASSIC];

/// The profile named `name`, if any.
pub fn by_name(name: &str) -> Option<&'static CarProfile> {
    PROFILES.iter().copied().find(|p| p.name == name)
}

/// What a signal carries.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Role {
    /// Sent as zero, ignored on receipt (the car's field the plant has no value for).
    Unused,
    /// A constant physical value.
    Constant(f64),
    /// The frame's rolling counter (incremented per frame sent; checked on receipt).
    Counter,
    /// The frame's checksum (the message's [`Checksum`] kind).
    Checksum,
    /// Steering-wheel angle, deg, positive = left (counter-clockwise).
    SteeringAngleDeg,
    /// The angle in the coarse field's steps (Toyota STEER_ANGLE_SENSOR: 1.5 deg).
    SteeringAngleCoarseDeg,
    /// The remainder of the angle below the coarse step (Toyota STEER_FRACTION).
    SteeringAngleFractionDeg,
    /// Steering-wheel rate, deg/s, signed.
    SteeringRateDegS,
    /// Steering-wheel rate magnitude, deg/s (unsigned fields).
    SteeringRateAbsDegS,
    /// The simulator's driver torque in the car's units ([`EpsBehaviour::driver_units_per_nm`]).
    DriverTorque,
    /// The driver torque in Nm (a field the DBC scales to Nm itself).
    DriverTorqueNm,
    /// The torque the EPS applies for the lane-keeping request, car units
    /// ([`EpsBehaviour::eps_units_per_nm`]).
    EpsTorque,
    /// 1 while the driver torque is above the override threshold.
    DriverOverride,
    /// 1 while the angle sensor initialises (the plant's angle is known from the start: 0).
    AngleInitializing,
    /// The EPS state as the car's code ([`EpsBehaviour::state_codes`]).
    StateCode,
    /// 1 in the states whose bit is set (bit = [`EpsState`] as u8).
    StateFlag(u8),
    /// Inbound: the lane-keeping request bit.
    SteerRequest,
    /// Inbound: the torque command, car units.
    TorqueRequest,
}

/// One signal of a profile message: its DBC layout and what it carries.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SignalSpec {
    /// The DBC signal name.
    pub name: &'static str,
    /// DBC start bit (Intel: LSB; Motorola: MSB, DBC numbering).
    pub start_bit: u8,
    /// Length, bits.
    pub len: u8,
    /// Byte order.
    pub order: ByteOrder,
    /// Two's complement.
    pub signed: bool,
    /// physical = raw * factor + offset.
    pub factor: f64,
    /// physical = raw * factor + offset.
    pub offset: f64,
    /// What it carries.
    pub role: Role,
}

/// Shorthand for the profile tables: a Motorola (`@0`) signal.
pub(crate) const fn motorola(
    name: &'static str,
    start_bit: u8,
    len: u8,
    signed: bool,
    factor: f64,
    offset: f64,
    role: Role,
) -> SignalSpec {
    let order = ByteOrder::Motorola;
    SignalSpec {
        name,
        start_bit,
        len,
        order,
        signed,
        factor,
        offset,
        role,
    }
}

/// Shorthand for the profile tables: an Intel (`@1`) signal.
pub(crate) const fn intel(
    name: &'static str,
    start_bit: u8,
    len: u8,
    signed: bool,
    factor: f64,
    offset: f64,
    role: Role,
) -> SignalSpec {
    SignalSpec {
        order: ByteOrder::Intel,
        ..motorola(name, start_bit, len, signed, factor, offset, role)
    }
}

/// Shorthand for the profile tables: a message (`period_ms`: its send or expected period).
pub(crate) const fn message(
    name: &'static str,
    id: u32,
    dlc: u8,
    period_ms: f64,
    checksum: Checksum,
    signals: &'static [SignalSpec],
) -> MessageSpec {
    MessageSpec {
        name,
        id,
        dlc,
        period_ms,
        checksum,
        signals,
    }
}

/// How a message's checksum is computed.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Checksum {
    /// No checksum (or one whose scheme is not public: sent as zero, not checked).
    None,
    /// Toyota: the byte sum of the length, the id's bytes and every data byte before the
    /// last, modulo 256 (opendbc `toyota_checksum`, panda `toyota_compute_checksum`).
    ToyotaSum,
    /// Hyundai LKAS11, opendbc's default scheme ("as seen on 2018 Kia Stinger"): the sum of
    /// bytes 0..=5 and byte 7, modulo 256 (opendbc `hyundaican.create_lkas11`).
    HyundaiLkasSum,
}

impl Checksum {
    /// The checksum of `frame` (the checksum field's own bits are excluded by the schemes).
    pub fn compute(self, frame: &Frame) -> u8 {
        let d = frame.payload();
        match self {
            Checksum::None => 0,
            Checksum::ToyotaSum => {
                let mut s = d.len() as u32;
                let mut id = frame.id;
                while id != 0 {
                    s += id & 0xFF;
                    id >>= 8;
                }
                for b in &d[..d.len().saturating_sub(1)] {
                    s += u32::from(*b);
                }
                (s & 0xFF) as u8
            }
            Checksum::HyundaiLkasSum => {
                let mut s: u32 = d.iter().take(6).map(|b| u32::from(*b)).sum();
                s += u32::from(d.get(7).copied().unwrap_or(0));
                (s & 0xFF) as u8
            }
        }
    }
}

/// One message of a profile.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MessageSpec {
    /// The DBC message name.
    pub name: &'static str,
    /// Identifier (11 bit).
    pub id: u32,
    /// Data length, bytes.
    pub dlc: u8,
    /// Send (outbound) or expected (inbound) period, ms.
    pub period_ms: f64,
    /// Checksum kind.
    pub checksum: Checksum,
    /// The signals the plant reads or writes.
    pub signals: &'static [SignalSpec],
}

/// The EPS's states; the car reports each with its own code or flags.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
#[repr(u8)]
pub enum EpsState {
    /// Ready, no lane-keeping request.
    #[default]
    Ready = 0,
    /// Applying the lane-keeping request.
    Active = 1,
    /// Faulted, recovers (the car's temporary steering fault).
    TemporaryFault = 2,
    /// Faulted until restart (the car's permanent steering fault).
    PermanentFault = 3,
}

impl EpsState {
    /// A steering fault, temporary or permanent (the car's code withdraws its request).
    pub fn is_fault(self) -> bool {
        matches!(self, EpsState::TemporaryFault | EpsState::PermanentFault)
    }
}

/// A fault rule on the steering motion while the request is active.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum MotionLimit {
    /// |steering rate| at or above this, deg/s.
    RateDegS(f64),
    /// |steering angle| at or above this, deg.
    AngleDeg(f64),
}

/// The EPS's behaviour as numbers (each field's source is in the profile).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct EpsBehaviour {
    /// Handwheel Nm per unit of the torque command.
    pub request_nm_per_unit: f64,
    /// The largest command the EPS applies, units (larger ones are clamped).
    pub max_request_units: f64,
    /// The EPS's own slew of the applied torque, units/s.
    pub slew_units_per_s: f64,
    /// Driver-torque field units per Nm.
    pub driver_units_per_nm: f64,
    /// EPS-torque field units per Nm of applied lane-keeping torque.
    pub eps_units_per_nm: f64,
    /// Driver torque above which the EPS reports override, units.
    pub override_units: f64,
    /// The request faults when the motion is beyond this limit for more than
    /// `motion_fault_frames` consecutive active request frames.
    pub motion_limit: MotionLimit,
    /// See `motion_limit`.
    pub motion_fault_frames: u32,
    /// A driver torque above this (units) for more than `driver_fault_frames` consecutive
    /// active request frames faults permanently; `None`: no such rule.
    pub driver_fault_units: Option<f64>,
    /// See `driver_fault_units`.
    pub driver_fault_frames: u32,
    /// An active request with no frame for this many request periods faults (dropout).
    pub dropout_periods: f64,
    /// A temporary fault holds at least this long, ms, then clears at an inactive request.
    pub temporary_fault_hold_ms: f64,
    /// The code sent for each [`EpsState`] by a [`Role::StateCode`] field.
    pub state_codes: [u8; 4],
}

/// A car's EPS on the bus.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CarProfile {
    /// The `can.profile` name.
    pub name: &'static str,
    /// Which car, and where the facts come from.
    pub description: &'static str,
    /// The opendbc DBC the layouts come from (for the comparison test).
    pub opendbc_dbc: &'static str,
    /// The lane-keeping ECU's torque request (inbound).
    pub request: MessageSpec,
    /// The EPS's frames (outbound).
    pub outputs: &'static [MessageSpec],
    /// The EPS's behaviour.
    pub behaviour: EpsBehaviour,
}

impl CarProfile {
    /// The largest handwheel torque this EPS applies, Nm.
    pub fn max_torque_nm(&self) -> f64 {
        self.behaviour.max_request_units * self.behaviour.request_nm_per_unit
    }
    /// The EPS's ramp, Nm/s.
    pub fn slew_nm_per_s(&self) -> f64 {
        self.behaviour.slew_units_per_s * self.behaviour.request_nm_per_unit
    }
    /// Every id the profile uses (request first).
    pub fn ids(&self) -> impl Iterator<Item = u32> + '_ {
        std::iter::once(self.request.id).chain(self.outputs.iter().map(|m| m.id))
    }
}

/// Most outbound messages a profile may have.
pub const MAX_PROFILE_OUTPUTS: usize = 4;
/// Most signals a profile message may have.
const MAX_SIGNALS: usize = 16;

#[derive(Clone, Copy, Debug)]
pub(crate) struct CompiledMsg {
    spec: MessageSpec,
    sigs: [(Role, Option<SignalDesc>); MAX_SIGNALS],
    counter: Option<SignalDesc>,
    checksum: Option<SignalDesc>,
}

impl CompiledMsg {
    fn new(spec: &MessageSpec) -> Result<CompiledMsg, String> {
        if spec.signals.len() > MAX_SIGNALS {
            return Err(format!("{}: more than {MAX_SIGNALS} signals", spec.name));
        }
        if !(spec.period_ms.is_finite() && spec.period_ms > 0.0) {
            return Err(format!("{}: period {} ms", spec.name, spec.period_ms));
        }
        let mut sigs = [(Role::Unused, None); MAX_SIGNALS];
        let (mut counter, mut checksum) = (None, None);
        for (slot, s) in sigs.iter_mut().zip(spec.signals) {
            let d = SignalDesc::new(
                u32::from(s.start_bit),
                u32::from(s.len),
                s.order,
                s.signed,
                s.factor,
                s.offset,
                0.0,
                0.0,
                spec.dlc,
            )
            .map_err(|e| format!("{}.{}: {e}", spec.name, s.name))?;
            match s.role {
                Role::Counter => counter = Some(d),
                Role::Checksum => checksum = Some(d),
                _ => {}
            }
            *slot = (s.role, Some(d));
        }
        Ok(CompiledMsg {
            spec: *spec,
            sigs,
            counter,
            checksum,
        })
    }

    fn signal(&self, role: Role) -> Option<SignalDesc> {
        self.sigs.iter().find(|(r, _)| *r == role).and_then(|s| s.1)
    }

    fn period_ns(&self) -> u64 {
        (self.spec.period_ms * 1e6) as u64
    }
}

/// Why a request frame was not used.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum RequestReject {
    /// Wrong data length.
    Dlc,
    /// Checksum mismatch.
    Checksum,
}

/// Counters of a running [`CarEps`].
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize))]
pub struct CarEpsStats {
    /// Request frames seen.
    pub request_frames: u64,
    /// Request frames with a bad checksum (dropped).
    pub checksum_errors: u64,
    /// Request frames whose counter did not advance by one.
    pub counter_errors: u64,
    /// Request frames with a wrong length (dropped).
    pub dlc_errors: u64,
    /// Active requests that stopped arriving.
    pub dropouts: u64,
    /// Transitions into the temporary fault.
    pub temporary_faults: u64,
    /// Transitions into the permanent fault.
    pub permanent_faults: u64,
    /// Transitions into a fault (temporary or permanent) per cause, indexed by
    /// [`FaultCause::index`].
    pub faults_by_cause: [u64; FaultCause::ALL.len()],
    /// Frames produced.
    pub tx_frames: u64,
}

/// What a car EPS did over a run: its counters, its state at the end and why it last faulted.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct CarEpsSummary {
    /// The profile's name.
    pub profile: &'static str,
    /// The counters.
    pub stats: CarEpsStats,
    /// The state at the end.
    pub state: EpsState,
    /// Why it last faulted (`None`: never).
    pub last_fault: Option<FaultCause>,
}

impl CarEpsSummary {
    /// One line for a summary table.
    pub fn text(&self) -> String {
        let s = &self.stats;
        format!(
            "car EPS {}: request frames {} (checksum errors {}, counter errors {}, dlc errors \
             {}), dropouts {}, temporary faults {}, permanent faults {}, state at the end \
             {:?}, last fault {}; EPS frames sent {}",
            self.profile,
            s.request_frames,
            s.checksum_errors,
            s.counter_errors,
            s.dlc_errors,
            s.dropouts,
            s.temporary_faults,
            s.permanent_faults,
            self.state,
            self.last_fault
                .map_or("none".to_string(), |c| format!("{c:?}")),
            s.tx_frames
        )
    }
}

/// Why the EPS last faulted.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum FaultCause {
    /// The steering moved beyond the motion limit under an active request.
    Motion,
    /// A request frame failed its checksum.
    Checksum,
    /// A request frame's counter jumped or repeated.
    Counter,
    /// A request frame had the wrong length.
    Dlc,
    /// The active request stopped arriving.
    Dropout,
    /// The driver held a large torque against the request.
    DriverTorque,
}

impl FaultCause {
    /// Every cause, in [`FaultCause::index`] order.
    pub const ALL: [FaultCause; 6] = [
        FaultCause::Motion,
        FaultCause::Checksum,
        FaultCause::Counter,
        FaultCause::Dlc,
        FaultCause::Dropout,
        FaultCause::DriverTorque,
    ];

    /// Its place in [`FaultCause::ALL`] (and in [`CarEpsStats::faults_by_cause`]).
    pub fn index(self) -> usize {
        self as usize
    }

    /// What it means, in words.
    pub fn words(self) -> &'static str {
        match self {
            FaultCause::Motion => {
                "the steering motion (its rate or angle limit under an active request)"
            }
            FaultCause::Checksum => "a request's checksum",
            FaultCause::Counter => "a request's counter",
            FaultCause::Dlc => "a request's length",
            FaultCause::Dropout => "the requests stopping (dropout)",
            FaultCause::DriverTorque => "the driver's torque held against the request",
        }
    }
}

/// The plant values a car EPS reports, sampled after each EPAS tick.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct EpsInputs {
    /// Steering-wheel angle, rad, positive = left.
    pub swa_rad: f64,
    /// Steering-wheel rate, rad/s.
    pub swa_rate_rad_s: f64,
    /// The simulator's driver torque, Nm.
    pub driver_torque_nm: f64,
}

/// A car's EPS: request frames in, handwheel torque request out, EPS frames out.
#[derive(Clone, Debug)]
pub struct CarEps {
    profile: &'static CarProfile,
    request: CompiledMsg,
    outputs: [Option<CompiledMsg>; MAX_PROFILE_OUTPUTS],
    next_due_ns: [u64; MAX_PROFILE_OUTPUTS],
    counters: [u8; MAX_PROFILE_OUTPUTS],
    state: EpsState,
    cause: Option<FaultCause>,
    fault_since_ns: u64,
    last_request_ns: Option<u64>,
    last_counter: Option<u64>,
    request_active: bool,
    request_units: f64,
    applied_units: f64,
    last_step_ns: Option<u64>,
    motion_frames: u32,
    driver_frames: u32,
    plant: EpsInputs,
    stats: CarEpsStats,
    last_applied_request_rx_ns: u64,
}

impl CarEps {
    /// Compiles `profile` (the only allocation-free failure point is here).
    pub fn new(profile: &'static CarProfile) -> Result<CarEps, String> {
        if profile.outputs.len() > MAX_PROFILE_OUTPUTS {
            return Err(format!(
                "profile {}: more than {MAX_PROFILE_OUTPUTS} outbound messages",
                profile.name
            ));
        }
        let request = CompiledMsg::new(&profile.request)?;
        if request.signal(Role::TorqueRequest).is_none()
            || request.signal(Role::SteerRequest).is_none()
        {
            return Err(format!(
                "profile {}: {} needs a torque and a request-bit signal",
                profile.name, profile.request.name
            ));
        }
        let mut outputs = [None; MAX_PROFILE_OUTPUTS];
        for (slot, m) in outputs.iter_mut().zip(profile.outputs) {
            *slot = Some(CompiledMsg::new(m)?);
        }
        Ok(CarEps {
            profile,
            request,
            outputs,
            next_due_ns: [0; MAX_PROFILE_OUTPUTS],
            counters: [0; MAX_PROFILE_OUTPUTS],
            state: EpsState::Ready,
            cause: None,
            fault_since_ns: 0,
            last_request_ns: None,
            last_counter: None,
            request_active: false,
            request_units: 0.0,
            applied_units: 0.0,
            last_step_ns: None,
            motion_frames: 0,
            driver_frames: 0,
            plant: EpsInputs::default(),
            stats: CarEpsStats::default(),
            last_applied_request_rx_ns: 0,
        })
    }

    /// The profile.
    pub fn profile(&self) -> &'static CarProfile {
        self.profile
    }

    /// Whether `id` is one of the profile's inbound ids (the request).
    pub fn handles(&self, id: u32, extended: bool) -> bool {
        !extended && id == self.profile.request.id
    }

    /// The EPS state.
    pub fn state(&self) -> EpsState {
        self.state
    }

    /// Why the EPS last faulted.
    pub fn fault_cause(&self) -> Option<FaultCause> {
        self.cause
    }

    /// Counters.
    pub fn stats(&self) -> &CarEpsStats {
        &self.stats
    }

    /// Its counters, state and last fault cause.
    pub fn summary(&self) -> CarEpsSummary {
        CarEpsSummary {
            profile: self.profile.name,
            stats: self.stats,
            state: self.state,
            last_fault: self.cause,
        }
    }

    /// The receive time of the newest request frame the applied torque reflects.
    pub fn last_request_rx_ns(&self) -> u64 {
        self.last_applied_request_rx_ns
    }

    fn fault(&mut self, now_ns: u64, permanent: bool, cause: FaultCause) {
        if self.state == EpsState::PermanentFault {
            return;
        }
        if permanent {
            self.stats.permanent_faults += 1;
            self.stats.faults_by_cause[cause.index()] += 1;
            self.state = EpsState::PermanentFault;
        } else {
            if self.state != EpsState::TemporaryFault {
                self.stats.temporary_faults += 1;
                self.stats.faults_by_cause[cause.index()] += 1;
            }
            self.state = EpsState::TemporaryFault;
        }
        self.cause = Some(cause);
        self.fault_since_ns = now_ns;
        self.motion_frames = 0;
        self.driver_frames = 0;
    }

    /// A request frame (already known to carry the request id) received at `now_ns`.
    pub fn on_frame(&mut self, f: &Frame, now_ns: u64) -> Result<(), RequestReject> {
        self.stats.request_frames += 1;
        let engaged = self.state == EpsState::Active;
        if f.dlc != self.request.spec.dlc {
            self.stats.dlc_errors += 1;
            if engaged {
                self.fault(now_ns, false, FaultCause::Dlc);
            }
            return Err(RequestReject::Dlc);
        }
        if let Some(c) = self.request.checksum {
            let want = self.request.spec.checksum.compute(f);
            if c.raw_bits(&f.data) != u64::from(want) {
                self.stats.checksum_errors += 1;
                if engaged {
                    self.fault(now_ns, false, FaultCause::Checksum);
                }
                return Err(RequestReject::Checksum);
            }
        }
        let b = &self.profile.behaviour;
        let req_sig = self.request.signal(Role::SteerRequest);
        let active = req_sig.is_some_and(|s| s.raw_bits(&f.data) != 0);
        let units = self
            .request
            .signal(Role::TorqueRequest)
            .map_or(0.0, |s| s.decode(&f.data).value);
        if let Some(c) = self.request.counter {
            let now_c = c.raw_bits(&f.data);
            let modulus = 1u64 << c.len;
            let jumped = self
                .last_counter
                .is_some_and(|last| (last + 1) % modulus != now_c);
            self.last_counter = Some(now_c);
            if jumped {
                self.stats.counter_errors += 1;
                if engaged || active {
                    // The EPS distrusts a stream that skips or repeats (assumption: one bad
                    // counter is enough; opendbc's parser tolerates up to 5 in its own reader).
                    self.fault(now_ns, false, FaultCause::Counter);
                }
            }
        }
        self.last_request_ns = Some(now_ns);
        self.request_active = active;
        self.request_units = if units.is_finite() { units } else { 0.0 };
        match self.state {
            EpsState::Ready if active => self.state = EpsState::Active,
            EpsState::Active if !active => self.state = EpsState::Ready,
            EpsState::TemporaryFault
                if !active
                    && now_ns.saturating_sub(self.fault_since_ns) as f64
                        >= b.temporary_fault_hold_ms * 1e6 =>
            {
                self.state = EpsState::Ready;
            }
            _ => {}
        }
        self.check_rules(active, now_ns, b);
        if self.state == EpsState::Active {
            self.last_applied_request_rx_ns = now_ns;
        }
        Ok(())
    }

    /// The fault rules evaluated once per request frame.
    fn check_rules(&mut self, active: bool, now_ns: u64, b: &EpsBehaviour) {
        if !active || self.state != EpsState::Active {
            self.motion_frames = 0;
            self.driver_frames = 0;
            return;
        }
        let beyond = match b.motion_limit {
            MotionLimit::RateDegS(l) => self.plant.swa_rate_rad_s.to_degrees().abs() >= l,
            MotionLimit::AngleDeg(l) => self.plant.swa_rad.to_degrees().abs() >= l,
        };
        self.motion_frames = if beyond { self.motion_frames + 1 } else { 0 };
        if self.motion_frames > b.motion_fault_frames {
            self.fault(now_ns, false, FaultCause::Motion);
            return;
        }
        if let Some(limit) = b.driver_fault_units {
            let driver = (self.plant.driver_torque_nm * b.driver_units_per_nm).abs();
            self.driver_frames = if driver > limit {
                self.driver_frames + 1
            } else {
                0
            };
            if self.driver_frames > b.driver_fault_frames {
                self.fault(now_ns, true, FaultCause::DriverTorque);
            }
        }
    }

    /// Advances the EPS to `now_ns` (dropout check, the EPS's own ramp) and returns the
    /// handwheel torque request it applies, Nm, and whether it is engaged.
    pub fn torque_request(&mut self, now_ns: u64) -> (f64, bool) {
        let b = &self.profile.behaviour;
        if self.state == EpsState::Active {
            let late = self.last_request_ns.is_none_or(|t| {
                now_ns.saturating_sub(t) as f64
                    > b.dropout_periods * self.request.spec.period_ms * 1e6
            });
            if late {
                self.stats.dropouts += 1;
                self.fault(now_ns, false, FaultCause::Dropout);
            }
        }
        if self.state == EpsState::TemporaryFault
            && now_ns.saturating_sub(self.fault_since_ns) as f64 >= b.temporary_fault_hold_ms * 1e6
            && self.last_request_ns.is_none_or(|t| {
                now_ns.saturating_sub(t) as f64
                    > b.dropout_periods * self.request.spec.period_ms * 1e6
            })
        {
            // Recovered and nobody is requesting: ready again.
            self.state = EpsState::Ready;
        }
        let target = if self.state == EpsState::Active {
            self.request_units
                .clamp(-b.max_request_units, b.max_request_units)
        } else {
            0.0
        };
        let dt_s = self
            .last_step_ns
            .map_or(0.0, |t| now_ns.saturating_sub(t) as f64 * 1e-9)
            .min(0.1);
        self.last_step_ns = Some(now_ns);
        let step = b.slew_units_per_s * dt_s;
        self.applied_units += (target - self.applied_units).clamp(-step, step);
        (
            self.applied_units * b.request_nm_per_unit,
            self.state == EpsState::Active || self.applied_units != 0.0,
        )
    }

    /// Encodes the EPS frames due at `now_ns` from `plant` into `out`; returns how many.
    pub fn encode_outputs(&mut self, plant: &EpsInputs, now_ns: u64, out: &mut [Frame]) -> usize {
        self.plant = *plant;
        let mut n = 0;
        for i in 0..MAX_PROFILE_OUTPUTS {
            let Some(m) = self.outputs[i] else { continue };
            if now_ns + m.period_ns() / 4 < self.next_due_ns[i] || n >= out.len() {
                continue;
            }
            // Keep the grid (no drift), but never fall more than one period behind.
            let p = m.period_ns();
            self.next_due_ns[i] = (self.next_due_ns[i] + p).max(now_ns + p / 2);
            out[n] = self.encode(&m, self.counters[i]);
            self.counters[i] = self.counters[i].wrapping_add(1);
            n += 1;
        }
        self.stats.tx_frames += n as u64;
        n
    }

    fn encode(&self, m: &CompiledMsg, counter: u8) -> Frame {
        let b = &self.profile.behaviour;
        let mut f = Frame {
            id: m.spec.id,
            extended: false,
            dlc: m.spec.dlc,
            data: [0; 8],
        };
        let angle = finite(self.plant.swa_rad.to_degrees());
        let rate = finite(self.plant.swa_rate_rad_s.to_degrees());
        let driver_nm = finite(self.plant.driver_torque_nm);
        let driver = driver_nm * b.driver_units_per_nm;
        let state = self.state as u8;
        for (role, desc) in &m.sigs {
            let Some(d) = desc else { continue };
            let v = match *role {
                Role::Unused | Role::Checksum | Role::SteerRequest | Role::TorqueRequest => {
                    continue
                }
                Role::Counter => {
                    d.set_raw_bits(&mut f.data, u64::from(counter));
                    continue;
                }
                Role::Constant(v) => v,
                Role::SteeringAngleDeg => angle,
                Role::SteeringAngleCoarseDeg => coarse(angle, d.factor),
                Role::SteeringAngleFractionDeg => {
                    let step = m
                        .signal(Role::SteeringAngleCoarseDeg)
                        .map_or(1.5, |c| c.factor);
                    angle - coarse(angle, step)
                }
                Role::SteeringRateDegS => rate,
                Role::SteeringRateAbsDegS => rate.abs(),
                Role::DriverTorque => driver,
                Role::DriverTorqueNm => driver_nm,
                Role::EpsTorque => self.applied_units * b.request_nm_per_unit * b.eps_units_per_nm,
                Role::DriverOverride => f64::from(u8::from(driver.abs() > b.override_units)),
                Role::AngleInitializing => 0.0,
                Role::StateCode => f64::from(b.state_codes[usize::from(state)]),
                Role::StateFlag(mask) => f64::from((mask >> state) & 1),
            };
            d.encode(&mut f.data, v);
        }
        if let Some(c) = m.checksum {
            let sum = m.spec.checksum.compute(&f);
            c.set_raw_bits(&mut f.data, u64::from(sum));
        }
        f
    }
}

fn finite(v: f64) -> f64 {
    if v.is_finite() {
        v
    } else {
        0.0
    }
}

/// `angle` to the nearest whole step of `step`, as Toyota's coarse angle field carries it;
/// the fraction field holds the remainder, within half a step (its 4 signed bits of 0.1 deg
/// reach -0.8..0.7 deg; opendbc carstate adds the two).
fn coarse(angle: f64, step: f64) -> f64 {
    (angle / step).round() * step
}

#[cfg(test)]
mod tests;
