//! The host profile: what this computer is, read from `/proc` and `/sys` only, so that every
//! fact can be read from a fixture tree in a test (a [`Root`] other than `/`).
//!
//! Nothing here fails: a file that is absent or unreadable (a kernel without cpufreq, a
//! container without `/sys/kernel/debug`) leaves its field `None` or empty, and the checks
//! ([`super::checks`]) say "not exposed" for it.

use serde::{Deserialize, Serialize};
use std::io::Read;
use std::path::{Path, PathBuf};

/// `CAP_IPC_LOCK`: lock memory beyond `RLIMIT_MEMLOCK` (mlockall).
const CAP_IPC_LOCK: u32 = 14;
/// `CAP_SYS_NICE`: real-time scheduling beyond `RLIMIT_RTPRIO`.
const CAP_SYS_NICE: u32 = 23;

/// Where `/proc` and `/sys` are read: `/` on a real host, a fixture tree in tests.
#[derive(Debug, Clone)]
pub struct Root(pub PathBuf);

impl Root {
    /// The running host.
    pub fn host() -> Self {
        Self(PathBuf::from("/"))
    }

    /// The path of `rel` (written without its leading `/`) under this root.
    pub fn path(&self, rel: &str) -> PathBuf {
        self.0.join(rel.trim_start_matches('/'))
    }

    /// A file's text, trimmed; `None` when it cannot be read.
    pub fn read(&self, rel: &str) -> Option<String> {
        std::fs::read_to_string(self.path(rel)).ok().map(|s| s.trim().to_string())
    }

    /// A file's text, untrimmed (multi-line tables).
    pub fn read_raw(&self, rel: &str) -> Option<String> {
        std::fs::read_to_string(self.path(rel)).ok()
    }
}

/// The host, as a report carries it (`report.json`, `bench.json`, `quadstep doctor --json`).
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct HostProfile {
    /// The host's name.
    pub hostname: Option<String>,
    /// The board or machine (device tree model, DMI product) and the CPU model.
    pub model: Model,
    /// The kernel.
    pub kernel: Kernel,
    /// The CPU cores.
    pub cores: Cores,
    /// The kernel's real-time bandwidth limit.
    pub rt_throttling: RtThrottling,
    /// What this user may do.
    pub rights: Rights,
    /// The control group this process runs in.
    pub cgroup: Cgroup,
    /// Memory settings that matter to a real-time loop.
    pub memory: Memory,
}

/// What the machine is.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct Model {
    /// The board (`/sys/firmware/devicetree/base/model`, e.g. "Raspberry Pi 5 Model B Rev 1.0")
    /// or the DMI vendor and product; `None` when neither is exposed (many VMs).
    pub board: Option<String>,
    /// The CPU (`model name` of `/proc/cpuinfo`, or its `Hardware`/`Model` line on Arm).
    pub cpu: Option<String>,
}

/// The kernel and its preemption model.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct Kernel {
    /// `uname -r`.
    pub release: Option<String>,
    /// `uname -v` (its build flags name the preemption model).
    pub version: Option<String>,
    /// The architecture this binary runs on.
    pub arch: String,
    /// The preemption model.
    pub preemption: Preemption,
    /// `CONFIG_HZ`, the scheduler tick (hrtimers do not depend on it), when the config is readable.
    pub hz: Option<u32>,
    /// `CONFIG_NO_HZ_FULL`: whether `nohz_full=` can take effect (`None`: config not readable).
    pub no_hz_full: Option<bool>,
}

/// The kernel's preemption model, and for `PREEMPT_DYNAMIC` the mode it runs in now.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct Preemption {
    /// `rt` (PREEMPT_RT), `dynamic` (PREEMPT_DYNAMIC), `full`, `voluntary`, `none` or `unknown`.
    pub model: String,
    /// The mode in effect: `full`, `lazy`, `voluntary`, `none` (the model itself when not dynamic).
    pub mode: Option<String>,
    /// Where the mode was read: `debugfs`, `kernel command line`, `kernel config default`, `uname`.
    pub mode_from: Option<String>,
}

/// The CPU cores.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct Cores {
    /// Online cores.
    pub online: Vec<usize>,
    /// `smt/control`: on, off, forceoff, notsupported.
    pub smt: Option<String>,
    /// Cores isolated from the scheduler (`isolcpus=`, `/sys/devices/system/cpu/isolated`).
    pub isolated: Vec<usize>,
    /// Cores without the scheduler tick (`nohz_full=`).
    pub nohz_full: Vec<usize>,
    /// Cores whose RCU callbacks run elsewhere (`rcu_nocbs=`).
    pub rcu_nocbs: Vec<usize>,
    /// Each online core.
    pub each: Vec<Core>,
}

