//! The one clock-master loop and the one controller loop over the links other than
//! iceoryx2: the in-process link (no allocation per tick, on the fault paths too) and
//! Unix datagram and UDP sockets (the flight of the in-process simulation, bit for bit).

use std::sync::Mutex;
use std::time::Duration;

use bench::sim::{fly, Keep};
use common::config::{Config, ControllerKind, WaitStrategy};
use common::wire::{Command, Sample};
use ctrl_proc::AnyController;
use plant_proc::vehicle::SimVehicle;
use runtime::clock_master::{self, Params};
use runtime::link::dgram::{Dgram, DgramLink};
use runtime::link::{InProcess, Link, PlantEnd};
use runtime::link::{PeerLiveness, TransportError};
use runtime::outcome::Ending;
use runtime::watch::LoopGauges;

/// Counts (into `runtime::alloc_count`, which the loop reads) only the allocations of a thread
/// that measures: the test harness's own threads print and allocate while a loaded machine
/// runs the tests, and must not be booked to the loop.
struct MeasuredThreads;

thread_local! {
    static MEASURED: std::cell::Cell<bool> = const { std::cell::Cell::new(false) };
}

fn measured() -> bool {
    MEASURED.try_with(|m| m.get()).unwrap_or(false)
}

// SAFETY: every call goes to the system allocator, through the counting one when measured.
unsafe impl std::alloc::GlobalAlloc for MeasuredThreads {
    unsafe fn alloc(&self, l: std::alloc::Layout) -> *mut u8 {
        if measured() {
            runtime::alloc_count::Counting.alloc(l)
        } else {
            std::alloc::System.alloc(l)
        }
    }
    unsafe fn dealloc(&self, p: *mut u8, l: std::alloc::Layout) {
        std::alloc::System.dealloc(p, l)
    }
    unsafe fn alloc_zeroed(&self, l: std::alloc::Layout) -> *mut u8 {
        if measured() {
            runtime::alloc_count::Counting.alloc_zeroed(l)
        } else {
            std::alloc::System.alloc_zeroed(l)
        }
    }
    unsafe fn realloc(&self, p: *mut u8, l: std::alloc::Layout, n: usize) -> *mut u8 {
        if measured() {
            runtime::alloc_count::Counting.realloc(p, l, n)
        } else {
            std::alloc::System.realloc(p, l, n)
        }
    }
}

#[global_allocator]
static ALLOC: MeasuredThreads = MeasuredThreads;

/// Tests that read the counter run one at a time, each on a thread that measures.
static COUNTING: Mutex<()> = Mutex::new(());

/// Takes the counter for this test and counts this thread's allocations.
fn counting() -> std::sync::MutexGuard<'static, ()> {
    let g = COUNTING.lock().unwrap_or_else(|e| e.into_inner());
    MEASURED.with(|m| m.set(true));
    g
}

fn cfg(sets: &[&str]) -> Config {
    let sets: Vec<String> = sets.iter().map(|s| s.to_string()).collect();
    Config::from_toml_str_with("", &sets).unwrap()
}

#[test]
fn the_counter_sees_an_allocation_of_a_measuring_thread() {
    // The instrument itself must work, or the zero counts below prove nothing.
    let _g = counting();
    let before = runtime::alloc_count::allocations();
    let v: Vec<u8> = Vec::with_capacity(16);
    std::hint::black_box(&v);
    assert!(runtime::alloc_count::allocations() > before);
}

/// The in-process link with a controller that goes quiet (and whose process is gone) for the
/// ticks in `mute`: every command of those ticks is dropped.
struct Muted<C> {
    inner: InProcess<runtime::controller_loop::Responder<C>>,
    mute: std::ops::Range<u64>,
    tick: u64,
}

