//! Scenarios: a flight with timed faults and pass criteria, and `quadstep test`, which runs a
//! battery of them over seeds and repeats, prints a table and writes JUnit XML.
//!
//! A scenario file (TOML) holds `name`, `description`, `controller`, `sets` (`--set` overrides),
//! a `[config]` table (any config section), `[[faults]]` (see `common::faults`) and
//! `[criteria]` ([`Criteria`]). The faults become the config's own `faults`, so the plant
//! process reads them from the resolved `config.toml` like any other setting: the clock master
//! injects them, in-process and over two processes alike.
//!
//! Every criterion is measured from what the plant applied and measured (its truth, its tick
//! accounting), never from the controller's telemetry or the faults' own counts.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Mutex;

use anyhow::{Context, Result};
use common::config::{Config, ControllerKind, Pace};
use common::faults::FaultConfig;
use common::metrics::TraceRow;
use runtime::outcome::{Ending, PlantResult};
use serde::{Deserialize, Serialize};

use crate::sim::Keep;

/// A scenario file that cannot be used: the file, the field and what is allowed.
#[derive(Debug, thiserror::Error)]
pub enum ScenarioError {
    /// The file or folder could not be read.
    #[error("cannot read scenario {path}")]
    Io {
        /// Its path.
        path: String,
        /// The I/O error.
        #[source]
        source: std::io::Error,
    },
    /// A field of the scenario (outside its config) is wrong.
    #[error("scenario {path}: `{field}`: {message}")]
    Field {
        /// Its path.
        path: String,
        /// The field, e.g. `criteria.rmse_x_max`.
        field: String,
        /// What is wrong and what is allowed.
        message: String,
    },
    /// Its config (with its faults) is refused.
    #[error("scenario {path}: its config")]
    Config {
        /// Its path.
        path: String,
        /// The config error, naming the field.
        #[source]
        source: common::ConfigError,
    },
    /// No scenario file was found.
    #[error("no scenario (*.toml) in {0}")]
    Empty(String),
    /// A command-line value out of its range.
    #[error("{0}")]
    Argument(String),
}

fn yes() -> bool {
    true
}

/// What a flight must do to pass. Absent criteria are not checked.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Criteria {
    /// x-RMSE of the true flight at most this (m).
    #[serde(default)]
    pub rmse_x_max: Option<f64>,
    /// z-RMSE at most this (m).
    #[serde(default)]
    pub rmse_z_max: Option<f64>,
    /// From this time on (s), …
    #[serde(default)]
    pub settle_time: Option<f64>,
    /// … max(|x − x_d|, |y − y_d|, |z − z_d|) of the truth at most this (m; the planar y is 0).
    #[serde(default)]
    pub max_error_after_settle: Option<f64>,
    /// Deadline misses at most this many (every tick without a fresh command, faults' included).
    #[serde(default)]
    pub deadline_misses_max: Option<u64>,
    /// The plant must enter its failsafe (true) or must never (false).
    #[serde(default)]
    pub failsafe: Option<bool>,
    /// After the last fault ends, the error is back within `recover_band` for good within this (s).
    #[serde(default)]
    pub recover_within: Option<f64>,
    /// The band of `recover_within` (m).
    #[serde(default)]
    pub recover_band: Option<f64>,
    /// The flight must not diverge (default true).
    #[serde(default = "yes")]
    pub no_divergence: bool,
}

impl Default for Criteria {
    fn default() -> Self {
        Self {
            rmse_x_max: None,
            rmse_z_max: None,
            settle_time: None,
            max_error_after_settle: None,
            deadline_misses_max: None,
            failsafe: None,
            recover_within: None,
            recover_band: None,
            no_divergence: true,
        }
    }
}

/// One criterion of one run: what was measured, against what.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Check {
    /// The criterion's name, e.g. `rmse_x`.
    pub name: String,
    /// The measured value (NaN: it could not be measured; infinite: never).
    pub value: f64,
    /// The bound as written, e.g. `≤ 0.05`.
    pub bound: String,
    /// Whether it held.
    pub pass: bool,
}

impl Check {
    fn new(name: &str, value: f64, bound: String, pass: bool) -> Self {
        Self { name: name.into(), value, bound, pass }
    }

    /// "rmse_x = 0.1234 (≤ 0.05)".
    pub fn line(&self) -> String {
        format!("{} = {} ({})", self.name, fmt_value(self.value), self.bound)
    }
}

fn fmt_value(v: f64) -> String {
    if v.is_nan() {
        "n/a".into()
    } else if v.is_infinite() {
        "never".into()
    } else if v == v.trunc() && v.abs() < 1e12 {
        format!("{v:.0}")
    } else {
        format!("{v:.4}")
    }
}

/// A scenario ready to fly.
#[derive(Debug, Clone)]
pub struct Scenario {
    /// Its name (the file's `name`, else the file stem).
    pub name: String,
    /// The file.
    pub path: PathBuf,
    /// What it is about.
    pub description: String,
    /// The config with the faults, every other value as given (seed and pace are set per run).
    pub config: Config,
    /// The controller that flies it.
    pub controller: ControllerKind,
    /// Its pass criteria.
    pub criteria: Criteria,
}

