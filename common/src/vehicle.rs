//! The vehicle description on the wire (`wire::VehicleInfo`) to and from a config: the plant
//! publishes what its config flies, and a controller takes it over its own config's defaults.
//! Here, not in `wire`, because the wire knows nothing of the config.

use wire::{VehicleInfo, KIND_PLANAR, KIND_QUAD, MAX_ROTORS, PROTOCOL_VERSION, STATE_SLOTS, VEHICLE_REALTIME};

use crate::config::Pace;
use crate::quad::Geometry;
use crate::{Config, ConfigError};

pub use crate::config::VehicleKind as Kind;

impl Kind {
    /// The kind a description says, or an error naming the value (a plant of another build).
    pub fn of(v: &VehicleInfo) -> Result<Self, ConfigError> {
        match (v.kind, v.rotors) {
            (KIND_PLANAR, 2) => Ok(Kind::Planar),
            (KIND_QUAD, 4) => Ok(Kind::Quad),
            (KIND_PLANAR | KIND_QUAD, n) => Err(ConfigError::Field {
                field: "vehicle.rotors".into(),
                message: format!("{} rotors do not fit kind {} (planar: 2, quad: 4)", n, v.kind),
            }),
            (k, _) => Err(ConfigError::Field {
                field: "vehicle.kind".into(),
                message: format!("must be {KIND_PLANAR} (planar) or {KIND_QUAD} (quad), got {k}"),
            }),
        }
    }

    /// Its name: `planar`, `quad`.
    pub fn name(self) -> &'static str {
        match self {
            Kind::Planar => "planar",
            Kind::Quad => "quad",
        }
    }
}

impl Config {
    /// The part of a description every vehicle shares: version, pace, ticks, budget and timing.
    fn timing_info(&self, kind: u32, rotors: u32) -> VehicleInfo {
        let realtime = self.lockstep.pace == Pace::Realtime;
        VehicleInfo {
            version: PROTOCOL_VERSION,
            flags: if realtime { VEHICLE_REALTIME } else { 0 },
            ticks: self.sim.ticks(),
            budget_ns: if realtime { self.lockstep.budget_us * 1000 } else { 0 },
            h: self.sim.h,
            kind,
            rotors,
            peer_timeout_ns: self.lockstep.peer_timeout_ms * 1_000_000,
            failsafe_after_misses: self.failsafe.after_misses,
            max_lag_ticks: self.lockstep.max_lag_ticks,
            ..VehicleInfo::default()
        }
    }

    /// The description of the planar vehicle this config flies, as the plant publishes it.
    pub fn vehicle_info(&self) -> VehicleInfo {
        let p = &self.plant;
        let act = crate::Actuator::new(p);
        let n = &self.noise;
        let (vt, va) = if n.enabled { (n.var_translation, n.var_attitude) } else { (0.0, 0.0) };
        let mut noise_var = [0.0; STATE_SLOTS];
        for i in [0, 2, 3, 5] {
            noise_var[i] = vt;
        }
        noise_var[wire::slot::THETA] = va;
        noise_var[wire::slot::THETADOT] = va;
        let mut rotor_pos = [[0.0; 2]; MAX_ROTORS];
        // Rotor 1 gives +M about y: it sits behind the centre (x = −L), rotor 2 ahead.
        rotor_pos[0] = [-p.l, 0.0];
        rotor_pos[1] = [p.l, 0.0];
        VehicleInfo {
            m: p.m,
            g: p.g,
            l: p.l,
            inertia: [0.0, p.j, 0.0],
            c_t: p.c_t,
            drag: [p.c_dx, 0.0, p.c_dz],
            drag_rot: [0.0, p.c_dtheta, 0.0],
            omega_min: act.omega_min,
            omega_max: act.omega_max,
            f_min: act.f_min,
            f_max: act.f_max,
            rotor_pos,
            noise_var,
            ..self.timing_info(KIND_PLANAR, 2)
        }
    }

    /// The description of the quad this config's `[quad]` flies, as the plant publishes it.
    pub fn quad_vehicle_info(&self) -> Result<VehicleInfo, ConfigError> {
        let q = &self.quad;
        let geo = Geometry::new(q)?;
        // Position and velocity per component; the attitude as a rotation vector per body axis
        // (slots 7–9; the w slot 0); the body rates (`[quad_sensor]`, else `[noise]`'s).
        let var = self.quad_sensor.variances(&self.noise);
        let mut noise_var = [0.0; STATE_SLOTS];
        noise_var[..6].copy_from_slice(&var[..6]);
        noise_var[7..].copy_from_slice(&var[6..]);
        let (f_min, f_max) = q.thrust_range();
        let mut rotor_pos = [[0.0; 2]; MAX_ROTORS];
        let mut rotor_spin = [0.0; MAX_ROTORS];
        for (i, r) in geo.rotors.iter().enumerate() {
            rotor_pos[i] = r.pos;
            rotor_spin[i] = r.spin;
        }
        Ok(VehicleInfo {
            m: q.m,
            g: q.g,
            l: q.l,
            inertia: q.j,
            c_t: q.c_t,
            c_q: q.c_q,
            drag: q.c_d,
            drag_rot: q.c_rot,
            omega_min: q.omega_min,
            omega_max: q.omega_max,
            f_min,
            f_max,
            tau_motor: q.tau_motor,
            rotor_pos,
            rotor_spin,
            noise_var,
            ..self.timing_info(KIND_QUAD, 4)
        })
    }

