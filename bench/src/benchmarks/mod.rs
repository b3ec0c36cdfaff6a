//! `quadstep bench`: every transport variant of the lockstep tick in one invocation, with
//! the same message sizes and pinning (plant side on core 0, controller or echo on core 1),
//! one table, `bench.json` and one `.hgrm` per variant.
//!
//! Variants: `shm_limit` (a raw shared page, the physical limit), `iceoryx2_pingpong`
//! (the bare transport), `lockstep_spin`/`lockstep_block` (the real launcher at free pace;
//! `lockstep_spin_quad` the same with the 6-DoF quad),
//! `lockstep_uds`/`lockstep_udp` (the same tick over sockets), `lockstep_zenoh` and
//! `lockstep_zenoh_lowlatency` (the launcher over
//! Zenoh on loopback), and at the 1 kHz real-time
//! pace the plant's wake-up lateness, a cyclictest-style loop and the round trip.

pub mod bytes;
pub mod child;
pub mod iox;
pub mod micro;
pub mod netns;
pub mod shm;
pub mod sock;

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::{bail, Context, Result};
use clap::Args;
use common::config::{ControllerKind, Pace, RealtimeConfig, WaitStrategy};
use runtime::histogram::{LatencyHistogram, Percentiles};
use serde::{Deserialize, Serialize};
use serde_json::Value;

use crate::launcher::{fly, FlyOptions, FlyReport};

pub use iox::IoxEchoArgs;
pub use shm::ShmEchoArgs;
pub use sock::SockCtrlArgs;

/// The real-time variants run at most this many ticks (5 s at 1 kHz).
pub const REALTIME_TICKS_MAX: u64 = 5000;
/// Batches of 64 calls timed for the AIBC update and the RK4 step.
pub const CORE_BATCHES: usize = 10_000;

/// Arguments of `quadstep bench`.
#[derive(Debug, Clone, Args)]
pub struct BenchArgs {
    /// Ticks (round trips) per variant; the real-time variants run min(ticks, 5000).
    #[arg(long, default_value_t = 20_000)]
    pub ticks: u64,
    /// Output folder (default runs/bench-<UTC time>).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Print bench.json instead of the table.
    #[arg(long)]
    pub json: bool,
    /// Rounds: every variant once a round, in the same order, so that the VM's moods fall on all
    /// alike; each figure is the median of the rounds (1 to 50).
    #[arg(long, default_value_t = 3)]
    pub rounds: u32,
}

/// The real-time set-up of the free-running variants: pinned, mlockall, no SCHED_FIFO
/// (busy-spinning at SCHED_FIFO is throttled by the kernel; see docs/realtime.md).
/// The PM QoS request (`cpu_dma_latency`) is the default's: this process holds it through every
/// variant but `realtime_halt`, so that all run with idle cores polling, as the flights' own
/// processes ask (the request is the whole machine's: one holder sets it for all).
pub fn free_realtime() -> RealtimeConfig {
    RealtimeConfig { sched_fifo: false, ..RealtimeConfig::default() }
}

/// One variant's latency distribution.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Variant {
    /// Variant name.
    pub name: String,
    /// What is measured.
    pub what: String,
    /// Values recorded.
    pub count: u64,
    /// Median (ns).
    pub p50_ns: u64,
    /// 90th percentile (ns).
    pub p90_ns: u64,
    /// 99th percentile (ns).
    pub p99_ns: u64,
    /// 99.9th percentile (ns).
    pub p999_ns: u64,
    /// Maximum (ns).
    pub max_ns: u64,
    /// p50 / shm_limit's p50.
    pub p50_vs_shm_limit: Option<f64>,
    /// p99 / shm_limit's p99.
    pub p99_vs_shm_limit: Option<f64>,
    /// p50 / lockstep_spin's p50.
    pub p50_vs_lockstep_spin: Option<f64>,
    /// p99 / lockstep_spin's p99.
    pub p99_vs_lockstep_spin: Option<f64>,
    /// The histogram file (in the output folder): of the round whose p50 is the median.
    pub hgrm: String,
    /// Allocations in the measuring side's loop (iceoryx2 0.10 makes one per loan; the
    /// lockstep plants count from tick 100 on).
    pub allocations_in_loop: Option<u64>,
}

/// Ticks per second of the free-running loops.
#[derive(Debug, Clone, Copy, Serialize, Deserialize)]
pub struct Throughput {
    /// `bench::sim::fly`, one process.
    pub in_process: f64,
    /// `quadstep fly --pace free --wait spin`.
    pub iceoryx2_spin: f64,
    /// `quadstep fly --pace free --wait block`.
    pub iceoryx2_block: f64,
    /// The lockstep over a Unix datagram socket.
    pub uds: f64,
    /// The lockstep over UDP on 127.0.0.1.
    pub udp: f64,
}

/// p50, p99, p99.9 of a per-call time (ns).
#[derive(Debug, Clone, Copy, Serialize, Deserialize)]
pub struct CallTimes {
    /// Median.
    pub p50: u64,
    /// 99th percentile.
    pub p99: u64,
    /// 99.9th percentile.
    pub p999: u64,
}

impl From<Percentiles> for CallTimes {
    fn from(p: Percentiles) -> Self {
        Self { p50: p.p50, p99: p.p99, p999: p.p999 }
    }
}

/// One figure of each of the two lockstep processes (a peak RSS in KiB, a count of page faults).
#[derive(Debug, Clone, Copy, Default, Serialize, Deserialize)]
pub struct Sides {
    /// The plant.
    pub plant: Option<u64>,
    /// The controller.
    pub ctrl: Option<u64>,
}

/// One target and whether this run meets it.
#[derive(Debug, Clone, Serialize)]
pub struct Target {
    /// The target.
    pub target: &'static str,
    /// What was measured, in words.
    pub measured: String,
    /// Met in this run.
    pub met: bool,
}

