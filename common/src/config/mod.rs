//! The TOML configuration: every field optional, defaults = the paper's Section 4
//! plus the documented defaults where the paper is silent; unknown fields are
//! rejected; every bad value is an error naming the field and its allowed range.
//!
//! `--set KEY=VALUE` overrides are applied to the TOML tree before it is typed,
//! so an override is checked exactly like a value in a file.
//!
//! Every section checks its own values (`SimConfig::validate`, `PlantParams::validate`,
//! …); [`Config::validate`] calls them in turn. The choices (controller kind, pace, wait
//! strategy, …) are enums that serde reads from TOML and clap reads from a command line
//! (`clap::ValueEnum`), with the same lower-case spellings in both.

use serde::{Deserialize, Serialize};

mod check;
mod control;
mod plant;
mod timing;

pub use crate::error::ConfigError;
pub use check::closest;
use check::field;
pub use control::*;
pub use plant::*;
pub use timing::*;

/// The whole configuration of a run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields, default)]
pub struct Config {
    /// Duration, step and seed.
    pub sim: SimConfig,
    /// Table 2 parameters and rotor limits.
    pub plant: PlantParams,
    /// The pre-filtered step (Section 4).
    pub trajectory: TrajectoryConfig,
    /// Sensor noise (Section 4).
    pub noise: NoiseConfig,
    /// Disturbances (8).
    pub disturbance: DisturbanceConfig,
    /// Which controller and its gains.
    pub controller: ControllerConfig,
    /// How the controller maps its (F, M) to rotor speeds when a rotor saturates.
    pub actuator: ActuatorConfig,
    /// The two-process loop: pace, wait strategy, budget.
    pub lockstep: LockstepConfig,
    /// Real-time set-up of both processes.
    pub realtime: RealtimeConfig,
    /// What the plant does when commands stop coming.
    pub failsafe: FailsafeConfig,
    /// The 6-DoF quad's parameters (`sim.vehicle = "quad"`; the planar flights do not read them).
    pub quad: crate::quad::QuadParams,
    /// What the quad flies (the planar vehicle flies `[trajectory]`).
    pub quad_trajectory: crate::quad::QuadTrajectoryConfig,
    /// The quad's disturbances (8) per axis.
    pub quad_disturbance: crate::quad::QuadDisturbanceConfig,
    /// The quad's sensor noise per component (absent: `[noise]`'s).
    pub quad_sensor: crate::quad::QuadSensorConfig,
    /// The companion computer's position loop above Betaflight (`quadstep betaflight`).
    pub position_loop: PositionLoopConfig,
    /// Timed faults the clock master injects (`[[faults]]`, see `common::faults`).
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub faults: Vec<crate::faults::FaultConfig>,
}

impl Config {
    /// Parses TOML text, applies `--set` overrides and validates.
    pub fn from_toml_str_with(text: &str, overrides: &[String]) -> Result<Self, ConfigError> {
        let mut table: toml::Table = text.parse().map_err(ConfigError::Syntax)?;
        for arg in overrides {
            apply_override(&mut table, arg)?;
        }
        let cfg: Config = serde_path_to_error::deserialize(toml::Value::Table(table)).map_err(|e| {
            let path = e.path().to_string();
            let inner = plain_message(&e.into_inner().to_string());
            field(if path == "." { "(top level)" } else { &path }, inner)
        })?;
        cfg.validate()?;
        Ok(cfg)
    }

    /// Parses TOML text and validates.
    pub fn from_toml_str(text: &str) -> Result<Self, ConfigError> {
        Self::from_toml_str_with(text, &[])
    }

    /// Reads an optional file, applies overrides and validates.
    pub fn load(path: Option<&std::path::Path>, overrides: &[String]) -> Result<Self, ConfigError> {
        let text = match path {
            Some(p) => std::fs::read_to_string(p)
                .map_err(|source| ConfigError::Io { path: p.display().to_string(), source })?,
            None => String::new(),
        };
        Self::from_toml_str_with(&text, overrides)
    }

    /// The config as TOML with every default written out.
    pub fn to_toml(&self) -> String {
        // Invariant: every field is a TOML-representable value (no maps with non-string keys).
        toml::to_string(self).expect("config serialises to TOML")
    }

