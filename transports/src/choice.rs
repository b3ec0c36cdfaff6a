//! The one transport choice of every process that runs a loop: `--transport iceoryx2|zenoh` and
//! Zenoh's endpoints, parsed once (`TransportArgs`, flattened into each CLI) into a [`Transport`].

use runtime::link::Role;

/// Which transport a process's loop runs over.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub enum Transport {
    /// iceoryx2 shared memory on this host (the default).
    #[default]
    Iceoryx2,
    /// Zenoh between hosts ([`crate::zenoh_link`]).
    Zenoh(crate::zenoh_link::ZenohOptions),
}

impl Transport {
    /// Whether it is Zenoh.
    pub fn is_zenoh(&self) -> bool {
        matches!(self, Transport::Zenoh(_))
    }

    /// Its name as `--transport` takes it.
    pub fn name(&self) -> &'static str {
        match self {
            Transport::Iceoryx2 => "iceoryx2",
            Transport::Zenoh(_) => "zenoh",
        }
    }
}

/// Refuses a scenario fault the transport cannot carry out: over Zenoh at real-time pace the
/// controller may be on another host, so its greeting's pid is not a process the plant can signal,
/// and a `controller_stall` or `controller_kill` would silently do nothing (PROTOCOL.md §10, §11).
/// Use `drop_samples` there: the controller then sees the same gap in the ticks.
pub fn check_faults(cfg: &common::Config, transport: &Transport) -> Result<(), common::ConfigError> {
    use runtime::faults::FaultKind as K;
    if !matches!(transport, Transport::Zenoh(_)) || cfg.lockstep.pace != common::config::Pace::Realtime {
        return Ok(());
    }
    match cfg.faults.iter().enumerate().find(|(_, f)| matches!(f.kind, K::ControllerStall | K::ControllerKill)) {
        Some((i, f)) => Err(common::ConfigError::Field {
            field: format!("faults[{i}].kind"),
            message: format!(
                "{} signals the controller's process, which over --transport zenoh may be on another host; \
                 over Zenoh at real-time pace use drop_samples (the same gap in the ticks), or iceoryx2",
                f.kind.name()
            ),
        }),
        None => Ok(()),
    }
}

/// A bad transport argument, naming the flag and what it allows.
#[derive(Debug, thiserror::Error)]
pub enum TransportArgError {
    /// `--listen`, `--connect` or `--scout` without `--transport zenoh`.
    #[error("{flag} needs --transport zenoh (iceoryx2 is shared memory on this host: it has no endpoints)")]
    NeedsZenoh {
        /// The flag.
        flag: &'static str,
    },
    /// `--zenoh-config FILE` (or `ZENOH_CONFIG`) that Zenoh cannot read as its config.
    #[error("{from}{}: not a config file Zenoh can read (JSON5, or YAML by its extension): {why}", path.display())]
    ZenohConfig {
        /// Where the file was named: `--zenoh-config ` or `ZENOH_CONFIG=`.
        from: &'static str,
        /// The file.
        path: std::path::PathBuf,
        /// What Zenoh said.
        why: String,
    },
}

/// Parses `--transport`: iceoryx2, or zenoh with no options yet (the endpoint flags fill them in,
/// [`TransportArgs::choice`]), else an error listing both.
pub fn parse_transport(s: &str) -> Result<Transport, String> {
    match s {
        "iceoryx2" => Ok(Transport::Iceoryx2),
        "zenoh" => Ok(Transport::Zenoh(Default::default())),
        _ => Err(format!("`{s}`: allowed are iceoryx2 (shared memory, one host) and zenoh (TCP, two hosts)")),
    }
}

fn parse_endpoint(s: &str) -> Result<String, String> {
    crate::zenoh_link::check_endpoint(s).map(|()| s.to_string())
}

/// The transport flags of every process that runs a loop (`plant-proc`, `ctrl-proc`, `quadstep-esc`,
/// the launcher's roles): `--transport iceoryx2|zenoh`, `--listen`/`--connect ENDPOINT`, `--scout`.
#[derive(Debug, Clone, Default, clap::Args)]
pub struct TransportArgs {
    /// The loop's transport: iceoryx2 (shared memory, one host) or zenoh (TCP, two hosts).
    #[arg(long, value_name = "iceoryx2|zenoh", default_value = "iceoryx2", value_parser = parse_transport)]
    pub transport: Transport,
    /// Zenoh: an endpoint to listen on, e.g. tcp/0.0.0.0:7447 (repeatable; plant default tcp/0.0.0.0:7447).
    #[arg(long, value_name = "ENDPOINT", value_parser = parse_endpoint)]
    pub listen: Vec<String>,
    /// Zenoh: an endpoint to connect to, e.g. tcp/10.0.0.2:7447 (repeatable; controller default tcp/127.0.0.1:7447).
    #[arg(long, value_name = "ENDPOINT", value_parser = parse_endpoint)]
    pub connect: Vec<String>,
    /// Zenoh: find peers by multicast scouting too (off: only the endpoints given).
    #[arg(long)]
    pub scout: bool,
    /// Zenoh: a Zenoh config file (JSON5) as the base, e.g. for TLS or `transport.unicast.lowlatency`
    /// (default: the file of ZENOH_CONFIG, else Zenoh's defaults); the flags above are set over it.
    #[arg(long, value_name = "FILE")]
    pub zenoh_config: Option<std::path::PathBuf>,
}