/// `bench.json`.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct BenchReport {
    /// Ticks per free-running variant.
    pub ticks: u64,
    /// Ticks of the real-time variants.
    pub realtime_ticks: u64,
    /// The latency variants.
    pub variants: Vec<Variant>,
    /// Free-running ticks per second.
    pub throughput_ticks_per_s: Throughput,
    /// Free-running real-time factor (ticks·h / wall).
    pub realtime_factor: Throughput,
    /// AIBC update, ns per call.
    pub aibc_update_ns: CallTimes,
    /// RK4 step, ns per call.
    pub rk4_step_ns: CallTimes,
    /// The 6-DoF quad's AIBC-6 update, ns per call (measured beside the planar one).
    pub aibc6_update_ns: CallTimes,
    /// The 6-DoF quad's RK4 step, ns per call.
    pub quad_rk4_step_ns: CallTimes,
    /// The AIBC update timed one call at a time, back to back and once a real-time period at
    /// three waits (what the law costs at 1 kHz, and what keeping it hot buys).
    pub aibc_update_paced_ns: micro::PacedCalls,
    /// The controller's compute (sample received → command published) of the flights, p50 (ns).
    pub ctrl_compute_p50_ns: ComputeP50,
    /// Peak RSS of the lockstep_spin processes.
    pub peak_rss_kib: Sides,
    /// The same flight with every mapped page locked (`realtime.lock_on_fault = false`, as before
    /// MCL_ONFAULT): the baseline of `peak_rss_kib`.
    pub peak_rss_lock_all_kib: Sides,
    /// Peak RSS of the `realtime` flight's processes (the default flight: real time, deadline
    /// wait; its records stream to disk, so its memory does not grow with its ticks).
    #[serde(default)]
    pub peak_rss_realtime_kib: Sides,
    /// Page faults in the loops of the lockstep_spin processes after their first 100 ticks.
    pub page_faults_in_loop: Sides,
    /// Deadline misses of the real-time run.
    pub realtime_deadline_misses: u64,
    /// Deadline misses of the blocking real-time flight (plant spin, controller block).
    pub realtime_block_deadline_misses: u64,
    /// Deadline misses of the real-time flight over Zenoh on one host.
    pub realtime_zenoh_deadline_misses: u64,
    /// Deadline misses of the same flight with the controller in a network namespace of its own
    /// (a veth pair); `None` when the namespaces could not be made.
    #[serde(default)]
    pub realtime_zenoh_netns_deadline_misses: Option<u64>,
    /// Why the two-namespace flight was not flown (no CAP_NET_ADMIN, no `ip`), when it was not.
    #[serde(default)]
    pub realtime_zenoh_netns_skipped: Option<String>,
    /// The deadline flight with a busy loop on each core.
    pub realtime_load: LoadRun,
    /// Thread CPU time / wall time of the loops, `[plant, ctrl]`, per real-time flight.
    pub cpu_share: CpuShares,
    /// Whether the real-time run and the cyclic loop got SCHED_FIFO.
    pub realtime_sched_fifo: RtGrants,
    /// Whether the `realtime` flight's two processes held the PM QoS request (idle cores polling);
    /// when they could not, `realtime` and `realtime_halt` flew alike.
    #[serde(default)]
    pub realtime_cpu_dma_latency: bool,
    /// x-RMSE of the socket flights (m), to show the controller really flew.
    pub socket_rmse_x: [f64; 2],
    /// The targets (judged again on the medians, never read back).
    #[serde(skip_deserializing)]
    pub targets: Vec<Target>,
    /// The output folder.
    pub out: PathBuf,
    /// The host the figures were taken on (what `quadstep doctor` reads).
    pub host: crate::doctor::host::HostProfile,
}

/// The real-time flight under load, accounted.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct LoadRun {
    /// Ticks run.
    pub ticks: u64,
    /// Ticks without a fresh command (including the skipped).
    pub deadline_misses: u64,
    /// Ticks the plant skipped (its own lateness).
    pub skipped_ticks: u64,
    /// Ticks the plant was late for.
    pub plant_overruns: u64,
}

/// The controller's compute p50 (ns) at free pace and at real time.
#[derive(Debug, Clone, Copy, Serialize, Deserialize)]
pub struct ComputeP50 {
    /// `lockstep_spin` (free pace, both sides spinning).
    pub free_spin: u64,
    /// `realtime` (1 kHz, the deadline wait).
    pub realtime: u64,
    /// `realtime_halt` (the same, idle cores halting).
    pub realtime_halt: u64,
}

/// CPU shares `[plant, ctrl]` of the real-time flights.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct CpuShares {
    /// The deadline-wait flight (the default).
    pub deadline: [f64; 2],
    /// The same, idle cores halting (`realtime.cpu_dma_latency = false`).
    pub halt: [f64; 2],
    /// The blocking flight (plant spin, controller block).
    pub block: [f64; 2],
    /// The deadline flight under load.
    pub load: [f64; 2],
}

/// SCHED_FIFO grants of the real-time variants.
#[derive(Debug, Clone, Copy, Serialize, Deserialize)]
pub struct RtGrants {
    /// The plant of the real-time run.
    pub plant: bool,
    /// The cyclic loop.
    pub cyclic: bool,
}

/// `runs/bench-<UTC timestamp>`, the timestamp as `launcher::default_out_dir`.
pub fn default_out_dir() -> PathBuf {
    let d = crate::launcher::default_out_dir(ControllerKind::Aibc);
    let name = d.file_name().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default();
    let stamp = name.strip_suffix("-aibc").unwrap_or(&name);
    PathBuf::from(format!("runs/bench-{stamp}"))
}

fn check_exit(what: &str, r: &FlyReport) -> Result<()> {
    if r.plant_exit != Some(0) || r.ctrl_exit != Some(0) {
        let code = |c: Option<i32>| c.map_or("none (killed by a signal)".to_string(), |c| c.to_string());
        bail!(
            "{what}: plant exit {}, controller exit {} (see {})",
            code(r.plant_exit),
            code(r.ctrl_exit),
            r.out.display()
        );
    }
    Ok(())
}

fn copy_hgrm(from: &Path, to: &Path) -> Result<()> {
    std::fs::copy(from, to).with_context(|| format!("copying {} to {}", from.display(), to.display()))?;
    Ok(())
}

struct Measured {
    name: &'static str,
    what: &'static str,
    p: Percentiles,
    allocs: Option<u64>,
}

fn ratio(a: u64, b: u64) -> Option<f64> {
    (b > 0).then(|| a as f64 / b as f64)
}

/// The rounds of a bench and their medians: `bench.json`.
#[derive(Debug, Clone)]
pub struct BenchRun {
    /// Each figure the median of the rounds, the targets judged on it.
    pub median: BenchReport,
    /// `[min, max]` of each figure over the rounds, in the shape of the report.
    pub min_max: Value,
    /// Every round as it was measured (in `round-<k>/` with its histograms).
    pub rounds: Vec<BenchReport>,
}

impl BenchRun {
    /// `bench.json`: the median report, with `rounds`, `min_max` and `each_round` beside it.
    pub fn json(&self) -> Result<Value> {
        let mut v = serde_json::to_value(&self.median)?;
        v["rounds"] = Value::from(self.rounds.len());
        v["min_max"] = self.min_max.clone();
        v["each_round"] = serde_json::to_value(&self.rounds)?;
        Ok(v)
    }
}

