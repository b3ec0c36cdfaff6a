//! Watch a flight while it happens: the vehicle in Foxglove's 3D panel, the paper's plots and the
//! latency over time, served with the Foxglove SDK's WebSocket server.
//!
//! The loop is never the one that serves. A thread of its own ([`server`]) reads the truth stream
//! that the clock master publishes anyway (a read-only subscriber with a node of its own, the
//! same observer as the progress bars), decimates it to a rate a viewer takes (`--live-rate`,
//! 250 Hz by default) and hands it to the SDK, whose per-viewer backlog drops the oldest messages
//! of a slow or stalled viewer. So the tick path, its allocations and its timing figures are what
//! they are without a viewer; the process tests compare them.
//!
//! What the truth stream carries, and so what the live view can show: the true state, the applied
//! F, M and rotor speeds, the flags (held command, failsafe, saturated, skipped) and the running
//! counts of ticks on time and missed. It carries no per-tick round trip or wake-up lateness (those
//! live in the plant's records and reach `trace.mcap` after the flight); the live `/latency`
//! shows instead how late each tick's truth was published relative to the tick grid (a tick's
//! wake-up, wait for the command and step), the worst of each window, with the misses of the
//! window from the counter.
//!
//! [`topics`] builds every message once, for the live view and for `trace.mcap` alike.

use std::fmt;
use std::str::FromStr;

pub mod server;
pub mod topics;

pub use server::{LiveOptions, LiveServer};

/// Where the live view listens: `HOST:PORT` (port 0: one the system picks, printed at start).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct LiveAddr {
    /// Host or IP address to bind (`127.0.0.1` keeps it on this machine).
    pub host: String,
    /// TCP port.
    pub port: u16,
}

impl FromStr for LiveAddr {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let bad = || format!("`{s}`: expected HOST:PORT with a port from 0 to 65535, e.g. 127.0.0.1:8765");
        let (host, port) = s.rsplit_once(':').ok_or_else(bad)?;
        if host.is_empty() || host.contains(char::is_whitespace) {
            return Err(bad());
        }
        let port = port.parse::<u16>().map_err(|_| bad())?;
        Ok(Self { host: host.to_string(), port })
    }
}

impl fmt::Display for LiveAddr {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}:{}", self.host, self.port)
    }
}

/// The slowest and fastest `--live-rate` (messages per second per topic).
pub const RATE_RANGE: std::ops::RangeInclusive<i64> = 1..=1000;

/// The command-line flags of the live view, shared by `quadstep fly`, `plant-proc` and `quadstep-esc`.
#[derive(Debug, Clone, Default, clap::Args)]
pub struct LiveArgs {
    /// Serve the flight live to Foxglove (its WebSocket protocol) on HOST:PORT, e.g. 127.0.0.1:8765.
    #[arg(long, value_name = "HOST:PORT")]
    pub live: Option<LiveAddr>,
    /// Messages per second per topic sent to a live viewer: the truth stream decimated (1 to 1000).
    #[arg(long, value_name = "HZ", default_value_t = 250, requires = "live",
          value_parser = clap::value_parser!(u32).range(RATE_RANGE))]
    pub live_rate: u32,
}

impl LiveArgs {
    /// Starts the live view of `instance` when `--live` was given (before the loop starts), and
    /// says on stderr where it listens; `who` prefixes the line.
    pub fn start(&self, who: &str, instance: &str, config: &common::Config) -> Result<Option<LiveServer>, LiveError> {
        let Some(addr) = self.live.clone() else { return Ok(None) };
        let layout = match config.sim.vehicle {
            common::vehicle::Kind::Planar => "docs/foxglove-layout.json",
            common::vehicle::Kind::Quad => "docs/foxglove-layout-quad.json",
        };
        let s = LiveServer::start(LiveOptions {
            addr,
            rate_hz: self.live_rate,
            instance: instance.to_string(),
            config: config.clone(),
        })?;
        eprintln!("{who}: live view on {} (Foxglove: Open connection → Foxglove WebSocket; layout {layout})", s.url());
        Ok(Some(s))
    }
}