impl<C: common::control::Controller> Link for Muted<C> {
    type Out = Sample;
    type In = Command;
    const TIMED: bool = false;
    fn send(&mut self, s: Sample) -> Result<(), TransportError> {
        self.tick = s.header.tick;
        self.inner.send(s)
    }
    fn try_receive(&mut self) -> Result<Option<Command>, TransportError> {
        let c = self.inner.try_receive()?;
        Ok(if self.mute.contains(&self.tick) { None } else { c })
    }
    fn wait(&mut self, _timeout: Duration) {}
    fn peer_liveness(&mut self) -> PeerLiveness {
        if self.mute.contains(&self.tick) {
            PeerLiveness::Dead
        } else {
            PeerLiveness::Alive
        }
    }
}

impl<C: common::control::Controller> PlantEnd for Muted<C> {}

#[test]
fn the_clock_master_allocates_nothing_per_tick_through_misses_failsafe_and_a_dead_peer() {
    let _g = counting();
    // No skipping here (a loaded host could make the plant lag): this test counts misses exactly.
    let cfg = cfg(&[
        "sim.duration=2.0",
        "lockstep.pace=realtime",
        "lockstep.budget_us=200",
        "lockstep.max_lag_ticks=1000000",
    ]);
    let ctrl = AnyController::from_config(&cfg).unwrap();
    let mut link = Muted { inner: InProcess::new(ctrl, 0), mute: 500..1500, tick: 0 };
    let mut vehicle = SimVehicle::new(&cfg);
    let gauges = LoopGauges::default();
    let p = Params::from_config(&cfg);
    assert!(p.realtime);
    let run = clock_master::run(&mut link, &mut vehicle, p, &cfg, &gauges, Default::default()).unwrap();
    let r = &run.result;
    assert_eq!(r.ending, Ending::Completed, "a controller that comes back flies to the end: {r:?}");
    assert_eq!(r.ticks, 2001);
    // Outside the mute a command is pending when the loop first looks: it cannot miss, load or not.
    assert_eq!((r.on_time, r.deadline_misses), (1001, 1000));
    assert_eq!((r.failsafe_entries, r.failsafe_exits), (1, 1));
    assert_eq!(r.failsafe_entered_at, vec![500 + cfg.failsafe.after_misses - 1]);
    assert_eq!(r.failsafe_left_at, vec![1500]);
    assert_eq!(r.controller_seen_dead, 1, "one death noted per controller");
    assert_eq!(r.allocations_in_loop, 0, "the tick allocated on a fault path");
    assert_eq!(run.record.len(), 2001);
    assert!(run.record[600].truth.header.flags & common::wire::FLAG_FAILSAFE != 0);
    assert!(!run.record[600].fresh() && run.record[1500].fresh());
}

#[test]
fn the_in_process_flight_allocates_nothing_per_tick() {
    let _g = counting();
    for extra in [
        &[][..],
        &["controller.observer=kalman", "controller.kalman.compensate=true", "actuator.allocation=anti_windup"][..],
    ] {
        in_process_flight_allocates_nothing(cfg(&[&["sim.duration=3.0"][..], extra].concat()));
    }
}