/// Runs every variant `--rounds` times, round by round, and writes `bench.json` (the medians,
/// each round kept) and per variant the `.hgrm` of its median round into the output folder.
pub fn run(a: &BenchArgs) -> Result<BenchRun> {
    let config_error = |message: String| crate::launcher::ExitError { code: runtime::outcome::EXIT_CONFIG, message };
    if !(1..=100_000_000).contains(&a.ticks) {
        return Err(config_error(format!("--ticks {}: allowed range is 1 to 100000000", a.ticks)).into());
    }
    if !(1..=50).contains(&a.rounds) {
        return Err(config_error(format!("--rounds {}: allowed range is 1 to 50", a.rounds)).into());
    }
    let out = a.out.clone().unwrap_or_else(default_out_dir);
    std::fs::create_dir_all(&out).with_context(|| format!("creating {}", out.display()))?;
    runtime::signals::install();
    // This process is the plant side of the variants it runs itself: core 0, no SCHED_FIFO.
    let _ = runtime::realtime::setup(&free_realtime(), 0);
    let mut rounds = Vec::new();
    for k in 1..=a.rounds {
        rounds.push(run_round(a, k, &out.join(format!("round-{k}")))?);
        if runtime::signals::received().is_some() {
            bail!("stopped by a signal after round {k} of {}", a.rounds);
        }
    }
    let values = rounds.iter().map(serde_json::to_value).collect::<Result<Vec<_>, _>>()?;
    let mut figures: Vec<Value> = values.clone();
    for f in &mut figures {
        if let Some(o) = f.as_object_mut() {
            o.remove("host");
        }
    }
    let refs: Vec<&Value> = figures.iter().collect();
    let mut median_v = median_of(&refs);
    median_v["host"] = values[0]["host"].clone();
    let mut median: BenchReport = serde_json::from_value(median_v).context("the median report")?;
    median.out = out.clone();
    // Each variant's histogram: the round whose p50 is nearest the median p50.
    for (i, v) in median.variants.iter_mut().enumerate() {
        let nearest = (0..rounds.len())
            .min_by_key(|&r| rounds[r].variants.get(i).map_or(u64::MAX, |x| x.p50_ns.abs_diff(v.p50_ns)))
            .unwrap_or(0);
        copy_hgrm(&rounds[nearest].out.join(&rounds[nearest].variants[i].hgrm), &out.join(&v.hgrm))?;
    }
    median.targets = targets(&median, &rounds);
    let run = BenchRun { median, min_max: min_max_of(&refs), rounds };
    let text = serde_json::to_string_pretty(&run.json()?)?;
    std::fs::write(out.join("bench.json"), text)
        .with_context(|| format!("writing {}", out.join("bench.json").display()))?;
    Ok(run)
}

/// The median of each number over `vs` (objects key by key, arrays index by index; integers stay
/// integers, the mean of the two middle ones when the count is even); anything else the first's.
pub fn median_of(vs: &[&Value]) -> Value {
    // A non-finite f64 is written as null: the median of the rounds that have a number.
    let numbers: Vec<&Value> = vs.iter().copied().filter(|v| v.is_number()).collect();
    if !numbers.is_empty() && numbers.len() < vs.len() && vs.iter().all(|v| v.is_number() || v.is_null()) {
        return median_of(&numbers);
    }
    let Some(first) = vs.first() else { return Value::Null };
    match first {
        Value::Number(_) if vs.iter().all(|v| v.is_u64()) => {
            let mut x: Vec<u64> = vs.iter().filter_map(|v| v.as_u64()).collect();
            x.sort_unstable();
            let n = x.len();
            Value::from(if n % 2 == 1 {
                x[n / 2]
            } else {
                x[n / 2 - 1] / 2 + x[n / 2] / 2 + (x[n / 2 - 1] % 2 + x[n / 2] % 2) / 2
            })
        }
        Value::Number(_) if vs.iter().all(|v| v.is_number()) => {
            let mut x: Vec<f64> = vs.iter().filter_map(|v| v.as_f64()).collect();
            x.sort_by(f64::total_cmp);
            let n = x.len();
            Value::from(if n % 2 == 1 { x[n / 2] } else { (x[n / 2 - 1] + x[n / 2]) / 2.0 })
        }
        Value::Object(o) => Value::Object(
            o.keys()
                .map(|k| {
                    let each: Vec<&Value> = vs.iter().filter_map(|v| v.get(k)).collect();
                    let m = if each.len() == vs.len() { median_of(&each) } else { o[k].clone() };
                    (k.clone(), m)
                })
                .collect(),
        ),
        Value::Array(a) if vs.iter().all(|v| v.as_array().is_some_and(|b| b.len() == a.len())) => Value::Array(
            (0..a.len()).map(|i| median_of(&vs.iter().filter_map(|v| v.get(i)).collect::<Vec<_>>())).collect(),
        ),
        _ => (*first).clone(),
    }
}

/// `[min, max]` of each number over `vs`, in the shape of the first (other leaves left out).
pub fn min_max_of(vs: &[&Value]) -> Value {
    let Some(first) = vs.first() else { return Value::Null };
    match first {
        Value::Number(_) if vs.iter().all(|v| v.is_u64()) => {
            let x = vs.iter().filter_map(|v| v.as_u64());
            Value::from(vec![x.clone().min().unwrap_or(0), x.max().unwrap_or(0)])
        }
        Value::Number(_) => {
            let x: Vec<f64> = vs.iter().filter_map(|v| v.as_f64()).collect();
            Value::from(vec![
                x.iter().copied().fold(f64::INFINITY, f64::min),
                x.iter().copied().fold(f64::NEG_INFINITY, f64::max),
            ])
        }
        Value::Object(o) => Value::Object(
            o.keys()
                .filter_map(|k| {
                    let each: Vec<&Value> = vs.iter().filter_map(|v| v.get(k)).collect();
                    let m = min_max_of(&each);
                    (each.len() == vs.len() && !m.is_null()).then(|| (k.clone(), m))
                })
                .collect(),
        ),
        Value::Array(a) if vs.iter().all(|v| v.as_array().is_some_and(|b| b.len() == a.len())) => Value::Array(
            (0..a.len()).map(|i| min_max_of(&vs.iter().filter_map(|v| v.get(i)).collect::<Vec<_>>())).collect(),
        ),
        _ => Value::Null,
    }
}

