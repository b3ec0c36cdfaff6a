//! The checks of `quadstep doctor`: each turns facts of the [`HostProfile`] (and the probe, the
//! iceoryx2 domain, the interrupt table) into one line: what was found, a verdict and, when the
//! verdict is not ok, the exact remedy. Pure functions of their inputs, so that every case is
//! tested against a fixture.

use super::host::{busy_between, cpu_list_text, interrupts, HostProfile};
use super::needs::LoopNeeds;
use super::probe::ProbeResult;
use common::config::WaitStrategy;
use serde::Serialize;

/// Bytes of `/dev/shm` one instance needs free. Measured: a default `quadstep fly` holds 22
/// segments of 41 271 bytes in all (the sizes in `/dev/shm` during the flight); 1 MiB leaves
/// room for a second instance and larger buffers.
pub const INSTANCE_SHM_BYTES: u64 = 1 << 20;

/// Bytes the larger side locks with mlockall. Measured: `VmLck` of the plant process during a
/// default `quadstep fly` is 92 864 KiB (the controller's 26 592 KiB); rounded up.
pub const MLOCK_BYTES: u64 = 128 << 20;

/// A share of wakes past the budget up to which the host counts as meeting it.
pub const OK_MISS_SHARE: f64 = 0.001;
/// A share of wakes past the budget above which the host cannot meet it (`quadstep fly` warns
/// from 1 % of ticks missed).
pub const FAIL_MISS_SHARE: f64 = 0.01;

/// An idle state whose exit takes longer than this share of the budget is worth disabling.
const DEEP_IDLE_SHARE: f64 = 0.1;

/// An interrupt this often on a loop core (per second) is worth moving.
const BUSY_IRQ_PER_S: f64 = 100.0;

/// A check's verdict.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Verdict {
    /// Nothing to do.
    Ok,
    /// The loop runs, with a cost worth knowing (and a remedy).
    Warn,
    /// The host cannot meet the configured budget, or the loop cannot start.
    Fail,
}

impl Verdict {
    /// "ok", "warn", "fail".
    pub fn word(self) -> &'static str {
        match self {
            Verdict::Ok => "ok",
            Verdict::Warn => "warn",
            Verdict::Fail => "fail",
        }
    }
}

/// One line of the doctor's report.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct Check {
    /// A short stable name (`kernel`, `sched_fifo`, …).
    pub id: &'static str,
    /// The verdict.
    pub verdict: Verdict,
    /// What was found, in words.
    pub found: String,
    /// What to change, exactly; `None` when the verdict is ok.
    pub remedy: Option<String>,
}

fn check(id: &'static str, verdict: Verdict, found: impl Into<String>, remedy: Option<String>) -> Check {
    let remedy = if verdict == Verdict::Ok { None } else { remedy };
    Check { id, verdict, found: found.into(), remedy }
}

/// A refused real-time step: warn, or fail when `realtime.required`.
fn refused(need: &LoopNeeds) -> Verdict {
    if need.required {
        Verdict::Fail
    } else {
        Verdict::Warn
    }
}

/// The state of this user's iceoryx2 domain (read-only).
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct DomainFacts {
    /// The root directory.
    pub root: String,
    /// The segment prefix.
    pub prefix: String,
    /// `None` when the domain is usable (or not made yet); else why not, with what to do.
    pub problem: Option<String>,
    /// Whether the root exists yet.
    pub exists: bool,
    /// Nodes alive, by name.
    pub alive: Vec<String>,
    /// Dead nodes whose resources are still there.
    pub dead: usize,
    /// Dead nodes removed by `--clean`.
    pub cleaned: usize,
    /// Why `--clean` could not remove a dead node's resources, in words.
    pub clean_failures: Vec<String>,
    /// Nodes this user may not inspect, or left half-made.
    pub unknown: usize,
    /// This user's segments in `/dev/shm`.
    pub segments: usize,
    /// Their total size (bytes).
    pub segment_bytes: u64,
}

/// Everything the checks read besides the profile.
#[derive(Debug, Clone, Default)]
pub struct Facts {
    /// `/dev/cpu_dma_latency`: `None` when the kernel has none, else whether this user may write it.
    pub cpu_dma_latency: Option<bool>,
    /// `/proc/interrupts`.
    pub interrupts: Option<String>,
    /// `/proc/irq/<n>/smp_affinity_list` by irq.
    pub irq_affinity: Vec<(String, Vec<usize>)>,
    /// Seconds since boot.
    pub uptime_s: Option<f64>,
    /// `/proc/stat` before and after the probe.
    pub stat: Option<(String, String)>,
    /// The iceoryx2 domain.
    pub domain: Option<DomainFacts>,
    /// The probe's result.
    pub probe: Option<ProbeResult>,
    /// The user's name, for limits.conf.
    pub user: String,
}

/// Every check, in the order printed.
pub fn all(p: &HostProfile, need: &LoopNeeds, f: &Facts) -> Vec<Check> {
    let mut v = vec![
        kernel(p),
        sched_fifo(p, need, f),
        mlockall(p, need, f),
        rt_throttling(p, need),
        cores(p, need),
        smt(p, need, f),
        isolation(p, need),
        governor(p, need),
        idle_states(p, need, f),
        cpu_dma_latency(need, f),
        irqs(need, f),
        cgroup(p, need),
        swap(p, need, f),
        thp(p),
        shm(p),
    ];
    if let Some(d) = &f.domain {
        v.extend(domain(d));
    }
    if let Some(r) = &f.probe {
        v.extend(probe(r, need));
    }
    v
}

/// The preemption model.
pub fn kernel(p: &HostProfile) -> Check {
    let k = &p.kernel;
    let mut found = format!(
        "Linux {} {}, preemption {}",
        k.release.as_deref().unwrap_or("(release not readable)"),
        k.arch,
        k.preemption.describe()
    );
    if let Some(hz) = k.hz {
        found.push_str(&format!(", HZ {hz} (timers are high-resolution: the tick rate does not limit a 1 kHz loop)"));
    }
    let rt_kernel = "install a PREEMPT_RT kernel (Debian: `sudo apt install linux-image-rt-amd64` or \
                     `linux-image-rt-arm64`; Ubuntu: `sudo pro enable realtime-kernel`; Raspberry Pi OS and Jetson: \
                     the board's kernel rebuilt with CONFIG_PREEMPT_RT, see docs/doctor.md)";
    let mode = k.preemption.mode.as_deref();
    let (verdict, remedy) = match (k.preemption.model.as_str(), mode) {
        ("rt", _) | ("full", _) | ("dynamic", Some("full" | "lazy")) => (Verdict::Ok, None),
        ("dynamic", _) => (
            Verdict::Warn,
            Some(format!(
                "add `preempt=full` to the kernel command line (this kernel is PREEMPT_DYNAMIC: no rebuild), or {rt_kernel}"
            )),
        ),
        _ => (Verdict::Warn, Some(format!("a kernel thread can hold a core for milliseconds: {rt_kernel}"))),
    };
    check("kernel", verdict, found, remedy)
}

/// Why SCHED_FIFO would be granted or refused, and the probe's actual answer.
pub fn sched_fifo(p: &HostProfile, need: &LoopNeeds, f: &Facts) -> Check {
    let Some(prio) = need.sched_fifo else {
        return check("sched_fifo", Verdict::Ok, "not asked for (realtime.sched_fifo = false)", None);
    };
    let r = &p.rights;
    let why = if r.cap_sys_nice {
        "CAP_SYS_NICE".to_string()
    } else {
        format!(
            "RLIMIT_RTPRIO {}{}",
            r.rtprio_limit.map_or("unknown".to_string(), |l| l.to_string()),
            if r.euid == Some(0) { ", root without CAP_SYS_NICE (a container that dropped it)" } else { "" }
        )
    };
    let cg_zero = p.cgroup.v1_rt_runtime_us == Some(0) && p.cgroup.v1_cpu_path.as_deref().is_some_and(|x| x != "/");
    let predicted = r.sched_fifo(prio) && !cg_zero;
    let tried = f.probe.as_ref().map(|x| x.sched_fifo);
    let granted = tried.unwrap_or(predicted);
    let mut found = format!(
        "priority {prio}: {} ({why}{})",
        if granted { "granted" } else { "refused" },
        match tried {
            Some(_) => ", tried by the probe",
            None => ", predicted from the limits",
        }
    );
    if cg_zero {
        found.push_str(&format!(
            "; the cgroup {} has cpu.rt_runtime_us = 0",
            p.cgroup.v1_cpu_path.as_deref().unwrap_or("?")
        ));
    }
    let remedy = if cg_zero {
        format!(
            "give the cgroup real-time time: `echo 950000 | sudo tee /sys/fs/cgroup/cpu{}/cpu.rt_runtime_us` \
             (Docker: `--cap-add=sys_nice --cpu-rt-runtime=950000 --ulimit rtprio=99`)",
            p.cgroup.v1_cpu_path.as_deref().unwrap_or("")
        )
    } else if r.euid == Some(0) {
        "give the container the capability: `--cap-add=sys_nice` (Docker, Podman)".to_string()
    } else {
        format!(
            "add the line `{} - rtprio 99` to /etc/security/limits.conf and log in again (systemd services: \
             `LimitRTPRIO=99`), or give the binary the capability: `sudo setcap cap_sys_nice,cap_ipc_lock+ep {}`",
            f.user,
            exe()
        )
    };
    check("sched_fifo", if granted { Verdict::Ok } else { refused(need) }, found, Some(remedy))
}

