//! One module per subcommand.

pub mod paper;
pub mod report;
pub mod rig;
pub mod sim;
