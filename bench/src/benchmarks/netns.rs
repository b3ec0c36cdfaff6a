//! Two network namespaces on one host for the Zenoh flight: the controller in a namespace of its
//! own, joined to the launcher's by a veth pair, so its packets cross a network device rather than
//! loopback (the stand-in for a companion computer on a second host). Made with `ip` (iproute2),
//! which needs CAP_SYS_ADMIN and CAP_NET_ADMIN; where they are missing the variant is skipped and
//! the reason kept.

use std::net::Ipv4Addr;
use std::path::PathBuf;
use std::process::Command;

use crate::launcher::CtrlNetns;

/// A namespace and its veth pair, removed on drop.
pub struct Pair {
    name: String,
    /// The plant's end of the veth pair (in the launcher's namespace).
    link: String,
    /// What the launcher needs to start the controller in it.
    pub netns: CtrlNetns,
}

/// Runs `ip ARGS`; the error is `ip`'s own words (tests/zenoh.rs's namespaces use it too).
pub fn ip(args: &[&str]) -> Result<(), String> {
    let o = Command::new("ip").args(args).output().map_err(|e| format!("ip {}: {e}", args.join(" ")))?;
    if o.status.success() {
        Ok(())
    } else {
        Err(format!("ip {}: {}", args.join(" "), String::from_utf8_lossy(&o.stderr).trim()))
    }
}

impl Pair {
    /// Makes `quadstep-bench-<pid>` and a veth pair into it, 10.213.x.y/30 on both ends (x, y from
    /// the pid, so that two benches at once do not share a subnet).
    pub fn create() -> Result<Self, String> {
        remove_stale();
        let pid = std::process::id();
        let name = format!("quadstep-bench-{pid}");
        let (link, peer) = (format!("qsb{pid}p"), format!("qsb{pid}c"));
        let (x, y) = (((pid >> 6) & 0xff) as u8, ((pid & 63) * 4) as u8);
        let (plant_addr, ctrl_addr) = (Ipv4Addr::new(10, 213, x, y + 1), Ipv4Addr::new(10, 213, x, y + 2));
        ip(&["netns", "add", &name])?;
        let pair = Self {
            name: name.clone(),
            link: link.clone(),
            netns: CtrlNetns { path: PathBuf::from(format!("/run/netns/{name}")), plant_addr },
        };
        // From here a failure drops `pair`, which removes what was made.
        ip(&["link", "add", &link, "type", "veth", "peer", "name", &peer])?;
        ip(&["link", "set", &peer, "netns", &name])?;
        ip(&["addr", "add", &format!("{plant_addr}/30"), "dev", &link])?;
        ip(&["link", "set", &link, "up"])?;
        ip(&["-n", &name, "addr", "add", &format!("{ctrl_addr}/30"), "dev", &peer])?;
        ip(&["-n", &name, "link", "set", &peer, "up"])?;
        ip(&["-n", &name, "link", "set", "lo", "up"])?;
        Ok(pair)
    }
}

/// Removes the namespaces (and so their veth pairs) of earlier benches that died without their
/// drop (killed): `quadstep-bench-<pid>` whose pid no longer runs.
fn remove_stale() {
    let Ok(names) = std::fs::read_dir("/run/netns") else { return };
    for e in names.flatten() {
        let name = e.file_name().to_string_lossy().into_owned();
        let Some(pid) = name.strip_prefix("quadstep-bench-").and_then(|p| p.parse::<u32>().ok()) else { continue };
        if !std::path::Path::new(&format!("/proc/{pid}")).exists() {
            let _ = ip(&["link", "del", &format!("qsb{pid}p")]);
            let _ = ip(&["netns", "del", &name]);
        }
    }
}

impl Drop for Pair {
    fn drop(&mut self) {
        // Deleting one end deletes the pair; the namespace goes with its last process.
        let _ = ip(&["link", "del", &self.link]);
        let _ = ip(&["netns", "del", &self.name]);
    }
}
