//! What a fault schedule must make the link count and the plant show: the PLANT_DIAG deltas,
//! the frames seen lost and the PLANT_STATUS bits of each fault kind, the car EPS's counters
//! and faults for the ECU stream's kinds, and their sums. A new fault kind adds its line here.

use super::PLANT_CHASSIS_STALE;
use crate::soak::monitor::{DiagSample, DIAG_BITS};
use crate::soak::schedule::{FaultKind, FaultSchedule};
use io_can::fault as can_fault;
use io_can::profile::FaultCause;
use io_can::BridgeStats;
use serde::Serialize;
use std::time::Duration;

/// The bridge's counters minus what was counted before the first fault (start-up), taken from a
/// PLANT_DIAG frame; the counters PLANT_DIAG does not carry are kept whole.
pub fn bridge_since(stats: &BridgeStats, base: &DiagSample) -> BridgeStats {
    let mut c = stats.diag_counters();
    for (c, b) in c.iter_mut().zip(base.counters) {
        *c = c.saturating_sub(u64::from(b));
    }
    stats.with_diag_counters(c)
}

/// What the simulator emulator reports it injected.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub struct InjectedCounts {
    pub crc: u64,
    pub counter_jumps: u64,
    pub dlc: u64,
    pub unknown: u64,
    pub range: u64,
    pub cuts: u64,
    /// The car ECU's torque requests: broken checksums, counter jumps, stream cuts.
    pub ecu_crc: u64,
    pub ecu_counter_jumps: u64,
    pub ecu_cuts: u64,
}

impl std::fmt::Display for InjectedCounts {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{} bad-CRC frames, {} counter jumps, {} short frames, {} unknown ids, {} out-of-range \
             torques, {} stream cuts",
            self.crc, self.counter_jumps, self.dlc, self.unknown, self.range, self.cuts
        )?;
        if self.ecu_crc + self.ecu_counter_jumps + self.ecu_cuts > 0 {
            write!(
                f,
                "; ECU: {} bad-checksum requests, {} counter jumps, {} request cuts",
                self.ecu_crc, self.ecu_counter_jumps, self.ecu_cuts
            )?;
        }
        Ok(())
    }
}

/// What the car EPS must count over a schedule (its request-stream errors and faults).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub struct CarExpected {
    pub checksum_errors: u64,
    pub counter_errors: u64,
    pub dropouts: u64,
    pub temporary_faults: u64,
    /// Faults per cause ([`FaultCause::index`]).
    pub faults_by_cause: [u64; FaultCause::ALL.len()],
}

/// What a schedule must make the bridge count.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub struct Expected {
    /// Injected (what the emulator must report).
    pub injected: InjectedCounts,
    /// Per PLANT_DIAG counter (link-lost, crc, counter, dlc, unknown, range, dropped).
    pub diag: [u64; 7],
    /// Frames the bridge must see lost through counter jumps.
    pub lost_frames: u64,
    /// The car EPS's counters (zero without ECU-stream faults).
    pub car: CarExpected,
}

/// What the link does with the faults.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub struct LinkEnv {
    /// The bridge's DRIVER_TORQUE timeout (link-lost).
    pub link_timeout: Duration,
    /// Unknown ids never reach the bridge (SocketCAN: the kernel filter drops them).
    pub unknown_filtered: bool,
}

impl Default for LinkEnv {
    fn default() -> Self {
        Self {
            link_timeout: Duration::from_millis(50),
            unknown_filtered: false,
        }
    }
}

/// The PLANT_DIAG deltas one fault must cause.
pub fn expected_delta(kind: &FaultKind, env: &LinkEnv) -> [u64; 7] {
    match *kind {
        FaultKind::Cut(d) => [u64::from(d > env.link_timeout), 0, 0, 0, 0, 0, 0],
        FaultKind::Unknown(_) if env.unknown_filtered => [0; 7],
        // The corrupted frames consumed counter values: one jump after the burst.
        FaultKind::Crc(n) => [0, n.into(), 1, 0, 0, 0, n.into()],
        FaultKind::Counter(_) => [0, 0, 1, 0, 0, 0, 0],
        FaultKind::Dlc(n) => [0, 0, 1, n.into(), 0, 0, n.into()],
        FaultKind::Unknown(n) => [0, 0, 0, 0, n.into(), 0, n.into()],
        FaultKind::Range(n) => [0, 0, 0, 0, 0, n.into(), 0],
        // Every RACK_LOAD of a pause is missing, none is bad: no counter.
        FaultKind::Chassis(_) | FaultKind::Load(_) | FaultKind::RackLoad(_) => [0; 7],
        // Not the plant's own dialect: the car EPS counts them ([`car_delta`]).
        FaultKind::EcuCut(_) | FaultKind::EcuChecksum(_) | FaultKind::EcuCounter(_) => [0; 7],
    }
}