/// One core.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct Core {
    /// Its number.
    pub core: usize,
    /// Its SMT siblings, itself included (`topology/thread_siblings_list`).
    pub siblings: Vec<usize>,
    /// Its cpufreq governor; `None` when cpufreq is not exposed (fixed clock, most VMs).
    pub governor: Option<String>,
    /// Its idle states (`cpuidle/state*`), shallowest first.
    pub idle_states: Vec<IdleState>,
}

/// One idle state (C-state) of a core.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct IdleState {
    /// Its name (POLL, C1, C6, WFI …).
    pub name: String,
    /// The exit latency (µs).
    pub latency_us: u64,
    /// Disabled by the administrator.
    pub disabled: bool,
}

/// `/proc/sys/kernel/sched_rt_runtime_us` of `sched_rt_period_us`, and the fair server.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct RtThrottling {
    /// Real-time tasks may run this long in each period (µs); −1: no limit.
    pub runtime_us: Option<i64>,
    /// The period (µs).
    pub period_us: Option<i64>,
    /// Kernels with the deadline "fair server" (6.12 and later): its runtime on core 0 (ns of
    /// each period reserved for normal tasks, which stops a spinning real-time thread as the
    /// RT limit does); `None` when debugfs does not show it.
    pub fair_server_ns: Option<u64>,
}

impl RtThrottling {
    /// How long of every period a spinning SCHED_FIFO thread is stopped (µs); 0 when unlimited.
    pub fn stopped_us(&self) -> Option<i64> {
        match (self.runtime_us, self.period_us) {
            (Some(r), _) if r < 0 => Some(0),
            (Some(r), Some(p)) => Some((p - r).max(0)),
            _ => None,
        }
    }
}

/// What this user's processes may do.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct Rights {
    /// The effective uid.
    pub euid: Option<u32>,
    /// `RLIMIT_RTPRIO` (soft): the highest SCHED_FIFO priority without a capability.
    pub rtprio_limit: Option<Limit>,
    /// `RLIMIT_MEMLOCK` (soft), bytes.
    pub memlock_limit: Option<Limit>,
    /// `CAP_SYS_NICE` in the effective set.
    pub cap_sys_nice: bool,
    /// `CAP_IPC_LOCK` in the effective set.
    pub cap_ipc_lock: bool,
}

/// A resource limit: a number or unlimited.
#[derive(Debug, Clone, Copy, Serialize, Deserialize, PartialEq, Eq)]
#[serde(rename_all = "lowercase")]
pub enum Limit {
    /// No limit.
    Unlimited,
    /// At most this much.
    #[serde(untagged)]
    Value(u64),
}

impl Limit {
    /// Whether the limit allows `need`.
    pub fn allows(self, need: u64) -> bool {
        match self {
            Limit::Unlimited => true,
            Limit::Value(v) => v >= need,
        }
    }
}

impl std::fmt::Display for Limit {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Limit::Unlimited => f.write_str("unlimited"),
            Limit::Value(v) => write!(f, "{v}"),
        }
    }
}

impl Rights {
    /// Whether SCHED_FIFO at `priority` would be granted: `CAP_SYS_NICE` (which root has, unless
    /// a container dropped it) or an rtprio limit at or above it. (A cgroup without real-time
    /// runtime can still refuse it: [`Cgroup`].)
    pub fn sched_fifo(&self, priority: i32) -> bool {
        self.cap_sys_nice || self.rtprio_limit.is_some_and(|l| l.allows(priority.max(0) as u64))
    }

    /// Whether locking `need` bytes would be granted: `CAP_IPC_LOCK` (root has it) or a memlock
    /// limit at or above it.
    pub fn mlock(&self, need: u64) -> bool {
        self.cap_ipc_lock || self.memlock_limit.is_some_and(|l| l.allows(need))
    }
}

/// The process's control group.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct Cgroup {
    /// The cgroup v2 path (`0::/…` of `/proc/self/cgroup`), when there is one.
    pub v2_path: Option<String>,
    /// Its `cpu.max` ("max 100000", or a quota and period in µs); on cgroup v1, the cpu group's
    /// `cpu.cfs_quota_us` and `cpu.cfs_period_us` written the same way.
    pub cpu_max: Option<String>,
    /// Its `cpuset.cpus.effective`: the cores this process may run on.
    pub cpuset: Option<Vec<usize>>,
    /// Its `memory.max` (cgroup v1: the memory group's `memory.limit_in_bytes`, when it limits).
    pub memory_max: Option<String>,
    /// cgroup v1 with real-time group scheduling: the group's `cpu.rt_runtime_us` (0 refuses
    /// SCHED_FIFO even to root, as in a container started without `--cpu-rt-runtime`).
    pub v1_rt_runtime_us: Option<i64>,
    /// The v1 group the runtime was read for.
    pub v1_cpu_path: Option<String>,
}

