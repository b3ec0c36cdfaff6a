//! `quadstep compare`: all three controllers as two processes each, over
//! seeds; the Table 3 analogue beside the paper's values, the latency summary
//! per controller, the combined Figure 10 and a markdown table. With the quad
//! (`--vehicle quad`): AIBC-6 and CPID-6 on `[quad_trajectory]`, RMSE per axis,
//! the path flown and the thrust.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use common::config::{ControllerKind, Pace};
use plotters::style::RGBColor;
use runtime::record::PlantRecord;

use crate::launcher::{fly_config, launch_config, ExitError, FlyOptions, RunOptions};
use crate::outputs::{render, LinePlot, Series};
use crate::report::{table3_text, SeedSummary};

/// What `compare` was asked.
#[derive(Debug, Clone)]
pub struct CompareOptions {
    /// Config file.
    pub config: Option<PathBuf>,
    /// Overrides.
    pub sets: Vec<String>,
    /// Pace of every flight (`None`: the config's `lockstep.pace`).
    pub pace: Option<Pace>,
    /// Seeds per controller.
    pub seeds: u32,
    /// Output folder.
    pub out: PathBuf,
    /// Watchdog per flight (s).
    pub timeout_s: Option<f64>,
    /// Your controller (`--controller-cmd`), flown after quadstep's three as the row `yours`.
    pub controller_cmd: Option<String>,
}

/// The first seed's flight of one controller: what the latency table and Figure 10 show.
pub struct FirstFlight {
    /// The row's name: a controller's, or `yours`.
    pub controller: &'static str,
    /// Its run folder.
    pub out: PathBuf,
    /// Controller compute time; none for your controller (it writes no telemetry we trust).
    pub compute: Option<runtime::histogram::Percentiles>,
    /// Round trip as the plant measured it.
    pub round_trip: runtime::histogram::Percentiles,
    /// Deadline misses as the plant counted them.
    pub deadline_misses: u64,
}

/// The result of a comparison.
pub struct Comparison {
    /// One summary per controller.
    pub rows: Vec<SeedSummary>,
    /// First-seed flight per controller (latencies).
    pub first: Vec<FirstFlight>,
    /// The text printed.
    pub text: String,
    /// Whether the quad flew (its table and figures).
    pub quad: bool,
}

/// The plant's records of a run folder, the file named in an error.
fn plant_records(dir: &std::path::Path) -> Result<Vec<PlantRecord>> {
    let file = dir.join("plant_record.bin");
    runtime::record::read(&file).with_context(|| format!("reading {}", file.display()))
}

/// Runs the comparison: the planar vehicle's three laws (Table 3), or with `sim.vehicle =
/// "quad"` the quad's AIBC-6 and CPID-6 on `[quad_trajectory]`; yours after them.
pub fn compare(o: &CompareOptions, progress: &mut dyn FnMut(&str)) -> Result<Comparison> {
    let mut rows = Vec::new();
    let mut first = Vec::new();
    // The config is resolved once; each flight is that config with its controller, pace and seed.
    let base = crate::launcher::resolve_config(&FlyOptions {
        config: o.config.clone(),
        sets: o.sets.clone(),
        ..Default::default()
    })?;
    common::config::check_seeds(base.sim.seed, o.seeds.into())?;
    // Refusals first: the folder is made only for a comparison that will fly.
    std::fs::create_dir_all(&o.out).with_context(|| format!("creating {}", o.out.display()))?;
    let quad = base.sim.vehicle == common::vehicle::Kind::Quad;
    let h = base.sim.h;
    // quadstep's laws in Table 3 order (the quad's: AIBC-6, CPID-6), then yours.
    let laws: &[ControllerKind] =
        if quad { &[ControllerKind::Aibc, ControllerKind::Cpid] } else { &ControllerKind::ALL };
    let mut entries: Vec<Option<ControllerKind>> = laws.iter().copied().map(Some).collect();
    if o.controller_cmd.is_some() {
        entries.push(None);
    }
    for kind in entries {
        let name = match kind {
            Some(k) if quad => quad_label(k),
            Some(k) => k.name(),
            None => "yours",
        };
        let mut metrics = Vec::new();
        for s in 0..o.seeds {
            progress(&format!("{name} seed {}/{}", s + 1, o.seeds));
            let mut cfg = base.clone();
            if let Some(k) = kind {
                cfg.controller.kind = k;
            }
            cfg.lockstep.pace = o.pace.unwrap_or(base.lockstep.pace);
            cfg.sim.seed = base.sim.seed + s as u64;
            let (m, f) = fly_one(o, &cfg, kind, name)?;
            metrics.push(m);
            if s == 0 {
                first.push(f);
            }
        }
        rows.push(match kind {
            Some(_) if quad => SeedSummary::quad(name, &metrics),
            Some(k) => SeedSummary::new(k, &metrics),
            None => SeedSummary::yours(&metrics),
        });
    }
    let mut text = if quad { quad_text(&rows, &base) } else { table3_text(&rows, h) };
    text.push_str("\nlatency per controller (first seed) [µs]   compute p50/p99    round trip p50/p99   misses\n");
    for r in &first {
        let compute = match &r.compute {
            Some(c) => format!("{:>34.2}/{:<8.2}", c.p50 as f64 / 1e3, c.p99 as f64 / 1e3),
            None => format!("{:>34}/{:<8}", "-", "-"),
        };
        text.push_str(&format!(
            "  {:<6} {compute} {:>10.2}/{:<8.2} {:>8}\n",
            r.controller,
            r.round_trip.p50 as f64 / 1e3,
            r.round_trip.p99 as f64 / 1e3,
            r.deadline_misses
        ));
    }
    if quad {
        let md = o.out.join("compare.md");
        std::fs::write(&md, quad_markdown(&rows, &first)).with_context(|| format!("writing {}", md.display()))?;
        quad_figures(&o.out, &first, h)?;
    } else {
        let md = o.out.join("compare.md");
        std::fs::write(&md, markdown(&rows, &first)).with_context(|| format!("writing {}", md.display()))?;
        figure10(&o.out, &first, h)?;
    }
    Ok(Comparison { rows, first, text, quad })
}