const TOP_KEYS: [&str; 7] = ["name", "description", "controller", "sets", "config", "faults", "criteria"];

impl Scenario {
    /// Reads and checks a scenario file; `sets` are further `--set` overrides (the command line's).
    pub fn load(path: &Path, sets: &[String]) -> Result<Self, ScenarioError> {
        let p = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|source| ScenarioError::Io { path: p.clone(), source })?;
        Self::parse(&text, path, sets)
    }

    /// [`Scenario::load`] of the text of `path`.
    pub fn parse(text: &str, path: &Path, sets: &[String]) -> Result<Self, ScenarioError> {
        let p = path.display().to_string();
        let bad = |field: &str, message: String| ScenarioError::Field { path: p.clone(), field: field.into(), message };
        let mut top: toml::Table = text.parse().map_err(|e: toml::de::Error| bad("(syntax)", e.to_string()))?;
        if let Some(k) = top.keys().find(|k| !TOP_KEYS.contains(&k.as_str())) {
            return Err(bad(k, format!("unknown; a scenario has {}", TOP_KEYS.join(", "))));
        }
        let string = |top: &toml::Table, k: &str| -> Result<Option<String>, ScenarioError> {
            match top.get(k) {
                None => Ok(None),
                Some(toml::Value::String(s)) => Ok(Some(s.clone())),
                Some(v) => Err(bad(k, format!("must be a string, got {}", v.type_str()))),
            }
        };
        let stem = path.file_stem().map_or_else(|| "scenario".into(), |s| s.to_string_lossy().into_owned());
        let name = string(&top, "name")?.unwrap_or(stem);
        if name.is_empty() || !name.chars().all(|c| c.is_ascii_alphanumeric() || "_-.".contains(c)) {
            return Err(bad(
                "name",
                format!("must be letters, digits, `_`, `-` or `.`, got `{}`", name.escape_debug()),
            ));
        }
        let description = string(&top, "description")?.unwrap_or_default();
        let controller = match string(&top, "controller")? {
            None => None,
            Some(c) => Some(<ControllerKind as clap::ValueEnum>::from_str(&c, false).map_err(|_| {
                bad("controller", format!("must be one of cpid, ibc, aibc, got `{}`", c.escape_debug()))
            })?),
        };
        let mut all_sets: Vec<String> = match top.remove("sets") {
            None => Vec::new(),
            Some(toml::Value::Array(a)) => a
                .into_iter()
                .enumerate()
                .map(|(i, v)| match v {
                    toml::Value::String(s) => Ok(s),
                    v => Err(bad(&format!("sets[{i}]"), format!("must be a string KEY=VALUE, got {}", v.type_str()))),
                })
                .collect::<Result<_, _>>()?,
            Some(v) => return Err(bad("sets", format!("must be an array of KEY=VALUE strings, got {}", v.type_str()))),
        };
        all_sets.extend(sets.iter().cloned());
        let mut cfg_table = match top.remove("config") {
            None => toml::Table::new(),
            Some(toml::Value::Table(t)) => t,
            Some(v) => return Err(bad("config", format!("must be a table of config sections, got {}", v.type_str()))),
        };
        if cfg_table.contains_key("faults") {
            return Err(bad("config.faults", "write the faults as [[faults]] at the top of the scenario".into()));
        }
        if let Some(f) = top.remove("faults") {
            cfg_table.insert("faults".into(), f);
        }
        let criteria: Criteria = match top.remove("criteria") {
            None => Criteria::default(),
            Some(v) => serde_path_to_error::deserialize(v).map_err(|e| {
                let field = format!("criteria.{}", e.path());
                bad(&field, e.into_inner().to_string())
            })?,
        };
        let text = toml::to_string(&cfg_table).map_err(|e| bad("config", e.to_string()))?;
        let config = Config::from_toml_str_with(&text, &all_sets)
            .map_err(|source| ScenarioError::Config { path: p.clone(), source })?;
        criteria.validate(&config).map_err(|(field, message)| bad(&field, message))?;
        let controller = controller.unwrap_or(config.controller.kind);
        Ok(Self { name, path: path.to_path_buf(), description, config, controller, criteria })
    }

    /// The config of one run: this scenario's at `seed`, `pace` and `speed`.
    pub fn run_config(&self, seed: u64, pace: Pace, speed: Option<f64>) -> Result<Config, ScenarioError> {
        let mut c = self.config.clone();
        c.sim.seed = seed;
        c.lockstep.pace = pace;
        if pace == Pace::Free {
            // Free pace has no clock to speed up: a scenario's `lockstep.speed` is for its real-time runs.
            c.lockstep.speed = 1.0;
        }
        c.controller.kind = self.controller;
        if let Some(s) = speed {
            c.lockstep.speed = s;
        }
        c.validate().map_err(|source| ScenarioError::Config { path: self.path.display().to_string(), source })?;
        Ok(c)
    }
}

