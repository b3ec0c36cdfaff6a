//! Where the samples the controller sees come from, behind one trait.
//!
//! - [`PlantSource`]: the simulated plant (`vehicles::planar::Plant`) flies on the rotor
//!   speeds the ESC frames stand for (the inverse calibration of the throttle
//!   sent, 0 for a stopped motor): a bench test with the props off.
//! - [`QuadSource`]: the same with the 6-DoF quad (`vehicles::quad::Quad`) on its four rotors.
//! - [`ReplaySource`]: the samples of a recorded run folder, one row per tick.
//!
//! A real IMU/mocap source implements [`SensorSource`] (see `esc-bridge/README.md`).

use std::path::{Path, PathBuf};

use common::wire::Slots;
use common::{Config, State};
use runtime::record::PlantRecord;

use crate::encoding::MOTORS;

/// A source of measured states, asked once per tick.
pub trait SensorSource {
    /// Short name for the results (`plant`, `replay`, …).
    fn name(&self) -> &'static str;
    /// Ticks this source can give (`None`: as many as asked).
    fn ticks(&self) -> Option<u64>;
    /// The measurement of tick `k` at t = k·h, in the wire's slots. Called once per tick, before
    /// the command; must not allocate.
    fn sample(&mut self, k: u64, t: f64) -> Slots;
    /// The rotor speeds the ESCs were told over [t, t + h) (rad/s; 0 = stopped), motor order (the
    /// planar vehicle's two first). Must not allocate.
    fn actuate(&mut self, k: u64, t: f64, h: f64, omega: [f64; MOTORS]);
    /// The true state at the current tick, if the source knows it (published on the truth stream).
    fn truth(&self) -> Option<Slots> {
        None
    }
}

/// The simulated plant as the sensor: samples are its noisy measurements.
pub struct PlantSource {
    plant: vehicles::planar::Plant,
}

impl PlantSource {
    /// A plant at rest at the origin with the config's parameters, noise and disturbances.
    pub fn new(cfg: &Config) -> Self {
        Self { plant: vehicles::planar::Plant::new(cfg) }
    }

    /// The true state.
    pub fn state(&self) -> &State {
        self.plant.state()
    }
}

impl SensorSource for PlantSource {
    fn name(&self) -> &'static str {
        "plant"
    }
    fn ticks(&self) -> Option<u64> {
        None
    }
    fn sample(&mut self, _k: u64, _t: f64) -> Slots {
        self.plant.sample().to_slots()
    }
    fn actuate(&mut self, _k: u64, t: f64, h: f64, omega: [f64; MOTORS]) {
        self.plant.step_rotors(t, h, omega[0], omega[1]);
    }
    fn truth(&self) -> Option<Slots> {
        Some(self.plant.state().to_slots())
    }
}

/// The simulated 6-DoF quad as the sensor: it starts where `quadstep fly --vehicle quad` starts
/// (on its trajectory, level, rotors at hover), holds hover until the board first drives a motor
/// (as the plant holds it until the first command), then flies on the four rotor speeds the
/// board says it drives.
pub struct QuadSource {
    quad: vehicles::quad::Quad,
    driven: bool,
}

impl QuadSource {
    /// The quad of `cfg` at the start of `[quad_trajectory]`, with the config's noise and
    /// disturbances; refused when `[quad]` fails its checks.
    pub fn new(cfg: &Config) -> Result<Self, common::ConfigError> {
        Ok(Self { quad: vehicles::quad::Quad::of_config(cfg)?, driven: false })
    }
}

impl SensorSource for QuadSource {
    fn name(&self) -> &'static str {
        "plant"
    }
    fn ticks(&self) -> Option<u64> {
        None
    }
    fn sample(&mut self, _k: u64, _t: f64) -> Slots {
        self.quad.sample().to_slots()
    }
    fn actuate(&mut self, _k: u64, t: f64, h: f64, omega: [f64; MOTORS]) {
        // Before the board says it drives anything (arming, its first answers, the soft start's
        // first frames), the quad is held at hover rather than dropped.
        self.driven |= omega.iter().any(|&w| w > 0.0);
        let cmd = if self.driven { omega } else { [self.quad.params().hover_speed(); 4] };
        self.quad.step_rotors(t, h, cmd);
    }
    fn truth(&self) -> Option<Slots> {
        Some(self.quad.state().to_slots())
    }
}