    /// Checks every value against its allowed range, and the gains against Theorem 2: each
    /// section in turn (a section whose ranges depend on another's values is given them).
    pub fn validate(&self) -> Result<GainChecks, ConfigError> {
        self.sim.validate()?;
        self.plant.validate()?;
        self.trajectory.validate()?;
        self.noise.validate()?;
        self.disturbance.validate()?;
        let checks = self.controller.validate(self.sim.h, &self.plant)?;
        self.controller.kalman.validate_with(self.controller.observer, &self.noise)?;
        self.lockstep.validate(self.sim.h)?;
        self.realtime.validate()?;
        self.failsafe.validate()?;
        crate::faults::validate_all(&self.faults, self.sim.h, self.sim.ticks(), self.sim.vehicle)?;
        self.quad.validate()?;
        self.quad_trajectory.validate()?;
        self.quad_disturbance.validate()?;
        self.quad_sensor.validate()?;
        self.position_loop.validate()?;
        if self.sim.vehicle == VehicleKind::Quad {
            self.quad_trajectory.trajectory().check_feasible(&self.quad, self.sim.duration)?;
        }
        // Whichever vehicle this file names: `sim --vehicle quad` flies it too.
        if self.quad_trajectory.kind == crate::quad::QuadShape::Mission && !self.quad.ground {
            return Err(ConfigError::Field {
                field: "quad.ground".into(),
                message: "quad_trajectory.kind = \"mission\" takes off from the ground and lands on it: set quad.ground = true".into(),
            });
        }
        Ok(checks)
    }
}

/// A deserializer's message as a person reads it: without the TOML library's trailing
/// "in `section`" line and Rust type names, with "did you mean" for a misspelt key or choice.
fn plain_message(msg: &str) -> String {
    let first = msg.lines().map(str::trim).find(|l| !l.is_empty()).unwrap_or("").trim_end_matches(',');
    let mut out = first.to_string();
    // "invalid type: boolean `false`, expected struct NoiseConfig"
    if let Some(i) = out.find("expected struct ") {
        out.truncate(i);
        out.push_str("expected a table of settings (`[section]` in a file, or `--set section.field=value`)");
    }
    // "invalid type: string \"18446744073709551615\", expected u64": `--set` took digits TOML could
    // not hold as an integer (past i64) for a word; a quoted "5" is a string, said as it is.
    if let Some(rest) = out.strip_prefix("invalid type: string \"") {
        if let Some((given, tail)) = rest.split_once('"') {
            let past_i64 = given.bytes().all(|b| b.is_ascii_digit())
                && given.parse::<i128>().map_or(true, |v| v > i64::MAX.into());
            if !given.is_empty() && past_i64 {
                let float = tail.ends_with("expected f64") || tail.ends_with("expected f32");
                return match float {
                    true => format!("{given} has too many digits for a whole number: write it as a number with an exponent (e.g. 1e20)"),
                    false => format!("{given} is too large: whole numbers go up to {}", i64::MAX),
                };
            }
        }
    }
    // Rust's type names, in words: "expected u64" → "expected a whole number ≥ 0".
    for (rust, words) in [
        ("expected u64", "expected a whole number ≥ 0"),
        ("expected u32", "expected a whole number ≥ 0"),
        ("expected u16", "expected a whole number ≥ 0"),
        ("expected u8", "expected a whole number ≥ 0"),
        ("expected usize", "expected a whole number ≥ 0"),
        ("expected i64", "expected a whole number"),
        ("expected i32", "expected a whole number"),
        ("expected f64", "expected a number"),
        ("expected f32", "expected a number"),
        ("expected a boolean", "expected true or false"),
    ] {
        if out.ends_with(rust) {
            out.truncate(out.len() - rust.len());
            out.push_str(words);
            break;
        }
    }
    // "unknown field `enabeld`, expected one of `enabled`, …" and "unknown variant `fast`, expected …"
    for lead in ["unknown field `", "unknown variant `"] {
        if let Some(rest) = out.strip_prefix(lead) {
            let Some((given, tail)) = rest.split_once('`') else { continue };
            let allowed: Vec<&str> = tail.split('`').skip(1).step_by(2).collect();
            // The same word in another case first (`AIBC` for `aibc`), then the nearest by edit distance.
            let same = allowed.iter().copied().find(|a| a.eq_ignore_ascii_case(given));
            if let Some(best) = same.or_else(|| closest(given, &allowed)) {
                out.push_str(&format!("; did you mean `{best}`?"));
            }
        }
    }
    out
}

