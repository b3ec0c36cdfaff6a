//! Timed faults of a scenario, injected by the clock master: once, for every vehicle and link.
//!
//! A fault starts at a time (`at`, s) or a tick (`tick`) and lasts `duration` seconds (to the end
//! when absent). What each kind does, at the point of the tick where it acts:
//!
//! | kind | where | what |
//! |---|---|---|
//! | `sensor_stuck` | the sample | the state reads `value`, or the reading at onset when absent |
//! | `sensor_drift` | the sample | `value`·(t − onset) is added (units of the state per second) |
//! | `sensor_bias` | the sample | `value` is added |
//! | `sensor_dropout` | the sample | the state reads NaN: no reading (PROTOCOL.md §5, item 12) |
//! | `sensor_noise` | the sample | the noise (measurement − truth) is scaled by `value` |
//! | `rotor_loss` | the vehicle | rotor `rotor` gives only (1 − `value`) of its thrust |
//! | `rotor_stop` | the vehicle | rotor `rotor` gives no thrust |
//! | `drop_samples` | the link | no sample is published: the tick is a miss |
//! | `drop_commands` | the link | the command is lost: the tick is a miss |
//! | `delay_samples` | the link | the sample published at tick k carries the reading of tick k − `ticks` |
//! | `delay_commands` | the link | command k reaches the plant at tick k + `ticks` and is applied then (the ticks between are misses) |
//! | `controller_stall` | the peer | real-time pace with a controller process: SIGSTOP, SIGCONT at the end; otherwise no sample reaches it for the duration |
//! | `controller_kill` | the peer | real-time pace with a controller process: SIGKILL; otherwise no sample reaches it to the end |
//! | `gust` | the vehicle | `force` = [f_x (N), f_z (N), f_θ (N·m)] (the quad: [f_x, f_y, f_z] (N), world) is added to the disturbances (8) |
//!
//! At free pace a stall or a kill of the controller cannot be seen (the plant waits for every
//! command), so it is flown as samples the controller never gets: like a stopped process, it
//! computes nothing meanwhile and sees a gap in the ticks when it resumes. So a scenario flies the
//! same bit for bit in-process and over two processes. Every decision is by tick, from the config.
//!
//! A command that `delay_commands` held back is applied when it arrives, N ticks late: it was
//! judged valid for its own tick, and the plant flies the old command (a transport delay). The
//! ticks in between have no fresh command and count as misses, so a long delay ends in failsafe.
//!
//! This module is the description (what a scenario's TOML says), its validation and the counts a
//! report carries; the runtime's `faults` module injects them on the tick path.

use clap::ValueEnum;
use serde::{Deserialize, Serialize};

use crate::error::ConfigError;
use crate::kind::VehicleKind;
use crate::wire::slot;

/// The most ticks a delay fault may delay by.
pub const MAX_DELAY_TICKS: u64 = 1000;

/// What a fault does (see the module's table).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize, ValueEnum)]
#[serde(rename_all = "snake_case")]
#[value(rename_all = "snake_case")]
pub enum FaultKind {
    /// The state reads a constant.
    SensorStuck,
    /// The state's reading drifts at `value` per second.
    SensorDrift,
    /// The state's reading is offset by `value`.
    SensorBias,
    /// The state reads NaN (no reading).
    SensorDropout,
    /// The state's noise is scaled by `value`.
    SensorNoise,
    /// A rotor loses the share `value` of its thrust.
    RotorLoss,
    /// A rotor gives no thrust.
    RotorStop,
    /// Samples are not published.
    DropSamples,
    /// Commands are lost.
    DropCommands,
    /// Samples carry the reading of `ticks` ticks before.
    DelaySamples,
    /// Commands arrive `ticks` ticks late and are applied then.
    DelayCommands,
    /// The controller stops answering for the duration.
    ControllerStall,
    /// The controller is killed.
    ControllerKill,
    /// An extra force and torque on the vehicle.
    Gust,
}

