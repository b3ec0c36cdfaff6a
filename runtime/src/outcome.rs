//! What each process reports at the end of a run, read back by the launcher.

use serde::{Deserialize, Serialize};

use crate::histogram::Percentiles;
use crate::realtime::Granted;
use common::metrics::FlightMetrics;

/// How a process's run ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Ending {
    /// All ticks ran.
    Completed,
    /// The flight diverged and was stopped.
    Diverged,
    /// SIGINT or SIGTERM.
    Signal,
    /// The peer process died.
    PeerDead,
    /// The peer's process lives but closed its ports on the instance: it left the run.
    PeerLeft,
    /// The plant said the run is over (controller side).
    PlantStopped,
    /// The controller said it stops (plant side), e.g. on its SIGTERM.
    PeerStopped,
    /// iceoryx2 failed mid-run; everything recorded up to there is written.
    TransportFailed,
    /// Free pace: the controller answered, but no command was valid for
    /// `lockstep.startup_timeout_ms` (every one rejected, counted by reason).
    CommandsRejected,
    /// The vehicle failed mid-run (the ESC bridge: its serial line); motors stopped where they
    /// could be, everything recorded written.
    VehicleFailed,
}

impl Ending {
    /// How a peer that is not alive went, as a run's ending (`None` while it is alive).
    #[inline]
    pub fn of_gone_peer(l: crate::link::PeerLiveness) -> Option<Ending> {
        match l {
            crate::link::PeerLiveness::Alive => None,
            crate::link::PeerLiveness::Dead => Some(Ending::PeerDead),
            crate::link::PeerLiveness::Left => Some(Ending::PeerLeft),
        }
    }

    /// The process exit code of this ending.
    pub fn exit_code(self) -> u8 {
        match self {
            Ending::Completed | Ending::Diverged | Ending::PlantStopped => 0,
            Ending::PeerStopped => EXIT_PEER_STOPPED,
            Ending::TransportFailed | Ending::CommandsRejected | Ending::VehicleFailed => EXIT_OTHER,
            Ending::PeerDead | Ending::PeerLeft => EXIT_PEER_DEAD,
            Ending::Signal => EXIT_SIGNAL,
        }
    }
}

impl std::fmt::Display for Ending {
    /// In words, as a person reads it ("completed", "the peer died").
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Ending::Completed => "completed",
            Ending::Diverged => "diverged",
            Ending::Signal => "stopped by a signal",
            Ending::PeerDead => "the peer died",
            Ending::PeerLeft => "the peer left (its process lives, its ports closed)",
            Ending::PlantStopped => "the plant ended the run",
            Ending::PeerStopped => "the controller stopped the run",
            Ending::TransportFailed => "the transport failed",
            Ending::CommandsRejected => "every command was rejected",
            Ending::VehicleFailed => "the vehicle failed",
        })
    }
}

/// `runs/<UTC timestamp>-<suffix>`.
pub fn stamped_dir(suffix: &str) -> std::path::PathBuf {
    let secs = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.as_secs());
    let (days, rem) = (secs / 86_400, secs % 86_400);
    // Civil date from days since 1970-01-01 (H. Hinnant's algorithm).
    let z = days as i64 + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z - era * 146_097;
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = doy - (153 * mp + 2) / 5 + 1;
    let m = if mp < 10 { mp + 3 } else { mp - 9 };
    let y = yoe + era * 400 + i64::from(m <= 2);
    std::path::PathBuf::from(format!(
        "runs/{y:04}{m:02}{d:02}-{:02}{:02}{:02}-{}",
        rem / 3600,
        rem % 3600 / 60,
        rem % 60,
        suffix
    ))
}

/// Writes the resolved config to `dir/config.toml` unless one is there (the launcher's own, or the
/// other side's run by hand): a run folder can be replayed whoever made it. Start-up only.
pub fn write_config_once(dir: &std::path::Path, cfg: &common::config::Config) -> std::io::Result<()> {
    use std::io::Write as _;
    std::fs::create_dir_all(dir)?;
    match std::fs::OpenOptions::new().write(true).create_new(true).open(dir.join("config.toml")) {
        Ok(mut f) => f.write_all(cfg.to_toml().as_bytes()),
        Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => Ok(()),
        Err(e) => Err(e),
    }
}

