//! The key expressions of the gateway: `steerplant/<prefix>/v1/<topic>`. The version chunk
//! changes when a payload changes incompatibly (a field renamed, removed or re-unit-ed);
//! adding a field does not change it, so readers must ignore fields they do not know.

/// The protocol version chunk of every key.
pub const VERSION: &str = "v1";
/// The first chunk of every key.
pub const ROOT: &str = "steerplant";

/// The keys of one plant (one bus prefix).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Keys {
    base: String,
}

/// A bus prefix that cannot be part of a key expression.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error(
    "bus prefix `{prefix}` cannot name zenoh keys: {why} (key expressions are `/`-separated \
     chunks without `*`, `$`, `?`, `#`, and neither empty chunks nor a leading or trailing `/`)"
)]
pub struct PrefixError {
    /// The refused prefix.
    pub prefix: String,
    /// What is wrong with it.
    pub why: &'static str,
}

impl Keys {
    /// The keys of the plant on bus prefix `prefix` (e.g. `steerplant`).
    pub fn new(prefix: &str) -> Result<Self, PrefixError> {
        let err = |why| PrefixError {
            prefix: prefix.to_string(),
            why,
        };
        if prefix.is_empty() {
            return Err(err("it is empty"));
        }
        if prefix.chars().any(|c| matches!(c, '*' | '$' | '?' | '#')) {
            return Err(err("it holds a wildcard or reserved character"));
        }
        if prefix.split('/').any(str::is_empty) {
            return Err(err("it has an empty chunk"));
        }
        Ok(Self {
            base: format!("{ROOT}/{prefix}/{VERSION}"),
        })
    }

    /// `steerplant/<prefix>/v1`.
    pub fn base(&self) -> &str {
        &self.base
    }
    /// EPAS state (JSON, [`crate::codec::EpasStateV1`]), published by the gateway.
    pub fn epas_state(&self) -> String {
        format!("{}/state/epas", self.base)
    }
    /// Chassis state (JSON, [`crate::codec::ChassisStateV1`]), published by the gateway.
    pub fn chassis_state(&self) -> String {
        format!("{}/state/chassis", self.base)
    }
    /// Plant and gateway status (JSON, [`crate::codec::StatusV1`]), published by the gateway.
    pub fn status(&self) -> String {
        format!("{}/status", self.base)
    }
    /// Driver commands (JSON, [`crate::codec::DriverCommandV1`]), put by remote peers; the
    /// gateway subscribes only with `--zenoh-accept-commands`.
    pub fn driver_command(&self) -> String {
        format!("{}/cmd/driver", self.base)
    }
    /// Parameter changes (JSON, [`crate::codec::ParamChangeV1`]), put by remote peers; the
    /// gateway subscribes only with `--zenoh-accept-commands`.
    pub fn param_command(&self) -> String {
        format!("{}/cmd/param", self.base)
    }
    /// The plant's answer to each forwarded parameter change (JSON,
    /// [`crate::codec::ParamResultV1`]), published by the gateway.
    pub fn param_result(&self) -> String {
        format!("{}/param_result", self.base)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keys_carry_root_prefix_and_version() {
        let k = Keys::new("steerplant").unwrap();
        assert_eq!(k.epas_state(), "steerplant/steerplant/v1/state/epas");
        assert_eq!(k.chassis_state(), "steerplant/steerplant/v1/state/chassis");
        assert_eq!(k.status(), "steerplant/steerplant/v1/status");
        assert_eq!(k.driver_command(), "steerplant/steerplant/v1/cmd/driver");
        assert_eq!(k.param_command(), "steerplant/steerplant/v1/cmd/param");
        assert_eq!(k.param_result(), "steerplant/steerplant/v1/param_result");
        assert_eq!(Keys::new("rig/a").unwrap().base(), "steerplant/rig/a/v1");
    }

    #[test]
    fn prefixes_that_are_not_key_chunks_are_refused_with_the_reason() {
        for (p, why) in [
            ("", "empty"),
            ("a/*", "wildcard"),
            ("a$b", "wildcard"),
            ("a//b", "empty chunk"),
            ("/a", "empty chunk"),
            ("a/", "empty chunk"),
        ] {
            let e = Keys::new(p).unwrap_err();
            assert!(e.to_string().contains(why), "{p}: {e}");
            assert!(e.to_string().contains(&format!("`{p}`")), "{e}");
        }
    }
}
