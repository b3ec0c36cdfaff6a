//! What a run leaves behind besides its report: `trace.mcap` for Foxglove,
//! the paper's figures as PNG and SVG, and a latency percentile plot per
//! histogram. All of it is made after the run from the processes' records,
//! never on the tick path. When a process died without its records, only what
//! the other side's records honestly show is drawn, and the rest is listed as
//! skipped.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use common::wire::{Command, Sample};
use plotters::prelude::*;
use runtime::record::{CtrlRecord, PlantRecord};
use serde::Serialize;
use serde_json::json;

/// The MCAP topics of the controller's side, JSON with a JSON schema each (the others are
/// [`live::topics::Topic::ALL`], the live view's).
pub const MCAP_TOPICS: [&str; 2] = ["/sample", "/command"];

/// The MCAP of a run whose plant died: the controller's view (`/sample` as received, `/command` as sent).
pub const CTRL_VIEW_MCAP: &str = "ctrl_view.mcap";

/// The histograms of a run, each written as `<name>.hgrm` (plant: round_trip, wake_lateness, slack;
/// controller: compute, one_way) and plotted as `latency_<name>`.
pub const HISTOGRAMS: [&str; 5] = ["compute", "round_trip", "one_way", "wake_lateness", "slack"];

/// The figures drawn from the plant's records (the true flight).
pub const TRUTH_FIGURES: [&str; 7] =
    ["fig5_x", "fig6_z", "fig7_9_force", "fig7_9_torque", "fig7_9_rotors", "timing_latency", "timing_accounting"];

/// The figure drawn from the controller's records (its own telemetry).
pub const CTRL_FIGURE: &str = "fig11_virtual";

/// Every file the processes and the launcher leave in a run folder (except `config.toml`), so a
/// launcher can clear them before a new run: a file of an earlier run must never pass for this one's.
pub fn run_files() -> Vec<String> {
    let mut v: Vec<String> = [
        "report.json",
        "plant.json",
        "ctrl.json",
        "trace.csv",
        "trace.mcap",
        CTRL_VIEW_MCAP,
        "plant_record.bin",
        "ctrl_record.bin",
        "vehicle.bin",
        // The Betaflight adapter's (`fly --controller betaflight`).
        "betaflight.json",
        "setpoints.csv",
    ]
    .iter()
    .map(|s| s.to_string())
    .collect();
    v.extend(HISTOGRAMS.iter().map(|h| format!("{h}.hgrm")));
    let stems = TRUTH_FIGURES
        .iter()
        .map(|s| s.to_string())
        .chain([CTRL_FIGURE.to_string(), "quad_position".to_string(), "quad_rotors".to_string()])
        .chain(HISTOGRAMS.iter().map(|h| format!("latency_{h}")));
    for stem in stems {
        v.push(format!("{stem}.png"));
        v.push(format!("{stem}.svg"));
    }
    v
}

/// An output that was not written, and why.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct Skipped {
    /// The file or plot stem (e.g. `trace.mcap`, `fig5_x`).
    pub what: String,
    /// Why.
    pub reason: String,
}

/// What [`write_run_outputs`] wrote and what it could not.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize)]
pub struct RunOutputs {
    /// File names written into the run folder.
    pub written: Vec<String>,
    /// Outputs not written because their input is missing (a process died without its records).
    pub skipped: Vec<Skipped>,
    /// Outputs whose writing failed.
    pub failed: Vec<Skipped>,
}

impl RunOutputs {
    fn wrote(&mut self, files: impl IntoIterator<Item = PathBuf>) {
        for f in files {
            self.written.push(f.file_name().map_or_else(|| f.display().to_string(), |n| n.to_string_lossy().into()));
        }
    }

    fn skip(&mut self, what: impl Into<String>, reason: impl Into<String>) {
        self.skipped.push(Skipped { what: what.into(), reason: reason.into() });
    }

    fn outcome(&mut self, what: &str, r: Result<Vec<PathBuf>>) {
        match r {
            Ok(files) => self.wrote(files),
            Err(e) => self.failed.push(Skipped { what: what.to_string(), reason: format!("{e:#}") }),
        }
    }
}

fn schema(props: &[(&str, &str)]) -> Vec<u8> {
    let p: serde_json::Map<String, serde_json::Value> =
        props.iter().map(|(k, t)| (k.to_string(), json!({ "type": t }))).collect();
    serde_json::to_vec(&json!({ "type": "object", "properties": p })).unwrap_or_default()
}

const STATE_PROPS: [(&str, &str); 9] = [
    ("tick", "integer"),
    ("t", "number"),
    ("flags", "integer"),
    ("x", "number"),
    ("z", "number"),
    ("theta", "number"),
    ("xdot", "number"),
    ("zdot", "number"),
    ("thetadot", "number"),
];

const COMMAND_PROPS: [(&str, &str); 13] = [
    ("tick", "integer"),
    ("t", "number"),
    ("omega1", "number"),
    ("omega2", "number"),
    ("f", "number"),
    ("m", "number"),
    ("phi1", "number"),
    ("phi2", "number"),
    ("z1", "number"),
    ("z2", "number"),
    ("x_d", "number"),
    ("z_d", "number"),
    ("compute_ns", "integer"),
];