/// Exit code: bad config or arguments.
pub const EXIT_CONFIG: u8 = 2;
/// Exit code: the peer died, or left (its process lives, its ports closed).
pub const EXIT_PEER_DEAD: u8 = 3;
/// Exit code: start-up refused (protocol mismatch, peer never came, role taken).
pub const EXIT_STARTUP: u8 = 4;
/// Exit code: stopped by SIGINT/SIGTERM after writing the results.
pub const EXIT_SIGNAL: u8 = 5;
/// Exit code: the peer stopped the run early (it was told to stop).
pub const EXIT_PEER_STOPPED: u8 = 6;
/// Exit code: any other failure.
pub const EXIT_OTHER: u8 = 1;

/// Commands the plant refused, by reason.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
pub struct Rejections {
    /// A rotor speed was NaN or infinite.
    pub non_finite: u64,
    /// A rotor speed outside [Ω_min, Ω_max].
    pub out_of_range: u64,
    /// A tick later than the current one.
    pub future_tick: u64,
    /// Another protocol version in the header.
    pub wrong_version: u64,
    /// The right tick, stamped before its sample was published (answered ahead of the sample).
    #[serde(default)]
    pub before_sample: u64,
}

impl Rejections {
    /// Counts one rejected verdict; false for the verdicts that are not rejections
    /// (accept, stale, the peer's stop), which the caller handles.
    #[inline]
    pub fn count(&mut self, v: common::judge::Verdict) -> bool {
        use common::judge::Verdict as V;
        match v {
            V::NonFinite => self.non_finite += 1,
            V::OutOfRange => self.out_of_range += 1,
            V::FutureTick => self.future_tick += 1,
            V::WrongVersion => self.wrong_version += 1,
            V::BeforeSample => self.before_sample += 1,
            V::Accept | V::Stale | V::PeerStop => return false,
        }
        true
    }

    /// All rejections.
    pub fn total(&self) -> u64 {
        self.non_finite + self.out_of_range + self.future_tick + self.wrong_version + self.before_sample
    }
}

impl std::fmt::Display for Rejections {
    /// "0", or "3 (2 non-finite, 1 out of range)": the total, then each reason that occurred.
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}", self.total())?;
        let parts: Vec<String> = [
            (self.non_finite, "non-finite"),
            (self.out_of_range, "out of range"),
            (self.future_tick, "for a future tick"),
            (self.wrong_version, "of another protocol version"),
            (self.before_sample, "sent before their sample"),
        ]
        .iter()
        .filter(|(n, _)| *n > 0)
        .map(|(n, what)| format!("{n} {what}"))
        .collect();
        if !parts.is_empty() {
            write!(f, " ({})", parts.join(", "))?;
        }
        Ok(())
    }
}

/// What the ground saw of a flight: how often the vehicle came down on it from the air, how fast.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, Default)]
pub struct Ground {
    /// Times it came down from the air (a start on the ground is none).
    pub touchdowns: u64,
    /// The fastest touchdown: the downward speed just before it (m/s).
    pub fastest_touchdown_mps: f64,
    /// The last touchdown's downward speed (m/s).
    pub last_touchdown_mps: f64,
    /// Whether it rested on the ground when the flight ended.
    pub on_ground_at_end: bool,
}

