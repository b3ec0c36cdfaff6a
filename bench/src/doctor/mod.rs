//! `quadstep doctor`: will this computer meet the loop's deadline, and if not, why and what to
//! change. It reads the host ([`host::HostProfile`], from `/proc` and `/sys` only), the loop the
//! config asks for ([`needs::LoopNeeds`]), this user's iceoryx2 domain, and then measures: a
//! cyclictest-style [`probe`] on each of the loop's cores. Each [`checks::Check`] is one line
//! with a verdict and, when it is not ok, the exact remedy. The exit code is 0 when no check
//! fails, 1 when one does (the host cannot meet the configured budget, or the loop cannot start).
//!
//! The host profile is also what every `report.json` and `bench.json` carries, so that two runs'
//! figures can be compared and a bad one explained.

pub mod checks;
pub mod host;
pub mod needs;
pub mod probe;

use checks::{Check, DomainFacts, Facts, Verdict};
use common::config::Config;
use host::{HostProfile, Root};
use needs::LoopNeeds;
use serde::Serialize;
use std::process::ExitCode;

/// The longest probe (s): each wait runs this long on every core.
pub const MAX_DURATION_S: f64 = 3600.0;

/// `quadstep doctor`'s flags.
#[derive(clap::Args, Debug, Clone)]
pub struct DoctorArgs {
    /// The plant's and the controller's cores (default: realtime.plant_core and realtime.ctrl_core).
    #[arg(long, value_name = "A,B", value_parser = parse_cores)]
    pub cores: Option<CorePair>,
    /// Seconds of the probe per wait (plain sleep, then sleep-then-spin), on every core at once.
    #[arg(long, default_value_t = 5.0, value_name = "S", value_parser = parse_duration)]
    pub duration: f64,
    /// Remove the resources of this user's dead iceoryx2 nodes (a run that crashed).
    #[arg(long)]
    pub clean: bool,
    /// Print the report as JSON (the checks, the host profile and the probe).
    #[arg(long)]
    pub json: bool,
}

/// `--cores A,B`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct CorePair(pub [usize; 2]);

fn parse_cores(s: &str) -> Result<CorePair, String> {
    let bad = || format!("`{s}`: give two core numbers, the plant's and the controller's, e.g. 0,1 (each 0 to 4095)");
    let (a, b) = s.split_once(',').ok_or_else(bad)?;
    let n = |x: &str| x.trim().parse::<usize>().ok().filter(|&c| c < 4096).ok_or_else(bad);
    Ok(CorePair([n(a)?, n(b)?]))
}

fn parse_duration(s: &str) -> Result<f64, String> {
    match s.parse::<f64>() {
        Ok(d) if d > 0.0 && d <= MAX_DURATION_S => Ok(d),
        _ => Err(format!("`{s}`: allowed range is more than 0 and at most {MAX_DURATION_S:.0} seconds")),
    }
}

/// What `doctor` found: `--json` prints this.
#[derive(Debug, Clone, Serialize)]
pub struct DoctorReport {
    /// Every check, in order.
    pub checks: Vec<Check>,
    /// The worst verdict.
    pub verdict: Verdict,
    /// The host.
    pub host: HostProfile,
    /// The probe's figures.
    pub probe: Option<probe::ProbeResult>,
    /// The iceoryx2 domain.
    pub iceoryx2: Option<DomainFacts>,
}

/// The host profile of the running host (cheap: a few dozen small file reads; start-up only).
pub fn host_profile() -> HostProfile {
    HostProfile::read(&Root::host())
}

/// This user's name for limits.conf: `$USER`, else `#uid` (limits.conf does not take uids, so
/// the line then names the placeholder the user must fill in).
fn user_name(p: &HostProfile) -> String {
    std::env::var("USER")
        .ok()
        .filter(|u| !u.is_empty())
        .unwrap_or_else(|| p.rights.euid.map_or("<user>".into(), |u| format!("<the user of uid {u}>")))
}

/// The iceoryx2 domain, read-only (with `clean`: dead nodes removed).
fn domain_facts(clean: bool) -> DomainFacts {
    let d = transports::domain::Domain::of_this_user();
    let mut f = DomainFacts {
        root: d.root.display().to_string(),
        prefix: d.prefix.clone(),
        problem: None,
        exists: false,
        alive: Vec::new(),
        dead: 0,
        cleaned: 0,
        clean_failures: Vec::new(),
        unknown: 0,
        segments: 0,
        segment_bytes: 0,
    };
    match d.inspect() {
        Err(e) => f.problem = Some(runtime::outcome::error_chain(&e)),
        Ok(st) => {
            f.exists = st.exists;
            f.segments = st.segments;
            f.segment_bytes = st.segment_bytes;
            if st.exists {
                match transports::iox::node_census(&d, clean) {
                    Ok(c) => {
                        f.alive = c.alive;
                        f.dead = c.dead;
                        f.cleaned = c.cleaned;
                        f.clean_failures = c.clean_failures;
                        f.unknown = c.unknown;
                    }
                    Err(e) => f.problem = Some(format!("listing the nodes: {}", runtime::outcome::error_chain(&e))),
                }
            }
        }
    }
    f
}