/// Whether mlockall of what a process maps would be granted.
pub fn mlockall(p: &HostProfile, need: &LoopNeeds, f: &Facts) -> Check {
    if !need.mlockall {
        return check("mlockall", Verdict::Ok, "not asked for (realtime.mlockall = false)", None);
    }
    let r = &p.rights;
    let why = if r.cap_ipc_lock {
        "CAP_IPC_LOCK".to_string()
    } else {
        format!(
            "RLIMIT_MEMLOCK {} against the {} MiB a process locks",
            r.memlock_limit.map_or("unknown".to_string(), |l| match l {
                super::host::Limit::Unlimited => "unlimited".to_string(),
                super::host::Limit::Value(v) => format!("{:.1} MiB", v as f64 / (1 << 20) as f64),
            }),
            MLOCK_BYTES >> 20
        )
    };
    let tried = f.probe.as_ref().map(|x| x.mlockall);
    let granted = tried.unwrap_or_else(|| r.mlock(MLOCK_BYTES));
    let found = format!(
        "{} ({why}{})",
        if granted { "granted" } else { "refused" },
        if tried.is_some() { ", tried by the probe" } else { ", predicted from the limits" }
    );
    let remedy = format!(
        "add the line `{} - memlock unlimited` to /etc/security/limits.conf and log in again (systemd services: \
         `LimitMEMLOCK=infinity`), or `sudo setcap cap_sys_nice,cap_ipc_lock+ep {}`",
        f.user,
        exe()
    );
    check("mlockall", if granted { Verdict::Ok } else { refused(need) }, found, Some(remedy))
}

/// The kernel's real-time bandwidth limit, and what it does to a loop that never sleeps.
pub fn rt_throttling(p: &HostProfile, need: &LoopNeeds) -> Check {
    let t = &p.rt_throttling;
    let fair = t.fair_server_ns.filter(|&n| n > 0);
    let mut parts = Vec::new();
    let mut fixes = Vec::new();
    match (t.runtime_us, t.stopped_us()) {
        (Some(r), Some(stopped)) if r >= 0 => {
            let period = t.period_us.unwrap_or(1_000_000).max(1);
            let ticks = stopped as f64 * 1e3 / need.period_ns.max(1) as f64;
            parts.push(format!(
                "sched_rt_runtime_us {r} of {period}: a SCHED_FIFO thread that never sleeps is stopped {:.0} ms of \
                 every {:.0} ms (about {ticks:.0} ticks missed each time)",
                stopped as f64 / 1e3,
                period as f64 / 1e3
            ));
            fixes.push(
                "`sudo sysctl -w kernel.sched_rt_runtime_us=-1` (keep it: `kernel.sched_rt_runtime_us = -1` in \
                 /etc/sysctl.d/90-quadstep.conf)",
            );
        }
        (Some(_), _) => parts.push("sched_rt_runtime_us = -1 (off)".to_string()),
        _ => parts.push("sched_rt_runtime_us not readable".to_string()),
    }
    if let Some(n) = fair {
        parts.push(format!(
            "the fair server reserves {:.0} ms of each period on each core for normal tasks, which stops a spinning \
             real-time thread as well",
            n as f64 / 1e6
        ));
        fixes.push("`echo 0 | sudo tee /sys/kernel/debug/sched/fair_server/cpu*/runtime`");
    }
    let what = parts.join("; ");
    if fixes.is_empty() {
        return check("rt_throttling", Verdict::Ok, what, None);
    }
    let spinning: Vec<&str> = ["plant", "controller"]
        .iter()
        .zip(need.waits)
        .filter(|(_, w)| *w == WaitStrategy::Spin)
        .map(|(s, _)| *s)
        .collect();
    let fix = format!("{}, or use the `deadline` wait, which sleeps most of each tick", fixes.join(" and "));
    if !spinning.is_empty() && need.sched_fifo.is_some() {
        let found = format!("{what}; the {} waits by spinning at SCHED_FIFO", spinning.join(" and "));
        return check("rt_throttling", Verdict::Fail, found, Some(fix));
    }
    let found = format!(
        "{what}; the configured waits sleep, so this costs the loop nothing (a busy-polling controller of your own \
         would be stopped: {})",
        fixes.join(" and ")
    );
    check("rt_throttling", Verdict::Ok, found, None)
}

/// The loop's cores exist, are online, allowed by the cpuset and distinct.
pub fn cores(p: &HostProfile, need: &LoopNeeds) -> Check {
    let online = &p.cores.online;
    let [pc, cc] = need.cores;
    let mut found = format!(
        "{} online ({}); the loop takes core {pc} (plant) and core {cc} (controller)",
        online.len(),
        cpu_list_text(online)
    );
    if !need.pin {
        found.push_str(" when pinned (realtime.pin = false: not pinned)");
        return check("cores", Verdict::Ok, found, None);
    }
    let allowed = p.cgroup.cpuset.clone().unwrap_or_else(|| online.clone());
    let missing: Vec<usize> =
        need.distinct_cores().into_iter().filter(|c| !online.contains(c) || !allowed.contains(c)).collect();
    if !missing.is_empty() {
        found.push_str(&format!(
            "; core {} is not online or not in this process's cpuset ({}): that side runs unpinned",
            cpu_list_text(&missing),
            cpu_list_text(&allowed)
        ));
        let fix = format!(
            "choose cores from {}: `--set realtime.plant_core=A --set realtime.ctrl_core=B` (or `--cores A,B` here)",
            cpu_list_text(&allowed)
        );
        return check("cores", refused(need), found, Some(fix));
    }
    if pc == cc {
        found.push_str("; both sides share one core and take turns on it");
        let fix = "give each side its own core: `--set realtime.ctrl_core=B` with B ≠ the plant's core".to_string();
        return check("cores", Verdict::Warn, found, Some(fix));
    }
    check("cores", Verdict::Ok, found, None)
}

/// SMT siblings of the loop's cores: each other's (one physical core) or busy with other work.
pub fn smt(p: &HostProfile, need: &LoopNeeds, f: &Facts) -> Check {
    let smt = p.cores.smt.as_deref().unwrap_or("not exposed");
    let loop_cores = need.distinct_cores();
    let busy = f.stat.as_ref().map(|(a, b)| busy_between(a, b));
    let mut shared = Vec::new();
    let mut others = Vec::new();
    for &c in &loop_cores {
        let Some(core) = p.cores.each.iter().find(|x| x.core == c) else { continue };
        for &s in core.siblings.iter().filter(|&&s| s != c) {
            if loop_cores.contains(&s) {
                if c < s {
                    shared.push((c, s));
                }
            } else {
                others.push((c, s));
            }
        }
    }
    if shared.is_empty() && others.is_empty() {
        return check("smt", Verdict::Ok, format!("the loop's cores have no SMT siblings (smt: {smt})"), None);
    }
    let mut found = Vec::new();
    let mut warn = false;
    for (a, b) in &shared {
        found.push(format!("cores {a} and {b} are SMT siblings: plant and controller share one physical core"));
        warn = true;
    }
    for (c, s) in &others {
        let isolated = p.cores.isolated.contains(s);
        let share = busy.as_ref().and_then(|v| v.iter().find(|x| x.0 == *s)).map(|x| x.1);
        let state = match (share, isolated) {
            (Some(b), _) => format!("was busy {:.0} % during the probe", b * 100.0),
            (None, true) => "is isolated".to_string(),
            (None, false) => "is open to other work".to_string(),
        };
        // An isolated or idle sibling costs little; a busy one slows the loop's core.
        if share.map_or(!isolated, |b| b > 0.05) {
            warn = true;
        }
        found.push(format!("core {s}, the SMT sibling of loop core {c}, {state}"));
    }
    let siblings: Vec<usize> = others.iter().map(|x| x.1).collect();
    let isolate = if siblings.is_empty() {
        String::new()
    } else {
        format!(", isolate the siblings too (`isolcpus=` with {})", cpu_list_text(&siblings))
    };
    let fix = format!(
        "put the loop on cores of distinct physical cores (`--set realtime.plant_core=A --set realtime.ctrl_core=B`)\
         {isolate}, or turn SMT off: `echo off | sudo tee /sys/devices/system/cpu/smt/control`"
    );
    check("smt", if warn { Verdict::Warn } else { Verdict::Ok }, found.join("; "), Some(fix))
}