const QUAD_STATE_PROPS: [(&str, &str); 16] = [
    ("tick", "integer"),
    ("t", "number"),
    ("flags", "integer"),
    ("x", "number"),
    ("y", "number"),
    ("z", "number"),
    ("xdot", "number"),
    ("ydot", "number"),
    ("zdot", "number"),
    ("qw", "number"),
    ("qx", "number"),
    ("qy", "number"),
    ("qz", "number"),
    ("p", "number"),
    ("q", "number"),
    ("r", "number"),
];

const QUAD_COMMAND_PROPS: [(&str, &str); 14] = [
    ("tick", "integer"),
    ("t", "number"),
    ("omega1", "number"),
    ("omega2", "number"),
    ("omega3", "number"),
    ("omega4", "number"),
    ("f", "number"),
    ("mx", "number"),
    ("my", "number"),
    ("mz", "number"),
    ("x_d", "number"),
    ("y_d", "number"),
    ("z_d", "number"),
    ("compute_ns", "integer"),
];

/// A JSON number, or null for NaN (a dropped-out slot) and infinities, which JSON cannot carry.
fn num(v: f64) -> serde_json::Value {
    if v.is_finite() {
        json!(v)
    } else {
        serde_json::Value::Null
    }
}

fn sample_json(s: &Sample, t: f64, kind: common::vehicle::Kind) -> serde_json::Value {
    if kind == common::vehicle::Kind::Quad {
        let v = s.state.map(num);
        return json!({"tick": s.header.tick, "t": t, "flags": s.header.flags,
            "x": v[0], "y": v[1], "z": v[2], "xdot": v[3], "ydot": v[4], "zdot": v[5],
            "qw": v[6], "qx": v[7], "qy": v[8], "qz": v[9], "p": v[10], "q": v[11], "r": v[12]});
    }
    json!({"tick": s.header.tick, "t": t, "flags": s.header.flags, "x": s.state().x, "z": s.state().z, "theta": s.state().theta,
           "xdot": s.state().xdot, "zdot": s.state().zdot, "thetadot": s.state().thetadot})
}

fn command_json(c: &Command, t: f64, kind: common::vehicle::Kind) -> serde_json::Value {
    if kind == common::vehicle::Kind::Quad {
        return json!({"tick": c.header.tick, "t": t, "omega1": c.omega[0], "omega2": c.omega[1],
            "omega3": c.omega[2], "omega4": c.omega[3], "f": c.f, "mx": c.torque[0], "my": c.torque[1],
            "mz": c.torque[2], "x_d": c.p_d[0], "y_d": c.p_d[1], "z_d": c.p_d[2], "compute_ns": c.compute_ns});
    }
    json!({"tick": c.header.tick, "t": t, "omega1": c.omega[0], "omega2": c.omega[1], "f": c.f, "m": c.torque[1],
           "phi1": c.aux[0], "phi2": c.aux[1], "z1": c.aux[2], "z2": c.aux[3], "x_d": c.p_d[0], "z_d": c.p_d[2],
           "compute_ns": c.compute_ns})
}

type McapWriter = mcap::Writer<std::io::BufWriter<std::fs::File>>;

fn mcap_writer(path: &Path) -> Result<McapWriter> {
    let file = std::io::BufWriter::new(std::fs::File::create(path).with_context(|| path.display().to_string())?);
    // LZ4 chunks, which every MCAP reader takes (Foxglove, `mcap` CLI); zstd is left out of the
    // build: its C library was 96 s of CI's compile, for a file 1.5 times smaller (the default 10 s
    // flight: 6.2 MB with zstd, 9.1 MB with LZ4).
    Ok(mcap::WriteOptions::new().compression(Some(mcap::Compression::Lz4)).create(file)?)
}

/// Adds the `/sample` and `/command` channels of a vehicle of `kind`; returns their ids.
fn sample_command_channels(w: &mut McapWriter, kind: common::vehicle::Kind) -> Result<[u16; 2]> {
    let (s_sample, s_cmd) = if kind == common::vehicle::Kind::Quad {
        (
            w.add_schema("quadstep.QuadSample", "jsonschema", &schema(&QUAD_STATE_PROPS))?,
            w.add_schema("quadstep.QuadCommand", "jsonschema", &schema(&QUAD_COMMAND_PROPS))?,
        )
    } else {
        (
            w.add_schema("quadstep.Sample", "jsonschema", &schema(&STATE_PROPS))?,
            w.add_schema("quadstep.Command", "jsonschema", &schema(&COMMAND_PROPS))?,
        )
    };
    let meta = BTreeMap::new();
    Ok([w.add_channel(s_sample, MCAP_TOPICS[0], "json", &meta)?, w.add_channel(s_cmd, MCAP_TOPICS[1], "json", &meta)?])
}

fn write_message(
    w: &mut McapWriter,
    channel_id: u16,
    seq: usize,
    log_time: u64,
    stamp: u64,
    m: &serde_json::Value,
) -> Result<()> {
    let header = mcap::records::MessageHeader { channel_id, sequence: seq as u32, log_time, publish_time: stamp };
    w.write_to_known_channel(&header, &serde_json::to_vec(m)?)?;
    Ok(())
}

