//! One module per subcommand.

pub mod paper;
pub mod rig;
pub mod sim;
