//! Sweeps that outgrow one machine: the flights of `quadstep sim` in parallel threads
//! (`--jobs J`), one slice of them (`--shard i/n`, for a batch scheduler's array job), and
//! `quadstep merge DIR…`, which puts the slices back into the table of one run.
//!
//! A sweep is a fixed list of flights: controllers × variants × seeds, in that order (the order
//! `sim` has always flown them). Flight j belongs to shard j mod n. Every flight is deterministic
//! (its seed is in its config), so where and when it runs changes nothing: the merged metrics are
//! the single run's, bit for bit, and so is the table built from them.

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};

use common::config::{Config, ControllerKind};
use common::metrics::FlightMetrics;
use serde::{Deserialize, Serialize};

use crate::sim::Keep;

/// The format tag of a shard file.
pub const SHARD_FORMAT: &str = "quadstep-sweep-shard/1";
/// The file a shard writes into its `--out` folder.
pub const SHARD_FILE: &str = "shard.json";
/// Most worker threads of `--jobs`.
pub const MAX_JOBS: usize = 256;

/// A bad sweep argument or a set of shards that do not make one run.
#[derive(Debug, thiserror::Error)]
pub enum SweepError {
    /// `--jobs` out of range.
    #[error("--jobs {0}: allowed range is 1 to {MAX_JOBS}")]
    Jobs(usize),
    /// `--shard` not of the form i/n with 0 ≤ i < n.
    #[error("--shard {0}: expected i/n with integers 0 <= i < n (e.g. 0/4 … 3/4)")]
    Shard(String),
    /// A flight's config is refused.
    #[error(transparent)]
    Config(#[from] common::ConfigError),
    /// A shard file cannot be read or written.
    #[error("{}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// What failed.
        #[source]
        source: std::io::Error,
    },
    /// A shard file is not one.
    #[error("{}: not a quadstep sweep shard ({why})", path.display())]
    NotAShard {
        /// The file.
        path: PathBuf,
        /// Why.
        why: String,
    },
    /// Shards of different sweeps.
    #[error("{}: another sweep than {} ({what} differs)", path.display(), first.display())]
    Mismatch {
        /// The shard that differs.
        path: PathBuf,
        /// The first shard.
        first: PathBuf,
        /// What differs.
        what: &'static str,
    },
    /// A shard missing or given twice.
    #[error("shards: {0}")]
    Incomplete(String),
}

/// One slice of a sweep: flights j with j mod `count` == `index`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct Shard {
    /// This slice, 0 ≤ index < count.
    pub index: u32,
    /// How many slices.
    pub count: u32,
}

impl Shard {
    /// The whole sweep.
    pub const ALL: Shard = Shard { index: 0, count: 1 };

    /// Parses `i/n`.
    pub fn parse(s: &str) -> Result<Self, SweepError> {
        let bad = || SweepError::Shard(s.to_string());
        let (i, n) = s.split_once('/').ok_or_else(bad)?;
        let (index, count) = (i.trim().parse::<u32>().map_err(|_| bad())?, n.trim().parse::<u32>().map_err(|_| bad())?);
        if count == 0 || index >= count {
            return Err(bad());
        }
        Ok(Self { index, count })
    }

    fn has(&self, j: usize) -> bool {
        j % self.count as usize == self.index as usize
    }
}

/// Checks `--jobs`.
pub fn check_jobs(jobs: usize) -> Result<usize, SweepError> {
    if (1..=MAX_JOBS).contains(&jobs) {
        Ok(jobs)
    } else {
        Err(SweepError::Jobs(jobs))
    }
}

/// The flights of a sweep: `kinds` × `variants` × `seeds` seeds from each variant's own seed.
#[derive(Debug, Clone)]
pub struct Plan {
    /// The controllers, in table order.
    pub kinds: Vec<ControllerKind>,
    /// The configs flown for each controller (the base, or the base and each variant beyond the paper).
    pub variants: Vec<Config>,
    /// Seeds per controller and variant.
    pub seeds: u32,
}

impl Plan {
    /// How many flights.
    pub fn len(&self) -> usize {
        self.kinds.len() * self.variants.len() * self.seeds as usize
    }