/// The timing of one recorded tick as the Foxglove topics carry it (`/latency`): the round
/// trip and wake-up the plant measured, and the same publication jitter the live view derives
/// from the truth stream (offsets from the tick grid, here against the whole flight's best).
fn recorded_timing(r: &PlantRecord, grid_min: Option<i128>, cfg: &common::Config) -> live::topics::TickTiming {
    let skipped = r.truth.header.flags & common::wire::FLAG_SKIPPED != 0;
    let realtime = cfg.lockstep.pace == common::config::Pace::Realtime;
    let jitter = grid_min.map(|min| {
        let off = live::topics::grid_offset_ns(r.truth.header.stamp_ns, r.truth.header.tick, period_ns(cfg));
        (off - min) as f64 / 1e3
    });
    live::topics::TickTiming {
        publish_jitter_us: jitter,
        round_trip_us: r.fresh().then(|| r.round_trip_ns as f64 / 1e3),
        wake_lateness_us: (realtime && !skipped).then(|| r.wake_lateness_ns as f64 / 1e3),
        budget_us: cfg.lockstep.budget_us as f64,
        misses: u64::from(!r.fresh()),
        window_ticks: 1,
    }
}

fn period_ns(cfg: &common::Config) -> u64 {
    (cfg.sim.h * 1e9).round() as u64
}

/// Writes `trace.mcap` from the plant's records (log time = simulated time): `/sample` and
/// `/command` (JSON, as the controller got and sent them), and every topic of the live view
/// ([`live::topics`]: `/truth`, `/reference`, `/command/applied`, `/latency` in JSON, and the
/// well-known Foxglove `/tf` (FrameTransforms), `/scene` (SceneUpdate), `/log` (Log) and
/// `/events` (Event), protobuf), built by the same code as the live view's.
pub fn write_mcap(path: &Path, records: &[PlantRecord], cfg: &common::Config) -> Result<()> {
    use live::topics::{state_messages, EventTracker, Geometry, Topic};
    let h = cfg.sim.h;
    let kind = cfg.sim.vehicle;
    let mut w = mcap_writer(path)?;
    let [sample_id, cmd_id] = sample_command_channels(&mut w, kind)?;
    let meta = BTreeMap::new();
    let mut ids = Vec::with_capacity(Topic::ALL.len());
    for t in Topic::ALL {
        let s = t.schema_for(kind);
        let schema = w.add_schema(&s.schema_name, &s.schema_encoding, &s.schema)?;
        ids.push(w.add_channel(schema, s.topic, s.message_encoding, &meta)?);
    }
    let mut seqs = vec![0u32; ids.len()];
    let mut write = |w: &mut McapWriter, m: &live::topics::Message, stamp: u64| -> Result<()> {
        let i = m.topic.index();
        let header = mcap::records::MessageHeader {
            channel_id: ids[i],
            sequence: seqs[i],
            log_time: m.log_time_ns,
            publish_time: stamp,
        };
        seqs[i] += 1;
        w.write_to_known_channel(&header, &m.data)?;
        Ok(())
    };
    let realtime = cfg.lockstep.pace == common::config::Pace::Realtime;
    let grid_min = records
        .iter()
        .filter(|_| realtime)
        .map(|r| live::topics::grid_offset_ns(r.truth.header.stamp_ns, r.truth.header.tick, period_ns(cfg)))
        .min();
    let geometry = Geometry::of_config(cfg)?;
    let quad = kind == common::vehicle::Kind::Quad;
    let mut events = EventTracker::new();
    let mut out = Vec::new();
    for (seq, r) in records.iter().enumerate() {
        let k = r.sample.header.tick;
        let t = k as f64 * h;
        let log_time = (t * 1e9).round() as u64;
        let s = &r.sample;
        let c = &r.command;
        // A skipped tick published no sample (and had no command); a missed tick has no command:
        // skip the empty record rather than log zeros.
        let skipped = r.truth.header.flags & common::wire::FLAG_SKIPPED != 0;
        if !skipped {
            write_message(&mut w, sample_id, seq, log_time, s.header.stamp_ns, &sample_json(s, t, kind))?;
            if c.header.version != 0 {
                write_message(&mut w, cmd_id, seq, log_time, c.header.stamp_ns, &command_json(c, t, kind))?;
            }
        }
        events.observe(&r.truth, t, &mut out);
        // The reference the metrics used: the planar clock master's x_d, z_d; the quad's rows.
        let reference = if quad {
            let rf = &r.sample.reference;
            [rf[0][0], rf[1][0], rf[2][0], rf[3][0]]
        } else {
            [r.x_d, 0.0, r.z_d, 0.0]
        };
        state_messages(&r.truth, t, reference, &recorded_timing(r, grid_min, cfg), &geometry, &mut out);
        for m in out.drain(..) {
            write(&mut w, &m, r.truth.header.stamp_ns)?;
        }
    }
    events.finish(&mut out);
    let last_stamp = records.last().map_or(0, |r| r.truth.header.stamp_ns);
    for m in out.drain(..) {
        write(&mut w, &m, last_stamp)?;
    }
    w.finish()?;
    Ok(())
}

