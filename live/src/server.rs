//! The live thread: a normal (non-real-time) thread with an iceoryx2 node of its own that reads
//! an instance's truth stream and serves it to Foxglove over the SDK's WebSocket server.
//!
//! Why it cannot slow the loop:
//! - It only subscribes to the truth stream, which the plant publishes anyway. The service
//!   overwrites the oldest sample when a subscriber's 4-sample buffer is full (safe overflow), so
//!   the plant never waits for this thread; the subscriber is opened before [`LiveServer::start`]
//!   returns, so its connection is set up before the loop starts, not inside a tick.
//! - It runs one single-threaded tokio runtime on itself: no worker threads. It polls the
//!   subscriber every millisecond (a bounded queue: whatever it did not drain in time was
//!   overwritten) and hands at most `--live-rate` messages a second per topic to the server.
//! - The SDK's server queues each viewer's messages in a bounded backlog and drops the oldest
//!   when a viewer is slow or stalled ([`BACKLOG`]); `log` never waits on a socket.
//! - Viewers connect to a front on the asked address, which relays each connection byte for byte
//!   to the SDK's server on a loopback port ([`compat`]): the SDK 0.30 accepts only the
//!   subprotocol names `foxglove.sdk.v1`/`v1.1`, and the front lets a viewer that offers the
//!   specification's `foxglove.websocket.v1` (Lichtblick, Foxglove Studio 1.x) in under that name.
//! - It drops SCHED_FIFO if it inherited it, and its allocations are counted apart
//!   (`runtime::alloc_count::exclude_this_thread`), so the loop's allocation count is the loop's.

use std::net::SocketAddr;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{mpsc, Arc};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use common::config::Pace;
use common::vehicle::Path;
use common::wire::Truth;
use common::Config;
use foxglove::{PartialMetadata, RawChannel, Schema};

use crate::topics::{self, EventTracker, Geometry, Message, TickTiming, Topic};
use crate::{LiveAddr, LiveError};

/// Messages queued per viewer before the oldest are dropped (the SDK's default, made explicit):
/// about half a second of every topic at 250 Hz.
pub const BACKLOG: usize = 1024;

/// How often the thread drains the truth subscriber.
const POLL: Duration = Duration::from_millis(1);

/// Stack of the live thread: under mlockall(MCL_FUTURE) a thread's whole stack is resident.
const STACK: usize = 1024 * 1024;

/// What the live thread serves, and from where.
#[derive(Debug, Clone)]
pub struct LiveOptions {
    /// Where to listen.
    pub addr: LiveAddr,
    /// Messages per second per state topic.
    pub rate_hz: u32,
    /// The iceoryx2 instance whose truth stream is read.
    pub instance: String,
    /// The flight's config (h, pace, budget, plant geometry, trajectory).
    pub config: Config,
}

/// A running live view; stops (and is joined) on drop.
pub struct LiveServer {
    addr: SocketAddr,
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
}

impl LiveServer {
    /// Starts the live thread: subscribes to the truth stream and starts listening before it
    /// returns (so a viewer may connect at once, and no subscriber joins mid-flight).
    pub fn start(opts: LiveOptions) -> Result<Self, LiveError> {
        // The vehicle drawn is the config's: a quad whose rotors cannot be laid out is refused here.
        Geometry::of_config(&opts.config).map_err(LiveError::Vehicle)?;
        let stop = Arc::new(AtomicBool::new(false));
        let (ready_tx, ready_rx) = mpsc::sync_channel::<Result<SocketAddr, LiveError>>(1);
        let s = stop.clone();
        let thread = std::thread::Builder::new()
            .name("quadstep-live".into())
            .stack_size(STACK)
            .spawn(move || run(opts, &s, ready_tx))
            .map_err(LiveError::Thread)?;
        match ready_rx.recv() {
            Ok(Ok(addr)) => Ok(Self { addr, stop, thread: Some(thread) }),
            Ok(Err(e)) => {
                let _ = thread.join();
                Err(e)
            }
            Err(_) => {
                let _ = thread.join();
                Err(LiveError::Died)
            }
        }
    }

    /// The address it listens on (the port the system chose for port 0).
    pub fn local_addr(&self) -> SocketAddr {
        self.addr
    }

    /// The URL a viewer opens.
    pub fn url(&self) -> String {
        format!("ws://{}", self.addr)
    }
}

