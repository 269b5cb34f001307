//! Configuration: TOML parsing, `--set key=value` overrides and validation.
//!
//! Every model owns its parameter struct (`#[serde(deny_unknown_fields)]`) and implements
//! [`Validate`], naming the full key path in every error. [`PlantConfig`] composes them; the
//! embedded default is `configs/default.toml`.

use serde::Deserialize;
use std::path::Path;

/// The embedded default configuration (`configs/default.toml`).
pub const DEFAULT_TOML: &str = include_str!("../../configs/default.toml");

/// What went wrong with a configuration, always naming where.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum ConfigError {
    /// The TOML did not parse or did not match the schema (unknown key, wrong type).
    #[error("{origin}: {message}")]
    Parse { origin: String, message: String },
    /// A value parsed but is outside what the physics allows.
    #[error("{key} = {value}: {reason} (allowed: {allowed})")]
    Invalid {
        key: String,
        value: String,
        reason: String,
        allowed: String,
    },
    /// A `--set` override that is malformed or names a key that does not exist.
    #[error("--set {assignment}: {reason}")]
    Override { assignment: String, reason: String },
}

/// Implemented by every parameter struct: checks physical plausibility.
/// `prefix` is the dotted key path of the struct itself (e.g. `"epas.rack"`).
pub trait Validate {
    fn validate(&self, prefix: &str) -> Result<(), ConfigError>;
}

/// Joins a key prefix and a field name: `key("epas", "rack_mass") == "epas.rack_mass"`.
pub fn key(prefix: &str, field: &str) -> String {
    if prefix.is_empty() {
        field.to_string()
    } else {
        format!("{prefix}.{field}")
    }
}

fn invalid(prefix: &str, field: &str, value: f64, reason: &str, allowed: String) -> ConfigError {
    ConfigError::Invalid {
        key: key(prefix, field),
        value: format!("{value}"),
        reason: reason.to_string(),
        allowed,
    }
}

/// Value must be finite.
pub fn finite(prefix: &str, field: &str, value: f64) -> Result<(), ConfigError> {
    if value.is_finite() {
        Ok(())
    } else {
        Err(invalid(
            prefix,
            field,
            value,
            "not a finite number",
            "any finite number".into(),
        ))
    }
}

/// Value must be finite and strictly positive.
pub fn positive(prefix: &str, field: &str, value: f64) -> Result<(), ConfigError> {
    finite(prefix, field, value)?;
    if value > 0.0 {
        Ok(())
    } else {
        Err(invalid(
            prefix,
            field,
            value,
            "must be positive",
            "> 0".into(),
        ))
    }
}

/// Value must be finite and >= 0.
pub fn non_negative(prefix: &str, field: &str, value: f64) -> Result<(), ConfigError> {
    finite(prefix, field, value)?;
    if value >= 0.0 {
        Ok(())
    } else {
        Err(invalid(
            prefix,
            field,
            value,
            "must not be negative",
            ">= 0".into(),
        ))
    }
}

/// Value must be finite and within `[lo, hi]`.
pub fn in_range(
    prefix: &str,
    field: &str,
    value: f64,
    lo: f64,
    hi: f64,
) -> Result<(), ConfigError> {
    finite(prefix, field, value)?;
    if (lo..=hi).contains(&value) {
        Ok(())
    } else {
        Err(invalid(
            prefix,
            field,
            value,
            "out of range",
            format!("{lo} ..= {hi}"),
        ))
    }
}

/// A relation between two values that must hold (e.g. static friction >= Coulomb friction).
pub fn require(
    condition: bool,
    prefix: &str,
    field: &str,
    value: f64,
    rule: &str,
) -> Result<(), ConfigError> {
    if condition {
        Ok(())
    } else {
        Err(invalid(
            prefix,
            field,
            value,
            "violates a rule",
            rule.to_string(),
        ))
    }
}

/// Parses a TOML text into a table, naming `origin` (a file path or "embedded default") on error.
pub fn parse_table(text: &str, origin: &str) -> Result<toml::Table, ConfigError> {
    text.parse::<toml::Table>().map_err(|e| ConfigError::Parse {
        origin: origin.to_string(),
        message: e.to_string(),
    })
}

/// Applies `key.path=value` to a table. The key must already exist (no typos slip through);
/// the value is parsed as a TOML value (numbers, booleans, arrays, quoted strings), and a bare
/// word is taken as a string.
pub fn apply_override(table: &mut toml::Table, assignment: &str) -> Result<(), ConfigError> {
    let fail = |reason: String| ConfigError::Override {
        assignment: assignment.to_string(),
        reason,
    };
    let (path, raw) = assignment
        .split_once('=')
        .ok_or_else(|| fail("expected key=value".into()))?;
    let path = path.trim();
    let raw = raw.trim();
    let value = parse_value(raw);
    let mut parts = path.split('.').peekable();
    let mut current = table;
    let mut walked = String::new();
    while let Some(part) = parts.next() {
        if !walked.is_empty() {
            walked.push('.');
        }
        walked.push_str(part);
        if parts.peek().is_none() {
            let slot = current
                .get_mut(part)
                .ok_or_else(|| fail(format!("unknown key `{walked}`")))?;
            if slot.is_table() {
                return Err(fail(format!("`{walked}` is a table, not a value")));
            }
            if std::mem::discriminant(slot) != std::mem::discriminant(&value)
                && !(slot.is_float() && value.is_integer())
            {
                return Err(fail(format!(
                    "`{walked}` expects a {}, got a {}",
                    slot.type_str(),
                    value.type_str()
                )));
            }
            *slot = match (&*slot, value) {
                (toml::Value::Float(_), toml::Value::Integer(i)) => toml::Value::Float(i as f64),
                (_, v) => v,
            };
            return Ok(());
        }
        current = current
            .get_mut(part)
            .and_then(|v| v.as_table_mut())
            .ok_or_else(|| fail(format!("unknown table `{walked}`")))?;
    }
    Err(fail("empty key".into()))
}

