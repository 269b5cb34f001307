//! STUB of the CAN link (the CAN integration branch provides the real module with the same
//! names). `steerplant run --can/--record/--replay` calls exactly this surface:
//! [`start`], [`CanLink::join`], [`CanLinkReport::table`], [`CanLinkReport::write_files`] and
//! the report fields `iface`, `frames_in`, `frames_out`, `e2e_percentiles`.

use anyhow::{bail, Result};
use rt_core::config::PlantConfig;
use rt_core::runtime::Percentiles;
use std::path::{Path, PathBuf};
use std::sync::atomic::AtomicBool;
use std::sync::Arc;

/// What the CAN side of `steerplant run` uses.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct CanOptions {
    /// `loopback` or a SocketCAN interface name.
    pub iface: Option<String>,
    /// candump log of every frame in and out.
    pub record: Option<PathBuf>,
    /// Drive the plant from this candump log.
    pub replay: Option<PathBuf>,
    /// The DBC; the embedded one when absent.
    pub dbc: Option<PathBuf>,
}

/// A running CAN link.
pub struct CanLink {
    _never: (),
}

/// What the link measured.
#[derive(Debug, Clone, Default)]
pub struct CanLinkReport {
    pub iface: String,
    pub frames_in: u64,
    pub frames_out: u64,
    pub e2e_percentiles: Percentiles,
}

impl CanLink {
    /// Waits for the link's end (after `stop` was set).
    pub fn join(self) -> Result<CanLinkReport> {
        bail!("CAN link not built yet")
    }
}

impl CanLinkReport {
    /// A human-readable summary.
    pub fn table(&self) -> String {
        String::new()
    }
    /// Writes the link's files (end-to-end .hlog, percentiles) into `dir`.
    pub fn write_files(&self, _dir: &Path) -> Result<()> {
        Ok(())
    }
}

/// Starts the CAN link for `steerplant run`; stops when `stop` is set.
pub fn start(
    _config: &PlantConfig,
    _bus_prefix: &str,
    _options: &CanOptions,
    _stop: Arc<AtomicBool>,
) -> Result<CanLink> {
    bail!("CAN link not built yet")
}