    /// This config with what the wire says of the vehicle, the step, the pace, the budget and the
    /// plant's timing (the controller's own gains, waits and real-time set-up stay its own), and
    /// the kind of vehicle it is. Every value is then checked as the plant's config would be, so
    /// garbage on the wire is refused by field.
    pub fn flying(&self, vehicle: &VehicleInfo) -> Result<(Config, Kind), ConfigError> {
        let (mut c, v) = (self.clone(), vehicle);
        let kind = Kind::of(v)?;
        match kind {
            Kind::Planar => {
                c.plant.m = v.m;
                c.plant.l = v.l;
                c.plant.j = v.inertia[1];
                c.plant.c_t = v.c_t;
                c.plant.g = v.g;
                c.plant.c_dx = v.drag[0];
                c.plant.c_dz = v.drag[2];
                c.plant.c_dtheta = v.drag_rot[1];
                c.plant.omega_idle = v.omega_min;
                c.plant.omega_max = Some(v.omega_max);
                c.noise.var_translation = v.noise_var[0];
                c.noise.var_attitude = v.noise_var[wire::slot::THETA];
            }
            Kind::Quad => {
                let q = &mut c.quad;
                q.m = v.m;
                q.g = v.g;
                q.l = v.l;
                q.j = v.inertia;
                q.c_t = v.c_t;
                q.c_q = v.c_q;
                q.c_d = v.drag;
                q.c_rot = v.drag_rot;
                q.omega_min = v.omega_min;
                q.omega_max = v.omega_max;
                q.tau_motor = v.tau_motor;
                q.layout = crate::quad::Layout::of_rotors(&v.rotor_pos, &v.rotor_spin, v.l).ok_or_else(|| {
                    ConfigError::Field {
                        field: "vehicle.rotor_pos".into(),
                        message: "the rotors are neither quad X nor quad + in Betaflight's motor order".into(),
                    }
                })?;
                c.noise.var_translation = v.noise_var[0];
                c.noise.var_attitude = v.noise_var[wire::slot::RATE];
                // Every component's own variance, as the plant's sensor draws it.
                let three = |i: usize| Some([v.noise_var[i], v.noise_var[i + 1], v.noise_var[i + 2]]);
                c.quad_sensor = crate::quad::QuadSensorConfig {
                    var_position: three(wire::slot::POS),
                    var_velocity: three(wire::slot::VEL),
                    var_attitude: three(wire::slot::QUAT + 1),
                    var_rates: three(wire::slot::RATE),
                };
            }
        }
        c.noise.enabled = v.noise_var.iter().any(|&v| v != 0.0);
        c.sim.vehicle = kind;
        c.sim.h = v.h;
        if v.ticks > 0 {
            c.sim.duration = (v.ticks - 1) as f64 * v.h;
        }
        if v.flags & VEHICLE_REALTIME != 0 {
            c.lockstep.pace = Pace::Realtime;
            c.lockstep.budget_us = v.budget_ns / 1000;
        } else {
            c.lockstep.pace = Pace::Free;
        }
        c.lockstep.peer_timeout_ms = v.peer_timeout_ns / 1_000_000;
        c.failsafe.after_misses = v.failsafe_after_misses;
        c.lockstep.max_lag_ticks = v.max_lag_ticks;
        c.validate()?;
        Ok((c, kind))
    }
}

/// The reference a config's vehicle flies (`sim.vehicle`): the planar `[trajectory]` or the
/// quad's `[quad_trajectory]`, computed as the plant computes it (a live view, an ESC bridge).
#[derive(Debug, Clone, PartialEq)]
pub enum Path {
    /// The planar vehicle's pre-filtered step.
    Planar(Box<crate::prefilter::Trajectory>),
    /// The quad's trajectory.
    Quad(Box<crate::quad::QuadTrajectory>),
}

impl Path {
    /// The path of the vehicle `cfg` flies.
    pub fn of_config(cfg: &Config) -> Self {
        match cfg.sim.vehicle {
            Kind::Planar => Path::Planar(Box::new(crate::prefilter::Trajectory::from_config(&cfg.trajectory))),
            Kind::Quad => Path::Quad(Box::new(cfg.quad_trajectory.trajectory())),
        }
    }

    /// The reference rows x, y, z, ψ of a Sample at t, each with four derivatives.
    #[inline]
    pub fn rows(&self, t: f64) -> [[f64; 5]; wire::REFERENCE_ROWS] {
        match self {
            Path::Planar(tr) => tr.at(t).rows(),
            Path::Quad(tr) => tr.at(t).rows(),
        }
    }

