//! steerplant's remote access over Eclipse Zenoh: a gateway thread between the plant bus
//! (iceoryx2 blackboards, rt-core) and zenoh peers on other processes or hosts.
//!
//! - [`keys`]: the key expressions, `steerplant/<prefix>/v1/...`;
//! - [`codec`]: the JSON payloads (state, status, commands) and their checks;
//! - [`remote_driver`]: a remote command stream's timeout and fade;
//! - [`tuning`]: parameter changes into the plant's live-tuning channel;
//! - [`config`]: what `--zenoh [CONFIG]` means as a zenoh session configuration;
//! - [`gateway`]: the thread.
//!
//! The protocol is documented in docs/zenoh.md.

pub mod codec;
pub mod config;
pub mod gateway;
pub mod keys;
pub mod remote_driver;
pub mod tuning;

pub use config::SessionConfig;
pub use gateway::{Gateway, GatewayError, GatewayOptions, GatewayReport, DEFAULT_RATE_HZ};
pub use keys::Keys;