/// A recorded run that cannot be replayed.
#[derive(Debug, thiserror::Error)]
pub enum ReplayError {
    /// Neither `samples.csv` nor `trace.csv` could be read.
    #[error("--replay {dir}: cannot read {file}: {source}")]
    Io {
        /// The folder.
        dir: String,
        /// The file tried.
        file: String,
        /// The I/O error.
        source: std::io::Error,
    },
    /// A required column is missing.
    #[error("{file}: no column `{column}` in the header (need t, x, z, theta; xdot, zdot, thetadot optional)")]
    Column {
        /// The file.
        file: String,
        /// The column.
        column: &'static str,
    },
    /// A row does not parse.
    #[error("{file} line {line}: {message}")]
    Row {
        /// The file.
        file: String,
        /// 1-based line number.
        line: usize,
        /// What is wrong.
        message: String,
    },
    /// The recording's step differs from `sim.h`.
    #[error("{file} line {line}: t steps by {step} s, but this run ticks at sim.h = {h} s")]
    Step {
        /// The file.
        file: String,
        /// 1-based line.
        line: usize,
        /// The recorded step.
        step: f64,
        /// The configured h.
        h: f64,
    },
    /// Fewer than two rows.
    #[error("{file}: needs at least 2 rows, has {rows}")]
    Empty {
        /// The file.
        file: String,
        /// Rows found.
        rows: usize,
    },
}

/// Samples of a recorded run, one per tick, loaded before the loop.
#[derive(Debug, Clone)]
pub struct ReplaySource {
    rows: Vec<State>,
    /// The file the rows came from.
    pub file: PathBuf,
    /// Whether the velocities were finite-differenced (not recorded).
    pub differenced: bool,
}

impl ReplaySource {
    /// Loads, in this order of preference: `dir/plant_record.bin` (the plant's per-tick records:
    /// the very samples the controller saw, velocities included, bit for bit); `dir/samples.csv`
    /// (columns t, x, z, theta, xdot, zdot, thetadot); `dir/trace.csv` (the plant's t, x, z,
    /// theta, …: true positions, velocities by central differences).
    pub fn load(dir: &Path, h: f64) -> Result<Self, ReplayError> {
        let bin = dir.join("plant_record.bin");
        if bin.exists() {
            return Self::load_record(dir, &bin);
        }
        let rich = dir.join("samples.csv");
        let file = if rich.exists() { rich } else { dir.join("trace.csv") };
        let name = file.display().to_string();
        let text = std::fs::read_to_string(&file).map_err(|source| ReplayError::Io {
            dir: dir.display().to_string(),
            file: name.clone(),
            source,
        })?;
        let mut lines = text.lines();
        let header: Vec<&str> = lines.next().unwrap_or("").split(',').map(str::trim).collect();
        let col = |c: &'static str| header.iter().position(|h| *h == c);
        let need = |c: &'static str| col(c).ok_or(ReplayError::Column { file: name.clone(), column: c });
        let (ct, cx, cz, cth) = (need("t")?, need("x")?, need("z")?, need("theta")?);
        let vel = [col("xdot"), col("zdot"), col("thetadot")];
        let differenced = vel.iter().any(Option::is_none);
        let mut t = Vec::new();
        let mut rows = Vec::new();
        for (i, line) in lines.enumerate() {
            let lineno = i + 2;
            if line.trim().is_empty() {
                continue;
            }
            let v: Vec<f64> = line
                .split(',')
                .map(|s| s.trim().parse::<f64>())
                .collect::<Result<_, _>>()
                .map_err(|e| ReplayError::Row { file: name.clone(), line: lineno, message: e.to_string() })?;
            let get = |c: usize| {
                v.get(c).copied().filter(|x| x.is_finite()).ok_or_else(|| ReplayError::Row {
                    file: name.clone(),
                    line: lineno,
                    message: format!("column {} missing or not finite", header[c]),
                })
            };
            let tv = get(ct)?;
            if let Some(&prev) = t.last() {
                let step: f64 = tv - prev;
                if (step - h).abs() > 1e-6 * h.max(1e-9) + 1e-12 {
                    return Err(ReplayError::Step { file: name, line: lineno, step, h });
                }
            }
            t.push(tv);
            let mut s = State { x: get(cx)?, z: get(cz)?, theta: get(cth)?, ..Default::default() };
            if let [Some(a), Some(b), Some(c)] = vel {
                s.xdot = get(a)?;
                s.zdot = get(b)?;
                s.thetadot = get(c)?;
            }
            rows.push(s);
        }
        if rows.len() < 2 {
            return Err(ReplayError::Empty { file: name, rows: rows.len() });
        }
        if differenced {
            differentiate(&mut rows, h);
        }
        Ok(Self { rows, file, differenced })
    }

    fn load_record(dir: &Path, bin: &Path) -> Result<Self, ReplayError> {
        let name = bin.display().to_string();
        let recs: Vec<PlantRecord> = runtime::record::read(bin).map_err(|source| ReplayError::Io {
            dir: dir.display().to_string(),
            file: name.clone(),
            source,
        })?;
        for (i, r) in recs.iter().enumerate() {
            if r.sample.header.tick != i as u64 || !r.sample.state().is_finite() {
                return Err(ReplayError::Row {
                    file: name,
                    line: i,
                    message: format!("record {i}: sample of tick {} (want {i}, finite)", r.sample.header.tick),
                });
            }
        }
        if recs.len() < 2 {
            return Err(ReplayError::Empty { file: name, rows: recs.len() });
        }
        Ok(Self { rows: recs.iter().map(|r| r.sample.state()).collect(), file: bin.to_path_buf(), differenced: false })
    }

