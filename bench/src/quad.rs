//! The 6-DoF quad flown in-process (`quadstep sim --vehicle quad`): AIBC-6 and CPID-6 from
//! `ctrl-proc` against the rigid body of `vehicles`, at h = 1 ms with the rotor speeds held over
//! each step, on the helix and the figure-8, with the paper's noise and (8)-style disturbances.
//! Every figure is measured on the plant's truth. Over the wire the same laws fly the same quad:
//! `quadstep fly --vehicle quad` (plant-proc's `SimQuad`, ctrl-proc's `QuadResponder`).

// Loops over the axes index several arrays at once, as the equations do.
#![allow(clippy::needless_range_loop)]

use common::config::{Config, NoiseConfig};
use common::quad::QuadTrajectory;
use ctrl_proc::quad::QuadController;
use serde::Serialize;
use vehicles::quad::{Quad, QuadDisturbance, QuadParams, QuadState};

/// A flight ends as diverged when a position error exceeds this (m).
pub const DIVERGED_M: f64 = 1.0;

/// What one flight measured, from the plant's truth.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct QuadFlight {
    /// RMSE of x, y, z (m) and ψ (rad) over the ticks flown.
    pub rmse: [f64; 4],
    /// Share of ticks with a rotor at its limit.
    pub saturated: f64,
    /// The largest tilt of the body z from vertical (rad).
    pub max_tilt: f64,
    /// When a position error first exceeded [`DIVERGED_M`] (s), if it did; the flight stops there.
    pub diverged_at: Option<f64>,
}

/// The two trajectories of the table: a climbing helix (r = 1 m, ω = 0.5 rad/s, 0.1 m/s, ψ =
/// 0.3 rad) and a figure-8 (a = 1.5 m, ω = 0.4 rad/s, ψ = 0), both at z = 1 m.
pub const TRAJECTORIES: [(&str, QuadTrajectory); 2] = [
    ("helix", QuadTrajectory::Helix { start: [0.0, 0.0, 1.0], radius: 1.0, omega: 0.5, climb: 0.1, psi: 0.3 }),
    ("figure-8", QuadTrajectory::Figure8 { centre: [0.0, 0.0, 1.0], a: 1.5, omega: 0.4, psi: 0.0 }),
];

/// The conditions of a flight: the sensor's noise and the disturbances.
#[derive(Debug, Clone, PartialEq)]
pub struct Conditions {
    /// Sensor noise: `[noise]`'s switch and variances.
    pub noise: NoiseConfig,
    /// The variance per component where `[quad_sensor]` gives one.
    pub sensor: common::quad::QuadSensorConfig,
    /// Disturbances and drag.
    pub disturbance: QuadDisturbance,
}

impl Conditions {
    /// No noise, no disturbance, no drag.
    pub fn nominal() -> Self {
        Self {
            noise: NoiseConfig { enabled: false, ..NoiseConfig::default() },
            sensor: Default::default(),
            disturbance: QuadDisturbance { enabled: false, drag: false, ..Default::default() },
        }
    }

    /// `noise` on the sensor and the default disturbances with drag.
    pub fn disturbed(noise: NoiseConfig) -> Self {
        Self { noise, sensor: Default::default(), disturbance: QuadDisturbance::default() }
    }

    /// The config's: `[noise]` with `[quad_sensor]`, `[quad_disturbance]` switched by `[disturbance]`.
    pub fn of_config(cfg: &Config) -> Self {
        Self { noise: cfg.noise.clone(), sensor: cfg.quad_sensor, disturbance: QuadDisturbance::of_config(cfg) }
    }
}

/// Flies `law` on `tr` for `seconds` at step `h` under `on`: the quad starts on the trajectory
/// (its position and velocity), level, ψ = 0, rotors at hover.
pub fn fly(
    law: &mut dyn QuadController,
    quad: QuadParams,
    tr: QuadTrajectory,
    on: &Conditions,
    seed: u64,
    seconds: f64,
    h: f64,
) -> QuadFlight {
    fly_traced(law, quad, tr, on, seed, seconds, h, None)
}