impl Drop for LiveServer {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// Leaves SCHED_FIFO/RR if this thread inherited it from a real-time parent thread.
fn drop_realtime_priority() {
    // SAFETY: plain syscalls on the calling thread with valid arguments.
    unsafe {
        let policy = libc::sched_getscheduler(0);
        if policy == libc::SCHED_FIFO || policy == libc::SCHED_RR {
            let p = libc::sched_param { sched_priority: 0 };
            let _ = libc::sched_setscheduler(0, libc::SCHED_OTHER, &p);
        }
    }
}

fn run(opts: LiveOptions, stop: &AtomicBool, ready: mpsc::SyncSender<Result<SocketAddr, LiveError>>) {
    runtime::alloc_count::exclude_this_thread();
    drop_realtime_priority();
    let monitor = match transports::iox::TruthMonitor::open(&opts.instance) {
        Ok(m) => m,
        Err(e) => {
            let _ = ready.send(Err(LiveError::Truth(e)));
            return;
        }
    };
    // Current-thread: the server's tasks run on this thread. A blocking-pool thread (tokio's
    // address lookup) is counted apart too.
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .on_thread_start(runtime::alloc_count::exclude_this_thread)
        .build();
    let rt = match rt {
        Ok(rt) => rt,
        Err(e) => {
            let _ = ready.send(Err(LiveError::Runtime(e)));
            return;
        }
    };
    rt.block_on(serve(opts, monitor, stop, ready));
    // Dropping the runtime drops the server's tasks and closes every viewer's socket: a stalled
    // viewer never holds the thread.
}

/// The channels of one context, one per topic, in [`Topic::ALL`] order.
fn channels(ctx: &Arc<foxglove::Context>, kind: common::vehicle::Kind) -> Result<Vec<Arc<RawChannel>>, LiveError> {
    Topic::ALL
        .iter()
        .map(|t| {
            let s = t.schema_for(kind);
            ctx.channel_builder(s.topic)
                .message_encoding(s.message_encoding)
                .schema(Schema::new(s.schema_name, s.schema_encoding, s.schema))
                .build_raw()
                .map_err(|e| LiveError::Channel(s.topic, e.to_string()))
        })
        .collect()
}

async fn serve(
    opts: LiveOptions,
    mut monitor: transports::iox::TruthMonitor,
    stop: &AtomicBool,
    ready: mpsc::SyncSender<Result<SocketAddr, LiveError>>,
) {
    let ctx = foxglove::Context::new();
    let chans = match channels(&ctx, opts.config.sim.vehicle) {
        Ok(c) => c,
        Err(e) => {
            let _ = ready.send(Err(e));
            return;
        }
    };
    // Viewers reach the SDK's server through the front (`compat`), which listens where asked.
    let front = match tokio::net::TcpListener::bind(format!("{}:{}", opts.addr.host, opts.addr.port)).await {
        Ok(l) => l,
        Err(e) => {
            let _ = ready.send(Err(LiveError::Listen(opts.addr.to_string(), e.to_string())));
            return;
        }
    };
    let server = foxglove::WebSocketServer::new()
        .name(format!("quadstep {}", opts.instance))
        .bind("127.0.0.1", 0)
        .message_backlog_size(BACKLOG)
        .context(&ctx)
        .start()
        .await;
    let server = match server {
        Ok(s) => s,
        Err(e) => {
            let _ = ready.send(Err(LiveError::Listen(opts.addr.to_string(), e.to_string())));
            return;
        }
    };
    let inner = SocketAddr::new([127, 0, 0, 1].into(), server.port());
    let addr = match front.local_addr() {
        Ok(a) => resolve(&opts.addr, a.port()),
        Err(e) => {
            let _ = ready.send(Err(LiveError::Listen(opts.addr.to_string(), e.to_string())));
            return;
        }
    };
    if ready.send(Ok(addr)).is_err() {
        return;
    }
    let front = tokio::spawn(compat::serve(front, inner));
    let mut feed = Feed::new(&opts);
    let mut out = Vec::with_capacity(64);
    let publish = |out: &mut Vec<Message>| {
        for m in out.drain(..) {
            chans[m.topic.index()].log_with_meta(&m.data, PartialMetadata { log_time: Some(m.log_time_ns) });
        }
    };
    while !stop.load(Ordering::Relaxed) {
        while let Some(tr) = monitor.next_pending() {
            feed.observe(&tr, Instant::now(), &mut out);
        }
        publish(&mut out);
        tokio::time::sleep(POLL).await;
    }
    while let Some(tr) = monitor.next_pending() {
        feed.observe(&tr, Instant::now(), &mut out);
    }
    feed.finish(&mut out);
    publish(&mut out);
    let _ = server.stop();
    front.abort();
}

fn resolve(asked: &LiveAddr, port: u16) -> SocketAddr {
    let ip = asked.host.trim_start_matches('[').trim_end_matches(']').parse().unwrap_or([127, 0, 0, 1].into());
    SocketAddr::new(ip, port)
}

/// From truths as they come to messages at the viewer's rate: every truth feeds the events and
/// the window's worst timing; the state topics go out at most `rate_hz` times a second.
pub struct Feed {
    every: Duration,
    next_at: Option<Instant>,
    h: f64,
    period_ns: u64,
    realtime: bool,
    budget_us: f64,
    geometry: Geometry,
    trajectory: Path,
    events: EventTracker,
    grid_min: Option<i128>,
    window_worst_jitter_ns: Option<i128>,
    window_misses_from: Option<u64>,
    window_ticks: u64,
    last_misses: u64,
}

impl Feed {
    /// A feed for a flight of `opts.config`.
    pub fn new(opts: &LiveOptions) -> Self {
        let c = &opts.config;
        Self {
            every: Duration::from_secs_f64(1.0 / opts.rate_hz.max(1) as f64),
            next_at: None,
            h: c.sim.h,
            period_ns: (c.sim.h * 1e9).round() as u64,
            realtime: c.lockstep.pace == Pace::Realtime,
            budget_us: c.lockstep.budget_us as f64,
            // Invariant: `LiveServer::start` refused a config whose geometry fails (and the
            // planar vehicle's cannot), before any feed was made.
            geometry: Geometry::of_config(c).expect("the vehicle's geometry was checked by LiveServer::start"),
            trajectory: Path::of_config(c),
            events: EventTracker::new(),
            grid_min: None,
            window_worst_jitter_ns: None,
            window_misses_from: None,
            window_ticks: 0,
            last_misses: 0,
        }
    }

