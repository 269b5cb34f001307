//! The roles the bridge and the simulator encoder give to DBC messages and signals.
//!
//! Message and signal *names* are the contract (below); ids, positions, sizes, scaling,
//! byte order and cycle times come from the DBC. DRIVER_TORQUE is required; every other
//! message is optional (a DBC without ADAS_REQUEST simply has no ADAS input). When a message
//! is present, the signals of its role must be present too.

use crate::codec::{si_per_unit, Database, DbcError, Dimension, MessageDesc, SignalDesc};
use crate::e2e::E2e;
use crate::frame::Frame;

/// Message names of the default set.
pub mod names {
    /// In: driver's steering-wheel torque.
    pub const DRIVER_TORQUE: &str = "DRIVER_TORQUE";
    /// In: external torque request.
    pub const ADAS_REQUEST: &str = "ADAS_REQUEST";
    /// In: vehicle-speed override.
    pub const VEHICLE_SPEED: &str = "VEHICLE_SPEED";
    /// In: the simulator's rack load (runtime.chassis = "can").
    pub const RACK_LOAD: &str = "RACK_LOAD";
    /// In: road friction under the simulator's tyres.
    pub const ROAD_FRICTION: &str = "ROAD_FRICTION";
    /// Out: steering-wheel angle and rate.
    pub const STEERING_STATE: &str = "STEERING_STATE";
    /// Out: rack position, force and velocity.
    pub const RACK_STATE: &str = "RACK_STATE";
    /// Out: mode, faults, overruns.
    pub const PLANT_STATUS: &str = "PLANT_STATUS";
    /// Out: bridge error counters.
    pub const PLANT_DIAG: &str = "PLANT_DIAG";
}

/// Identifier, size and protection of one message.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MsgLayout {
    /// Identifier.
    pub id: u32,
    /// 29-bit identifier.
    pub extended: bool,
    /// Expected data length.
    pub dlc: u8,
    /// Counter and CRC, when the message has them.
    pub e2e: Option<E2e>,
}

impl MsgLayout {
    fn of(db: &Database, m: &MessageDesc) -> Result<MsgLayout, DbcError> {
        let e2e = E2e::of(m).map_err(|(sig, r)| db.error(&m.name, Some(&sig), r))?;
        Ok(MsgLayout {
            id: m.id,
            extended: m.extended,
            dlc: m.dlc,
            e2e,
        })
    }

    /// An all-zero frame of this message.
    pub fn blank(&self) -> Frame {
        Frame {
            id: self.id,
            extended: self.extended,
            dlc: self.dlc,
            data: [0; 8],
        }
    }

    /// Same identifier and format.
    pub fn matches(&self, f: &Frame) -> bool {
        f.id == self.id && f.extended == self.extended
    }
}

/// A signal with the factor from its DBC unit to SI (e.g. deg -> rad: pi/180).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Scaled {
    /// The signal.
    pub sig: SignalDesc,
    /// SI units per DBC unit.
    pub si: f64,
}

/// DRIVER_TORQUE.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DriverLayout {
    /// The message.
    pub msg: MsgLayout,
    /// DT_Torque, Nm.
    pub torque: Scaled,
}

/// ADAS_REQUEST.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AdasLayout {
    /// The message.
    pub msg: MsgLayout,
    /// AR_TorqueReq, Nm.
    pub torque: Scaled,
    /// AR_Enable.
    pub enable: SignalDesc,
}

/// VEHICLE_SPEED.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SpeedLayout {
    /// The message.
    pub msg: MsgLayout,
    /// VS_Speed, m/s.
    pub speed: Scaled,
    /// VS_Valid.
    pub valid: SignalDesc,
}

/// RACK_LOAD.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RackLoadLayout {
    /// The message.
    pub msg: MsgLayout,
    /// RL_TieRodForce, N.
    pub force: Scaled,
}

/// ROAD_FRICTION.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FrictionLayout {
    /// The message.
    pub msg: MsgLayout,
    /// RF_Friction, dimensionless.
    pub friction: Scaled,
    /// RF_Valid.
    pub valid: SignalDesc,
}

/// STEERING_STATE.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SteeringLayout {
    /// The message.
    pub msg: MsgLayout,
    /// SS_SWA, rad.
    pub swa: Scaled,
    /// SS_SWARate, rad/s.
    pub rate: Scaled,
}

