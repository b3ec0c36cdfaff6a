//! The loop over Zenoh (crate `zenoh` 1.x, peer mode, TCP): plant and controller on two hosts.
//!
//! The only module that names Zenoh. It carries the same wire messages as iceoryx2, as their bytes
//! ([`runtime::link::bytes`]), with the same handshake and the same rules (PROTOCOL.md §11):
//! - **Data**: `quadstep/<I>/sample`, `…/command` and `…/truth` are Zenoh publications of the
//!   message's bytes (express, real-time priority, reliable, congestion control `Drop` so a
//!   dead peer never blocks the tick).
//! - **Greetings and the vehicle**: each side answers queries on `quadstep/<I>/hello/<role>/<tag>`
//!   with its `Hello`, and the plant on `quadstep/<I>/vehicle` with its `Vehicle`; the peer asks
//!   until it gets an answer or the start-up deadline passes (Zenoh has no history: a queryable is
//!   the greeting a late peer can still read). The controller also publishes its `Hello` once on
//!   its key, so a restarted controller is seen by the running plant without a query.
//! - **Liveness**: each side declares a liveliness token `quadstep/<I>/alive/<role>/<tag>`, `<tag>`
//!   a random 64-bit id of this session in hex. Zenoh drops a token when its session ends or its
//!   link breaks (a killed process closes its TCP connection at once), so a dead peer is the
//!   deletion of its token, noted by a callback into an atomic; a pid means nothing on another host.
//!
//! What runs where: Zenoh's own runtime threads receive, and a subscriber callback copies each
//! message into a bounded channel; the loop's thread only takes from it (`try_recv`,
//! `recv_timeout`). `put` runs on the loop's thread and allocates inside Zenoh (its payload buffer
//! and sample), which [`Link::ALLOCS_PER_SEND`] counts; allocations over this link are counted on
//! the loop's thread ([`Link::allocations`]), since Zenoh's runtime threads allocate per message by
//! design.

use std::sync::atomic::{AtomicU64, AtomicUsize, Ordering};
use std::sync::mpsc::{sync_channel, Receiver, RecvTimeoutError, SyncSender, TryRecvError};
use std::sync::Arc;
use std::time::{Duration, Instant};

use zenoh::liveliness::LivelinessToken;
use zenoh::pubsub::{Publisher, Subscriber};
use zenoh::qos::{CongestionControl, Priority};
use zenoh::query::Queryable;
use zenoh::sample::{Sample as ZSample, SampleKind};
use zenoh::{Session, Wait};

use common::wire::{Command, Hello, Sample, Truth, VehicleInfo, PROTOCOL_VERSION};
use runtime::link::bytes::{as_bytes, from_bytes, WireBytes};
use runtime::link::{Link, PeerLiveness, PlantEnd, Role, TransportError};

/// The default TCP port of a Zenoh endpoint (Zenoh's own default).
pub const DEFAULT_PORT: u16 = 7447;

/// How a process joins a Zenoh loop: peer mode, explicit endpoints, multicast scouting off unless asked.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct ZenohOptions {
    /// Endpoints to listen on (e.g. `tcp/0.0.0.0:7447`).
    pub listen: Vec<String>,
    /// Endpoints to connect to (e.g. `tcp/10.0.0.2:7447`).
    pub connect: Vec<String>,
    /// Multicast scouting on (off by default: only the endpoints given are used).
    pub scout: bool,
    /// A Zenoh config file (JSON5) as the base (`--zenoh-config`; else `ZENOH_CONFIG`, else Zenoh's defaults).
    pub config_file: Option<std::path::PathBuf>,
}

/// Checks one endpoint as Zenoh parses it (`tcp/HOST:PORT`, a port 0–65535: 0 to listen on any);
/// the error says what is wrong.
pub fn check_endpoint(s: &str) -> Result<(), String> {
    let e: zenoh::config::EndPoint = s.parse().map_err(|e| zenoh_words(&e))?;
    let proto = e.protocol();
    if proto.as_str() != "tcp" {
        return Err(format!("protocol `{}`: this build speaks tcp only (e.g. tcp/10.0.0.2:7447)", proto.as_str()));
    }
    let address = e.address();
    let port = address.as_str().rsplit_once(':').map(|(_, p)| p);
    if port.is_none_or(|p| p.parse::<u16>().is_err()) {
        return Err(format!("address `{}`: wants HOST:PORT with a port from 0 to 65535", address.as_str()));
    }
    Ok(())
}

