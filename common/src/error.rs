//! A bad configuration, by field: what every check of the contract reports (the config, its
//! faults, the gains) and what every CLI prints.

/// A bad configuration: the field (dotted path) and what is allowed.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// The config file could not be read.
    #[error("cannot read config file {path}")]
    Io {
        /// Path of the file.
        path: String,
        /// The I/O error.
        #[source]
        source: std::io::Error,
    },
    /// The text is not valid TOML.
    #[error("config is not valid TOML")]
    Syntax(#[source] toml::de::Error),
    /// A field is unknown, of the wrong type, or out of its range.
    #[error("config field `{field}`: {message}")]
    Field {
        /// Dotted path of the field, e.g. `plant.m`.
        field: String,
        /// What is wrong and what is allowed.
        message: String,
    },
    /// A `--set` argument is not of the form KEY=VALUE.
    #[error("--set `{arg}`: {message}")]
    Override {
        /// The argument as given.
        arg: String,
        /// What is wrong.
        message: String,
    },
}
