//! Reports of flights: the Table 3 analogue as text and JSON.

use common::config::{AllocationPolicy, Config, ControllerKind, ObserverKind};
use common::metrics::{Divergence, FlightMetrics, Stats};
use common::paper::{TABLE3_RMSE_X, TABLE3_RMSE_Z};
use serde::Serialize;

/// The metrics of one controller over several seeds.
#[derive(Debug, Clone, Serialize)]
pub struct SeedSummary {
    /// Controller name.
    pub controller: &'static str,
    /// What the flights changed beyond the paper (`+kf`, `+kf+ff`, `+aw`, see [`variant_label`]);
    /// empty for the paper's observer and allocation.
    #[serde(skip_serializing_if = "String::is_empty")]
    pub variant: String,
    /// Number of seeds flown.
    pub seeds: usize,
    /// Mean x-RMSE (m).
    pub rmse_x: f64,
    /// Mean z-RMSE (m).
    pub rmse_z: f64,
    /// Mean share of ticks with a rotor at a speed limit.
    pub saturation_share: f64,
    /// Mean torque roughness (N·m/s).
    pub torque_roughness: f64,
    /// Mean max |θ| (degrees).
    pub max_abs_theta_deg: f64,
    /// True when any seed diverged.
    pub diverged: bool,
    /// How many seeds diverged.
    pub diverged_seeds: usize,
    /// The paper's Table 3 x-RMSE of this controller (m); null for your controller (`--controller-cmd`).
    pub paper_rmse_x: Option<f64>,
    /// The paper's Table 3 z-RMSE (m); null for your controller.
    pub paper_rmse_z: Option<f64>,
    /// Mean, std, min, max of each metric.
    pub stats: SummaryStats,
    /// Per-seed metrics, in seed order.
    pub per_seed: Vec<FlightMetrics>,
}

/// Statistics of each metric over seeds.
#[derive(Debug, Clone, Serialize)]
pub struct SummaryStats {
    /// x-RMSE.
    pub rmse_x: Stats,
    /// z-RMSE.
    pub rmse_z: Stats,
    /// Saturation share.
    pub saturation_share: Stats,
    /// Torque roughness.
    pub torque_roughness: Stats,
    /// max |θ| in degrees.
    pub max_abs_theta_deg: Stats,
}

impl SeedSummary {
    /// Summarises the flights of one of quadstep's controllers, the paper's values beside them.
    pub fn new(kind: ControllerKind, flights: &[FlightMetrics]) -> Self {
        let i = kind.table3_index();
        Self::of(kind.name(), Some((TABLE3_RMSE_X[i], TABLE3_RMSE_Z[i])), flights)
    }

    /// Summarises the flights of your controller (`--controller-cmd`), row `yours`: no paper values.
    pub fn yours(flights: &[FlightMetrics]) -> Self {
        Self::of("yours", None, flights)
    }

    /// Summarises the quad's flights of law `name` (AIBC-6, CPID-6): the paper has no values.
    pub fn quad(name: &'static str, flights: &[FlightMetrics]) -> Self {
        Self::of(name, None, flights)
    }

    /// Summarises the flights of the controller `name`, with the paper's (x, z) RMSE if it has them.
    fn of(name: &'static str, paper: Option<(f64, f64)>, flights: &[FlightMetrics]) -> Self {
        let col = |f: fn(&FlightMetrics) -> f64| Stats::of(&flights.iter().map(f).collect::<Vec<_>>());
        let stats = SummaryStats {
            rmse_x: col(|m| m.rmse_x),
            rmse_z: col(|m| m.rmse_z),
            saturation_share: col(|m| m.saturation_share),
            torque_roughness: col(|m| m.torque_roughness),
            max_abs_theta_deg: col(|m| m.max_abs_theta_deg),
        };
        let diverged_seeds = flights.iter().filter(|m| m.diverged.is_some()).count();
        Self {
            controller: name,
            variant: String::new(),
            seeds: flights.len(),
            rmse_x: stats.rmse_x.mean,
            rmse_z: stats.rmse_z.mean,
            saturation_share: stats.saturation_share.mean,
            torque_roughness: stats.torque_roughness.mean,
            max_abs_theta_deg: stats.max_abs_theta_deg.mean,
            diverged: diverged_seeds > 0,
            diverged_seeds,
            paper_rmse_x: paper.map(|p| p.0),
            paper_rmse_z: paper.map(|p| p.1),
            stats,
            per_seed: flights.to_vec(),
        }
    }
}