/// [`fly`], each tick's row pushed onto `trace` when one is given (`sim --vehicle quad --trace`).
#[allow(clippy::too_many_arguments)]
pub fn fly_traced(
    law: &mut dyn QuadController,
    quad: QuadParams,
    tr: QuadTrajectory,
    on: &Conditions,
    seed: u64,
    seconds: f64,
    h: f64,
    mut trace: Option<&mut Vec<runtime::record::QuadTraceRow>>,
) -> QuadFlight {
    // Invariant: the caller's law was built from these parameters, which passed their checks.
    let mut plant =
        Quad::with_sensor(quad, on.disturbance, &on.noise, &on.sensor, seed).expect("validated quad parameters");
    let r0 = tr.at(0.0);
    plant.set(
        QuadState { p: r0.p.map(|a| a.p), v: r0.p.map(|a| a.d1), ..QuadState::default() },
        [quad.hover_speed(); 4],
    );
    let n = (seconds / h).round() as usize;
    let (mut sq, mut sat, mut tilt, mut flown, mut diverged_at) = ([0.0; 4], 0usize, 0.0f64, 0usize, None);
    for k in 0..n {
        let t = k as f64 * h;
        let r = tr.at(t);
        let truth = *plant.state();
        let pi = std::f64::consts::PI;
        let e_psi = (truth.euler()[2] - r.psi.p + pi).rem_euclid(2.0 * pi) - pi;
        let e = [0, 1, 2].map(|a| truth.p[a] - r.p[a].p);
        if e.iter().any(|x| x.abs() > DIVERGED_M || x.is_nan()) {
            diverged_at = Some(t);
            break;
        }
        for a in 0..3 {
            sq[a] += e[a] * e[a];
        }
        sq[3] += e_psi * e_psi;
        tilt = tilt.max((1.0 - 2.0 * (truth.q[1].powi(2) + truth.q[2].powi(2))).clamp(-1.0, 1.0).acos());
        let y = plant.sample();
        let out = law.update(&y, &r);
        let applied = plant.step_rotors(t, h, out.omega);
        if let Some(rows) = trace.as_deref_mut() {
            rows.push(runtime::record::QuadTraceRow {
                t,
                p: truth.p,
                euler: truth.euler(),
                reference: [r.p[0].p, r.p[1].p, r.p[2].p, r.psi.p],
                wrench: applied.wrench,
                omega: applied.omega,
            });
        }
        sat += usize::from(applied.saturated || out.saturated);
        flown += 1;
    }
    let n = flown.max(1) as f64;
    QuadFlight { rmse: sq.map(|s| (s / n).sqrt()), saturated: sat as f64 / n, max_tilt: tilt, diverged_at }
}

pub use ctrl_proc::quad::law;

/// One row of the table: a law on a trajectory over the seeds.
#[derive(Debug, Clone, Serialize)]
pub struct QuadRow {
    /// `aibc` or `cpid`.
    pub controller: &'static str,
    /// `helix` or `figure-8`.
    pub trajectory: &'static str,
    /// Mean RMSE of x, y, z (m) and ψ (rad) over the seeds; a diverged flight's RMSE is over
    /// its ticks up to the divergence (as the planar table's).
    pub rmse_mean: [f64; 4],
    /// Their standard deviation.
    pub rmse_std: [f64; 4],
    /// Mean share of ticks with a rotor at its limit.
    pub saturated: f64,
    /// The largest tilt over the seeds (°).
    pub max_tilt_deg: f64,
    /// How many seeds diverged, of how many.
    pub diverged: (usize, usize),
    /// The earliest divergence (s), if any.
    pub first_diverged_at: Option<f64>,
    /// Every flight.
    pub flights: Vec<QuadFlight>,
}

/// The trajectories `cfg` tables: the helix and the figure-8 of [`TRAJECTORIES`], then
/// `[quad_trajectory]` when the config sets one of its own (row `config: <kind>`).
pub fn trajectories(cfg: &Config) -> Vec<(&'static str, QuadTrajectory)> {
    let mut v = TRAJECTORIES.to_vec();
    if cfg.quad_trajectory != common::quad::QuadTrajectoryConfig::default() {
        let name = match cfg.quad_trajectory.kind {
            common::quad::QuadShape::Hover => "config: hover",
            common::quad::QuadShape::Helix => "config: helix",
            common::quad::QuadShape::Figure8 => "config: figure8",
            common::quad::QuadShape::Step => "config: step",
            common::quad::QuadShape::Mission => "config: mission",
        };
        v.push((name, cfg.quad_trajectory.trajectory()));
    }
    v
}

/// The laws of the table, in its order: CPID-6 (`cpid`), then AIBC-6 (`aibc`).
pub const LAWS: [&str; 2] = ["cpid", "aibc"];