/// Writes the controller's view of a run as MCAP: `/sample` as the controller received it and
/// `/command` as it sent it, from its own records, for a run whose plant died. There is no
/// `/truth` and no `/latency`: those only the plant knows. A metadata record `quadstep` says so.
pub fn write_ctrl_mcap(path: &Path, records: &[CtrlRecord], h: f64, kind: common::vehicle::Kind) -> Result<()> {
    let mut w = mcap_writer(path)?;
    let [sample_id, cmd_id] = sample_command_channels(&mut w, kind)?;
    for (seq, r) in records.iter().enumerate() {
        let t = r.sample.header.tick as f64 * h;
        let log_time = (t * 1e9).round() as u64;
        let (s, c) = (sample_json(&r.sample, t, kind), command_json(&r.command, t, kind));
        write_message(&mut w, sample_id, seq, log_time, r.sample.header.stamp_ns, &s)?;
        write_message(&mut w, cmd_id, seq, log_time, r.command.header.stamp_ns, &c)?;
    }
    let metadata = BTreeMap::from([
        ("source".to_string(), "ctrl_record.bin (the controller's records)".to_string()),
        (
            "note".to_string(),
            "the plant left no records: /sample is what the controller received, /command what it sent; \
             no /truth, no /latency"
                .to_string(),
        ),
    ]);
    w.write_metadata(&mcap::records::Metadata { name: "quadstep".to_string(), metadata })?;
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
    /// Point series drawn as dots (events at a time, e.g. deadline misses).
    pub markers: Vec<Series<'a>>,
}

fn bounds(p: &LinePlot) -> (f64, f64, f64, f64) {
    let pts = p.series.iter().chain(&p.markers).flat_map(|s| s.points.iter());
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
    root.fill(&WHITE).map_err(plot_error)?;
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
                .map_err(plot_error)?;
            for s in &p.series {
                let c = s.color;
                chart
                    .draw_series(LineSeries::new(s.points.iter().copied(), c.stroke_width(2)))
                    .map_err(plot_error)?
                    .label(s.label)
                    .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 18, y)], c.stroke_width(2)));
            }
            for s in &p.markers {
                let c = s.color;
                chart
                    .draw_series(s.points.iter().map(|&(x, y)| Circle::new((x, y), 3, c.filled())))
                    .map_err(plot_error)?
                    .label(s.label)
                    .legend(move |(x, y)| Circle::new((x + 9, y), 3, c.filled()));
            }
            for &(label, y) in &p.limits {
                chart
                    .draw_series(LineSeries::new(vec![(x0, y), (x1, y)], BLACK.mix(0.6).stroke_width(1)))
                    .map_err(plot_error)?
                    .label(label)
                    .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 18, y)], BLACK.mix(0.6)));
            }
            chart
                .configure_series_labels()
                .background_style(WHITE.mix(0.8))
                .border_style(BLACK)
                .label_font(("sans-serif", 14))
                .draw()
                .map_err(plot_error)?;
        }};
    }
    if p.log_x {
        body!(b.build_cartesian_2d((x0.max(1.0)..x1.max(10.0)).log_scale(), y0.max(0.0)..y1).map_err(plot_error)?);
    } else {
        body!(b.build_cartesian_2d(x0..x1, y0..y1).map_err(plot_error)?);
    }
    root.present().map_err(plot_error)?;
    Ok(())
}

/// A plotters error in words. Its bitmap backend says its I/O errors in Rust's debug format
/// (`IOError(Os { code: 28, kind: StorageFull, message: "No space left on device" })`): the
/// message is taken out of it, with the code.
fn plot_error(e: impl std::fmt::Display) -> anyhow::Error {
    let text = e.to_string();
    let os = text.split_once("Os { code: ").and_then(|(_, rest)| {
        let (code, rest) = rest.split_once(',')?;
        let (_, msg) = rest.split_once("message: \"")?;
        Some(format!("{} (os error {code})", msg.split_once('"')?.0))
    });
    anyhow::anyhow!("{}", os.unwrap_or(text))
}