/// Checks that Zenoh reads `path` as its config file (JSON5); the error is Zenoh's, in words.
pub fn check_config_file(path: &std::path::Path) -> Result<(), String> {
    zenoh::Config::from_file(path).map(drop).map_err(|e| zenoh_words(&e))
}

/// Zenoh's error as a user reads it: without the ` at <its source file>:<line>.` it ends with, and a
/// JSON5 parser's `Message { msg: "…", location: Some(Location { line, column }) }` as `… (line L,
/// column C)`.
pub fn zenoh_words(e: &dyn std::fmt::Display) -> String {
    // Every " at <file>.rs:<line>." (an error and each of its "- Caused by" causes carry one).
    let mut s = e.to_string();
    let mut from = 0;
    while let Some(i) = s[from..].find(" at ").map(|i| from + i) {
        let token_end = s[i + 4..].find(char::is_whitespace).map_or(s.len(), |j| i + 4 + j);
        let token = s[i + 4..token_end].trim_end_matches('.');
        let is_source = token.rsplit_once(':').is_some_and(|(file, line)| {
            file.ends_with(".rs") && !line.is_empty() && line.bytes().all(|b| b.is_ascii_digit())
        });
        if is_source {
            s.replace_range(i..token_end, "");
        } else {
            from = i + 4;
        }
    }
    const MSG: &str = "Message { msg: \"";
    const LOC: &str = "\", location: ";
    let Some(start) = s.find(MSG) else { return s };
    let rest = &s[start + MSG.len()..];
    let Some(end) = rest.find(LOC) else { return s };
    let msg = rest[..end].replace("\\\"", "\"");
    let after = &rest[end + LOC.len()..];
    let (at, tail) = if let Some(a) = after.strip_prefix("Some(Location { line: ") {
        let Some((line, c)) = a.split_once(", column: ") else { return s };
        let Some((col, tail)) = c.split_once(" }) }") else { return s };
        (format!(" (line {line}, column {col})"), tail)
    } else if let Some(tail) = after.strip_prefix("None }") {
        (String::new(), tail)
    } else {
        return s;
    };
    s = format!("{}{msg}{at}{tail}", &s[..start]);
    s
}

/// A Zenoh error as the cause of one of ours, in words ([`zenoh_words`]).
fn cause(e: impl Into<zenoh::Error>) -> runtime::link::Cause {
    zenoh_words(&e.into()).into()
}

impl ZenohOptions {
    /// The Zenoh config: the file of `--zenoh-config` or `ZENOH_CONFIG` if given (else Zenoh's defaults),
    /// then peer mode, these endpoints, scouting as asked, fast reconnection.
    pub fn config(&self) -> Result<zenoh::Config, TransportError> {
        // A Zenoh config file of the user's (JSON5, as Zenoh's own tools take it) is the base: TLS,
        // timeouts, `transport/unicast/lowlatency` and the rest of Zenoh's settings. What follows
        // (mode, endpoints, scouting, retry) is set over it from our flags.
        let file = self
            .config_file
            .clone()
            .or_else(|| std::env::var_os(zenoh::Config::DEFAULT_CONFIG_PATH_ENV).map(Into::into));
        let mut c = match file {
            Some(path) => zenoh::Config::from_file(&path).map_err(|e| ZenohError::Call {
                what: "read the Zenoh config file (--zenoh-config or ZENOH_CONFIG)",
                key: path.display().to_string(),
                source: cause(e),
            })?,
            None => zenoh::Config::default(),
        };
        let json = |v: &[String]| format!("[{}]", v.iter().map(|e| format!("\"{e}\"")).collect::<Vec<_>>().join(","));
        let set = |c: &mut zenoh::Config, k: &'static str, v: String| {
            c.insert_json5(k, &v).map_err(|e| ZenohError::Call { what: "config", key: k.to_string(), source: cause(e) })
        };
        set(&mut c, "mode", "\"peer\"".into())?;
        set(&mut c, "listen/endpoints", json(&self.listen))?;
        set(&mut c, "connect/endpoints", json(&self.connect))?;
        set(&mut c, "scouting/multicast/enabled", self.scout.to_string())?;
        // A controller started before its plant retries every 50 ms at first (Zenoh: 1 s).
        set(
            &mut c,
            "connect/retry",
            r#"{"period_init_ms": 50, "period_max_ms": 500, "period_increase_factor": 2}"#.into(),
        )?;
        // Zenoh logs nothing unless RUST_LOG asks; timestamps are not needed.
        set(&mut c, "timestamping/enabled", "false".into())?;
        Ok(c)
    }
}