/// The figures `compare` draws for the quad (first seed of each controller).
pub const QUAD_FIGURES: [&str; 2] = ["quad_path", "quad_force"];

/// The quad's row label of a law: AIBC-6, CPID-6.
fn quad_label(k: ControllerKind) -> &'static str {
    match k {
        ControllerKind::Cpid => "CPID-6",
        _ => "AIBC-6",
    }
}

/// One flight of `compare`: quadstep's law `kind`, or your command (`None`), with `cfg`.
fn fly_one(
    o: &CompareOptions,
    cfg: &common::Config,
    kind: Option<ControllerKind>,
    name: &'static str,
) -> Result<(common::metrics::FlightMetrics, FirstFlight)> {
    let run = RunOptions {
        // Named after the seed it flies (as `sim.seed` inside its config.toml says).
        out: Some(o.out.join(format!("{}-seed{}", kind.map_or(name, |k| k.name()), cfg.sim.seed))),
        timeout_s: o.timeout_s,
        controller_cmd: if kind.is_none() { o.controller_cmd.clone() } else { None },
        ..Default::default()
    };
    if kind.is_some() {
        let r = fly_config(cfg, &run)?;
        let f = FirstFlight {
            controller: name,
            out: r.out.clone(),
            compute: Some(r.latency_ns.compute),
            round_trip: r.latency_ns.round_trip,
            deadline_misses: r.deadline_misses,
        };
        return Ok((r.plant.metrics, f));
    }
    // Your controller writes no ctrl.json: the plant's result is the whole record.
    let r = launch_config(cfg, &run)?;
    let code = r.exit_code();
    let Some(p) = r.plant else {
        return Err(ExitError {
            code: code.max(runtime::outcome::EXIT_OTHER),
            message: format!(
                "your controller's flight in {}: the plant left no results ({})",
                r.out.display(),
                r.processes.plant.state()
            ),
        }
        .into());
    };
    if code != 0 {
        return Err(ExitError {
            code,
            message: format!(
                "your controller's flight in {} ended with exit {code}: plant {}, your command {}",
                r.out.display(),
                r.processes.plant.state(),
                r.processes.ctrl.state()
            ),
        }
        .into());
    }
    let f = FirstFlight {
        controller: name,
        out: r.out.clone(),
        compute: None,
        round_trip: p.round_trip,
        deadline_misses: p.deadline_misses,
    };
    Ok((p.metrics, f))
}

/// The mean ± std of the y-RMSE over a row's seeds (every quad flight has one).
fn rmse_y(r: &SeedSummary) -> common::metrics::Stats {
    common::metrics::Stats::of(&r.per_seed.iter().map(|m| m.rmse_y.unwrap_or(f64::NAN)).collect::<Vec<_>>())
}