/// `isolcpus`, `nohz_full` and `rcu_nocbs` for the loop's cores.
pub fn isolation(p: &HostProfile, need: &LoopNeeds) -> Check {
    let c = &p.cores;
    let loop_cores: Vec<usize> = need.distinct_cores().into_iter().filter(|x| c.online.contains(x)).collect();
    if loop_cores.is_empty() {
        return check("isolation", Verdict::Ok, "none of the loop's cores is online (see cores)", None);
    }
    let has = |set: &[usize]| loop_cores.iter().all(|x| set.contains(x));
    let word = |b: bool| if b { "yes" } else { "no" };
    let mut found = format!(
        "loop core(s) {}: isolated {}, nohz_full {}, rcu_nocbs {}",
        cpu_list_text(&loop_cores),
        word(has(&c.isolated)),
        word(has(&c.nohz_full)),
        word(has(&c.rcu_nocbs))
    );
    if p.kernel.no_hz_full == Some(false) && !c.nohz_full.is_empty() {
        found.push_str(" (this kernel is built without CONFIG_NO_HZ_FULL: nohz_full= has no effect)");
    }
    if has(&c.isolated) {
        return check("isolation", Verdict::Ok, found, None);
    }
    let list = cpu_list_text(&loop_cores);
    // nohz_full= needs CONFIG_NO_HZ_FULL; advise it only where it can take effect.
    let nohz = if p.kernel.no_hz_full == Some(false) { String::new() } else { format!(" nohz_full={list}") };
    let rest: Vec<usize> = c.online.iter().copied().filter(|x| !loop_cores.contains(x)).collect();
    let remedy = if rest.is_empty() {
        found.push_str(&format!(
            "; this host has {} cores and the loop takes all of them, so none is left for the system",
            c.online.len()
        ));
        format!(
            "on a host with at least {} cores, boot with `isolcpus=managed_irq,domain,{list}{nohz} \
             rcu_nocbs={list}`; here, run nothing else beside the loop",
            loop_cores.len() + 1
        )
    } else {
        format!(
            "add `isolcpus=managed_irq,domain,{list}{nohz} rcu_nocbs={list} irqaffinity={}` to the kernel \
             command line (Raspberry Pi: /boot/firmware/cmdline.txt; Jetson: the APPEND line of \
             /boot/extlinux/extlinux.conf; GRUB: GRUB_CMDLINE_LINUX in /etc/default/grub, then `sudo update-grub`)",
            cpu_list_text(&rest)
        )
    };
    check("isolation", Verdict::Warn, found, Some(remedy))
}

/// The cpufreq governor of the loop's cores.
pub fn governor(p: &HostProfile, need: &LoopNeeds) -> Check {
    let loop_cores = need.distinct_cores();
    let govs: Vec<(usize, Option<&str>)> = loop_cores
        .iter()
        .map(|&c| (c, p.cores.each.iter().find(|x| x.core == c).and_then(|x| x.governor.as_deref())))
        .collect();
    if govs.iter().all(|g| g.1.is_none()) {
        return check("governor", Verdict::Ok, "cpufreq not exposed (a fixed clock, or a VM)", None);
    }
    let found =
        govs.iter().map(|(c, g)| format!("core {c}: {}", g.unwrap_or("not exposed"))).collect::<Vec<_>>().join(", ");
    let slow: Vec<usize> = govs.iter().filter(|g| g.1.is_some_and(|x| x != "performance")).map(|g| g.0).collect();
    if slow.is_empty() {
        return check("governor", Verdict::Ok, found, None);
    }
    let fix = format!(
        "`echo performance | sudo tee {}` (keep it: `sudo cpupower frequency-set -g performance` at boot; Raspberry \
         Pi: `force_turbo=1` in /boot/firmware/config.txt; Jetson: `sudo jetson_clocks`)",
        slow.iter()
            .map(|c| format!("/sys/devices/system/cpu/cpu{c}/cpufreq/scaling_governor"))
            .collect::<Vec<_>>()
            .join(" ")
    );
    check(
        "governor",
        Verdict::Warn,
        format!("{found}: the clock ramps up after each sleep, so the first microseconds of a tick run slow"),
        Some(fix),
    )
}

/// Whether the loop's processes can hold `/dev/cpu_dma_latency` at 0 µs (`realtime.cpu_dma_latency`),
/// so that idle cores poll instead of halting.
pub fn cpu_dma_latency(need: &LoopNeeds, f: &Facts) -> Check {
    const ID: &str = "cpu_dma_latency";
    if !need.cpu_dma_latency {
        return check(ID, Verdict::Ok, "not asked for (realtime.cpu_dma_latency = false): idle cores may halt", None);
    }
    match f.cpu_dma_latency {
        None => check(ID, Verdict::Ok, "no /dev/cpu_dma_latency on this kernel: nothing to hold", None),
        Some(true) => check(
            ID,
            Verdict::Ok,
            "/dev/cpu_dma_latency writable: each process holds it at 0 µs while it runs, so idle cores poll",
            None,
        ),
        Some(false) => check(
            ID,
            Verdict::Warn,
            format!(
                "/dev/cpu_dma_latency not writable by {}: idle cores may halt, so wake-ups are later and the \
                 adaptive margin (the loops' CPU share) larger",
                f.user
            ),
            Some(format!(
                "run the loop as root, or give {} the device: `sudo setfacl -m u:{}:w /dev/cpu_dma_latency` \
                 (until reboot), or a udev rule `KERNEL==\"cpu_dma_latency\", OWNER=\"{}\"`",
                f.user, f.user, f.user
            )),
        ),
    }
}

/// Idle states of the loop's cores whose exit latency is a sizeable share of the budget.
pub fn idle_states(p: &HostProfile, need: &LoopNeeds, f: &Facts) -> Check {
    let limit_us = (need.budget_us as f64 * DEEP_IDLE_SHARE).max(1.0) as u64;
    let mut states = Vec::new();
    let mut deep = Vec::new();
    for &c in &need.distinct_cores() {
        let Some(core) = p.cores.each.iter().find(|x| x.core == c) else { continue };
        for (k, s) in core.idle_states.iter().enumerate() {
            if c == need.cores[0] {
                states.push(format!("{} {} µs{}", s.name, s.latency_us, if s.disabled { " (disabled)" } else { "" }));
            }
            if !s.disabled && s.latency_us > limit_us {
                deep.push((c, k, s.name.clone(), s.latency_us));
            }
        }
    }
    if states.is_empty() {
        return check("idle_states", Verdict::Ok, "cpuidle not exposed", None);
    }
    let mut found = format!("core {}: {}", need.cores[0], states.join(", "));
    if deep.is_empty() {
        found.push_str(&format!(" (none enabled deeper than {limit_us} µs, a tenth of the budget)"));
        return check("idle_states", Verdict::Ok, found, None);
    }
    found.push_str(&format!(
        "; enabled and slower to leave than {limit_us} µs (a tenth of the budget): {}",
        deep.iter().map(|d| format!("{} on core {} ({} µs)", d.2, d.0, d.3)).collect::<Vec<_>>().join(", ")
    ));
    if need.cpu_dma_latency && f.cpu_dma_latency == Some(true) {
        // The loop's processes hold the PM QoS request at 0 µs: no state slower than that is entered.
        found.push_str("; not entered while the loop runs: it holds cpu_dma_latency at 0 µs (see cpu_dma_latency)");
        return check("idle_states", Verdict::Ok, found, None);
    }
    let fix = format!(
        "`sudo cpupower -c {} idle-set -D {}`, or per state {}; at boot: `processor.max_cstate=1 \
         intel_idle.max_cstate=1` (x86) or `cpuidle.off=1` (Arm)",
        cpu_list_text(&need.distinct_cores()),
        limit_us + 1,
        deep.iter()
            .map(|d| format!("`echo 1 | sudo tee /sys/devices/system/cpu/cpu{}/cpuidle/state{}/disable`", d.0, d.1))
            .collect::<Vec<_>>()
            .join(", ")
    );
    check("idle_states", Verdict::Warn, found, Some(fix))
}

