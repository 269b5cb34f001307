//! `steerplant soak`: the full plant with the simulator emulator over the loopback (or a real
//! bus), a fault schedule, per-fault recovery checks and whole-run invariants.
//!
//! - [`schedule`]: the fault SPEC, the default schedule and each fault's time windows (pure);
//! - [`monitor`]: the frame-level view of both directions of the link (pure state machine,
//!   fed by a transport tap);
//! - [`invariants`]: detection/recovery per fault and the run's PASS/FAIL lines (pure);
//! - [`run`]: the orchestration over rt-core's plant loops, the CAN link and the emulator.

pub mod invariants;
pub mod monitor;
pub mod run;
pub mod schedule;