/// The quad's table as printed: RMSE per axis, saturation, tilt and divergence, per law.
fn quad_text(rows: &[SeedSummary], cfg: &common::Config) -> String {
    let n = rows.first().map_or(0, |r| r.seeds);
    let mut out = format!(
        "quad ({} trajectory, {} s, {n} seed{} per controller, two processes each)\n",
        cfg.quad_trajectory.kind.name(),
        cfg.sim.duration,
        if n == 1 { "" } else { "s" }
    );
    out.push_str(&format!(
        "{:<7} {:<24} {:<24} {:<24} {:<23} {:<15} {}\n",
        "ctrl", "rmse_x [m]", "rmse_y [m]", "rmse_z [m]", "rotor saturation share", "max tilt [deg]", "diverged"
    ));
    for r in rows {
        let y = rmse_y(r);
        out.push_str(&format!(
            "{:<7} {:<24} {:<24} {:<24} {:<23.4} {:<15.2} {}\n",
            r.controller,
            format!("{:.5} ± {:.5}", r.stats.rmse_x.mean, r.stats.rmse_x.std),
            format!("{:.5} ± {:.5}", y.mean, y.std),
            format!("{:.5} ± {:.5}", r.stats.rmse_z.mean, r.stats.rmse_z.std),
            r.saturation_share,
            r.max_abs_theta_deg,
            if r.diverged_seeds == 0 { "no".to_string() } else { format!("{}/{} seeds", r.diverged_seeds, r.seeds) },
        ));
    }
    out
}

/// The quad's `compare.md`.
fn quad_markdown(rows: &[SeedSummary], first: &[FirstFlight]) -> String {
    let mut s = String::from(
        "| controller | x-RMSE [m] | y-RMSE [m] | z-RMSE [m] | rotor saturation share | max tilt [°] | diverged seeds | compute p50/p99 [µs] | round trip p50/p99 [µs] |\n|---|---|---|---|---|---|---|---|---|\n",
    );
    for (r, f) in rows.iter().zip(first) {
        let compute = f
            .compute
            .as_ref()
            .map_or("-".to_string(), |c| format!("{:.2}/{:.2}", c.p50 as f64 / 1e3, c.p99 as f64 / 1e3));
        let y = rmse_y(r);
        s.push_str(&format!(
            "| {} | {:.5} ± {:.5} | {:.5} ± {:.5} | {:.5} ± {:.5} | {:.4} | {:.2} | {}/{} | {compute} | {:.2}/{:.2} |\n",
            r.controller,
            r.stats.rmse_x.mean,
            r.stats.rmse_x.std,
            y.mean,
            y.std,
            r.stats.rmse_z.mean,
            r.stats.rmse_z.std,
            r.saturation_share,
            r.max_abs_theta_deg,
            r.diverged_seeds,
            r.seeds,
            f.round_trip.p50 as f64 / 1e3,
            f.round_trip.p99 as f64 / 1e3,
        ));
    }
    s
}

/// The quad's figures from the plant's records of each first flight: the path flown in the
/// x–y plane against the reference, and the thrust F the plant received.
fn quad_figures(dir: &Path, first: &[FirstFlight], h: f64) -> Result<()> {
    use common::wire::{row, slot};
    let colors = [RGBColor(214, 39, 40), RGBColor(44, 160, 44), RGBColor(31, 119, 180), RGBColor(148, 103, 189)];
    let mut path = Vec::new();
    let mut force = Vec::new();
    for (i, (r, c)) in first.iter().zip(colors).enumerate() {
        let recs = plant_records(&r.out)?;
        if i == 0 {
            let reference = recs.iter().map(|x| (x.sample.reference[row::X][0], x.sample.reference[row::Y][0]));
            path.push(Series { label: "reference", points: reference.collect(), color: RGBColor(0, 0, 0) });
        }
        let flown = recs.iter().map(|x| (x.truth.state[slot::POS], x.truth.state[slot::POS + 1]));
        path.push(Series { label: r.controller, points: flown.collect(), color: c });
        let f = recs.iter().filter(|x| x.fresh()).map(|x| (x.sample.header.tick as f64 * h, x.command.f));
        force.push(Series { label: r.controller, points: f.collect(), color: c });
    }
    let plot = |title, x_label, y_label, series| LinePlot {
        title,
        x_label,
        y_label,
        series,
        limits: vec![],
        log_x: false,
        markers: vec![],
    };
    render(&dir.join(QUAD_FIGURES[0]), &plot("The path flown (x–y, truth)", "x [m]", "y [m]", path))?;
    render(&dir.join(QUAD_FIGURES[1]), &plot("Thrust F the plant received", "t [s]", "F [N]", force))?;
    Ok(())
}

