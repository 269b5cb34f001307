//! Reduced chassis: nonlinear planar vehicle with Magic-Formula tyres (paper section 3, reduced).

/// Placeholder until the model lands.
#[derive(Debug, Clone, serde::Deserialize, serde::Serialize)]
#[serde(deny_unknown_fields)]
pub struct ChassisParams {}

impl crate::config::Validate for ChassisParams {
    fn validate(&self, _prefix: &str) -> Result<(), crate::config::ConfigError> {
        Ok(())
    }
}