/// The busiest movable interrupts on the loop's cores and where they may run.
pub fn irqs(need: &LoopNeeds, f: &Facts) -> Check {
    let (Some(text), Some(up)) = (f.interrupts.as_deref(), f.uptime_s.filter(|u| *u > 0.0)) else {
        return check("interrupts", Verdict::Ok, "/proc/interrupts not readable", None);
    };
    let loop_cores = need.distinct_cores();
    let table = interrupts(text);
    let all_cores = super::host::interrupt_cores(text);
    // Only numbered interrupts can be moved; LOC, RES, CAL … are per-core by nature, and so are
    // numbered per-CPU timers (Arm's arch_timer) and IPIs.
    let per_cpu = |i: &super::host::Irq| {
        let w = i.what.to_ascii_lowercase();
        ["timer", "ipi"].iter().any(|k| w.contains(k))
    };
    let mut busy: Vec<(f64, &super::host::Irq)> = table
        .iter()
        .filter(|i| i.irq.parse::<u32>().is_ok() && !per_cpu(i))
        .map(|i| {
            let n: u64 = i.per_core.iter().filter(|x| loop_cores.contains(&x.0)).map(|x| x.1).sum();
            (n as f64 / up, i)
        })
        .filter(|x| x.0 > 0.0)
        .collect();
    busy.sort_by(|a, b| b.0.total_cmp(&a.0));
    busy.truncate(3);
    if busy.is_empty() {
        return check("interrupts", Verdict::Ok, "no numbered interrupt has run on the loop's cores", None);
    }
    let affinity = |irq: &str| f.irq_affinity.iter().find(|a| a.0 == irq).map(|a| cpu_list_text(&a.1));
    let found = format!(
        "busiest on the loop's cores (average since boot): {}",
        busy.iter()
            .map(|(r, i)| format!(
                "irq {} {} {}/s (may run on {})",
                i.irq,
                i.what.split_whitespace().last().unwrap_or(""),
                if *r < 10.0 { format!("{r:.1}") } else { format!("{r:.0}") },
                affinity(&i.irq).unwrap_or_else(|| "?".into())
            ))
            .collect::<Vec<_>>()
            .join(", ")
    );
    let heavy: Vec<&str> = busy.iter().filter(|x| x.0 > BUSY_IRQ_PER_S).map(|x| x.1.irq.as_str()).collect();
    if heavy.is_empty() {
        return check("interrupts", Verdict::Ok, format!("{found}; none above {BUSY_IRQ_PER_S:.0}/s"), None);
    }
    let rest: Vec<usize> = all_cores.into_iter().filter(|c| !loop_cores.contains(c)).collect();
    let fix = if rest.is_empty() {
        "every core runs the loop, so there is nowhere to move them: a host with a spare core for interrupts".into()
    } else {
        format!(
            "{} (at boot: `irqaffinity={}`)",
            heavy
                .iter()
                .map(|i| format!("`echo {} | sudo tee /proc/irq/{i}/smp_affinity_list`", cpu_list_text(&rest)))
                .collect::<Vec<_>>()
                .join(", "),
            cpu_list_text(&rest)
        )
    };
    check("interrupts", Verdict::Warn, found, Some(fix))
}

/// cgroup limits: a CPU quota, a cpuset (in [`cores`]), a memory limit.
pub fn cgroup(p: &HostProfile, need: &LoopNeeds) -> Check {
    let g = &p.cgroup;
    let mut found = Vec::new();
    let mut warn = false;
    let mut fix = Vec::new();
    let path = g.v2_path.as_deref().unwrap_or("/");
    if let Some(q) = g.cpu_quota_cores() {
        found.push(format!("cpu.max {} ({q:.2} cores)", g.cpu_max.as_deref().unwrap_or("")));
        if q < need.distinct_cores().len() as f64 {
            warn = true;
            fix.push(format!(
                "lift the CPU quota: `echo max | sudo tee /sys/fs/cgroup{path}/cpu.max` (Docker: drop `--cpus`)"
            ));
        }
    }
    if let Some(m) = g.memory_max.as_deref().filter(|m| *m != "max") {
        found.push(format!("memory.max {m}"));
        if m.parse::<u64>().is_ok_and(|b| b < 2 * MLOCK_BYTES) {
            warn = true;
            fix.push(format!("raise memory.max above {} MiB", (2 * MLOCK_BYTES) >> 20));
        }
    }
    if let Some(c) = &g.cpuset {
        found.push(format!("cpuset {}", cpu_list_text(c)));
    }
    if let (Some(rt), Some(p1)) = (g.v1_rt_runtime_us, g.v1_cpu_path.as_deref()) {
        found.push(format!("cgroup v1 {p1}: cpu.rt_runtime_us {rt}"));
    }
    if !warn {
        let more = if found.is_empty() { String::new() } else { format!(" ({})", found.join(", ")) };
        return check("cgroup", Verdict::Ok, format!("cgroup {path}: no CPU or memory limit{more}"), None);
    }
    let found = format!("cgroup {path}: {}", found.join(", "));
    check("cgroup", Verdict::Warn, found, Some(fix.join("; ")))
}

/// Swap, which can page out a loop that holds no lock on its memory.
pub fn swap(p: &HostProfile, need: &LoopNeeds, f: &Facts) -> Check {
    match p.memory.swap_kib {
        None => check("swap", Verdict::Ok, "/proc/meminfo not readable", None),
        Some(0) => check("swap", Verdict::Ok, "no swap", None),
        Some(kib) => {
            let locked = need.mlockall && f.probe.as_ref().map_or(p.rights.mlock(MLOCK_BYTES), |x| x.mlockall);
            let found = format!("swap {:.1} GiB", kib as f64 / (1 << 20) as f64);
            if locked {
                check("swap", Verdict::Ok, format!("{found}; the loop's pages are locked (mlockall)"), None)
            } else {
                let fix = "grant mlockall (see mlockall above), or `sudo swapoff -a`".to_string();
                check("swap", Verdict::Warn, format!("{found}, and the loop's pages are not locked"), Some(fix))
            }
        }
    }
}

/// Transparent huge pages: `always` lets khugepaged compact memory under the loop.
pub fn thp(p: &HostProfile) -> Check {
    match p.memory.thp.as_deref() {
        None => check("thp", Verdict::Ok, "transparent huge pages not exposed", None),
        Some("always") => check(
            "thp",
            Verdict::Warn,
            "transparent huge pages: always (compaction and khugepaged can stall the loop for milliseconds)",
            Some(
                "`echo madvise | sudo tee /sys/kernel/mm/transparent_hugepage/enabled` (at boot: \
                 `transparent_hugepage=madvise`)"
                    .into(),
            ),
        ),
        Some(m) => check("thp", Verdict::Ok, format!("transparent huge pages: {m}"), None),
    }
}

/// `/dev/shm`: room for an instance.
pub fn shm(p: &HostProfile) -> Check {
    let (Some(size), Some(free)) = (p.memory.shm_size, p.memory.shm_free) else {
        return check(
            "shm",
            Verdict::Fail,
            "/dev/shm is not mounted: iceoryx2 keeps its shared memory there",
            Some("`sudo mount -t tmpfs -o size=256M tmpfs /dev/shm` (Docker: `--shm-size=256m`)".into()),
        );
    };
    let mib = |b: u64| b as f64 / (1 << 20) as f64;
    let found = format!(
        "/dev/shm {:.0} MiB, {:.0} MiB free; an instance needs about {:.0} MiB",
        mib(size),
        mib(free),
        mib(INSTANCE_SHM_BYTES)
    );
    if free < INSTANCE_SHM_BYTES {
        let fix = "`sudo mount -o remount,size=256M /dev/shm` (Docker: `--shm-size=256m`), or remove stale segments: \
                   `quadstep doctor --clean`";
        return check("shm", Verdict::Fail, found, Some(fix.into()));
    }
    check("shm", Verdict::Ok, found, None)
}