/// The interrupt table and the affinity of each numbered interrupt.
fn irq_facts(root: &Root) -> (Option<String>, Vec<(String, Vec<usize>)>) {
    let text = root.read_raw("proc/interrupts");
    let aff = text
        .as_deref()
        .map(host::interrupts)
        .unwrap_or_default()
        .into_iter()
        .filter(|i| i.irq.parse::<u32>().is_ok())
        .filter_map(|i| {
            let a = root.read(&format!("proc/irq/{}/smp_affinity_list", i.irq))?;
            Some((i.irq, host::cpu_list(&a)))
        })
        .collect();
    (text, aff)
}

/// `/dev/cpu_dma_latency`: `None` when there is none, else whether this process may write it (asked
/// with `access`, which registers no PM QoS request, unlike an `open`).
fn cpu_dma_latency_writable() -> Option<bool> {
    let path = c"/dev/cpu_dma_latency";
    // SAFETY: a NUL-terminated path and plain mode flags; `access` writes nothing.
    let (exists, writable) =
        unsafe { (libc::access(path.as_ptr(), libc::F_OK) == 0, libc::access(path.as_ptr(), libc::W_OK) == 0) };
    exists.then_some(writable)
}

/// Runs every check and the probe.
pub fn doctor(cfg: &Config, a: &DoctorArgs) -> DoctorReport {
    let root = Root::host();
    let need = LoopNeeds::of(cfg, a.cores.map(|c| c.0));
    let iceoryx2 = domain_facts(a.clean);
    let before = root.read_raw("proc/stat");
    let probe = probe::run(cfg, &need, a.duration);
    let after = root.read_raw("proc/stat");
    let host = HostProfile::read(&root);
    let (interrupts, irq_affinity) = irq_facts(&root);
    let facts = Facts {
        cpu_dma_latency: cpu_dma_latency_writable(),
        interrupts,
        irq_affinity,
        uptime_s: root.read("proc/uptime").and_then(|s| s.split_whitespace().next()?.parse().ok()),
        stat: before.zip(after),
        domain: Some(iceoryx2.clone()),
        probe: Some(probe.clone()),
        user: user_name(&host),
    };
    let checks = checks::all(&host, &need, &facts);
    let verdict = checks.iter().map(|c| c.verdict).max().unwrap_or(Verdict::Ok);
    DoctorReport { checks, verdict, host, probe: Some(probe), iceoryx2: Some(iceoryx2) }
}

/// The report as people read it: one check a line, its remedy under it.
pub fn render(r: &DoctorReport) -> String {
    let mut s = format!("quadstep doctor: {}\n", r.host.summary());
    let width = r.checks.iter().map(|c| c.id.len()).max().unwrap_or(0);
    for c in &r.checks {
        s.push_str(&format!("{:<4}  {:<width$}  {}\n", c.verdict.word(), c.id, c.found));
        if let Some(fix) = &c.remedy {
            s.push_str(&format!("{:<4}  {:<width$}  fix: {fix}\n", "", ""));
        }
    }
    let (w, f) = r.checks.iter().fold((0, 0), |(w, f), c| match c.verdict {
        Verdict::Warn => (w + 1, f),
        Verdict::Fail => (w, f + 1),
        Verdict::Ok => (w, f),
    });
    s.push_str(&match r.verdict {
        Verdict::Fail => format!("verdict: this host cannot hold the loop as configured ({f} failed, {w} warned)\n"),
        Verdict::Warn => format!("verdict: this host can hold the loop; {w} check(s) say what would make it surer\n"),
        Verdict::Ok => "verdict: this host can hold the loop\n".to_string(),
    });
    s
}

/// `quadstep doctor`: prints the report; exit 1 when a check fails.
pub fn main(cfg: &Config, a: &DoctorArgs) -> anyhow::Result<ExitCode> {
    if !a.json {
        eprintln!("quadstep doctor: probing cores for {:.1} s per wait …", a.duration);
    }
    let r = doctor(cfg, a);
    if a.json {
        println!("{}", serde_json::to_string_pretty(&r)?);
    } else {
        print!("{}", render(&r));
    }
    Ok(if r.verdict == Verdict::Fail { ExitCode::from(runtime::outcome::EXIT_OTHER) } else { ExitCode::SUCCESS })
}