/// The plant's results.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PlantResult {
    /// How the run ended.
    pub ending: Ending,
    /// Ticks run.
    pub ticks: u64,
    /// Ticks whose command arrived in time.
    pub on_time: u64,
    /// Ticks whose command did not arrive in time (the last valid command was held).
    pub deadline_misses: u64,
    /// Commands for an earlier tick, dropped.
    pub stale_commands: u64,
    /// Commands refused before reaching the dynamics.
    pub rejected: Rejections,
    /// Ticks flown under the failsafe policy.
    pub failsafe_ticks: u64,
    /// Times the plant entered failsafe.
    pub failsafe_entries: u64,
    /// Times valid commands came back and the plant left failsafe (a controller took over).
    pub failsafe_exits: u64,
    /// Whether the run ended in failsafe.
    pub in_failsafe_at_end: bool,
    /// Liveness scans that found the controller not alive.
    pub controller_seen_dead: u64,
    /// First tick of each failsafe entry (up to 64).
    pub failsafe_entered_at: Vec<u64>,
    /// First tick of each failsafe exit (up to 64).
    pub failsafe_left_at: Vec<u64>,
    /// The transport error that ended the run, if one did.
    pub transport_error: Option<String>,
    /// Table 3 metrics of the true flight.
    pub metrics: FlightMetrics,
    /// Sample published → command received (ns).
    pub round_trip: Percentiles,
    /// Actual wake − t_k (real-time pace) (ns).
    pub wake_lateness: Percentiles,
    /// Command deadline − command arrival (real-time pace) (ns).
    pub slack: Percentiles,
    /// Real-time set-up granted.
    pub realtime: Granted,
    /// Allocations inside the tick loop after the first 100 ticks (iceoryx2 0.10 makes one per loan).
    pub allocations_in_loop: u64,
    /// iceoryx2 loans (sample and truth sends) in the same stretch of the loop.
    pub loans_in_loop: u64,
    /// Peak, resident and locked memory when the loop ended (`peak_rss_kib`, `rss_kib`,
    /// `locked_kib` in the JSON).
    #[serde(flatten)]
    pub memory: crate::realtime::Memory,
    /// Page faults of the loop's thread after the first 100 ticks: 0 when the tick touched only
    /// pages already resident.
    #[serde(default)]
    pub page_faults_in_loop: u64,
    /// Wall time of the tick loop (ns).
    pub loop_ns: u64,
    /// CPU time of the loop's thread over the loop's wall time (1.0: a core busy all the time).
    #[serde(default)]
    pub cpu_share: f64,
    /// The ground's account (a vehicle with a ground: `quad.ground`), from the plant's truth.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub ground: Option<Ground>,
    /// Ticks the plant itself was late for: skipped ticks plus samples published more than
    /// `lockstep.publish_slack_us` after t_k (real-time pace).
    #[serde(default)]
    pub plant_overruns: u64,
    /// Ticks integrated with the held command without a sample, because the plant ran more than
    /// `lockstep.max_lag_ticks` behind wall time (also counted in `deadline_misses`: nothing fresh
    /// was applied; the controller's own misses are `deadline_misses − skipped_ticks`).
    #[serde(default)]
    pub skipped_ticks: u64,
    /// Sample published − t_k (ns), real-time pace: the plant's own lateness.
    #[serde(default)]
    pub publish_lateness: Percentiles,
    /// The deadline wait's margin at the end (ns; 0 for the other waits).
    #[serde(default)]
    pub wake_margin_ns: u64,
    /// What a scenario's faults did, counted where they acted (all 0 without faults).
    #[serde(default)]
    pub faults: crate::faults::FaultCounts,
    /// Ticks flown but not recorded because the record writer fell a whole ring behind at real
    /// time (the loop never waits for it; see `runtime::spool`).
    #[serde(default)]
    pub records_dropped: u64,
}

/// The controller's results.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CtrlResult {
    /// How the run ended.
    pub ending: Ending,
    /// Samples answered.
    pub answered: u64,
    /// Samples refused (other protocol version).
    pub rejected_samples: u64,
    /// Sample received → command published (ns).
    pub compute: Percentiles,
    /// Sample stamp → receipt (ns).
    pub one_way: Percentiles,
    /// Real-time set-up granted.
    pub realtime: Granted,
    /// Allocations inside the loop after the first 100 samples (iceoryx2 0.10 makes one per loan).
    pub allocations_in_loop: u64,
    /// iceoryx2 loans (command sends) in the same stretch.
    pub loans_in_loop: u64,
    /// Peak, resident and locked memory when the loop ended (`peak_rss_kib`, `rss_kib`,
    /// `locked_kib` in the JSON).
    #[serde(flatten)]
    pub memory: crate::realtime::Memory,
    /// Page faults of the loop's thread after the first 100 ticks: 0 when the tick touched only
    /// pages already resident.
    #[serde(default)]
    pub page_faults_in_loop: u64,
    /// Last tick answered.
    pub last_tick: Option<u64>,
    /// The transport error that ended the run, if one did.
    pub transport_error: Option<String>,
    /// CPU time of the loop's thread over the loop's wall time.
    #[serde(default)]
    pub cpu_share: f64,
    /// The deadline wait's margin at the end (ns; 0 for the other waits).
    #[serde(default)]
    pub wake_margin_ns: u64,
    /// Samples answered but not recorded because the record writer fell a whole ring behind at
    /// real time (the loop never waits for it; see `runtime::spool`).
    #[serde(default)]
    pub records_dropped: u64,
}

/// Writes a result as pretty JSON to `path` (via a temporary file, so a reader never sees half).
pub fn write_json<T: Serialize>(path: &std::path::Path, v: &T) -> std::io::Result<()> {
    let tmp = path.with_extension("json.tmp");
    let text = serde_json::to_string_pretty(v).map_err(std::io::Error::other)?;
    std::fs::write(&tmp, text)?;
    std::fs::rename(&tmp, path)
}

/// An error and its sources, `outer: inner: …` (what a report says of an error that ended a run).
pub fn error_chain(e: &(dyn std::error::Error + 'static)) -> String {
    let mut s = e.to_string();
    let mut src = e.source();
    while let Some(inner) = src {
        s.push_str(": ");
        s.push_str(&inner.to_string());
        src = inner.source();
    }
    s
}