impl Cgroup {
    /// The CPU quota as cores (quota / period), when `cpu.max` sets one.
    pub fn cpu_quota_cores(&self) -> Option<f64> {
        let mut it = self.cpu_max.as_deref()?.split_whitespace();
        let q: f64 = it.next()?.parse().ok()?;
        let p: f64 = it.next().unwrap_or("100000").parse().ok()?;
        (p > 0.0).then_some(q / p)
    }
}

/// Memory settings.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct Memory {
    /// `SwapTotal` of `/proc/meminfo` (KiB).
    pub swap_kib: Option<u64>,
    /// `MemTotal` (KiB).
    pub total_kib: Option<u64>,
    /// Transparent huge pages: always, madvise or never.
    pub thp: Option<String>,
    /// `/dev/shm`: size (bytes).
    pub shm_size: Option<u64>,
    /// `/dev/shm`: free for this user (bytes).
    pub shm_free: Option<u64>,
}

impl HostProfile {
    /// Reads the profile under `root`.
    pub fn read(root: &Root) -> Self {
        let cmdline = root.read("proc/cmdline").unwrap_or_default();
        let release = root.read("proc/sys/kernel/osrelease");
        let config = kernel_config(root, release.as_deref());
        let online = root.read("sys/devices/system/cpu/online").map(|s| cpu_list(&s)).unwrap_or_default();
        let isolated = {
            let mut v = root.read("sys/devices/system/cpu/isolated").map(|s| cpu_list(&s)).unwrap_or_default();
            if v.is_empty() {
                v = kernel_arg(&cmdline, "isolcpus").map(|s| isolcpus_domain(&s)).unwrap_or_default();
            }
            v
        };
        let nohz_full = {
            let mut v = root.read("sys/devices/system/cpu/nohz_full").map(|s| cpu_list(&s)).unwrap_or_default();
            if v.is_empty() {
                v = kernel_arg(&cmdline, "nohz_full").map(|s| cpu_list(&s)).unwrap_or_default();
            }
            v
        };
        let each = online.iter().map(|&c| read_core(root, c)).collect();
        let status = root.read_raw("proc/self/status").unwrap_or_default();
        let limits = root.read_raw("proc/self/limits").unwrap_or_default();
        let cap_eff = status_field(&status, "CapEff").and_then(|s| u64::from_str_radix(s.trim(), 16).ok());
        let meminfo = root.read_raw("proc/meminfo").unwrap_or_default();
        let shm = statvfs(&root.path("dev/shm"));
        HostProfile {
            hostname: root.read("proc/sys/kernel/hostname"),
            model: Model { board: board(root), cpu: cpu_model(&root.read_raw("proc/cpuinfo").unwrap_or_default()) },
            kernel: Kernel {
                preemption: preemption(
                    root,
                    root.read("proc/sys/kernel/version").as_deref(),
                    &cmdline,
                    config.as_deref(),
                ),
                release,
                version: root.read("proc/sys/kernel/version"),
                arch: std::env::consts::ARCH.to_string(),
                hz: config.as_deref().and_then(|c| config_value(c, "CONFIG_HZ")).and_then(|v| v.parse().ok()),
                no_hz_full: config.as_deref().map(|c| config_value(c, "CONFIG_NO_HZ_FULL").as_deref() == Some("y")),
            },
            cores: Cores {
                online,
                smt: root.read("sys/devices/system/cpu/smt/control"),
                isolated,
                nohz_full,
                rcu_nocbs: kernel_arg(&cmdline, "rcu_nocbs").map(|s| cpu_list(&s)).unwrap_or_default(),
                each,
            },
            rt_throttling: RtThrottling {
                runtime_us: root.read("proc/sys/kernel/sched_rt_runtime_us").and_then(|s| s.parse().ok()),
                period_us: root.read("proc/sys/kernel/sched_rt_period_us").and_then(|s| s.parse().ok()),
                fair_server_ns: root
                    .read("sys/kernel/debug/sched/fair_server/cpu0/runtime")
                    .and_then(|s| s.parse().ok()),
            },
            rights: Rights {
                euid: status_field(&status, "Uid")
                    .and_then(|s| s.split_whitespace().nth(1).map(str::to_string))
                    .and_then(|s| s.parse().ok()),
                rtprio_limit: limit(&limits, "Max realtime priority"),
                memlock_limit: limit(&limits, "Max locked memory"),
                cap_sys_nice: cap_eff.is_some_and(|c| (c >> CAP_SYS_NICE) & 1 == 1),
                cap_ipc_lock: cap_eff.is_some_and(|c| (c >> CAP_IPC_LOCK) & 1 == 1),
            },
            cgroup: cgroup(root),
            memory: Memory {
                swap_kib: meminfo_kib(&meminfo, "SwapTotal"),
                total_kib: meminfo_kib(&meminfo, "MemTotal"),
                thp: root.read("sys/kernel/mm/transparent_hugepage/enabled").and_then(|s| bracketed(&s)),
                shm_size: shm.map(|s| s.0),
                shm_free: shm.map(|s| s.1),
            },
        }
    }