impl FaultKind {
    /// The spelling in a scenario file.
    pub fn name(self) -> &'static str {
        match self {
            Self::SensorStuck => "sensor_stuck",
            Self::SensorDrift => "sensor_drift",
            Self::SensorBias => "sensor_bias",
            Self::SensorDropout => "sensor_dropout",
            Self::SensorNoise => "sensor_noise",
            Self::RotorLoss => "rotor_loss",
            Self::RotorStop => "rotor_stop",
            Self::DropSamples => "drop_samples",
            Self::DropCommands => "drop_commands",
            Self::DelaySamples => "delay_samples",
            Self::DelayCommands => "delay_commands",
            Self::ControllerStall => "controller_stall",
            Self::ControllerKill => "controller_kill",
            Self::Gust => "gust",
        }
    }

    pub fn is_sensor(self) -> bool {
        matches!(
            self,
            Self::SensorStuck | Self::SensorDrift | Self::SensorBias | Self::SensorDropout | Self::SensorNoise
        )
    }
}

/// Which component of the measured state a sensor fault acts on. The planar vehicle has x, z,
/// θ, ẋ, ż, θ̇ (and `position`, `velocity`, `all`); the quad has x, y, z, ẋ, ẏ, ż, its attitude
/// quaternion and its body rates p, q, r (and `position`, `velocity`, `rates`, `all`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize, ValueEnum)]
#[serde(rename_all = "lowercase")]
#[value(rename_all = "lowercase")]
pub enum StateField {
    /// x (m).
    X,
    /// z (m).
    Z,
    /// θ (rad), planar.
    Theta,
    /// ẋ (m/s).
    Xdot,
    /// ż (m/s).
    Zdot,
    /// θ̇ (rad/s), planar.
    Thetadot,
    /// x and z, and the quad's y (the position fix).
    Position,
    /// Every component.
    All,
    /// y (m), quad.
    Y,
    /// ẏ (m/s), quad.
    Ydot,
    /// The velocity: ẋ, ż, and the quad's ẏ.
    Velocity,
    /// The quad's attitude quaternion (w, x, y, z): stuck or dropped out as a whole.
    Attitude,
    /// The quad's body rate p about its x axis (rad/s).
    P,
    /// The quad's body rate q about its y axis (rad/s).
    Q,
    /// The quad's body rate r about its z axis (rad/s).
    R,
    /// The quad's body rates p, q, r.
    Rates,
}

/// The planar vehicle's six components in the wire's slots (x, z, θ, ẋ, ż, θ̇).
const PLANAR: [usize; 6] = [slot::POS, slot::POS + 2, slot::THETA, slot::VEL, slot::VEL + 2, slot::THETADOT];
/// The quad's thirteen slots in order.
const QUAD: [usize; 13] = [0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12];