/// Applies one `KEY=VALUE` to the TOML tree; VALUE is TOML (a bare word is taken as a string).
fn apply_override(table: &mut toml::Table, arg: &str) -> Result<(), ConfigError> {
    let bad = |m: &str| ConfigError::Override { arg: arg.to_string(), message: m.to_string() };
    let (key, value) = arg.split_once('=').ok_or_else(|| bad("expected KEY=VALUE"))?;
    let key = key.trim();
    if key.is_empty() || key.split('.').any(|k| k.is_empty()) {
        return Err(bad("KEY must be a dotted path like plant.m"));
    }
    let value = value.trim();
    let parsed: toml::Value = match format!("v = {value}").parse::<toml::Table>() {
        Ok(mut t) => t.remove("v").ok_or_else(|| bad("empty VALUE"))?,
        Err(_) => toml::Value::String(value.to_string()),
    };
    let parts: Vec<&str> = key.split('.').collect();
    let mut cur = table;
    for (i, part) in parts.iter().enumerate() {
        if i + 1 == parts.len() {
            cur.insert(part.to_string(), parsed);
            return Ok(());
        }
        let entry = cur.entry(part.to_string()).or_insert_with(|| toml::Value::Table(toml::Table::new()));
        cur = entry.as_table_mut().ok_or_else(|| bad(&format!("`{}` is not a table", parts[..=i].join("."))))?;
    }
    Ok(())
}

/// The config flags of every command that loads a config (`quadstep`'s commands, `plant-proc`,
/// `ctrl-proc`, `quadstep-esc`), declared once and flattened into each CLI.
#[derive(Debug, Clone, Default, clap::Args)]
pub struct ConfigArgs {
    /// TOML config file (every field optional; defaults are the paper's).
    #[arg(long)]
    pub config: Option<std::path::PathBuf>,
    /// Override one config field, e.g. --set lockstep.pace=realtime (repeatable).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub sets: Vec<String>,
}

impl ConfigArgs {
    /// Loads the file and applies the overrides ([`Config::load`]).
    pub fn load(&self) -> Result<Config, ConfigError> {
        Config::load(self.config.as_deref(), &self.sets)
    }