/// Flies `laws` ([`law`], of [`LAWS`]) of `cfg` on its [`trajectories`] for seeds `sim.seed` …
/// `sim.seed` + `seeds` − 1, `sim.duration` each at `sim.h`, under `on`, `jobs` flights at once
/// (one thread each; every flight is its own seed's, so the rows do not depend on `jobs`).
pub fn table(
    cfg: &Config,
    seeds: u32,
    on: &Conditions,
    laws: &[&'static str],
    jobs: usize,
) -> Result<Vec<QuadRow>, common::ConfigError> {
    let (quad, seconds, h) = (cfg.quad, cfg.sim.duration, cfg.sim.h);
    let trajectories = trajectories(cfg);
    let mut plan = Vec::new();
    for &controller in laws {
        law(controller, cfg)?;
        for &(trajectory, tr) in &trajectories {
            for s in 0..u64::from(seeds) {
                plan.push((controller, trajectory, tr, cfg.sim.seed.wrapping_add(s)));
            }
        }
    }
    let jobs = jobs.clamp(1, plan.len().max(1));
    let (plan, n_flights) = (&plan, plan.len());
    let fly_one = |i: usize| -> Result<QuadFlight, common::ConfigError> {
        let (controller, _, tr, seed) = plan[i];
        Ok(fly(law(controller, cfg)?.as_mut(), quad, tr, on, seed, seconds, h))
    };
    let mut flown: Vec<Option<QuadFlight>> = vec![None; n_flights];
    if jobs == 1 {
        for (i, f) in flown.iter_mut().enumerate() {
            *f = Some(fly_one(i)?);
        }
    } else {
        let parts = std::thread::scope(|sc| {
            let handles: Vec<_> = (0..jobs)
                .map(|j| {
                    let fly_one = &fly_one;
                    sc.spawn(move || {
                        (j..n_flights).step_by(jobs).map(|i| fly_one(i).map(|f| (i, f))).collect::<Result<Vec<_>, _>>()
                    })
                })
                .collect();
            // A flight's panic (a bug) goes on as the caller's own.
            handles.into_iter().map(|h| h.join().unwrap_or_else(|e| std::panic::resume_unwind(e))).collect::<Vec<_>>()
        });
        for part in parts {
            for (i, f) in part? {
                flown[i] = Some(f);
            }
        }
    }
    let mut rows = Vec::new();
    let mut flown = flown.into_iter().flatten();
    for &controller in laws {
        for &(trajectory, _) in &trajectories {
            let flights: Vec<QuadFlight> = flown.by_ref().take(seeds as usize).collect();
            let n = flights.len().max(1) as f64;
            let mean = [0, 1, 2, 3].map(|a| flights.iter().map(|f| f.rmse[a]).sum::<f64>() / n);
            let std =
                [0, 1, 2, 3].map(|a| (flights.iter().map(|f| (f.rmse[a] - mean[a]).powi(2)).sum::<f64>() / n).sqrt());
            let diverged: Vec<f64> = flights.iter().filter_map(|f| f.diverged_at).collect();
            rows.push(QuadRow {
                controller,
                trajectory,
                rmse_mean: mean,
                rmse_std: std,
                saturated: flights.iter().map(|f| f.saturated).sum::<f64>() / n,
                max_tilt_deg: flights.iter().map(|f| f.max_tilt).fold(0.0, f64::max).to_degrees(),
                diverged: (diverged.len(), flights.len()),
                first_diverged_at: diverged.iter().copied().reduce(f64::min),
                flights,
            });
        }
    }
    Ok(rows)
}

/// The table as Markdown.
pub fn table_text(rows: &[QuadRow]) -> String {
    let mut s = String::from(
        "| controller | trajectory | x-RMSE [m] | y-RMSE [m] | z-RMSE [m] | ψ-RMSE [rad] | rotor saturation share | max tilt [°] | diverged |\n\
         |---|---|---|---|---|---|---|---|---|\n",
    );
    for r in rows {
        let name = if r.controller == "aibc" { "AIBC-6" } else { "CPID-6" };
        let cell = |a: usize| format!("{:.4} ± {:.4}", r.rmse_mean[a], r.rmse_std[a]);
        let diverged = match r.first_diverged_at {
            None => "no".to_string(),
            Some(t) => format!("{}/{} (first at t = {t:.1} s)", r.diverged.0, r.diverged.1),
        };
        s.push_str(&format!(
            "| {name} | {} | {} | {} | {} | {} | {:.2} | {:.1} | {diverged} |\n",
            r.trajectory,
            cell(0),
            cell(1),
            cell(2),
            cell(3),
            r.saturated,
            r.max_tilt_deg,
        ));
    }
    s
}
