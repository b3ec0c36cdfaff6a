//! Faults and bad input with the processes for real: a killed, stopped or
//! restarted controller, a killed plant, kill -9 of both, hostile commands,
//! SIGINT, and fuzzing of command bytes and config text.

use std::path::Path;
use std::process::{Child, Stdio};
use std::time::Duration;

use bench::launcher::{resolve_config, FlyOptions};
use bench::sim::{fly, Keep};
use common::config::ControllerKind;
use common::metrics::TRACE_HEADER;
use common::wire::FLAG_FAILSAFE;
use integration::{
    assert_a_second_controller_took_over, assert_no_page_faults, gentle, instance, json, quadstep, run, scratch,
    serial, wait_for_greeting, wait_for_tick, wait_with_watchdog, TruthWatch,
};
use runtime::link::Role;

const LIMIT: Duration = Duration::from_secs(120);

fn spawn_role(role: &str, inst: &str, out: &Path, extra: &[&str]) -> Child {
    let mut c = quadstep!();
    c.args([role, "--instance", inst, "--out"]).arg(out).args(gentle()).args(extra);
    c.stdout(Stdio::piped()).stderr(Stdio::piped()).spawn().unwrap()
}

fn signal(child: &Child, sig: i32) {
    // SAFETY: signalling our own child by pid.
    unsafe { libc::kill(child.id() as libc::pid_t, sig) };
}

fn trace_rows(out: &Path) -> Vec<Vec<f64>> {
    let t = std::fs::read_to_string(out.join("trace.csv")).unwrap();
    let mut lines = t.lines();
    assert_eq!(lines.next().unwrap(), TRACE_HEADER);
    lines.map(|l| l.split(',').map(|v| v.parse::<f64>().unwrap()).collect()).collect()
}

fn assert_finite(rows: &[Vec<f64>]) {
    for r in rows {
        assert!(r.iter().all(|v| v.is_finite()), "non-finite row {r:?}");
    }
}

const RT_3S: [&str; 4] = ["--set", "lockstep.pace=realtime", "--set", "sim.duration=3.0"];

#[test]
fn killed_controller_failsafe_then_a_new_controller_takes_over() {
    let _g = serial();
    let (inst, out) = (instance("kill-ctrl"), scratch("kill-ctrl"));
    let mut watch = TruthWatch::open(&inst);
    let plant = spawn_role("plant", &inst, &out, &RT_3S);
    let mut ctrl = spawn_role("ctrl", &inst, &out, &RT_3S);
    watch.tick(700, LIMIT);
    signal(&ctrl, libc::SIGKILL);
    let _ = ctrl.wait();
    // The plant has noticed: its truth says failsafe.
    watch.until(LIMIT, "failsafe", |t| t.header.flags & FLAG_FAILSAFE != 0);
    let ctrl2 = spawn_role("ctrl", &inst, &out, &RT_3S);
    let p = wait_with_watchdog(plant, LIMIT);
    let c2 = wait_with_watchdog(ctrl2, LIMIT);
    assert!(p.status.success(), "plant: {}", String::from_utf8_lossy(&p.stderr));
    assert!(c2.status.success(), "new controller: {}", String::from_utf8_lossy(&c2.stderr));
    assert_a_second_controller_took_over(&out);
    let r = json(&out.join("plant.json"));
    let n = |k: &str| r[k].as_u64().unwrap();
    // Misses, failsafe and a dead peer allocate nothing of ours; the new controller's ports cost
    // iceoryx2 a connection set-up once (~200 allocations: shared-memory names and segments,
    // measured with a backtrace per allocation). Node scans per miss cost ~20 per missed tick.
    let extra = n("allocations_in_loop") - n("loans_in_loop");
    assert!(extra < 1000, "{extra} allocations beyond the loans: {r}");
    let rows = trace_rows(&out);
    assert_eq!(rows.len(), 3001);
    assert_finite(&rows);
    let c = json(&out.join("ctrl.json"));
    assert!(c["answered"].as_u64().unwrap() > 100, "the second controller answered: {c}");
}

