//! The simulator side of the link: encodes DRIVER_TORQUE / ADAS_REQUEST / VEHICLE_SPEED /
//! RACK_LOAD / ROAD_FRICTION and decodes the plant's frames. What `steerplant drive` and the soak test's fault injection use.

use crate::codec::{Database, DbcError, PackStatus};
use crate::e2e::{E2e, E2eCheck};
use crate::frame::Frame;
use crate::layout::{Layout, MsgLayout, Scaled};

/// Builds the simulator's frames with alive counters and CRCs.
#[derive(Clone, Debug)]
pub struct DriverEncoder {
    layout: Layout,
    counters: [u8; 5],
}

/// [`DriverEncoder`]'s counter slots.
const C_DRIVER: usize = 0;
const C_ADAS: usize = 1;
const C_SPEED: usize = 2;
const C_RACK_LOAD: usize = 3;
const C_FRICTION: usize = 4;

fn seal(msg: &MsgLayout, counter: &mut u8, mut f: Frame) -> Frame {
    if let Some(e2e) = msg.e2e {
        let c = (u16::from(*counter) % e2e.modulus()) as u8;
        e2e.seal(&mut f, c);
        *counter = ((u16::from(c) + 1) % e2e.modulus()) as u8;
    }
    f
}

fn put(s: &Scaled, data: &mut [u8; 8], si: f64) -> PackStatus {
    s.sig.encode(data, si / s.si)
}

impl DriverEncoder {
    /// From the same DBC as the plant.
    pub fn new(db: &Database) -> Result<DriverEncoder, DbcError> {
        Ok(DriverEncoder {
            layout: Layout::from_db(db)?,
            counters: [0; 5],
        })
    }

    /// The roles found in the DBC.
    pub fn layout(&self) -> &Layout {
        &self.layout
    }

    /// DRIVER_TORQUE with `torque_nm` (clamped to the DBC range; NaN sends 0).
    pub fn driver_torque(&mut self, torque_nm: f64) -> Frame {
        self.driver_torque_status(torque_nm).0
    }

    /// DRIVER_TORQUE and whether the value had to be clamped.
    pub fn driver_torque_status(&mut self, torque_nm: f64) -> (Frame, PackStatus) {
        let d = self.layout.driver;
        let mut f = d.msg.blank();
        let st = put(&d.torque, &mut f.data, torque_nm);
        (seal(&d.msg, &mut self.counters[C_DRIVER], f), st)
    }

    /// DRIVER_TORQUE with a raw torque value, clamped only to the bit field, so that values
    /// outside the DBC range can be sent (fault injection). CRC and counter are valid.
    pub fn driver_torque_raw(&mut self, raw: i128) -> Frame {
        let d = self.layout.driver;
        let mut f = d.msg.blank();
        d.torque.sig.encode_raw(&mut f.data, raw);
        seal(&d.msg, &mut self.counters[C_DRIVER], f)
    }

    /// ADAS_REQUEST, when the DBC has it.
    pub fn adas_request(&mut self, torque_nm: f64, enabled: bool) -> Option<Frame> {
        let a = self.layout.adas?;
        let mut f = a.msg.blank();
        put(&a.torque, &mut f.data, torque_nm);
        a.enable.set_raw_bits(&mut f.data, u64::from(enabled));
        Some(seal(&a.msg, &mut self.counters[C_ADAS], f))
    }

    /// VEHICLE_SPEED (None = not valid), when the DBC has it.
    pub fn vehicle_speed(&mut self, speed_mps: Option<f64>) -> Option<Frame> {
        let s = self.layout.speed?;
        let mut f = s.msg.blank();
        put(&s.speed, &mut f.data, speed_mps.unwrap_or(0.0));
        s.valid
            .set_raw_bits(&mut f.data, u64::from(speed_mps.is_some()));
        Some(seal(&s.msg, &mut self.counters[C_SPEED], f))
    }

    /// RACK_LOAD with `force_n` (clamped to the DBC range; NaN sends 0), when the DBC has it.
    pub fn rack_load(&mut self, force_n: f64) -> Option<Frame> {
        let r = self.layout.rack_load?;
        let mut f = r.msg.blank();
        put(&r.force, &mut f.data, force_n);
        Some(seal(&r.msg, &mut self.counters[C_RACK_LOAD], f))
    }

    /// RACK_LOAD with a raw force value, clamped only to the bit field (fault injection:
    /// values outside the DBC range). CRC and counter are valid.
    pub fn rack_load_raw(&mut self, raw: i128) -> Option<Frame> {
        let r = self.layout.rack_load?;
        let mut f = r.msg.blank();
        r.force.sig.encode_raw(&mut f.data, raw);
        Some(seal(&r.msg, &mut self.counters[C_RACK_LOAD], f))
    }

    /// ROAD_FRICTION (None = not valid), when the DBC has it.
    pub fn road_friction(&mut self, friction: Option<f64>) -> Option<Frame> {
        let r = self.layout.friction?;
        let mut f = r.msg.blank();
        if let Some(v) = friction {
            put(&r.friction, &mut f.data, v);
        }
        r.valid
            .set_raw_bits(&mut f.data, u64::from(friction.is_some()));
        Some(seal(&r.msg, &mut self.counters[C_FRICTION], f))
    }

    /// Skips `n` RACK_LOAD counter values (fault injection: a counter jump of n + 1).
    pub fn skip_rack_load_counter(&mut self, n: u8) {
        if let Some(e2e) = self.layout.rack_load.and_then(|r| r.msg.e2e) {
            let m = e2e.modulus();
            let c = &mut self.counters[C_RACK_LOAD];
            *c = ((u16::from(*c) + u16::from(n)) % m) as u8;
        }
    }