impl Criteria {
    /// Checks every bound against its range and the flight of `cfg`: `(field, message)`.
    pub fn validate(&self, cfg: &Config) -> Result<(), (String, String)> {
        let f = |n: &str| format!("criteria.{n}");
        let pos = |n: &str, v: Option<f64>, hi: f64| match v {
            Some(v) if !(v.is_finite() && v > 0.0 && v <= hi) => {
                Err((f(n), format!("must be a finite number in (0, {hi}], got {v}")))
            }
            _ => Ok(()),
        };
        pos("rmse_x_max", self.rmse_x_max, 100.0)?;
        pos("rmse_z_max", self.rmse_z_max, 100.0)?;
        pos("max_error_after_settle", self.max_error_after_settle, 100.0)?;
        pos("recover_within", self.recover_within, 86_400.0)?;
        pos("recover_band", self.recover_band, 100.0)?;
        let end = cfg.sim.duration;
        match (self.settle_time, self.max_error_after_settle) {
            (Some(t), Some(_)) if !(t.is_finite() && (0.0..=end).contains(&t)) => {
                return Err((f("settle_time"), format!("must be in [0, {end}] s (sim.duration), got {t}")))
            }
            (Some(_), None) => return Err((f("max_error_after_settle"), "settle_time needs it".into())),
            (None, Some(_)) => return Err((f("settle_time"), "max_error_after_settle needs it".into())),
            _ => {}
        }
        match (self.recover_within, self.recover_band) {
            (Some(_), None) => return Err((f("recover_band"), "recover_within needs it (m)".into())),
            (None, Some(_)) => return Err((f("recover_within"), "recover_band needs it (s)".into())),
            (Some(_), Some(_)) => {
                if cfg.faults.is_empty() {
                    return Err((f("recover_within"), "there is no fault to recover from".into()));
                }
                let last = cfg.sim.ticks().saturating_sub(1);
                if cfg.faults.iter().any(|x| x.duration.is_none() || x.window(cfg.sim.h).1 > last) {
                    return Err((f("recover_within"), "a fault lasts to the end: nothing to recover after".into()));
                }
            }
            _ => {}
        }
        if let Some(n) = self.deadline_misses_max {
            if n > cfg.sim.ticks() {
                return Err((
                    f("deadline_misses_max"),
                    format!("must be in [0, {}] (the ticks), got {n}", cfg.sim.ticks()),
                ));
            }
        }
        Ok(())
    }

    /// The checks of one run from the plant's result and its true trace.
    pub fn evaluate(&self, r: &PlantResult, rows: &[TraceRow], faults: &[FaultConfig], h: f64) -> Vec<Check> {
        let mut out = Vec::new();
        let le = |v: f64, b: f64| v.is_finite() && v <= b;
        if let Some(b) = self.rmse_x_max {
            out.push(Check::new("rmse_x", r.metrics.rmse_x, format!("≤ {b}"), le(r.metrics.rmse_x, b)));
        }
        if let Some(b) = self.rmse_z_max {
            out.push(Check::new("rmse_z", r.metrics.rmse_z, format!("≤ {b}"), le(r.metrics.rmse_z, b)));
        }
        if let (Some(t), Some(b)) = (self.settle_time, self.max_error_after_settle) {
            let after: Vec<f64> = rows.iter().filter(|w| w.t >= t - 0.5 * h).map(error).collect();
            // A flight that ended before the settling time is not settled (NaN fails).
            let worst = if after.is_empty() { f64::NAN } else { after.iter().fold(0.0, |a: f64, &e| a.max(e)) };
            out.push(Check::new("error_after_settle", worst, format!("≤ {b} m from {t} s"), le(worst, b)));
        }
        if let Some(b) = self.deadline_misses_max {
            out.push(Check::new("deadline_misses", r.deadline_misses as f64, format!("≤ {b}"), r.deadline_misses <= b));
        }
        if let Some(want) = self.failsafe {
            let entered = r.failsafe_entries > 0;
            let bound = if want { "want ≥ 1" } else { "want 0" };
            out.push(Check::new("failsafe_entries", r.failsafe_entries as f64, bound.into(), entered == want));
        }
        if let (Some(within), Some(band)) = (self.recover_within, self.recover_band) {
            let end = faults.iter().map(|f| f.window(h).1).max().unwrap_or(0) as f64 * h;
            let v = recovery_time(rows, end, band, h);
            out.push(Check::new("recovery_s", v, format!("≤ {within} s, band {band} m"), le(v, within)));
        }
        if self.no_divergence {
            let diverged = r.metrics.diverged.is_some() || r.ending == Ending::Diverged;
            out.push(Check::new("diverged", f64::from(u8::from(diverged)), "want 0".into(), !diverged));
        }
        out
    }
}

/// max(|x − x_d|, |y − y_d|, |z − z_d|) of a row of the truth (the planar vehicle's y is 0).
fn error(w: &TraceRow) -> f64 {
    let e = (w.x - w.x_d).abs().max((w.y - w.y_d).abs()).max((w.z - w.z_d).abs());
    if e.is_nan() {
        f64::INFINITY
    } else {
        e
    }
}