#[test]
fn every_fault_of_a_scenario_allocates_nothing_per_tick() {
    use common::faults::{FaultConfig, FaultKind as K, StateField};
    let _g = counting();
    let f = |kind, at: f64| FaultConfig::new(kind, at, Some(0.1));
    let s = |kind, state, value: Option<f64>, at: f64| FaultConfig { state: Some(state), value, ..f(kind, at) };
    let mut c = cfg(&["sim.duration=3.0"]);
    // Every kind, each well after tick 100 (where the count starts), some of them overlapping.
    c.faults = vec![
        s(K::SensorStuck, StateField::X, None, 0.2),
        s(K::SensorDrift, StateField::Z, Some(0.1), 0.3),
        s(K::SensorBias, StateField::Theta, Some(0.01), 0.4),
        s(K::SensorDropout, StateField::Position, None, 0.5),
        s(K::SensorNoise, StateField::All, Some(2.0), 0.6),
        FaultConfig { rotor: Some(1), value: Some(0.3), ..f(K::RotorLoss, 0.7) },
        FaultConfig { rotor: Some(2), ..f(K::RotorStop, 0.85) },
        f(K::DropSamples, 1.0),
        f(K::DropCommands, 1.2),
        FaultConfig { ticks: Some(7), ..f(K::DelaySamples, 1.4) },
        FaultConfig { ticks: Some(3), ..f(K::DelayCommands, 1.6) },
        f(K::ControllerStall, 1.8),
        FaultConfig { force: Some([0.5, 0.5, 0.01]), ..f(K::Gust, 2.0) },
        FaultConfig::new(K::ControllerKill, 2.5, None),
    ];
    c.validate().unwrap();
    let ctrl = AnyController::from_config(&c).unwrap();
    let mut link = InProcess::new(ctrl, 0);
    let mut vehicle = SimVehicle::new(&c);
    let mut p = Params::from_config(&c);
    p.realtime = false;
    let run = clock_master::run(&mut link, &mut vehicle, p, &c, &LoopGauges::default(), Default::default()).unwrap();
    let r = &run.result;
    assert_eq!(r.ticks, 3001, "{r:?}");
    // The faults acted (misses, failsafe after the kill, stale late commands) ...
    assert!(r.deadline_misses > 500 && r.failsafe_entries >= 1 && r.faults.commands_applied_late == 100, "{r:?}");
    // ... and none of it allocated.
    assert_eq!(r.allocations_in_loop, 0, "a fault path allocated: {:?}", r.faults);
}

fn in_process_flight_allocates_nothing(cfg: Config) {
    for kind in ControllerKind::ALL {
        let ctrl = AnyController::of_kind(&cfg, kind).unwrap();
        let mut link = InProcess::new(ctrl, cfg.sim.ticks() as usize);
        let mut vehicle = SimVehicle::new(&cfg);
        let mut p = Params::from_config(&cfg);
        p.realtime = false;
        let run =
            clock_master::run(&mut link, &mut vehicle, p, &cfg, &LoopGauges::default(), Default::default()).unwrap();
        let r = &run.result;
        // IBC with the paper's printed P3x leaves the tube of Section 4 in the noisy flight (see
        // PAPER-NOTES.md); the loop stops it there, and that path must not allocate either.
        assert!(
            r.ending == Ending::Completed || r.ending == Ending::Diverged && kind == ControllerKind::Ibc,
            "{kind:?}: {r:?}"
        );
        assert!(r.ticks > 2000, "{kind:?}: {}", r.ticks);
        let (obs, alloc) = (cfg.controller.observer.name(), cfg.actuator.allocation.name());
        assert_eq!(r.allocations_in_loop, 0, "{kind:?} observer {obs}, allocation {alloc}");
        assert_eq!(r.round_trip.count, 0, "an untimed link records no latency");
        assert_eq!(link.into_telemetry().len() as u64, r.ticks);
    }
}

/// Flies `cfg` with the clock master on this thread and the controller loop on another, over
/// the two ends of a datagram socket; returns the trace.
fn fly_over<S: Dgram + Send + 'static>(plant: S, ctrl: S, cfg: &Config) -> Vec<common::metrics::TraceRow> {
    let mut cfg = cfg.clone();
    cfg.lockstep.plant_wait = WaitStrategy::Block;
    cfg.lockstep.ctrl_wait = WaitStrategy::Block;
    let c2 = cfg.clone();
    let t = std::thread::spawn(move || {
        let mut link = DgramLink::<S, Command, Sample>::new(ctrl, Duration::from_secs(20));
        let law = AnyController::from_config(&c2).unwrap();
        runtime::controller_loop::run(&mut link, law, &c2, None, Default::default()).result
    });
    let mut link = DgramLink::<S, Sample, Command>::new(plant, Duration::from_secs(20));
    let mut vehicle = SimVehicle::new(&cfg);
    let mut p = Params::from_config(&cfg);
    p.realtime = false;
    let run = clock_master::run(&mut link, &mut vehicle, p, &cfg, &LoopGauges::default(), Default::default()).unwrap();
    let ctrl = t.join().unwrap();
    assert_eq!(run.result.ending, Ending::Completed, "{:?}", run.result.transport_error);
    assert_eq!(ctrl.ending, Ending::PlantStopped, "the controller loop ends on the plant's stop");
    assert_eq!(ctrl.answered, run.result.ticks);
    assert_eq!(run.result.round_trip.count, run.result.ticks, "a socket is timed");
    run.trace_rows()
}

