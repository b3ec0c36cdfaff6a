//! `lockstep_uds` and `lockstep_udp`: the lockstep tick (plant RK4 + noise in this
//! process, AIBC in a `sock-ctrl` helper) over a Unix datagram socket or UDP on
//! 127.0.0.1, blocking receive on both sides, the `Sample`/`Command` bytes as on iceoryx2.

use std::net::UdpSocket;
use std::os::unix::net::UnixDatagram;
use std::path::{Path, PathBuf};
use std::time::Duration;

use anyhow::{bail, Context, Result};
use clap::Args;
use common::config::Config;
use common::metrics::{MetricsAccumulator, TraceRow};
use common::rt::{now_ns, LatencyHistogram};
use common::wire::{Command, Header, Sample, FLAG_STOP, PROTOCOL_VERSION};
use common::Trajectory;
use ctrl_proc::{AnyController, Controller};
use plant_proc::lockstep::{judge, Verdict};
use plant_proc::Plant;

use super::bytes::{as_bytes, from_bytes};
use super::child::{arg, unique, Helper};

/// A blocking receive gives up after this long.
const RECV_TIMEOUT: Duration = Duration::from_secs(10);
/// The greeting the helper sends once its socket is connected.
const HELLO: &[u8] = b"quadstep-sock-ctrl";

/// A connected datagram socket.
trait Dgram {
    fn send_all(&self, b: &[u8]) -> std::io::Result<usize>;
    fn recv_one(&self, b: &mut [u8]) -> std::io::Result<usize>;
}

impl Dgram for UnixDatagram {
    #[inline]
    fn send_all(&self, b: &[u8]) -> std::io::Result<usize> {
        self.send(b)
    }
    #[inline]
    fn recv_one(&self, b: &mut [u8]) -> std::io::Result<usize> {
        self.recv(b)
    }
}

impl Dgram for UdpSocket {
    #[inline]
    fn send_all(&self, b: &[u8]) -> std::io::Result<usize> {
        self.send(b)
    }
    #[inline]
    fn recv_one(&self, b: &mut [u8]) -> std::io::Result<usize> {
        self.recv(b)
    }
}

/// Which socket.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Kind {
    /// Unix datagram socket.
    Uds,
    /// UDP on 127.0.0.1.
    Udp,
}

/// Arguments of the hidden `sock-ctrl` role.
#[derive(Debug, Clone, Args)]
pub struct SockCtrlArgs {
    /// The bench's Unix socket path (UDS mode).
    #[arg(long, conflicts_with = "udp_port")]
    pub uds: Option<PathBuf>,
    /// This helper's Unix socket path (UDS mode).
    #[arg(long, requires = "uds")]
    pub path: Option<PathBuf>,
    /// The bench's UDP port on 127.0.0.1 (UDP mode).
    #[arg(long)]
    pub udp_port: Option<u16>,
    /// Config of the flight (the controller's gains, h, trajectory).
    #[arg(long)]
    pub config: PathBuf,
    /// Core to pin to.
    #[arg(long, default_value_t = 1)]
    pub core: usize,
}

/// Outcome of one socket run.
pub struct SockRun {
    /// Sample sent → command received, per tick.
    pub round_trip: LatencyHistogram,
    /// Ticks run.
    pub ticks: u64,
    /// Wall time of the tick loop (ns).
    pub loop_ns: u64,
    /// x-RMSE of the true flight (m): the controller really flew.
    pub rmse_x: f64,
    /// Allocations of this side's tick loop.
    pub allocations: u64,
}

/// The controller helper: connect, greet, then answer samples until a stop sample.
pub fn ctrl_main(a: &SockCtrlArgs) -> Result<()> {
    let _ = common::rt::setup(&super::free_realtime(), a.core);
    let cfg = Config::load(Some(&a.config), &[])?;
    match (&a.uds, &a.path, a.udp_port) {
        (Some(peer), Some(path), None) => {
            let _ = std::fs::remove_file(path);
            let s = UnixDatagram::bind(path).with_context(|| format!("binding {}", path.display()))?;
            let r = (|| {
                s.connect(peer).with_context(|| format!("connecting to {}", peer.display()))?;
                s.set_read_timeout(Some(RECV_TIMEOUT))?;
                ctrl_loop(&s, &cfg)
            })();
            let _ = std::fs::remove_file(path);
            r
        }
        (None, None, Some(port)) => {
            let s = UdpSocket::bind("127.0.0.1:0")?;
            s.connect(("127.0.0.1", port))?;
            s.set_read_timeout(Some(RECV_TIMEOUT))?;
            ctrl_loop(&s, &cfg)
        }
        _ => bail!("sock-ctrl: give --uds PATH --path PATH, or --udp-port PORT"),
    }
}