/// Why the live view did not start.
#[derive(Debug, thiserror::Error)]
pub enum LiveError {
    /// The vehicle cannot be drawn (a quad whose rotors cannot be laid out).
    #[error("live view: {0}")]
    Vehicle(#[source] common::ConfigError),
    /// The truth stream could not be subscribed to.
    #[error("live view: subscribing to the truth stream")]
    Truth(#[source] runtime::link::TransportError),
    /// The thread could not be started.
    #[error("live view: starting its thread")]
    Thread(#[source] std::io::Error),
    /// Its runtime could not be built.
    #[error("live view: building its runtime")]
    Runtime(#[source] std::io::Error),
    /// A channel could not be declared.
    #[error("live view: declaring topic {0}: {1}")]
    Channel(&'static str, String),
    /// The server could not listen.
    #[error("--live {0}: cannot listen: {1}")]
    Listen(String, String),
    /// The thread ended before saying whether it listens.
    #[error("live view: its thread ended during start-up")]
    Died,
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::Parser;

    #[derive(Parser)]
    struct Cli {
        #[command(flatten)]
        live: LiveArgs,
    }

    #[test]
    fn addresses_and_rates_are_checked_by_the_flags_themselves() {
        let c = Cli::try_parse_from(["x", "--live", "127.0.0.1:8765"]).unwrap();
        assert_eq!(c.live.live, Some(LiveAddr { host: "127.0.0.1".into(), port: 8765 }));
        assert_eq!(c.live.live_rate, 250);
        assert_eq!("[::1]:0".parse::<LiveAddr>().unwrap().host, "[::1]");
        let e = Cli::try_parse_from(["x", "--live", "localhost"]).err().unwrap().to_string();
        assert!(e.contains("--live") && e.contains("HOST:PORT"), "{e}");
        let e = Cli::try_parse_from(["x", "--live", "h:70000"]).err().unwrap().to_string();
        assert!(e.contains("0 to 65535"), "{e}");
        let e = Cli::try_parse_from(["x", "--live", "h:1", "--live-rate", "5000"]).err().unwrap().to_string();
        assert!(e.contains("--live-rate") && e.contains("1..=1000"), "{e}");
        let e = Cli::try_parse_from(["x", "--live-rate", "100"]).err().unwrap().to_string();
        assert!(e.contains("--live"), "{e}");
    }

    /// Collects the panel ids of a layout tree (a panel id, or a split of `first` and `second`).
    fn panels(node: &serde_json::Value, out: &mut Vec<String>) {
        match node {
            serde_json::Value::String(id) => out.push(id.clone()),
            serde_json::Value::Object(split) => {
                assert!(["row", "column"].contains(&split["direction"].as_str().unwrap_or("")), "{node}");
                panels(&split["first"], out);
                panels(&split["second"], out);
            }
            other => panic!("not a layout node: {other}"),
        }
    }

    /// `docs/foxglove-layout.json` is a layout as Foxglove exports and imports them (`configById`,
    /// `layout`, `globalVariables`, `userNodes`, `playbackConfig`), each panel of the tree has its
    /// config, and every message path a plot reads names a topic and a field that we publish.
    #[test]
    fn the_foxglove_layout_shows_only_what_the_topics_carry() {
        let planar = include_str!("../../docs/foxglove-layout.json");
        let quad = include_str!("../../docs/foxglove-layout-quad.json");
        for (text, kind) in [(planar, common::vehicle::Kind::Planar), (quad, common::vehicle::Kind::Quad)] {
            layout_shows_only_what_the_topics_carry(text, kind);
        }
    }

    /// [`the_foxglove_layout_shows_only_what_the_topics_carry`] for one vehicle's layout.
    fn layout_shows_only_what_the_topics_carry(text: &str, kind: common::vehicle::Kind) {
        let v: serde_json::Value = serde_json::from_str(text).unwrap();
        for k in ["configById", "layout", "globalVariables", "userNodes", "playbackConfig"] {
            assert!(v.get(k).is_some(), "layout without {k}");
        }
        let mut ids = Vec::new();
        panels(&v["layout"], &mut ids);
        let configs = v["configById"].as_object().unwrap();
        assert_eq!(ids.len(), configs.len(), "{ids:?}");
        for id in &ids {
            assert!(configs.contains_key(id), "{id} has no config");
        }
        for kind in ["3D!", "Plot!", "RosOut!"] {
            assert!(ids.iter().any(|id| id.starts_with(kind)), "no {kind} panel");
        }
        let mut plotted = 0;
        for (id, cfg) in configs.iter().filter(|(id, _)| id.starts_with("Plot!")) {
            // The key Foxglove and Lichtblick read a panel's title from (a `title` is ignored: every
            // plot header said just "Plot" in Lichtblick 1.10.8).
            assert!(cfg["foxglovePanelTitle"].as_str().is_some_and(|t| !t.is_empty()), "{id}: no foxglovePanelTitle");
            assert!(cfg.get("title").is_none(), "{id}: `title` is not read by the viewers");
            for p in cfg["paths"].as_array().unwrap() {
                let path = p["value"].as_str().unwrap();
                let (topic, field) = path.rsplit_once('.').unwrap();
                let t = topics::Topic::ALL
                    .into_iter()
                    .find(|t| t.name() == topic)
                    .unwrap_or_else(|| panic!("{id}: {path}: no topic {topic}"));
                let schema: serde_json::Value = serde_json::from_slice(&t.schema_for(kind).schema).unwrap();
                assert!(schema["properties"].get(field).is_some(), "{id}: {path}: {topic} has no field {field}");
                plotted += 1;
            }
        }
        assert!(plotted >= 10, "{plotted}");
        let three_d = &configs["3D!quadstep"];
        assert_eq!(three_d["topics"]["/tf"]["visible"], true);
        assert_eq!(three_d["topics"]["/scene"]["visible"], true);
        assert_eq!(configs["RosOut!events"]["topicToRender"], topics::Topic::Log.name());
    }
}
