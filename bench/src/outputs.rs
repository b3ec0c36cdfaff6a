//! What a run leaves behind besides its report: `trace.mcap` for Foxglove,
//! the paper's figures as PNG and SVG, and a latency percentile plot per
//! histogram. All of it is made after the run from the processes' records,
//! never on the tick path.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use common::record::{CtrlRecord, PlantRecord};
use plotters::prelude::*;
use serde_json::json;

/// MCAP topics written for a run, with the JSON schema of each.
pub const MCAP_TOPICS: [&str; 4] = ["/sample", "/command", "/truth", "/latency"];

fn schema(props: &[(&str, &str)]) -> Vec<u8> {
    let p: serde_json::Map<String, serde_json::Value> =
        props.iter().map(|(k, t)| (k.to_string(), json!({ "type": t }))).collect();
    serde_json::to_vec(&json!({ "type": "object", "properties": p })).unwrap_or_default()
}

/// Writes `trace.mcap` (JSON messages with jsonschema schemas, log time = simulated time) from the plant's records.
pub fn write_mcap(path: &Path, records: &[PlantRecord], h: f64) -> Result<()> {
    let file = std::io::BufWriter::new(std::fs::File::create(path).with_context(|| path.display().to_string())?);
    let mut w = mcap::Writer::new(file)?;
    let n = "number";
    let i = "integer";
    let state = [
        ("tick", i),
        ("t", n),
        ("flags", i),
        ("x", n),
        ("z", n),
        ("theta", n),
        ("xdot", n),
        ("zdot", n),
        ("thetadot", n),
    ];
    let s_sample = w.add_schema("quadstep.Sample", "jsonschema", &schema(&state))?;
    let s_cmd = w.add_schema(
        "quadstep.Command",
        "jsonschema",
        &schema(&[
            ("tick", i),
            ("t", n),
            ("omega1", n),
            ("omega2", n),
            ("f", n),
            ("m", n),
            ("phi1", n),
            ("phi2", n),
            ("z1", n),
            ("z2", n),
            ("x_d", n),
            ("z_d", n),
            ("compute_ns", i),
        ]),
    )?;
    let mut truth_props = state.to_vec();
    truth_props.extend([("f", n), ("m", n), ("omega1", n), ("omega2", n)]);
    let s_truth = w.add_schema("quadstep.Truth", "jsonschema", &schema(&truth_props))?;
    let s_lat = w.add_schema(
        "quadstep.Latency",
        "jsonschema",
        &schema(&[("tick", i), ("t", n), ("round_trip_ns", i), ("wake_lateness_ns", i)]),
    )?;
    let meta = BTreeMap::new();
    let ids = [
        w.add_channel(s_sample, MCAP_TOPICS[0], "json", &meta)?,
        w.add_channel(s_cmd, MCAP_TOPICS[1], "json", &meta)?,
        w.add_channel(s_truth, MCAP_TOPICS[2], "json", &meta)?,
        w.add_channel(s_lat, MCAP_TOPICS[3], "json", &meta)?,
    ];
    for (seq, r) in records.iter().enumerate() {
        let k = r.sample.header.tick;
        let t = k as f64 * h;
        let log_time = (t * 1e9).round() as u64;
        let s = &r.sample;
        let c = &r.command;
        let tr = &r.truth;
        let msgs = [
            json!({"tick": k, "t": t, "flags": s.header.flags, "x": s.x, "z": s.z, "theta": s.theta,
                   "xdot": s.xdot, "zdot": s.zdot, "thetadot": s.thetadot}),
            json!({"tick": c.header.tick, "t": t, "omega1": c.omega1, "omega2": c.omega2, "f": c.f, "m": c.m,
                   "phi1": c.phi1, "phi2": c.phi2, "z1": c.z1, "z2": c.z2, "x_d": c.x_d, "z_d": c.z_d,
                   "compute_ns": c.compute_ns}),
            json!({"tick": k, "t": t, "flags": tr.header.flags, "x": tr.x, "z": tr.z, "theta": tr.theta,
                   "xdot": tr.xdot, "zdot": tr.zdot, "thetadot": tr.thetadot, "f": tr.f, "m": tr.m,
                   "omega1": tr.omega1, "omega2": tr.omega2}),
            json!({"tick": k, "t": t, "round_trip_ns": r.round_trip_ns, "wake_lateness_ns": r.wake_lateness_ns}),
        ];
        let stamps = [s.header.stamp_ns, c.header.stamp_ns, tr.header.stamp_ns, s.header.stamp_ns];
        for (j, m) in msgs.iter().enumerate() {
            // A missed tick has no command: skip the empty record rather than log zeros.
            if j == 1 && c.header.version == 0 {
                continue;
            }
            let header = mcap::records::MessageHeader {
                channel_id: ids[j],
                sequence: seq as u32,
                log_time,
                publish_time: stamps[j],
            };
            w.write_to_known_channel(&header, &serde_json::to_vec(m)?)?;
        }
    }
    w.finish()?;
    Ok(())
}