    /// One line for a report's header: "Linux 6.18 x86_64 PREEMPT_DYNAMIC (none), AMD EPYC, 2 cores".
    pub fn summary(&self) -> String {
        let k = &self.kernel;
        let mut s = format!("Linux {} {}", k.release.as_deref().unwrap_or("?"), k.arch);
        s.push_str(&format!(", preemption {}", self.kernel.preemption.describe()));
        if let Some(b) = &self.model.board {
            s.push_str(&format!(", {b}"));
        }
        if let Some(c) = &self.model.cpu {
            s.push_str(&format!(", {c}"));
        }
        s.push_str(&format!(", {} cores online", self.cores.online.len()));
        s
    }
}

impl Preemption {
    /// "PREEMPT_DYNAMIC, mode none (kernel config default)", "PREEMPT_RT", …
    pub fn describe(&self) -> String {
        let name = match self.model.as_str() {
            "rt" => "PREEMPT_RT",
            "dynamic" => "PREEMPT_DYNAMIC",
            "full" => "PREEMPT (full)",
            "voluntary" => "voluntary",
            "none" => "none (server)",
            _ => "unknown",
        };
        match (&self.mode, &self.mode_from) {
            (Some(m), Some(from)) if self.model == "dynamic" => format!("{name}, mode {m} ({from})"),
            _ => name.to_string(),
        }
    }
}

/// A core's topology, governor and idle states.
fn read_core(root: &Root, c: usize) -> Core {
    let dir = format!("sys/devices/system/cpu/cpu{c}");
    let mut idle_states = Vec::new();
    for k in 0..32 {
        let Some(name) = root.read(&format!("{dir}/cpuidle/state{k}/name")) else { break };
        idle_states.push(IdleState {
            name,
            latency_us: root.read(&format!("{dir}/cpuidle/state{k}/latency")).and_then(|s| s.parse().ok()).unwrap_or(0),
            disabled: root.read(&format!("{dir}/cpuidle/state{k}/disable")).is_some_and(|s| s == "1"),
        });
    }
    Core {
        core: c,
        siblings: root
            .read(&format!("{dir}/topology/thread_siblings_list"))
            .map(|s| cpu_list(&s))
            .filter(|v| !v.is_empty())
            .unwrap_or_else(|| vec![c]),
        governor: root.read(&format!("{dir}/cpufreq/scaling_governor")),
        idle_states,
    }
}

/// The board: the device tree's model (Raspberry Pi, Jetson), else DMI vendor and product.
fn board(root: &Root) -> Option<String> {
    if let Some(m) = root.read("sys/firmware/devicetree/base/model") {
        let m = m.trim_end_matches('\0').trim().to_string();
        if !m.is_empty() {
            return Some(m);
        }
    }
    let v = root.read("sys/class/dmi/id/sys_vendor").filter(|s| !s.is_empty());
    let p = root.read("sys/class/dmi/id/product_name").filter(|s| !s.is_empty());
    match (v, p) {
        (Some(v), Some(p)) => Some(format!("{v} {p}")),
        (v, p) => v.or(p),
    }
}

/// The CPU model from `/proc/cpuinfo`: `model name` (x86, some Arm), else `Hardware`, else `Model`.
pub fn cpu_model(cpuinfo: &str) -> Option<String> {
    for key in ["model name", "Hardware", "Model"] {
        for line in cpuinfo.lines() {
            if let Some((k, v)) = line.split_once(':') {
                if k.trim() == key && !v.trim().is_empty() {
                    return Some(v.trim().to_string());
                }
            }
        }
    }
    None
}

/// The kernel's build config: `/proc/config.gz` (gzip), else `/boot/config-<release>`.
fn kernel_config(root: &Root, release: Option<&str>) -> Option<String> {
    if let Ok(f) = std::fs::File::open(root.path("proc/config.gz")) {
        let mut s = String::new();
        if flate2::read::GzDecoder::new(f).read_to_string(&mut s).is_ok() {
            return Some(s);
        }
    }
    release.and_then(|r| root.read_raw(&format!("boot/config-{r}")))
}

/// `KEY=value` of a kernel config; `None` for "is not set" and absent keys.
pub fn config_value(config: &str, key: &str) -> Option<String> {
    config.lines().find_map(|l| l.strip_prefix(key)?.strip_prefix('=').map(|v| v.trim_matches('"').to_string()))
}