/// This user's iceoryx2 domain: safe, and free of dead nodes.
pub fn domain(d: &DomainFacts) -> Vec<Check> {
    let first = match &d.problem {
        Some(why) => check(
            "iox_domain",
            Verdict::Fail,
            why.clone(),
            Some(format!(
                "make the path named above yours and owner-only (`chmod 700`), or point {} at a directory of your own",
                transports::domain::ROOT_ENV
            )),
        ),
        None if !d.exists => check(
            "iox_domain",
            Verdict::Ok,
            format!("{} not made yet (the first run makes it, owner-only); prefix {}", d.root, d.prefix),
            None,
        ),
        None => check("iox_domain", Verdict::Ok, format!("{}, owner-only; prefix {}", d.root, d.prefix), None),
    };
    let mut found = format!(
        "{} node(s) alive{}, {} dead, {} segment(s) of {} in /dev/shm",
        d.alive.len(),
        if d.alive.is_empty() { String::new() } else { format!(" ({})", d.alive.join(", ")) },
        d.dead,
        d.segments,
        bytes(d.segment_bytes)
    );
    if d.unknown > 0 {
        found.push_str(&format!(", {} this user may not inspect", d.unknown));
    }
    if d.cleaned > 0 {
        found.push_str(&format!("; removed the resources of {} dead node(s)", d.cleaned));
    }
    if !d.clean_failures.is_empty() {
        found.push_str(&format!("; could not remove {}: {}", d.clean_failures.len(), d.clean_failures.join(", ")));
    }
    let second = if d.dead > 0 {
        check(
            "iox_nodes",
            Verdict::Warn,
            format!("{found}: a run that crashed left them"),
            Some("`quadstep doctor --clean` removes them (this user's dead nodes only)".into()),
        )
    } else {
        check("iox_nodes", Verdict::Ok, found, None)
    };
    vec![first, second]
}

/// The measured probe: one line per wait, then the verdict against the budget.
pub fn probe(r: &ProbeResult, need: &LoopNeeds) -> Vec<Check> {
    let line = |id: &'static str, what: &str, m: &super::probe::ModeResult| {
        let cores = m
            .cores
            .iter()
            .map(|c| {
                format!(
                    "core {}{}: p50 {} p99 {} p99.9 {} max {}, {} of {} past the budget",
                    c.core,
                    if c.pinned { "" } else { " (not pinned: it ran wherever the kernel put it)" },
                    us(c.wake.p50),
                    us(c.wake.p99),
                    us(c.wake.p999),
                    us(c.wake.max),
                    c.past_budget,
                    c.wakes
                )
            })
            .collect::<Vec<_>>()
            .join("; ");
        check(id, Verdict::Ok, format!("{what} wake-up lateness, {cores}"), None)
    };
    let mut v =
        vec![line("probe_sleep", "plain sleep", &r.sleep), line("probe_deadline", "sleep-then-spin", &r.deadline)];
    // Each side wakes as its wait does; a tick is on time when both are, so the shares add (once
    // for two sides on one core: one thread measured it). A core without figures fails.
    let mut share = 0.0;
    let mut modes = Vec::new();
    let mut missing = Vec::new();
    let mut counted = Vec::new();
    for (side, (&core, &wait)) in ["plant", "controller"].iter().zip(need.cores.iter().zip(need.waits.iter())) {
        let (m, name) = match wait {
            WaitStrategy::Block => (&r.sleep, "block"),
            _ => (&r.deadline, wait.name()),
        };
        match m.cores.iter().find(|c| c.core == core && c.wakes > 0) {
            Some(c) if !counted.contains(&core) => {
                share += c.past_budget as f64 / c.wakes as f64;
                counted.push(core);
            }
            Some(_) => {}
            None => missing.push(core),
        }
        modes.push(format!("{side} {name}"));
    }
    let sched = if r.sched_fifo { "SCHED_FIFO" } else { "SCHED_OTHER" };
    let what = format!(
        "{:.3} % of ticks would wake past the {} µs budget at {:.0} Hz ({}, {sched}, {:.1} s a wait)",
        share * 100.0,
        need.budget_us,
        1e9 / need.period_ns.max(1) as f64,
        modes.join(", "),
        r.duration_s
    );
    let (verdict, found) = if !missing.is_empty() {
        (Verdict::Fail, format!("no measurement on core {}: the probe could not run there", cpu_list_text(&missing)))
    } else if share <= OK_MISS_SHARE {
        (Verdict::Ok, format!("meets the budget: {what}"))
    } else if share <= FAIL_MISS_SHARE {
        (Verdict::Warn, format!("meets the budget, with misses: {what}"))
    } else {
        (Verdict::Fail, format!("cannot meet the budget: {what}"))
    };
    v.push(check(
        "budget",
        verdict,
        found,
        Some(
            "the checks above that warn say why; run the probe again (`--duration 30`) to tell a bad minute from a bad \
             host"
                .into(),
        ),
    ));
    v
}

/// This binary's path, for `setcap` (the relative build path when it cannot be read).
fn exe() -> String {
    std::env::current_exe().map_or_else(|_| "target/release/quadstep".to_string(), |p| p.display().to_string())
}

/// Bytes as "16 B", "40.3 KiB", "2.0 MiB".
fn bytes(b: u64) -> String {
    match b {
        0..1024 => format!("{b} B"),
        1024..1_048_576 => format!("{:.1} KiB", b as f64 / 1024.0),
        _ => format!("{:.1} MiB", b as f64 / 1_048_576.0),
    }
}

/// Nanoseconds as "12.3 µs".
fn us(ns: u64) -> String {
    if ns >= 1_000_000 {
        format!("{:.2} ms", ns as f64 / 1e6)
    } else {
        format!("{:.1} µs", ns as f64 / 1e3)
    }
}

#[cfg(test)]
mod tests {
    use super::super::host::{HostProfile, Root};
    use super::super::probe::{CoreWake, ModeResult, ProbeResult};
    use super::*;
    use common::config::Config;
    use std::io::Write;
    use std::path::PathBuf;

    /// A fixture `/proc` and `/sys` tree in a scratch folder, removed when dropped.
    struct Tree(PathBuf);

    impl Tree {
        /// This machine's shape at its plainest: 2 cores, no SMT, unprivileged, nothing tuned.
        fn new(name: &str) -> Self {
            let dir = std::env::temp_dir().join(format!("quadstep-doctor-{name}-{}", std::process::id()));
            let _ = std::fs::remove_dir_all(&dir);
            std::fs::create_dir_all(dir.join("dev/shm")).unwrap();
            let t = Tree(dir);
            t.file("proc/sys/kernel/osrelease", "6.1.0\n")
                .file("proc/sys/kernel/version", "#1 SMP PREEMPT_DYNAMIC Debian\n")
                .file("proc/cmdline", "quiet\n")
                .file("sys/devices/system/cpu/online", "0-1\n")
                .file("proc/sys/kernel/sched_rt_runtime_us", "950000\n")
                .file("proc/sys/kernel/sched_rt_period_us", "1000000\n")
                .file("proc/self/status", "Name:\tquadstep\nUid:\t1000\t1000\t1000\t1000\nCapEff:\t0000000000000000\n")
                .file(
                    "proc/self/limits",
                    "Limit  Soft Limit  Hard Limit  Units\nMax locked memory         8388608              8388608              bytes\n\
                     Max realtime priority     0                    0\n",
                )
                .file("proc/meminfo", "MemTotal:  8000000 kB\nSwapTotal:  0 kB\n")
                .file("sys/kernel/mm/transparent_hugepage/enabled", "always [madvise] never\n")
        }

        fn file(self, rel: &str, text: &str) -> Self {
            let p = self.0.join(rel);
            std::fs::create_dir_all(p.parent().unwrap()).unwrap();
            std::fs::write(p, text).unwrap();
            self
        }

        fn profile(&self) -> HostProfile {
            HostProfile::read(&Root(self.0.clone()))
        }
    }

    impl Drop for Tree {
        fn drop(&mut self) {
            let _ = std::fs::remove_dir_all(&self.0);
        }
    }

    fn need(cores: [usize; 2]) -> LoopNeeds {
        LoopNeeds::of(&Config::default(), Some(cores))
    }

