//! The library side of the `steerplant` command line: what tests and helpers in the same
//! process use (the CAN link to the plant bus and the simulator emulator).

pub mod can_link;
pub mod chassis_slot;
pub mod duration;
pub mod error_text;
pub mod zenoh_link;