/// The preemption model and mode, from the most direct source available.
pub fn preemption(root: &Root, version: Option<&str>, cmdline: &str, config: Option<&str>) -> Preemption {
    let v = version.unwrap_or("");
    let flag = |k: &str| config.is_some_and(|c| config_value(c, k).as_deref() == Some("y"));
    let rt = root.read("sys/kernel/realtime").is_some_and(|s| s == "1")
        || v.split_whitespace().any(|w| w == "PREEMPT_RT")
        || flag("CONFIG_PREEMPT_RT");
    if rt {
        return Preemption { model: "rt".into(), mode: Some("full".into()), mode_from: Some("PREEMPT_RT".into()) };
    }
    let dynamic = v.split_whitespace().any(|w| w == "PREEMPT_DYNAMIC") || flag("CONFIG_PREEMPT_DYNAMIC");
    if dynamic {
        // debugfs: "none voluntary (full) lazy", the mode in parentheses.
        let (mode, from) = if let Some(m) = root.read("sys/kernel/debug/sched/preempt").and_then(|s| parenthesised(&s))
        {
            (Some(m), "debugfs")
        } else if let Some(m) = kernel_arg(cmdline, "preempt") {
            (Some(m), "kernel command line")
        } else if let Some(m) = config.and_then(default_preempt_mode) {
            (Some(m.to_string()), "kernel config default")
        } else {
            (None, "unknown")
        };
        return Preemption { model: "dynamic".into(), mode, mode_from: Some(from.into()) };
    }
    let word = |w: &str| v.split_whitespace().any(|x| x == w);
    let model = if word("PREEMPT") || flag("CONFIG_PREEMPT") {
        "full"
    } else if flag("CONFIG_PREEMPT_VOLUNTARY") {
        "voluntary"
    } else if flag("CONFIG_PREEMPT_NONE") {
        "none"
    } else {
        "unknown"
    };
    let known = model != "unknown";
    Preemption {
        model: model.into(),
        mode: known.then(|| model.to_string()),
        mode_from: known.then(|| if word("PREEMPT") { "uname" } else { "kernel config" }.to_string()),
    }
}

/// The mode a PREEMPT_DYNAMIC kernel boots in without `preempt=`: its config's choice.
fn default_preempt_mode(config: &str) -> Option<&'static str> {
    let y = |k: &str| config_value(config, k).as_deref() == Some("y");
    if y("CONFIG_PREEMPT_NONE") {
        Some("none")
    } else if y("CONFIG_PREEMPT_VOLUNTARY") {
        Some("voluntary")
    } else if y("CONFIG_PREEMPT_LAZY") {
        Some("lazy")
    } else if y("CONFIG_PREEMPT") {
        Some("full")
    } else {
        None
    }
}

/// The value of `key=` on the kernel command line (the last one wins, as in the kernel).
pub fn kernel_arg(cmdline: &str, key: &str) -> Option<String> {
    cmdline
        .split_whitespace()
        .take_while(|w| *w != "--")
        .filter_map(|w| w.strip_prefix(key)?.strip_prefix('=').map(str::to_string))
        .last()
}

/// A CPU list ("0-3,8,10-11"; `isolcpus=` flags such as "domain,managed_irq" are skipped;
/// "(null)" and garbage give nothing).
pub fn cpu_list(s: &str) -> Vec<usize> {
    let mut v = Vec::new();
    for part in s.trim().split(',') {
        let part = part.trim();
        let range = match part.split_once('-') {
            Some((a, b)) => a.parse::<usize>().ok().zip(b.parse::<usize>().ok()),
            None => part.parse::<usize>().ok().map(|a| (a, a)),
        };
        if let Some((a, b)) = range {
            if a <= b && b < 65_536 {
                v.extend(a..=b);
            }
        }
    }
    v.sort_unstable();
    v.dedup();
    v
}

/// The cores `isolcpus=` takes out of the scheduler's domains: its list when it has no flags or
/// the `domain` flag; none for `isolcpus=nohz,…` or `managed_irq,…` alone.
pub fn isolcpus_domain(arg: &str) -> Vec<usize> {
    let flags: Vec<&str> =
        arg.split(',').filter(|p| p.chars().next().is_some_and(|c| c.is_ascii_alphabetic())).collect();
    if flags.is_empty() || flags.contains(&"domain") {
        cpu_list(arg)
    } else {
        Vec::new()
    }
}

/// Writes a core list the way the kernel takes it ("0-3,8").
pub fn cpu_list_text(cores: &[usize]) -> String {
    let mut v = cores.to_vec();
    v.sort_unstable();
    v.dedup();
    let mut out = Vec::new();
    let mut i = 0;
    while i < v.len() {
        let mut j = i;
        while j + 1 < v.len() && v[j + 1] == v[j] + 1 {
            j += 1;
        }
        out.push(if i == j { v[i].to_string() } else { format!("{}-{}", v[i], v[j]) });
        i = j + 1;
    }
    out.join(",")
}

/// The word in square brackets ("always [madvise] never" → madvise).
fn bracketed(s: &str) -> Option<String> {
    let a = s.find('[')?;
    let b = s[a..].find(']')? + a;
    Some(s[a + 1..b].to_string())
}

