//! `quadstep replay DIR`: feeds the samples the controller recorded to the
//! recorded controller in-process and checks that every command comes out bit
//! for bit the same; reports the first divergent tick if not. This is how a
//! user debugs a run that happened against a real ESC bridge.

use std::path::Path;

use anyhow::{Context, Result};
use common::Config;
use ctrl_proc::AnyController;
use runtime::controller_loop::Responder;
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

/// Replays a run folder (`config.toml` and `ctrl_record.bin`).
pub fn replay(dir: &Path) -> Result<ReplayReport> {
    let cfg = Config::load(Some(&dir.join("config.toml")), &[])?;
    let recs: Vec<CtrlRecord> = runtime::record::read(&dir.join("ctrl_record.bin"))
        .with_context(|| format!("reading {}", dir.join("ctrl_record.bin").display()))?;
    // The per-sample step of the controller loop itself, as the controller process ran it.
    let mut resp = Responder::new(AnyController::from_config(&cfg)?);
    for (i, r) in recs.iter().enumerate() {
        let k = r.sample.header.tick;
        let (c, _) = resp.answer(&r.sample, 0, || 0);
        let sat = |c: &common::wire::Command| f64::from(c.header.flags & common::wire::FLAG_SATURATED);
        let pairs = [
            ("omega1", r.command.omega[0], c.omega[0]),
            ("omega2", r.command.omega[1], c.omega[1]),
            ("f", r.command.f, c.f),
            ("m", r.command.torque[1], c.torque[1]),
            ("phi1", r.command.aux[0], c.aux[0]),
            ("phi2", r.command.aux[1], c.aux[1]),
            ("z1", r.command.aux[2], c.aux[2]),
            ("z2", r.command.aux[3], c.aux[3]),
            ("x_d", r.command.p_d[0], c.p_d[0]),
            ("z_d", r.command.p_d[2], c.p_d[2]),
            ("saturated", sat(&r.command), sat(&c)),
        ];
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
