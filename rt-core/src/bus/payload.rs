//! Bus payloads: `#[repr(C)]`, `Copy`, fixed layout, no pointers, so other processes and
//! languages can map them. Every payload starts with `step` (the period index of the value,
//! see the runtime's step grid) and `seq` (the writer's publication counter, 0 = never
//! written). SI units unless the name says otherwise.

use iceoryx2::prelude::ZeroCopySend;

/// Implemented by every payload type.
pub trait BusPayload: Copy + Default + ZeroCopySend + std::fmt::Debug + 'static {
    /// Topic name (the service is `<prefix>/<TOPIC>`).
    const TOPIC: &'static str;
    /// The step the value belongs to.
    fn step(&self) -> u64;
    /// The writer's sequence number (0: never written).
    fn seq(&self) -> u64;
    /// Sets the sequence number (the writer does this).
    fn set_seq(&mut self, seq: u64);
}

macro_rules! payload {
    ($t:ty, $topic:literal) => {
        impl BusPayload for $t {
            const TOPIC: &'static str = $topic;
            #[inline]
            fn step(&self) -> u64 {
                self.step
            }
            #[inline]
            fn seq(&self) -> u64 {
                self.seq
            }
            #[inline]
            fn set_seq(&mut self, seq: u64) {
                self.seq = seq;
            }
        }
    };
}

/// Macro steps kept in the EPAS and chassis payloads' histories, newest first: a loop that was
/// stalled catches up from them instead of losing the steps it missed (8 chassis steps: 80 ms
/// at the default 10 ms).
pub const HISTORY: usize = 8;

/// Shifts `a` one place to the back (the oldest falls out) and puts `v` in front.
#[inline]
fn push_front<T: Copy>(a: &mut [T; HISTORY], v: T) {
    a.copy_within(0..HISTORY - 1, 1);
    a[0] = v;
}

/// An EPAS macro-step boundary as the chassis needs it.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct BoundaryValue {
    /// Rack velocity, m/s.
    pub rack_velocity: f64,
    /// Vehicle speed, m/s.
    pub vehicle_speed: f64,
    /// Rack position, m.
    pub rack_position: f64,
}

/// What the simulator (driver) commands: from CAN or a built-in scenario.
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[type_name("steerplant::DriverCommand")]
#[repr(C)]
pub struct DriverCommand {
    /// EPAS step this command is meant for.
    pub step: u64,
    /// Publication counter.
    pub seq: u64,
    /// Driver's steering-wheel torque, N m.
    pub steering_torque: f64,
    /// External (lane-keeping) torque request at the handwheel, N m.
    pub external_request: f64,
    /// Vehicle-speed override, m/s (used when `speed_override_valid != 0`).
    pub vehicle_speed_override: f64,
    /// 1 when the external request is enabled.
    pub external_enable: u8,
    /// 1 when `vehicle_speed_override` is valid.
    pub speed_override_valid: u8,
    /// Alive counter of the source (CAN), wraps.
    pub alive: u8,
    /// 1 while the source link is lost (CAN: no valid DRIVER_TORQUE within the timeout; the
    /// torque above is then already fading to zero).
    pub link_lost: u8,
    /// Fault bits of the source (CAN: the bridge's PS_CanFaults, `io_can::fault`).
    pub can_faults: u16,
    /// 1 when `road_friction` is valid (CAN: VEHICLE_SPEED's friction signal, fresh).
    pub road_friction_valid: u8,
    /// Padding, keep zero.
    pub _pad: u8,
    /// Monotonic time the command was received, ns (end-to-end latency).
    pub rx_time_ns: u64,
    /// Road friction seen by the simulator's tyres: a dimensionless scale on every tyre's
    /// friction coefficient, 1.0 = the configured (dry) road. Used while `road_friction_valid`.
    pub road_friction: f64,
}
payload!(DriverCommand, "driver_command");