    /// One truth seen at `now`: its events, and the state topics when the window is due.
    pub fn observe(&mut self, tr: &Truth, now: Instant, out: &mut Vec<Message>) {
        let k = tr.header.tick;
        let t = k as f64 * self.h;
        self.events.observe(tr, t, out);
        if self.realtime {
            let off = topics::grid_offset_ns(tr.header.stamp_ns, k, self.period_ns);
            let min = self.grid_min.map_or(off, |m| m.min(off));
            self.grid_min = Some(min);
            let j = off - min;
            self.window_worst_jitter_ns = Some(self.window_worst_jitter_ns.map_or(j, |w| w.max(j)));
        }
        self.window_misses_from.get_or_insert(self.last_misses);
        self.window_ticks += 1;
        self.last_misses = self.last_misses.max(tr.deadline_misses);
        if self.next_at.is_some_and(|due| now < due) {
            return;
        }
        self.next_at = Some(now + self.every);
        let timing = TickTiming {
            publish_jitter_us: self.window_worst_jitter_ns.map(|j| j as f64 / 1e3),
            round_trip_us: None,
            wake_lateness_us: None,
            budget_us: self.budget_us,
            misses: self.last_misses - self.window_misses_from.unwrap_or(self.last_misses),
            window_ticks: self.window_ticks,
        };
        topics::state_messages(tr, t, self.trajectory.position(t), &timing, &self.geometry, out);
        self.window_worst_jitter_ns = None;
        self.window_misses_from = None;
        self.window_ticks = 0;
    }

