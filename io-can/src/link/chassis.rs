//! `runtime.chassis = "can"`: the link is the chassis. At each macro-step boundary the EPAS
//! reaches it publishes the [`ChassisStatePayload`] the EPAS loop reads there (stamp `m` for
//! the boundary at EPAS step `m n`, with the history the EPAS looks it up in) from the newest
//! RACK_LOAD, when that is fresh (`can.rack_load_timeout_ms`). Without a fresh one it
//! publishes nothing: the EPAS waits, then holds the force and raises its staleness fault, as
//! for a stalled built-in chassis. The EPAS's coupling predictor carries the force over the
//! macro step, whatever rate the simulator sends at.
//!
//! No allocation, no lock: called on the link thread.

use crate::RackLoadSample;
use rt_core::bus::{BusWriter, ChassisStatePayload, EpasStatePayload};

/// Largest tie-rod force published, N (the plant loops' own bound on a chassis force).
const FORCE_LIMIT: f64 = 1e5;

/// What the publisher did over the run.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize))]
pub struct CanChassisStats {
    /// Chassis steps published (boundaries with a fresh RACK_LOAD).
    pub steps_published: u64,
    /// Boundaries the EPAS passed without one (no fresh RACK_LOAD in time).
    pub boundaries_missed: u64,
    /// Times the EPAS's steps went backwards (a restarted EPAS): the history restarts.
    pub restarts: u64,
    /// Mean age of the RACK_LOAD at publication, ms.
    pub mean_age_ms: f64,
    /// Largest age of the RACK_LOAD at publication, ms.
    pub max_age_ms: f64,
}

/// The chassis-state publisher of the link (see the module documentation).
pub(crate) struct CanChassis {
    ratio: u64,
    writer: BusWriter<ChassisStatePayload>,
    last: ChassisStatePayload,
    /// The next chassis stamp to publish.
    next_step: u64,
    published: u64,
    missed: u64,
    restarts: u64,
    age_sum_ns: u64,
    age_max_ns: u64,
}

impl CanChassis {
    /// `ratio`: EPAS steps per chassis step (`runtime.chassis_ratio()`).
    pub(crate) fn new(ratio: u64, writer: BusWriter<ChassisStatePayload>) -> Self {
        Self {
            ratio: ratio.max(1),
            writer,
            last: ChassisStatePayload::default(),
            next_step: 1,
            published: 0,
            missed: 0,
            restarts: 0,
            age_sum_ns: 0,
            age_max_ns: 0,
        }
    }

    /// Looks at the newest EPAS state `e` and publishes the chassis step of its newest boundary
    /// when not yet done and `load` (the newest fresh RACK_LOAD at `now_ns`) is there.
    /// Step 0 is the EPAS's own (its initial force): the first stamp published is 1.
    pub(crate) fn update(
        &mut self,
        e: &EpasStatePayload,
        load: Option<RackLoadSample>,
        now_ns: u64,
    ) {
        if e.seq == 0 || e.history_len == 0 {
            return;
        }
        let n = self.ratio;
        let m = e.boundary_step / n;
        if m + 1 < self.next_step {
            // The EPAS restarted on a new grid: its boundaries start over.
            self.restarts += 1;
            self.last = ChassisStatePayload::default();
            self.next_step = m.max(1);
        }
        if m < self.next_step {
            return;
        }
        let Some(load) = load else {
            return;
        };
        self.missed += m - self.next_step;
        let force = if load.force_n.is_finite() {
            load.force_n.clamp(-FORCE_LIMIT, FORCE_LIMIT)
        } else {
            self.last.tie_rod_force
        };
        // The power bond over the macro step just ended: the force (trapezoid between the
        // last one published and this) times the rack's travel over the step, as the
        // built-in chassis accounts it; the EPAS compares it with its own (coupling quality).
        let previous = if self.last.seq == 0 {
            force
        } else {
            self.last.tie_rod_force
        };
        let travel = match (
            e.boundary_at(m * n),
            m.checked_sub(1).map(|p| e.boundary_at(p * n)),
        ) {
            (Some(now), Some(Some(before))) => now.rack_position - before.rack_position,
            _ => 0.0,
        };
        let mut p = ChassisStatePayload {
            step: m,
            tie_rod_force: force,
            rack_position: e.boundary_rack_position,
            vehicle_speed: e.boundary_vehicle_speed,
            power_bond_energy: 0.5 * (previous + force) * travel,
            epas_boundary_step: m.saturating_sub(1) * n,
            flags: u64::from(force != load.force_n),
            ..ChassisStatePayload::default()
        };
        p.extend_history(&self.last);
        self.writer.publish(p);
        self.last = p;
        self.next_step = m + 1;
        self.published += 1;
        let age = now_ns.saturating_sub(load.rx_ns);
        self.age_sum_ns = self.age_sum_ns.saturating_add(age);
        self.age_max_ns = self.age_max_ns.max(age);
    }

    pub(crate) fn stats(&self) -> CanChassisStats {
        CanChassisStats {
            steps_published: self.published,
            boundaries_missed: self.missed,
            restarts: self.restarts,
            mean_age_ms: if self.published == 0 {
                0.0
            } else {
                self.age_sum_ns as f64 / self.published as f64 / 1e6
            },
            max_age_ms: self.age_max_ns as f64 / 1e6,
        }
    }
}