/// Seconds after `end` until the error is within `band` for good (0 if it never left; infinite
/// if it is out of the band at the last row, or the flight ended before `end`).
pub fn recovery_time(rows: &[TraceRow], end: f64, band: f64, h: f64) -> f64 {
    let Some(last) = rows.last() else { return f64::INFINITY };
    if last.t + 0.5 * h < end {
        return f64::INFINITY;
    }
    match rows.iter().rposition(|w| error(w) > band) {
        None => 0.0,
        Some(i) if i + 1 == rows.len() => f64::INFINITY,
        Some(i) => (rows[i + 1].t - end).max(0.0),
    }
}

/// What `quadstep test` was asked to do.
#[derive(Debug, Clone)]
pub struct TestOptions {
    /// Scenario files and folders (every `*.toml` inside, sorted).
    pub paths: Vec<PathBuf>,
    /// Runs per scenario and seed.
    pub repeat: u32,
    /// Seeds (default: each scenario's own `sim.seed`).
    pub seeds: Option<Seeds>,
    /// Flights at once (free pace).
    pub jobs: usize,
    /// free: in-process, deterministic; realtime: two processes through the launcher.
    pub pace: Pace,
    /// Real-time speed factor (`lockstep.speed`).
    pub speed: Option<f64>,
    /// `--set` overrides for every scenario.
    pub sets: Vec<String>,
    /// Where the run folders go.
    pub out: PathBuf,
    /// JUnit XML to write.
    pub junit: Option<PathBuf>,
    /// Your controller (`--controller-cmd`) instead of each scenario's; every run flies as two processes.
    pub controller_cmd: Option<String>,
    /// The name `controller_cmd`'s runs report when it is quadstep's own (`betaflight`).
    pub controller_name: Option<&'static str>,
    /// Only the scenarios that fly this vehicle (their `sim.vehicle`, after `sets`); `None`: all.
    pub vehicle: Option<common::vehicle::Kind>,
}

/// One run of one scenario.
#[derive(Debug, Clone, Serialize)]
pub struct RunOutcome {
    /// The scenario's name.
    pub scenario: String,
    /// The seed.
    pub seed: u64,
    /// Which repeat (0-based).
    pub repeat: u32,
    /// Every criterion, measured.
    pub checks: Vec<Check>,
    /// Why the run could not be judged (the flight could not be run, or a side left no results).
    pub error: Option<String>,
    /// Its folder.
    pub dir: PathBuf,
    /// Wall time (s).
    pub wall_s: f64,
    /// Hash of the true trace's bits (free pace: repeats must agree).
    pub trace_hash: u64,
    /// Ticks flown.
    pub ticks: u64,
    /// How the plant's run ended.
    pub ending: Option<Ending>,
}

impl RunOutcome {
    /// Every criterion held and nothing failed.
    pub fn passed(&self) -> bool {
        self.error.is_none() && self.checks.iter().all(|c| c.pass)
    }

    /// The first failing criterion (or the error), for a table or a JUnit message.
    pub fn failure(&self) -> Option<String> {
        if let Some(e) = &self.error {
            return Some(e.clone());
        }
        let bad: Vec<String> = self.checks.iter().filter(|c| !c.pass).map(Check::line).collect();
        (!bad.is_empty()).then(|| bad.join("; "))
    }
}

/// The whole battery.
#[derive(Debug, Clone, Serialize)]
pub struct TestReport {
    /// Pace of every run.
    pub pace: &'static str,
    /// Every run, by scenario, seed and repeat.
    pub runs: Vec<RunOutcome>,
    /// The scenarios in order, with their descriptions.
    pub scenarios: Vec<(String, String)>,
    /// The folder of the run folders.
    pub out: PathBuf,
}

impl TestReport {
    /// Whether every run passed.
    pub fn passed(&self) -> bool {
        self.runs.iter().all(RunOutcome::passed)
    }