    /// [x_d, y_d, z_d, ψ_d] at t (the planar vehicle's y_d = ψ_d = 0).
    pub fn position(&self, t: f64) -> [f64; 4] {
        match self {
            Path::Planar(tr) => {
                let (x, z) = tr.position_at(t);
                [x, 0.0, z, 0.0]
            }
            Path::Quad(tr) => {
                let r = tr.at(t);
                [r.p[0].p, r.p[1].p, r.p[2].p, r.psi.p]
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_reference_travels_bit_for_bit() {
        let traj = crate::Trajectory::from_config(&Config::default().trajectory);
        let r = traj.at(1.234);
        let s = wire::Sample::new(wire::Header::new(7, 0, 1), &crate::State::default(), &r);
        assert_eq!(s.reference(), r);
        assert_eq!(s.reference[wire::row::X][4], r.x.d4);
    }

    #[test]
    fn the_vehicle_description_gives_back_the_plants_config() {
        let mut cfg = Config::default();
        cfg.plant.m = 0.7;
        cfg.lockstep.pace = Pace::Free;
        cfg.noise.var_attitude = 2e-5;
        let v = cfg.vehicle_info();
        // A controller with the defaults learns the plant's vehicle from the wire.
        let (got, kind) = Config::default().flying(&v).unwrap();
        assert_eq!(kind, Kind::Planar);
        assert_eq!(got.plant.m, 0.7);
        assert_eq!(got.noise, cfg.noise);
        assert_eq!(got.lockstep.pace, Pace::Free);
        assert_eq!(got.sim.ticks(), cfg.sim.ticks());
        assert_eq!(crate::Actuator::new(&got.plant), crate::Actuator::new(&cfg.plant));
        // Garbage on the wire is refused by field, never flown.
        let bad = VehicleInfo { m: f64::NAN, ..v };
        let e = Config::default().flying(&bad).unwrap_err();
        assert!(e.to_string().contains("plant.m"), "{e}");
        let e = Config::default().flying(&VehicleInfo { kind: 7, ..v }).unwrap_err();
        assert!(e.to_string().contains("vehicle.kind"), "{e}");
    }

    #[test]
    fn the_quads_description_gives_back_its_params_and_the_plants_timing() {
        let mut cfg = Config::default();
        cfg.quad.m = 0.8;
        cfg.quad.tau_motor = 0.02;
        cfg.quad.layout = crate::quad::Layout::Plus;
        cfg.failsafe.after_misses = 7;
        cfg.lockstep.peer_timeout_ms = 250;
        cfg.lockstep.max_lag_ticks = 9;
        let v = cfg.quad_vehicle_info().unwrap();
        assert_eq!((v.kind, v.rotors), (KIND_QUAD, 4));
        let (got, kind) = Config::default().flying(&v).unwrap();
        assert_eq!(kind, Kind::Quad);
        assert_eq!(got.quad, cfg.quad);
        assert_eq!(got.failsafe.after_misses, 7);
        assert_eq!(got.lockstep.peer_timeout_ms, 250);
        assert_eq!(got.lockstep.max_lag_ticks, 9);
        // A quad whose rotors are in no known order is refused by field.
        let mut odd = v;
        odd.rotor_spin[0] = -odd.rotor_spin[0];
        let e = Config::default().flying(&odd).unwrap_err();
        assert!(e.to_string().contains("vehicle.rotor_pos"), "{e}");
        let e = Config::default().flying(&VehicleInfo { rotors: 3, ..v }).unwrap_err();
        assert!(e.to_string().contains("vehicle.rotors"), "{e}");
        // Garbage in the quad's values is refused by the quad's own field names.
        let e = Config::default().flying(&VehicleInfo { inertia: [1.0, 0.001, 0.001], ..v }).unwrap_err();
        assert!(e.to_string().contains("quad.j[0]"), "{e}");
    }

    #[test]
    fn the_quads_sensor_variances_travel_per_component() {
        let mut cfg = Config::load(None, &["sim.vehicle=quad".into()]).unwrap();
        cfg.quad_sensor.var_position = Some([0.01, 0.02, 0.03]);
        cfg.quad_sensor.var_rates = Some([1e-4, 2e-4, 3e-4]);
        let v = cfg.quad_vehicle_info().unwrap();
        assert_eq!(v.noise_var[..3], [0.01, 0.02, 0.03]);
        assert_eq!(v.noise_var[3..6], [cfg.noise.var_translation; 3]);
        assert_eq!(v.noise_var[6], 0.0, "the quaternion's w slot");
        assert_eq!(v.noise_var[7..10], [cfg.noise.var_attitude; 3]);
        assert_eq!(v.noise_var[10..], [1e-4, 2e-4, 3e-4]);
        let (flown, kind) = Config::default().flying(&v).unwrap();
        assert_eq!(kind, Kind::Quad);
        assert_eq!(flown.quad_sensor.variances(&flown.noise), cfg.quad_sensor.variances(&cfg.noise));
    }
}