/// EPAS mechanics and controller output of one EPAS step.
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[type_name("steerplant::EpasStatePayload")]
#[repr(C)]
pub struct EpasStatePayload {
    /// EPAS step the state belongs to (the end of step `step`).
    pub step: u64,
    /// Publication counter.
    pub seq: u64,
    /// Steering-wheel angle, rad.
    pub swa: f64,
    /// Steering-wheel angular rate, rad/s.
    pub swa_rate: f64,
    /// Torsion-bar torque, N m.
    pub torsion_bar_torque: f64,
    /// Rack position, m.
    pub rack_position: f64,
    /// Rack velocity, m/s.
    pub rack_velocity: f64,
    /// Rack force (the assist force on the rack), N.
    pub rack_force: f64,
    /// Motor speed, rad/s.
    pub motor_speed: f64,
    /// Motor torque, N m.
    pub motor_torque: f64,
    /// Monotonic time of the driver command that produced this state, ns (end-to-end).
    pub source_rx_time_ns: u64,
    /// Vehicle speed the EPAS used for this step, m/s.
    pub vehicle_speed: f64,
    /// The last macro-step boundary (a step that is a multiple of the chassis ratio) at or
    /// before `step`: the chassis step `j` needs exactly the EPAS output of step `j * ratio`,
    /// and it must not race with the next EPAS tick, so that value is carried here until the
    /// next boundary.
    pub boundary_step: u64,
    /// Rack velocity of the EPAS state at `boundary_step`, m/s.
    pub boundary_rack_velocity: f64,
    /// Vehicle speed at `boundary_step`, m/s.
    pub boundary_vehicle_speed: f64,
    /// Rack position of the EPAS state at `boundary_step`, m: a chassis that joins the grid
    /// (restart) or lost steps resynchronises its own integrated rack position to it.
    pub boundary_rack_position: f64,
    /// Bit 0: a published value was non-finite or out of its physical range and was clamped.
    pub flags: u64,
    /// Valid entries of the boundary history (0..=[`HISTORY`]).
    pub history_len: u64,
    /// The last boundaries, newest first (entry 0 is `boundary_step`'s): steps, rack
    /// velocities (m/s), vehicle speeds (m/s), rack positions (m).
    pub history_step: [u64; HISTORY],
    pub history_rack_velocity: [f64; HISTORY],
    pub history_vehicle_speed: [f64; HISTORY],
    pub history_rack_position: [f64; HISTORY],
    /// The grid instant of the tick that published this state, ns (monotonic; 0 when not
    /// from a real-time loop): the CAN link measures tick-to-wire and the phase of the
    /// simulator's frames against it.
    pub tick_scheduled_ns: u64,
}
payload!(EpasStatePayload, "epas_state");

impl EpasStatePayload {
    /// Records a new boundary (also as `boundary_*`); the oldest history entry falls out.
    pub fn push_boundary(&mut self, step: u64, value: BoundaryValue) {
        self.boundary_step = step;
        self.boundary_rack_velocity = value.rack_velocity;
        self.boundary_vehicle_speed = value.vehicle_speed;
        self.boundary_rack_position = value.rack_position;
        push_front(&mut self.history_step, step);
        push_front(&mut self.history_rack_velocity, value.rack_velocity);
        push_front(&mut self.history_vehicle_speed, value.vehicle_speed);
        push_front(&mut self.history_rack_position, value.rack_position);
        self.history_len = (self.history_len + 1).min(HISTORY as u64);
    }

    /// Copies the boundary fields and the history from `from`.
    pub fn copy_boundaries_from(&mut self, from: &EpasStatePayload) {
        self.boundary_step = from.boundary_step;
        self.boundary_rack_velocity = from.boundary_rack_velocity;
        self.boundary_vehicle_speed = from.boundary_vehicle_speed;
        self.boundary_rack_position = from.boundary_rack_position;
        self.history_len = from.history_len;
        self.history_step = from.history_step;
        self.history_rack_velocity = from.history_rack_velocity;
        self.history_vehicle_speed = from.history_vehicle_speed;
        self.history_rack_position = from.history_rack_position;
    }