    /// The table: per scenario, runs passed and failed, each criterion's worst value, the folder.
    pub fn table(&self) -> String {
        let mut s = format!(
            "quadstep test: {} scenarios, {} runs, {} pace\n",
            self.scenarios.len(),
            self.runs.len(),
            self.pace
        );
        // The name column as wide as the longest name (22 at least), so the columns line up.
        let w = self.scenarios.iter().map(|(n, _)| n.chars().count()).max().unwrap_or(0).max(22);
        s.push_str(&format!("{:<w$} {:>5} {:>5} {:>5}  worst of each criterion\n", "scenario", "runs", "pass", "fail"));
        for (name, _) in &self.scenarios {
            let runs: Vec<&RunOutcome> = self.runs.iter().filter(|r| &r.scenario == name).collect();
            let pass = runs.iter().filter(|r| r.passed()).count();
            let mut worst: BTreeMap<&str, &Check> = BTreeMap::new();
            for c in runs.iter().flat_map(|r| &r.checks) {
                let e = worst.entry(c.name.as_str()).or_insert(c);
                // The worst: a failing one first, then the largest value (NaN counts as worst).
                let worse = (!c.pass && e.pass) || (c.pass == e.pass && (c.value > e.value || c.value.is_nan()));
                if worse {
                    *e = c;
                }
            }
            let lines: Vec<String> =
                worst.values().map(|c| format!("{}{}", if c.pass { "" } else { "FAIL " }, c.line())).collect();
            s.push_str(&format!(
                "{:<w$} {:>5} {:>5} {:>5}  {}\n",
                name,
                runs.len(),
                pass,
                runs.len() - pass,
                if lines.is_empty() { "(no criteria)".into() } else { lines.join(", ") }
            ));
            for r in runs.iter().filter(|r| r.error.is_some()) {
                s.push_str(&format!(
                    "{:<w$} seed {} run {}: {}\n",
                    "",
                    r.seed,
                    r.repeat,
                    r.error.as_deref().unwrap_or("")
                ));
            }
        }
        let failed = self.runs.iter().filter(|r| !r.passed()).count();
        s.push_str(&format!(
            "{} of {} runs passed; run folders: {}/<scenario>/seed-<seed>-run-<n>/\n",
            self.runs.len() - failed,
            self.runs.len(),
            self.out.display()
        ));
        if failed > 0 {
            for r in self.runs.iter().filter(|r| !r.passed()).take(10) {
                s.push_str(&format!(
                    "  FAILED {} seed {} run {}: {} ({})\n",
                    r.scenario,
                    r.seed,
                    r.repeat,
                    r.failure().unwrap_or_default(),
                    r.dir.display()
                ));
            }
        }
        s
    }

    /// JUnit XML: a `testsuite` per scenario, a `testcase` per seed and repeat, the failing
    /// criteria and their values in the `failure` message; a run that could not be judged is an `error`.
    pub fn junit(&self) -> String {
        let failures = self.runs.iter().filter(|r| r.error.is_none() && !r.passed()).count();
        let errors = self.runs.iter().filter(|r| r.error.is_some()).count();
        let time: f64 = self.runs.iter().map(|r| r.wall_s).sum();
        let mut s = String::from("<?xml version=\"1.0\" encoding=\"UTF-8\"?>\n");
        s.push_str(&format!(
            "<testsuites name=\"quadstep test\" tests=\"{}\" failures=\"{failures}\" errors=\"{errors}\" time=\"{time:.3}\">\n",
            self.runs.len()
        ));
        for (name, description) in &self.scenarios {
            let runs: Vec<&RunOutcome> = self.runs.iter().filter(|r| &r.scenario == name).collect();
            let f = runs.iter().filter(|r| r.error.is_none() && !r.passed()).count();
            let e = runs.iter().filter(|r| r.error.is_some()).count();
            let t: f64 = runs.iter().map(|r| r.wall_s).sum();
            s.push_str(&format!(
                "  <testsuite name=\"{}\" tests=\"{}\" failures=\"{f}\" errors=\"{e}\" skipped=\"0\" time=\"{t:.3}\">\n",
                xml(name),
                runs.len()
            ));
            if !description.is_empty() {
                s.push_str(&format!(
                    "    <properties><property name=\"description\" value=\"{}\"/></properties>\n",
                    xml(description)
                ));
            }
            for r in runs {
                let case = if self.runs.iter().any(|o| o.scenario == r.scenario && o.repeat > 0) {
                    format!("seed {} run {}", r.seed, r.repeat)
                } else {
                    format!("seed {}", r.seed)
                };
                s.push_str(&format!(
                    "    <testcase classname=\"quadstep.{}\" name=\"{}\" time=\"{:.3}\"",
                    xml(name),
                    xml(&case),
                    r.wall_s
                ));
                let detail: String = r
                    .checks
                    .iter()
                    .map(|c| format!("{} {}\n", if c.pass { "ok  " } else { "FAIL" }, c.line()))
                    .collect();
                let detail = format!("{detail}folder: {}\n", r.dir.display());
                match (&r.error, r.failure()) {
                    (Some(e), _) => s.push_str(&format!(
                        ">\n      <error message=\"{}\" type=\"run\">{}</error>\n    </testcase>\n",
                        xml(e),
                        xml(&detail)
                    )),
                    (None, Some(m)) => s.push_str(&format!(
                        ">\n      <failure message=\"{}\" type=\"criterion\">{}</failure>\n    </testcase>\n",
                        xml(&m),
                        xml(&detail)
                    )),
                    (None, None) => {
                        s.push_str(&format!(">\n      <system-out>{}</system-out>\n    </testcase>\n", xml(&detail)))
                    }
                }
            }
            s.push_str("  </testsuite>\n");
        }
        s.push_str("</testsuites>\n");
        s
    }
}

