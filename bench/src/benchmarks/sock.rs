//! `lockstep_uds` and `lockstep_udp`: the lockstep tick over a Unix datagram socket or
//! UDP on 127.0.0.1: the very clock master of the plant process (`runtime::clock_master`
//! with the simulated plant) in this process, the very controller loop
//! (`runtime::controller_loop` with AIBC) in a `sock-ctrl` helper, both over
//! `runtime::link::dgram` with blocking waits, the `Sample`/`Command` bytes as on iceoryx2.

use std::net::UdpSocket;
use std::os::unix::net::UnixDatagram;
use std::path::{Path, PathBuf};
use std::time::Duration;

use anyhow::{bail, Context, Result};
use clap::Args;
use common::config::{Config, WaitStrategy};
use common::wire::{Command, Sample};
use ctrl_proc::AnyController;
use plant_proc::vehicle::SimVehicle;
use runtime::clock_master::{self, Params};
use runtime::histogram::LatencyHistogram;
use runtime::link::dgram::{Dgram, DgramLink};
use runtime::watch::LoopGauges;

use super::child::{arg, unique, Helper};

/// A blocking receive gives up after this long.
const RECV_TIMEOUT: Duration = Duration::from_secs(10);
/// The greeting the helper sends once its socket is connected.
const HELLO: &[u8] = b"quadstep-sock-ctrl";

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
    let _ = runtime::realtime::setup(&super::free_realtime(), a.core);
    let cfg = Config::load(Some(&a.config), &[])?;
    match (&a.uds, &a.path, a.udp_port) {
        (Some(peer), Some(path), None) => {
            let _ = std::fs::remove_file(path);
            let s = UnixDatagram::bind(path).with_context(|| format!("binding {}", path.display()))?;
            let r = (|| {
                s.connect(peer).with_context(|| format!("connecting to {}", peer.display()))?;
                s.set_read_timeout(Some(RECV_TIMEOUT))?;
                ctrl_loop(s, &cfg)
            })();
            let _ = std::fs::remove_file(path);
            r
        }
        (None, None, Some(port)) => {
            let s = UdpSocket::bind("127.0.0.1:0")?;
            s.connect(("127.0.0.1", port))?;
            s.set_read_timeout(Some(RECV_TIMEOUT))?;
            ctrl_loop(s, &cfg)
        }
        _ => bail!("sock-ctrl: give --uds PATH --path PATH, or --udp-port PORT"),
    }
}

/// Both sides wait blocking on the socket (what a socket user does).
fn blocking(cfg: &Config) -> Config {
    let mut c = cfg.clone();
    c.lockstep.plant_wait = WaitStrategy::Block;
    c.lockstep.ctrl_wait = WaitStrategy::Block;
    c.lockstep.peer_timeout_ms = RECV_TIMEOUT.as_millis() as u64;
    c
}

fn ctrl_loop<S: Dgram>(s: S, cfg: &Config) -> Result<()> {
    let cfg = blocking(cfg);
    let ctrl = AnyController::from_config(&cfg)?;
    s.send_one(HELLO)?;
    let mut link = DgramLink::<S, Command, Sample>::new(s, RECV_TIMEOUT);
    let run = runtime::controller_loop::run(&mut link, ctrl, &cfg, None, Default::default());
    match run.result.ending {
        runtime::outcome::Ending::PlantStopped => Ok(()),
        e => bail!("sock-ctrl: the loop ended: {e}: {}", run.result.transport_error.unwrap_or_default()),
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
                plant_loop(s, cfg, helper)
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
            plant_loop(s, cfg, helper)
        }
    }
}

/// The plant side of the socket lockstep: the clock master of the plant process at free pace.
fn plant_loop<S: Dgram>(s: S, cfg: &Config, helper: Helper) -> Result<SockRun> {
    let cfg = blocking(cfg);
    let mut p = Params::from_config(&cfg);
    p.realtime = false;
    p.record_ticks = 0;
    let mut link = DgramLink::<S, Sample, Command>::new(s, RECV_TIMEOUT);
    let mut vehicle = SimVehicle::new(&cfg);
    let gauges = LoopGauges::default();
    let run =
        clock_master::run(&mut link, &mut vehicle, p, &cfg, &gauges, Default::default()).unwrap_or_else(|e| match e {});
    helper.wait(Duration::from_secs(10))?;
    let r = &run.result;
    if !matches!(r.ending, runtime::outcome::Ending::Completed | runtime::outcome::Ending::Diverged)
        || r.rejected.total() > 0
    {
        bail!(
            "the socket flight ended ({}) after {} ticks ({} rejected): {}",
            r.ending,
            r.ticks,
            r.rejected.total(),
            r.transport_error.clone().unwrap_or_default()
        );
    }
    Ok(SockRun {
        ticks: r.ticks,
        loop_ns: r.loop_ns,
        rmse_x: r.metrics.rmse_x,
        allocations: r.allocations_in_loop,
        round_trip: run.round_trip,
    })
}