    /// The boundary of EPAS step `step`, if it is still in the history.
    pub fn boundary_at(&self, step: u64) -> Option<BoundaryValue> {
        let len = (self.history_len as usize).min(HISTORY);
        (0..len)
            .find(|&i| self.history_step[i] == step)
            .map(|i| BoundaryValue {
                rack_velocity: self.history_rack_velocity[i],
                vehicle_speed: self.history_vehicle_speed[i],
                rack_position: self.history_rack_position[i],
            })
    }

    /// The oldest boundary step still in the history.
    pub fn oldest_boundary(&self) -> Option<u64> {
        let len = (self.history_len as usize).min(HISTORY);
        len.checked_sub(1).map(|i| self.history_step[i])
    }
}

/// Reduced-chassis output of one chassis step.
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[type_name("steerplant::ChassisStatePayload")]
#[repr(C)]
pub struct ChassisStatePayload {
    /// Chassis step the state belongs to (in chassis periods).
    pub step: u64,
    /// Publication counter.
    pub seq: u64,
    /// Tie-rod force along the rack, N.
    pub tie_rod_force: f64,
    /// Yaw rate, rad/s.
    pub yaw_rate: f64,
    /// Lateral velocity, m/s.
    pub lateral_velocity: f64,
    /// Lateral acceleration, m/s^2.
    pub lateral_acceleration: f64,
    /// Left road-wheel angle, rad.
    pub road_wheel_angle_left: f64,
    /// Right road-wheel angle, rad.
    pub road_wheel_angle_right: f64,
    /// Rack position the chassis used, m.
    pub rack_position: f64,
    /// Vehicle speed, m/s.
    pub vehicle_speed: f64,
    /// Power-bond energy the chassis took in over the macro step (tie-rod force x the rack
    /// velocity it used x dt), J; the EPAS compares it with its own (coupling quality).
    pub power_bond_energy: f64,
    /// The EPAS boundary step whose rack velocity this step used.
    pub epas_boundary_step: u64,
    /// Chassis loop overruns so far.
    pub overruns: u64,
    /// Macro steps the chassis lost (its EPAS input of that step was already overwritten).
    pub lost_steps: u64,
    /// Bit 0: a published value was non-finite or out of range and was clamped.
    pub flags: u64,
    /// Valid entries of the step history (0..=[`HISTORY`]).
    pub history_len: u64,
    /// The last chassis steps, newest first (entry 0 is `step`'s): stamps, tie-rod forces (N),
    /// power-bond energies (J).
    pub history_step: [u64; HISTORY],
    pub history_tie_rod_force: [f64; HISTORY],
    pub history_energy: [f64; HISTORY],
}
payload!(ChassisStatePayload, "chassis_state");

impl ChassisStatePayload {
    /// Records this payload's own step, force and energy as the newest history entry, after
    /// the history of `previous` (the last payload published).
    pub fn extend_history(&mut self, previous: &ChassisStatePayload) {
        self.history_len = previous.history_len;
        self.history_step = previous.history_step;
        self.history_tie_rod_force = previous.history_tie_rod_force;
        self.history_energy = previous.history_energy;
        push_front(&mut self.history_step, self.step);
        push_front(&mut self.history_tie_rod_force, self.tie_rod_force);
        push_front(&mut self.history_energy, self.power_bond_energy);
        self.history_len = (self.history_len + 1).min(HISTORY as u64);
    }

    /// (tie-rod force, energy) of the step stamped `step`, if it is still in the history.
    pub fn state_at(&self, step: u64) -> Option<(f64, f64)> {
        let len = (self.history_len as usize).min(HISTORY);
        (0..len)
            .find(|&i| self.history_step[i] == step)
            .map(|i| (self.history_tie_rod_force[i], self.history_energy[i]))
    }
}