/// Escapes text for an XML attribute or element.
fn xml(s: &str) -> String {
    let mut o = String::with_capacity(s.len());
    for c in s.chars() {
        match c {
            '&' => o.push_str("&amp;"),
            '<' => o.push_str("&lt;"),
            '>' => o.push_str("&gt;"),
            '"' => o.push_str("&quot;"),
            '\'' => o.push_str("&apos;"),
            '\n' => o.push_str("&#10;"),
            c if (c as u32) < 0x20 && c != '\t' => o.push(' '),
            c => o.push(c),
        }
    }
    o
}

/// Every scenario file of `paths`: files as given, folders' `*.toml` sorted by name.
pub fn scenario_files(paths: &[PathBuf]) -> Result<Vec<PathBuf>, ScenarioError> {
    let mut out = Vec::new();
    for p in paths {
        if p.is_dir() {
            let io = |source| ScenarioError::Io { path: p.display().to_string(), source };
            let mut found: Vec<PathBuf> = std::fs::read_dir(p)
                .map_err(io)?
                .filter_map(|e| e.ok().map(|e| e.path()))
                .filter(|f| f.extension().is_some_and(|x| x == "toml") && f.is_file())
                .collect();
            found.sort();
            if found.is_empty() {
                return Err(ScenarioError::Empty(p.display().to_string()));
            }
            out.extend(found);
        } else {
            out.push(p.clone());
        }
    }
    Ok(out)
}

/// `--seeds` of `test`: as in `sim` and `compare`, N is a count (N seeds from each scenario's
/// `sim.seed`); `A..B` and `A..=B` name the seeds themselves.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Seeds {
    /// N seeds, from each scenario's `sim.seed` on.
    Count(u64),
    /// These seeds, for every scenario.
    List(Vec<u64>),
}

impl Seeds {
    /// How many seeds each scenario flies.
    pub fn len(&self) -> usize {
        match self {
            Seeds::Count(n) => *n as usize,
            Seeds::List(v) => v.len(),
        }
    }

    /// Whether there are none (never, once parsed).
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// The seeds of a scenario whose `sim.seed` is `first`.
    pub fn of(&self, first: u64) -> Vec<u64> {
        match self {
            Seeds::Count(n) => (first..first.saturating_add(*n)).collect(),
            Seeds::List(v) => v.clone(),
        }
    }
}

/// Parses `--seeds` of `test`: `N` (a count, as `sim --seeds N`), `A..B` (B excluded) or `A..=B`;
/// 1 to 100 000 seeds.
pub fn parse_seeds(s: &str) -> Result<Seeds, String> {
    if !s.contains("..") {
        let n: u64 = s.trim().parse().map_err(|_| format!("--seeds {s}: `{s}` is not a whole number"))?;
        if !(1..=100_000).contains(&n) {
            return Err(format!("--seeds {s}: allowed range is 1 to 100000 seeds"));
        }
        return Ok(Seeds::Count(n));
    }
    parse_seed_range(s).map(Seeds::List)
}

/// `A..B` (B excluded) or `A..=B`.
fn parse_seed_range(s: &str) -> Result<Vec<u64>, String> {
    let num = |t: &str| t.trim().parse::<u64>().map_err(|_| format!("--seeds {s}: `{t}` is not a whole number ≥ 0"));
    let (a, b) = if let Some((a, b)) = s.split_once("..=") {
        (num(a)?, num(b)?.checked_add(1).ok_or_else(|| format!("--seeds {s}: too large"))?)
    } else if let Some((a, b)) = s.split_once("..") {
        (num(a)?, num(b)?)
    } else {
        let n = num(s)?;
        (n, n.checked_add(1).ok_or_else(|| format!("--seeds {s}: too large"))?)
    };
    if b <= a || b - a > 100_000 {
        return Err(format!("--seeds {s}: give N, A..B (B excluded) or A..=B, with 1 to 100000 seeds"));
    }
    Ok((a..b).collect())
}

/// FNV-1a over the bits of the true trace: repeats of a free-pace run must agree on it.
fn trace_hash(rows: &[TraceRow]) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for r in rows {
        for v in [r.x, r.z, r.theta, r.f, r.m, r.omega1, r.omega2] {
            for b in v.to_bits().to_le_bytes() {
                h = (h ^ u64::from(b)).wrapping_mul(0x0100_0000_01b3);
            }
        }
    }
    h
}