/// One round: every variant once, into `out` (its own `bench.json`-shaped report and histograms).
fn run_round(a: &BenchArgs, round: u32, out: &Path) -> Result<BenchReport> {
    let ticks = a.ticks;
    let rt_ticks = ticks.min(REALTIME_TICKS_MAX);
    let out = out.to_path_buf();
    std::fs::create_dir_all(&out).with_context(|| format!("creating {}", out.display()))?;
    let hg = |name: &str| out.join(format!("{name}.hgrm"));
    let progress = |s: &str| {
        if !a.json {
            eprintln!("quadstep bench: round {round} of {}: {s}", a.rounds);
        }
    };
    let mut m: Vec<Measured> = Vec::new();
    let own = |m: &mut Vec<Measured>, name: &'static str, what: &'static str, h: &LatencyHistogram, allocs: u64| {
        h.write_hgrm(&hg(name)).with_context(|| format!("writing {}", hg(name).display()))?;
        m.push(Measured { name, what, p: h.percentiles(), allocs: Some(allocs) });
        Ok::<_, anyhow::Error>(())
    };

    progress("shm_limit");
    let (h, a) = shm::run(ticks)?;
    own(&mut m, "shm_limit", "raw shared page, AtomicU64 per direction, spin", &h, a)?;
    progress("iceoryx2_pingpong");
    let (h, a) = iox::run(ticks)?;
    own(&mut m, "iceoryx2_pingpong", "iceoryx2 Sample→Command echo, spin", &h, a)?;

    let fly_run = |name: &str, pace: Pace, wait: Option<WaitStrategy>, n: u64, sets: Vec<String>| {
        progress(name);
        let o = FlyOptions {
            pace: Some(pace),
            wait,
            ticks: Some(n),
            out: Some(out.join(name)),
            sets,
            ..Default::default()
        };
        // Unpinned while it runs, so that its processes can pin themselves to both cores.
        let r = child::with_all_cpus(|| fly(&o)).with_context(|| format!("{name}: quadstep fly"))?;
        check_exit(name, &r)?;
        Ok::<_, anyhow::Error>(r)
    };
    let no_fifo = || vec!["realtime.sched_fifo=false".to_string()];
    let spin = fly_run("lockstep_spin", Pace::Free, Some(WaitStrategy::Spin), ticks, no_fifo())?;
    // Its memory's baseline: the same flight with every mapped page locked, as before MCL_ONFAULT.
    let mut lock_all = no_fifo();
    lock_all.push("realtime.lock_on_fault=false".into());
    let lock_all = fly_run("memory_lock_all", Pace::Free, Some(WaitStrategy::Spin), ticks, lock_all)?;
    // The 6-DoF quad's tick (its RK4, AIBC-6 and the larger state) right beside the planar one.
    let mut quad_sets = no_fifo();
    quad_sets.push("sim.vehicle=quad".into());
    let quad = fly_run("lockstep_spin_quad", Pace::Free, Some(WaitStrategy::Spin), ticks, quad_sets)?;
    let block = fly_run("lockstep_block", Pace::Free, Some(WaitStrategy::Block), ticks, no_fifo())?;
    for (name, what, r) in [
        ("lockstep_spin", "full tick over iceoryx2, spin", &spin),
        ("lockstep_spin_quad", "the same, the 6-DoF quad flown by AIBC-6", &quad),
        ("lockstep_block", "full tick over iceoryx2, event wait", &block),
    ] {
        copy_hgrm(&r.out.join("round_trip.hgrm"), &hg(name))?;
        m.push(Measured { name, what, p: r.latency_ns.round_trip, allocs: Some(r.plant.allocations_in_loop) });
    }

    let cfg = crate::launcher::resolve_config(&FlyOptions {
        pace: Some(Pace::Free),
        ticks: Some(ticks),
        sets: no_fifo(),
        ..Default::default()
    })?;
    progress("lockstep_uds");
    let uds = sock::run(sock::Kind::Uds, &cfg, &out)?;
    own(&mut m, "lockstep_uds", "full tick over a Unix datagram socket, blocking", &uds.round_trip, uds.allocations)?;
    progress("lockstep_udp");
    let udp = sock::run(sock::Kind::Udp, &cfg, &out)?;
    own(&mut m, "lockstep_udp", "full tick over UDP 127.0.0.1, blocking", &udp.round_trip, udp.allocations)?;
    // The real launcher over Zenoh (TCP on loopback), both sides blocking on the channel Zenoh's
    // callback fills. Its loop allocations are the loop thread's, all inside Zenoh's `put`.
    // The same with Zenoh's low-latency unicast transport (no TX queue, batching or QoS: `put`
    // writes the socket on the loop's thread), set by a Zenoh config file as a user would.
    let lowlatency = out.join("zenoh-lowlatency.json5");
    std::fs::write(&lowlatency, "{ transport: { unicast: { lowlatency: true, qos: { enabled: false } } } }\n")
        .with_context(|| format!("writing {}", lowlatency.display()))?;
    for (name, what, file) in [
        ("lockstep_zenoh", "full tick over Zenoh (TCP 127.0.0.1), blocking", None),
        (
            "lockstep_zenoh_lowlatency",
            "the same, Zenoh's transport.unicast.lowlatency (--zenoh-config)",
            Some(lowlatency.clone()),
        ),
    ] {
        progress(name);
        let o = FlyOptions {
            pace: Some(Pace::Free),
            wait: Some(WaitStrategy::Block),
            ticks: Some(ticks),
            out: Some(out.join(name)),
            sets: no_fifo(),
            transport: transports::Transport::Zenoh(transports::zenoh_link::ZenohOptions {
                config_file: file,
                ..Default::default()
            }),
            ..Default::default()
        };
        let r = child::with_all_cpus(|| fly(&o)).with_context(|| format!("{name}: quadstep fly --transport zenoh"))?;
        check_exit(name, &r)?;
        copy_hgrm(&r.out.join("round_trip.hgrm"), &hg(name))?;
        m.push(Measured { name, what, p: r.latency_ns.round_trip, allocs: Some(r.plant.allocations_in_loop) });
    }

    progress("in-process throughput");
    let (ip_ticks, ip_ns) = micro::in_process(&cfg)?;
    progress("aibc_update / rk4_step");
    let (aibc, rk4) = micro::core_calls(CORE_BATCHES)?;
    progress("aibc6_update / quad_rk4_step");
    let (aibc6, quad_rk4) = micro::quad_calls(CORE_BATCHES)?;

    // The 1 kHz real-time pace with the default real-time config (SCHED_FIFO asked for). Loops and
    // flights alternate (plain-sleep loop, blocking flight, sleep-then-spin loop, deadline flight)
    // so that the VM's moods hit each alike; then the loop and the deadline flight again with a
    // normal-priority busy loop on each core.
    let rt_cfg = crate::launcher::resolve_config(&FlyOptions { ticks: Some(rt_ticks), ..Default::default() })?;
    let period_ns = (rt_cfg.sim.h * 1e9).round() as u64;
    progress("aibc_update_paced");
    let paced = micro::paced_calls(rt_ticks, period_ns)?;
    progress("realtime_cyclic_wake");
    let (cyc, cyc_allocs, cyc_g) = micro::cyclic(&rt_cfg.realtime, rt_ticks, period_ns, false);
    let blocking = vec!["lockstep.plant_wait=spin".to_string(), "lockstep.ctrl_wait=block".to_string()];
    let rtb = fly_run("realtime_block", Pace::Realtime, None, rt_ticks, blocking)?;
    progress("realtime_cyclic_spin_wake");
    let (cyc_spin, cyc_spin_allocs, _) = micro::cyclic(&rt_cfg.realtime, rt_ticks, period_ns, true);
    let rtr = fly_run("realtime", Pace::Realtime, None, rt_ticks, Vec::new())?;
    // Its baseline: the same flight with idle cores that halt. The request is the machine's, so this
    // process lets go of its own for the flight (no other of ours holds one then).
    let held = runtime::realtime::release_cpu_dma_latency();
    let rth = fly_run("realtime_halt", Pace::Realtime, None, rt_ticks, vec!["realtime.cpu_dma_latency=false".into()]);
    if held {
        if let Err(e) = runtime::realtime::hold_cpu_dma_latency() {
            progress(&format!(
                "the PM QoS request could not be taken again ({e}): the variants after ran with idle cores halting"
            ));
        }
    }
    let rth = rth?;
    let (load_cyc, load_cyc_allocs, load_rtr) = {
        let _load = micro::BusyLoops::start();
        progress("realtime_load_cyclic_wake");
        let (c, a, _) = micro::cyclic(&rt_cfg.realtime, rt_ticks, period_ns, true);
        (c, a, fly_run("realtime_load", Pace::Realtime, None, rt_ticks, Vec::new())?)
    };
    // The 1 kHz pace over Zenoh on loopback (its runtime threads one priority above the loops).
    progress("realtime_zenoh");
    let rtz = {
        let o = FlyOptions {
            pace: Some(Pace::Realtime),
            ticks: Some(rt_ticks),
            out: Some(out.join("realtime_zenoh")),
            transport: transports::Transport::Zenoh(Default::default()),
            ..Default::default()
        };
        let r = child::with_all_cpus(|| fly(&o)).context("realtime_zenoh: quadstep fly --transport zenoh")?;
        check_exit("realtime_zenoh", &r)?;
        r
    };
    // The same with the controller in a network namespace of its own, over a veth pair: its
    // packets cross a network device, as to a companion computer on a second host.
    progress("realtime_zenoh_netns");
    let rtzn = match netns::Pair::create() {
        Ok(pair) => {
            let o = FlyOptions {
                pace: Some(Pace::Realtime),
                ticks: Some(rt_ticks),
                out: Some(out.join("realtime_zenoh_netns")),
                transport: transports::Transport::Zenoh(Default::default()),
                ctrl_netns: Some(pair.netns.clone()),
                ..Default::default()
            };
            // A flight the namespace refused (a sandbox without setns, say) skips the variant, with
            // why, rather than the whole bench.
            let r = child::with_all_cpus(|| fly(&o));
            drop(pair);
            match r.and_then(|r| check_exit("realtime_zenoh_netns", &r).map(|()| r)) {
                Ok(r) => Ok(r),
                Err(e) => {
                    let why = format!("the flight in the namespace failed: {e:#}");
                    progress(&format!("realtime_zenoh_netns skipped: {why}"));
                    Err(why)
                }
            }
        }
        Err(why) => {
            progress(&format!("realtime_zenoh_netns skipped: {why}"));
            Err(why)
        }
    };
    let flight = |m: &mut Vec<Measured>, names: [&'static str; 2], whats: [&'static str; 2], r: &FlyReport| {
        copy_hgrm(&r.out.join("wake_lateness.hgrm"), &hg(names[0]))?;
        copy_hgrm(&r.out.join("round_trip.hgrm"), &hg(names[1]))?;
        let allocs = Some(r.plant.allocations_in_loop);
        m.push(Measured { name: names[0], what: whats[0], p: r.latency_ns.wake_lateness, allocs });
        m.push(Measured { name: names[1], what: whats[1], p: r.latency_ns.round_trip, allocs });
        Ok::<_, anyhow::Error>(())
    };
    flight(
        &mut m,
        ["realtime_plant_wake", "realtime_round_trip"],
        ["plant wake-up lateness at 1 kHz (deadline wait)", "round trip at 1 kHz (deadline wait, both sides)"],
        &rtr,
    )?;
    flight(
        &mut m,
        ["realtime_halt_plant_wake", "realtime_halt_round_trip"],
        ["the same, idle cores halting (realtime.cpu_dma_latency = false)", "round trip at 1 kHz, idle cores halting"],
        &rth,
    )?;
    own(&mut m, "realtime_cyclic_wake", "cyclictest-style loop, plain sleep, core 0, same priority", &cyc, cyc_allocs)?;
    own(
        &mut m,
        "realtime_cyclic_spin_wake",
        "the same loop, sleep to t_k − margin then spin",
        &cyc_spin,
        cyc_spin_allocs,
    )?;
    flight(
        &mut m,
        ["realtime_block_plant_wake", "realtime_block_round_trip"],
        ["plant wake-up lateness at 1 kHz (plant spin, ctrl block)", "round trip at 1 kHz (plant spin, ctrl block)"],
        &rtb,
    )?;
    own(
        &mut m,
        "realtime_load_cyclic_wake",
        "sleep-then-spin loop, busy loop on each core",
        &load_cyc,
        load_cyc_allocs,
    )?;
    flight(
        &mut m,
        ["realtime_load_plant_wake", "realtime_load_round_trip"],
        ["plant wake-up lateness, busy loop on each core", "round trip, deadline wait, busy loop on each core"],
        &load_rtr,
    )?;
    copy_hgrm(&rtz.out.join("round_trip.hgrm"), &hg("realtime_zenoh_round_trip"))?;
    m.push(Measured {
        name: "realtime_zenoh_round_trip",
        what: "round trip at 1 kHz over Zenoh (TCP 127.0.0.1), deadline wait",
        p: rtz.latency_ns.round_trip,
        allocs: Some(rtz.plant.allocations_in_loop),
    });
    if let Ok(r) = &rtzn {
        copy_hgrm(&r.out.join("round_trip.hgrm"), &hg("realtime_zenoh_netns_round_trip"))?;
        m.push(Measured {
            name: "realtime_zenoh_netns_round_trip",
            what: "the same, the controller in a network namespace of its own (veth pair)",
            p: r.latency_ns.round_trip,
            allocs: Some(r.plant.allocations_in_loop),
        });
    }

    let find = |n: &str| m.iter().find(|v| v.name == n).map(|v| v.p).unwrap_or_default();
    let (shm_p, spin_p) = (find("shm_limit"), find("lockstep_spin"));
    let variants: Vec<Variant> = m
        .iter()
        .map(|v| Variant {
            name: v.name.to_string(),
            what: v.what.to_string(),
            count: v.p.count,
            p50_ns: v.p.p50,
            p90_ns: v.p.p90,
            p99_ns: v.p.p99,
            p999_ns: v.p.p999,
            max_ns: v.p.max,
            p50_vs_shm_limit: ratio(v.p.p50, shm_p.p50),
            p99_vs_shm_limit: ratio(v.p.p99, shm_p.p99),
            p50_vs_lockstep_spin: ratio(v.p.p50, spin_p.p50),
            p99_vs_lockstep_spin: ratio(v.p.p99, spin_p.p99),
            hgrm: format!("{}.hgrm", v.name),
            allocations_in_loop: v.allocs,
        })
        .collect();
    let per_s = |n: u64, ns: u64| if ns > 0 { n as f64 * 1e9 / ns as f64 } else { 0.0 };
    let thr = Throughput {
        in_process: per_s(ip_ticks, ip_ns),
        iceoryx2_spin: spin.ticks_per_s,
        iceoryx2_block: block.ticks_per_s,
        uds: per_s(uds.ticks, uds.loop_ns),
        udp: per_s(udp.ticks, udp.loop_ns),
    };
    let h = cfg.sim.h;
    let rtf = Throughput {
        in_process: thr.in_process * h,
        iceoryx2_spin: thr.iceoryx2_spin * h,
        iceoryx2_block: thr.iceoryx2_block * h,
        uds: thr.uds * h,
        udp: thr.udp * h,
    };
    let rss = Sides { plant: spin.plant.memory.peak_rss_kib, ctrl: spin.ctrl.memory.peak_rss_kib };
    let rss_lock_all = Sides { plant: lock_all.plant.memory.peak_rss_kib, ctrl: lock_all.ctrl.memory.peak_rss_kib };
    let faults = Sides { plant: Some(spin.plant.page_faults_in_loop), ctrl: Some(spin.ctrl.page_faults_in_loop) };
    let mut report = BenchReport {
        ticks,
        realtime_ticks: rt_ticks,
        targets: Vec::new(),
        variants,
        throughput_ticks_per_s: thr,
        realtime_factor: rtf,
        aibc_update_ns: aibc.into(),
        rk4_step_ns: rk4.into(),
        aibc6_update_ns: aibc6.into(),
        quad_rk4_step_ns: quad_rk4.into(),
        aibc_update_paced_ns: paced,
        ctrl_compute_p50_ns: ComputeP50 {
            free_spin: spin.latency_ns.compute.p50,
            realtime: rtr.latency_ns.compute.p50,
            realtime_halt: rth.latency_ns.compute.p50,
        },
        peak_rss_kib: rss,
        peak_rss_realtime_kib: Sides { plant: rtr.plant.memory.peak_rss_kib, ctrl: rtr.ctrl.memory.peak_rss_kib },
        peak_rss_lock_all_kib: rss_lock_all,
        page_faults_in_loop: faults,
        realtime_deadline_misses: rtr.deadline_misses,
        realtime_block_deadline_misses: rtb.deadline_misses,
        realtime_zenoh_deadline_misses: rtz.deadline_misses,
        realtime_zenoh_netns_deadline_misses: rtzn.as_ref().ok().map(|r| r.deadline_misses),
        realtime_zenoh_netns_skipped: rtzn.as_ref().err().cloned(),
        realtime_load: LoadRun {
            ticks: load_rtr.ticks,
            deadline_misses: load_rtr.deadline_misses,
            skipped_ticks: load_rtr.plant.skipped_ticks,
            plant_overruns: load_rtr.plant.plant_overruns,
        },
        cpu_share: CpuShares {
            deadline: [rtr.plant.cpu_share, rtr.ctrl.cpu_share],
            halt: [rth.plant.cpu_share, rth.ctrl.cpu_share],
            block: [rtb.plant.cpu_share, rtb.ctrl.cpu_share],
            load: [load_rtr.plant.cpu_share, load_rtr.ctrl.cpu_share],
        },
        realtime_sched_fifo: RtGrants { plant: rtr.realtime.plant.sched_fifo, cyclic: cyc_g.sched_fifo },
        realtime_cpu_dma_latency: rtr.realtime.plant.cpu_dma_latency && rtr.realtime.ctrl.cpu_dma_latency,
        socket_rmse_x: [uds.rmse_x, udp.rmse_x],
        out: out.clone(),
        host: crate::doctor::host_profile(),
    };
    report.targets = targets(&report, &[]);
    runtime::outcome::write_json(&out.join("bench.json"), &report)?;
    Ok(report)
}

