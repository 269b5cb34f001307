//! EPAS model: 3-DOF mechanics with LuGre friction (paper section 2.1-2.2) and the discrete
//! controller (section 2.3).

/// Placeholder until the model lands.
#[derive(Debug, Clone, serde::Deserialize, serde::Serialize)]
#[serde(deny_unknown_fields)]
pub struct EpasParams {}

impl crate::config::Validate for EpasParams {
    fn validate(&self, _prefix: &str) -> Result<(), crate::config::ConfigError> {
        Ok(())
    }
}

/// Placeholder until the model lands.
#[derive(Debug, Clone, serde::Deserialize, serde::Serialize)]
#[serde(deny_unknown_fields)]
pub struct ControllerParams {}

impl crate::config::Validate for ControllerParams {
    fn validate(&self, _prefix: &str) -> Result<(), crate::config::ConfigError> {
        Ok(())
    }
}