#[test]
fn killed_controller_without_a_successor_failsafe_to_the_end_allocates_nothing_of_ours() {
    let _g = serial();
    let (inst, out) = (instance("kill-alone"), scratch("kill-alone"));
    let mut watch = TruthWatch::open(&inst);
    let plant = spawn_role("plant", &inst, &out, &RT_3S);
    let mut ctrl = spawn_role("ctrl", &inst, &out, &RT_3S);
    watch.tick(700, LIMIT);
    signal(&ctrl, libc::SIGKILL);
    let _ = ctrl.wait();
    let p = wait_with_watchdog(plant, LIMIT);
    let e = String::from_utf8_lossy(&p.stderr);
    assert_eq!(p.status.code(), Some(runtime::outcome::EXIT_PEER_DEAD as i32), "{e}");
    assert!(e.contains("controller") && e.contains("died"), "{e}");
    let r = json(&out.join("plant.json"));
    let n = |k: &str| r[k].as_u64().unwrap();
    assert_eq!(r["ending"], "peer_dead", "flew to the end in failsafe without a controller: {r}");
    assert_eq!(n("ticks"), 3001);
    assert_eq!(n("on_time") + n("deadline_misses"), 3001, "every tick accounted for");
    assert_eq!(r["in_failsafe_at_end"], true);
    assert_eq!(n("controller_seen_dead"), 1, "{r}");
    // Misses, failsafe and a dead peer allocate nothing of ours: one allocation per loan, iceoryx2's.
    // Beyond them iceoryx2 0.10 may allocate once more: every `Subscriber::receive` calls
    // `update_connections`, which rebuilds the connections (`force_update_connections`) when the
    // publisher list changed, as it does when the killed controller's ports are cleaned up. When
    // that happens is up to the cleanup's timing: seen once, 1 allocation, under a benchmark and
    // the suite on both cores (5803 against 5802 loans); 0 in every run before.
    let extra = n("allocations_in_loop").saturating_sub(n("loans_in_loop"));
    assert!(extra <= 4, "misses, failsafe and a dead peer: {extra} allocations beyond the loans: {r}");
    assert_eq!(trace_rows(&out).len(), 3001);
}

#[test]
fn stopped_controller_misses_are_counted_stale_commands_dropped_and_tracking_recovers() {
    let _g = serial();
    let (inst, out) = (instance("stop-ctrl"), scratch("stop-ctrl"));
    let mut watch = TruthWatch::open(&inst);
    let plant = spawn_role("plant", &inst, &out, &RT_3S);
    let ctrl = spawn_role("ctrl", &inst, &out, &RT_3S);
    watch.tick(900, LIMIT);
    signal(&ctrl, libc::SIGSTOP);
    // Stopped until the plant has gone into failsafe (≥ 20 misses in a row), however long that takes.
    watch.until(LIMIT, "failsafe", |t| t.header.flags & FLAG_FAILSAFE != 0);
    signal(&ctrl, libc::SIGCONT);
    let p = wait_with_watchdog(plant, LIMIT);
    let c = wait_with_watchdog(ctrl, LIMIT);
    assert!(p.status.success() && c.status.success(), "{}", String::from_utf8_lossy(&p.stderr));
    let r = json(&out.join("plant.json"));
    let n = |k: &str| r[k].as_u64().unwrap();
    assert_eq!(n("on_time") + n("deadline_misses"), n("ticks"));
    assert!(n("deadline_misses") >= 20, "a stop until failsafe misses ≥ 20 ticks: {r}");
    assert!(n("stale_commands") >= 1, "answers to old samples are dropped: {r}");
    assert!(n("failsafe_entries") >= 1, "{r}");
    assert!(n("failsafe_exits") >= 1, "and the plant left failsafe again: {r}");
    assert_eq!(n("controller_seen_dead"), 0, "a stopped controller is alive: {r}");
    assert_eq!(n("allocations_in_loop"), n("loans_in_loop"), "misses and failsafe allocate nothing: {r}");
    assert_no_page_faults(&r, "the plant through misses and failsafe");
    let rows = trace_rows(&out);
    assert_finite(&rows);
    // Columns: t,x,z,theta,x_d,z_d,…; the last 0.5 s track again.
    for row in &rows[rows.len() - 500..] {
        assert!((row[1] - row[4]).abs() < 0.05 && (row[2] - row[5]).abs() < 0.05, "not recovered: {row:?}");
    }
}

#[test]
fn killed_plant_makes_the_controller_exit_non_zero_with_its_outputs() {
    let _g = serial();
    let (inst, out) = (instance("kill-plant"), scratch("kill-plant"));
    let mut watch = TruthWatch::open(&inst);
    let mut plant = spawn_role("plant", &inst, &out, &RT_3S);
    let ctrl = spawn_role("ctrl", &inst, &out, &RT_3S);
    watch.tick(700, LIMIT);
    signal(&plant, libc::SIGKILL);
    let _ = plant.wait();
    let c = wait_with_watchdog(ctrl, LIMIT);
    let e = String::from_utf8_lossy(&c.stderr);
    assert_eq!(c.status.code(), Some(runtime::outcome::EXIT_PEER_DEAD as i32), "{e}");
    assert!(e.contains("plant") && e.contains("died"), "{e}");
    let r = json(&out.join("ctrl.json"));
    assert_eq!(r["ending"], "peer_dead");
    assert!(r["answered"].as_u64().unwrap() > 0);
    assert_eq!(r["allocations_in_loop"], r["loans_in_loop"], "a dead plant costs no allocation: {r}");
    assert_no_page_faults(&r, "the controller of a killed plant");
    assert!(out.join("compute.hgrm").exists() && out.join("one_way.hgrm").exists());
}

