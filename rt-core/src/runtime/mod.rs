//! Real-time runtime: periodic SCHED_FIFO loops, plant bus, latency histograms.

/// Placeholder until the model lands.
#[derive(Debug, Clone, serde::Deserialize, serde::Serialize)]
#[serde(deny_unknown_fields)]
pub struct RuntimeParams {}

impl crate::config::Validate for RuntimeParams {
    fn validate(&self, _prefix: &str) -> Result<(), crate::config::ConfigError> {
        Ok(())
    }
}