    /// The loaded rows.
    pub fn rows(&self) -> &[State] {
        &self.rows
    }
}

/// Velocities by central differences (one-sided at both ends).
fn differentiate(rows: &mut [State], h: f64) {
    let n = rows.len();
    let pos: Vec<[f64; 3]> = rows.iter().map(|s| [s.x, s.z, s.theta]).collect();
    for (i, row) in rows.iter_mut().enumerate() {
        let (a, b, span) = match i {
            0 => (0, 1, h),
            i if i == n - 1 => (n - 2, n - 1, h),
            i => (i - 1, i + 1, 2.0 * h),
        };
        let d = |j: usize| (pos[b][j] - pos[a][j]) / span;
        row.xdot = d(0);
        row.zdot = d(1);
        row.thetadot = d(2);
    }
}

impl SensorSource for ReplaySource {
    fn name(&self) -> &'static str {
        "replay"
    }
    fn ticks(&self) -> Option<u64> {
        Some(self.rows.len() as u64)
    }
    fn sample(&mut self, k: u64, _t: f64) -> Slots {
        self.rows[(k as usize).min(self.rows.len() - 1)].to_slots()
    }
    fn actuate(&mut self, _k: u64, _t: f64, _h: f64, _omega: [f64; MOTORS]) {}
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn trace_csv_replays_with_differenced_velocities() {
        let d = std::env::temp_dir().join(format!("esc-replay-{}", std::process::id()));
        std::fs::create_dir_all(&d).unwrap();
        let mut s = String::from("t,x,z,theta,x_d,z_d,F,M,omega1,omega2\n");
        for k in 0..5 {
            let t = k as f64 * 1e-3;
            s.push_str(&format!("{t},{},{},{},0,0,0,0,0,0\n", 2.0 * t, -t, 0.5 * t * t / 1e-3));
        }
        std::fs::write(d.join("trace.csv"), s).unwrap();
        let r = ReplaySource::load(&d, 1e-3).unwrap();
        assert!(r.differenced);
        assert_eq!(r.rows().len(), 5);
        for s in r.rows() {
            assert!((s.xdot - 2.0).abs() < 1e-9 && (s.zdot + 1.0).abs() < 1e-9, "{s:?}");
        }
        // θ = 500 t²: central difference at t = 2 ms is exact, 1000·t = 2.
        assert!((r.rows()[2].thetadot - 2.0).abs() < 1e-9);
        let mut src = r.clone();
        assert_eq!(src.ticks(), Some(5));
        assert_eq!(src.sample(9, 0.0), r.rows()[4].to_slots());

        // A richer file wins, velocities taken as recorded.
        std::fs::write(d.join("samples.csv"), "t,x,z,theta,xdot,zdot,thetadot\n0,1,2,3,4,5,6\n0.001,1,2,3,4,5,6\n")
            .unwrap();
        let r = ReplaySource::load(&d, 1e-3).unwrap();
        assert!(!r.differenced);
        assert_eq!(r.rows()[1], State { x: 1.0, z: 2.0, theta: 3.0, xdot: 4.0, zdot: 5.0, thetadot: 6.0 });
        // The wrong h is refused naming the line.
        let e = ReplaySource::load(&d, 2e-3).unwrap_err().to_string();
        assert!(e.contains("line 3") && e.contains("sim.h"), "{e}");
        std::fs::write(d.join("samples.csv"), "t,x,theta\n0,1,2\n").unwrap();
        let e = ReplaySource::load(&d, 1e-3).unwrap_err().to_string();
        assert!(e.contains("`z`"), "{e}");

        // The plant's own records win over both: the exact samples, velocities included.
        let mut recs = vec![PlantRecord::default(); 3];
        for (k, r) in recs.iter_mut().enumerate() {
            r.sample.header.tick = k as u64;
            r.sample.state[common::wire::slot::POS] = k as f64;
            r.sample.state[common::wire::slot::THETADOT] = 0.1 * k as f64;
        }
        runtime::record::write(&d.join("plant_record.bin"), &recs).unwrap();
        let r = ReplaySource::load(&d, 1e-3).unwrap();
        assert!(!r.differenced && r.file.ends_with("plant_record.bin"));
        assert_eq!(r.rows().len(), 3);
        assert_eq!(r.rows()[2], recs[2].sample.state());
        recs[1].sample.header.tick = 7;
        runtime::record::write(&d.join("plant_record.bin"), &recs).unwrap();
        let e = ReplaySource::load(&d, 1e-3).unwrap_err().to_string();
        assert!(e.contains("record 1") && e.contains("tick 7"), "{e}");
        let _ = std::fs::remove_dir_all(&d);
    }
}