    /// The end of the flight: the spans still open.
    pub fn finish(&mut self, out: &mut Vec<Message>) {
        self.events.finish(out);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use common::wire::{Header, FLAG_HELD};

    fn opts(rate_hz: u32) -> LiveOptions {
        LiveOptions {
            addr: "127.0.0.1:0".parse().unwrap(),
            rate_hz,
            instance: "unused".into(),
            config: Config::default(),
        }
    }

    #[test]
    fn the_feed_keeps_to_its_rate_and_a_window_reports_its_worst_tick_and_its_misses() {
        let mut f = Feed::new(&opts(250));
        let t0 = Instant::now();
        let mut out = Vec::new();
        let mut misses = 0;
        for k in 0..1000u64 {
            let late = if k == 501 { 300_000 } else { 2_000 };
            if k == 502 {
                misses += 1;
            }
            let flags = if k == 502 { FLAG_HELD } else { 0 };
            let tr = Truth {
                header: Header::new(k, flags, 1_000_000_000 + k * 1_000_000 + late),
                deadline_misses: misses,
                ..Truth::default()
            };
            f.observe(&tr, t0 + Duration::from_millis(k), &mut out);
        }
        let lat: Vec<serde_json::Value> = out
            .iter()
            .filter(|m| m.topic == Topic::Latency)
            .map(|m| serde_json::from_slice(&m.data).unwrap())
            .collect();
        assert_eq!(lat.len(), 250, "one latency message per 4 ms of wall time");
        let worst = lat.iter().map(|v| v["publish_jitter_us"].as_f64().unwrap()).fold(0.0, f64::max);
        assert!((worst - 298.0).abs() < 1e-9, "{worst}");
        assert_eq!(lat.iter().map(|v| v["misses"].as_u64().unwrap()).sum::<u64>(), 1);
        assert_eq!(lat.iter().map(|v| v["window_ticks"].as_u64().unwrap()).sum::<u64>(), 1000 - 3);
        assert_eq!(out.iter().filter(|m| m.topic == Topic::Tf).count(), 250);
        assert_eq!(out.iter().filter(|m| m.topic == Topic::Log).count(), 2, "a miss starts and ends");
    }
}

/// The front viewers connect to: each connection is relayed to the SDK's server unchanged, but
/// for the one header of the WebSocket upgrade that names the subprotocol.
///
/// The SDK 0.30 negotiates only `foxglove.sdk.v1` and `foxglove.sdk.v1.1`, the names it gives the
/// message set of the specification's `foxglove.websocket.v1`, and answers a viewer offering only
/// the latter with 400. Lichtblick 1.10 (and Foxglove Studio 1.x, through `@foxglove/ws-protocol`
/// 0.7) offer only `foxglove.websocket.v1`; with that offer renamed, Lichtblick took all eight
/// channels with no complaint about a schema or a field (docs/live-view.md, "Seen in a real viewer").
pub mod compat {
    use std::net::SocketAddr;

    use tokio::io::{AsyncReadExt, AsyncWriteExt};
    use tokio::net::{TcpListener, TcpStream};

    /// The subprotocol of the Foxglove WebSocket specification (and of the viewers that speak it).
    pub const SPEC: &str = "foxglove.websocket.v1";
    /// The SDK's name for the same message set.
    pub const SDK: &str = "foxglove.sdk.v1";
    /// The longest upgrade request or answer read (a browser's is under 2 KiB).
    const MAX_HEAD: usize = 16 * 1024;

    /// Accepts viewers until the task is aborted; a relay that fails ends only its connection.
    pub async fn serve(front: TcpListener, inner: SocketAddr) {
        loop {
            match front.accept().await {
                Ok((viewer, _)) => {
                    let _ = viewer.set_nodelay(true);
                    tokio::spawn(async move {
                        let _ = relay(viewer, inner).await;
                    });
                }
                // Out of descriptors, say: try again later rather than spin on the error.
                Err(_) => tokio::time::sleep(std::time::Duration::from_millis(50)).await,
            }
        }
    }

    async fn relay(mut viewer: TcpStream, inner: SocketAddr) -> std::io::Result<()> {
        let (head, rest) = read_head(&mut viewer).await?;
        let (head, renamed) = rename_offer(&head);
        let mut sdk = TcpStream::connect(inner).await?;
        sdk.set_nodelay(true)?;
        sdk.write_all(&head).await?;
        sdk.write_all(&rest).await?;
        let (answer, rest) = read_head(&mut sdk).await?;
        let answer = if renamed { rename_answer(&answer) } else { answer };
        viewer.write_all(&answer).await?;
        viewer.write_all(&rest).await?;
        tokio::io::copy_bidirectional(&mut viewer, &mut sdk).await?;
        Ok(())
    }

