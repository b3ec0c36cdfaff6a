//! `quadstep ls`: this user's instances running now. It lists the live iceoryx2 nodes of this
//! user's domain (without creating one), groups the plant and controller nodes by instance, reads
//! each process's start time from `/proc`, and for an instance with a plant watches its truth
//! stream briefly for the tick it is at and its rate.

use runtime::link::Role;
use serde::Serialize;
use std::process::ExitCode;
use std::time::{Duration, Instant};

/// How long `ls` watches an instance's truth stream for its rate.
const WATCH: Duration = Duration::from_millis(250);

/// One running instance.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct Instance {
    /// Its name.
    pub instance: String,
    /// The plant's pid, when one is in.
    pub plant: Option<u32>,
    /// The controller's pid, when one is in.
    pub ctrl: Option<u32>,
    /// Seconds since the oldest of its processes started.
    pub age_s: Option<f64>,
    /// The newest tick on its truth stream.
    pub tick: Option<u64>,
    /// Deadline misses so far.
    pub deadline_misses: Option<u64>,
    /// Ticks per second while `ls` watched (0: not moving).
    pub ticks_per_s: Option<f64>,
}

/// "quadstep-plant-demo (pid 12)" → (role, instance, pid).
fn parse_node(name: &str) -> Option<(Role, String, u32)> {
    let (head, pid) = name.rsplit_once(" (pid ")?;
    let pid = pid.strip_suffix(')')?.parse().ok()?;
    for role in [Role::Plant, Role::Ctrl] {
        if let Some(inst) = head.strip_prefix(&format!("quadstep-{}-", role.name())) {
            return Some((role, inst.to_string(), pid));
        }
    }
    None
}

/// Seconds since process `pid` started (`/proc/<pid>/stat` field 22, in clock ticks since boot).
fn age_s(pid: u32) -> Option<f64> {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    // The command name may hold spaces and parentheses: fields count from after the last ')'.
    let rest = &stat[stat.rfind(')')? + 2..];
    let start: f64 = rest.split_whitespace().nth(19)?.parse().ok()?;
    let up: f64 = std::fs::read_to_string("/proc/uptime").ok()?.split_whitespace().next()?.parse().ok()?;
    // SAFETY: sysconf has no preconditions.
    let hz = unsafe { libc::sysconf(libc::_SC_CLK_TCK) } as f64;
    (hz > 0.0).then(|| (up - start / hz).max(0.0))
}

/// The running instances of this user's domain.
pub fn instances() -> anyhow::Result<Vec<Instance>> {
    let d = transports::domain::Domain::of_this_user();
    if !d.root.exists() {
        return Ok(Vec::new());
    }
    let census = transports::iox::node_census(&d, false)?;
    let mut v: Vec<Instance> = Vec::new();
    for (role, inst, pid) in census.alive.iter().filter_map(|n| parse_node(n)) {
        let i = match v.iter_mut().position(|x| x.instance == inst) {
            Some(i) => i,
            None => {
                v.push(Instance {
                    instance: inst,
                    plant: None,
                    ctrl: None,
                    age_s: None,
                    tick: None,
                    deadline_misses: None,
                    ticks_per_s: None,
                });
                v.len() - 1
            }
        };
        let x = &mut v[i];
        match role {
            Role::Plant => x.plant = Some(pid),
            Role::Ctrl => x.ctrl = Some(pid),
        }
        x.age_s = match (x.age_s, age_s(pid)) {
            (Some(a), Some(b)) => Some(a.max(b)),
            (a, b) => a.or(b),
        };
    }
    for x in v.iter_mut().filter(|x| x.plant.is_some()) {
        let Ok(mut m) = transports::iox::TruthMonitor::open(&x.instance) else { continue };
        let t0 = Instant::now();
        let mut first = None;
        while t0.elapsed() < WATCH {
            if let Some(t) = m.latest() {
                first.get_or_insert((Instant::now(), t.header.tick));
            }
            std::thread::sleep(Duration::from_millis(10));
        }
        if let (Some((at, k0)), Some(t)) = (first, m.latest()) {
            x.tick = Some(t.header.tick);
            x.deadline_misses = Some(t.deadline_misses);
            let dt = at.elapsed().as_secs_f64();
            x.ticks_per_s = (dt > 0.05).then(|| (t.header.tick.saturating_sub(k0)) as f64 / dt);
        }
    }
    v.sort_by(|a, b| a.instance.cmp(&b.instance));
    Ok(v)
}

/// `quadstep ls`.
pub fn main(json: bool) -> anyhow::Result<ExitCode> {
    let v = instances()?;
    if json {
        println!("{}", serde_json::to_string_pretty(&v)?);
        return Ok(ExitCode::SUCCESS);
    }
    if v.is_empty() {
        println!("no quadstep instance of this user is running");
        return Ok(ExitCode::SUCCESS);
    }
    println!(
        "{:<28} {:>9} {:>9} {:>9} {:>10} {:>8} {:>10}",
        "instance", "plant", "ctrl", "up [s]", "tick", "misses", "ticks/s"
    );
    let opt = |x: Option<String>| x.unwrap_or_else(|| "-".into());
    for x in &v {
        println!(
            "{:<28} {:>9} {:>9} {:>9} {:>10} {:>8} {:>10}",
            x.instance,
            opt(x.plant.map(|p| p.to_string())),
            opt(x.ctrl.map(|p| p.to_string())),
            opt(x.age_s.map(|a| format!("{a:.0}"))),
            opt(x.tick.map(|t| t.to_string())),
            opt(x.deadline_misses.map(|t| t.to_string())),
            opt(x.ticks_per_s.map(|r| format!("{r:.0}"))),
        );
    }
    Ok(ExitCode::SUCCESS)
}

#[cfg(test)]
mod tests {
    #[test]
    fn node_names_give_role_instance_and_pid() {
        use runtime::link::Role;
        assert_eq!(super::parse_node("quadstep-plant-demo (pid 12)"), Some((Role::Plant, "demo".into(), 12)));
        assert_eq!(super::parse_node("quadstep-ctrl-a-b_c (pid 7)"), Some((Role::Ctrl, "a-b_c".into(), 7)));
        assert_eq!(super::parse_node("quadstep-monitor-demo (pid 7)"), None, "a monitor is not a side");
        assert_eq!(super::parse_node("a node without details"), None);
        assert!(super::age_s(std::process::id()).is_some_and(|a| a >= 0.0));
    }
}
