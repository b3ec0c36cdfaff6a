//! The altitude PID (37)–(38), shared by all three position controllers.

use crate::Trapezoid;
use common::config::AltitudeGains;
use common::Clamp;

/// Altitude PID state: the integral of e_z1.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AltitudePid {
    kp: f64,
    ki: f64,
    kd: f64,
    m: f64,
    g: f64,
    integral: Trapezoid,
}

/// One altitude update.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AltitudeOut {
    /// e_z1 = z − z_d (35).
    pub ez1: f64,
    /// e_z2 = ż − ż_d (35).
    pub ez2: f64,
    /// u_z (38) (m/s²).
    pub u_z: f64,
    /// F = m·u_z/c_θ (37), before the (16) clamp (N).
    pub f: f64,
}

impl AltitudePid {
    /// With gains (k_pz, k_iz, k_dz), mass `m` (kg), gravity `g` and sample period `h`.
    pub fn new(gains: &AltitudeGains, m: f64, g: f64, h: f64) -> Self {
        Self { kp: gains.kp, ki: gains.ki, kd: gains.kd, m, g, integral: Trapezoid::new(h) }
    }

    /// (38) and (37) for the measured z, ż, cos θ and the reference z_d, ż_d, z̈_d; ∫e_z1 is held
    /// when the last F was clamped (16) the way this error pushes it (−e_z1: (38) subtracts
    /// k_iz·∫e_z1); `Clamp::Free` always integrates. `d_hat` (m/s²), when given, is subtracted
    /// from u_z (the observer's disturbance feedforward).
    #[inline]
    pub fn update(
        &mut self,
        z: f64,
        zdot: f64,
        cos_theta: f64,
        zd: &common::prefilter::Reference1,
        last_force: Clamp,
        d_hat: Option<f64>,
    ) -> AltitudeOut {
        let ez1 = z - zd.p;
        let ez2 = zdot - zd.d1;
        let iz = self.integral.update_unless(ez1, last_force.resists(-ez1));
        let u_z = zd.d2 - self.kp * ez1 - self.ki * iz - self.kd * ez2 + self.g; // (38)
        let u_z = match d_hat {
            None => u_z,
            Some(d) => u_z - d, // z̈ = F c/m − g + d_z/m: ask F c/m = u_z − d̂_z
        };
        let f = self.m * u_z / cos_theta; // (37)
        AltitudeOut { ez1, ez2, u_z, f }
    }

    /// Sets ∫e_z1 (tests that evaluate the law at a chosen point).
    #[cfg(test)]
    pub(crate) fn set_integral(&mut self, value: f64) {
        self.integral = Trapezoid { sum: value, ..Trapezoid::new(self.integral.h) };
    }

    /// ∫e_z1 so far (m·s).
    pub fn integral(&self) -> f64 {
        self.integral.value()
    }

    /// k_pz, k_iz, k_dz.
    pub fn gains(&self) -> (f64, f64, f64) {
        (self.kp, self.ki, self.kd)
    }
}