    /// Whether there is no flight.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Flight j: its controller and config (seed set).
    pub fn flight(&self, j: usize) -> (ControllerKind, Config) {
        let s = self.seeds as usize;
        let (kv, i) = (j / s, j % s);
        let (k, v) = (kv / self.variants.len(), kv % self.variants.len());
        let mut c = self.variants[v].clone();
        c.sim.seed = self.variants[v].sim.seed.wrapping_add(i as u64);
        (self.kinds[k], c)
    }

    /// Flies the flights of `shard` on `jobs` threads; returns (flight index, metrics) in index order.
    pub fn fly(&self, shard: Shard, jobs: usize) -> Result<Vec<(usize, FlightMetrics)>, SweepError> {
        let mine: Vec<usize> = (0..self.len()).filter(|&j| shard.has(j)).collect();
        let next = AtomicUsize::new(0);
        let (tx, rx) = std::sync::mpsc::channel();
        std::thread::scope(|s| {
            for _ in 0..jobs.min(mine.len()).max(1) {
                let (tx, next, mine) = (tx.clone(), &next, &mine);
                s.spawn(move || loop {
                    let n = next.fetch_add(1, Ordering::Relaxed);
                    let Some(&j) = mine.get(n) else { break };
                    let (kind, cfg) = self.flight(j);
                    let r = crate::sim::fly(&cfg, kind, Keep::Nothing).map(|f| (j, f.metrics));
                    if tx.send(r).is_err() {
                        break;
                    }
                });
            }
        });
        drop(tx);
        let mut out = rx.into_iter().collect::<Result<Vec<_>, _>>()?;
        out.sort_by_key(|(j, _)| *j);
        Ok(out)
    }

    /// The summary rows, in table order, from every flight's metrics in index order.
    pub fn rows(&self, all: &[FlightMetrics]) -> Vec<crate::report::SeedSummary> {
        let s = self.seeds as usize;
        let mut rows = Vec::new();
        for (k, &kind) in self.kinds.iter().enumerate() {
            for (v, variant) in self.variants.iter().enumerate() {
                let at = (k * self.variants.len() + v) * s;
                rows.push(crate::report::SeedSummary::new(kind, &all[at..at + s]).labelled(variant));
            }
        }
        rows
    }
}

/// What a shard writes: enough to check that shards belong together and to rebuild the table.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct ShardFile {
    /// [`SHARD_FORMAT`].
    pub format: String,
    /// The base config, as TOML (every field written out).
    pub config: String,
    /// The controllers, by name, in table order.
    pub controllers: Vec<String>,
    /// Whether the variants beyond the paper were flown (`--beyond`).
    pub beyond: bool,
    /// Seeds per controller and variant.
    pub seeds: u32,
    /// Flights in the whole sweep.
    pub flights_total: usize,
    /// This slice.
    pub shard: Shard,
    /// This slice's flights: (flight index, metrics).
    pub flights: Vec<(usize, FlightMetrics)>,
}

impl ShardFile {
    /// Writes `DIR/shard.json`.
    pub fn write(&self, dir: &Path) -> Result<PathBuf, SweepError> {
        let path = dir.join(SHARD_FILE);
        let io = |source| SweepError::Io { path: path.clone(), source };
        std::fs::create_dir_all(dir).map_err(io)?;
        let text = serde_json::to_string_pretty(self).map_err(|e| io(std::io::Error::other(e)))?;
        std::fs::write(&path, text).map_err(io)?;
        Ok(path)
    }

    /// Reads `DIR/shard.json` (or the file itself).
    pub fn read(p: &Path) -> Result<(PathBuf, Self), SweepError> {
        let path = if p.is_dir() { p.join(SHARD_FILE) } else { p.to_path_buf() };
        let text = std::fs::read_to_string(&path).map_err(|source| SweepError::Io { path: path.clone(), source })?;
        let f: ShardFile = serde_json::from_str(&text)
            .map_err(|e| SweepError::NotAShard { path: path.clone(), why: e.to_string() })?;
        if f.format != SHARD_FORMAT {
            return Err(SweepError::NotAShard {
                path,
                why: format!("format `{}`, expected `{SHARD_FORMAT}`", f.format),
            });
        }
        Ok((path, f))
    }
}