/// The targets, judged on a report (the medians of `rounds`, or one round with `rounds` empty).
/// A ratio target takes each round's own ratio and their median, never a ratio of medians: two
/// variants' medians may come from different rounds, in different moods of the machine.
pub fn targets(r: &BenchReport, rounds: &[BenchReport]) -> Vec<Target> {
    let v = |n: &str| r.variants.iter().find(|v| v.name == n);
    let p50 = |n: &str| v(n).map_or(0, |v| v.p50_ns) as f64;
    let p99 = |n: &str| v(n).map_or(0, |v| v.p99_ns) as f64;
    let us = |ns: f64| ns / 1000.0;
    let per_round = |a: &str, b: &str, pick: fn(&Variant) -> u64| -> f64 {
        let one = |x: &BenchReport| {
            let f = |n: &str| x.variants.iter().find(|v| v.name == n).map_or(0, pick) as f64;
            f(a) / f(b)
        };
        median(if rounds.is_empty() { vec![one(r)] } else { rounds.iter().map(one).collect() })
    };
    let r50 = |a: &str, b: &str| per_round(a, b, |v| v.p50_ns);
    let r99 = |a: &str, b: &str| per_round(a, b, |v| v.p99_ns);
    let mut t = Vec::new();
    let (spin, iox, shm) = (p50("lockstep_spin"), p50("iceoryx2_pingpong"), p50("shm_limit"));
    t.push(Target {
        target: "lockstep spin p50 <= 1.2 x iceoryx2 ping-pong p50",
        measured: format!("{:.2} vs {:.2} us ({:.2}x)", us(spin), us(iox), r50("lockstep_spin", "iceoryx2_pingpong")),
        met: r50("lockstep_spin", "iceoryx2_pingpong") <= 1.2,
    });
    t.push(Target {
        target: "lockstep spin p50 <= 4 x shm limit p50",
        measured: format!("{:.2} vs {:.2} us ({:.2}x)", us(spin), us(shm), r50("lockstep_spin", "shm_limit")),
        met: r50("lockstep_spin", "shm_limit") <= 4.0,
    });
    let (quad, quad99) = (p50("lockstep_spin_quad"), p99("lockstep_spin_quad"));
    t.push(Target {
        target: "quad lockstep spin p99 <= 100 us (a tenth of the 1 ms tick)",
        measured: format!(
            "p50 {:.2} us ({:.2}x planar), p99 {:.2} us",
            us(quad),
            r50("lockstep_spin_quad", "lockstep_spin"),
            us(quad99)
        ),
        met: quad99 <= 100_000.0,
    });
    let udp = p50("lockstep_udp");
    t.push(Target {
        target: "lockstep spin p50 >= 30x lower than UDP p50",
        measured: format!("UDP {:.2} us = {:.1}x spin", us(udp), r50("lockstep_udp", "lockstep_spin")),
        met: r50("lockstep_udp", "lockstep_spin") >= 30.0,
    });
    for (name, target) in [
        ("lockstep_zenoh", "lockstep zenoh p50 <= 1.5 x UDP lockstep p50"),
        ("lockstep_zenoh_lowlatency", "lockstep zenoh (lowlatency) p50 <= 1.5 x UDP lockstep p50"),
    ] {
        let zen = p50(name);
        t.push(Target {
            target,
            measured: format!("{:.2} vs {:.2} us ({:.2}x)", us(zen), us(udp), r50(name, "lockstep_udp")),
            met: r50(name, "lockstep_udp") <= 1.5,
        });
    }
    let (b50, u50, b99, u99) = (p50("lockstep_block"), p50("lockstep_uds"), p99("lockstep_block"), p99("lockstep_uds"));
    t.push(Target {
        target: "lockstep block no worse than UDS (p50 and p99)",
        measured: format!(
            "block {:.2} / {:.2} us vs UDS {:.2} / {:.2} us (p50 / p99)",
            us(b50),
            us(b99),
            us(u50),
            us(u99)
        ),
        met: r50("lockstep_block", "lockstep_uds") <= 1.0 && r99("lockstep_block", "lockstep_uds") <= 1.0,
    });
    let th = &r.throughput_ticks_per_s;
    t.push(Target {
        target: "free-running iceoryx2 (spin) >= 300 000 ticks/s",
        measured: format!("{:.0} ticks/s", th.iceoryx2_spin),
        met: th.iceoryx2_spin >= 300_000.0,
    });
    t.push(Target {
        target: "in-process >= 3 000 000 ticks/s",
        measured: format!("{:.0} ticks/s", th.in_process),
        met: th.in_process >= 3_000_000.0,
    });
    let a = r.aibc_update_ns;
    t.push(Target { target: "AIBC update p50 <= 200 ns", measured: format!("{} ns", a.p50), met: a.p50 <= 200 });
    t.push(Target { target: "AIBC update p99.9 <= 1 us", measured: format!("{} ns", a.p999), met: a.p999 <= 1000 });
    let (pw, cw) = (p99("realtime_plant_wake"), p99("realtime_cyclic_wake"));
    t.push(Target {
        target: "realtime plant wake p99 <= 1.2 x cyclic loop p99",
        measured: format!(
            "{:.2} vs {:.2} us ({:.2}x)",
            us(pw),
            us(cw),
            r99("realtime_plant_wake", "realtime_cyclic_wake")
        ),
        met: r99("realtime_plant_wake", "realtime_cyclic_wake") <= 1.2,
    });
    let (rt50, rt99, sp50, sp99) =
        (p50("realtime_round_trip"), p99("realtime_round_trip"), p50("lockstep_spin"), p99("lockstep_spin"));
    t.push(Target {
        target: "real-time round trip p50 <= 1.5 x free-pace spin p50, p99 <= 3 x",
        measured: format!(
            "p50 {:.2} vs {:.2} us ({:.2}x), p99 {:.2} vs {:.2} us ({:.2}x)",
            us(rt50),
            us(sp50),
            r50("realtime_round_trip", "lockstep_spin"),
            us(rt99),
            us(sp99),
            r99("realtime_round_trip", "lockstep_spin")
        ),
        met: r50("realtime_round_trip", "lockstep_spin") <= 1.5 && r99("realtime_round_trip", "lockstep_spin") <= 3.0,
    });
    let per_round_of = |f: fn(&BenchReport) -> f64| -> f64 {
        median(if rounds.is_empty() { vec![f(r)] } else { rounds.iter().map(f).collect() })
    };
    let c = r.ctrl_compute_p50_ns;
    let compute_ratio =
        per_round_of(|x| x.ctrl_compute_p50_ns.realtime as f64 / x.ctrl_compute_p50_ns.free_spin.max(1) as f64);
    t.push(Target {
        target: "controller compute at real time p50 <= 1.5 x at free pace",
        measured: format!("{:.2} vs {:.2} us ({compute_ratio:.2}x)", us(c.realtime as f64), us(c.free_spin as f64)),
        met: compute_ratio <= 1.5,
    });
    let (dw, sw) = (p99("realtime_plant_wake"), p99("realtime_cyclic_wake"));
    t.push(Target {
        target: "deadline-wait plant wake p99 <= 0.5 x plain-sleep cyclic loop p99",
        measured: format!(
            "{:.2} vs {:.2} us ({:.2}x)",
            us(dw),
            us(sw),
            r99("realtime_plant_wake", "realtime_cyclic_wake")
        ),
        met: r99("realtime_plant_wake", "realtime_cyclic_wake") <= 0.5,
    });
    let [cp, cc] = r.cpu_share.deadline;
    t.push(Target {
        target: "CPU share of each process <= 0.15 at 1 kHz (deadline wait)",
        measured: format!(
            "plant {cp:.3}, ctrl {cc:.3} ({} {:.3}, {:.3}; blocking flight: {:.3}, {:.3})",
            if r.realtime_cpu_dma_latency {
                "idle cores halting:"
            } else {
                "the PM QoS request was refused, so idle cores halted in both; realtime_halt:"
            },
            r.cpu_share.halt[0],
            r.cpu_share.halt[1],
            r.cpu_share.block[0],
            r.cpu_share.block[1]
        ),
        met: cp <= 0.15 && cc <= 0.15,
    });
    let l = &r.realtime_load;
    let own_misses = l.deadline_misses.saturating_sub(l.skipped_ticks);
    let budget_ns = common::config::LockstepConfig::default().budget_us * 1000;
    let cyc999 = v("realtime_load_cyclic_wake").map_or(u64::MAX, |v| v.p999_ns);
    let judged = cyc999 <= budget_ns;
    t.push(Target {
        target: "under load: controller misses <= 0.1 % of ticks when the loaded cyclic loop p99.9 <= budget",
        measured: format!(
            "{own_misses} of {} ({:.3} %; {} skipped by the plant, {} plant overruns); loaded cyclic p99.9 {:.1} us {} the {:.0} us budget",
            l.ticks,
            100.0 * own_misses as f64 / l.ticks.max(1) as f64,
            l.skipped_ticks,
            l.plant_overruns,
            us(cyc999 as f64),
            if judged { "within" } else { "over, so not judged:" },
            us(budget_ns as f64)
        ),
        met: !judged || own_misses as f64 <= 0.001 * l.ticks as f64,
    });
    let zenoh = |target: &'static str, zm: u64, variant: &str| Target {
        target,
        measured: format!(
            "{zm} of {} ({:.2} %), round trip p50 {:.1} us",
            r.realtime_ticks,
            100.0 * zm as f64 / r.realtime_ticks.max(1) as f64,
            us(p50(variant))
        ),
        met: zm as f64 <= 0.001 * r.realtime_ticks as f64,
    };
    t.push(zenoh(
        "real-time Zenoh on one host: deadline misses <= 0.1 % of ticks",
        r.realtime_zenoh_deadline_misses,
        "realtime_zenoh_round_trip",
    ));
    let target = "real-time Zenoh over two network namespaces (veth): deadline misses <= 0.1 % of ticks";
    t.push(match (r.realtime_zenoh_netns_deadline_misses, &r.realtime_zenoh_netns_skipped) {
        (Some(zm), _) => zenoh(target, zm, "realtime_zenoh_netns_round_trip"),
        (None, why) => {
            Target { target, measured: format!("not measured: {}", why.as_deref().unwrap_or("no flight")), met: false }
        }
    });
    // The figure is the default flight's: real time, the deadline wait (`realtime`).
    for (side, kib) in [("plant", r.peak_rss_realtime_kib.plant), ("ctrl", r.peak_rss_realtime_kib.ctrl)] {
        t.push(Target {
            target: if side == "plant" {
                "peak RSS plant <= 16 MiB (the default flight: realtime)"
            } else {
                "peak RSS ctrl <= 16 MiB (the default flight: realtime)"
            },
            measured: kib.map_or("not reported".into(), |k| format!("{:.1} MiB", k as f64 / 1024.0)),
            met: kib.is_some_and(|k| k <= 16 * 1024),
        });
    }
    t
}