#[test]
fn after_kill_9_of_both_a_fresh_run_on_the_same_instance_starts_cleanly() {
    let _g = serial();
    let (inst, out) = (instance("kill-both"), scratch("kill-both"));
    let mut plant = spawn_role("plant", &inst, &out, &RT_3S);
    let mut ctrl = spawn_role("ctrl", &inst, &out, &RT_3S);
    wait_for_tick(&inst, 600, LIMIT);
    signal(&plant, libc::SIGKILL);
    signal(&ctrl, libc::SIGKILL);
    let _ = (plant.wait(), ctrl.wait());
    let out2 = scratch("kill-both-again");
    let mut c = quadstep!();
    c.args(["fly", "--instance", &inst, "--pace", "free", "--ticks", "500", "--out"]).arg(&out2).args(gentle());
    let o = run(c, LIMIT);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let r = json(&out2.join("report.json"));
    assert_eq!(r["on_time"], 500);
}

#[test]
fn a_second_plant_on_a_live_instance_is_refused() {
    let _g = serial();
    let (inst, out) = (instance("two-plants"), scratch("two-plants"));
    let first = spawn_role("plant", &inst, &out, &["--set", "lockstep.startup_timeout_ms=3000"]);
    wait_for_greeting(&inst, Role::Plant, LIMIT);
    let second = spawn_role("plant", &inst, &scratch("two-plants-2"), &[]);
    let s = wait_with_watchdog(second, LIMIT);
    let e = String::from_utf8_lossy(&s.stderr);
    assert_eq!(s.status.code(), Some(runtime::outcome::EXIT_STARTUP as i32), "{e}");
    assert!(e.contains("another plant is already running"), "{e}");
    let _ = wait_with_watchdog(first, LIMIT);
}

#[test]
fn a_second_controller_on_a_live_instance_is_refused() {
    let _g = serial();
    let (inst, out) = (instance("two-ctrls"), scratch("two-ctrls"));
    let first = spawn_role("ctrl", &inst, &out, &["--set", "lockstep.startup_timeout_ms=3000"]);
    wait_for_greeting(&inst, Role::Ctrl, LIMIT);
    let second = spawn_role("ctrl", &inst, &scratch("two-ctrls-2"), &[]);
    let s = wait_with_watchdog(second, LIMIT);
    let e = String::from_utf8_lossy(&s.stderr);
    assert_eq!(s.status.code(), Some(runtime::outcome::EXIT_STARTUP as i32), "{e}");
    assert!(e.contains("another ctrl is already running"), "{e}");
    let _ = wait_with_watchdog(first, LIMIT);
}

#[test]
fn sigterm_to_the_controller_stops_both_with_their_outputs() {
    let _g = serial();
    let (inst, out) = (instance("term-ctrl"), scratch("term-ctrl"));
    let plant = spawn_role("plant", &inst, &out, &RT_3S);
    let ctrl = spawn_role("ctrl", &inst, &out, &RT_3S);
    wait_for_tick(&inst, 900, LIMIT);
    signal(&ctrl, libc::SIGTERM);
    let c = wait_with_watchdog(ctrl, LIMIT);
    let p = wait_with_watchdog(plant, LIMIT);
    assert_eq!(c.status.code(), Some(runtime::outcome::EXIT_SIGNAL as i32), "{}", String::from_utf8_lossy(&c.stderr));
    assert_eq!(
        p.status.code(),
        Some(runtime::outcome::EXIT_PEER_STOPPED as i32),
        "{}",
        String::from_utf8_lossy(&p.stderr)
    );
    let r = json(&out.join("plant.json"));
    assert_eq!(r["ending"], "peer_stopped");
    let ticks = r["ticks"].as_u64().unwrap();
    assert!(ticks > 0 && ticks < 3001, "{ticks}");
    assert_eq!(trace_rows(&out).len() as u64, ticks);
    assert_eq!(json(&out.join("ctrl.json"))["ending"], "signal");
}

#[test]
fn hostile_commands_are_rejected_by_reason_and_the_flight_is_untouched() {
    let _g = serial();
    const REASONS: [&str; 5] = ["non_finite", "out_of_range", "future_tick", "wrong_version", "before_sample"];
    for (kind, reason) in [
        ("nan", "non_finite"),
        ("over", "out_of_range"),
        ("future", "future_tick"),
        ("version", "wrong_version"),
        // An answer published before its sample (labelled with the next tick) is never applied.
        ("ahead", "before_sample"),
    ] {
        let (inst, out) = (instance(kind), scratch(kind));
        let free = ["--set", "lockstep.pace=free", "--set", "sim.duration=0.999"];
        let plant = spawn_role("plant", &inst, &out, &free);
        let mut args = free.to_vec();
        args.extend(["--inject", kind]);
        let ctrl = spawn_role("ctrl", &inst, &out, &args);
        let (p, c) = (wait_with_watchdog(plant, LIMIT), wait_with_watchdog(ctrl, LIMIT));
        assert!(p.status.success() && c.status.success(), "{kind}: {}", String::from_utf8_lossy(&p.stderr));
        let r = json(&out.join("plant.json"));
        assert_eq!(r["ticks"], 1000);
        for other in REASONS {
            let want = if other == reason { 100 } else { 0 };
            assert_eq!(r["rejected"][other], want, "{kind}: rejected.{other} in {r}");
        }
        assert_eq!(r["on_time"], 1000);
        // The good commands still flew the very same flight as the in-process simulation.
        let opts = FlyOptions {
            pace: Some(common::config::Pace::Free),
            sets: vec!["sim.duration=0.999".into()],
            ..Default::default()
        };
        let sim = fly(&resolve_config(&opts).unwrap(), ControllerKind::Aibc, Keep::Trace).unwrap();
        let rows = trace_rows(&out);
        assert_finite(&rows);
        assert_eq!(rows.len(), sim.trace.len());
        for (a, b) in rows.iter().zip(&sim.trace) {
            assert_eq!(a[1], b.x, "{kind}: the flight changed at t = {}", a[0]);
        }
    }
}

