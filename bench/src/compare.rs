//! `quadstep compare`: all three controllers as two processes each, over
//! seeds; the Table 3 analogue beside the paper's values, the latency summary
//! per controller, the combined Figure 10 and a markdown table.

use std::path::{Path, PathBuf};

use anyhow::Result;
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
    if base.sim.vehicle != common::vehicle::Kind::Planar {
        return Err(crate::launcher::ExitError {
            code: runtime::outcome::EXIT_CONFIG,
            message: "compare flies the planar vehicle's three laws; for the quad, `quadstep sim --vehicle quad` \
                      tables AIBC-6 against CPID-6 and `quadstep fly --vehicle quad` flies one over two processes"
                .into(),
        }
        .into());
    }
    let h = base.sim.h;
    // quadstep's three in Table 3 order, then yours.
    let mut entries: Vec<Option<ControllerKind>> = ControllerKind::ALL.into_iter().map(Some).collect();
    if o.controller_cmd.is_some() {
        entries.push(None);
    }
    for kind in entries {
        let name = kind.map_or("yours", |k| k.name());
        let mut metrics = Vec::new();
        for s in 0..o.seeds {
            progress(&format!("{name} seed {}/{}", s + 1, o.seeds));
            let mut cfg = base.clone();
            if let Some(k) = kind {
                cfg.controller.kind = k;
            }
            cfg.lockstep.pace = o.pace.unwrap_or(base.lockstep.pace);
            cfg.sim.seed = base.sim.seed + s as u64;
            let run = RunOptions {
                // Named after the seed it flies (as `sim.seed` inside its config.toml says).
                out: Some(o.out.join(format!("{name}-seed{}", cfg.sim.seed))),
                timeout_s: o.timeout_s,
                controller_cmd: if kind.is_none() { o.controller_cmd.clone() } else { None },
                ..Default::default()
            };
            let f = match kind {
                Some(_) => {
                    let r = fly_config(&cfg, &run)?;
                    let f = FirstFlight {
                        controller: name,
                        out: r.out.clone(),
                        compute: Some(r.latency_ns.compute),
                        round_trip: r.latency_ns.round_trip,
                        deadline_misses: r.deadline_misses,
                    };
                    (r.plant.metrics, f)
                }
                None => {
                    // Your controller writes no ctrl.json: the plant's result is the whole record.
                    let r = launch_config(&cfg, &run)?;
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
                    (p.metrics, f)
                }
            };
            metrics.push(f.0);
            if s == 0 {
                first.push(f.1);
            }
        }
        rows.push(match kind {
            Some(k) => SeedSummary::new(k, &metrics),
            None => SeedSummary::yours(&metrics),
        });
    }
    let mut text = table3_text(&rows, h);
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
    std::fs::write(o.out.join("compare.md"), markdown(&rows, &first))?;
    figure10(&o.out, &first, h)?;
    Ok(Comparison { rows, first, text })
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
        let recs: Vec<PlantRecord> = runtime::record::read(&r.out.join("plant_record.bin"))?;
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