    /// Skips `n` DRIVER_TORQUE counter values (fault injection: a counter jump of n + 1).
    pub fn skip_driver_counter(&mut self, n: u8) {
        if let Some(e2e) = self.layout.driver.msg.e2e {
            let m = e2e.modulus();
            let c = &mut self.counters[C_DRIVER];
            *c = ((u16::from(*c) + u16::from(n)) % m) as u8;
        }
    }

    /// Breaks the CRC of a protected frame (fault injection). No-op for other frames.
    pub fn corrupt_crc(&self, f: &mut Frame) {
        for (_, m) in self.layout.inbound().chain(self.layout.outbound()) {
            if let (true, Some(e2e)) = (m.matches(f), m.e2e) {
                if e2e.crc_index < 8 {
                    f.data[e2e.crc_index] ^= 0xA5;
                }
                return;
            }
        }
    }
}

/// A decoded plant frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum PlantMessage {
    /// STEERING_STATE.
    SteeringState {
        /// rad.
        swa_rad: f64,
        /// rad/s.
        swa_rate_rad_s: f64,
    },
    /// RACK_STATE.
    RackState {
        /// m.
        position_m: f64,
        /// N.
        force_n: f64,
        /// m/s (0 when the DBC's RACK_STATE has no RS_Velocity).
        velocity_mps: f64,
        /// RS_MacroStep (the plant's chassis step modulo 16), when the DBC has it.
        macro_step: Option<u8>,
    },
    /// PLANT_STATUS.
    PlantStatus {
        /// PS_Mode.
        mode: u8,
        /// PS_CanFaults.
        can_faults: u16,
        /// PS_PlantFaults.
        plant_faults: u16,
        /// PS_Overruns (modulo 2^16).
        overruns: u16,
    },
    /// PLANT_DIAG (free-running counters, modulo their field size).
    PlantDiag {
        /// PD_LinkLost.
        link_lost: u8,
        /// PD_CrcErrors.
        crc_errors: u8,
        /// PD_CounterErrors.
        counter_errors: u8,
        /// PD_DlcErrors.
        dlc_errors: u8,
        /// PD_UnknownIds.
        unknown_ids: u8,
        /// PD_RangeErrors.
        range_errors: u8,
        /// PD_Dropped.
        dropped: u8,
    },
}

/// A decoded plant frame with its protection check.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Decoded {
    /// The values.
    pub msg: PlantMessage,
    /// CRC good (true for unprotected messages).
    pub crc_ok: bool,
    /// Alive counter, when protected.
    pub counter: Option<u8>,
}

/// Decodes the plant's output frames (simulator side).
#[derive(Clone, Debug)]
pub struct PlantDecoder {
    layout: Layout,
}

fn e2e_of(msg: &MsgLayout, f: &Frame) -> (bool, Option<u8>) {
    match msg.e2e.map(|e: E2e| e.check(f)) {
        None => (true, None),
        Some(E2eCheck::Ok(c)) => (true, Some(c)),
        Some(E2eCheck::BadCrc) => (false, None),
    }
}

impl PlantDecoder {
    /// From the same DBC as the plant.
    pub fn new(db: &Database) -> Result<PlantDecoder, DbcError> {
        Ok(PlantDecoder {
            layout: Layout::from_db(db)?,
        })
    }

    /// Decodes an output frame; None for other ids or a wrong DLC.
    pub fn decode(&self, f: &Frame) -> Option<Decoded> {
        let l = &self.layout;
        let val = |s: &Scaled| s.sig.decode(&f.data).value * s.si;
        let raw = |s: &crate::codec::SignalDesc| s.raw_bits(&f.data);
        let (m, msg) = if let Some(s) = l.steering.filter(|s| s.msg.matches(f)) {
            (
                s.msg,
                PlantMessage::SteeringState {
                    swa_rad: val(&s.swa),
                    swa_rate_rad_s: val(&s.rate),
                },
            )
        } else if let Some(r) = l.rack.filter(|r| r.msg.matches(f)) {
            (
                r.msg,
                PlantMessage::RackState {
                    position_m: val(&r.position),
                    force_n: val(&r.force),
                    velocity_mps: r.velocity.as_ref().map_or(0.0, val),
                    macro_step: r.macro_step.as_ref().map(|m| raw(m) as u8),
                },
            )
        } else if let Some(s) = l.status.filter(|s| s.msg.matches(f)) {
            (
                s.msg,
                PlantMessage::PlantStatus {
                    mode: raw(&s.mode) as u8,
                    can_faults: raw(&s.can_faults) as u16,
                    plant_faults: raw(&s.plant_faults) as u16,
                    overruns: raw(&s.overruns) as u16,
                },
            )
        } else if let Some(d) = l.diag.filter(|d| d.msg.matches(f)) {
            (
                d.msg,
                PlantMessage::PlantDiag {
                    link_lost: raw(&d.link_lost) as u8,
                    crc_errors: raw(&d.crc) as u8,
                    counter_errors: raw(&d.counter) as u8,
                    dlc_errors: raw(&d.dlc) as u8,
                    unknown_ids: raw(&d.unknown) as u8,
                    range_errors: raw(&d.range) as u8,
                    dropped: raw(&d.dropped) as u8,
                },
            )
        } else {
            return None;
        };
        if f.dlc != m.dlc {
            return None;
        }
        let (crc_ok, counter) = e2e_of(&m, f);
        Some(Decoded {
            msg,
            crc_ok,
            counter,
        })
    }
}