#[test]
fn sigint_to_the_launcher_stops_cleanly_with_complete_outputs() {
    let _g = serial();
    let out = scratch("sigint");
    let mut c = quadstep!();
    let inst = instance("sigint");
    c.args(["fly", "--instance", &inst, "--ticks", "8000", "--out"]).arg(&out).args(gentle());
    let child = c.stdout(Stdio::piped()).stderr(Stdio::piped()).spawn().unwrap();
    wait_for_tick(&inst, 2000, LIMIT);
    signal(&child, libc::SIGINT);
    let o = wait_with_watchdog(child, LIMIT);
    assert_eq!(o.status.code(), Some(runtime::outcome::EXIT_SIGNAL as i32), "{}", String::from_utf8_lossy(&o.stderr));
    let r = json(&out.join("report.json"));
    let ticks = r["ticks"].as_u64().unwrap();
    assert!(ticks > 0 && ticks < 8000, "stopped mid-run: {ticks}");
    assert_eq!(r["plant"]["ending"], "signal");
    assert_eq!(r["on_time"].as_u64().unwrap() + r["deadline_misses"].as_u64().unwrap(), ticks);
    let rows = trace_rows(&out);
    assert_eq!(rows.len() as u64, ticks, "trace complete up to the last tick");
    assert_finite(&rows);
}

#[test]
fn fuzzed_command_bytes_never_panic_and_never_reach_the_dynamics_unless_valid() {
    let _g = serial();
    use common::wire::Command;
    use rand::{RngCore, SeedableRng};
    let cfg = common::Config::default();
    let act = common::Actuator::new(&cfg.plant);
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
    let mut plant = plant_proc::Plant::new(&cfg);
    let mut accepted = 0;
    for i in 0..200_000u64 {
        let mut bytes = [0u8; std::mem::size_of::<Command>()];
        rng.fill_bytes(&mut bytes);
        if i % 3 == 0 {
            // Keep header fields plausible so the range checks are exercised too.
            bytes[0..4].copy_from_slice(&common::wire::PROTOCOL_VERSION.to_ne_bytes());
            bytes[4..8].copy_from_slice(&0u32.to_ne_bytes());
            bytes[8..16].copy_from_slice(&5u64.to_ne_bytes());
        }
        if i % 9 == 0 {
            let w = act.omega_min + (rng.next_u32() as f64 / u32::MAX as f64) * (act.omega_max - act.omega_min);
            bytes[24..32].copy_from_slice(&w.to_ne_bytes());
            bytes[32..40].copy_from_slice(&w.to_ne_bytes());
        }
        // SAFETY: Command is repr(C) of integers and f64s; every bit pattern is a valid value.
        let c: Command = unsafe { std::ptr::read_unaligned(bytes.as_ptr() as *const Command) };
        if common::judge::judge(&c, 5, 1000, &common::judge::Limits::planar(&act)) == common::judge::Verdict::Accept {
            accepted += 1;
            assert!(act.speed_in_range(c.omega[0]) && act.speed_in_range(c.omega[1]));
            assert!(
                c.header.tick == 5 && c.header.stamp_ns >= 1000 && c.header.version == common::wire::PROTOCOL_VERSION,
                "{c:?}"
            );
            plant.step_rotors(0.0, 1e-3, c.omega[0], c.omega[1]);
            plant.set_state(common::State::default());
        }
    }
    assert!(accepted > 1000, "the generator must reach the valid region too: {accepted}");
    assert!(plant.state().is_finite());
}

#[test]
fn fuzzed_config_text_never_panics() {
    let _g = serial();
    use rand::{Rng, SeedableRng};
    let base = common::Config::default().to_toml();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
    let alphabet: Vec<char> = "[]=\"'.,-+0123456789eEinfa_ \n#{}abcdxyz".chars().collect();
    let mut errors = 0;
    for _ in 0..3000 {
        let mut t: Vec<char> = base.chars().collect();
        for _ in 0..rng.random_range(1..6) {
            let at = rng.random_range(0..t.len());
            match rng.random_range(0..3) {
                0 => {
                    t.remove(at);
                }
                1 => t.insert(at, alphabet[rng.random_range(0..alphabet.len())]),
                _ => t[at] = alphabet[rng.random_range(0..alphabet.len())],
            }
        }
        let text: String = t.into_iter().collect();
        let r = std::panic::catch_unwind(|| common::Config::from_toml_str(&text).map(|c| c.validate().is_ok()));
        match r {
            Ok(Ok(_)) => {}
            Ok(Err(e)) => {
                errors += 1;
                assert!(!e.to_string().is_empty());
            }
            Err(_) => panic!("config parsing panicked on:\n{text}"),
        }
    }
    assert!(errors > 100, "mutations must hit errors: {errors}");
}