impl StateField {
    /// The wire slots (`common::wire::slot`) this field names on a vehicle of `kind`; `None`
    /// when that vehicle has no such component (θ on the quad, y on the planar vehicle).
    pub fn slots(self, kind: VehicleKind) -> Option<&'static [usize]> {
        use StateField as F;
        Some(match (kind, self) {
            (_, F::X) => &QUAD[slot::POS..slot::POS + 1],
            (_, F::Z) => &QUAD[slot::POS + 2..slot::POS + 3],
            (_, F::Xdot) => &QUAD[slot::VEL..slot::VEL + 1],
            (_, F::Zdot) => &QUAD[slot::VEL + 2..slot::VEL + 3],
            (VehicleKind::Planar, F::Theta) => &PLANAR[2..3],
            (VehicleKind::Planar, F::Thetadot) => &PLANAR[5..6],
            (VehicleKind::Planar, F::Position) => &PLANAR[0..2],
            (VehicleKind::Planar, F::Velocity) => &PLANAR[3..5],
            (VehicleKind::Planar, F::All) => &PLANAR,
            (VehicleKind::Quad, F::Y) => &QUAD[slot::POS + 1..slot::POS + 2],
            (VehicleKind::Quad, F::Ydot) => &QUAD[slot::VEL + 1..slot::VEL + 2],
            (VehicleKind::Quad, F::Position) => &QUAD[slot::POS..slot::POS + 3],
            (VehicleKind::Quad, F::Velocity) => &QUAD[slot::VEL..slot::VEL + 3],
            (VehicleKind::Quad, F::Attitude) => &QUAD[slot::QUAT..slot::QUAT + 4],
            (VehicleKind::Quad, F::P) => &QUAD[slot::RATE..slot::RATE + 1],
            (VehicleKind::Quad, F::Q) => &QUAD[slot::RATE + 1..slot::RATE + 2],
            (VehicleKind::Quad, F::R) => &QUAD[slot::RATE + 2..slot::RATE + 3],
            (VehicleKind::Quad, F::Rates) => &QUAD[slot::RATE..slot::RATE + 3],
            (VehicleKind::Quad, F::All) => &QUAD,
            _ => return None,
        })
    }

    /// Whether the field includes the quad's attitude quaternion, which no value is added to.
    fn has_quaternion(self, kind: VehicleKind) -> bool {
        kind == VehicleKind::Quad && matches!(self, StateField::Attitude | StateField::All)
    }

    /// The names a vehicle of `kind` takes, for a message.
    pub fn names(kind: VehicleKind) -> &'static str {
        match kind {
            VehicleKind::Planar => "x, z, theta, xdot, zdot, thetadot, position, velocity or all",
            VehicleKind::Quad => "x, y, z, xdot, ydot, zdot, attitude, p, q, r, position, velocity, rates or all",
        }
    }
}

/// One fault of a scenario, as written in the config's `[[faults]]` array.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FaultConfig {
    /// What it does.
    pub kind: FaultKind,
    /// Onset time (s); give this or `tick`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub at: Option<f64>,
    /// Onset tick; give this or `at`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub tick: Option<u64>,
    /// How long it lasts (s); absent: to the end of the flight.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub duration: Option<f64>,
    /// Sensor faults: the state component.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub state: Option<StateField>,
    /// Stuck value, drift rate, bias, noise scale or thrust share lost, by kind.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub value: Option<f64>,
    /// Rotor faults: 1 (the rotor giving +M) or 2.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub rotor: Option<u8>,
    /// Delay faults: ticks of delay.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub ticks: Option<u64>,
    /// Gust: [f_x (N), f_z (N), f_θ (N·m)].
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub force: Option<[f64; 3]>,
}

fn err(i: usize, name: &str, message: impl Into<String>) -> ConfigError {
    ConfigError::Field { field: format!("faults[{i}].{name}"), message: message.into() }
}

fn in_range(i: usize, name: &str, v: f64, lo: f64, hi: f64) -> Result<(), ConfigError> {
    if v.is_finite() && v >= lo && v <= hi {
        Ok(())
    } else {
        Err(err(i, name, format!("must be a finite number in [{lo}, {hi}], got {v}")))
    }
}

impl FaultConfig {
    /// A fault of `kind` at `at` seconds for `duration` seconds, with nothing else set.
    pub fn new(kind: FaultKind, at: f64, duration: Option<f64>) -> Self {
        Self {
            kind,
            at: Some(at),
            tick: None,
            duration,
            state: None,
            value: None,
            rotor: None,
            ticks: None,
            force: None,
        }
    }

    /// Checks fault `i` of a flight of `ticks` ticks of `h` seconds: onset, duration and exactly
    /// the parameters its kind takes, each in its range (the planar vehicle's two rotors).
    pub fn validate(&self, i: usize, h: f64, ticks: u64) -> Result<(), ConfigError> {
        self.validate_with(i, h, ticks, VehicleKind::Planar)
    }