/// The beyond-the-paper settings of a config as a row label: `+kf` for the Kalman observer
/// (`+kf+ff` with its disturbance feedforward), `+aw` for the anti-windup allocation; empty for
/// the paper's settings.
pub fn variant_label(cfg: &Config) -> String {
    let mut s = String::new();
    if cfg.controller.observer == ObserverKind::Kalman {
        s.push_str(if cfg.controller.kalman.compensate { "+kf+ff" } else { "+kf" });
    }
    if cfg.actuator.allocation == AllocationPolicy::AntiWindup {
        s.push_str("+aw");
    }
    s
}

impl SeedSummary {
    /// The same summary labelled with the variant of `cfg` (see [`variant_label`]).
    pub fn labelled(mut self, cfg: &Config) -> Self {
        self.variant = variant_label(cfg);
        self
    }

    /// Controller name and variant, as the table's first column shows them.
    pub fn label(&self) -> String {
        format!("{}{}", self.controller, self.variant)
    }
}

fn stat_cell(s: &Stats, n: usize, digits: usize) -> String {
    if n > 1 {
        format!("{:.d$} ± {:.d$} [{:.d$}, {:.d$}]", s.mean, s.std, s.min, s.max, d = digits)
    } else {
        format!("{:.d$}", s.mean, d = digits)
    }
}

/// A paper value to 4 decimals, `-` where the paper has none (your controller).
pub fn paper_cell(v: Option<f64>) -> String {
    v.map_or("-".to_string(), |v| format!("{v:.4}"))
}

/// The Table 3 analogue as a text table, the paper's numbers beside ours.
pub fn table3_text(rows: &[SeedSummary], h: f64) -> String {
    let mut out = String::new();
    let n = rows.first().map_or(1, |r| r.seeds);
    // The first column fits the longest label (6 wide for the paper's rows, as it always was).
    let w = rows.iter().map(|r| r.label().chars().count()).max().unwrap_or(0).max(6);
    out.push_str(&format!(
        "{:<w$} {:>10} {:>10}  {:<34} {:<34} {:<26} {:<30} {:<24} {}\n",
        "ctrl",
        "paper x",
        "paper z",
        "rmse_x [m]",
        "rmse_z [m]",
        "rotor saturation share",
        "torque roughness [N·m/s]",
        "max |θ| [deg]",
        "diverged"
    ));
    for r in rows {
        let div = if r.diverged_seeds == 0 {
            "no".to_string()
        } else {
            let first = r.per_seed.iter().find(|m| m.diverged.is_some());
            let why = match first.and_then(|m| m.diverged) {
                Some(Divergence::AltitudeError) => "|z − z_d| > 1 m",
                Some(Divergence::NonFinite) => "non-finite state",
                Some(Divergence::PositionError) => "|x − x_d| or |y − y_d| > 1 m",
                None => "",
            };
            let at = first.and_then(|m| m.diverged_at_tick).map_or(0.0, |k| k as f64 * h);
            format!("{}/{} seeds (first: {why} at t = {at:.3} s; metrics up to there)", r.diverged_seeds, r.seeds)
        };
        out.push_str(&format!(
            "{:<w$} {:>10} {:>10}  {:<34} {:<34} {:<26} {:<30} {:<24} {}\n",
            r.label(),
            paper_cell(r.paper_rmse_x),
            paper_cell(r.paper_rmse_z),
            stat_cell(&r.stats.rmse_x, n, 5),
            stat_cell(&r.stats.rmse_z, n, 5),
            stat_cell(&r.stats.saturation_share, n, 4),
            stat_cell(&r.stats.torque_roughness, n, 2),
            stat_cell(&r.stats.max_abs_theta_deg, n, 2),
            div
        ));
    }
    out
}