/// Plant health, written by the EPAS loop.
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[type_name("steerplant::PlantStatusPayload")]
#[repr(C)]
pub struct PlantStatusPayload {
    /// EPAS step of the status.
    pub step: u64,
    /// Publication counter.
    pub seq: u64,
    /// Operating mode (runtime-defined enumeration).
    pub mode: u32,
    /// Active faults, one bit each (runtime-defined).
    pub fault_bits: u32,
    /// EPAS overruns so far.
    pub epas_overruns: u64,
    /// Chassis overruns so far.
    pub chassis_overruns: u64,
    /// Consecutive chassis steps without a fresh chassis state.
    pub stale_chassis_steps: u64,
    /// EPAS ticks so far.
    pub epas_ticks: u64,
    /// Chassis steps without fresh chassis state, over the whole run.
    pub stale_chassis_total: u64,
    /// Monotonic time of EPAS step 0, ns: the shared step grid (a restarted chassis aligns to
    /// it; CLOCK_MONOTONIC is system-wide).
    pub grid_start_ns: u64,
    /// EPAS period, ns.
    pub period_ns: u64,
    /// EPAS steps per chassis step.
    pub chassis_ratio: u64,
    /// Accumulated power-bond energy residual (EPAS - chassis) over fresh boundaries, J.
    pub energy_residual: f64,
    /// Process id of the EPAS role.
    pub epas_pid: u64,
    /// How far the EPAS grid has been slewed from `grid_start_ns + step * period_ns`, ns
    /// (phase lock to the simulator's frames, `runtime.sync = "can"`; within 3/4 of a period).
    pub grid_offset_ns: i64,
}
payload!(PlantStatusPayload, "plant_status");

/// Parameter changes one [`TuningRequestPayload`] can carry (applied together, at one tick).
pub const TUNING_MAX_CHANGES: usize = 8;
/// Slots for tunable parameters in [`TuningStatePayload`] (`runtime::tuning::TUNABLES` uses
/// the first ones; ids never change meaning, new keys take the next free id).
pub const TUNING_SLOTS: usize = 16;

/// A live parameter change request (topic `tuning_request`): written by `steerplant set` or a
/// gateway, read by the EPAS loop at its next tick. `seq` is the request's id (the writer
/// continues the topic's sequence, so ids grow across senders); the plant answers in
/// [`TuningStatePayload::request_seq`].
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[type_name("steerplant::TuningRequestPayload")]
#[repr(C)]
pub struct TuningRequestPayload {
    /// The newest EPAS step the sender saw (informational; the plant applies at its next tick).
    pub step: u64,
    /// Publication counter = request id.
    pub seq: u64,
    /// Valid entries of `key_ids`/`values` (1..=[`TUNING_MAX_CHANGES`]).
    pub count: u32,
    /// Who sent it (free text id, e.g. 1 = `steerplant set`, 2 = the zenoh gateway).
    pub source: u32,
    /// Parameter ids (`runtime::tuning::TUNABLES[id]`).
    pub key_ids: [u32; TUNING_MAX_CHANGES],
    /// Target values, in the parameter's unit.
    pub values: [f64; TUNING_MAX_CHANGES],
}
payload!(TuningRequestPayload, "tuning_request");

/// The EPAS loop's answer to tuning requests and the live values (topic `tuning_state`),
/// published when a request was handled and when a ramp has finished.
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[type_name("steerplant::TuningStatePayload")]
#[repr(C)]
pub struct TuningStatePayload {
    /// EPAS step of the publication.
    pub step: u64,
    /// Publication counter.
    pub seq: u64,
    /// `seq` of the last request handled (0: none yet).
    pub request_seq: u64,
    /// Result of that request: 0 applied, otherwise `runtime::tuning::reject` codes.
    pub result: u32,
    /// The change (index in the request) that was rejected.
    pub rejected_index: u32,
    /// The model step from which the request's ramps run (the first step computed with it).
    pub applied_step: u64,
    /// Ramp length of a change, EPAS steps.
    pub ramp_steps: u64,
    /// Changes applied so far in this run.
    pub changes_total: u64,
    /// Valid entries of `values`/`targets` (the number of tunables).
    pub tunables: u64,
    /// Each tunable's value in use now (mid-ramp or settled), by id.
    pub values: [f64; TUNING_SLOTS],
    /// Each tunable's target value, by id.
    pub targets: [f64; TUNING_SLOTS],
}
payload!(TuningStatePayload, "tuning_state");