fn parse_value(raw: &str) -> toml::Value {
    let wrapped = format!("v = {raw}");
    match wrapped.parse::<toml::Table>() {
        Ok(mut t) => t
            .remove("v")
            .unwrap_or(toml::Value::String(raw.to_string())),
        Err(_) => toml::Value::String(raw.to_string()),
    }
}

/// Deserialises a table into `T` and validates it.
pub fn from_table<T>(table: toml::Table, origin: &str) -> Result<T, ConfigError>
where
    T: for<'de> Deserialize<'de> + Validate,
{
    let text = toml::to_string(&table).map_err(|e| ConfigError::Parse {
        origin: origin.to_string(),
        message: e.to_string(),
    })?;
    let value: T = toml::from_str(&text).map_err(|e| ConfigError::Parse {
        origin: origin.to_string(),
        message: e.to_string(),
    })?;
    value.validate("")?;
    Ok(value)
}

/// Loads a config: the file (or the embedded default when `path` is `None`), then the overrides
/// in order, then validation.
pub fn load<T>(path: Option<&Path>, overrides: &[String]) -> Result<T, ConfigError>
where
    T: for<'de> Deserialize<'de> + Validate,
{
    let (text, origin) = match path {
        Some(p) => (
            std::fs::read_to_string(p).map_err(|e| ConfigError::Parse {
                origin: p.display().to_string(),
                message: e.to_string(),
            })?,
            p.display().to_string(),
        ),
        None => (DEFAULT_TOML.to_string(), "embedded default".to_string()),
    };
    // Parse once directly so that schema errors carry the file's own line numbers.
    let direct: Result<T, _> = toml::from_str(&text);
    if let Err(e) = direct {
        return Err(ConfigError::Parse {
            origin,
            message: e.to_string(),
        });
    }
    let mut table = parse_table(&text, &origin)?;
    for assignment in overrides {
        apply_override(&mut table, assignment)?;
    }
    from_table(table, &origin)
}

/// The whole plant's configuration: one section per model or subsystem.
#[derive(Debug, Clone, Deserialize, serde::Serialize)]
#[serde(deny_unknown_fields)]
pub struct PlantConfig {
    /// EPAS mechanics and friction (`[epas]`).
    pub epas: crate::epas::EpasParams,
    /// EPAS controller (`[controller]`).
    pub controller: crate::epas::ControllerParams,
    /// Reduced chassis (`[chassis]`).
    pub chassis: crate::chassis::ChassisParams,
    /// Real-time runtime (`[runtime]`).
    pub runtime: crate::runtime::RuntimeParams,
    /// CAN bridge timing and limits (`[can]`; the layout is the DBC's).
    #[serde(default)]
    pub can: crate::can_params::CanParams,
}

impl Validate for PlantConfig {
    fn validate(&self, prefix: &str) -> Result<(), ConfigError> {
        self.epas.validate(&key(prefix, "epas"))?;
        self.controller.validate(&key(prefix, "controller"))?;
        self.chassis.validate(&key(prefix, "chassis"))?;
        self.runtime.validate(&key(prefix, "runtime"))?;
        self.can.validate(&key(prefix, "can"))?;
        self.check_controller_calibration(prefix)
    }
}

impl PlantConfig {
    /// The controller carries its own calibration of the mechanics (as a real ECU does); it must
    /// match the mechanics it runs on, within 1 %, or the assist map is applied to a wrong torque.
    fn check_controller_calibration(&self, prefix: &str) -> Result<(), ConfigError> {
        let c = key(prefix, "controller");
        let pairs = [
            (
                "torsion_bar_stiffness",
                self.controller.torsion_bar_stiffness,
                self.epas.column.torsion_bar_stiffness,
                "epas.column.torsion_bar_stiffness",
            ),
            (
                "motor_per_pinion",
                self.controller.motor_per_pinion,
                self.epas.motor_per_pinion(),
                "epas.rack.pinion_radius x epas.belt motor rad per rack m",
            ),
        ];
        for (field, calibrated, actual, source) in pairs {
            require(
                (calibrated / actual - 1.0).abs() <= 0.01,
                &c,
                field,
                calibrated,
                &format!("within 1 % of {source} = {actual}"),
            )?;
        }
        Ok(())
    }
}

impl PlantConfig {
    /// The embedded default configuration, validated.
    pub fn embedded_default() -> Self {
        load(None, &[]).expect("the embedded default configuration is valid (tested)")
    }
}