/// What failed in Zenoh, naming the key expression or setting; a [`TransportError::Link`].
#[derive(Debug, thiserror::Error)]
pub enum ZenohError {
    /// A Zenoh call failed.
    #[error("zenoh: {what} on `{key}`")]
    Call {
        /// What was being done.
        what: &'static str,
        /// The key expression (or setting) involved.
        key: String,
        /// Zenoh's error.
        #[source]
        source: runtime::link::Cause,
    },
    /// Another plant's liveliness token is up on this instance.
    #[error("another plant is already running on instance `{instance}` (its liveliness token `{key}` is up); stop it or pick another --instance")]
    RoleTaken {
        /// The instance.
        instance: String,
        /// The key expression of the tokens.
        key: String,
    },
}

impl From<ZenohError> for TransportError {
    fn from(e: ZenohError) -> Self {
        TransportError::Link(Box::new(e))
    }
}

fn z<'a, E: Into<zenoh::Error>>(what: &'static str, key: &'a str) -> impl FnOnce(E) -> TransportError + 'a {
    move |e| ZenohError::Call { what, key: key.to_string(), source: cause(e) }.into()
}

/// What Zenoh's callbacks write and the loop reads: tokens that went away.
struct Liveness {
    /// Tags of peers whose liveliness token was deleted (a ring, newest overwriting oldest).
    gone: [AtomicU64; 16],
    next: AtomicUsize,
}

impl Liveness {
    fn note_gone(&self, tag: u64) {
        let i = self.next.fetch_add(1, Ordering::AcqRel) % self.gone.len();
        self.gone[i].store(tag, Ordering::Release);
    }
    fn is_gone(&self, tag: u64) -> bool {
        self.gone.iter().any(|g| g.load(Ordering::Acquire) == tag)
    }
}

/// The tag at the end of a key `…/<tag>`, hex.
fn tag_of(key: &str) -> Option<u64> {
    u64::from_str_radix(key.rsplit('/').next()?, 16).ok()
}

