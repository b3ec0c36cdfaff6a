//! A controller of your own in the loop: a PD cascade flying the plant's reference.
//! `cargo run --release -p ctrl-proc --example pd -- INSTANCE`, beside `plant-proc --instance INSTANCE`.
use ctrl_proc::{serve, ControlOutput, Controller, Reference, ServeOptions, State, VehicleInfo};

struct Pd(VehicleInfo);

impl Controller for Pd {
    fn update(&mut self, y: &State, r: &Reference) -> ControlOutput {
        let v = &self.0;
        // Altitude: F cos θ = m (g + z̈_d + k_p e_z + k_d ė_z); lateral: m ẍ = F sin θ (PROTOCOL.md).
        let az = r.z.d2 + 16.0 * (r.z.p - y.z) + 8.0 * (r.z.d1 - y.zdot);
        let f = v.m * (v.g + az) / y.theta.cos().max(0.5);
        let ax = r.x.d2 + 4.0 * (r.x.p - y.x) + 4.0 * (r.x.d1 - y.xdot);
        let theta_d = (ax / v.g).clamp(-0.5, 0.5);
        // The planar vehicle keeps its inertia J about y, the axis normal to its plane.
        let m = v.inertia[1] * (400.0 * (theta_d - y.theta) - 40.0 * y.thetadot);
        // Rotor speeds from (F, M): Ω₁² − Ω₂² = M/(L C_T), Ω₁² + Ω₂² = F/C_T, each inside the limits.
        let (lo, hi) = (v.omega_min * v.omega_min, v.omega_max * v.omega_max);
        let w = |s: f64| (0.5 * (f / v.c_t + s * m / (v.l * v.c_t))).clamp(lo, hi).sqrt();
        ControlOutput { omega1: w(1.0), omega2: w(-1.0), ..Default::default() }
    }
}

fn main() -> anyhow::Result<()> {
    let instance = std::env::args().nth(1).unwrap_or_else(|| "default".into());
    let run = serve(&ServeOptions::new(&instance), |v, _| Pd(*v))?;
    let r = &run.result;
    eprintln!("pd: answered {} samples, {}, compute p50 {} ns", r.answered, r.ending, r.compute.p50);
    Ok(())
}