fn markdown(rows: &[SeedSummary], first: &[FirstFlight]) -> String {
    let mut s = String::from(
        "| controller | paper x | paper z | x-RMSE [m] | z-RMSE [m] | saturation share | torque roughness [N·m/s] | max \\|θ\\| [°] | diverged seeds | compute p50/p99 [µs] | round trip p50/p99 [µs] |\n|---|---|---|---|---|---|---|---|---|---|---|\n",
    );
    for (r, f) in rows.iter().zip(first) {
        let compute = f
            .compute
            .as_ref()
            .map_or("-".to_string(), |c| format!("{:.2}/{:.2}", c.p50 as f64 / 1e3, c.p99 as f64 / 1e3));
        s.push_str(&format!(
            "| {} | {} | {} | {:.5} ± {:.5} | {:.5} ± {:.5} | {:.4} | {:.1} | {:.2} | {}/{} | {compute} | {:.2}/{:.2} |\n",
            r.controller,
            r.paper_rmse_x.map_or("-".to_string(), |v| v.to_string()),
            r.paper_rmse_z.map_or("-".to_string(), |v| v.to_string()),
            r.stats.rmse_x.mean,
            r.stats.rmse_x.std,
            r.stats.rmse_z.mean,
            r.stats.rmse_z.std,
            r.saturation_share,
            r.torque_roughness,
            r.max_abs_theta_deg,
            r.diverged_seeds,
            r.seeds,
            f.round_trip.p50 as f64 / 1e3,
            f.round_trip.p99 as f64 / 1e3,
        ));
    }
    s
}

/// Figure 10: the F and M the plant received from each controller (yours too).
fn figure10(dir: &Path, first: &[FirstFlight], h: f64) -> Result<()> {
    let colors = [RGBColor(214, 39, 40), RGBColor(44, 160, 44), RGBColor(31, 119, 180), RGBColor(148, 103, 189)];
    let mut f_series = Vec::new();
    let mut m_series = Vec::new();
    for (r, c) in first.iter().zip(colors) {
        let recs = plant_records(&r.out)?;
        let pts = |f: fn(&PlantRecord) -> f64| -> Vec<(f64, f64)> {
            recs.iter()
                .filter(|x| x.command.header.version != 0)
                .map(|x| (x.sample.header.tick as f64 * h, f(x)))
                .collect()
        };
        f_series.push(Series { label: r.controller, points: pts(|x| x.command.f), color: c });
        m_series.push(Series { label: r.controller, points: pts(|x| x.command.torque[1]), color: c });
    }
    render(
        &dir.join("fig10_force"),
        &LinePlot {
            title: "Figure 10 (a): computed control force",
            x_label: "t [s]",
            y_label: "F [N]",
            series: f_series,
            limits: vec![],
            log_x: false,
            markers: vec![],
        },
    )?;
    render(
        &dir.join("fig10_torque"),
        &LinePlot {
            title: "Figure 10 (b): computed control torque",
            x_label: "t [s]",
            y_label: "M [N·m]",
            series: m_series,
            limits: vec![],
            log_x: false,
            markers: vec![],
        },
    )?;
    Ok(())
}

#[cfg(test)]
mod tests {
    /// The cells of a Markdown table row: split on `|` that is not escaped.
    fn cells(line: &str) -> usize {
        let unescaped = line.replace("\\|", "");
        unescaped.trim().trim_matches('|').split('|').count()
    }

    #[test]
    fn compare_md_is_a_table_with_as_many_header_cells_as_columns() {
        let md = super::markdown(&[], &[]);
        let lines: Vec<&str> = md.lines().collect();
        assert_eq!(lines.len(), 2, "{md}");
        assert_eq!(cells(lines[0]), cells(lines[1]), "header over separator:\n{md}");
        assert_eq!(cells(lines[1]), 11);
        assert!(lines[0].contains("max \\|θ\\| [°]"), "the bars of |θ| are escaped: {md}");
    }
}