/// Windowed latency statistics of one loop (part of [`LoopStatsPayload`]), ns.
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[type_name("steerplant::LoopWindowStats")]
#[repr(C)]
pub struct LoopWindowStats {
    /// 1 when this loop runs in the publishing process.
    pub valid: u64,
    /// Ticks in the window.
    pub ticks: u64,
    /// Wake-up latency (actual - scheduled) p50, p99, max over the window, ns.
    pub wakeup_p50_ns: u64,
    pub wakeup_p99_ns: u64,
    pub wakeup_max_ns: u64,
    /// Compute time per tick p50, p99, p99.9, max over the window, ns.
    pub compute_p50_ns: u64,
    pub compute_p99_ns: u64,
    pub compute_p999_ns: u64,
    pub compute_max_ns: u64,
    /// Overruns (late wake-ups past the next deadline): in the window, and over the run.
    pub overruns_window: u64,
    pub overruns_total: u64,
    /// Periods skipped over the run.
    pub skipped_total: u64,
    /// Ticks over the run.
    pub ticks_total: u64,
}

/// The loops' live latency (topic `loop_stats`), published by the non-RT reporter thread once
/// per report interval over the last `window_ns` (no work on the RT threads).
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[type_name("steerplant::LoopStatsPayload")]
#[repr(C)]
pub struct LoopStatsPayload {
    /// Highest EPAS step seen by the reporter.
    pub step: u64,
    /// Publication counter.
    pub seq: u64,
    /// Monotonic time of the publication, ns.
    pub time_ns: u64,
    /// Length of the window the figures cover, ns.
    pub window_ns: u64,
    /// The EPAS loop.
    pub epas: LoopWindowStats,
    /// The chassis loop.
    pub chassis: LoopWindowStats,
}
payload!(LoopStatsPayload, "loop_stats");

/// The CAN link's latency and state (topic `can_link_stats`), published once per latency
/// interval (1 s) by the link's non-RT latency writer from the histograms the link thread
/// already hands it: no work on the link thread. Latencies over the last interval, ns.
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[type_name("steerplant::CanLinkStatsPayload")]
#[repr(C)]
pub struct CanLinkStatsPayload {
    /// Intervals published (the link's own count; no EPAS step).
    pub step: u64,
    /// Publication counter.
    pub seq: u64,
    /// Length of the interval, ns.
    pub interval_ns: u64,
    /// DRIVER_TORQUE received -> the answering frame sent: samples, p50, p99, max.
    pub e2e_samples: u64,
    pub e2e_p50_ns: u64,
    pub e2e_p99_ns: u64,
    pub e2e_max_ns: u64,
    /// EPAS tick grid instant -> its STEERING_STATE sent: samples, p50, p99, max.
    pub tick_to_wire_samples: u64,
    pub tick_to_wire_p50_ns: u64,
    pub tick_to_wire_p99_ns: u64,
    pub tick_to_wire_max_ns: u64,
    /// Frames received and sent so far.
    pub frames_in: u64,
    pub frames_out: u64,
    /// 1 while the link is lost; link-lost events, CRC errors, dropped frames so far.
    pub link_lost: u64,
    pub link_lost_events: u64,
    pub crc_errors: u64,
    pub dropped: u64,
    /// 1 while the EPAS grid is phase-locked to the simulator's frames.
    pub locked: u64,
}
payload!(CanLinkStatsPayload, "can_link_stats");