impl TransportArgs {
    /// The transport of a process of `role`: Zenoh's default endpoints are the plant listening on
    /// port 7447 of every address and the controller connecting to it on this host.
    pub fn choice(&self, role: Role) -> Result<Transport, TransportArgError> {
        match self.transport {
            Transport::Iceoryx2 => {
                for (given, flag) in [
                    (!self.listen.is_empty(), "--listen"),
                    (!self.connect.is_empty(), "--connect"),
                    (self.scout, "--scout"),
                    (self.zenoh_config.is_some(), "--zenoh-config"),
                ] {
                    if given {
                        return Err(TransportArgError::NeedsZenoh { flag });
                    }
                }
                Ok(Transport::Iceoryx2)
            }
            Transport::Zenoh(_) => {
                let port = crate::zenoh_link::DEFAULT_PORT;
                let mut o = crate::zenoh_link::ZenohOptions {
                    listen: self.listen.clone(),
                    connect: self.connect.clone(),
                    scout: self.scout,
                    config_file: self.zenoh_config.clone(),
                };
                check_zenoh_config(o.config_file.as_deref())?;
                if o.listen.is_empty() && o.connect.is_empty() {
                    match role {
                        Role::Plant => o.listen.push(format!("tcp/0.0.0.0:{port}")),
                        Role::Ctrl => o.connect.push(format!("tcp/127.0.0.1:{port}")),
                    }
                }
                Ok(Transport::Zenoh(o))
            }
        }
    }

    /// The flags that give `t` back (the launcher passes them to its roles).
    pub fn to_flags(t: &Transport) -> Vec<String> {
        match t {
            Transport::Iceoryx2 => vec![],
            Transport::Zenoh(o) => {
                let mut v = vec!["--transport".to_string(), "zenoh".to_string()];
                for e in &o.listen {
                    v.extend(["--listen".to_string(), e.clone()]);
                }
                for e in &o.connect {
                    v.extend(["--connect".to_string(), e.clone()]);
                }
                if o.scout {
                    v.push("--scout".to_string());
                }
                if let Some(f) = &o.config_file {
                    v.extend(["--zenoh-config".to_string(), f.display().to_string()]);
                }
                v
            }
        }
    }
}

/// Checks the Zenoh config file a process would read, before anything waits: `given`
/// (`--zenoh-config`), else the file of `ZENOH_CONFIG`, if either is set.
pub fn check_zenoh_config(given: Option<&std::path::Path>) -> Result<(), TransportArgError> {
    let env = std::env::var_os(zenoh::Config::DEFAULT_CONFIG_PATH_ENV).map(std::path::PathBuf::from);
    let named = match (given, env) {
        (Some(p), _) => Some(("--zenoh-config ", p.to_path_buf())),
        (None, Some(p)) => Some(("ZENOH_CONFIG=", p)),
        (None, None) => None,
    };
    match named {
        Some((from, path)) => crate::zenoh_link::check_config_file(&path)
            .map_err(|why| TransportArgError::ZenohConfig { from, path, why }),
        None => Ok(()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_controller_stall_over_zenoh_at_real_time_is_refused_naming_the_fault() {
        let text = "[lockstep]\npace = \"realtime\"\n[[faults]]\nkind = \"sensor_bias\"\nstate = \"x\"\nvalue = 0.1\nat = 1.0\n\
                    [[faults]]\nkind = \"controller_stall\"\nat = 5.0\nduration = 0.05\n";
        let cfg = common::Config::from_toml_str(text).unwrap();
        let zenoh = Transport::Zenoh(Default::default());
        match check_faults(&cfg, &zenoh) {
            Err(common::ConfigError::Field { field, message }) => {
                assert_eq!(field, "faults[1].kind");
                assert!(message.contains("controller_stall") && message.contains("drop_samples"), "{message}");
            }
            other => panic!("expected the stall refused, got {other:?}"),
        }
        // iceoryx2 signals the pid of the greeting on this host; free pace flies it as samples not sent.
        assert!(check_faults(&cfg, &Transport::Iceoryx2).is_ok());
        let free = common::Config::from_toml_str(&text.replace("realtime", "free")).unwrap();
        assert!(check_faults(&free, &zenoh).is_ok());
    }
}