/// Renders a plot to `stem.png` (1000×600) and `stem.svg`; returns both paths. A figure that could
/// not be drawn leaves no file of it.
pub fn render(stem: &Path, p: &LinePlot) -> Result<[PathBuf; 2]> {
    register_font();
    let png = stem.with_extension("png");
    let svg = stem.with_extension("svg");
    // Each file opened first, so that a file that cannot be written is said in words with its path
    // (plotters' own I/O errors read as Rust's debug format).
    let opened = [&png, &svg]
        .into_iter()
        .try_for_each(|f| std::fs::File::create(f).map(drop).with_context(|| format!("writing {}", f.display())));
    let drawn = opened
        .and_then(|()| {
            draw(BitMapBackend::new(&png, (1000, 600)).into_drawing_area(), p)
                .with_context(|| format!("drawing {}", png.display()))
        })
        .and_then(|()| {
            draw(SVGBackend::new(&svg, (1000, 600)).into_drawing_area(), p)
                .with_context(|| format!("drawing {}", svg.display()))
        });
    if let Err(e) = drawn {
        let _ = (std::fs::remove_file(&png), std::fs::remove_file(&svg));
        return Err(e);
    }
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

/// Writes the figures of the true flight ([`TRUTH_FIGURES`]) from the plant's records; returns the files written.
pub fn write_truth_plots(dir: &Path, plant: &[PlantRecord], cfg: &common::Config) -> Result<Vec<PathBuf>> {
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
        let pick = |r: &PlantRecord| if axis == 0 { r.truth.state().x } else { r.truth.state().z };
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
            markers: vec![],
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
        markers: vec![],
    };
    files.extend(render(&dir.join("fig7_9_force"), &p)?);
    let p = LinePlot {
        title: "Figures 7–9 (a): computed vs truly allowed M",
        x_label: "t [s]",
        y_label: "M [N·m]",
        series: vec![
            Series {
                label: "computed M",
                points: plant.iter().filter(got).map(|r| (t(r), r.command.torque[1])).collect(),
                color: green,
            },
            Series {
                label: "allowed M",
                points: plant.iter().map(|r| (t(r), r.truth.torque[1])).collect(),
                color: blue,
            },
        ],
        limits: vec![],
        log_x: false,
        markers: vec![],
    };
    files.extend(render(&dir.join("fig7_9_torque"), &p)?);
    let p = LinePlot {
        title: "Figures 7–9 (c): rotor speeds",
        x_label: "t [s]",
        y_label: "Ω [rad/s]",
        series: vec![
            Series { label: "Ω1", points: plant.iter().map(|r| (t(r), r.truth.omega[0])).collect(), color: blue },
            Series { label: "Ω2", points: plant.iter().map(|r| (t(r), r.truth.omega[1])).collect(), color: orange },
        ],
        limits: vec![("Ω_idle", act.omega_min), ("Ω_max", act.omega_max)],
        log_x: false,
        markers: vec![],
    };
    files.extend(render(&dir.join("fig7_9_rotors"), &p)?);
    files.extend(write_timing_plots(dir, plant, h, cfg.lockstep.budget_us as f64)?);
    Ok(files)
}

/// The timing of every tick from the plant's records: the latency over time (`timing_latency`:
/// round trip and wake-up lateness per tick, the controller's budget drawn, each tick without a
/// fresh command marked on the budget line, the controller's misses apart from the ticks the
/// plant skipped), and the running counts of both (`timing_accounting`): who was late, and when.
pub fn write_timing_plots(dir: &Path, plant: &[PlantRecord], h: f64, budget_us: f64) -> Result<Vec<PathBuf>> {
    use common::wire::{FLAG_HELD, FLAG_SKIPPED};
    let t = |r: &PlantRecord| r.sample.header.tick as f64 * h;
    let flags = |r: &PlantRecord| r.truth.header.flags;
    let marks = |pick: &dyn Fn(u32) -> bool| {
        plant.iter().filter(|r| pick(flags(r))).map(|r| (t(r), budget_us)).collect::<Vec<_>>()
    };
    let p = LinePlot {
        title: "Latency over time: round trip and wake-up per tick, misses marked",
        x_label: "t [s]",
        y_label: "[µs]",
        series: vec![
            Series {
                label: "wake-up lateness",
                points: plant
                    .iter()
                    .filter(|r| flags(r) & FLAG_SKIPPED == 0)
                    .map(|r| (t(r), r.wake_lateness_ns as f64 / 1e3))
                    .collect(),
                color: RGBColor(31, 119, 180),
            },
            Series {
                label: "round trip",
                points: plant.iter().filter(|r| r.fresh()).map(|r| (t(r), r.round_trip_ns as f64 / 1e3)).collect(),
                color: RGBColor(255, 127, 14),
            },
        ],
        limits: vec![("budget (lockstep.budget_us)", budget_us)],
        log_x: false,
        markers: vec![
            Series {
                label: "controller miss",
                points: marks(&|f| f & FLAG_HELD != 0 && f & FLAG_SKIPPED == 0),
                color: RGBColor(214, 39, 40),
            },
            Series {
                label: "skipped by the plant",
                points: marks(&|f| f & FLAG_SKIPPED != 0),
                color: RGBColor(148, 103, 189),
            },
        ],
    };
    let mut files = render(&dir.join("timing_latency"), &p)?.to_vec();
    let running = |pick: &dyn Fn(u32) -> bool| {
        let mut n = 0u64;
        plant
            .iter()
            .map(|r| {
                n += pick(flags(r)) as u64;
                (t(r), n as f64)
            })
            .collect::<Vec<_>>()
    };
    let p = LinePlot {
        title: "Running counts: the controller's misses, the ticks the plant skipped",
        x_label: "t [s]",
        y_label: "ticks",
        series: vec![
            Series {
                label: "controller misses",
                points: running(&|f| f & FLAG_HELD != 0 && f & FLAG_SKIPPED == 0),
                color: RGBColor(214, 39, 40),
            },
            Series {
                label: "skipped by the plant",
                points: running(&|f| f & FLAG_SKIPPED != 0),
                color: RGBColor(148, 103, 189),
            },
        ],
        limits: vec![],
        log_x: false,
        markers: vec![],
    };
    files.extend(render(&dir.join("timing_accounting"), &p)?);
    Ok(files)
}

