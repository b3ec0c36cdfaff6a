//! The simulated plant as the clock master's vehicle: [`SimVehicle`], which `runtime::clock_master`
//! drives, and [`RecordedVehicle`], a recorded run replayed tick by tick.
//!
//! The loop itself (clock, deadlines, judging, accounting, records) is
//! `runtime::clock_master::run`, the same for the ESC bridge, the in-process
//! simulation and the socket baselines. What is the plant's is here: the sample
//! (truth plus sensor noise), the RK4 step with the applied rotor speeds held over
//! the tick, and the failsafe (descend and recover: a controller may take over).

use std::convert::Infallible;

use common::config::Config;
use common::judge::Limits;
use common::wire::{Slots, MAX_ROTORS};
use common::{Actuator, Trajectory};
use runtime::clock_master::{Actuation, Applied, Cause, FailsafeKind, Policy, Rows, Vehicle};

use crate::failsafe::Failsafe;
use crate::Plant;

/// The policy of a simulated vehicle, planar or quad: its failsafe flies and gives control back,
/// a dead controller does not end the run (a new one may take over), a diverged flight does, and
/// ticks lost behind wall time are integrated with the held command.
const SIMULATED: Policy = Policy {
    failsafe: FailsafeKind::Recover,
    dead_peer_ends_run: false,
    stop_on_divergence: true,
    skip_when_behind: true,
};

/// The simulated quadrotor as the clock master's vehicle.
pub struct SimVehicle {
    plant: Plant,
    act: Actuator,
    fs: Failsafe,
    params: common::config::PlantParams,
    traj: Trajectory,
}

impl SimVehicle {
    /// A plant at rest at the origin with the config's parameters, noise seed and failsafe.
    pub fn new(cfg: &Config) -> Self {
        let plant = Plant::new(cfg);
        Self {
            act: *plant.actuator(),
            plant,
            fs: Failsafe::new(&cfg.failsafe),
            params: cfg.plant.clone(),
            traj: Trajectory::from_config(&cfg.trajectory),
        }
    }

    /// The plant inside.
    pub fn plant(&self) -> &Plant {
        &self.plant
    }
}

impl Vehicle for SimVehicle {
    fn kind(&self) -> common::vehicle::Kind {
        common::vehicle::Kind::Planar
    }
    type Frame = ();
    type Error = Infallible;

    fn policy(&self) -> Policy {
        SIMULATED
    }

    #[inline]
    fn sample(&mut self, _k: u64, _t: f64) -> Slots {
        self.plant.sample().to_slots()
    }

    fn truth_now(&self) -> Option<Slots> {
        Some(self.plant.state().to_slots())
    }

    #[inline]
    fn reference(&self, _k: u64, t: f64) -> Rows {
        self.traj.at(t).rows()
    }

    fn limits(&self) -> Limits {
        Limits::planar(&self.act)
    }

    fn failsafe(&mut self, _k: u64, _cause: Cause) {
        self.fs.enter();
    }

    #[inline]
    fn actuate(&mut self, _k: u64, t: f64, h: f64, a: &Actuation) -> Result<Applied<()>, Infallible> {
        // Before the first valid command the rotors idle, the safe state of a real ESC.
        let held = a.planar_held().map_or((self.act.omega_min, self.act.omega_min), |w| (w[0], w[1]));
        let applied = if a.failsafe { self.fs.rotors(&a.planar_y(), held, &self.params, &self.act) } else { held };
        let truth = *self.plant.state();
        // A scenario's faults: a rotor giving less thrust than its speed would, a gust. The speeds
        // recorded are the rotors' own; the wrench recorded is what they truly gave.
        let e = &a.effects;
        let wrench = if e.thrust[..2] == [1.0, 1.0] {
            self.act.wrench(applied.0, applied.1)
        } else {
            self.act.wrench_with_thrust(applied.0, applied.1, [e.thrust[0], e.thrust[1]])
        };
        if e.gust == [0.0; 3] {
            self.plant.step(t, h, wrench);
        } else {
            self.plant.step_with_gust(t, h, wrench, e.gust);
        }
        Ok(Applied::planar([applied.0, applied.1], wrench, Some(truth), ()))
    }
}

/// A recorded run as the clock master's vehicle: the samples a plant published, tick by tick,
/// with the truth it recorded. Whatever the controller answers is judged, counted and recorded
/// as in a live run, so a controller can be replayed against a run and compared command by
/// command (the truth does not react: it is the record's).
pub struct RecordedVehicle {
    records: Vec<runtime::record::PlantRecord>,
    limits: Limits,
}

impl RecordedVehicle {
    /// Replays `records` (e.g. `plant_record.bin` of a run folder), judging commands against the
    /// rotor limits of `cfg`'s planar vehicle.
    pub fn new(records: Vec<runtime::record::PlantRecord>, cfg: &Config) -> Self {
        Self { records, limits: Limits::planar(&Actuator::new(&cfg.plant)) }
    }
}

impl Vehicle for RecordedVehicle {
    // A planar plant's record: its rows and limits are the planar vehicle's.
    fn kind(&self) -> common::vehicle::Kind {
        common::vehicle::Kind::Planar
    }
    type Frame = ();
    type Error = Infallible;