/// What one fault must make the car EPS count: each ECU-stream fault one temporary steering
/// fault; a checksum burst also one counter error (the dropped frames consumed counter
/// values), a cut none (the ECU was silent, its counter did not advance).
pub fn car_delta(kind: &FaultKind) -> CarExpected {
    let cause = match kind {
        FaultKind::EcuCut(_) => FaultCause::Dropout,
        FaultKind::EcuChecksum(_) => FaultCause::Checksum,
        FaultKind::EcuCounter(_) => FaultCause::Counter,
        _ => return CarExpected::default(),
    };
    let mut fault = CarExpected {
        temporary_faults: 1,
        ..CarExpected::default()
    };
    fault.faults_by_cause[cause.index()] = 1;
    match *kind {
        FaultKind::EcuCut(_) => CarExpected {
            dropouts: 1,
            ..fault
        },
        FaultKind::EcuChecksum(n) => CarExpected {
            checksum_errors: n.into(),
            counter_errors: 1,
            ..fault
        },
        FaultKind::EcuCounter(_) => CarExpected {
            counter_errors: 1,
            ..fault
        },
        _ => CarExpected::default(),
    }
}

/// The frames a fault makes the bridge see lost (counter values skipped).
pub fn expected_lost(kind: &FaultKind) -> u64 {
    match *kind {
        FaultKind::Crc(n) | FaultKind::Dlc(n) => n.into(),
        FaultKind::Counter(k) => k.into(),
        _ => 0,
    }
}

/// Sums [`expected_delta`] and the injections over a schedule.
pub fn expected(s: &FaultSchedule, env: &LinkEnv) -> Expected {
    let mut e = Expected::default();
    for ev in &s.events {
        let d = expected_delta(&ev.kind, env);
        for (a, b) in e.diag.iter_mut().zip(d) {
            *a += b;
        }
        e.lost_frames += expected_lost(&ev.kind);
        let c = car_delta(&ev.kind);
        e.car.checksum_errors += c.checksum_errors;
        e.car.counter_errors += c.counter_errors;
        e.car.dropouts += c.dropouts;
        e.car.temporary_faults += c.temporary_faults;
        for (a, b) in e.car.faults_by_cause.iter_mut().zip(c.faults_by_cause) {
            *a += b;
        }
        let i = &mut e.injected;
        match ev.kind {
            FaultKind::Cut(_) => i.cuts += 1,
            FaultKind::Crc(n) => i.crc += u64::from(n),
            FaultKind::Counter(_) => i.counter_jumps += 1,
            FaultKind::Dlc(n) => i.dlc += u64::from(n),
            FaultKind::Unknown(n) => i.unknown += u64::from(n),
            FaultKind::Range(n) => i.range += u64::from(n),
            FaultKind::EcuCut(_) => i.ecu_cuts += 1,
            FaultKind::EcuChecksum(n) => i.ecu_crc += u64::from(n),
            FaultKind::EcuCounter(_) => i.ecu_counter_jumps += 1,
            FaultKind::Chassis(_) | FaultKind::Load(_) | FaultKind::RackLoad(_) => {}
        }
    }
    e
}

/// Counter increase between two PLANT_DIAG samples, modulo each field's size.
pub fn diag_delta(before: &[u8; 7], after: &[u8; 7]) -> [u64; 7] {
    let mut d = [0u64; 7];
    for i in 0..7 {
        let m = 1u64 << DIAG_BITS[i];
        d[i] = (u64::from(after[i]) + m - u64::from(before[i]) % m) % m;
    }
    d
}

/// The PLANT_STATUS bits (PS_CanFaults, PS_PlantFaults) a fault must raise; `None`: a stress
/// the plant must ride through without a fault (CPU load), or a fault in the ECU's stream
/// (the car EPS reports it in its own frames: [`car_delta`]).
pub fn detection_bits(kind: &FaultKind, env: &LinkEnv) -> Option<(u16, u16)> {
    match kind {
        FaultKind::Unknown(_) if env.unknown_filtered => None,
        FaultKind::Cut(_) => Some((can_fault::LINK_LOST, 0)),
        FaultKind::Crc(_) => Some((can_fault::CRC_ERROR, 0)),
        FaultKind::Counter(_) => Some((can_fault::COUNTER_ERROR, 0)),
        FaultKind::Dlc(_) => Some((can_fault::DLC_ERROR, 0)),
        FaultKind::Unknown(_) => Some((can_fault::UNKNOWN_ID, 0)),
        FaultKind::Range(_) => Some((can_fault::RANGE_ERROR, 0)),
        FaultKind::Chassis(_) => Some((0, PLANT_CHASSIS_STALE)),
        // The bridge's timeout and the EPAS's staleness fault, both.
        FaultKind::RackLoad(_) => Some((can_fault::RACK_LOAD_STALE, PLANT_CHASSIS_STALE)),
        FaultKind::Load(_) => None,
        FaultKind::EcuCut(_) | FaultKind::EcuChecksum(_) | FaultKind::EcuCounter(_) => None,
    }
}