/// Writes Figure 11 (the controller's virtual controls φ1, φ2) from its records; nothing when it answered nothing.
pub fn write_virtual_plot(dir: &Path, ctrl: &[CtrlRecord], h: f64) -> Result<Vec<PathBuf>> {
    if ctrl.is_empty() {
        return Ok(Vec::new());
    }
    let blue = RGBColor(31, 119, 180);
    let orange = RGBColor(255, 127, 14);
    let tc = |r: &CtrlRecord| r.sample.header.tick as f64 * h;
    let p = LinePlot {
        title: "Figure 11: virtual controls",
        x_label: "t [s]",
        y_label: "φ1 [-], φ2 [rad/s]",
        series: vec![
            Series { label: "φ1", points: ctrl.iter().map(|r| (tc(r), r.command.aux[0])).collect(), color: blue },
            Series { label: "φ2", points: ctrl.iter().map(|r| (tc(r), r.command.aux[1])).collect(), color: orange },
        ],
        limits: vec![],
        log_x: false,
        markers: vec![],
    };
    Ok(render(&dir.join(CTRL_FIGURE), &p)?.to_vec())
}

/// Writes `latency_<name>` from the `.hgrm` text of one histogram; nothing when it holds fewer
/// than two points (a histogram not measured at this pace).
pub fn write_latency_plot(dir: &Path, name: &str, hgrm: &str) -> Result<Vec<PathBuf>> {
    let pts = hgrm_points(hgrm);
    if pts.len() < 2 {
        return Ok(Vec::new());
    }
    let title = format!("{name} latency by percentile");
    let p = LinePlot {
        title: &title,
        x_label: "1/(1−p)  (10 = p90, 100 = p99, 1000 = p99.9)",
        y_label: "latency [µs]",
        series: vec![Series { label: name, points: pts, color: RGBColor(31, 119, 180) }],
        limits: vec![],
        log_x: true,
        markers: vec![],
    };
    Ok(render(&dir.join(format!("latency_{name}")), &p)?.to_vec())
}

/// Writes every plot of one run into `dir` from its records and `.hgrm` files; returns the files written.
pub fn write_plots(
    dir: &Path,
    plant: &[PlantRecord],
    ctrl: &[CtrlRecord],
    cfg: &common::Config,
) -> Result<Vec<PathBuf>> {
    let mut files = write_truth_plots(dir, plant, cfg)?;
    files.extend(write_virtual_plot(dir, ctrl, cfg.sim.h)?);
    for name in HISTOGRAMS {
        let Ok(text) = std::fs::read_to_string(dir.join(format!("{name}.hgrm"))) else { continue };
        files.extend(write_latency_plot(dir, name, &text)?);
    }
    Ok(files)
}

/// The records of `name` in `dir`; a file without one (a process killed before its first
/// records were written) counts as missing.
fn read_records<T: runtime::record::Pod>(dir: &Path, name: &str) -> Result<Vec<T>, String> {
    match runtime::record::read(&dir.join(name)) {
        Ok(v) if v.is_empty() => Err(format!("{name} holds no record")),
        Ok(v) => Ok(v),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Err(format!("{name} missing")),
        Err(e) => Err(format!("{name}: {e}")),
    }
}

/// Makes `trace.mcap` and the plots of a finished run folder from whatever records exist, and
/// says what it wrote, what it skipped (its input is missing: a process died without its records)
/// and what failed. Never fails as a whole.
///
/// With the plant's records (a killed plant's too: those it wrote up to its death): `trace.mcap`
/// (all four topics) and the figures of the true flight.
/// Without them but with the controller's: [`CTRL_VIEW_MCAP`] (`/sample` and `/command` as the
/// controller saw and sent them) instead, and no figure that needs the truth. Figure 11 needs the
/// controller's records; each latency plot its `.hgrm`.
pub fn write_run_outputs(dir: &Path, cfg: &common::Config) -> RunOutputs {
    let h = cfg.sim.h;
    let mut out = RunOutputs::default();
    let plant = read_records::<PlantRecord>(dir, "plant_record.bin");
    let ctrl = read_records::<CtrlRecord>(dir, "ctrl_record.bin");
    let quad = cfg.sim.vehicle == common::vehicle::Kind::Quad;
    match (&plant, &ctrl) {
        (Ok(p), _) => {
            let path = dir.join("trace.mcap");
            out.outcome("trace.mcap", write_mcap(&path, p, cfg).map(|_| vec![path]));
        }
        (Err(pe), Ok(c)) => {
            out.skip("trace.mcap", format!("{pe}: no /truth or /latency; {CTRL_VIEW_MCAP} has the controller's view"));
            let path = dir.join(CTRL_VIEW_MCAP);
            out.outcome(CTRL_VIEW_MCAP, write_ctrl_mcap(&path, c, h, cfg.sim.vehicle).map(|_| vec![path]));
        }
        (Err(pe), Err(ce)) => out.skip("trace.mcap", format!("{pe}, {ce}")),
    }
    if quad {
        // The paper's figures are the planar vehicle's: the quad has its position and rotor
        // plots, and the latency plots.
        match &plant {
            Ok(p) => out.outcome(QUAD_FIGURE, write_quad_plots(dir, p, h)),
            Err(pe) => out.skip(QUAD_FIGURE, format!("needs the true flight: {pe}")),
        }
        latency_plots(dir, &mut out);
        // With Betaflight as the flight stack (its adapter wrote these): its latency, and the
        // attitude it was asked against the attitude the plant flew.
        if let Ok(text) = std::fs::read_to_string(dir.join("flight_stack.hgrm")) {
            out.outcome("latency_flight_stack", write_latency_plot(dir, "flight_stack", &text));
        }
        if let Ok(text) = std::fs::read_to_string(dir.join("setpoints.csv")) {
            match &plant {
                Ok(p) => out.outcome(ATTITUDE_FIGURE, write_attitude_plot(dir, p, &text, h)),
                Err(pe) => out.skip(ATTITUDE_FIGURE, format!("needs the true flight: {pe}")),
            }
        }
        return out;
    }
    match &plant {
        Ok(p) => out.outcome(&TRUTH_FIGURES.join(", "), write_truth_plots(dir, p, cfg)),
        Err(pe) => {
            for f in TRUTH_FIGURES {
                out.skip(f, format!("needs the true flight: {pe}"));
            }
        }
    }
    match &ctrl {
        Ok(c) => out.outcome(CTRL_FIGURE, write_virtual_plot(dir, c, h)),
        Err(ce) => out.skip(CTRL_FIGURE, ce.clone()),
    }
    latency_plots(dir, &mut out);
    out
}