/// RACK_STATE.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RackLayout {
    /// The message.
    pub msg: MsgLayout,
    /// RS_Position, m.
    pub position: Scaled,
    /// RS_Force, N.
    pub force: Scaled,
    /// RS_Velocity, m/s (optional: a DBC from before it was added has none).
    pub velocity: Option<Scaled>,
    /// RS_MacroStep, the chassis step modulo its field (optional, as RS_Velocity).
    pub macro_step: Option<SignalDesc>,
}

/// PLANT_STATUS (raw-coded fields).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StatusLayout {
    /// The message.
    pub msg: MsgLayout,
    /// PS_Mode.
    pub mode: SignalDesc,
    /// PS_CanFaults.
    pub can_faults: SignalDesc,
    /// PS_PlantFaults.
    pub plant_faults: SignalDesc,
    /// PS_Overruns.
    pub overruns: SignalDesc,
}

/// PLANT_DIAG (raw-coded, free-running counters).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DiagLayout {
    /// The message.
    pub msg: MsgLayout,
    /// PD_LinkLost.
    pub link_lost: SignalDesc,
    /// PD_CrcErrors.
    pub crc: SignalDesc,
    /// PD_CounterErrors.
    pub counter: SignalDesc,
    /// PD_DlcErrors.
    pub dlc: SignalDesc,
    /// PD_UnknownIds.
    pub unknown: SignalDesc,
    /// PD_RangeErrors.
    pub range: SignalDesc,
    /// PD_Dropped.
    pub dropped: SignalDesc,
}

/// Every role found in a DBC.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Layout {
    /// Required.
    pub driver: DriverLayout,
    /// Optional inputs.
    pub adas: Option<AdasLayout>,
    /// Optional inputs.
    pub speed: Option<SpeedLayout>,
    /// Optional inputs.
    pub rack_load: Option<RackLoadLayout>,
    /// Optional inputs.
    pub friction: Option<FrictionLayout>,
    /// Outputs.
    pub steering: Option<SteeringLayout>,
    /// Outputs.
    pub rack: Option<RackLayout>,
    /// Outputs.
    pub status: Option<StatusLayout>,
    /// Outputs.
    pub diag: Option<DiagLayout>,
}

struct Ctx<'a> {
    db: &'a Database,
    m: &'a MessageDesc,
}

impl Ctx<'_> {
    fn sig(&self, name: &str) -> Result<SignalDesc, DbcError> {
        self.m.signal(name).copied().ok_or_else(|| {
            self.db
                .error(&self.m.name, None, format!("signal {name} is missing"))
        })
    }

    fn scaled(&self, name: &str, dim: Dimension) -> Result<Scaled, DbcError> {
        let sig = self.sig(name)?;
        let unit = self.m.unit(name).unwrap_or("");
        let si = si_per_unit(unit, dim).ok_or_else(|| {
            self.db.error(
                &self.m.name,
                Some(name),
                format!("unit \"{unit}\" is not a known {dim:?} unit"),
            )
        })?;
        Ok(Scaled { sig, si })
    }

    fn msg(&self) -> Result<MsgLayout, DbcError> {
        MsgLayout::of(self.db, self.m)
    }
}