    /// Whether `--set` names `key` (a field such as `lockstep.pace`, or its table `lockstep`).
    pub fn sets_key(&self, key: &str) -> bool {
        let table = key.split_once('.').map_or(key, |(t, _)| t);
        self.sets.iter().any(|s| s.split_once('=').is_some_and(|(k, _)| k.trim() == key || k.trim() == table))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::ValueEnum;

    fn err(text: &str) -> String {
        Config::from_toml_str(text).unwrap_err().to_string()
    }

    #[test]
    fn empty_text_gives_the_paper_defaults() {
        let c = Config::from_toml_str("").unwrap();
        assert_eq!(c, Config::default());
        assert_eq!(c.sim.ticks(), 10_001);
        assert_eq!(c.controller.aibc.kix, 720.0);
        // Round trip through the written-out form.
        let again = Config::from_toml_str(&c.to_toml()).unwrap();
        assert_eq!(again, c);
    }

    #[test]
    fn unknown_key_is_named() {
        let e = err("[plant]\nmas = 1.0\n");
        assert!(e.contains("plant") && e.contains("mas"), "{e}");
        let e = err("bogus = 1\n");
        assert!(e.contains("bogus"), "{e}");
    }

    #[test]
    fn wrong_type_is_named() {
        let e = err("[plant]\nm = \"heavy\"\n");
        assert!(e.contains("plant.m"), "{e}");
        let e = err("[controller]\nkind = \"lqr\"\n");
        assert!(e.contains("controller.kind") && e.contains("lqr"), "{e}");
    }

    #[test]
    fn negative_mass_names_field_and_range() {
        let e = err("[plant]\nm = -0.6\n");
        assert!(e.contains("`plant.m`") && e.contains("[0.001, 1000]"), "{e}");
    }

    #[test]
    fn non_hurwitz_gains_name_the_field() {
        // kpx·kdx = 24 < kix = 100: one root in the right half-plane.
        let e = err("[controller.aibc]\nkpx = 2.0\nkix = 100.0\nkdx = 12.0\n");
        assert!(e.contains("controller.aibc.kix") && e.contains("Hurwitz"), "{e}");
        let e = err("[controller.cpid]\nkp_theta = 1.0\nki_theta = 42.0\n");
        assert!(e.contains("controller.cpid.ki_theta"), "{e}");
    }

    #[test]
    fn lmi51_failure_names_kz1() {
        let e = err("[controller.ibc]\nkz1 = 0.5\n");
        assert!(e.contains("controller.ibc.kz1") && e.contains("(51)"), "{e}");
    }

    #[test]
    fn overrides_are_typed_and_checked_like_the_file() {
        let sets = |v: &[&str]| v.iter().map(|s| s.to_string()).collect::<Vec<_>>();
        let c = Config::from_toml_str_with(
            "",
            &sets(&["noise.enabled=false", "controller.switching=sat", "plant.m=0.7", "controller.kind=ibc"]),
        )
        .unwrap();
        assert!(!c.noise.enabled);
        assert_eq!(c.controller.switching, Switching::Sat);
        assert_eq!(c.plant.m, 0.7);
        assert_eq!(c.controller.kind, ControllerKind::Ibc);
        let e = Config::from_toml_str_with("", &sets(&["plant.m=-1"])).unwrap_err().to_string();
        assert!(e.contains("plant.m"), "{e}");
        let e = Config::from_toml_str_with("", &sets(&["plant.m"])).unwrap_err().to_string();
        assert!(e.contains("KEY=VALUE"), "{e}");
        let e = Config::from_toml_str_with("", &sets(&["sim.h.x=1"])).unwrap_err().to_string();
        assert!(e.contains("sim.h"), "{e}");
    }

    #[test]
    fn typos_and_wrong_shapes_read_plainly_with_a_suggestion() {
        let e = Config::from_toml_str_with("", &["noise.enabeld=false".into()]).unwrap_err().to_string();
        assert!(e.contains("unknown field `enabeld`") && e.ends_with("did you mean `enabled`?"), "{e}");
        assert!(!e.contains('\n'), "one line: {e}");
        let e = Config::from_toml_str_with("", &["noise=false".into()]).unwrap_err().to_string();
        assert!(e.contains("expected a table of settings") && !e.contains("NoiseConfig"), "{e}");
        let e = Config::from_toml_str_with("", &["lockstep.pace=realtim".into()]).unwrap_err().to_string();
        assert!(e.ends_with("did you mean `realtime`?"), "{e}");
        let e = Config::from_toml_str_with("", &["plant.mass=1".into()]).unwrap_err().to_string();
        assert!(!e.contains("did you mean"), "nothing is near `mass`: {e}");
        let e = Config::from_toml_str_with("", &["sim.duration=0".into()]).unwrap_err().to_string();
        assert!(e.contains("sim.duration") && e.contains("at least one step"), "{e}");
    }

    #[test]
    fn a_value_of_the_wrong_kind_is_told_in_words_not_rust_type_names() {
        let cases = [
            ("sim.seed=-1", "expected a whole number ≥ 0"),
            ("realtime.plant_core=-1", "expected a whole number ≥ 0"),
            ("sim.h=abc", "expected a number"),
            ("realtime.pin=yes", "expected true or false"),
            ("sim.seed=18446744073709551615", "too large: whole numbers go up to 9223372036854775807"),
        ];
        for (set, wants) in cases {
            let e = Config::from_toml_str_with("", &[set.into()]).unwrap_err().to_string();
            assert!(e.contains(wants), "{set}: {e}");
            for rust in ["u64", "usize", "f64", "boolean"] {
                assert!(!e.contains(rust), "{set}: {e}");
            }
        }
        let mut c = Config::default();
        c.sim.seed = SEED_MAX + 1;
        let e = c.validate().unwrap_err().to_string();
        assert!(e.contains("sim.seed") && e.contains("0 to 9223372036854775807"), "{e}");
        assert!(check_seeds(SEED_MAX - 1, 2).is_ok() && check_seeds(SEED_MAX, 2).is_err());
    }

    #[test]
    fn budget_must_fit_in_the_period() {
        let e = err("[lockstep]\nbudget_us = 5000\n");
        assert!(e.contains("lockstep.budget_us") && e.contains("[1, 1000]"), "{e}");
    }

    /// Each choice is spelled the same in TOML, on the command line and by `name()`.
    fn spellings<T: ValueEnum + Serialize + std::fmt::Debug>(names: &[&str], name: impl Fn(&T) -> Option<&str>) {
        let got: Vec<String> =
            T::value_variants().iter().map(|v| v.to_possible_value().unwrap().get_name().to_string()).collect();
        assert_eq!(got, names);
        for v in T::value_variants() {
            let cli = v.to_possible_value().unwrap().get_name().to_string();
            let toml = toml::Value::try_from(v).unwrap();
            assert_eq!(toml.as_str(), Some(cli.as_str()), "{v:?}");
            assert_eq!(T::from_str(&cli, false).ok().map(|x| format!("{x:?}")), Some(format!("{v:?}")));
            if let Some(n) = name(v) {
                assert_eq!(n, cli, "{v:?}");
            }
        }
    }

    #[test]
    fn choices_are_spelled_alike_in_toml_cli_and_name() {
        spellings::<ControllerKind>(&["cpid", "ibc", "aibc"], |k| Some(k.name()));
        assert_eq!(ControllerKind::value_variants(), &ControllerKind::ALL);
        spellings::<Pace>(&["free", "realtime"], |p| Some(p.name()));
        spellings::<WaitStrategy>(&["spin", "block", "deadline"], |w| Some(w.name()));
        spellings::<Switching>(&["sign", "sat"], |_| None);
        spellings::<P3xSource>(&["printed", "computed"], |_| None);
        spellings::<FailsafePolicy>(&["hold", "idle", "descend"], |_| None);
        spellings::<ObserverKind>(&["none", "kalman"], |o| Some(o.name()));
        spellings::<AllocationPolicy>(&["per_rotor", "anti_windup"], |a| Some(a.name()));
        let e = err("[lockstep]\npace = \"fast\"\n");
        assert!(e.contains("lockstep.pace") && e.contains("free") && e.contains("realtime"), "{e}");
    }

    #[test]
    fn syntax_and_io_errors_keep_their_cause_as_source() {
        use std::error::Error;
        let e = Config::from_toml_str("[plant\n").unwrap_err();
        assert!(matches!(e, ConfigError::Syntax(_)), "{e:?}");
        assert_eq!(e.to_string(), "config is not valid TOML");
        assert!(!e.source().unwrap().to_string().is_empty());
        let e = Config::load(Some(std::path::Path::new("/nonexistent/quadstep.toml")), &[]).unwrap_err();
        assert_eq!(e.to_string(), "cannot read config file /nonexistent/quadstep.toml");
        assert!(e.source().unwrap().downcast_ref::<std::io::Error>().is_some());
    }

    #[test]
    fn each_section_checks_its_own_fields() {
        let c = Config::default();
        assert!(c.sim.validate().is_ok() && c.plant.validate().is_ok() && c.failsafe.validate().is_ok());
        let sim = SimConfig { h: 0.5, ..SimConfig::default() };
        assert!(sim.validate().unwrap_err().to_string().contains("`sim.h`"));
        let l = LockstepConfig { budget_us: 900, ..LockstepConfig::default() };
        assert!(l.validate(0.001).is_ok());
        assert!(l.validate(0.0005).unwrap_err().to_string().contains("[1, 500]"));
        let r = RealtimeConfig { priority: 0, ..RealtimeConfig::default() };
        assert!(r.validate().unwrap_err().to_string().contains("realtime.priority"));
        let f = FailsafeConfig { descent_rate: 9.0, ..FailsafeConfig::default() };
        assert!(f.validate().unwrap_err().to_string().contains("[0.01, 5]"));
        let checks = c.controller.validate(c.sim.h, &c.plant).unwrap();
        assert_eq!(checks, c.validate().unwrap());
        let e = c.controller.validate(0.1, &c.plant).unwrap_err().to_string();
        assert!(e.contains("controller.apd_fc") && e.contains("(0, 5)"), "{e}");
    }

    #[test]
    fn observer_and_allocation_are_checked_like_every_field() {
        let c =
            Config::from_toml_str("[controller]\nobserver = \"kalman\"\n[actuator]\nallocation = \"anti_windup\"\n")
                .unwrap();
        assert_eq!(
            (c.controller.observer, c.actuator.allocation),
            (ObserverKind::Kalman, AllocationPolicy::AntiWindup)
        );
        assert_eq!(Config::default().controller.observer, ObserverKind::None);
        assert_eq!(Config::default().actuator.allocation, AllocationPolicy::PerRotor);
        let e = err("[actuator]\nallocation = \"greedy\"\n");
        assert!(e.contains("actuator.allocation") && e.contains("per_rotor") && e.contains("anti_windup"), "{e}");
        let e = err("[controller]\nobserver = \"luenberger\"\n");
        assert!(e.contains("controller.observer") && e.contains("kalman"), "{e}");
        // The filter weighs samples by their variance: a zero variance is refused, naming it …
        let e = err("[controller]\nobserver = \"kalman\"\n[noise]\nvar_attitude = 0.0\n");
        assert!(e.contains("`noise.var_attitude`") && e.contains("(0, 1]"), "{e}");
        // … but only with the filter on.
        assert!(Config::from_toml_str("[noise]\nvar_attitude = 0.0\n").is_ok());
        let e = err("[controller.kalman]\nf_rate_max = [0.3, -1.0, 0.05]\n");
        assert!(e.contains("controller.kalman.f_rate_max[1]") && e.contains("[1e-9, 10000]"), "{e}");
    }

    #[test]
    fn non_finite_values_are_refused() {
        let e = err("[sim]\nh = nan\n");
        assert!(e.contains("sim.h"), "{e}");
        let e = err("[plant]\nj = inf\n");
        assert!(e.contains("plant.j"), "{e}");
    }

    #[test]
    fn the_quads_flight_is_a_config_and_an_impossible_one_is_refused_by_field() {
        let cfg = Config::from_toml_str_with(
            "[sim]\nvehicle = \"quad\"\n[quad_trajectory]\nkind = \"figure8\"\nat = [0.0, 0.0, 2.0]\na = 1.0\npsi = 0.0\n",
            &[],
        )
        .unwrap();
        assert_eq!(cfg.sim.vehicle, VehicleKind::Quad);
        assert_eq!(
            cfg.quad_trajectory.trajectory(),
            crate::quad::QuadTrajectory::Figure8 { centre: [0.0, 0.0, 2.0], a: 1.0, omega: 0.5, psi: 0.0 }
        );
        // The default helix flies; a helix of 3 m at 3 rad/s needs 27 m/s² sideways, more than
        // 4·C_T·Ω_max² gives this quad.
        let quad = ["sim.vehicle=quad".to_string()];
        Config::load(None, &quad).unwrap();
        let fast = [quad[0].clone(), "quad_trajectory.radius=3".into(), "quad_trajectory.omega=3".into()];
        let e = Config::load(None, &fast).unwrap_err().to_string();
        assert!(e.contains("quad_trajectory") && e.contains("N of thrust"), "{e}");
        // The planar vehicle does not fly it, so does not refuse it.
        Config::load(None, &fast[1..]).unwrap();
        let e = Config::load(None, &[quad[0].clone(), "quad_trajectory.omega=nan".into()]).unwrap_err().to_string();
        assert!(e.contains("quad_trajectory.omega"), "{e}");
        // A mission needs the ground it takes off from, whichever vehicle the file names.
        for v in ["quad", "planar"] {
            let e = Config::load(None, &[format!("sim.vehicle={v}"), "quad_trajectory.kind=mission".into()])
                .unwrap_err()
                .to_string();
            assert!(e.contains("quad.ground") && e.contains("set quad.ground = true"), "{e}");
        }
        let ok = ["sim.vehicle=quad", "quad_trajectory.kind=mission", "quad.ground=true", "sim.duration=26"];
        assert!(Config::load(None, &ok.map(String::from)).is_ok());
        let e = err("[sim]\nvehicle = \"tri\"\n");
        assert!(e.contains("planar") && e.contains("quad"), "{e}");
    }

    #[test]
    fn the_quads_disturbances_sensor_and_yaw_gains_are_config_and_bad_ones_are_refused_by_field() {
        let text = "[sim]\nvehicle = \"quad\"\n[quad_sensor]\nvar_position = [0.01, 0.0, 0.0]\n\
                    [quad_disturbance]\nmz = [{ a = 0.5, w = 1.0, p = 0.0 }, { a = 0.0, w = 0.0, p = 0.0 }]\n\
                    [controller.yaw]\nkp = 30.0\nki = 10.0\nkd = 8.0\n";
        let cfg = Config::from_toml_str(text).unwrap();
        assert_eq!(cfg.quad_sensor.var_position, Some([0.01, 0.0, 0.0]));
        // Absent groups are [noise]'s: translation on velocity, attitude on attitude and rates.
        let v = cfg.quad_sensor.variances(&cfg.noise);
        assert_eq!(v[..3], [0.01, 0.0, 0.0]);
        assert_eq!(v[3..6], [cfg.noise.var_translation; 3]);
        assert_eq!(v[6..], [cfg.noise.var_attitude; 6]);
        let off = NoiseConfig { enabled: false, ..cfg.noise.clone() };
        assert_eq!(cfg.quad_sensor.variances(&off), [0.0; 12], "noise.enabled switches them all");
        assert_eq!(cfg.quad_disturbance.mz[0].a, 0.5);
        assert_eq!(cfg.quad_disturbance.fx, crate::quad::QuadDisturbanceConfig::default().fx, "the rest default");
        assert_eq!((cfg.controller.yaw.kp, cfg.controller.yaw.ki, cfg.controller.yaw.kd), (30.0, 10.0, 8.0));
        let bad =
            |set: &str| Config::load(None, &["sim.vehicle=quad".to_string(), set.to_string()]).unwrap_err().to_string();
        let e = bad("quad_sensor.var_rates=[0.0, 2.0, 0.0]");
        assert!(e.contains("quad_sensor.var_rates[1]") && e.contains("[0, 1]"), "{e}");
        let e = bad("quad_disturbance.fy=[{ a = 1000.0, w = 1.0, p = 0.0 }, { a = 0.0, w = 0.0, p = 0.0 }]");
        assert!(e.contains("quad_disturbance.fy[0].a") && e.contains("[-100, 100]"), "{e}");
        // A yaw loop that is not Hurwitz (k_p·k_d ≤ k_i) is refused naming the gain.
        let e = bad("controller.yaw.ki=500");
        assert!(e.contains("controller.yaw.ki") && e.contains("Hurwitz"), "{e}");
    }

    #[test]
    fn the_position_loops_gains_are_config_and_an_unstable_or_out_of_range_one_is_refused_by_field() {
        let cfg = Config::load(None, &["position_loop.ki_xy=0.5".to_string()]).unwrap();
        assert_eq!(cfg.position_loop.ki_xy, 0.5);
        assert_eq!(cfg.position_loop.kp_xy, PositionLoopConfig::default().kp_xy, "the rest default");
        let bad = |set: &str| Config::load(None, &[set.to_string()]).unwrap_err().to_string();
        // s³ + 2.8·s² + 3·s + 9: 3·2.8 = 8.4 ≤ 9, a pair of roots in the right half-plane.
        let sets = ["position_loop.ki_xy=9", "position_loop.kp_xy=3", "position_loop.kd_xy=2.8"].map(String::from);
        let e = Config::load(None, &sets).unwrap_err().to_string();
        assert!(e.contains("position_loop.ki_xy") && e.contains("0 ≤ ki_xy < 8.4"), "{e}");
        // The defaults: 10·5 = 50.
        let e = bad("position_loop.ki_z=50");
        assert!(e.contains("position_loop.ki_z") && e.contains("< 50"), "{e}");
        let e = bad("position_loop.kp_xy=-1");
        assert!(e.contains("position_loop.kp_xy") && e.contains("(0, 1000]"), "{e}");
        let e = bad("position_loop.max_tilt_deg=80");
        assert!(e.contains("position_loop.max_tilt_deg") && e.contains("[1, 60]"), "{e}");
        let e = bad("position_loop.kp_psi=nan");
        assert!(e.contains("position_loop.kp_psi"), "{e}");
    }
}
