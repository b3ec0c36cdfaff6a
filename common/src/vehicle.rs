//! The vehicle description on the wire (`wire::VehicleInfo`) to and from a config: the plant
//! publishes what its config flies, and a controller takes it over its own config's defaults.
//! Here, not in `wire`, because the wire knows nothing of the config.

use wire::{VehicleInfo, PROTOCOL_VERSION, VEHICLE_REALTIME};

use crate::config::Pace;
use crate::{Config, ConfigError};

impl Config {
    /// The description of the vehicle this config flies, as the plant publishes it.
    pub fn vehicle_info(&self) -> VehicleInfo {
        let cfg = self;
        let p = &cfg.plant;
        let act = crate::Actuator::new(p);
        let realtime = cfg.lockstep.pace == Pace::Realtime;
        let n = &cfg.noise;
        let (vt, va) = if n.enabled { (n.var_translation, n.var_attitude) } else { (0.0, 0.0) };
        VehicleInfo {
            version: PROTOCOL_VERSION,
            flags: if realtime { VEHICLE_REALTIME } else { 0 },
            ticks: cfg.sim.ticks(),
            budget_ns: if realtime { cfg.lockstep.budget_us * 1000 } else { 0 },
            h: cfg.sim.h,
            m: p.m,
            l: p.l,
            j: p.j,
            c_t: p.c_t,
            g: p.g,
            c_dx: p.c_dx,
            c_dz: p.c_dz,
            c_dtheta: p.c_dtheta,
            omega_min: act.omega_min,
            omega_max: act.omega_max,
            f_min: act.f_min,
            f_max: act.f_max,
            noise_var: [vt, vt, va, vt, vt, va],
        }
    }

    /// This config with what the wire says of the vehicle, the step, the pace and the budget (the
    /// controller's own gains, waits and real-time set-up stay its own). Every value is then
    /// checked as the plant's config would be, so garbage on the wire is refused by field.
    pub fn flying(&self, vehicle: &VehicleInfo) -> Result<Config, ConfigError> {
        let (mut c, v) = (self.clone(), vehicle);
        c.plant.m = v.m;
        c.plant.l = v.l;
        c.plant.j = v.j;
        c.plant.c_t = v.c_t;
        c.plant.g = v.g;
        c.plant.c_dx = v.c_dx;
        c.plant.c_dz = v.c_dz;
        c.plant.c_dtheta = v.c_dtheta;
        c.plant.omega_idle = v.omega_min;
        c.plant.omega_max = Some(v.omega_max);
        c.sim.h = v.h;
        if v.ticks > 0 {
            c.sim.duration = (v.ticks - 1) as f64 * v.h;
        }
        c.noise.enabled = v.noise_var.iter().any(|&v| v != 0.0);
        c.noise.var_translation = v.noise_var[0];
        c.noise.var_attitude = v.noise_var[2];
        if v.flags & VEHICLE_REALTIME != 0 {
            c.lockstep.pace = Pace::Realtime;
            c.lockstep.budget_us = v.budget_ns / 1000;
        } else {
            c.lockstep.pace = Pace::Free;
        }
        c.validate()?;
        Ok(c)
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
        assert_eq!(s.x_ref[4], r.x.d4);
    }

    #[test]
    fn the_vehicle_description_gives_back_the_plants_config() {
        let mut cfg = Config::default();
        cfg.plant.m = 0.7;
        cfg.lockstep.pace = Pace::Free;
        cfg.noise.var_attitude = 2e-5;
        let v = cfg.vehicle_info();
        // A controller with the defaults learns the plant's vehicle from the wire.
        let got = Config::default().flying(&v).unwrap();
        assert_eq!(got.plant.m, 0.7);
        assert_eq!(got.noise, cfg.noise);
        assert_eq!(got.lockstep.pace, Pace::Free);
        assert_eq!(got.sim.ticks(), cfg.sim.ticks());
        assert_eq!(crate::Actuator::new(&got.plant), crate::Actuator::new(&cfg.plant));
        // Garbage on the wire is refused by field, never flown.
        let bad = VehicleInfo { m: f64::NAN, ..v };
        let e = Config::default().flying(&bad).unwrap_err();
        assert!(e.to_string().contains("plant.m"), "{e}");
    }
}