fn ctrl_loop(s: &impl Dgram, cfg: &Config) -> Result<()> {
    let mut ctrl = AnyController::from_config(cfg)?;
    let traj = Trajectory::from_config(&cfg.trajectory);
    let h = cfg.sim.h;
    s.send_all(HELLO)?;
    let mut buf = [0u8; 256];
    loop {
        let n = s.recv_one(&mut buf).context("sock-ctrl: waiting for a sample")?;
        let received = now_ns();
        let Some(sample) = from_bytes::<Sample>(&buf[..n]) else { bail!("sock-ctrl: datagram of {n} bytes") };
        if sample.header.version != PROTOCOL_VERSION {
            bail!("sock-ctrl: sample of protocol v{}", sample.header.version);
        }
        if sample.header.flags & FLAG_STOP != 0 {
            return Ok(());
        }
        let k = sample.header.tick;
        let r = traj.at(k as f64 * h);
        let out = ctrl.update(&sample.state(), &r);
        let now = now_ns();
        let cmd = out.command(k, &r, now, now - received);
        s.send_all(as_bytes(&cmd))?;
    }
}

/// Runs the lockstep flight of `cfg` over a socket of `kind` against a `sock-ctrl` helper on core 1.
pub fn run(kind: Kind, cfg: &Config, dir: &Path) -> Result<SockRun> {
    let cfg_path = dir.join(match kind {
        Kind::Uds => "lockstep_uds.config.toml",
        Kind::Udp => "lockstep_udp.config.toml",
    });
    std::fs::write(&cfg_path, cfg.to_toml()).with_context(|| format!("writing {}", cfg_path.display()))?;
    match kind {
        Kind::Uds => {
            let stem = std::env::temp_dir().join(unique("uds"));
            let (ours, theirs) = (stem.with_extension("plant.sock"), stem.with_extension("ctrl.sock"));
            let s = UnixDatagram::bind(&ours).with_context(|| format!("binding {}", ours.display()))?;
            let r = (|| {
                let helper = Helper::spawn(
                    "sock-ctrl",
                    &[arg("--uds"), arg(&ours), arg("--path"), arg(&theirs), arg("--config"), arg(&cfg_path)],
                )?;
                s.set_read_timeout(Some(RECV_TIMEOUT))?;
                let mut buf = [0u8; 64];
                let (_, from) = s.recv_from(&mut buf).context("lockstep_uds: no greeting from sock-ctrl")?;
                let Some(p) = from.as_pathname() else { bail!("lockstep_uds: greeting from an unnamed socket") };
                s.connect(p)?;
                plant_loop(&s, cfg, helper)
            })();
            let _ = std::fs::remove_file(&ours);
            r
        }
        Kind::Udp => {
            let s = UdpSocket::bind("127.0.0.1:0")?;
            let port = s.local_addr()?.port();
            let helper = Helper::spawn(
                "sock-ctrl",
                &[arg("--udp-port"), arg(port.to_string()), arg("--config"), arg(&cfg_path)],
            )?;
            s.set_read_timeout(Some(RECV_TIMEOUT))?;
            let mut buf = [0u8; 64];
            let (_, from) = s.recv_from(&mut buf).context("lockstep_udp: no greeting from sock-ctrl")?;
            if !from.ip().is_loopback() {
                bail!("lockstep_udp: greeting from {from}, not loopback");
            }
            s.connect(from)?;
            plant_loop(&s, cfg, helper)
        }
    }
}

/// The plant side of the socket lockstep: the tick of `plant_proc::lockstep` at free pace.
fn plant_loop(s: &impl Dgram, cfg: &Config, helper: Helper) -> Result<SockRun> {
    let ticks = cfg.sim.ticks();
    let h = cfg.sim.h;
    let mut plant = Plant::new(cfg);
    let act = *plant.actuator();
    let traj = Trajectory::from_config(&cfg.trajectory);
    let mut acc = MetricsAccumulator::new(h);
    let mut rtt = LatencyHistogram::new();
    let mut buf = [0u8; 256];
    let mut ticks_run = 0;
    let mark = common::alloc_count::allocations();
    let loop_start = now_ns();
    for k in 0..ticks {
        let t = k as f64 * h;
        let r = traj.at(t);
        let y = plant.sample();
        let sent = now_ns();
        s.send_all(as_bytes(&Sample::of(Header::new(k, 0, sent), &y)))?;
        let c = loop {
            let n = s.recv_one(&mut buf).with_context(|| format!("no command for tick {k}"))?;
            let Some(c) = from_bytes::<Command>(&buf[..n]) else { bail!("datagram of {n} bytes for tick {k}") };
            match judge(&c, k, sent, &act) {
                Verdict::Accept => break c,
                Verdict::Stale => {}
                v => bail!("command for tick {k} refused: {v:?}"),
            }
        };
        rtt.record(now_ns() - sent);
        let w = act.wrench(c.omega1, c.omega2);
        let truth = *plant.state();
        let sat = act.at_limit(c.omega1) || act.at_limit(c.omega2);
        let row = TraceRow::of(k, t, &truth, &r, w, (c.omega1, c.omega2), c.m, sat);
        ticks_run += 1;
        if acc.push(&row).is_some() {
            break;
        }
        plant.step(t, h, w);
    }
    let loop_ns = now_ns() - loop_start;
    let allocations = common::alloc_count::allocations() - mark;
    s.send_all(as_bytes(&Sample::of(Header::new(ticks_run, FLAG_STOP, now_ns()), &Default::default())))?;
    helper.wait(Duration::from_secs(10))?;
    Ok(SockRun { round_trip: rtt, ticks: ticks_run, loop_ns, rmse_x: acc.finish().rmse_x, allocations })
}