/// The latency plots of every `.hgrm` a run has, into `out`.
fn latency_plots(dir: &Path, out: &mut RunOutputs) {
    for name in HISTOGRAMS {
        let stem = format!("latency_{name}");
        match std::fs::read_to_string(dir.join(format!("{name}.hgrm"))) {
            Ok(text) => out.outcome(&stem, write_latency_plot(dir, name, &text)),
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => out.skip(stem, format!("{name}.hgrm missing")),
            Err(e) => out.skip(stem, format!("{name}.hgrm: {e}")),
        }
    }
}

/// The quad's figures.
pub const QUAD_FIGURE: &str = "quad_position, quad_rotors";

/// The flight stack's figure: the attitude asked against the attitude flown.
pub const ATTITUDE_FIGURE: &str = "betaflight_attitude";

/// `betaflight_attitude`: the roll and pitch the position loop asked (`setpoints.csv`, 100 Hz)
/// against the roll and pitch the plant's quad flew (its truth), in degrees.
pub fn write_attitude_plot(dir: &Path, plant: &[PlantRecord], setpoints: &str, h: f64) -> Result<Vec<PathBuf>> {
    let mut asked = [Vec::new(), Vec::new()];
    for line in setpoints.lines().skip(1) {
        let cols: Vec<&str> = line.split(',').collect();
        let num = |i: usize| cols.get(i).and_then(|c| c.parse::<f64>().ok());
        if let (Some(t), Some(roll), Some(pitch)) = (num(1), num(2), num(3)) {
            asked[0].push((t, roll));
            asked[1].push((t, pitch));
        }
    }
    let t = |r: &PlantRecord| r.truth.header.tick as f64 * h;
    let flown = |i: usize| {
        plant
            .iter()
            .filter(|r| r.truth.state[0].is_finite())
            .map(|r| (t(r), common::wire::QuadState::from_slots(&r.truth.state).euler()[i].to_degrees()))
            .collect::<Vec<_>>()
    };
    let [roll_asked, pitch_asked] = asked;
    let p = LinePlot {
        title: "Betaflight: the attitude asked against the attitude flown",
        x_label: "t [s]",
        y_label: "[°]",
        series: vec![
            Series { label: "roll asked", points: roll_asked, color: RGBColor(31, 119, 180) },
            Series { label: "roll flown", points: flown(0), color: RGBColor(174, 199, 232) },
            Series { label: "pitch asked", points: pitch_asked, color: RGBColor(214, 39, 40) },
            Series { label: "pitch flown", points: flown(1), color: RGBColor(255, 152, 150) },
        ],
        limits: vec![],
        log_x: false,
        markers: vec![],
    };
    Ok(render(&dir.join(ATTITUDE_FIGURE), &p)?.to_vec())
}

