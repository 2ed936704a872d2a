//! The one error type of the configuration: every variant names the key (or the file) and what
//! is allowed, in one line.

use thiserror::Error;

/// A configuration error: one line naming the key and the allowed values.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum ConfigError {
    /// The file could not be read.
    #[error("cannot read config {path}: {reason}")]
    Read {
        /// The path given.
        path: String,
        /// Why.
        reason: String,
    },
    /// The file is not valid TOML.
    #[error("config is not valid TOML: {0}")]
    Syntax(String),
    /// A key is unknown, missing or of the wrong type.
    #[error("config key {key}: {reason}")]
    Key {
        /// The full dotted key.
        key: String,
        /// What is wrong and what is expected.
        reason: String,
    },
    /// A value is out of range.
    #[error("config key {key} = {value} is out of range: allowed {allowed}")]
    Range {
        /// The full dotted key.
        key: String,
        /// The value given.
        value: String,
        /// The allowed values.
        allowed: String,
    },
    /// A config's `extends` chain is broken: its base cannot be read, or it extends itself.
    #[error("config {path} extends {base}: {reason}")]
    Extends {
        /// The file that names the base.
        path: String,
        /// The base, as named.
        base: String,
        /// What is wrong.
        reason: String,
    },
    /// A `--set` override is malformed.
    #[error("--set {0}: expected key=value with a dotted key, e.g. controller.gain=0.5")]
    Override(String),
}

pub(crate) fn range(key: &str, value: impl ToString, allowed: &str) -> ConfigError {
    ConfigError::Range {
        key: key.to_owned(),
        value: value.to_string(),
        allowed: allowed.to_owned(),
    }
}