const FREE_1S: [&str; 4] = ["--set", "lockstep.pace=free", "--set", "sim.duration=0.999"];

#[test]
fn a_free_pace_plant_whose_every_command_is_rejected_says_so_and_ends_with_its_results() {
    let _g = serial();
    let (inst, out) = (instance("rpm"), scratch("rpm"));
    let mut args = FREE_1S.to_vec();
    args.extend(["--set", "lockstep.startup_timeout_ms=1500"]);
    let plant = spawn_role("plant", &inst, &out, &args);
    args.extend(["--inject", "rpm"]);
    let ctrl = spawn_role("ctrl", &inst, &out, &args);
    let (p, c) = (wait_with_watchdog(plant, LIMIT), wait_with_watchdog(ctrl, LIMIT));
    let e = String::from_utf8_lossy(&p.stderr);
    assert_eq!(p.status.code(), Some(runtime::outcome::EXIT_OTHER as i32), "plant: {e}");
    // Said on stderr while it happened (the watcher), naming the reason, and at the end.
    assert!(e.contains("no valid command") && e.contains("out_of_range"), "{e}");
    let r = json(&out.join("plant.json"));
    assert_eq!(r["ending"], "commands_rejected", "{r}");
    assert_eq!(r["ticks"], 0, "no tick completes without a valid command: {r}");
    assert!(r["rejected"]["out_of_range"].as_u64().unwrap() >= 1, "{r}");
    assert_eq!(r["on_time"], 0);
    assert!(c.status.success(), "the controller was told to stop: {}", String::from_utf8_lossy(&c.stderr));
    assert_eq!(json(&out.join("ctrl.json"))["ending"], "plant_stopped");
}

#[test]
fn a_live_controller_with_a_foreign_node_name_and_a_slow_first_answer_is_not_declared_dead() {
    let _g = serial();
    let (inst, out) = (instance("foreign"), scratch("foreign"));
    let plant = spawn_role("plant", &inst, &out, &FREE_1S);
    let mut args = FREE_1S.to_vec();
    let name = format!("my-own-controller-{inst}");
    args.extend(["--inject", "slowstart", "--node-name", &name]);
    let ctrl = spawn_role("ctrl", &inst, &out, &args);
    let (p, c) = (wait_with_watchdog(plant, LIMIT), wait_with_watchdog(ctrl, LIMIT));
    assert!(p.status.success(), "plant: {}", String::from_utf8_lossy(&p.stderr));
    assert!(c.status.success(), "controller: {}", String::from_utf8_lossy(&c.stderr));
    let r = json(&out.join("plant.json"));
    assert_eq!(r["ending"], "completed", "{r}");
    assert_eq!(r["ticks"], 1000);
    assert_eq!(r["on_time"], 1000);
    assert_eq!(r["controller_seen_dead"], 0, "{r}");
}

/// Rows of trace.csv whose applied rotor speed sits at a limit.
fn saturated_rows(rows: &[Vec<f64>]) -> usize {
    let act = common::Actuator::new(&common::Config::default().plant);
    rows.iter().filter(|r| act.at_limit(r[8]) || act.at_limit(r[9])).count()
}

#[test]
fn saturation_share_comes_from_the_applied_speeds_not_from_the_controllers_flag() {
    let _g = serial();
    let (inst, out) = (instance("noflags"), scratch("noflags"));
    let args = ["--set", "lockstep.pace=free", "--set", "sim.duration=1.999", "--set", "controller.kind=cpid"];
    let plant = spawn_role("plant", &inst, &out, &args);
    let mut cargs = args.to_vec();
    cargs.extend(["--inject", "noflags"]);
    let ctrl = spawn_role("ctrl", &inst, &out, &cargs);
    let (p, c) = (wait_with_watchdog(plant, LIMIT), wait_with_watchdog(ctrl, LIMIT));
    assert!(p.status.success() && c.status.success(), "{}", String::from_utf8_lossy(&p.stderr));
    let rows = trace_rows(&out);
    let at_limit = saturated_rows(&rows);
    assert!(at_limit > 100, "CPID saturates its rotors: {at_limit} of {} rows", rows.len());
    let r = json(&out.join("plant.json"));
    let share = r["metrics"]["saturation_share"].as_f64().unwrap();
    assert_eq!(share, at_limit as f64 / rows.len() as f64, "share {share}, trace {at_limit}/{}", rows.len());
}

/// A stand-in for a controller written elsewhere: an iceoryx2 node of the test process that
/// creates the instance's services first, as a foreign program would.
mod foreign {
    use common::wire::{Hello, ServiceNames};
    use iceoryx2::prelude::*;