    fn facts() -> Facts {
        Facts { user: "pilot".into(), ..Facts::default() }
    }

    #[test]
    fn cpu_dma_latency_warns_with_a_remedy_only_when_asked_for_and_not_writable() {
        let asked = need([0, 1]);
        assert!(asked.cpu_dma_latency, "asked for by default");
        let c = cpu_dma_latency(&asked, &Facts { cpu_dma_latency: Some(false), ..facts() });
        assert_eq!(c.verdict, Verdict::Warn, "{c:?}");
        assert!(c.found.contains("not writable by pilot"), "{}", c.found);
        assert!(c.remedy.unwrap().contains("setfacl -m u:pilot:w /dev/cpu_dma_latency"));
        let c = cpu_dma_latency(&asked, &Facts { cpu_dma_latency: Some(true), ..facts() });
        assert_eq!((c.verdict, c.remedy.is_none()), (Verdict::Ok, true), "{c:?}");
        assert!(c.found.contains("idle cores poll"), "{}", c.found);
        assert_eq!(cpu_dma_latency(&asked, &facts()).verdict, Verdict::Ok, "no device: nothing to hold");
        let off = LoopNeeds { cpu_dma_latency: false, ..asked };
        let c = cpu_dma_latency(&off, &Facts { cpu_dma_latency: Some(false), ..facts() });
        assert_eq!(c.verdict, Verdict::Ok, "not asked for: {c:?}");
        assert!(c.found.contains("realtime.cpu_dma_latency = false"), "{}", c.found);
    }