    /// [`Self::validate`] for a vehicle of `kind`: its rotors (2 planar, 4 quad) and the state
    /// components it has.
    pub fn validate_with(&self, i: usize, h: f64, ticks: u64, kind: VehicleKind) -> Result<(), ConfigError> {
        let rotors: u8 = if kind == VehicleKind::Quad { 4 } else { 2 };
        let end = (ticks.saturating_sub(1)) as f64 * h;
        match (self.at, self.tick) {
            (Some(_), Some(_)) => return Err(err(i, "tick", "give either `at` (s) or `tick`, not both")),
            (None, None) => return Err(err(i, "at", "the onset is missing: give `at` (s) or `tick`")),
            (Some(a), None) => in_range(i, "at", a, 0.0, end)?,
            (None, Some(k)) if k >= ticks => {
                return Err(err(i, "tick", format!("must be in [0, {}], got {k}", ticks.saturating_sub(1))))
            }
            _ => {}
        }
        if let Some(d) = self.duration {
            if self.kind == FaultKind::ControllerKill {
                return Err(err(i, "duration", "a controller_kill lasts to the end: remove `duration`"));
            }
            if !(d.is_finite() && d > 0.0 && d <= 86_400.0) {
                return Err(err(i, "duration", format!("must be a finite number of seconds in (0, 86400], got {d}")));
            }
        }
        use FaultKind as K;
        let k = self.kind;
        let needs_value = matches!(k, K::SensorDrift | K::SensorBias | K::SensorNoise | K::RotorLoss);
        let takes_value = needs_value || k == K::SensorStuck;
        let unused = |name: &str| err(i, name, format!("is not a parameter of {}", k.name()));
        match (self.value, takes_value) {
            (Some(_), false) => return Err(unused("value")),
            (None, true) if needs_value => return Err(err(i, "value", format!("{} needs a `value`", k.name()))),
            (Some(v), true) => match k {
                K::SensorNoise => in_range(i, "value", v, 0.0, 1000.0)?,
                K::RotorLoss => {
                    if !(v.is_finite() && v > 0.0 && v <= 1.0) {
                        return Err(err(i, "value", format!("the share of thrust lost must be in (0, 1], got {v}")));
                    }
                }
                _ => in_range(i, "value", v, -1e6, 1e6)?,
            },
            _ => {}
        }
        match (self.state, k.is_sensor()) {
            (Some(_), false) => return Err(unused("state")),
            (None, true) => {
                return Err(err(i, "state", format!("{} needs a `state`: {}", k.name(), StateField::names(kind))))
            }
            (Some(f), true) if f.slots(kind).is_none() => {
                let v =
                    if kind == VehicleKind::Quad { "the quad (sim.vehicle = \"quad\")" } else { "the planar vehicle" };
                return Err(err(
                    i,
                    "state",
                    format!("{v} has no such component; it takes {}", StateField::names(kind)),
                ));
            }
            (Some(f), true) if f.has_quaternion(kind) && !matches!(k, K::SensorDropout | K::SensorStuck) => {
                return Err(err(
                    i,
                    "state",
                    format!(
                        "the quad's attitude is a unit quaternion: {} cannot act on it; name position, velocity, \
                         rates or one component, or use sensor_stuck or sensor_dropout",
                        k.name()
                    ),
                ));
            }
            (Some(f), true) if f.has_quaternion(kind) && self.value.is_some() => {
                return Err(err(
                    i,
                    "value",
                    "the quad's attitude is a unit quaternion: sensor_stuck holds it at its onset reading, \
                     give no `value`",
                ));
            }
            _ => {}
        }
        match (self.rotor, matches!(k, K::RotorLoss | K::RotorStop)) {
            (Some(_), false) => return Err(unused("rotor")),
            (None, true) => return Err(err(i, "rotor", format!("{} needs a `rotor`: 1 to {rotors}", k.name()))),
            (Some(r), true) if !(1..=rotors).contains(&r) => {
                return Err(err(i, "rotor", format!("must be 1 to {rotors} (the vehicle's rotors), got {r}")))
            }
            _ => {}
        }
        match (self.ticks, matches!(k, K::DelaySamples | K::DelayCommands)) {
            (Some(_), false) => return Err(unused("ticks")),
            (None, true) => return Err(err(i, "ticks", format!("{} needs `ticks` of delay", k.name()))),
            (Some(n), true) if !(1..=MAX_DELAY_TICKS).contains(&n) => {
                return Err(err(i, "ticks", format!("must be in [1, {MAX_DELAY_TICKS}], got {n}")))
            }
            _ => {}
        }
        match (self.force, k == K::Gust) {
            (Some(_), false) => return Err(unused("force")),
            (None, true) => {
                return Err(err(i, "force", "gust needs `force`: [f_x, f_z, f_theta] planar, [f_x, f_y, f_z] quad"))
            }
            (Some(f), true) => {
                for (j, v) in f.iter().enumerate() {
                    in_range(i, &format!("force[{j}]"), *v, -100.0, 100.0)?;
                }
            }
            _ => {}
        }
        Ok(())
    }