    /// A `Command` of another layout (120 bytes instead of 112) under the same type name, as a
    /// program with its own copy of the header would declare it.
    #[derive(Debug, Clone, Copy, Default, ZeroCopySend)]
    #[type_name("quadstep::Command")]
    #[repr(C)]
    pub struct WideCommand {
        pub version: u32,
        pub flags: u32,
        pub tick: u64,
        pub stamp_ns: u64,
        pub w: [f64; 24],
    }

    /// The greeting as iceoryx2 carries it (the wire's bytes, declared shareable by the transport).
    pub type HelloMsg = transports::iox::Msg<Hello>;

    pub fn node(inst: &str) -> Node<ipc::Service> {
        set_log_level(LogLevel::Error);
        // A foreign program in quadstep's domain (this user's root and prefix, as PROTOCOL.md says).
        transports::domain::Domain::of_this_user().prepare().unwrap();
        NodeBuilder::new()
            .name(&NodeName::new(&format!("foreign-{inst}")).unwrap())
            .config(&transports::iox::iceoryx_config().unwrap())
            .signal_handling_mode(SignalHandlingMode::Disabled)
            .create::<ipc::Service>()
            .unwrap()
    }

    pub fn names(inst: &str) -> ServiceNames {
        ServiceNames::new(inst)
    }

    pub fn sn(s: &str) -> ServiceName {
        ServiceName::new(s).unwrap()
    }

    pub fn hello(sizes: [u32; 3]) -> Hello {
        Hello { sizes, ..Hello::ours(common::wire::PROTOCOL_VERSION) }
    }
}

#[test]
fn a_command_of_another_size_is_refused_by_the_greeting_naming_both_layouts() {
    use iceoryx2::port::update_connections::UpdateConnections;
    let _g = serial();
    let (inst, out) = (instance("wide"), scratch("wide"));
    let node = foreign::node(&inst);
    let n = foreign::names(&inst);
    // The foreign controller: the greeting services with our settings, then its (wider) command
    // service, created first; its greeting announces the sizes it was built with.
    let hello_pub = node
        .service_builder(&foreign::sn(&n.hello_ctrl))
        .publish_subscribe::<foreign::HelloMsg>()
        .history_size(1)
        .subscriber_max_buffer_size(4)
        .subscriber_max_borrowed_samples(2)
        .enable_safe_overflow(true)
        .max_publishers(1)
        .max_subscribers(4)
        .max_nodes(8)
        .open_or_create()
        .unwrap()
        .publisher_builder()
        .create()
        .unwrap();
    let wide = std::mem::size_of::<foreign::WideCommand>() as u32;
    hello_pub.send_copy(transports::iox::Msg(foreign::hello([288, wide, 240]))).unwrap();
    let _cmd = node
        .service_builder(&foreign::sn(&n.command))
        .publish_subscribe::<foreign::WideCommand>()
        .open_or_create()
        .unwrap();
    let plant = spawn_role("plant", &inst, &out, &["--set", "lockstep.startup_timeout_ms=20000"]);
    let t0 = std::time::Instant::now();
    let mut child = plant;
    // Keep delivering the greeting (history) to the plant's subscriber until the plant exits.
    let p = loop {
        let _ = hello_pub.update_connections();
        if let Ok(Some(_)) = child.try_wait() {
            break child.wait_with_output().unwrap();
        }
        if t0.elapsed() > LIMIT {
            let _ = child.kill();
            panic!("watchdog: the plant did not refuse");
        }
        std::thread::sleep(Duration::from_millis(2));
    };
    let e = String::from_utf8_lossy(&p.stderr);
    assert_eq!(p.status.code(), Some(runtime::outcome::EXIT_STARTUP as i32), "{e}");
    assert!(e.contains("protocol mismatch") && e.contains(&format!("{wide}")) && e.contains("184"), "{e}");
    assert!(!e.contains("IncompatibleTypes"), "the greeting decides, not an opaque type error: {e}");
}

#[test]
fn services_created_by_a_foreign_program_with_other_settings_are_named_with_the_setting() {
    let _g = serial();
    let (inst, out) = (instance("qos"), scratch("qos"));
    let node = foreign::node(&inst);
    let n = foreign::names(&inst);
    // iceoryx2's defaults: history 0, which cannot hold a greeting for a late peer.
    let _hello = node
        .service_builder(&foreign::sn(&n.hello_ctrl))
        .publish_subscribe::<foreign::HelloMsg>()
        .history_size(0)
        .open_or_create()
        .unwrap();
    let plant = spawn_role("plant", &inst, &out, &["--set", "lockstep.startup_timeout_ms=20000"]);
    let p = wait_with_watchdog(plant, LIMIT);
    let e = String::from_utf8_lossy(&p.stderr);
    assert_eq!(p.status.code(), Some(runtime::outcome::EXIT_STARTUP as i32), "{e}");
    assert!(e.contains(&n.hello_ctrl), "names the service: {e}");
    assert!(e.contains("history") && e.contains("we need"), "names the setting in words: {e}");
}

/// How long a test's link waits on its event between two looks.
const EVENT_WAIT: Duration = Duration::from_millis(100);