    fn find<'a>(checks: &'a [Check], id: &str) -> &'a Check {
        checks.iter().find(|c| c.id == id).unwrap_or_else(|| panic!("no check {id}"))
    }

    #[test]
    fn preempt_rt_is_ok_and_a_dynamic_kernel_in_mode_none_is_told_how_to_boot() {
        let rt =
            Tree::new("rt").file("sys/kernel/realtime", "1\n").file("proc/sys/kernel/version", "#1 SMP PREEMPT_RT\n");
        let p = rt.profile();
        assert_eq!(p.kernel.preemption.model, "rt");
        assert_eq!(kernel(&p).verdict, Verdict::Ok);
        assert_eq!(kernel(&p).remedy, None, "an ok check has no remedy");

        let debugfs = Tree::new("dyn-debugfs").file("sys/kernel/debug/sched/preempt", "none voluntary (full) lazy\n");
        let p = debugfs.profile();
        assert_eq!(
            (p.kernel.preemption.mode.as_deref(), p.kernel.preemption.mode_from.as_deref()),
            (Some("full"), Some("debugfs"))
        );
        assert_eq!(kernel(&p).verdict, Verdict::Ok);

        let cmdline = Tree::new("dyn-cmdline").file("proc/cmdline", "quiet preempt=voluntary\n");
        let p = cmdline.profile();
        assert_eq!(p.kernel.preemption.mode.as_deref(), Some("voluntary"));
        let c = kernel(&p);
        assert_eq!(c.verdict, Verdict::Warn);
        assert!(c.remedy.as_deref().unwrap().contains("preempt=full"), "{c:?}");

        // The kernel config read from /proc/config.gz, as gzip.
        let gz = {
            let mut e = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::default());
            e.write_all(
                b"CONFIG_HZ=250\nCONFIG_PREEMPT_DYNAMIC=y\nCONFIG_PREEMPT_NONE=y\n# CONFIG_NO_HZ_FULL is not set\n",
            )
            .unwrap();
            e.finish().unwrap()
        };
        let t = Tree::new("dyn-config").file("proc/sys/kernel/version", "#1 SMP\n");
        std::fs::write(t.0.join("proc/config.gz"), gz).unwrap();
        let p = t.profile();
        assert_eq!(p.kernel.preemption.model, "dynamic", "named by the config when uname does not");
        assert_eq!(p.kernel.preemption.mode_from.as_deref(), Some("kernel config default"));
        assert_eq!((p.kernel.hz, p.kernel.no_hz_full), (Some(250), Some(false)));
        assert_eq!(kernel(&p).verdict, Verdict::Warn);
    }

    #[test]
    fn isolated_cores_are_ok_and_open_ones_get_the_kernel_arguments() {
        let t = Tree::new("iso")
            .file("sys/devices/system/cpu/online", "0-3\n")
            .file("sys/devices/system/cpu/isolated", "2-3\n")
            .file("proc/cmdline", "isolcpus=managed_irq,domain,2-3 nohz_full=2-3 rcu_nocbs=2-3\n");
        let p = t.profile();
        assert_eq!(
            (p.cores.isolated.clone(), p.cores.nohz_full.clone(), p.cores.rcu_nocbs.clone()),
            (vec![2, 3], vec![2, 3], vec![2, 3])
        );
        let ok = isolation(&p, &need([2, 3]));
        assert_eq!(ok.verdict, Verdict::Ok, "{ok:?}");
        assert!(ok.found.contains("isolated yes, nohz_full yes, rcu_nocbs yes"), "{ok:?}");
        let open = isolation(&p, &need([0, 1]));
        assert_eq!(open.verdict, Verdict::Warn);
        let fix = open.remedy.unwrap();
        assert!(fix.contains("isolcpus=managed_irq,domain,0-1 nohz_full=0-1 rcu_nocbs=0-1 irqaffinity=2-3"), "{fix}");
        // Two cores, both taken: nothing to isolate them from.
        let small = Tree::new("iso-small").profile();
        let c = isolation(&small, &need([0, 1]));
        assert!(
            c.found.contains("none is left for the system") && c.remedy.unwrap().contains("at least 3 cores"),
            "{}",
            c.found
        );
    }

    #[test]
    fn throttling_fails_only_a_loop_that_spins_at_sched_fifo() {
        let on = Tree::new("thr-on").profile();
        let c = rt_throttling(&on, &need([0, 1]));
        assert_eq!(c.verdict, Verdict::Ok, "the deadline wait sleeps: {c:?}");
        assert!(c.found.contains("stopped 50 ms of every 1000 ms"), "{}", c.found);
        let mut cfg = Config::default();
        cfg.lockstep.ctrl_wait = WaitStrategy::Spin;
        let spin = LoopNeeds::of(&cfg, None);
        let c = rt_throttling(&on, &spin);
        assert_eq!(c.verdict, Verdict::Fail, "{c:?}");
        assert!(c.found.contains("the controller waits by spinning"), "{}", c.found);
        assert!(c.remedy.unwrap().contains("sysctl -w kernel.sched_rt_runtime_us=-1"));
        cfg.realtime.sched_fifo = false;
        assert_eq!(rt_throttling(&on, &LoopNeeds::of(&cfg, None)).verdict, Verdict::Ok, "SCHED_OTHER is not throttled");
        let off = Tree::new("thr-off").file("proc/sys/kernel/sched_rt_runtime_us", "-1\n").profile();
        assert_eq!(off.rt_throttling.stopped_us(), Some(0));
        let c = rt_throttling(&off, &spin);
        assert_eq!((c.verdict, c.found.as_str()), (Verdict::Ok, "sched_rt_runtime_us = -1 (off)"));
        // A kernel with the fair server stops a spinning real-time thread even with the RT limit off.
        let fair = Tree::new("thr-fair")
            .file("proc/sys/kernel/sched_rt_runtime_us", "-1\n")
            .file("sys/kernel/debug/sched/fair_server/cpu0/runtime", "50000000\n")
            .profile();
        let c = rt_throttling(&fair, &spin);
        assert_eq!(c.verdict, Verdict::Fail, "{c:?}");
        assert!(c.found.contains("the fair server reserves 50 ms"), "{}", c.found);
        assert!(c.remedy.unwrap().contains("fair_server/cpu*/runtime"));
    }

    #[test]
    fn a_busy_smt_sibling_is_named_with_its_load() {
        let t = Tree::new("smt")
            .file("sys/devices/system/cpu/online", "0-7\n")
            .file("sys/devices/system/cpu/smt/control", "on\n")
            .file("sys/devices/system/cpu/cpu0/topology/thread_siblings_list", "0,4\n")
            .file("sys/devices/system/cpu/cpu1/topology/thread_siblings_list", "1,5\n");
        let p = t.profile();
        let stat = |busy4: u64, busy5: u64| {
            // Cumulative counters: 100 ticks of idle before, then 100 more of which `busy` were busy.
            format!("cpu4 {busy4} 0 0 {} 0 0 0 0\ncpu5 {busy5} 0 0 {} 0 0 0 0\n", 200 - busy4, 200 - busy5)
        };
        let stat0 = || "cpu4 0 0 0 100 0 0 0 0\ncpu5 0 0 0 100 0 0 0 0\n".to_string();
        let mut f = facts();
        f.stat = Some((stat0(), stat(60, 1)));
        let c = smt(&p, &need([0, 1]), &f);
        assert_eq!(c.verdict, Verdict::Warn, "{c:?}");
        assert!(
            c.found.contains("core 4, the SMT sibling of loop core 0, was busy 60 % during the probe"),
            "{}",
            c.found
        );
        assert!(c.found.contains("core 5, the SMT sibling of loop core 1, was busy 1 %"), "{}", c.found);
        assert!(c.remedy.unwrap().contains("isolcpus=` with 4-5"));
        f.stat = Some((stat0(), stat(1, 1)));
        assert_eq!(smt(&p, &need([0, 1]), &f).verdict, Verdict::Ok, "idle siblings cost nothing");
        // Plant and controller on one physical core.
        let c = smt(&p, &need([0, 4]), &facts());
        assert!(c.found.contains("cores 0 and 4 are SMT siblings"), "{}", c.found);
        assert_eq!(c.verdict, Verdict::Warn);
        let none = Tree::new("smt-none").file("sys/devices/system/cpu/smt/control", "notsupported\n").profile();
        assert_eq!(smt(&none, &need([0, 1]), &facts()).verdict, Verdict::Ok);
    }

    #[test]
    fn no_rights_gives_the_limits_conf_lines_and_fails_only_when_required() {
        let p = Tree::new("norights").profile();
        assert!(!p.rights.sched_fifo(80) && !p.rights.mlock(MLOCK_BYTES));
        let c = sched_fifo(&p, &need([0, 1]), &facts());
        assert_eq!(c.verdict, Verdict::Warn);
        assert!(c.found.contains("refused (RLIMIT_RTPRIO 0, predicted from the limits)"), "{}", c.found);
        assert!(c.remedy.unwrap().contains("`pilot - rtprio 99` to /etc/security/limits.conf"));
        let c = mlockall(&p, &need([0, 1]), &facts());
        assert_eq!(c.verdict, Verdict::Warn);
        assert!(c.found.contains("RLIMIT_MEMLOCK 8.0 MiB against the 128 MiB"), "{}", c.found);
        assert!(c.remedy.unwrap().contains("`pilot - memlock unlimited`"));
        let mut cfg = Config::default();
        cfg.realtime.required = true;
        let required = LoopNeeds::of(&cfg, None);
        assert_eq!(sched_fifo(&p, &required, &facts()).verdict, Verdict::Fail);
        assert_eq!(mlockall(&p, &required, &facts()).verdict, Verdict::Fail);
        // The probe's own attempt outranks the prediction.
        let mut f = facts();
        f.probe = Some(probe_with(0, 0, true));
        assert_eq!(sched_fifo(&p, &need([0, 1]), &f).verdict, Verdict::Ok);

        let rtprio = Tree::new("rtprio").file(
            "proc/self/limits",
            "Max locked memory         unlimited            unlimited            bytes\nMax realtime priority     99                   99\n",
        );
        let p = rtprio.profile();
        assert!(p.rights.sched_fifo(80) && p.rights.mlock(MLOCK_BYTES));
        // Root in a container whose cgroup has no real-time time: refused all the same.
        let docker = Tree::new("docker")
            .file("proc/self/status", "Uid:\t0\t0\t0\t0\nCapEff:\t000001ffffffffff\n")
            .file("proc/self/cgroup", "4:cpu,cpuacct:/docker/abc\n0::/docker/abc\n")
            .file("sys/fs/cgroup/cpu,cpuacct/docker/abc/cpu.rt_runtime_us", "0\n");
        let p = docker.profile();
        let c = sched_fifo(&p, &need([0, 1]), &facts());
        let nocap = Tree::new("docker-nocap").file("proc/self/status", "Uid:\t0\t0\t0\t0\nCapEff:\t00000000a80425fb\n");
        let c2 = sched_fifo(&nocap.profile(), &need([0, 1]), &facts());
        assert_eq!(c2.verdict, Verdict::Warn, "root is not enough without CAP_SYS_NICE: {c2:?}");
        assert!(c2.found.contains("root without CAP_SYS_NICE") && c2.remedy.unwrap().contains("--cap-add=sys_nice"));
        assert_eq!(c.verdict, Verdict::Warn, "{c:?}");
        assert!(c.found.contains("cpu.rt_runtime_us = 0") && c.remedy.unwrap().contains("--cpu-rt-runtime=950000"));
    }

    #[test]
    fn a_host_without_cpufreq_or_with_cgroup_limits_is_reported_never_a_crash() {
        let p = Tree::new("nocpufreq").profile();
        let c = governor(&p, &need([0, 1]));
        assert_eq!((c.verdict, c.found.as_str()), (Verdict::Ok, "cpufreq not exposed (a fixed clock, or a VM)"));
        let slow = Tree::new("powersave")
            .file("sys/devices/system/cpu/cpu1/cpufreq/scaling_governor", "powersave\n")
            .profile();
        let c = governor(&slow, &need([0, 1]));
        assert_eq!(c.verdict, Verdict::Warn);
        assert!(c.found.starts_with("core 0: not exposed, core 1: powersave"), "{}", c.found);
        assert!(c
            .remedy
            .unwrap()
            .contains("echo performance | sudo tee /sys/devices/system/cpu/cpu1/cpufreq/scaling_governor`"));

        let t = Tree::new("cg2")
            .file("proc/self/cgroup", "0::/user.slice/run-1.scope\n")
            .file("sys/fs/cgroup/user.slice/run-1.scope/cgroup.controllers", "cpu cpuset memory\n")
            .file("sys/fs/cgroup/user.slice/run-1.scope/cpu.max", "50000 100000\n")
            .file("sys/fs/cgroup/user.slice/run-1.scope/cpuset.cpus.effective", "0\n")
            .file("sys/fs/cgroup/user.slice/run-1.scope/memory.max", "max\n");
        let p = t.profile();
        assert_eq!(p.cgroup.cpu_quota_cores(), Some(0.5));
        let c = cgroup(&p, &need([0, 1]));
        assert_eq!(c.verdict, Verdict::Warn, "{c:?}");
        assert!(c.found.contains("cpu.max 50000 100000 (0.50 cores)") && c.found.contains("cpuset 0"), "{}", c.found);
        assert!(c.remedy.unwrap().contains("/sys/fs/cgroup/user.slice/run-1.scope/cpu.max"));
        let c = cores(&p, &need([0, 1]));
        assert_eq!(c.verdict, Verdict::Warn, "core 1 is outside the cpuset: {c:?}");
        assert!(c.found.contains("core 1 is not online or not in this process's cpuset (0)"), "{}", c.found);

        // Nothing at all: every check still answers.
        let empty = std::env::temp_dir().join(format!("quadstep-doctor-empty-{}", std::process::id()));
        std::fs::create_dir_all(&empty).unwrap();
        let p = HostProfile::read(&Root(empty.clone()));
        let all = all(&p, &need([0, 1]), &facts());
        assert!(all.len() >= 14, "{all:?}");
        assert_eq!(find(&all, "kernel").verdict, Verdict::Warn, "an unknown kernel is not called fine");
        assert_eq!(find(&all, "shm").verdict, Verdict::Fail, "no /dev/shm, no iceoryx2");
        std::fs::remove_dir_all(empty).unwrap();
    }

    #[test]
    fn deep_idle_states_busy_interrupts_thp_and_swap_get_their_remedies() {
        let t = Tree::new("deep")
            .file("sys/devices/system/cpu/cpu0/cpuidle/state0/name", "POLL\n")
            .file("sys/devices/system/cpu/cpu0/cpuidle/state0/latency", "0\n")
            .file("sys/devices/system/cpu/cpu0/cpuidle/state1/name", "C6\n")
            .file("sys/devices/system/cpu/cpu0/cpuidle/state1/latency", "133\n")
            .file("sys/devices/system/cpu/cpu0/cpuidle/state1/disable", "0\n")
            .file("sys/kernel/mm/transparent_hugepage/enabled", "[always] madvise never\n")
            .file("proc/meminfo", "MemTotal:  8000000 kB\nSwapTotal:  2097152 kB\n");
        let p = t.profile();
        let c = idle_states(&p, &need([0, 1]), &facts());
        assert_eq!(c.verdict, Verdict::Warn, "{c:?}");
        assert!(c.found.contains("C6 on core 0 (133 µs)"), "{}", c.found);
        assert!(c.remedy.unwrap().contains("/sys/devices/system/cpu/cpu0/cpuidle/state1/disable"));
        // A loop that can hold cpu_dma_latency at 0 never enters them: no warning.
        let polls = Facts { cpu_dma_latency: Some(true), ..facts() };
        let c = idle_states(&p, &need([0, 1]), &polls);
        assert_eq!(c.verdict, Verdict::Ok, "{c:?}");
        assert!(c.found.contains("C6 on core 0 (133 µs)") && c.found.contains("not entered"), "{}", c.found);
        assert_eq!(thp(&p).verdict, Verdict::Warn);
        let c = swap(&p, &need([0, 1]), &facts());
        assert_eq!(c.verdict, Verdict::Warn, "swap and no memlock right: {c:?}");
        let mut f = facts();
        f.probe = Some(probe_with(0, 0, true));
        assert_eq!(swap(&p, &need([0, 1]), &f).verdict, Verdict::Ok, "locked pages are never swapped");

        let mut f = facts();
        f.interrupts = Some("           CPU0       CPU1       CPU2\n 45:   10000000   0   0   PCI-MSI  eth0\nLOC:  999999999 999999999 999999999  Local timer interrupts\n".into());
        f.irq_affinity = vec![("45".into(), vec![0, 1, 2])];
        f.uptime_s = Some(1000.0);
        let c = irqs(&need([0, 1]), &f);
        assert_eq!(c.verdict, Verdict::Warn, "{c:?}");
        assert!(c.found.contains("irq 45 eth0 10000/s (may run on 0-2)"), "{}", c.found);
        assert!(!c.found.contains("LOC"), "per-core interrupts cannot move");
        assert!(c.remedy.unwrap().contains("`echo 2 | sudo tee /proc/irq/45/smp_affinity_list`"));

        // Arm (a Raspberry Pi's shape): the numbered per-CPU timer and IPIs cannot move; the
        // short ERR row first does not hide a core.
        f.interrupts = Some(
            "           CPU0       CPU1       CPU2       CPU3\n  9:  0  0  0  0  GICv2  25 Level  vgic\n\
             11:  9000000  9000000  9000000  9000000  GICv2  30 Level  arch_timer\n\
             33:  5000000  0  0  0  GICv2  189 Level  eth0\nIPI0:  10  10  10  10  Rescheduling interrupts\n"
                .into(),
        );
        f.irq_affinity = vec![("33".into(), vec![0, 1, 2, 3]), ("11".into(), vec![0, 1, 2, 3])];
        let c = irqs(&need([0, 1]), &f);
        assert!(!c.found.contains("arch_timer") && c.found.contains("irq 33 eth0 5000/s"), "{}", c.found);
        assert!(c.remedy.unwrap().contains("`echo 2-3 | sudo tee /proc/irq/33/smp_affinity_list`"));
    }

    #[test]
    fn isolcpus_without_domain_and_cgroup_v1_limits_are_read_as_the_kernel_means_them() {
        let t = Tree::new("iso-nohz")
            .file("sys/devices/system/cpu/online", "0-3\n")
            .file("proc/cmdline", "isolcpus=nohz,2-3\n");
        assert!(t.profile().cores.isolated.is_empty(), "nohz alone does not take cores out of the scheduler");
        let t = Tree::new("iso-plain")
            .file("sys/devices/system/cpu/online", "0-3\n")
            .file("proc/cmdline", "isolcpus=2-3\n");
        assert_eq!(t.profile().cores.isolated, [2, 3]);
        // A kernel without CONFIG_NO_HZ_FULL is not told to use nohz_full=.
        let t = Tree::new("no-nohz")
            .file("sys/devices/system/cpu/online", "0-3\n")
            .file("boot/config-6.1.0", "CONFIG_HZ=250\n");
        let c = isolation(&t.profile(), &need([2, 3]));
        assert!(!c.remedy.unwrap().contains("nohz_full"), "{}", c.found);

        let v1 = Tree::new("cg1")
            .file("proc/self/cgroup", "5:memory:/job\n4:cpu,cpuacct:/job\n")
            .file("sys/fs/cgroup/cpu,cpuacct/job/cpu.cfs_quota_us", "50000\n")
            .file("sys/fs/cgroup/cpu,cpuacct/job/cpu.cfs_period_us", "100000\n")
            .file("sys/fs/cgroup/memory/job/memory.limit_in_bytes", "104857600\n");
        let p = v1.profile();
        assert_eq!(
            (p.cgroup.cpu_max.as_deref(), p.cgroup.memory_max.as_deref()),
            (Some("50000 100000"), Some("104857600"))
        );
        assert_eq!(cgroup(&p, &need([0, 1])).verdict, Verdict::Warn);
        let unlimited = Tree::new("cg1-none")
            .file("proc/self/cgroup", "5:memory:/\n4:cpu,cpuacct:/\n")
            .file("sys/fs/cgroup/cpu,cpuacct/cpu.cfs_quota_us", "-1\n")
            .file("sys/fs/cgroup/cpu,cpuacct/cpu.cfs_period_us", "100000\n")
            .file("sys/fs/cgroup/memory/memory.limit_in_bytes", "9223372036854771712\n");
        let p = unlimited.profile();
        assert_eq!((p.cgroup.cpu_max.clone(), p.cgroup.memory_max.clone()), (None, None));
        assert_eq!(cgroup(&p, &need([0, 1])).verdict, Verdict::Ok);
    }

    fn probe_with(past_plant: u64, past_ctrl: u64, granted: bool) -> ProbeResult {
        let wake =
            |core, past| CoreWake { core, pinned: true, wakes: 10_000, past_budget: past, wake: Default::default() };
        let mode = ModeResult { cores: vec![wake(0, past_plant), wake(1, past_ctrl)] };
        ProbeResult { duration_s: 10.0, sched_fifo: granted, mlockall: granted, sleep: mode.clone(), deadline: mode }
    }

    #[test]
    fn the_budget_verdict_adds_both_sides_misses() {
        let n = need([0, 1]);
        let verdict = |a, b| probe(&probe_with(a, b, true), &n).last().unwrap().verdict;
        assert_eq!(verdict(5, 5), Verdict::Ok, "0.1 % in all");
        assert_eq!(verdict(50, 50), Verdict::Warn, "1 % in all");
        assert_eq!(verdict(60, 50), Verdict::Fail, "1.1 % in all");
        let c = probe(&probe_with(60, 50, true), &n);
        let last = c.last().unwrap();
        assert!(last.found.starts_with("cannot meet the budget: 1.100 % of ticks"), "{}", last.found);
        assert_eq!(c.iter().map(|c| c.id).collect::<Vec<_>>(), ["probe_sleep", "probe_deadline", "budget"]);
        // Two sides on one core: one thread measured it, counted once.
        let one = probe(&probe_with(60, 0, true), &need([0, 0]));
        assert!(one.last().unwrap().found.contains("0.600 %"), "{:?}", one.last());
        // A core the probe has no figures for is no evidence of meeting the budget.
        let mut r = probe_with(0, 0, true);
        r.deadline.cores.truncate(1);
        let c = probe(&r, &n);
        assert_eq!(c.last().unwrap().verdict, Verdict::Fail, "{:?}", c.last());
        assert!(c.last().unwrap().found.contains("no measurement on core 1"));
    }

    #[test]
    fn dead_nodes_are_offered_a_clean() {
        let mut d = DomainFacts {
            root: "/tmp/quadstep-1000/iceoryx2".into(),
            prefix: "qs1000_".into(),
            problem: None,
            exists: true,
            alive: vec![],
            dead: 2,
            cleaned: 0,
            clean_failures: vec![],
            unknown: 0,
            segments: 3,
            segment_bytes: 3 << 20,
        };
        let c = domain(&d);
        assert_eq!((c[0].verdict, c[1].verdict), (Verdict::Ok, Verdict::Warn));
        assert!(c[1].remedy.as_deref().unwrap().contains("quadstep doctor --clean"));
        d.problem = Some("/tmp/quadstep-1000 belongs to uid 0".into());
        assert_eq!(domain(&d)[0].verdict, Verdict::Fail);
    }
}