/// The median of `q` (the mean of the middle two for an even count; 0 for none).
fn median(mut q: Vec<f64>) -> f64 {
    q.sort_by(f64::total_cmp);
    let n = q.len();
    match n {
        0 => 0.0,
        _ if n % 2 == 1 => q[n / 2],
        _ => (q[n / 2 - 1] + q[n / 2]) / 2.0,
    }
}

/// The human table of a bench: the medians of its rounds, the p50's min–max beside them.
pub fn table_text(run: &BenchRun) -> String {
    let r = &run.median;
    let us = |v: u64| v as f64 / 1000.0;
    let x = |v: Option<f64>| v.map_or("-".to_string(), |v| format!("{v:.2}"));
    let mut s = format!(
        "quadstep bench: {} ticks per variant ({} at real-time pace); plant side core 0, peer core 1\n\
         {} rounds, every variant once a round; each figure the median of the rounds\n",
        r.ticks,
        r.realtime_ticks,
        run.rounds.len()
    );
    s.push_str(&format!(
        "{:<25} {:>8} {:>9} {:>17} {:>9} {:>9} {:>9} {:>10} | {:>8} {:>8} {:>8} {:>8}\n",
        "latency [us]",
        "count",
        "p50",
        "p50 min–max",
        "p90",
        "p99",
        "p99.9",
        "max",
        "p50/shm",
        "p99/shm",
        "p50/spin",
        "p99/spin"
    ));
    for (i, v) in r.variants.iter().enumerate() {
        let spread = &run.min_max["variants"][i]["p50_ns"];
        let (lo, hi) = (spread[0].as_u64().unwrap_or(v.p50_ns), spread[1].as_u64().unwrap_or(v.p50_ns));
        s.push_str(&format!(
            "{:<25} {:>8} {:>9.2} {:>17} {:>9.2} {:>9.2} {:>9.2} {:>10.2} | {:>8} {:>8} {:>8} {:>8}\n",
            v.name,
            v.count,
            us(v.p50_ns),
            format!("{:.2}–{:.2}", us(lo), us(hi)),
            us(v.p90_ns),
            us(v.p99_ns),
            us(v.p999_ns),
            us(v.max_ns),
            x(v.p50_vs_shm_limit),
            x(v.p99_vs_shm_limit),
            x(v.p50_vs_lockstep_spin),
            x(v.p99_vs_lockstep_spin)
        ));
    }
    let (t, f) = (&r.throughput_ticks_per_s, &r.realtime_factor);
    s.push_str("throughput (free-running)  ticks/s  real-time factor\n");
    for (n, a, b) in [
        ("in_process", t.in_process, f.in_process),
        ("iceoryx2_spin", t.iceoryx2_spin, f.iceoryx2_spin),
        ("iceoryx2_block", t.iceoryx2_block, f.iceoryx2_block),
        ("uds", t.uds, f.uds),
        ("udp", t.udp, f.udp),
    ] {
        s.push_str(&format!("  {n:<22} {a:>10.0} {b:>10.1}x\n"));
    }
    let (a, k) = (r.aibc_update_ns, r.rk4_step_ns);
    s.push_str(&format!(
        "per call [ns] p50/p99/p99.9: aibc_update {}/{}/{}, rk4_step {}/{}/{}\n",
        a.p50, a.p99, a.p999, k.p50, k.p99, k.p999
    ));
    let (a, k) = (r.aibc6_update_ns, r.quad_rk4_step_ns);
    s.push_str(&format!(
        "per call [ns] p50/p99/p99.9, the 6-DoF quad: aibc6_update {}/{}/{}, quad_rk4_step {}/{}/{}\n",
        a.p50, a.p99, a.p999, k.p50, k.p99, k.p999
    ));
    let p = r.aibc_update_paced_ns;
    s.push_str(&format!(
        "aibc_update one call at a time [ns] p50/p99: back to back {}/{}; once a period: spinning {}/{}, \
         sleep then spin {}/{}, kept warm {}/{}\n",
        p.back_to_back.p50,
        p.back_to_back.p99,
        p.paced_spin.p50,
        p.paced_spin.p99,
        p.paced_sleep.p50,
        p.paced_sleep.p99,
        p.paced_warm.p50,
        p.paced_warm.p99
    ));
    s.push_str(&format!(
        "controller compute p50 [ns]: free pace (lockstep_spin) {}, real time (realtime) {}, idle cores halting \
         (realtime_halt) {}\n",
        r.ctrl_compute_p50_ns.free_spin, r.ctrl_compute_p50_ns.realtime, r.ctrl_compute_p50_ns.realtime_halt
    ));
    let kib = |v: Option<u64>| v.map_or("-".into(), |v| v.to_string());
    s.push_str(&format!(
        "peak RSS (lockstep_spin): plant {} KiB, ctrl {} KiB (every mapped page locked: {} KiB, {} KiB); \
         page faults in the loops: {}, {}\n",
        kib(r.peak_rss_kib.plant),
        kib(r.peak_rss_kib.ctrl),
        kib(r.peak_rss_lock_all_kib.plant),
        kib(r.peak_rss_lock_all_kib.ctrl),
        kib(r.page_faults_in_loop.plant),
        kib(r.page_faults_in_loop.ctrl),
    ));
    s.push_str(&format!(
        "peak RSS (realtime, the default flight, its records streamed to disk): plant {} KiB, ctrl {} KiB\n",
        kib(r.peak_rss_realtime_kib.plant),
        kib(r.peak_rss_realtime_kib.ctrl),
    ));
    s.push_str(&format!(
        "real-time run: {} deadline misses, SCHED_FIFO plant {}, cyclic {}\n",
        r.realtime_deadline_misses, r.realtime_sched_fifo.plant, r.realtime_sched_fifo.cyclic
    ));
    let allocs: Vec<String> = r
        .variants
        .iter()
        .map(|v| format!("{} {}", v.name, v.allocations_in_loop.map_or("-".into(), |a| a.to_string())))
        .collect();
    s.push_str(&format!("allocations in the measuring loops: {}\n", allocs.join(", ")));
    s.push_str("targets:\n");
    for t in &r.targets {
        s.push_str(&format!("  [{}] {} — {}\n", if t.met { "met " } else { "MISS" }, t.target, t.measured));
    }
    s.push_str(&format!("host: {}\n", r.host.summary()));
    s.push_str(&format!("outputs: {}/{{bench.json,<variant>.hgrm,round-<k>/}}\n", r.out.display()));
    s
}