    /// The first tick and the tick after the last, for steps of `h` (to the end: `u64::MAX`).
    pub fn window(&self, h: f64) -> (u64, u64) {
        let k0 = self.tick.unwrap_or_else(|| (self.at.unwrap_or(0.0) / h).round() as u64);
        let k1 = self.duration.map_or(u64::MAX, |d| k0 + ((d / h).round() as u64).max(1));
        (k0, k1)
    }
}

/// Checks every fault of a flight of a vehicle of `kind`.
pub fn validate_all(faults: &[FaultConfig], h: f64, ticks: u64, kind: VehicleKind) -> Result<(), ConfigError> {
    if faults.len() > 256 {
        return Err(ConfigError::Field {
            field: "faults".into(),
            message: format!("at most 256 faults, got {}", faults.len()),
        });
    }
    faults.iter().enumerate().try_for_each(|(i, f)| f.validate_with(i, h, ticks, kind))
}

/// What the faults of a tick do to the vehicle.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Effects {
    /// Share of each rotor's thrust that it gives (1: all), motor order (planar: the first two).
    pub thrust: [f64; 4],
    /// Extra force added to the disturbances (8): planar [f_x (N), f_z (N), f_θ (N·m)], quad
    /// [f_x, f_y, f_z] (N, world).
    pub gust: [f64; 3],
}

impl Effects {
    /// No fault.
    pub const NONE: Effects = Effects { thrust: [1.0; 4], gust: [0.0; 3] };

    /// Whether anything acts.
    #[inline]
    pub fn any(&self) -> bool {
        *self != Self::NONE
    }
}

impl Default for Effects {
    fn default() -> Self {
        Self::NONE
    }
}

/// What the faults did over a run, counted where they acted.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct FaultCounts {
    /// Ticks with at least one fault active.
    pub fault_ticks: u64,
    /// Samples not published (`drop_samples`, and a stall or kill flown at free pace).
    pub samples_dropped: u64,
    /// Accepted commands lost (`drop_commands`).
    pub commands_lost: u64,
    /// Commands withheld by `delay_commands`.
    pub commands_delayed: u64,
    /// Withheld commands applied when they arrived, `ticks` late.
    #[serde(default)]
    pub commands_applied_late: u64,
    /// Signals sent to the controller's process (SIGSTOP, SIGCONT, SIGKILL).
    pub signals_sent: u64,
}

#[cfg(test)]
mod tests {
    use super::*;

    fn fault(kind: FaultKind) -> FaultConfig {
        FaultConfig::new(kind, 1.0, Some(0.5))
    }