/// The shards of one sweep put back together: the base config, the controllers, whether beyond,
/// the seeds, and every flight's metrics in index order.
#[derive(Debug, Clone)]
pub struct Merged {
    /// The base config.
    pub base: Config,
    /// The controllers.
    pub kinds: Vec<ControllerKind>,
    /// `--beyond`.
    pub beyond: bool,
    /// Seeds per controller and variant.
    pub seeds: u32,
    /// Every flight's metrics, flight index order.
    pub metrics: Vec<FlightMetrics>,
}

/// Merges shard files (folders or files): all from one sweep, every slice exactly once.
pub fn merge(paths: &[PathBuf]) -> Result<Merged, SweepError> {
    let mut shards = paths.iter().map(|p| ShardFile::read(p)).collect::<Result<Vec<_>, _>>()?;
    let Some((first_path, first)) = shards.first().cloned() else {
        return Err(SweepError::Incomplete("no shard given".into()));
    };
    let n = first.shard.count;
    // Each controller flies each seed once per variant (1, or the beyond-the-paper set): a total that
    // is no whole multiple, or more shards than flights, is not a sweep (and is refused before
    // anything is allocated for it).
    let per_variant = first.controllers.len() * first.seeds as usize;
    let whole = per_variant > 0
        && first.flights_total % per_variant == 0
        && (first.beyond || first.flights_total == per_variant)
        && first.flights_total / per_variant <= 64
        && n as usize <= first.flights_total.max(1);
    if n == 0 || first.seeds == 0 || first.controllers.is_empty() || !whole {
        return Err(SweepError::NotAShard {
            path: first_path.clone(),
            why: format!(
                "{} flight(s) of {} controller(s) × {} seed(s) in {n} shard(s): not a sweep (each at least 1, the flights a whole number of variants of controllers × seeds, no more shards than flights)",
                first.flights_total,
                first.controllers.len(),
                first.seeds
            ),
        });
    }
    let mut seen = vec![false; n as usize];
    let mut metrics: Vec<Option<FlightMetrics>> = vec![None; first.flights_total];
    for (path, s) in shards.drain(..) {
        let differs = |what| SweepError::Mismatch { path: path.clone(), first: first_path.clone(), what };
        if s.config != first.config {
            return Err(differs("the config"));
        }
        if s.controllers != first.controllers || s.beyond != first.beyond {
            return Err(differs("the controllers or variants"));
        }
        if s.seeds != first.seeds || s.flights_total != first.flights_total {
            return Err(differs("the seeds"));
        }
        if s.shard.count != n {
            return Err(differs("the shard count"));
        }
        let i = s.shard.index as usize;
        if i >= seen.len() {
            return Err(SweepError::NotAShard {
                path: path.clone(),
                why: format!("shard {i}/{n}: its index is not below its count"),
            });
        }
        if std::mem::replace(&mut seen[i], true) {
            return Err(SweepError::Incomplete(format!("shard {}/{n} given twice ({})", i, path.display())));
        }
        for (j, m) in s.flights {
            if j >= metrics.len() || j % n as usize != i {
                return Err(SweepError::NotAShard {
                    path: path.clone(),
                    why: format!("flight {j} is not of shard {i}/{n}"),
                });
            }
            metrics[j] = Some(m);
        }
    }
    let missing: Vec<String> = seen.iter().enumerate().filter(|(_, s)| !**s).map(|(i, _)| format!("{i}/{n}")).collect();
    if !missing.is_empty() {
        return Err(SweepError::Incomplete(format!("missing {}", missing.join(", "))));
    }
    let metrics = metrics
        .into_iter()
        .enumerate()
        .map(|(j, m)| m.ok_or_else(|| SweepError::Incomplete(format!("flight {j} missing from its shard"))))
        .collect::<Result<Vec<_>, _>>()?;
    let base = Config::from_toml_str(&first.config)?;
    let kinds = first
        .controllers
        .iter()
        .map(|name| {
            ControllerKind::ALL
                .into_iter()
                .find(|k| k.name() == name)
                .ok_or_else(|| SweepError::NotAShard { path: first_path.clone(), why: format!("controller `{name}`") })
        })
        .collect::<Result<Vec<_>, _>>()?;
    Ok(Merged { base, kinds, beyond: first.beyond, seeds: first.seeds, metrics })
}