/// `quadstep bench`: runs, prints the table (or bench.json with `--json`).
pub fn main(a: &BenchArgs) -> Result<ExitCode> {
    let r = run(a)?;
    if a.json {
        crate::tell!("{}", serde_json::to_string_pretty(&r.json()?)?);
    } else {
        crate::tell_raw!("{}", table_text(&r));
    }
    Ok(ExitCode::SUCCESS)
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::json;

    #[test]
    fn the_median_report_takes_each_number_over_the_rounds_and_keeps_the_rest() {
        let rounds = [
            json!({"a": 5, "f": 0.5, "v": [{"name": "x", "p50": 10}], "s": "one", "only": 1}),
            json!({"a": 1, "f": 2.5, "v": [{"name": "x", "p50": 30}], "s": "two"}),
            json!({"a": 3, "f": 1.0, "v": [{"name": "x", "p50": 20}], "s": "three"}),
        ];
        let refs: Vec<&Value> = rounds.iter().collect();
        let m = median_of(&refs);
        assert_eq!(m["a"], 3);
        assert!(m["a"].is_u64(), "integers stay integers");
        assert_eq!(m["f"], 1.0);
        assert_eq!(m["v"][0]["p50"], 20);
        assert_eq!(m["v"][0]["name"], "x");
        assert_eq!(m["s"], "one", "not a number: the first round's");
        assert_eq!(m["only"], 1, "in one round only: that round's");
        let mm = min_max_of(&refs);
        assert_eq!(mm["a"], json!([1, 5]));
        assert_eq!(mm["f"], json!([0.5, 2.5]));
        assert_eq!(mm["v"][0]["p50"], json!([10, 30]));
        assert!(mm.get("s").is_none() && mm.get("only").is_none(), "{mm}");
        // A non-finite figure (null in JSON) in one round: the median of the others.
        let gap = [json!({"f": null}), json!({"f": 2.0}), json!({"f": 4.0})];
        assert_eq!(median_of(&gap.iter().collect::<Vec<_>>())["f"], 3.0);
        // An even count: the mean of the middle two (integers rounded down).
        let two = [json!({"a": 3, "f": 1.0}), json!({"a": 6, "f": 2.0})];
        let m = median_of(&two.iter().collect::<Vec<_>>());
        assert_eq!((m["a"].clone(), m["f"].clone()), (json!(4), json!(1.5)));
    }
}