/// One scenario, seed and repeat: fly it, judge it, write its folder.
fn run_one(s: &Scenario, seed: u64, repeat: u32, o: &TestOptions) -> RunOutcome {
    let dir = o.out.join(&s.name).join(format!("seed-{seed}-run-{repeat}"));
    let started = std::time::Instant::now();
    let mut out = RunOutcome {
        scenario: s.name.clone(),
        seed,
        repeat,
        checks: Vec::new(),
        error: None,
        dir: dir.clone(),
        wall_s: 0.0,
        trace_hash: 0,
        ticks: 0,
        ending: None,
    };
    let flown = s.run_config(seed, o.pace, o.speed).map_err(anyhow::Error::from).and_then(|cfg| {
        let r = fly_scenario(&cfg, &dir, repeat == 0, o.controller_cmd.as_deref(), o.controller_name);
        r.map(|x| (cfg, x))
    });
    match flown {
        Ok((cfg, (result, rows))) => {
            out.checks = s.criteria.evaluate(&result, &rows, &cfg.faults, cfg.sim.h);
            out.trace_hash = trace_hash(&rows);
            out.ticks = result.ticks;
            out.ending = Some(result.ending);
            let planar = cfg.sim.vehicle == common::vehicle::Kind::Planar;
            if !out.checks.iter().all(|c| c.pass) && cfg.lockstep.pace == Pace::Free && planar {
                // A failing run keeps its trace for a person to look at.
                if let Err(e) = common::metrics::write_trace_csv(&dir.join("trace.csv"), &rows) {
                    out.error = Some(format!("writing {}: {e}", dir.join("trace.csv").display()));
                }
            }
        }
        Err(e) => out.error = Some(format!("{e:#}")),
    }
    out.wall_s = started.elapsed().as_secs_f64();
    write_checks(&mut out);
    out
}

/// Writes a run's `checks.json`; a folder that cannot be written is the run's error.
fn write_checks(r: &mut RunOutcome) {
    let written = std::fs::create_dir_all(&r.dir).and_then(|_| {
        let text = serde_json::to_string_pretty(&*r).map_err(std::io::Error::other)?;
        std::fs::write(r.dir.join("checks.json"), text)
    });
    if let Err(e) = written {
        r.error.get_or_insert(format!("writing {}: {e}", r.dir.join("checks.json").display()));
    }
}

/// Flies one run's config: free pace in-process (with `config.toml`, `plant.json`, and
/// `trace.csv` when `keep_trace`), real-time pace as two processes through the launcher (its
/// whole run folder). The plant's result and true trace.
pub fn fly_scenario(
    cfg: &Config,
    dir: &Path,
    keep_trace: bool,
    controller_cmd: Option<&str>,
    controller_name: Option<&'static str>,
) -> Result<(PlantResult, Vec<TraceRow>)> {
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    if cfg.lockstep.pace == Pace::Free && controller_cmd.is_none() {
        std::fs::write(dir.join("config.toml"), cfg.to_toml())?;
        let (run, _) = crate::sim::fly_run(cfg, cfg.controller.kind, Keep::Trace)?;
        let rows = run.trace_rows();
        let metrics = crate::sim::flight_metrics(&run);
        let mut result = run.result;
        result.metrics = metrics;
        runtime::outcome::write_json(&dir.join("plant.json"), &result)?;
        if keep_trace {
            match cfg.sim.vehicle {
                common::vehicle::Kind::Planar => common::metrics::write_trace_csv(&dir.join("trace.csv"), &rows)?,
                common::vehicle::Kind::Quad => {
                    runtime::record::write_quad_trace_csv(&dir.join("trace.csv"), &run.record, run.h)?
                }
            }
        }
        return Ok((result, rows));
    }
    let o = crate::launcher::RunOptions {
        out: Some(dir.to_path_buf()),
        controller_cmd: controller_cmd.map(str::to_string),
        controller_name,
        ..Default::default()
    };
    let report = crate::launcher::launch_config(cfg, &o)?;
    let Some(result) = report.plant else {
        anyhow::bail!("the plant left no results: {}", report.processes.plant.state());
    };
    let records: Vec<runtime::record::PlantRecord> = runtime::record::read(&dir.join("plant_record.bin"))
        .with_context(|| format!("reading {}", dir.join("plant_record.bin").display()))?;
    let rows = records.iter().map(|r| r.row(cfg.sim.vehicle, cfg.sim.h)).collect();
    Ok((result, rows))
}

