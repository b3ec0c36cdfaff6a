//! `quadstep compare`: all three controllers as two processes each, over
//! seeds; the Table 3 analogue beside the paper's values, the latency summary
//! per controller, the combined Figure 10 and a markdown table.

use std::path::{Path, PathBuf};

use anyhow::Result;
use common::config::{ControllerKind, Pace};
use common::record::PlantRecord;
use plotters::style::RGBColor;

use crate::launcher::{fly_config, FlyOptions, FlyReport, RunOptions};
use crate::outputs::{render, LinePlot, Series};
use crate::report::{table3_text, SeedSummary};

/// What `compare` was asked.
#[derive(Debug, Clone)]
pub struct CompareOptions {
    /// Config file.
    pub config: Option<PathBuf>,
    /// Overrides.
    pub sets: Vec<String>,
    /// Pace of every flight.
    pub pace: Pace,
    /// Seeds per controller.
    pub seeds: u32,
    /// Output folder.
    pub out: PathBuf,
    /// Watchdog per flight (s).
    pub timeout_s: Option<f64>,
}

/// The result of a comparison.
pub struct Comparison {
    /// One summary per controller.
    pub rows: Vec<SeedSummary>,
    /// First-seed report per controller (latencies).
    pub first: Vec<FlyReport>,
    /// The text printed.
    pub text: String,
}

/// Runs the comparison.
pub fn compare(o: &CompareOptions, progress: &mut dyn FnMut(&str)) -> Result<Comparison> {
    std::fs::create_dir_all(&o.out)?;
    let mut rows = Vec::new();
    let mut first = Vec::new();
    // The config is resolved once; each flight is that config with its controller, pace and seed.
    let base = crate::launcher::resolve_config(&FlyOptions {
        config: o.config.clone(),
        sets: o.sets.clone(),
        ..Default::default()
    })?;
    let h = base.sim.h;
    for kind in ControllerKind::ALL {
        let mut metrics = Vec::new();
        for s in 0..o.seeds {
            progress(&format!("{} seed {}/{}", kind.name(), s + 1, o.seeds));
            let mut cfg = base.clone();
            cfg.controller.kind = kind;
            cfg.lockstep.pace = o.pace;
            cfg.sim.seed = base.sim.seed + s as u64;
            let run = RunOptions {
                // Named after the seed it flies (as `sim.seed` inside its config.toml says).
                out: Some(o.out.join(format!("{}-seed{}", kind.name(), cfg.sim.seed))),
                timeout_s: o.timeout_s,
                ..Default::default()
            };
            let r = fly_config(&cfg, &run)?;
            metrics.push(r.plant.metrics);
            if s == 0 {
                first.push(r);
            }
        }
        rows.push(SeedSummary::new(kind, &metrics));
    }
    let mut text = table3_text(&rows, h);
    text.push_str("\nlatency per controller (first seed) [µs]   compute p50/p99    round trip p50/p99   misses\n");
    for r in &first {
        let l = &r.latency_ns;
        text.push_str(&format!(
            "  {:<6} {:>34.2}/{:<8.2} {:>10.2}/{:<8.2} {:>8}\n",
            r.controller,
            l.compute.p50 as f64 / 1e3,
            l.compute.p99 as f64 / 1e3,
            l.round_trip.p50 as f64 / 1e3,
            l.round_trip.p99 as f64 / 1e3,
            r.deadline_misses
        ));
    }
    std::fs::write(o.out.join("compare.md"), markdown(&rows, &first))?;
    figure10(&o.out, &first, h)?;
    Ok(Comparison { rows, first, text })
}

fn markdown(rows: &[SeedSummary], first: &[FlyReport]) -> String {
    let mut s = String::from(
        "| controller | paper x | paper z | x-RMSE [m] | z-RMSE [m] | saturation share | torque roughness [N·m/s] | max \\|θ\\| [°] | diverged seeds | compute p50/p99 [µs] | round trip p50/p99 [µs] |\n|---|---|---|---|---|---|---|---|---|---|---|\n",
    );
    for (r, f) in rows.iter().zip(first) {
        let l = &f.latency_ns;
        s.push_str(&format!(
            "| {} | {} | {} | {:.5} ± {:.5} | {:.5} ± {:.5} | {:.4} | {:.1} | {:.2} | {}/{} | {:.2}/{:.2} | {:.2}/{:.2} |\n",
            r.controller,
            r.paper_rmse_x,
            r.paper_rmse_z,
            r.stats.rmse_x.mean,
            r.stats.rmse_x.std,
            r.stats.rmse_z.mean,
            r.stats.rmse_z.std,
            r.saturation_share,
            r.torque_roughness,
            r.max_abs_theta_deg,
            r.diverged_seeds,
            r.seeds,
            l.compute.p50 as f64 / 1e3,
            l.compute.p99 as f64 / 1e3,
            l.round_trip.p50 as f64 / 1e3,
            l.round_trip.p99 as f64 / 1e3,
        ));
    }
    s
}

/// Figure 10: computed F and M of the three controllers.
fn figure10(dir: &Path, first: &[FlyReport], h: f64) -> Result<()> {
    let colors = [RGBColor(214, 39, 40), RGBColor(44, 160, 44), RGBColor(31, 119, 180)];
    let mut f_series = Vec::new();
    let mut m_series = Vec::new();
    for (r, c) in first.iter().zip(colors) {
        let recs: Vec<PlantRecord> = common::record::read(&r.out.join("plant_record.bin"))?;
        let pts = |f: fn(&PlantRecord) -> f64| -> Vec<(f64, f64)> {
            recs.iter()
                .filter(|x| x.command.header.version != 0)
                .map(|x| (x.sample.header.tick as f64 * h, f(x)))
                .collect()
        };
        f_series.push(Series { label: r.controller, points: pts(|x| x.command.f), color: c });
        m_series.push(Series { label: r.controller, points: pts(|x| x.command.m), color: c });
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