/// The word in parentheses ("none voluntary (full) lazy" → full).
fn parenthesised(s: &str) -> Option<String> {
    let a = s.find('(')?;
    let b = s[a..].find(')')? + a;
    Some(s[a + 1..b].to_string())
}

/// A field of `/proc/self/status` ("CapEff:\t000001ff…").
fn status_field<'a>(status: &'a str, key: &str) -> Option<&'a str> {
    status.lines().find_map(|l| l.strip_prefix(key)?.strip_prefix(':')).map(str::trim)
}

/// The soft limit of a row of `/proc/self/limits` ("Max locked memory  8388608  8388608  bytes").
pub fn limit(limits: &str, name: &str) -> Option<Limit> {
    let rest = limits.lines().find_map(|l| l.strip_prefix(name))?;
    match rest.split_whitespace().next()? {
        "unlimited" => Some(Limit::Unlimited),
        n => n.parse().ok().map(Limit::Value),
    }
}

/// A `/proc/meminfo` row in KiB.
fn meminfo_kib(meminfo: &str, key: &str) -> Option<u64> {
    status_field(meminfo, key)?.split_whitespace().next()?.parse().ok()
}

/// (size, free to an unprivileged user) of the file system at `path`, bytes.
fn statvfs(path: &Path) -> Option<(u64, u64)> {
    use std::os::unix::ffi::OsStrExt;
    let c = std::ffi::CString::new(path.as_os_str().as_bytes()).ok()?;
    // SAFETY: a zeroed statvfs is valid; `c` is a NUL-terminated path.
    let mut s: libc::statvfs = unsafe { std::mem::zeroed() };
    // SAFETY: valid pointers; statvfs writes only into `s`.
    if unsafe { libc::statvfs(c.as_ptr(), &mut s) } != 0 {
        return None;
    }
    let f = s.f_frsize as u64;
    Some((s.f_blocks as u64 * f, s.f_bavail as u64 * f))
}

/// The process's cgroup: v2 limits, and v1's real-time runtime.
fn cgroup(root: &Root) -> Cgroup {
    let text = root.read_raw("proc/self/cgroup").unwrap_or_default();
    let v2_path = text.lines().find_map(|l| l.strip_prefix("0::")).map(str::to_string);
    // The v2 hierarchy: /sys/fs/cgroup (unified) or /sys/fs/cgroup/unified (hybrid).
    let v2_dir = v2_path.as_ref().and_then(|p| {
        ["sys/fs/cgroup", "sys/fs/cgroup/unified"].iter().find_map(|base| {
            let dir = format!("{base}/{}", p.trim_start_matches('/'));
            root.path(&dir).join("cgroup.controllers").exists().then_some(dir)
        })
    });
    let v2 = |f: &str| v2_dir.as_ref().and_then(|d| root.read(&format!("{d}/{f}")));
    // v1: "N:cpu,cpuacct:/path".
    let v1_cpu_path = v1_group(&text, "cpu");
    let v1 = |path: Option<&String>, bases: &[&str], file: &str| -> Option<String> {
        let p = path?;
        bases.iter().find_map(|base| root.read(&format!("{base}/{}/{file}", p.trim_start_matches('/'))))
    };
    let cpu_bases = ["sys/fs/cgroup/cpu", "sys/fs/cgroup/cpu,cpuacct"];
    let v1_rt_runtime_us = v1(v1_cpu_path.as_ref(), &cpu_bases, "cpu.rt_runtime_us").and_then(|s| s.parse().ok());
    // cgroup v1's CPU quota as v2 writes it ("max 100000" or "QUOTA PERIOD").
    let v1_cpu_max = match (
        v1(v1_cpu_path.as_ref(), &cpu_bases, "cpu.cfs_quota_us").and_then(|s| s.parse::<i64>().ok()),
        v1(v1_cpu_path.as_ref(), &cpu_bases, "cpu.cfs_period_us"),
    ) {
        (Some(q), Some(p)) if q > 0 => Some(format!("{q} {p}")),
        _ => None,
    };
    let v1_memory_path = v1_group(&text, "memory");
    // v1 writes "no limit" as the largest page-aligned number.
    let v1_memory_max = v1(v1_memory_path.as_ref(), &["sys/fs/cgroup/memory"], "memory.limit_in_bytes")
        .filter(|s| s.parse::<u64>().is_ok_and(|b| b < 1 << 60));
    Cgroup {
        cpu_max: v2("cpu.max").or(v1_cpu_max),
        cpuset: v2("cpuset.cpus.effective").map(|s| cpu_list(&s)).filter(|v| !v.is_empty()),
        memory_max: v2("memory.max").or(v1_memory_max),
        v2_path,
        v1_rt_runtime_us,
        v1_cpu_path,
    }
}

/// The cgroup v1 group of `controller` in `/proc/self/cgroup` ("N:cpu,cpuacct:/path" → "/path").
fn v1_group(cgroups: &str, controller: &str) -> Option<String> {
    cgroups.lines().find_map(|l| {
        let mut it = l.splitn(3, ':');
        let (_, ctrls, path) = (it.next()?, it.next()?, it.next()?);
        ctrls.split(',').any(|c| c == controller).then(|| path.to_string())
    })
}