/// Registers the bundled DejaVu Sans as the plots' font, so they render on a machine with no fonts.
fn register_font() {
    static ONCE: std::sync::Once = std::sync::Once::new();
    ONCE.call_once(|| {
        // The bundled font is a valid TTF; a failure would only leave text unrendered.
        let _ = plotters::style::register_font("sans-serif", FontStyle::Normal, dejavu::sans::regular());
    });
}

/// One series of a line plot.
pub struct Series<'a> {
    /// Legend label.
    pub label: &'a str,
    /// Points (x, y).
    pub points: Vec<(f64, f64)>,
    /// Colour.
    pub color: RGBColor,
}

/// A line plot: title, axis labels, series, horizontal limit lines; `log_x` for percentile plots.
pub struct LinePlot<'a> {
    /// Title.
    pub title: &'a str,
    /// x-axis label.
    pub x_label: &'a str,
    /// y-axis label.
    pub y_label: &'a str,
    /// The series.
    pub series: Vec<Series<'a>>,
    /// Horizontal lines (label, y).
    pub limits: Vec<(&'a str, f64)>,
    /// Logarithmic x axis.
    pub log_x: bool,
}

fn bounds(p: &LinePlot) -> (f64, f64, f64, f64) {
    let pts = p.series.iter().flat_map(|s| s.points.iter());
    let (mut x0, mut x1, mut y0, mut y1) = (f64::INFINITY, f64::NEG_INFINITY, f64::INFINITY, f64::NEG_INFINITY);
    for &(x, y) in pts.filter(|(x, y)| x.is_finite() && y.is_finite()) {
        x0 = x0.min(x);
        x1 = x1.max(x);
        y0 = y0.min(y);
        y1 = y1.max(y);
    }
    for &(_, y) in &p.limits {
        y0 = y0.min(y);
        y1 = y1.max(y);
    }
    if !x0.is_finite() {
        return (0.0, 1.0, 0.0, 1.0);
    }
    let pad = ((y1 - y0) * 0.05).max(1e-9);
    (x0, if x1 > x0 { x1 } else { x0 + 1.0 }, y0 - pad, y1 + pad)
}

fn draw<DB: DrawingBackend>(root: DrawingArea<DB, plotters::coord::Shift>, p: &LinePlot) -> Result<()>
where
    DB::ErrorType: 'static,
{
    root.fill(&WHITE).map_err(|e| anyhow::anyhow!("{e:?}"))?;
    let (x0, x1, y0, y1) = bounds(p);
    let mut b = ChartBuilder::on(&root);
    b.caption(p.title, ("sans-serif", 22)).margin(12).x_label_area_size(40).y_label_area_size(70);
    macro_rules! body {
        ($chart:expr) => {{
            let mut chart = $chart;
            chart
                .configure_mesh()
                .x_desc(p.x_label)
                .y_desc(p.y_label)
                .label_style(("sans-serif", 14))
                .draw()
                .map_err(|e| anyhow::anyhow!("{e:?}"))?;
            for s in &p.series {
                let c = s.color;
                chart
                    .draw_series(LineSeries::new(s.points.iter().copied(), c.stroke_width(2)))
                    .map_err(|e| anyhow::anyhow!("{e:?}"))?
                    .label(s.label)
                    .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 18, y)], c.stroke_width(2)));
            }
            for &(label, y) in &p.limits {
                chart
                    .draw_series(LineSeries::new(vec![(x0, y), (x1, y)], BLACK.mix(0.6).stroke_width(1)))
                    .map_err(|e| anyhow::anyhow!("{e:?}"))?
                    .label(label)
                    .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 18, y)], BLACK.mix(0.6)));
            }
            chart
                .configure_series_labels()
                .background_style(WHITE.mix(0.8))
                .border_style(BLACK)
                .label_font(("sans-serif", 14))
                .draw()
                .map_err(|e| anyhow::anyhow!("{e:?}"))?;
        }};
    }
    if p.log_x {
        body!(b
            .build_cartesian_2d((x0.max(1.0)..x1.max(10.0)).log_scale(), y0.max(0.0)..y1)
            .map_err(|e| anyhow::anyhow!("{e:?}"))?);
    } else {
        body!(b.build_cartesian_2d(x0..x1, y0..y1).map_err(|e| anyhow::anyhow!("{e:?}"))?);
    }
    root.present().map_err(|e| anyhow::anyhow!("{e:?}"))?;
    Ok(())
}