#[test]
fn the_same_loops_over_unix_datagrams_and_udp_fly_the_in_process_flight_bit_for_bit() {
    let _g = counting();
    let cfg = cfg(&["sim.duration=1.5"]);
    for kind in ControllerKind::ALL {
        let mut c = cfg.clone();
        c.controller.kind = kind;
        let want = fly(&c, kind, Keep::Trace).unwrap().trace;
        assert_eq!(want.len(), 1501);
        let (a, b) = std::os::unix::net::UnixDatagram::pair().unwrap();
        assert!(fly_over(a, b, &c) == want, "{kind:?}: UDS flight differs from the in-process one");
        let a = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
        let b = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
        a.connect(b.local_addr().unwrap()).unwrap();
        b.connect(a.local_addr().unwrap()).unwrap();
        assert!(fly_over(a, b, &c) == want, "{kind:?}: UDP flight differs from the in-process one");
    }
}

/// The simulated plant, stalled once for `stall` at tick `at` (a host that takes the CPU away).
struct Stalling {
    inner: SimVehicle,
    at: u64,
    stall: Duration,
}

impl runtime::clock_master::Vehicle for Stalling {
    fn kind(&self) -> common::vehicle::Kind {
        common::vehicle::Kind::Planar
    }
    type Frame = ();
    type Error = std::convert::Infallible;
    fn policy(&self) -> runtime::clock_master::Policy {
        self.inner.policy()
    }
    fn start(&mut self, rt: bool, period: u64, stop: &dyn Fn() -> bool) -> Result<bool, Self::Error> {
        self.inner.start(rt, period, stop)
    }
    fn sample(&mut self, k: u64, t: f64) -> common::wire::Slots {
        self.inner.sample(k, t)
    }
    fn reference(&self, k: u64, t: f64) -> runtime::clock_master::Rows {
        self.inner.reference(k, t)
    }
    fn limits(&self) -> common::judge::Limits {
        self.inner.limits()
    }
    fn failsafe(&mut self, k: u64, cause: runtime::clock_master::Cause) {
        self.inner.failsafe(k, cause)
    }
    fn actuate(
        &mut self,
        k: u64,
        t: f64,
        h: f64,
        a: &runtime::clock_master::Actuation,
    ) -> Result<runtime::clock_master::Applied<()>, Self::Error> {
        if k == self.at {
            std::thread::sleep(self.stall);
        }
        self.inner.actuate(k, t, h, a)
    }
    fn finish(&mut self, n: u64, e: Ending, rt: bool, period: u64) -> Result<(), Self::Error> {
        self.inner.finish(n, e, rt, period)
    }
}