/// Per-core busy time from two `/proc/stat` snapshots: the share of each core's time that was
/// not idle (or iowait) between them, by core number.
pub fn busy_between(before: &str, after: &str) -> Vec<(usize, f64)> {
    let parse = |s: &str| -> Vec<(usize, u64, u64)> {
        s.lines()
            .filter_map(|l| {
                let mut it = l.split_whitespace();
                let core: usize = it.next()?.strip_prefix("cpu")?.parse().ok()?;
                let v: Vec<u64> = it.filter_map(|x| x.parse().ok()).collect();
                let total: u64 = v.iter().take(8).sum();
                let idle = v.get(3).copied().unwrap_or(0) + v.get(4).copied().unwrap_or(0);
                Some((core, total, idle))
            })
            .collect()
    };
    let (a, b) = (parse(before), parse(after));
    b.iter()
        .filter_map(|&(core, t1, i1)| {
            let &(_, t0, i0) = a.iter().find(|x| x.0 == core)?;
            let dt = t1.checked_sub(t0)?;
            let di = i1.checked_sub(i0)?;
            (dt > 0).then(|| (core, 1.0 - di.min(dt) as f64 / dt as f64))
        })
        .collect()
}

/// One row of `/proc/interrupts`: its name, the count on each core, and its description.
#[derive(Debug, Clone, PartialEq)]
pub struct Irq {
    /// The irq number or name (NMI, LOC, …).
    pub irq: String,
    /// Count per core, in the column order of the header.
    pub per_core: Vec<(usize, u64)>,
    /// The device or kind.
    pub what: String,
}

/// The cores of `/proc/interrupts`' header ("CPU0 CPU1 …").
pub fn interrupt_cores(text: &str) -> Vec<usize> {
    text.lines()
        .next()
        .map(|h| h.split_whitespace().filter_map(|c| c.strip_prefix("CPU")?.parse().ok()).collect())
        .unwrap_or_default()
}