/// The first message `receive` gives, waiting on the link's event (`wait`) between two looks;
/// panics with `what` after [`LIMIT`].
fn first_message<T>(what: &str, mut receive: impl FnMut() -> Option<T>, wait: impl Fn()) -> T {
    let start = std::time::Instant::now();
    loop {
        if let Some(m) = receive() {
            return m;
        }
        assert!(start.elapsed() < LIMIT, "{what}");
        wait();
    }
}

/// A controller that connects, takes the first sample and then closes its ports while its
/// process lives on (this test's process: an SDK controller that refused, say), at `pace`.
/// The plant ends by itself (under the watchdog), exit 3, saying the controller closed its
/// ports; returns its stderr and plant.json.
fn a_controller_leaves(test: &str, plant_args: &[&str]) -> (String, serde_json::Value) {
    let (inst, out) = (instance(test), scratch(test));
    let plant = spawn_role("plant", &inst, &out, plant_args);
    let link = transports::iox::CtrlLink::connect_ctrl(&inst, transports::iox::VERSION, LIMIT, &|| false)
        .unwrap_or_else(|e| panic!("{e}"));
    // Sample 0 is published only once the plant has seen our ports (the handshake's last step).
    first_message("no sample from the plant", || link.try_receive().unwrap(), || link.wait_event(EVENT_WAIT));
    drop(link);
    let p = wait_with_watchdog(plant, LIMIT);
    let e = String::from_utf8_lossy(&p.stderr).into_owned();
    assert_eq!(p.status.code(), Some(runtime::outcome::EXIT_PEER_DEAD as i32), "{e}");
    assert!(e.contains("closed its ports"), "{e}");
    (e, json(&out.join("plant.json")))
}

/// A free-pace plant waits for every answer however long, but not for a controller that has
/// closed its ports: it ends the run, exit 3, naming it. (It used to wait for ever, since the
/// process it judged by its pid lives.)
#[test]
fn a_free_pace_plant_ends_when_its_controller_closes_its_ports_while_its_process_lives() {
    let _g = serial();
    let (e, r) = a_controller_leaves("left-free", &FREE_1S);
    assert!(!e.contains("died"), "{e}");
    assert_eq!(r["ending"], "peer_left", "{r}");
    assert_eq!(r["ticks"], 0, "tick 0 was never answered: {r}");
    assert_eq!(r["controller_seen_dead"], 1, "{r}");
}

/// At real-time pace the plant flies on in failsafe to the end, as for a dead controller, and
/// says the controller left; asking after its ports on every miss allocates nothing.
#[test]
fn a_real_time_plant_flies_on_in_failsafe_when_its_controller_closes_its_ports() {
    let _g = serial();
    let (_, r) = a_controller_leaves("left-rt", &RT_3S);
    let n = |k: &str| r[k].as_u64().unwrap_or_else(|| panic!("{k} in {r}"));
    assert_eq!(r["ending"], "peer_left", "{r}");
    assert_eq!(n("ticks"), 3001);
    assert_eq!(n("on_time"), 0, "{r}");
    assert_eq!(n("deadline_misses"), 3001, "every tick accounted for: {r}");
    assert_eq!(r["in_failsafe_at_end"], true);
    assert_eq!(n("controller_seen_dead"), 1, "{r}");
    let extra = n("allocations_in_loop").saturating_sub(n("loans_in_loop"));
    assert!(extra <= 4, "misses, failsafe and a port check per miss: {extra} allocations beyond the loans: {r}");
}

/// A controller that sends its STOP and closes its ports at once (as ours do) has stopped, not
/// left: what it sent before it went is taken first (exit 6, `peer_stopped`).
#[test]
fn a_controller_that_stops_and_closes_its_ports_at_once_has_stopped() {
    let _g = serial();
    let (inst, out) = (instance("stop-close"), scratch("stop-close"));
    let plant = spawn_role("plant", &inst, &out, &FREE_1S);
    let mut link = transports::iox::CtrlLink::connect_ctrl(&inst, transports::iox::VERSION, LIMIT, &|| false)
        .unwrap_or_else(|e| panic!("{e}"));
    // Ticks 0 and 1 answered by AIBC, as our controller does (the plant has then mapped our
    // messages' memory); then the STOP and the ports closed at once.
    let cfg = common::Config::default();
    let mut law = runtime::controller_loop::Responder::new(
        ctrl_proc::AnyController::of_kind(&cfg, ControllerKind::Aibc).unwrap(),
    );
    for _ in 0..2 {
        let s =
            first_message("no sample from the plant", || link.try_receive().unwrap(), || link.wait_event(EVENT_WAIT));
        use runtime::controller_loop::Respond;
        link.send(law.respond(&s, runtime::realtime::now_ns(), runtime::realtime::now_ns).0).unwrap();
    }
    let stop = common::wire::Command {
        header: common::wire::Header::new(2, common::wire::FLAG_STOP, runtime::realtime::now_ns()),
        ..Default::default()
    };
    link.send(stop).unwrap();
    drop(link);
    let p = wait_with_watchdog(plant, LIMIT);
    let e = String::from_utf8_lossy(&p.stderr);
    assert_eq!(p.status.code(), Some(runtime::outcome::EXIT_PEER_STOPPED as i32), "{e}");
    let r = json(&out.join("plant.json"));
    assert_eq!(r["ending"], "peer_stopped", "{r}");
    assert_eq!((r["ticks"].as_u64(), r["on_time"].as_u64()), (Some(2), Some(2)), "{r}");
    assert_eq!(r["controller_seen_dead"], 0, "{r}");
}