    fn policy(&self) -> Policy {
        // The record flew its own failsafe; a replay never skips and never stops early.
        Policy {
            failsafe: FailsafeKind::Recover,
            dead_peer_ends_run: false,
            stop_on_divergence: false,
            skip_when_behind: false,
        }
    }

    fn ticks(&self) -> Option<u64> {
        Some(self.records.len() as u64)
    }

    fn sample(&mut self, k: u64, _t: f64) -> Slots {
        self.records.get(k as usize).map_or_else(Slots::default, |r| r.sample.state)
    }

    fn reference(&self, k: u64, _t: f64) -> Rows {
        // The very rows the plant published: the record flew this reference.
        self.records.get(k as usize).map_or_else(Rows::default, |r| r.sample.reference)
    }

    fn limits(&self) -> Limits {
        self.limits
    }

    fn failsafe(&mut self, _k: u64, _cause: Cause) {}

    fn actuate(&mut self, k: u64, _t: f64, _h: f64, _a: &Actuation) -> Result<Applied<()>, Infallible> {
        let Some(r) = self.records.get(k as usize) else {
            return Ok(Applied { omega: [0.0; MAX_ROTORS], f: 0.0, torque: [0.0; 3], truth: None, frame: () });
        };
        let t = &r.truth;
        Ok(Applied { omega: t.omega, f: t.f, torque: t.torque, truth: Some(t.state), frame: () })
    }
}

/// The simulated 6-DoF quad as the clock master's vehicle (`sim.vehicle = "quad"`): the rigid
/// body of `vehicles::quad` with its sensor, flying `[quad_trajectory]`. It starts on the
/// trajectory (its position and velocity), level, rotors at hover: the start of
/// `quadstep sim --vehicle quad`. The disturbances are the (8)-style defaults of
/// `vehicles::quad::QuadDisturbance`, switched by `disturbance.enabled` and `disturbance.drag`;
/// a scenario's rotor faults and gusts act on it.
pub struct SimQuad {
    quad: vehicles::quad::Quad,
    traj: common::quad::QuadTrajectory,
    fs: crate::failsafe::QuadFailsafe,
}

impl SimQuad {
    /// The quad of `cfg` at the start of its trajectory; refused when `[quad]` fails its checks.
    pub fn new(cfg: &Config) -> Result<Self, common::ConfigError> {
        let quad = vehicles::quad::Quad::of_config(cfg)?;
        let traj = cfg.quad_trajectory.trajectory();
        Ok(Self { quad, traj, fs: crate::failsafe::QuadFailsafe::new(&cfg.failsafe) })
    }

    /// The quad inside.
    pub fn quad(&self) -> &vehicles::quad::Quad {
        &self.quad
    }
}

impl Vehicle for SimQuad {
    fn kind(&self) -> common::vehicle::Kind {
        common::vehicle::Kind::Quad
    }
    type Frame = ();
    type Error = Infallible;

    fn policy(&self) -> Policy {
        SIMULATED
    }

    #[inline]
    fn sample(&mut self, _k: u64, _t: f64) -> Slots {
        self.quad.sample().to_slots()
    }

    fn truth_now(&self) -> Option<Slots> {
        Some(self.quad.state().to_slots())
    }

    #[inline]
    fn reference(&self, _k: u64, t: f64) -> Rows {
        self.traj.at(t).rows()
    }

    fn limits(&self) -> Limits {
        Limits::quad(self.quad.params())
    }

    fn failsafe(&mut self, _k: u64, _cause: Cause) {
        self.fs.enter();
    }

    fn ground(&self) -> Option<runtime::outcome::Ground> {
        let t = self.quad.touchdowns();
        self.quad.params().ground.then_some(runtime::outcome::Ground {
            touchdowns: t.count,
            fastest_touchdown_mps: t.fastest,
            last_touchdown_mps: t.last,
            on_ground_at_end: t.on_ground,
        })
    }

    #[inline]
    fn actuate(&mut self, _k: u64, t: f64, h: f64, a: &Actuation) -> Result<Applied<()>, Infallible> {
        let p = *self.quad.params();
        // Before the first valid command the rotors hold hover: the quad starts in flight on its
        // trajectory, as `quadstep sim --vehicle quad` does (a planar plant idles on the ground).
        let held = a.held.map_or([p.hover_speed(); 4], |w| [w[0], w[1], w[2], w[3]]);
        let cmd = if a.failsafe {
            let y = common::wire::QuadState::from_slots(a.y);
            self.fs.rotors(&y, held, &p, self.quad.geometry())
        } else {
            held
        };
        let truth = self.quad.state().to_slots();
        // A scenario's faults: a rotor giving less thrust than its speed would, a gust (world
        // force). The speeds recorded are the rotors' own; the wrench is what they truly gave.
        let e = &a.effects;
        let applied = if e.any() {
            self.quad.step_rotors_with(t, h, cmd, e.thrust, e.gust)
        } else {
            self.quad.step_rotors(t, h, cmd)
        };
        let mut omega = [0.0; MAX_ROTORS];
        // The rotors' own speeds, which gave the wrench (with a motor lag, not the commanded ones).
        omega[..4].copy_from_slice(&applied.omega);
        let w = applied.wrench;
        Ok(Applied { omega, f: w[0], torque: [w[1], w[2], w[3]], truth: Some(truth), frame: () })
    }
}