/// Parses `/proc/interrupts`.
pub fn interrupts(text: &str) -> Vec<Irq> {
    let mut lines = text.lines();
    let Some(header) = lines.next() else { return Vec::new() };
    let cols: Vec<usize> = header.split_whitespace().filter_map(|c| c.strip_prefix("CPU")?.parse().ok()).collect();
    lines
        .filter_map(|l| {
            let (irq, rest) = l.split_once(':')?;
            let mut words = rest.split_whitespace().peekable();
            let mut per_core = Vec::new();
            for &c in &cols {
                match words.peek().and_then(|w| w.parse::<u64>().ok()) {
                    Some(n) => {
                        per_core.push((c, n));
                        words.next();
                    }
                    None => break,
                }
            }
            let what = words.collect::<Vec<_>>().join(" ");
            Some(Irq { irq: irq.trim().to_string(), per_core, what })
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cpu_lists_parse_as_the_kernel_writes_them() {
        assert_eq!(cpu_list("0-3,8,10-11\n"), [0, 1, 2, 3, 8, 10, 11]);
        assert_eq!(cpu_list("domain,managed_irq,2-3"), [2, 3]);
        assert_eq!(cpu_list("(null)"), Vec::<usize>::new());
        assert_eq!(cpu_list(""), Vec::<usize>::new());
        assert_eq!(cpu_list("3-1"), Vec::<usize>::new());
        assert_eq!(cpu_list_text(&[3, 0, 1, 2, 8, 10, 11]), "0-3,8,10-11");
        assert_eq!(cpu_list_text(&[]), "");
    }

    #[test]
    fn kernel_arguments_and_config_values() {
        let cmd = "quiet isolcpus=1 preempt=full isolcpus=2-3 -- init=isolcpus=9";
        assert_eq!(kernel_arg(cmd, "isolcpus").as_deref(), Some("2-3"));
        assert_eq!(kernel_arg(cmd, "preempt").as_deref(), Some("full"));
        assert_eq!(kernel_arg(cmd, "nohz_full"), None);
        let cfg = "CONFIG_HZ=250\n# CONFIG_PREEMPT is not set\nCONFIG_PREEMPT_NONE=y\nCONFIG_LOCALVERSION=\"-v8\"\n";
        assert_eq!(config_value(cfg, "CONFIG_HZ").as_deref(), Some("250"));
        assert_eq!(config_value(cfg, "CONFIG_PREEMPT"), None);
        assert_eq!(config_value(cfg, "CONFIG_LOCALVERSION").as_deref(), Some("-v8"));
        assert_eq!(default_preempt_mode(cfg), Some("none"));
    }

    #[test]
    fn limits_status_and_cpuinfo_rows() {
        let limits = "Limit                     Soft Limit           Hard Limit           Units     \n\
                      Max locked memory         8388608              8388608              bytes     \n\
                      Max realtime priority     unlimited            unlimited            \n";
        assert_eq!(limit(limits, "Max locked memory"), Some(Limit::Value(8_388_608)));
        assert_eq!(limit(limits, "Max realtime priority"), Some(Limit::Unlimited));
        assert_eq!(limit(limits, "Max nice priority"), None);
        assert_eq!(cpu_model("processor\t: 0\nmodel name\t: AMD EPYC\n").as_deref(), Some("AMD EPYC"));
        assert_eq!(
            cpu_model("processor : 0\nBogoMIPS : 108\nModel : Raspberry Pi 5\n").as_deref(),
            Some("Raspberry Pi 5")
        );
        assert_eq!(bracketed("always [madvise] never").as_deref(), Some("madvise"));
        assert_eq!(parenthesised("none voluntary (full) lazy").as_deref(), Some("full"));
    }

    #[test]
    fn busy_share_from_two_stat_snapshots() {
        let a = "cpu  10 0 10 80 0 0 0 0 0 0\ncpu0 0 0 0 100 0 0 0 0 0 0\ncpu1 50 0 0 50 0 0 0 0 0 0\n";
        let b = "cpu  10 0 10 80 0 0 0 0 0 0\ncpu0 25 0 25 150 0 0 0 0 0 0\ncpu1 150 0 0 50 0 0 0 0 0 0\n";
        let busy = busy_between(a, b);
        assert_eq!(busy.len(), 2, "the aggregate row is not a core");
        assert!((busy[0].1 - 0.5).abs() < 1e-12 && busy[0].0 == 0);
        assert!((busy[1].1 - 1.0).abs() < 1e-12 && busy[1].0 == 1);
        assert!(busy_between(b, a).is_empty(), "counters never run backwards");
    }

    #[test]
    fn interrupts_table() {
        let t = "           CPU0       CPU1       \n 24:          1          0  IO-APIC   5-edge      ACPI:Ged\n\
                 LOC:     123456      654321   Local timer interrupts\nERR:          0\n";
        let v = interrupts(t);
        assert_eq!(v.len(), 3);
        assert_eq!(v[0].irq, "24");
        assert_eq!(v[0].per_core, [(0, 1), (1, 0)]);
        assert_eq!(v[0].what, "IO-APIC 5-edge ACPI:Ged");
        assert_eq!(v[1].per_core, [(0, 123_456), (1, 654_321)]);
        assert_eq!(v[2].per_core, [(0, 0)]);
    }

    #[test]
    fn the_real_files_of_this_machine_parse_as_the_system_calls_report() {
        let p = HostProfile::read(&Root::host());
        // SAFETY: a zeroed utsname is valid; uname fills it.
        let mut u: libc::utsname = unsafe { std::mem::zeroed() };
        // SAFETY: valid pointer.
        assert_eq!(unsafe { libc::uname(&mut u) }, 0);
        // SAFETY: uname NUL-terminates release.
        let release = unsafe { std::ffi::CStr::from_ptr(u.release.as_ptr()) }.to_string_lossy().into_owned();
        assert_eq!(p.kernel.release.as_deref(), Some(release.as_str()));
        // SAFETY: sysconf has no preconditions.
        let online = unsafe { libc::sysconf(libc::_SC_NPROCESSORS_ONLN) } as usize;
        assert_eq!(p.cores.online.len(), online);
        assert_eq!(p.cores.each.len(), online);
        for c in &p.cores.each {
            assert!(c.siblings.contains(&c.core), "{c:?}");
        }
        let rl = |r| {
            // SAFETY: a zeroed rlimit is valid; getrlimit fills it.
            let mut l: libc::rlimit = unsafe { std::mem::zeroed() };
            // SAFETY: valid pointer.
            assert_eq!(unsafe { libc::getrlimit(r, &mut l) }, 0);
            if l.rlim_cur == libc::RLIM_INFINITY {
                Limit::Unlimited
            } else {
                Limit::Value(l.rlim_cur)
            }
        };
        assert_eq!(p.rights.rtprio_limit, Some(rl(libc::RLIMIT_RTPRIO)));
        assert_eq!(p.rights.memlock_limit, Some(rl(libc::RLIMIT_MEMLOCK)));
        // SAFETY: geteuid has no preconditions.
        assert_eq!(p.rights.euid, Some(unsafe { libc::geteuid() }));
        let raw: Option<i64> =
            std::fs::read_to_string("/proc/sys/kernel/sched_rt_runtime_us").ok().and_then(|s| s.trim().parse().ok());
        assert_eq!(p.rt_throttling.runtime_us, raw);
        assert!(p.memory.shm_size.is_some(), "/dev/shm is a file system here");
        assert_ne!(p.kernel.preemption.model, "", "a model is always named");
    }
}