/// A record file that cannot take every record (here a file size limit, as a full disk would):
/// the plant flies on, writes plant.json and draws trace.csv from the whole records the file
/// holds, then says what failed (exit 1).
#[test]
fn a_record_file_that_fills_up_still_gives_the_trace_of_what_it_holds() {
    use std::os::unix::process::CommandExt;
    let _g = serial();
    let (inst, out) = (instance("fsize"), scratch("fsize"));
    // 1 MiB: about 1 400 records of 744 bytes; their trace.csv rows (~180 bytes each) fit.
    const LIMIT_BYTES: libc::rlim_t = 1 << 20;
    let mut c = quadstep!();
    c.args(["plant", "--instance", &inst, "--out"]).arg(&out).args(gentle()).args(RT_3S);
    // SAFETY: async-signal-safe calls only (setrlimit, signal) between fork and exec.
    unsafe {
        c.pre_exec(|| {
            let lim = libc::rlimit { rlim_cur: LIMIT_BYTES, rlim_max: LIMIT_BYTES };
            // Past the limit a write fails (EFBIG) instead of the signal killing the process.
            libc::signal(libc::SIGXFSZ, libc::SIG_IGN);
            if libc::setrlimit(libc::RLIMIT_FSIZE, &lim) != 0 {
                return Err(std::io::Error::last_os_error());
            }
            Ok(())
        });
    }
    let plant = c.stdout(Stdio::piped()).stderr(Stdio::piped()).spawn().unwrap();
    let ctrl = spawn_role("ctrl", &inst, &scratch("fsize-ctrl"), &RT_3S);
    let (p, c) = (wait_with_watchdog(plant, LIMIT), wait_with_watchdog(ctrl, LIMIT));
    let e = String::from_utf8_lossy(&p.stderr);
    assert_eq!(p.status.code(), Some(runtime::outcome::EXIT_OTHER as i32), "{e}");
    assert!(e.contains("tick records") && e.contains("trace.csv holds the"), "{e}");
    assert!(c.status.success(), "controller: {}", String::from_utf8_lossy(&c.stderr));
    let r = json(&out.join("plant.json"));
    assert_eq!(r["ticks"], 3001, "the loop flew on: {r}");
    let held: Vec<runtime::record::PlantRecord> = runtime::record::read(&out.join("plant_record.bin")).unwrap();
    assert!(held.len() > 1000 && held.len() < 3001, "{} whole records before the limit", held.len());
    assert_eq!(r["ticks"], 3001);
    assert_eq!(trace_rows(&out).len(), held.len(), "one trace row per whole record");
    assert!(e.contains(&format!("the {} whole records", held.len())) && e.contains("plant_record.bin"), "{e}");
    let mut want = format!("{TRACE_HEADER}\n").into_bytes();
    for rec in &held {
        rec.trace_row(1e-3).write_csv(&mut want).unwrap();
    }
    let got = std::fs::read_to_string(out.join("trace.csv")).unwrap();
    assert!(got.as_bytes() == want.as_slice(), "each row is its record's");
}

/// The controller's side of a peer that leaves: a plant (this test's process) that answers
/// nothing more and closes its ports while it lives on. The controller ends, exit 3, naming it,
/// with its outputs.
#[test]
fn a_controller_ends_when_its_plant_closes_its_ports_while_its_process_lives() {
    let _g = serial();
    let (inst, out) = (instance("plant-left"), scratch("plant-left"));
    let ctrl = spawn_role("ctrl", &inst, &out, &[]);
    let cfg = common::Config::default();
    let mut link =
        transports::iox::PlantLink::connect_plant(&inst, transports::iox::VERSION, &cfg.vehicle_info(), LIMIT, &|| {
            false
        })
        .unwrap_or_else(|e| panic!("{e}"));
    let sample = common::wire::Sample {
        header: common::wire::Header::new(0, 0, runtime::realtime::now_ns()),
        ..Default::default()
    };
    link.send(sample).unwrap();
    // Its answer: the controller is in its loop.
    first_message("no answer from the controller", || link.try_receive().unwrap(), || link.wait_event(EVENT_WAIT));
    drop(link);
    let c = wait_with_watchdog(ctrl, LIMIT);
    let e = String::from_utf8_lossy(&c.stderr);
    assert_eq!(c.status.code(), Some(runtime::outcome::EXIT_PEER_DEAD as i32), "{e}");
    assert!(e.contains("plant") && e.contains("closed its ports"), "{e}");
    let r = json(&out.join("ctrl.json"));
    assert_eq!(r["ending"], "peer_left", "{r}");
    assert_eq!(r["answered"], 1, "{r}");
}
