//! The zenoh session configuration behind `--zenoh [CONFIG]`.
//!
//! - nothing: peer mode, listening on [`DEFAULT_LISTEN`] only, multicast scouting off: no
//!   other host can reach the plant and the plant looks for nobody, until a user configures it;
//! - a file (`*.json5`, `*.json` or any existing path): a zenoh configuration file, taken as
//!   zenoh reads it (what it leaves out gets zenoh's own defaults, multicast scouting ON);
//! - endpoints: a comma-separated list of `listen=ENDPOINT`, `connect=ENDPOINT` or a bare
//!   `ENDPOINT` (= listen), e.g. `tcp/127.0.0.1:7450` or `listen=tcp/0.0.0.0:7447`; peer mode,
//!   multicast scouting off.

use std::path::Path;
use zenoh::config::{Config, EndPoint};

/// Where the gateway listens by default: loopback only.
pub const DEFAULT_LISTEN: &str = "tcp/127.0.0.1:7447";

/// A `--zenoh` value that is neither a readable config file nor valid endpoints.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("--zenoh `{value}`: {why}")]
pub struct ConfigError {
    pub value: String,
    pub why: String,
}

/// What `--zenoh` asked for, resolved to a zenoh [`Config`], with a line saying so.
pub struct SessionConfig {
    pub config: Config,
    /// In words, for the run's summary (`listen tcp/127.0.0.1:7447, multicast scouting off`).
    pub words: String,
}

impl std::fmt::Debug for SessionConfig {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.words)
    }
}

fn looks_like_file(v: &str) -> bool {
    v.ends_with(".json5") || v.ends_with(".json") || Path::new(v).is_file()
}

impl SessionConfig {
    /// Resolves the value of `--zenoh` (`None`: the flag alone).
    pub fn resolve(value: Option<&str>) -> Result<Self, ConfigError> {
        let err = |why: String| ConfigError {
            value: value.unwrap_or_default().to_string(),
            why,
        };
        let v = value.map(str::trim).filter(|v| !v.is_empty());
        if let Some(path) = v.filter(|v| looks_like_file(v)) {
            let config =
                Config::from_file(path).map_err(|e| err(format!("zenoh config file: {e}")))?;
            return Ok(Self {
                config,
                words: format!("zenoh config file {path}"),
            });
        }
        let mut listen = Vec::new();
        let mut connect = Vec::new();
        for item in v.unwrap_or(DEFAULT_LISTEN).split(',').map(str::trim) {
            let (list, ep) = match item.split_once('=') {
                Some(("listen", ep)) => (&mut listen, ep),
                Some(("connect", ep)) => (&mut connect, ep),
                Some((k, _)) => {
                    return Err(err(format!(
                        "`{k}=` is not an option (listen=ENDPOINT, connect=ENDPOINT, an \
                         ENDPOINT, or a .json5 config file)"
                    )))
                }
                None => (&mut listen, item),
            };
            let parsed: EndPoint = ep.parse().map_err(|e| {
                err(format!(
                    "`{ep}` is not a zenoh endpoint ({e}); e.g. tcp/127.0.0.1:7447, or a .json5 \
                     config file"
                ))
            })?;
            list.push(parsed.to_string());
        }
        let mut config = Config::default();
        let json = |l: &[String]| serde_json::to_string(l).expect("strings serialise");
        let set = |c: &mut Config, k: &str, v: &str| {
            c.insert_json5(k, v)
                .map_err(|e| err(format!("setting zenoh `{k}` to {v}: {e}")))
        };
        set(&mut config, "mode", "\"peer\"")?;
        set(&mut config, "listen/endpoints", &json(&listen))?;
        set(&mut config, "connect/endpoints", &json(&connect))?;
        set(&mut config, "scouting/multicast/enabled", "false")?;
        let mut words = Vec::new();
        if !listen.is_empty() {
            words.push(format!("listen {}", listen.join(" ")));
        }
        if !connect.is_empty() {
            words.push(format!("connect {}", connect.join(" ")));
        }
        words.push("multicast scouting off".into());
        Ok(Self {
            config,
            words: words.join(", "),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn get(c: &Config, k: &str) -> String {
        c.get_json(k).unwrap()
    }

    #[test]
    fn the_flag_alone_listens_on_loopback_with_scouting_off() {
        let s = SessionConfig::resolve(None).unwrap();
        assert_eq!(
            get(&s.config, "listen/endpoints"),
            r#"["tcp/127.0.0.1:7447"]"#
        );
        assert_eq!(get(&s.config, "connect/endpoints"), "[]");
        assert_eq!(get(&s.config, "scouting/multicast/enabled"), "false");
        assert_eq!(get(&s.config, "mode"), r#""peer""#);
        assert_eq!(s.words, "listen tcp/127.0.0.1:7447, multicast scouting off");
    }

    #[test]
    fn endpoints_listen_bare_or_named_and_connect() {
        let s =
            SessionConfig::resolve(Some("tcp/127.0.0.1:7450, connect=tcp/127.0.0.1:7451")).unwrap();
        assert_eq!(
            get(&s.config, "listen/endpoints"),
            r#"["tcp/127.0.0.1:7450"]"#
        );
        assert_eq!(
            get(&s.config, "connect/endpoints"),
            r#"["tcp/127.0.0.1:7451"]"#
        );
        assert_eq!(get(&s.config, "scouting/multicast/enabled"), "false");
    }

    #[test]
    fn a_config_file_is_read_as_zenoh_reads_it() {
        let d = test_support::ScratchDir::new("zenoh-config");
        let f = d.join("z.json5");
        std::fs::write(
            &f,
            "{ mode: 'peer', listen: { endpoints: ['tcp/127.0.0.1:7460'] }, // loopback\n }",
        )
        .unwrap();
        let s = SessionConfig::resolve(f.to_str()).unwrap();
        assert_eq!(
            get(&s.config, "listen/endpoints"),
            r#"["tcp/127.0.0.1:7460"]"#
        );
        assert!(s.words.contains("z.json5"), "{}", s.words);
    }

    #[test]
    fn bad_values_are_refused_naming_the_value() {
        for (v, what) in [
            ("tcp127.0.0.1", "is not a zenoh endpoint"),
            ("bind=tcp/127.0.0.1:1", "`bind=` is not an option"),
            ("/no/such/file.json5", "zenoh config file"),
        ] {
            let e = SessionConfig::resolve(Some(v)).unwrap_err().to_string();
            assert!(e.starts_with(&format!("--zenoh `{v}`")), "{e}");
            assert!(e.contains(what), "{v}: {e}");
        }
    }
}