impl Layout {
    /// Finds the roles in `db`.
    pub fn from_db(db: &Database) -> Result<Layout, DbcError> {
        let ctx = |name: &str| db.message(name).map(|m| Ctx { db, m });
        let d = ctx(names::DRIVER_TORQUE).ok_or_else(|| {
            DbcError::Other(format!("message {} is missing", names::DRIVER_TORQUE))
        })?;
        let driver = DriverLayout {
            msg: d.msg()?,
            torque: d.scaled("DT_Torque", Dimension::Torque)?,
        };
        let adas = match ctx(names::ADAS_REQUEST) {
            Some(c) => Some(AdasLayout {
                msg: c.msg()?,
                torque: c.scaled("AR_TorqueReq", Dimension::Torque)?,
                enable: c.sig("AR_Enable")?,
            }),
            None => None,
        };
        let speed = match ctx(names::VEHICLE_SPEED) {
            Some(c) => Some(SpeedLayout {
                msg: c.msg()?,
                speed: c.scaled("VS_Speed", Dimension::Speed)?,
                valid: c.sig("VS_Valid")?,
            }),
            None => None,
        };
        let rack_load = match ctx(names::RACK_LOAD) {
            Some(c) => Some(RackLoadLayout {
                msg: c.msg()?,
                force: c.scaled("RL_TieRodForce", Dimension::Force)?,
            }),
            None => None,
        };
        let friction = match ctx(names::ROAD_FRICTION) {
            Some(c) => {
                let mut friction = c.scaled("RF_Friction", Dimension::Ratio)?;
                // A DBC that allows more than the chassis takes: the bridge clamps to what the
                // chassis takes and counts a range error, rather than the chassis clamping
                // unseen. Narrowed in the DBC's unit (a ratio or %) on the signal's raw grid,
                // so that 0.05 and 1.5 themselves are in range.
                let (lo, hi) = rt_core::chassis::slot::ROAD_FRICTION_RANGE;
                let s = &mut friction.sig;
                let on_grid = |v: f64, round: fn(f64) -> f64| {
                    round((v / friction.si - s.offset) / s.factor) * s.factor + s.offset
                };
                let (lo_dbc, hi_dbc) = (
                    on_grid(lo, |r| (r - 1e-9).ceil()),
                    on_grid(hi, |r| (r + 1e-9).floor()),
                );
                s.min = s.min.max(lo_dbc);
                s.max = s.max.min(hi_dbc);
                if s.min > s.max {
                    return Err(c.db.error(
                        &c.m.name,
                        Some("RF_Friction"),
                        format!(
                            "its range does not overlap the chassis' road friction range \
                             {lo} ..= {hi}"
                        ),
                    ));
                }
                Some(FrictionLayout {
                    msg: c.msg()?,
                    friction,
                    valid: c.sig("RF_Valid")?,
                })
            }
            None => None,
        };
        let steering = match ctx(names::STEERING_STATE) {
            Some(c) => Some(SteeringLayout {
                msg: c.msg()?,
                swa: c.scaled("SS_SWA", Dimension::Angle)?,
                rate: c.scaled("SS_SWARate", Dimension::AngularRate)?,
            }),
            None => None,
        };
        let rack = match ctx(names::RACK_STATE) {
            Some(c) => Some(RackLayout {
                msg: c.msg()?,
                position: c.scaled("RS_Position", Dimension::Length)?,
                force: c.scaled("RS_Force", Dimension::Force)?,
                velocity: match c.m.signal("RS_Velocity") {
                    Some(_) => Some(c.scaled("RS_Velocity", Dimension::Speed)?),
                    None => None,
                },
                macro_step: c.m.signal("RS_MacroStep").copied(),
            }),
            None => None,
        };
        let status = match ctx(names::PLANT_STATUS) {
            Some(c) => Some(StatusLayout {
                msg: c.msg()?,
                mode: c.sig("PS_Mode")?,
                can_faults: c.sig("PS_CanFaults")?,
                plant_faults: c.sig("PS_PlantFaults")?,
                overruns: c.sig("PS_Overruns")?,
            }),
            None => None,
        };
        let diag = match ctx(names::PLANT_DIAG) {
            Some(c) => Some(DiagLayout {
                msg: c.msg()?,
                link_lost: c.sig("PD_LinkLost")?,
                crc: c.sig("PD_CrcErrors")?,
                counter: c.sig("PD_CounterErrors")?,
                dlc: c.sig("PD_DlcErrors")?,
                unknown: c.sig("PD_UnknownIds")?,
                range: c.sig("PD_RangeErrors")?,
                dropped: c.sig("PD_Dropped")?,
            }),
            None => None,
        };
        Ok(Layout {
            driver,
            adas,
            speed,
            rack_load,
            friction,
            steering,
            rack,
            status,
            diag,
        })
    }

    /// Inbound message layouts with their names (DRIVER_TORQUE first).
    pub fn inbound(&self) -> impl Iterator<Item = (&'static str, MsgLayout)> + '_ {
        [
            Some((names::DRIVER_TORQUE, self.driver.msg)),
            self.adas.map(|a| (names::ADAS_REQUEST, a.msg)),
            self.speed.map(|s| (names::VEHICLE_SPEED, s.msg)),
            self.rack_load.map(|r| (names::RACK_LOAD, r.msg)),
            self.friction.map(|f| (names::ROAD_FRICTION, f.msg)),
        ]
        .into_iter()
        .flatten()
    }

    /// Outbound message layouts with their names.
    pub fn outbound(&self) -> impl Iterator<Item = (&'static str, MsgLayout)> + '_ {
        [
            self.steering.map(|s| (names::STEERING_STATE, s.msg)),
            self.rack.map(|s| (names::RACK_STATE, s.msg)),
            self.status.map(|s| (names::PLANT_STATUS, s.msg)),
            self.diag.map(|s| (names::PLANT_DIAG, s.msg)),
        ]
        .into_iter()
        .flatten()
    }
}
