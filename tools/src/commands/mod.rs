//! One module per subcommand.

pub mod drive;
pub mod paper;
pub mod rig;
pub mod sim;