/// Renders a plot to `stem.png` (1000×600) and `stem.svg`; returns both paths.
pub fn render(stem: &Path, p: &LinePlot) -> Result<[PathBuf; 2]> {
    register_font();
    let png = stem.with_extension("png");
    let svg = stem.with_extension("svg");
    draw(BitMapBackend::new(&png, (1000, 600)).into_drawing_area(), p)?;
    draw(SVGBackend::new(&svg, (1000, 600)).into_drawing_area(), p)?;
    Ok([png, svg])
}

/// Parses an `.hgrm` file into (1/(1−p), value µs) points for a percentile plot.
pub fn hgrm_points(text: &str) -> Vec<(f64, f64)> {
    text.lines()
        .filter(|l| !l.trim_start().starts_with('#'))
        .filter_map(|l| {
            let v: Vec<f64> = l.split_whitespace().filter_map(|x| x.parse().ok()).collect();
            (v.len() == 4).then(|| (v[3], v[0]))
        })
        .collect()
}

/// Writes every plot of one run into `dir` from its records; returns the files written.
pub fn write_plots(
    dir: &Path,
    plant: &[PlantRecord],
    ctrl: &[CtrlRecord],
    cfg: &common::Config,
) -> Result<Vec<PathBuf>> {
    let h = cfg.sim.h;
    let act = common::Actuator::new(&cfg.plant);
    let t = |r: &PlantRecord| r.sample.header.tick as f64 * h;
    let got = |r: &&PlantRecord| r.command.header.version != 0;
    let blue = RGBColor(31, 119, 180);
    let orange = RGBColor(255, 127, 14);
    let green = RGBColor(44, 160, 44);
    let red = RGBColor(214, 39, 40);
    let mut files = Vec::new();
    let traj = common::Trajectory::from_config(&cfg.trajectory);
    for (name, title, axis) in [("fig5_x", "Figure 5: x-direction", 0), ("fig6_z", "Figure 6: z-direction", 1)] {
        let pick = |r: &PlantRecord| if axis == 0 { r.truth.x } else { r.truth.z };
        let want = |tt: f64| if axis == 0 { traj.at(tt).x.p } else { traj.at(tt).z.p };
        let p = LinePlot {
            title,
            x_label: "t [s]",
            y_label: "[m]",
            series: vec![
                Series { label: "desired", points: plant.iter().map(|r| (t(r), want(t(r)))).collect(), color: blue },
                Series { label: "actual", points: plant.iter().map(|r| (t(r), pick(r))).collect(), color: orange },
                Series {
                    label: "error",
                    points: plant.iter().map(|r| (t(r), pick(r) - want(t(r)))).collect(),
                    color: red,
                },
            ],
            limits: vec![],
            log_x: false,
        };
        files.extend(render(&dir.join(name), &p)?);
    }
    let p = LinePlot {
        title: "Figures 7–9 (a): computed vs truly allowed F",
        x_label: "t [s]",
        y_label: "F [N]",
        series: vec![
            Series {
                label: "computed F",
                points: plant.iter().filter(got).map(|r| (t(r), r.command.f)).collect(),
                color: green,
            },
            Series { label: "allowed F", points: plant.iter().map(|r| (t(r), r.truth.f)).collect(), color: blue },
        ],
        limits: vec![("F_min", act.f_min), ("F_max", act.f_max)],
        log_x: false,
    };
    files.extend(render(&dir.join("fig7_9_force"), &p)?);
    let p = LinePlot {
        title: "Figures 7–9 (a): computed vs truly allowed M",
        x_label: "t [s]",
        y_label: "M [N·m]",
        series: vec![
            Series {
                label: "computed M",
                points: plant.iter().filter(got).map(|r| (t(r), r.command.m)).collect(),
                color: green,
            },
            Series { label: "allowed M", points: plant.iter().map(|r| (t(r), r.truth.m)).collect(), color: blue },
        ],
        limits: vec![],
        log_x: false,
    };
    files.extend(render(&dir.join("fig7_9_torque"), &p)?);
    let p = LinePlot {
        title: "Figures 7–9 (c): rotor speeds",
        x_label: "t [s]",
        y_label: "Ω [rad/s]",
        series: vec![
            Series { label: "Ω1", points: plant.iter().map(|r| (t(r), r.truth.omega1)).collect(), color: blue },
            Series { label: "Ω2", points: plant.iter().map(|r| (t(r), r.truth.omega2)).collect(), color: orange },
        ],
        limits: vec![("Ω_idle", act.omega_min), ("Ω_max", act.omega_max)],
        log_x: false,
    };
    files.extend(render(&dir.join("fig7_9_rotors"), &p)?);
    if !ctrl.is_empty() {
        let tc = |r: &CtrlRecord| r.sample.header.tick as f64 * h;
        let p = LinePlot {
            title: "Figure 11: virtual controls",
            x_label: "t [s]",
            y_label: "φ1 [-], φ2 [rad/s]",
            series: vec![
                Series { label: "φ1", points: ctrl.iter().map(|r| (tc(r), r.command.phi1)).collect(), color: blue },
                Series { label: "φ2", points: ctrl.iter().map(|r| (tc(r), r.command.phi2)).collect(), color: orange },
            ],
            limits: vec![],
            log_x: false,
        };
        files.extend(render(&dir.join("fig11_virtual"), &p)?);
    }
    for name in ["compute", "round_trip", "one_way", "wake_lateness", "slack"] {
        let Ok(text) = std::fs::read_to_string(dir.join(format!("{name}.hgrm"))) else { continue };
        let pts = hgrm_points(&text);
        if pts.len() < 2 {
            continue;
        }
        let title = format!("{name} latency by percentile");
        let p = LinePlot {
            title: &title,
            x_label: "1/(1−p)  (10 = p90, 100 = p99, 1000 = p99.9)",
            y_label: "latency [µs]",
            series: vec![Series { label: name, points: pts, color: blue }],
            limits: vec![],
            log_x: true,
        };
        files.extend(render(&dir.join(format!("latency_{name}")), &p)?);
    }
    Ok(files)
}