/// A random 64-bit session tag (never 0).
fn fresh_tag() -> u64 {
    let mut x = runtime::realtime::now_ns() ^ ((std::process::id() as u64) << 40) ^ 0x9e37_79b9_7f4a_7c15;
    // splitmix64 finaliser
    x = (x ^ (x >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    x = (x ^ (x >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    (x ^ (x >> 31)) | 1
}

/// What a message's direction does with stamps. Across two hosts the controller's
/// CLOCK_MONOTONIC is not the plant's, so the controller's end states each command's stamp in the
/// plant's timebase: the stamp of the newest sample received plus the time since it was received
/// (the compute time). R4 (a command stamped before its sample is refused) then means on two hosts
/// what it means on one; on one host the stamps differ from the raw clock by the transit only.
pub trait Stamps: WireBytes {
    /// Called on receipt of `m`; `now` is this host's clock.
    fn on_receive(_m: &Self, _now: u64, _seen: &mut (u64, u64)) {}
    /// Called before sending `m`.
    fn on_send(_m: &mut Self, _seen: &(u64, u64)) {}
}

impl Stamps for Sample {
    #[inline]
    fn on_receive(m: &Self, now: u64, seen: &mut (u64, u64)) {
        *seen = (m.header.stamp_ns, now);
    }
}

impl Stamps for Command {
    #[inline]
    fn on_send(m: &mut Self, &(plant, local): &(u64, u64)) {
        if local == 0 {
            return;
        }
        let s = m.header.stamp_ns;
        m.header.stamp_ns = if s >= local { plant + (s - local) } else { plant.saturating_sub(local - s) };
    }
}

/// A message or the length of one too short.
type Rx<T> = Result<T, usize>;

fn forward<T: WireBytes + Send + 'static>(tx: SyncSender<Rx<T>>) -> impl Fn(ZSample) + Send + Sync + 'static {
    move |s: ZSample| {
        let b = s.payload().to_bytes();
        let _ = tx.try_send(from_bytes::<T>(&b).ok_or(b.len()));
    }
}

/// Greetings of (restarted) controllers as they come, with the subscriber that feeds them.
type HelloWatch = (Receiver<(u64, Hello)>, Subscriber<()>);

/// One process's end of a loop over Zenoh: sends `Out`, receives `In`.
pub struct ZenohLink<Out: Stamps, In: Stamps> {
    instance: String,
    tx: Publisher<'static>,
    truth: Option<Publisher<'static>>,
    rx: Receiver<Rx<In>>,
    kept: Option<Rx<In>>,
    _rx_sub: Subscriber<()>,
    _token: LivelinessToken,
    _alive_sub: Subscriber<()>,
    _hello_q: Queryable<()>,
    _vehicle_q: Option<Queryable<()>>,
    /// Queries of the vehicle answered (the plant's end; what `quadstep conform` judges R2 by).
    vehicle_asked: Arc<std::sync::atomic::AtomicU64>,
    /// New controllers' greetings (the plant's end), from a subscriber callback.
    hellos: Option<HelloWatch>,
    liveness: Arc<Liveness>,
    ours: Hello,
    peer: Hello,
    peer_tag: u64,
    vehicle: VehicleInfo,
    sent_stop: bool,
    /// The newest sample's plant stamp and when it came, on this host's clock ([`Stamps`]).
    seen: (u64, u64),
    role: Role,
    // Last: dropped after every port, so the session closes once they are undeclared.
    session: Session,
    _out: std::marker::PhantomData<Out>,
}

/// The plant's end over Zenoh.
pub type ZenohPlant = ZenohLink<Sample, Command>;
/// The controller's end over Zenoh.
pub type ZenohCtrl = ZenohLink<Command, Sample>;

/// Asks `selector` until one reply parses as `T` (with the tag of its key), the deadline passes, or `stop`.
fn ask<T: WireBytes>(
    session: &Session,
    selector: &str,
    deadline: Instant,
    stop: &dyn Fn() -> bool,
) -> Result<Option<(u64, T)>, TransportError> {
    loop {
        if stop() {
            return Err(TransportError::Interrupted);
        }
        let replies = session.get(selector).timeout(Duration::from_millis(200)).wait().map_err(z("query", selector))?;
        while let Ok(r) = replies.recv() {
            if let Ok(s) = r.result() {
                if let Some(v) = from_bytes::<T>(&s.payload().to_bytes()) {
                    return Ok(Some((tag_of(s.key_expr().as_str()).unwrap_or(0), v)));
                }
            }
        }
        if Instant::now() > deadline {
            return Ok(None);
        }
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// Makes Zenoh start the runtimes a session uses later (a query and its timer, a put), from the
/// calling thread, so that their threads take its scheduling policy and cores.
fn warm_runtimes(session: &Session) {
    let key = format!("quadstep/-warm/{:016x}", fresh_tag());
    if let Ok(replies) = session.get(key.as_str()).timeout(Duration::from_millis(1)).wait() {
        while replies.recv().is_ok() {}
    }
    let _ = session.put(key.as_str(), Vec::<u8>::new()).wait();
}

/// Answers every query on `key` with `bytes`, counting the queries in `asked` (Zenoh's callback
/// thread, never the loop's).
fn queryable(
    session: &Session,
    key: &str,
    bytes: Vec<u8>,
    asked: Arc<std::sync::atomic::AtomicU64>,
) -> Result<Queryable<()>, TransportError> {
    let own = key.to_string();
    session
        .declare_queryable(key.to_string())
        .callback(move |q| {
            asked.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
            let _ = q.reply(own.clone(), bytes.clone()).wait();
        })
        .wait()
        .map_err(z("declare queryable", key))
}

fn publisher(session: &Session, key: &str) -> Result<Publisher<'static>, TransportError> {
    session
        .declare_publisher(key.to_string())
        .congestion_control(CongestionControl::Drop)
        .priority(Priority::RealTime)
        .express(true)
        .wait()
        .map_err(z("declare publisher", key))
}

/// Polls every 2 ms until `ready`, the deadline, or `stop`.
fn until(deadline: Instant, stop: &dyn Fn() -> bool, mut ready: impl FnMut() -> bool) -> Result<bool, TransportError> {
    loop {
        if stop() {
            return Err(TransportError::Interrupted);
        }
        if ready() {
            return Ok(true);
        }
        if Instant::now() > deadline {
            return Ok(false);
        }
        std::thread::sleep(Duration::from_millis(2));
    }
}

impl<Out: Stamps, In: Stamps + Send + 'static> ZenohLink<Out, In> {
    /// Connects one side (PROTOCOL.md §4 over Zenoh): session, liveliness, greeting, version check,
    /// the vehicle (read by the controller), data ports, and the peer's receive side matched.
    #[allow(clippy::too_many_arguments)]
    fn connect(
        role: Role,
        instance: &str,
        opts: &ZenohOptions,
        version: u32,
        vehicle: Option<&VehicleInfo>,
        timeout: Duration,
        stop: &dyn Fn() -> bool,
    ) -> Result<Self, TransportError> {
        if !common::wire::valid_instance(instance) {
            return Err(TransportError::BadInstance(instance.to_string()));
        }
        let deadline = Instant::now() + timeout;
        // Zenoh starts its runtimes' threads (tx, rx, net, acc, app) when the session opens and on
        // first use; they would inherit this thread's real-time set-up (SCHED_FIFO on the loop's one
        // core), compete with the tick there, and under `--wait spin` never run at all (the
        // handshake then times out). So the session opens and every runtime starts on a thread of
        // every core, at SCHED_FIFO one above the loop's priority when the loop has SCHED_FIFO: a
        // message wakes its thread, which takes a core from a spinning loop at once, hands the
        // message over and sleeps again (at the normal policy it waited until a loop slept: 17 % of
        // real-time ticks missed on 2 cores). Refused (an rtprio limit at the loop's own priority),
        // or the loop at 99 already, the threads stay at the normal policy / the loop's priority,
        // which only costs latency. The loop's thread only calls into them.
        let config = opts.config()?;
        let loop_priority = runtime::realtime::fifo_priority().filter(|&p| p < 99);
        let session = std::thread::scope(|sc| {
            sc.spawn(move || {
                runtime::realtime::leave_real_time();
                if let Some(p) = loop_priority {
                    runtime::realtime::set_fifo(p + 1);
                }
                let session = zenoh::open(config).wait()?;
                warm_runtimes(&session);
                Ok::<_, zenoh::Error>(session)
            })
            .join()
        })
        .map_err(|_| ZenohError::Call {
            what: "open session",
            key: "-".into(),
            source: "the thread opening the session panicked".into(),
        })?
        .map_err(z("open session", "-"))?;
        let p = format!("quadstep/{instance}");
        let (me, peer_role) = (role.name(), if role == Role::Plant { "ctrl" } else { "plant" });
        let tag = fresh_tag();
        let (tx_key, rx_key) = match role {
            Role::Plant => (format!("{p}/sample"), format!("{p}/command")),
            Role::Ctrl => (format!("{p}/command"), format!("{p}/sample")),
        };
        // Liveness first, so that no deletion of the peer's token is missed.
        let liveness = Arc::new(Liveness { gone: Default::default(), next: AtomicUsize::new(0) });
        let alive_key = format!("{p}/alive/{peer_role}/*");
        let l = liveness.clone();
        let alive_sub = session
            .liveliness()
            .declare_subscriber(alive_key.clone())
            .callback(move |s: ZSample| {
                if s.kind() == SampleKind::Delete {
                    if let Some(t) = tag_of(s.key_expr().as_str()) {
                        l.note_gone(t);
                    }
                }
            })
            .wait()
            .map_err(z("declare liveliness subscriber", &alive_key))?;
        // A second plant on an instance is refused when it sees the first one's token.
        if role == Role::Plant {
            let others = format!("{p}/alive/plant/*");
            let replies = session
                .liveliness()
                .get(others.clone())
                .timeout(Duration::from_millis(300))
                .wait()
                .map_err(z("liveliness query", &others))?;
            if replies.recv().is_ok_and(|r| r.result().is_ok()) {
                return Err(ZenohError::RoleTaken { instance: instance.to_string(), key: others }.into());
            }
        }
        let token_key = format!("{p}/alive/{me}/{tag:016x}");
        let token =
            session.liveliness().declare_token(token_key.clone()).wait().map_err(z("declare token", &token_key))?;
        // The receive side before anything else of ours is visible.
        let (rx_tx, rx) = sync_channel::<Rx<In>>(64);
        let rx_sub = session
            .declare_subscriber(rx_key.clone())
            .callback(forward::<In>(rx_tx))
            .wait()
            .map_err(z("declare subscriber", &rx_key))?;
        let hellos = if role == Role::Plant {
            let (htx, hrx) = sync_channel::<(u64, Hello)>(8);
            let key = format!("{p}/hello/ctrl/*");
            let sub = session
                .declare_subscriber(key.clone())
                .callback(move |s: ZSample| {
                    if let (Some(t), Some(h)) =
                        (tag_of(s.key_expr().as_str()), from_bytes::<Hello>(&s.payload().to_bytes()))
                    {
                        let _ = htx.try_send((t, h));
                    }
                })
                .wait()
                .map_err(z("declare subscriber", &key))?;
            Some((hrx, sub))
        } else {
            None
        };
        let ours = Hello::ours(version);
        let vehicle_asked = Arc::new(AtomicU64::new(0));
        let vehicle_q = match vehicle {
            Some(v) => Some(queryable(&session, &format!("{p}/vehicle"), as_bytes(v).to_vec(), vehicle_asked.clone())?),
            None => None,
        };
        let hello_key = format!("{p}/hello/{me}/{tag:016x}");
        let hello_q = queryable(&session, &hello_key, as_bytes(&ours).to_vec(), Arc::default())?;
        let timed_out = || TransportError::PeerTimeout {
            peer: peer_role,
            instance: instance.to_string(),
            timeout_ms: timeout.as_millis() as u64,
        };
        // 1. The peer's greeting, compared before any data flows.
        let peer_sel = format!("{p}/hello/{peer_role}/*");
        let (peer_tag, peer) = ask::<Hello>(&session, &peer_sel, deadline, stop)?.ok_or_else(timed_out)?;
        if peer.version != ours.version || peer.sizes != ours.sizes || peer.vehicle_size != ours.vehicle_size {
            let e = TransportError::VersionMismatch {
                instance: instance.to_string(),
                ours_role: me,
                ours: ours.version,
                our_sizes: ours.sizes,
                peer: peer_role,
                peer_pid: peer.pid,
                theirs: peer.version,
                their_sizes: peer.sizes,
            };
            // Stay until the peer has read our greeting and left (at most 2 s), so it refuses by name too.
            let _ = until(Instant::now() + Duration::from_secs(2), stop, || liveness.is_gone(peer_tag));
            return Err(e);
        }
        // 1b. The controller reads the vehicle it flies.
        let vehicle = match vehicle {
            Some(v) => *v,
            None => {
                let (_, v) = ask::<VehicleInfo>(&session, &format!("{p}/vehicle"), deadline, stop)?
                    .ok_or_else(|| TransportError::NoVehicle { instance: instance.to_string() })?;
                if v.version != PROTOCOL_VERSION {
                    return Err(TransportError::VehicleVersion { instance: instance.to_string(), theirs: v.version });
                }
                v
            }
        };
        // 2. Our send side; 3. the peer's receive side matched on it.
        let tx = publisher(&session, &tx_key)?;
        let truth = if role == Role::Plant { Some(publisher(&session, &format!("{p}/truth"))?) } else { None };
        let matched = until(deadline, stop, || tx.matching_status().wait().is_ok_and(|m| m.matching()))?;
        if !matched {
            return Err(timed_out());
        }
        if let (Role::Plant, Some((hrx, _))) = (role, &hellos) {
            // 4. The controller's send side: it publishes its Hello once its command publisher has
            // matched our subscriber (step 5), so sample 0 waits for that publication, and a
            // controller that declares its publisher late loses no first tick.
            let joined = until(deadline, stop, || {
                while let Ok((t, _)) = hrx.try_recv() {
                    if t == peer_tag {
                        return true;
                    }
                }
                false
            })?;
            if !joined {
                return Err(timed_out());
            }
        }
        if role == Role::Ctrl {
            // The running plant learns of a (restarted) controller by this publication.
            let hp = publisher(&session, &hello_key)?;
            // Put once it matched (or at the deadline regardless): the plant starts only on it.
            let _ = until(deadline, stop, || hp.matching_status().wait().is_ok_and(|m| m.matching()))?;
            hp.put(as_bytes(&ours).to_vec()).wait().map_err(z("put hello", &hello_key))?;
        }
        Ok(Self {
            instance: instance.to_string(),
            tx,
            truth,
            rx,
            kept: None,
            _rx_sub: rx_sub,
            _token: token,
            _alive_sub: alive_sub,
            _hello_q: hello_q,
            _vehicle_q: vehicle_q,
            vehicle_asked,
            hellos,
            liveness,
            ours,
            peer,
            peer_tag,
            vehicle,
            sent_stop: false,
            seen: (0, 0),
            role,
            session,
            _out: std::marker::PhantomData,
        })
    }

    /// The peer's greeting (its version, pid and message sizes).
    pub fn peer_hello(&self) -> Hello {
        self.peer
    }

    /// The vehicle description: the plant's own, or the one the controller received.
    pub fn vehicle(&self) -> VehicleInfo {
        self.vehicle
    }

    /// The instance.
    pub fn instance(&self) -> &str {
        &self.instance
    }

    /// How many queries of the vehicle the plant's end has answered (0 on the controller's end).
    pub fn vehicle_queries(&self) -> u64 {
        self.vehicle_asked.load(std::sync::atomic::Ordering::Relaxed)
    }
}

impl ZenohPlant {
    /// Connects the plant's end of `instance` over Zenoh (vehicle description, greeting, version check).
    pub fn connect_plant(
        instance: &str,
        opts: &ZenohOptions,
        version: u32,
        vehicle: &VehicleInfo,
        timeout: Duration,
        stop: &dyn Fn() -> bool,
    ) -> Result<Self, TransportError> {
        Self::connect(Role::Plant, instance, opts, version, Some(vehicle), timeout, stop)
    }
}

impl ZenohCtrl {
    /// Connects the controller's end of `instance` over Zenoh (greeting, version check, vehicle).
    pub fn connect_ctrl(
        instance: &str,
        opts: &ZenohOptions,
        version: u32,
        timeout: Duration,
        stop: &dyn Fn() -> bool,
    ) -> Result<Self, TransportError> {
        Self::connect(Role::Ctrl, instance, opts, version, None, timeout, stop)
    }
}

impl<Out: Stamps, In: Stamps> Drop for ZenohLink<Out, In> {
    fn drop(&mut self) {
        // After the plant's STOP, stay until the controller has left (at most 2 s): a session closed
        // at once may lose the STOP still in its queue, and the controller would see a dead plant.
        if self.sent_stop && self.role == Role::Plant {
            let _ = until(Instant::now() + Duration::from_secs(2), &|| false, || self.liveness.is_gone(self.peer_tag));
        }
        let _ = self.session.close().wait();
    }
}

impl<Out: Stamps, In: Stamps + Send + 'static> Link for ZenohLink<Out, In> {
    type Out = Out;
    type In = In;
    /// Zenoh 1.10's `put` of a 184–288-byte payload allocates on the caller's thread (counted with
    /// the counting allocator: the payload's buffer and its shared handle, the network message).
    const ALLOCS_PER_SEND: u64 = ZENOH_ALLOCS_PER_PUT;

    #[inline]
    fn send(&mut self, mut m: Out) -> Result<(), TransportError> {
        Out::on_send(&mut m, &self.seen);
        // A STOP message is the header's flag, at the same offset in Sample and Command.
        let flags = u32::from_ne_bytes([as_bytes(&m)[4], as_bytes(&m)[5], as_bytes(&m)[6], as_bytes(&m)[7]]);
        self.sent_stop |= flags & common::wire::FLAG_STOP != 0;
        self.tx
            .put(as_bytes(&m))
            .wait()
            .map_err(|e| ZenohError::Call { what: "put", key: "data".into(), source: cause(e) }.into())
    }

    #[inline]
    fn try_receive(&mut self) -> Result<Option<In>, TransportError> {
        let got = match self.kept.take() {
            Some(m) => m,
            None => match self.rx.try_recv() {
                Ok(m) => m,
                Err(TryRecvError::Empty | TryRecvError::Disconnected) => return Ok(None),
            },
        };
        let m = got.map_err(|bytes| TransportError::ShortDatagram { bytes })?;
        In::on_receive(&m, runtime::realtime::now_ns(), &mut self.seen);
        Ok(Some(m))
    }

    #[inline]
    fn wait(&mut self, timeout: Duration) {
        if self.kept.is_some() {
            return;
        }
        match self.rx.recv_timeout(timeout) {
            Ok(m) => self.kept = Some(m),
            Err(RecvTimeoutError::Timeout | RecvTimeoutError::Disconnected) => {}
        }
    }

    #[inline]
    fn peer_liveness(&mut self) -> PeerLiveness {
        if self.liveness.is_gone(self.peer_tag) {
            PeerLiveness::Dead
        } else {
            PeerLiveness::Alive
        }
    }

    #[inline]
    fn allocations() -> u64 {
        runtime::alloc_count::this_thread_allocations()
    }
}

/// Allocations of one Zenoh `put` on the caller's thread (measured, see [`ZenohLink`]'s `Link`).
pub const ZENOH_ALLOCS_PER_PUT: u64 = 2;

impl PlantEnd for ZenohPlant {
    #[inline]
    fn send_truth(&mut self, t: Truth) -> bool {
        match &self.truth {
            Some(p) => p.put(as_bytes(&t)).wait().is_ok(),
            None => false,
        }
    }

    #[inline]
    fn accept_new_peer(&mut self) -> bool {
        let Some((rx, _)) = &self.hellos else { return false };
        let Ok((tag, h)) = rx.try_recv() else { return false };
        if tag == self.peer_tag || h.version != self.ours.version || h.sizes != self.ours.sizes {
            return false;
        }
        self.peer_tag = tag;
        self.peer = h;
        true
    }
}

/// A read-only observer of an instance's truth stream over Zenoh (tests and tools that must know
/// how far a plant on another process or host has flown): a session of its own, one subscriber.
pub struct ZenohTruthMonitor {
    latest: Arc<std::sync::Mutex<Option<Truth>>>,
    _sub: Subscriber<()>,
    _session: Session,
}

impl ZenohTruthMonitor {
    /// Subscribes to `quadstep/<instance>/truth` through a session with `opts` (e.g. connecting to the plant).
    pub fn open(instance: &str, opts: &ZenohOptions) -> Result<Self, TransportError> {
        let session = zenoh::open(opts.config()?).wait().map_err(z("open session", "-"))?;
        let key = format!("quadstep/{instance}/truth");
        let latest = Arc::new(std::sync::Mutex::new(None));
        let l = latest.clone();
        let sub = session
            .declare_subscriber(key.clone())
            .callback(move |s: ZSample| {
                if let (Some(t), Ok(mut g)) = (from_bytes::<Truth>(&s.payload().to_bytes()), l.lock()) {
                    *g = Some(t);
                }
            })
            .wait()
            .map_err(z("declare subscriber", &key))?;
        Ok(Self { latest, _sub: sub, _session: session })
    }

    /// The newest truth message seen so far.
    pub fn latest(&self) -> Option<Truth> {
        self.latest.lock().ok().and_then(|g| *g)
    }
}

#[cfg(test)]
mod words {
    use super::*;

    #[test]
    fn zenoh_errors_read_without_its_source_paths_or_debug_format() {
        let dir = std::env::temp_dir().join(format!("quadstep-zwords-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let unknown = dir.join("unknown.json5");
        std::fs::write(&unknown, "{ bogus_key: 1 }").unwrap();
        for (path, wants) in [
            (unknown.as_path(), "unknown field `bogus_key`"),
            (dir.join("missing.json5").as_path(), ""),
            (dir.as_path(), ""),
        ] {
            let e = check_config_file(path).unwrap_err();
            assert!(e.contains(wants), "{e}");
            assert!(!e.contains(".rs:") && !e.contains("Message {") && !e.contains("Some("), "{e}");
        }
        let e = check_config_file(&unknown).unwrap_err();
        assert!(e.contains("(line 1, column"), "where in the file: {e}");
        for bad in ["garbage", "tcp/0.0.0.0:99999", "tcp/0.0.0.0:-1", "tcp/0.0.0.0"] {
            let e = check_endpoint(bad).unwrap_err();
            assert!(!e.contains(".rs:"), "{bad}: {e}");
        }
        assert!(check_endpoint("tcp/0.0.0.0:99999").unwrap_err().contains("0 to 65535"));
        check_endpoint("tcp/0.0.0.0:0").unwrap();
        check_endpoint("tcp/10.0.0.2:7447").unwrap();
        check_endpoint("tcp/[::1]:7447").unwrap();
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn words_keep_what_is_not_a_source_path() {
        assert_eq!(zenoh_words(&"connected at 10.0.0.2:7447"), "connected at 10.0.0.2:7447");
        assert_eq!(zenoh_words(&"bad thing at /x/src/lib.rs:62."), "bad thing");
        assert_eq!(
            zenoh_words(&"cannot bind at /r/orchestrator.rs:689. - Caused by Address in use at /r/net.rs:7."),
            "cannot bind - Caused by Address in use"
        );
        let json = r#"JSON error: Message { msg: "a \"b\"", location: None } at /r/lib.rs:1."#;
        assert_eq!(zenoh_words(&json), r#"JSON error: a "b""#);
    }
}
