//! `quadstep replay DIR`: feeds the samples the controller recorded to the
//! recorded controller in-process and checks that every command comes out bit
//! for bit the same; reports the first divergent tick if not. This is how a
//! user debugs a run that happened against a real ESC bridge. A quad's run (`sim.vehicle =
//! "quad"`) is replayed through the quad's law.

use std::path::Path;

use anyhow::Result;
use common::Config;
use ctrl_proc::AnyController;
use runtime::controller_loop::{Respond, Responder};
use runtime::record::CtrlRecord;
use serde::Serialize;

/// The first command that came out different.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct Divergence {
    /// Index in the record.
    pub index: usize,
    /// Tick of that sample.
    pub tick: u64,
    /// The first field that differs.
    pub field: &'static str,
    /// Recorded value.
    pub recorded: f64,
    /// Replayed value.
    pub replayed: f64,
}

/// Result of a replay.
#[derive(Debug, Clone, Serialize)]
pub struct ReplayReport {
    /// Controller replayed.
    pub controller: &'static str,
    /// Commands compared.
    pub commands: usize,
    /// Whether all were identical to the bit.
    pub identical: bool,
    /// The first divergence, if any.
    pub first_divergence: Option<Divergence>,
}

/// A run folder that cannot be replayed: a file of it missing or not what it should be (exit 2,
/// as a bad argument).
#[derive(Debug, thiserror::Error)]
pub enum ReplayError {
    /// A file of the folder could not be read as what it should hold.
    #[error("{}: {why}", path.display())]
    File {
        /// The file.
        path: std::path::PathBuf,
        /// What is wrong with it.
        why: String,
    },
}

/// Replays a run folder (`config.toml` and `ctrl_record.bin`).
pub fn replay(dir: &Path) -> Result<ReplayReport> {
    let cfg = Config::load(Some(&dir.join("config.toml")), &[])?;
    let bad = |path: std::path::PathBuf, why: String| ReplayError::File { path, why };
    // The vehicle the controller flew, as the plant described it on the wire (a controller run by
    // hand keeps its own config.toml, not the plant's); older folders have only the config.
    let vehicle = dir.join("vehicle.bin");
    let cfg = match runtime::record::read::<common::wire::VehicleInfo>(&vehicle) {
        Ok(v) if v.len() == 1 => cfg.flying(&v[0])?.0,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => cfg,
        Ok(v) => return Err(bad(vehicle, format!("holds {} vehicle descriptions, not one", v.len())).into()),
        Err(e) => return Err(bad(vehicle, format!("not the vehicle description of a run ({e})")).into()),
    };
    let file = dir.join("ctrl_record.bin");
    let recs: Vec<CtrlRecord> = runtime::record::read(&file).map_err(|e| match e.kind() {
        std::io::ErrorKind::NotFound => {
            bad(file.clone(), "missing: replay takes the folder of a run whose controller kept its records".into())
        }
        _ => bad(file.clone(), format!("not the controller's records of a run ({e})")),
    })?;
    if recs.is_empty() {
        return Err(bad(file, "holds no record: nothing to replay".into()).into());
    }
    // The per-sample step of the controller loop itself, as the controller process ran it.
    let quad = cfg.sim.vehicle == common::vehicle::Kind::Quad;
    let mut resp: Box<dyn FnMut(&common::wire::Sample) -> common::wire::Command> = if quad {
        let mut q = ctrl_proc::quad::QuadResponder::new(ctrl_proc::quad::from_config(&cfg)?, cfg.sim.h);
        Box::new(move |s| q.respond(s, 0, || 0).0)
    } else {
        let mut p = Responder::new(AnyController::from_config(&cfg)?);
        Box::new(move |s| p.respond(s, 0, || 0).0)
    };
    for (i, r) in recs.iter().enumerate() {
        let k = r.sample.header.tick;
        let c = resp(&r.sample);
        let sat = |c: &common::wire::Command| f64::from(c.header.flags & common::wire::FLAG_SATURATED);
        let (a, b) = (&r.command, &c);
        let pairs: Vec<(&'static str, f64, f64)> = if quad {
            vec![
                ("omega1", a.omega[0], b.omega[0]),
                ("omega2", a.omega[1], b.omega[1]),
                ("omega3", a.omega[2], b.omega[2]),
                ("omega4", a.omega[3], b.omega[3]),
                ("f", a.f, b.f),
                ("mx", a.torque[0], b.torque[0]),
                ("my", a.torque[1], b.torque[1]),
                ("mz", a.torque[2], b.torque[2]),
                ("x_d", a.p_d[0], b.p_d[0]),
                ("y_d", a.p_d[1], b.p_d[1]),
                ("z_d", a.p_d[2], b.p_d[2]),
                ("saturated", sat(a), sat(b)),
            ]
        } else {
            vec![
                ("omega1", a.omega[0], b.omega[0]),
                ("omega2", a.omega[1], b.omega[1]),
                ("f", a.f, b.f),
                ("m", a.torque[1], b.torque[1]),
                ("phi1", a.aux[0], b.aux[0]),
                ("phi2", a.aux[1], b.aux[1]),
                ("z1", a.aux[2], b.aux[2]),
                ("z2", a.aux[3], b.aux[3]),
                ("x_d", a.p_d[0], b.p_d[0]),
                ("z_d", a.p_d[2], b.p_d[2]),
                ("saturated", sat(a), sat(b)),
            ]
        };
        if r.command.header.tick != k {
            return Ok(ReplayReport {
                controller: cfg.controller.kind.name(),
                commands: i,
                identical: false,
                first_divergence: Some(Divergence {
                    index: i,
                    tick: k,
                    field: "tick",
                    recorded: r.command.header.tick as f64,
                    replayed: k as f64,
                }),
            });
        }
        if let Some(&(field, recorded, replayed)) = pairs.iter().find(|(_, a, b)| a.to_bits() != b.to_bits()) {
            return Ok(ReplayReport {
                controller: cfg.controller.kind.name(),
                commands: i,
                identical: false,
                first_divergence: Some(Divergence { index: i, tick: k, field, recorded, replayed }),
            });
        }
    }
    Ok(ReplayReport {
        controller: cfg.controller.kind.name(),
        commands: recs.len(),
        identical: true,
        first_divergence: None,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A folder that cannot be replayed says which file and what is wrong with it, as a bad
    /// argument (never a pass with nothing checked).
    #[test]
    fn a_folder_that_cannot_be_replayed_names_the_file_and_why() {
        let dir = std::env::temp_dir().join(format!("quadstep-replay-bad-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        std::fs::write(dir.join("config.toml"), Config::default().to_toml()).unwrap();
        let why = |dir: &Path| {
            let e = replay(dir).unwrap_err();
            assert!(e.downcast_ref::<ReplayError>().is_some(), "{e}");
            e.to_string()
        };
        let e = why(&dir);
        assert!(e.contains("ctrl_record.bin") && e.contains("missing"), "{e}");
        runtime::record::write::<CtrlRecord>(&dir.join("ctrl_record.bin"), &[]).unwrap();
        let e = why(&dir);
        assert!(e.contains("holds no record"), "{e}");
        std::fs::write(dir.join("ctrl_record.bin"), b"QSREC1").unwrap();
        let e = why(&dir);
        assert!(e.contains("shorter than a record file's 24-byte header"), "{e}");
        assert_eq!(e.matches("ctrl_record.bin").count(), 1, "the file named once: {e}");
        std::fs::write(dir.join("vehicle.bin"), b"not a vehicle").unwrap();
        let e = why(&dir);
        assert!(e.contains("vehicle.bin") && e.contains("not the vehicle description"), "{e}");
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