/// Runs every scenario of `o` over its seeds and repeats (`jobs` at once at free pace).
pub fn run_tests(o: &TestOptions) -> Result<TestReport> {
    let arg = |ok: bool, m: String| if ok { Ok(()) } else { Err(ScenarioError::Argument(m)) };
    arg((1..=10_000).contains(&o.repeat), format!("--repeat {}: allowed range is 1 to 10000", o.repeat))?;
    arg((1..=256).contains(&o.jobs), format!("--jobs {}: allowed range is 1 to 256", o.jobs))?;
    arg(
        o.jobs == 1 || o.pace == Pace::Free,
        format!(
            "--jobs {}: real-time flights run one at a time (each takes both pinned cores); use --jobs 1 or --pace free",
            o.jobs
        ),
    )?;
    arg(
        o.jobs == 1 || o.controller_cmd.is_none(),
        format!("--jobs {}: your controller's runs fly one at a time; use --jobs 1 with --controller-cmd", o.jobs),
    )?;
    if let Some(s) = o.speed {
        arg(o.pace == Pace::Realtime, format!("--speed {s}: a speed factor needs --pace realtime"))?;
        // As `lockstep.speed` is checked: before any run, not as each run's failure.
        arg((0.05..=20.0).contains(&s), format!("--speed {s}: allowed range is 0.05 to 20"))?;
    }
    let files = scenario_files(&o.paths)?;
    let mut scenarios: Vec<Scenario> = files.iter().map(|f| Scenario::load(f, &o.sets)).collect::<Result<_, _>>()?;
    if let Some(v) = o.vehicle {
        scenarios.retain(|s| s.config.sim.vehicle == v);
        arg(
            !scenarios.is_empty(),
            format!(
                "--vehicle {}: none of the {} scenario file(s) given flies the {} (their sim.vehicle); to fly a scenario on it, --set sim.vehicle={}",
                v.name(),
                files.len(),
                v.name(),
                v.name()
            ),
        )?;
    }
    let mut names = std::collections::HashSet::new();
    for s in &scenarios {
        if !names.insert(s.name.clone()) {
            return Err(ScenarioError::Argument(format!(
                "two scenarios are named `{}` (one is {})",
                s.name,
                s.path.display()
            ))
            .into());
        }
    }
    let seeds_each = o.seeds.as_ref().map_or(1, Seeds::len) as u64;
    let total = seeds_each * u64::from(o.repeat) * scenarios.len() as u64;
    arg(total <= 1_000_000, format!("{total} runs (scenarios × seeds × --repeat): at most 1000000 in one command"))?;
    let mut work = Vec::new();
    for (i, s) in scenarios.iter().enumerate() {
        let seeds = o.seeds.as_ref().map_or_else(|| vec![s.config.sim.seed], |x| x.of(s.config.sim.seed));
        if let Some(&max) = seeds.iter().max() {
            // Each run's config.toml keeps its seed: none past what a config holds.
            common::config::check_seeds(max, 1)
                .map_err(|e| ScenarioError::Argument(format!("--seeds for {}: {e}", s.name)))?;
        }
        for seed in seeds {
            for r in 0..o.repeat {
                work.push((i, seed, r));
            }
        }
    }
    let next = AtomicUsize::new(0);
    let done: Mutex<Vec<Option<RunOutcome>>> = Mutex::new(vec![None; work.len()]);
    std::thread::scope(|sc| {
        for _ in 0..o.jobs.min(work.len()).max(1) {
            sc.spawn(|| loop {
                let n = next.fetch_add(1, Ordering::Relaxed);
                let Some(&(i, seed, r)) = work.get(n) else { break };
                let out = run_one(&scenarios[i], seed, r, o);
                if !out.passed() {
                    eprintln!(
                        "quadstep test: FAILED {} seed {seed} run {r}: {}",
                        out.scenario,
                        out.failure().unwrap_or_default()
                    );
                }
                // Invariant: no thread panics while holding the lock (it only stores a value).
                done.lock().expect("results lock")[n] = Some(out);
            });
        }
    });
    let mut runs: Vec<RunOutcome> = done.into_inner().expect("results lock").into_iter().flatten().collect();
    // Repeats of one seed at free pace are the same flight bit for bit; say so when they are not.
    for i in 0..runs.len() {
        if o.pace != Pace::Free || runs[i].repeat == 0 || runs[i].error.is_some() {
            continue;
        }
        let first = runs.iter().find(|f| f.scenario == runs[i].scenario && f.seed == runs[i].seed && f.repeat == 0);
        if let Some(h0) = first.filter(|f| f.error.is_none()).map(|f| f.trace_hash) {
            let same = runs[i].trace_hash == h0;
            let r = &mut runs[i];
            r.checks.push(Check::new("differs_from_repeat_0", f64::from(u8::from(!same)), "want 0".into(), same));
            if !same {
                eprintln!(
                    "quadstep test: FAILED {} seed {} run {}: not the flight of repeat 0",
                    r.scenario, r.seed, r.repeat
                );
            }
            write_checks(r);
        }
    }
    let report = TestReport {
        pace: o.pace.name(),
        runs,
        scenarios: scenarios.iter().map(|s| (s.name.clone(), s.description.clone())).collect(),
        out: o.out.clone(),
    };
    std::fs::create_dir_all(&o.out)?;
    std::fs::write(o.out.join("test.json"), serde_json::to_string_pretty(&report)?)?;
    if let Some(j) = &o.junit {
        std::fs::write(j, report.junit()).with_context(|| format!("writing {}", j.display()))?;
    }
    Ok(report)
}

#[cfg(test)]
mod tests {
    use super::{parse_seeds, Seeds};

    #[test]
    fn seeds_mean_what_they_mean_in_sim_a_count_or_a_range() {
        assert_eq!(parse_seeds("3"), Ok(Seeds::Count(3)));
        assert_eq!(parse_seeds("3").unwrap().of(1), [1, 2, 3], "N seeds from the scenario's sim.seed");
        assert_eq!(parse_seeds("2").unwrap().of(7), [7, 8]);
        assert_eq!(parse_seeds("3..5").unwrap().of(1), [3, 4]);
        assert_eq!(parse_seeds("3..=5").unwrap().of(1), [3, 4, 5]);
        for bad in ["0", "x", "5..5", "100001"] {
            let e = parse_seeds(bad).unwrap_err();
            assert!(e.starts_with(&format!("--seeds {bad}:")), "{e}");
        }
    }
}