/// The quad's true x, y, z against the reference, and its four rotor speeds, from the plant's
/// records.
pub fn write_quad_plots(dir: &Path, plant: &[PlantRecord], h: f64) -> Result<Vec<PathBuf>> {
    let colors = [RGBColor(31, 119, 180), RGBColor(255, 127, 14), RGBColor(44, 160, 44), RGBColor(214, 39, 40)];
    let t = |r: &PlantRecord| r.truth.header.tick as f64 * h;
    let known = |r: &&PlantRecord| r.truth.state[0].is_finite();
    let mut series = Vec::new();
    for (a, name) in ["x", "y", "z"].iter().enumerate() {
        series.push(Series {
            label: name,
            points: plant.iter().filter(known).map(|r| (t(r), r.truth.state[a])).collect(),
            color: colors[a],
        });
    }
    for (a, name) in ["x_d", "y_d", "z_d"].iter().enumerate() {
        series.push(Series {
            label: name,
            points: plant.iter().map(|r| (t(r), r.sample.reference[a][0])).collect(),
            color: RGBColor(128, 128, 128),
        });
    }
    let p = LinePlot {
        title: "The quad: true position against the reference",
        x_label: "t [s]",
        y_label: "[m]",
        series,
        limits: vec![],
        log_x: false,
        markers: vec![],
    };
    let mut files = Vec::from(render(&dir.join("quad_position"), &p)?);
    let series = ["Ω1", "Ω2", "Ω3", "Ω4"]
        .iter()
        .enumerate()
        .map(|(i, label)| Series {
            label,
            points: plant.iter().map(|r| (t(r), r.truth.omega[i])).collect(),
            color: colors[i],
        })
        .collect();
    let p = LinePlot {
        title: "The quad: rotor speeds applied",
        x_label: "t [s]",
        y_label: "Ω [rad/s]",
        series,
        limits: vec![],
        log_x: false,
        markers: vec![],
    };
    files.extend(render(&dir.join("quad_rotors"), &p)?);
    Ok(files)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_figure_that_cannot_be_drawn_is_said_in_words_and_leaves_no_file() {
        let debug =
            r#"Drawing backend error: IOError(Os { code: 28, kind: StorageFull, message: "No space left on device" })"#;
        assert_eq!(plot_error(debug).to_string(), "No space left on device (os error 28)");
        assert_eq!(plot_error("something else").to_string(), "something else");
        let dir = std::env::temp_dir().join(format!("quadstep-plot-{}", std::process::id()));
        std::fs::create_dir_all(dir.join("busy.svg")).unwrap();
        let p = LinePlot {
            title: "t",
            x_label: "x",
            y_label: "y",
            series: vec![],
            limits: vec![],
            log_x: false,
            markers: vec![],
        };
        let e = format!("{:#}", render(&dir.join("busy"), &p).unwrap_err());
        assert!(e.contains("busy.svg") && !e.contains("Os {"), "{e}");
        assert!(!dir.join("busy.png").exists(), "no half-made figure is left");
        std::fs::remove_dir_all(&dir).unwrap();
    }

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
                markers: vec![],
            };
            draw(root, &p).unwrap();
        }
        let title_band = &buf[..(w * 30 * 3) as usize];
        let dark = title_band.chunks(3).filter(|px| px.iter().all(|&c| c < 128)).count();
        assert!(dark > 30, "no text pixels in the title band ({dark})");
    }

    #[test]
    fn without_a_plant_record_the_controllers_view_is_written_and_the_truth_skipped() {
        let dir = std::env::temp_dir().join(format!("qsout-ctrl-view-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        // What a plant killed before its first drain leaves: the open header, no record.
        let spool = runtime::spool::Spool::<PlantRecord>::create(&dir.join("plant_record.bin"), 10).unwrap();
        drop(spool);
        let ctrl: Vec<CtrlRecord> = (0..50u64)
            .map(|k| {
                let mut r = CtrlRecord::default();
                r.sample.header.tick = k;
                r.command.header.tick = k;
                r
            })
            .collect();
        runtime::record::write(&dir.join("ctrl_record.bin"), &ctrl).unwrap();
        let out = write_run_outputs(&dir, &common::Config::default());
        assert!(out.written.iter().any(|w| w == CTRL_VIEW_MCAP), "{:?}", out.written);
        // One /sample and one /command per record, and no truth.
        let bytes = std::fs::read(dir.join(CTRL_VIEW_MCAP)).unwrap();
        let mut counts = std::collections::BTreeMap::<String, u64>::new();
        for m in mcap::MessageStream::new(&bytes).unwrap() {
            *counts.entry(m.unwrap().channel.topic.clone()).or_default() += 1;
        }
        assert_eq!(counts.get("/sample"), Some(&50), "{counts:?}");
        assert_eq!(counts.get("/command"), Some(&50), "{counts:?}");
        assert!(!counts.contains_key("/truth"), "{counts:?}");
        assert!(!dir.join("trace.mcap").exists());
        let why = out.skipped.iter().find(|s| s.what == "trace.mcap").map(|s| s.reason.clone());
        assert!(why.as_deref().is_some_and(|w| w.contains("plant_record.bin holds no record")), "{why:?}");
        assert!(out.skipped.iter().any(|s| s.what == "fig5_x"), "{:?}", out.skipped);
        assert!(out.written.iter().any(|w| w.starts_with("fig11_virtual")), "{:?}", out.written);
    }

    #[test]
    fn hgrm_points_parse_the_four_column_rows() {
        let mut hist = runtime::histogram::LatencyHistogram::new();
        for v in 1..=100u64 {
            hist.record(v * 1000);
        }
        let pts = hgrm_points(&hist.hgrm_text());
        assert!(pts.len() > 5);
        assert!(pts.windows(2).all(|w| w[1].0 >= w[0].0 && w[1].1 >= w[0].1), "monotonic");
    }
}