/// Makes `trace.mcap` and the plots of a finished run folder.
pub fn write_run_outputs(dir: &Path, cfg: &common::Config) -> Result<Vec<PathBuf>> {
    let plant: Vec<PlantRecord> = common::record::read(&dir.join("plant_record.bin"))
        .with_context(|| format!("reading {}", dir.join("plant_record.bin").display()))?;
    let ctrl: Vec<CtrlRecord> = common::record::read(&dir.join("ctrl_record.bin")).unwrap_or_default();
    let mcap = dir.join("trace.mcap");
    write_mcap(&mcap, &plant, cfg.sim.h)?;
    let mut files = vec![mcap];
    files.extend(write_plots(dir, &plant, &ctrl, cfg)?);
    Ok(files)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The title is drawn with the bundled font: pixels in the title band turn dark.
    /// (plotters is built without its `ttf` feature, so no system font is ever looked up.)
    #[test]
    fn text_renders_with_the_bundled_font() {
        register_font();
        let (w, h) = (400u32, 200u32);
        let mut buf = vec![255u8; (w * h * 3) as usize];
        {
            let root = BitMapBackend::with_buffer(&mut buf, (w, h)).into_drawing_area();
            let p = LinePlot {
                title: "Figure 5",
                x_label: "t",
                y_label: "x",
                series: vec![Series { label: "a", points: vec![(0.0, 0.0), (1.0, 1.0)], color: BLUE }],
                limits: vec![],
                log_x: false,
            };
            draw(root, &p).unwrap();
        }
        let title_band = &buf[..(w * 30 * 3) as usize];
        let dark = title_band.chunks(3).filter(|px| px.iter().all(|&c| c < 128)).count();
        assert!(dark > 30, "no text pixels in the title band ({dark})");
    }

    #[test]
    fn hgrm_points_parse_the_four_column_rows() {
        let mut hist = common::rt::LatencyHistogram::new();
        for v in 1..=100u64 {
            hist.record(v * 1000);
        }
        let pts = hgrm_points(&hist.hgrm_text());
        assert!(pts.len() > 5);
        assert!(pts.windows(2).all(|w| w[1].0 >= w[0].0 && w[1].1 >= w[0].1), "monotonic");
    }
}