    #[test]
    fn every_missing_or_foreign_parameter_is_named_with_what_is_allowed() {
        let check = |f: &FaultConfig| f.validate(3, 1e-3, 10_001).map_err(|e| e.to_string());
        let e = check(&fault(FaultKind::SensorBias)).unwrap_err();
        assert!(e.contains("faults[3].value") && e.contains("needs"), "{e}");
        let e = check(&FaultConfig { value: Some(0.1), ..fault(FaultKind::SensorBias) }).unwrap_err();
        assert!(e.contains("faults[3].state") && e.contains("position"), "{e}");
        let e = check(&FaultConfig { rotor: Some(3), value: Some(0.3), ..fault(FaultKind::RotorLoss) }).unwrap_err();
        assert!(e.contains("faults[3].rotor") && e.contains("1 to 2"), "{e}");
        // The quad's four rotors: rotor 3 is one, rotor 5 is not.
        let r3 = FaultConfig { rotor: Some(3), value: Some(0.3), ..fault(FaultKind::RotorLoss) };
        let quad = |f: &FaultConfig| f.validate_with(3, 1e-3, 10_001, VehicleKind::Quad).map_err(|e| e.to_string());
        assert!(quad(&r3).is_ok());
        let r5 = FaultConfig { rotor: Some(5), ..r3.clone() };
        let e = quad(&r5).unwrap_err();
        assert!(e.contains("faults[3].rotor") && e.contains("1 to 4"), "{e}");
        // The quad's sensor: its own components; θ is planar, y is the quad's.
        let on = |kind, state, value| FaultConfig { state: Some(state), value, ..fault(kind) };
        assert!(quad(&on(FaultKind::SensorBias, StateField::Y, Some(0.1))).is_ok());
        assert!(quad(&on(FaultKind::SensorDrift, StateField::Rates, Some(0.1))).is_ok());
        assert!(quad(&on(FaultKind::SensorDropout, StateField::Attitude, None)).is_ok());
        assert!(quad(&on(FaultKind::SensorStuck, StateField::All, None)).is_ok());
        let e = quad(&on(FaultKind::SensorBias, StateField::Theta, Some(0.1))).unwrap_err();
        assert!(e.contains("faults[3].state") && e.contains("attitude, p, q, r"), "{e}");
        let e = check(&on(FaultKind::SensorBias, StateField::Y, Some(0.1))).unwrap_err();
        assert!(e.contains("faults[3].state") && e.contains("planar") && e.contains("thetadot"), "{e}");
        // Nothing is added to a unit quaternion, nor is it held at a number.
        for (kind, value) in [(FaultKind::SensorBias, Some(0.1)), (FaultKind::SensorNoise, Some(2.0))] {
            let e = quad(&on(kind, StateField::All, value)).unwrap_err();
            assert!(e.contains("faults[3].state") && e.contains("unit quaternion"), "{e}");
        }
        let e = quad(&on(FaultKind::SensorStuck, StateField::Attitude, Some(1.0))).unwrap_err();
        assert!(e.contains("faults[3].value") && e.contains("onset"), "{e}");
        let e = check(&FaultConfig { rotor: Some(1), value: Some(1.5), ..fault(FaultKind::RotorLoss) }).unwrap_err();
        assert!(e.contains("faults[3].value") && e.contains("(0, 1]"), "{e}");
        let e = check(&FaultConfig { ticks: Some(0), ..fault(FaultKind::DelaySamples) }).unwrap_err();
        assert!(e.contains("faults[3].ticks") && e.contains("[1, 1000]"), "{e}");
        let e = check(&FaultConfig { value: Some(1.0), ..fault(FaultKind::DropSamples) }).unwrap_err();
        assert!(e.contains("faults[3].value") && e.contains("not a parameter of drop_samples"), "{e}");
        let e = check(&FaultConfig { at: Some(11.0), ..fault(FaultKind::DropSamples) }).unwrap_err();
        assert!(e.contains("faults[3].at") && e.contains("[0, 10]"), "{e}");
        let e = check(&FaultConfig { tick: Some(5), ..fault(FaultKind::DropSamples) }).unwrap_err();
        assert!(e.contains("not both"), "{e}");
        let e = check(&FaultConfig { force: Some([0.0, f64::NAN, 0.0]), ..fault(FaultKind::Gust) }).unwrap_err();
        assert!(e.contains("faults[3].force[1]"), "{e}");
        let e = check(&fault(FaultKind::ControllerKill)).unwrap_err();
        assert!(e.contains("faults[3].duration"), "{e}");
        assert!(check(&FaultConfig { force: Some([1.0, 0.0, 0.0]), ..fault(FaultKind::Gust) }).is_ok());
    }
}