#[test]
fn a_stalled_real_time_plant_skips_what_it_lost_with_the_held_command_and_blames_itself() {
    let _g = counting();
    let cfg = cfg(&["sim.duration=1.0", "lockstep.pace=realtime", "lockstep.max_lag_ticks=5"]);
    let ctrl = AnyController::from_config(&cfg).unwrap();
    let mut link = InProcess::new(ctrl, 0);
    let mut vehicle = Stalling { inner: SimVehicle::new(&cfg), at: 300, stall: Duration::from_millis(40) };
    let run = clock_master::run(
        &mut link,
        &mut vehicle,
        Params::from_config(&cfg),
        &cfg,
        &LoopGauges::default(),
        Default::default(),
    )
    .unwrap();
    let r = &run.result;
    assert_eq!((r.ending, r.ticks), (Ending::Completed, 1001), "simulated time runs to the end: {r:?}");
    assert_eq!(r.on_time + r.deadline_misses, r.ticks, "every tick on time or held");
    // 40 ms lost, at most 5 ticks of lag kept (more when the host stalls the test itself too).
    assert!(r.skipped_ticks >= 40 - 5 - 1, "skipped {}", r.skipped_ticks);
    assert!(r.deadline_misses >= r.skipped_ticks, "a skipped tick applied nothing fresh");
    assert!(r.plant_overruns >= r.skipped_ticks, "the plant's own lateness is the plant's");
    let flagged = run.record.iter().filter(|t| t.truth.header.flags & common::wire::FLAG_SKIPPED != 0).count() as u64;
    assert_eq!(flagged, r.skipped_ticks, "each skipped tick is in the record, flagged");
    // What holds whatever else stalls the test on a loaded host: the 40 ms lost after tick 300
    // are skipped from tick 301 on (the host may add skips anywhere, never remove these).
    let skipped = |k: usize| run.record[k].truth.header.flags & common::wire::FLAG_SKIPPED != 0;
    assert!((301..301 + 30).all(skipped), "the stall's ticks are skipped");
    assert!(run.record.iter().all(|t| t.truth.state().x.is_finite()), "the held command flies on");
    // Not the controller's fault, but 20 ticks without a fresh command are 20 ticks: the failsafe
    // flies the stall, and the controller takes over again after it.
    assert!(run.record[330].truth.header.flags & common::wire::FLAG_FAILSAFE != 0, "failsafe in the stall");
    assert!(r.failsafe_exits >= 1 && r.failsafe_left_at.iter().any(|&k| k > 330), "{r:?}");
    assert_eq!(r.allocations_in_loop, 0, "skipping allocates nothing");
    assert_eq!(r.publish_lateness.count, r.ticks - r.skipped_ticks, "one publication per tick not skipped");
}

#[test]
fn a_recorded_run_is_a_vehicle_a_controller_replays_against_command_for_command() {
    let cfg = cfg(&["sim.duration=2.0"]);
    let fly_on = |vehicle: &mut dyn FnMut(
        &mut InProcess<runtime::controller_loop::Responder<AnyController>>,
    ) -> clock_master::MasterRun,
                  kind| {
        let mut link = InProcess::new(AnyController::of_kind(&cfg, kind).unwrap(), 0);
        vehicle(&mut link)
    };
    let mut p = Params::from_config(&cfg);
    p.realtime = false;
    let gauges = LoopGauges::default();
    let live = fly_on(
        &mut |l| clock_master::run(l, &mut SimVehicle::new(&cfg), p, &cfg, &gauges, Default::default()).unwrap(),
        ControllerKind::Aibc,
    );
    assert_eq!(live.record.len(), 2001);
    let replay = |kind| {
        fly_on(
            &mut |l| {
                let mut v = plant_proc::vehicle::RecordedVehicle::new(live.record.clone(), &cfg);
                clock_master::run(l, &mut v, p, &cfg, &gauges, Default::default()).unwrap()
            },
            kind,
        )
    };
    let same = replay(ControllerKind::Aibc);
    assert_eq!(same.result.ticks, 2001);
    let bits = |c: &Command| {
        [c.omega[0], c.omega[1], c.f, c.torque[1], c.aux[0], c.aux[1], c.aux[2], c.aux[3]].map(f64::to_bits)
    };
    for (a, b) in live.record.iter().zip(&same.record) {
        assert_eq!(a.command.header.tick, b.command.header.tick);
        assert_eq!(bits(&a.command), bits(&b.command), "tick {}", a.command.header.tick);
        assert_eq!(a.truth.state().x.to_bits(), b.truth.state().x.to_bits(), "the truth is the record's");
    }
    assert_eq!(same.result.metrics, live.result.metrics, "and so are the metrics");
    // Another law against the same record answers otherwise, and the replay says where.
    let other = replay(ControllerKind::Cpid);
    let first = live.record.iter().zip(&other.record).position(|(a, b)| bits(&a.command) != bits(&b.command));
    assert!(first.is_some(), "CPID answers a recorded AIBC flight differently");
}