    /// Reads an HTTP head (through the blank line); returns it and whatever came after it.
    async fn read_head(s: &mut TcpStream) -> std::io::Result<(Vec<u8>, Vec<u8>)> {
        let mut buf = Vec::with_capacity(2048);
        let mut chunk = [0u8; 2048];
        loop {
            if let Some(end) = buf.windows(4).position(|w| w == b"\r\n\r\n") {
                let rest = buf.split_off(end + 4);
                return Ok((buf, rest));
            }
            if buf.len() > MAX_HEAD {
                return Err(std::io::Error::new(std::io::ErrorKind::InvalidData, "HTTP head over 16 KiB"));
            }
            let n = s.read(&mut chunk).await?;
            if n == 0 {
                return Err(std::io::ErrorKind::UnexpectedEof.into());
            }
            buf.extend_from_slice(&chunk[..n]);
        }
    }

    fn is_protocol_header(line: &str) -> Option<(&str, &str)> {
        let (name, value) = line.split_once(':')?;
        name.trim().eq_ignore_ascii_case("sec-websocket-protocol").then_some((name, value))
    }

    /// Renames an offer of [`SPEC`] to [`SDK`] when the viewer offers none of the SDK's names;
    /// returns the request and whether it renamed. Any other request passes unchanged.
    pub fn rename_offer(head: &[u8]) -> (Vec<u8>, bool) {
        let Ok(text) = std::str::from_utf8(head) else { return (head.to_vec(), false) };
        let offered: Vec<&str> =
            text.split("\r\n").filter_map(is_protocol_header).flat_map(|(_, v)| v.split(',')).map(str::trim).collect();
        if !offered.contains(&SPEC) || offered.iter().any(|p| p.starts_with("foxglove.sdk.")) {
            return (head.to_vec(), false);
        }
        (rewrite(text, SPEC, SDK).into_bytes(), true)
    }

    /// Renames [`SDK`] in the server's answer back to [`SPEC`], the name the viewer offered.
    pub fn rename_answer(head: &[u8]) -> Vec<u8> {
        match std::str::from_utf8(head) {
            Ok(text) => rewrite(text, SDK, SPEC).into_bytes(),
            Err(_) => head.to_vec(),
        }
    }

    /// `from` → `to` as a whole value in the subprotocol header lines only.
    fn rewrite(text: &str, from: &str, to: &str) -> String {
        text.split("\r\n")
            .map(|line| match is_protocol_header(line) {
                Some((name, value)) => {
                    let values: Vec<&str> =
                        value.split(',').map(str::trim).map(|v| if v == from { to } else { v }).collect();
                    format!("{name}: {}", values.join(", "))
                }
                None => line.to_string(),
            })
            .collect::<Vec<_>>()
            .join("\r\n")
    }

    #[cfg(test)]
    mod tests {
        use super::*;

        const OFFER: &str =
            "GET / HTTP/1.1\r\nHost: x\r\nUpgrade: websocket\r\nSec-WebSocket-Protocol: foxglove.websocket.v1\r\n\r\n";

        #[test]
        fn a_spec_only_offer_is_renamed_and_the_answer_renamed_back() {
            let (req, renamed) = rename_offer(OFFER.as_bytes());
            assert!(renamed);
            assert_eq!(
                String::from_utf8(req).unwrap(),
                OFFER.replace("foxglove.websocket.v1", "foxglove.sdk.v1"),
                "only the header's value changes"
            );
            let answer = "HTTP/1.1 101 Switching Protocols\r\nsec-websocket-protocol: foxglove.sdk.v1\r\n\r\n";
            assert_eq!(
                String::from_utf8(rename_answer(answer.as_bytes())).unwrap(),
                "HTTP/1.1 101 Switching Protocols\r\nsec-websocket-protocol: foxglove.websocket.v1\r\n\r\n"
            );
        }

        #[test]
        fn an_offer_the_sdk_takes_or_no_offer_passes_unchanged() {
            for head in [
                OFFER.replace("foxglove.websocket.v1", "foxglove.sdk.v1, foxglove.websocket.v1"),
                OFFER.replace("foxglove.websocket.v1", "foxglove.sdk.v1.1"),
                OFFER.replace("Sec-WebSocket-Protocol: foxglove.websocket.v1\r\n", ""),
                OFFER.replace("foxglove.websocket.v1", "foxglove.websocket.v10"),
            ] {
                let (req, renamed) = rename_offer(head.as_bytes());
                assert!(!renamed, "{head}");
                assert_eq!(req, head.as_bytes());
            }
        }
    }
}
