//! The front door as a user types it: `quadstep sim` output and bad input.

use std::time::Duration;

use integration::{quadstep, run};

const LIMIT: Duration = Duration::from_secs(120);

#[test]
fn sim_json_has_the_documented_keys_and_the_paper_beside_it() {
    let mut c = quadstep!();
    c.args(["sim", "--controller", "aibc", "--seeds", "2", "--json"]);
    let o = run(c, LIMIT);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    for k in [
        "controller",
        "seeds",
        "rmse_x",
        "rmse_z",
        "saturation_share",
        "torque_roughness",
        "max_abs_theta_deg",
        "diverged",
    ] {
        assert!(!v[k].is_null(), "missing {k}");
    }
    assert_eq!(v["controller"], "aibc");
    assert_eq!(v["seeds"], 2);
    assert_eq!(v["paper_rmse_x"], 0.0037);
    assert_eq!(v["per_seed"].as_array().unwrap().len(), 2);
}

#[test]
fn sim_table_names_all_three_and_trace_has_one_row_per_tick() {
    let dir = std::env::temp_dir().join(format!("quadstep-cli-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let trace = dir.join("t.csv");
    let mut c = quadstep!();
    c.args(["sim", "--controller", "cpid", "--set", "noise.enabled=false", "--trace"]).arg(&trace);
    let o = run(c, LIMIT);
    assert!(o.status.success());
    let text = std::fs::read_to_string(&trace).unwrap();
    assert_eq!(text.lines().next().unwrap(), "t,x,z,theta,x_d,z_d,F,M,omega1,omega2");
    assert_eq!(text.lines().count(), 10_002);
    let mut c = quadstep!();
    c.arg("sim");
    let o = run(c, LIMIT);
    let s = String::from_utf8_lossy(&o.stdout);
    for n in ["cpid", "ibc", "aibc", "0.0314", "0.0229", "0.0037"] {
        assert!(s.contains(n), "{n} missing in:\n{s}");
    }
    assert!(!s.contains("NaN"));
}

#[test]
fn bad_input_is_refused_with_the_field_and_range_and_exit_code_2() {
    for (args, needle) in [
        (vec!["sim", "--set", "plant.m=-1"], "plant.m"),
        (vec!["sim", "--set", "plant.mass=1"], "mass"),
        (vec!["sim", "--set", "controller.aibc.kix=1e5"], "controller.aibc.kix"),
        (vec!["fly", "--set", "lockstep.budget_us=0"], "lockstep.budget_us"),
    ] {
        let mut c = quadstep!();
        c.args(&args);
        let o = run(c, LIMIT);
        let e = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{args:?}: {e}");
        assert!(e.contains(needle), "{args:?}: {e}");
        assert!(!e.contains("panicked"), "{e}");
    }
    let mut c = quadstep!();
    c.args(["sim", "--controller", "lqr"]);
    let o = run(c, LIMIT);
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("cpid, ibc, aibc"));
}

/// Every check `quadstep doctor` prints, in order (the probe's three come last).
const DOCTOR_CHECKS: [&str; 20] = [
    "kernel",
    "sched_fifo",
    "mlockall",
    "rt_throttling",
    "cores",
    "smt",
    "isolation",
    "governor",
    "idle_states",
    "cpu_dma_latency",
    "interrupts",
    "cgroup",
    "swap",
    "thp",
    "shm",
    "iox_domain",
    "iox_nodes",
    "probe_sleep",
    "probe_deadline",
    "budget",
];

#[test]
fn doctor_reports_every_check_and_its_exit_code_follows_the_verdict() {
    let mut c = quadstep!();
    c.args(["doctor", "--duration", "0.1", "--cores", "0,1", "--json"]);
    let o = run(c, LIMIT);
    let e = String::from_utf8_lossy(&o.stderr);
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap_or_else(|x| panic!("{x}: {e}"));
    let ids: Vec<&str> = v["checks"].as_array().unwrap().iter().map(|c| c["id"].as_str().unwrap()).collect();
    assert_eq!(ids, DOCTOR_CHECKS);
    for c in v["checks"].as_array().unwrap() {
        let verdict = c["verdict"].as_str().unwrap();
        assert!(["ok", "warn", "fail"].contains(&verdict), "{c}");
        assert!(!c["found"].as_str().unwrap().is_empty(), "{c}");
        assert_eq!(c["remedy"].is_null(), verdict == "ok", "a remedy exactly when not ok: {c}");
    }
    let worst = v["verdict"].as_str().unwrap();
    assert_eq!(o.status.code(), Some(if worst == "fail" { 1 } else { 0 }), "{worst}: {e}");
    // 0.1 s at 1 kHz: 100 wakes a wait on each core, each counted.
    for mode in ["sleep", "deadline"] {
        let cores = v["probe"][mode]["cores"].as_array().unwrap();
        assert_eq!(cores.iter().map(|c| c["core"].as_u64().unwrap()).collect::<Vec<_>>(), [0, 1], "{mode}");
        for c in cores {
            assert_eq!(c["wakes"], 100, "{mode}: {c}");
            assert!(c["past_budget"].as_u64().unwrap() <= 100);
        }
    }
    assert!(v["host"]["kernel"]["release"].is_string() && !v["host"]["cores"]["online"].as_array().unwrap().is_empty());

    // The same as text: one check a line, its fix under it, no debug format.
    let mut c = quadstep!();
    c.args(["doctor", "--duration", "0.05"]);
    let o = run(c, LIMIT);
    let text = String::from_utf8_lossy(&o.stdout);
    let lines: Vec<&str> = text.lines().collect();
    assert!(lines[0].starts_with("quadstep doctor: Linux "), "{text}");
    assert!(lines.last().unwrap().starts_with("verdict: "), "{text}");
    let checks: Vec<&str> = lines[1..lines.len() - 1]
        .iter()
        .filter(|l| !l.trim_start().starts_with("fix: "))
        .map(|l| l.split_whitespace().nth(1).unwrap_or(""))
        .collect();
    assert_eq!(checks, DOCTOR_CHECKS, "{text}");
    for bad in ["Some(", "None", "{ ", "::"] {
        assert!(!text.contains(bad), "debug format `{bad}` in:\n{text}");
    }
}

#[test]
fn doctor_refuses_bad_flags_by_name() {
    for (args, needle) in [
        (["doctor", "--duration", "0"], "--duration"),
        (["doctor", "--duration", "1e9"], "at most 3600 seconds"),
        (["doctor", "--cores", "1"], "--cores"),
        (["doctor", "--cores", "0,99999"], "each 0 to 4095"),
    ] {
        let mut c = quadstep!();
        c.args(args);
        let o = run(c, LIMIT);
        let e = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{args:?}: {e}");
        assert!(e.contains(needle), "{args:?}: {e}");
    }
}

/// A plant killed with SIGKILL leaves a dead iceoryx2 node; `doctor` reports it and `--clean`
/// removes it. In a domain of its own (`QUADSTEP_IOX_ROOT`), so no other test's node creation
/// (which removes dead nodes too) can take it first.
#[test]
fn doctor_finds_a_dead_node_and_clean_removes_it() {
    let base = integration::scratch("doctor-dead").join("iox");
    let domain = transports::domain::Domain::at(base.clone(), transports::domain::euid());
    let census = || transports::iox::node_census(&domain, false).unwrap();
    let inst = integration::instance("doctor-dead");
    let mut plant = quadstep!()
        .args(["plant", "--instance", &inst, "--quiet", "--out"])
        .arg(base.with_file_name("plant"))
        .args(integration::gentle())
        .env(transports::domain::ROOT_ENV, &base)
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    // The plant has made all its services once it greets (the event). One killed half-way
    // through making a service cannot be cleaned by iceoryx2 at all, which is another case.
    let greeting = transports::iox::wait_for_greeting_in(&domain, &inst, runtime::link::Role::Plant, LIMIT);
    if greeting.is_err() {
        let _ = plant.kill();
    }
    assert_eq!(greeting.map(|h| h.pid).ok(), Some(plant.id()), "the plant greeted");
    plant.kill().unwrap();
    plant.wait().unwrap();
    assert_eq!(census().dead, 1, "{:?}", census());

    let doctor = |clean: bool| {
        let mut c = quadstep!();
        c.args(["doctor", "--duration", "0.02", "--json"]).env(transports::domain::ROOT_ENV, &base);
        if clean {
            c.arg("--clean");
        }
        let o = run(c, LIMIT);
        let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
        let nodes = v["checks"].as_array().unwrap().iter().find(|c| c["id"] == "iox_nodes").unwrap().clone();
        (v["iceoryx2"].clone(), nodes)
    };
    let (d, line) = doctor(false);
    assert_eq!((d["dead"].as_u64(), d["cleaned"].as_u64()), (Some(1), Some(0)), "{d}");
    assert_eq!(line["verdict"], "warn", "{line}");
    assert!(line["remedy"].as_str().unwrap().contains("--clean"), "{line}");
    let (d, line) = doctor(true);
    assert_eq!((d["dead"].as_u64(), d["cleaned"].as_u64()), (Some(0), Some(1)), "{d}");
    assert_eq!(line["verdict"], "ok", "{line}");
    let after = census();
    assert_eq!((after.dead, after.alive.len()), (0, 0), "{after:?}");
}

/// What a person reads never shows Rust's debug format or type names: the summary of a flight,
/// and the CLI's error paths.
#[test]
fn what_a_person_reads_has_no_debug_format() {
    let mut cases: Vec<Vec<String>> = [
        &["fly", "--pace", "free", "--ticks", "300"][..],
        &["fly", "--ticks", "1"],
        &["sim", "--set", "noise=false"],
        &["sim", "--set", "noise.enabeld=false"],
        &["sim", "--set", "sim.duration=0"],
        &["sim", "--set", "lockstep.pace=fast"],
        &["ctr"],
        &["doctr"],
        &["replay", "/nonexistent-run-folder"],
    ]
    .iter()
    .map(|a| a.iter().map(|s| s.to_string()).collect())
    .collect();
    let out = integration::scratch("plain-words");
    cases[0].extend(["--out".to_string(), out.join("fly").display().to_string()]);
    cases[0].extend(integration::gentle());
    for args in cases {
        let mut c = quadstep!();
        c.args(&args);
        let o = run(c, LIMIT);
        let text = format!("{}{}", String::from_utf8_lossy(&o.stdout), String::from_utf8_lossy(&o.stderr));
        assert!(!text.trim().is_empty(), "{args:?} said nothing");
        if args[0] == "fly" && args.len() > 3 {
            assert!(text.contains("a controller joined (pid "), "the event as it happened: {text}");
        }
        for bad in ["Some(", "None", " { ", "::", "Error", "struct "] {
            assert!(!text.contains(bad), "{args:?}: debug format `{bad}` in:\n{text}");
        }
    }
}

#[test]
fn config_prints_what_a_run_would_use_and_the_defaults_read_back() {
    let mut c = quadstep!();
    c.args(["config", "--defaults"]);
    let o = run(c, LIMIT);
    assert!(o.status.success());
    let text = String::from_utf8_lossy(&o.stdout);
    assert_eq!(common::config::Config::from_toml_str(&text).unwrap(), common::config::Config::default());
    let mut c = quadstep!();
    c.args(["config", "--set", "sim.duration=3"]);
    let o = run(c, LIMIT);
    let cfg = common::config::Config::from_toml_str(&String::from_utf8_lossy(&o.stdout)).unwrap();
    assert_eq!(cfg.sim.duration, 3.0);
    let mut c = quadstep!();
    c.args(["config", "--set", "sim.duraton=3"]);
    let o = run(c, LIMIT);
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("did you mean `duration`?"));
}

/// `plant-proc` run by hand waits for its controller until it is interrupted, and says so; the
/// interrupt ends it with exit 5 (a signal), its run folder holding its config.
#[test]
fn plant_proc_by_hand_waits_until_interrupted() {
    let inst = integration::instance("by-hand");
    let out = integration::scratch("by-hand").join("plant");
    let plant = std::process::Command::new(env!("CARGO_BIN_EXE_plant-proc-under-test"))
        .args(["--instance", &inst, "--out"])
        .arg(&out)
        .args(integration::gentle())
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let hello = transports::iox::wait_for_greeting(&inst, runtime::link::Role::Plant, LIMIT);
    // SAFETY: signalling our own child.
    unsafe { libc::kill(plant.id() as libc::pid_t, libc::SIGINT) };
    let o = integration::wait_with_watchdog(plant, LIMIT);
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(hello.is_ok(), "the plant greeted: {e}");
    assert!(e.contains(&format!("waiting for a controller on instance `{inst}`")), "{e}");
    assert!(e.contains("until interrupted (Ctrl-C)"), "{e}");
    assert!(!e.contains("gives up"), "{e}");
    assert_eq!(o.status.code(), Some(runtime::outcome::EXIT_SIGNAL as i32), "{e}");
    assert!(out.join("config.toml").is_file(), "the folder holds its config");
}

/// `quadstep ls` finds a plant run by hand, with its pid, before any controller joined; the
/// plant's run folder holds its config before the run ends.
#[test]
fn ls_lists_a_running_plant_and_a_plant_by_hand_writes_its_config_first() {
    let inst = integration::instance("ls");
    let out = integration::scratch("ls").join("plant");
    let plant = quadstep!()
        .args(["plant", "--instance", &inst, "--quiet", "--out"])
        .arg(&out)
        .args(integration::gentle())
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    let hello = transports::iox::wait_for_greeting(&inst, runtime::link::Role::Plant, LIMIT);
    let listed = hello.is_ok().then(|| {
        let mut c = quadstep!();
        c.args(["ls", "--json"]);
        let o = run(c, LIMIT);
        serde_json::from_slice::<serde_json::Value>(&o.stdout).unwrap()
    });
    // SAFETY: signalling our own child.
    unsafe { libc::kill(plant.id() as libc::pid_t, libc::SIGTERM) };
    let _ = integration::wait_with_watchdog(plant, LIMIT);
    let v = listed.expect("the plant greeted");
    let me = v.as_array().unwrap().iter().find(|x| x["instance"] == inst.as_str()).unwrap_or_else(|| panic!("{v:#}"));
    assert_eq!(me["plant"], hello.unwrap().pid, "{me}");
    assert!(me["ctrl"].is_null(), "{me}");
    assert!(me["age_s"].as_f64().unwrap() >= 0.0, "{me}");
    let cfg = std::fs::read_to_string(out.join("config.toml")).expect("config.toml in the plant's folder");
    assert!(common::config::Config::from_toml_str(&cfg).is_ok());
}

/// Every command answers bad arguments with exit 2, as docs/commands.md's table of exit codes says:
/// an unknown flag, and a value out of its range or a file that is not there.
#[test]
fn every_command_exits_2_on_bad_arguments_as_documented() {
    let cases: &[&[&str]] = &[
        &["fly", "--ticks", "1"],
        &["sim", "--seeds", "0"],
        &["compare", "--seeds", "0"],
        &["replay", "/nonexistent-run-folder"],
        &["soak", "--duration", "0"],
        &["bench", "--ticks", "0"],
        &["merge", "/nonexistent-shard-folder"],
        &["test", "/nonexistent-scenario.toml"],
        &["conform"],
        &["doctor", "--duration", "0"],
        &["config", "--set", "plant.m=-1"],
        &["ls", "--bogus"],
        &["no-such-command"],
    ];
    for args in cases {
        let mut c = quadstep!();
        c.args(*args);
        let o = run(c, LIMIT);
        let e = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{args:?}: {e}");
        assert!(!e.trim().is_empty(), "{args:?} says why");
    }
    // And each visible command refuses a flag it does not have.
    for cmd in
        ["fly", "sim", "compare", "replay", "soak", "bench", "merge", "test", "conform", "doctor", "config", "ls"]
    {
        let mut c = quadstep!();
        c.args([cmd, "--no-such-flag"]);
        let o = run(c, LIMIT);
        assert_eq!(o.status.code(), Some(2), "{cmd} --no-such-flag");
    }
}

/// A plant run by hand waits for its controller as long as it is told, saying every 5 s what it
/// waits for; then it gives up with exit 4 (no peer). A bad value is refused by name.
#[test]
fn a_plant_by_hand_waits_as_told_and_says_what_for() {
    let inst = integration::instance("wait-for");
    let mut c = quadstep!();
    c.args(["plant", "--instance", &inst, "--wait-for-controller", "5.5", "--out"])
        .arg(integration::scratch("wait-for"))
        .args(integration::gentle());
    let o = run(c, LIMIT);
    let e = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(runtime::outcome::EXIT_STARTUP as i32), "{e}");
    assert!(e.contains(&format!("still waiting for a controller on instance `{inst}`")), "{e}");
    assert!(e.contains("gives up after 6 s"), "{e}");
    let mut c = quadstep!();
    c.args(["plant", "--instance", &inst, "--wait-for-controller", "soon"]);
    let o = run(c, LIMIT);
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("--wait-for-controller"));
}

/// Installed (`cargo install --path bench`), `quadstep` needs no checkout: run from an empty folder
/// outside it, `fly` re-executes itself for both roles and writes its run folder under that
/// folder's `runs/`, and `config --defaults` prints the defaults.
#[test]
fn quadstep_flies_from_a_folder_outside_the_checkout() {
    let _g = integration::serial();
    let dir = std::env::temp_dir().join(format!("quadstep-outside-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let checkout = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).parent().unwrap();
    assert!(!dir.starts_with(checkout), "{} is inside the checkout", dir.display());
    let mut c = quadstep!();
    c.current_dir(&dir).args(["fly", "--pace", "free", "--ticks", "200", "--quiet"]).args(integration::gentle());
    let o = run(c, LIMIT);
    let (so, se) = (String::from_utf8_lossy(&o.stdout), String::from_utf8_lossy(&o.stderr));
    assert!(o.status.success(), "{so}\n{se}");
    // The events of a normal flight: the controller joined; it ended as told, so it was not lost.
    assert!(se.contains("event: tick 0: a controller joined (pid "), "{se}");
    assert!(!se.contains("is gone"), "{se}");
    let runs: Vec<_> = std::fs::read_dir(dir.join("runs")).unwrap().map(|e| e.unwrap().path()).collect();
    assert_eq!(runs.len(), 1, "{runs:?}");
    let r = integration::json(&runs[0].join("report.json"));
    assert_eq!((r["ticks"].as_u64(), r["on_time"].as_u64()), (Some(200), Some(200)), "{r:#}");
    assert!(runs[0].join("config.toml").is_file() && runs[0].join("trace.mcap").is_file());
    let mut c = quadstep!();
    c.current_dir(&dir).args(["config", "--defaults"]);
    let o = run(c, LIMIT);
    assert!(o.status.success() && String::from_utf8_lossy(&o.stdout).contains("[lockstep]"));
    let _ = std::fs::remove_dir_all(&dir);
}

/// A `fly` refused for a bad flag or value leaves the run already in its `--out` folder as it was
/// (every check comes before the folder is touched), and says why with exit 2.
#[test]
fn a_refused_fly_keeps_the_earlier_run_in_its_folder() {
    let out = integration::scratch("refused-keeps");
    let earlier = ["report.json", "plant.json", "trace.csv", "vehicle.bin", "config.toml"];
    for f in earlier {
        std::fs::write(out.join(f), "the earlier run's").unwrap();
    }
    let zenoh_bad = out.join("zenoh.json5");
    std::fs::write(&zenoh_bad, "{ bogus_key: 1 }").unwrap();
    let cases: Vec<(Vec<String>, &str)> = vec![
        (vec!["--timeout".into(), "0".into()], "--timeout"),
        (vec!["--instance".into(), "bad name".into()], "--instance"),
        (vec!["--vehicle".into(), "quad".into(), "--controller".into(), "ibc".into()], "controller.kind"),
        (
            vec!["--transport".into(), "zenoh".into(), "--zenoh-config".into(), zenoh_bad.display().to_string()],
            "unknown field `bogus_key`",
        ),
    ];
    for (args, needle) in cases {
        let mut c = quadstep!();
        c.args(["fly", "--pace", "free", "--ticks", "100", "--out"]).arg(&out).args(&args);
        let o = run(c, LIMIT);
        let e = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{args:?}: {e}");
        assert!(e.contains(needle), "{args:?}: {e}");
        assert!(!e.contains(".rs:") && !e.contains("Message {"), "{args:?}: Zenoh's source paths or debug format: {e}");
        for f in earlier {
            let kept = std::fs::read_to_string(out.join(f)).unwrap_or_default();
            assert_eq!(kept, "the earlier run's", "{args:?} touched {f}");
        }
    }
}

/// Seeds past what a config file holds (TOML's integers are i64) and merged shards whose flights
/// do not make one sweep are refused by name, exit 2, never a panic.
#[test]
fn seeds_past_a_config_and_mismatched_shards_are_refused_not_a_panic() {
    let max = i64::MAX.to_string();
    let scenario = concat!(env!("CARGO_MANIFEST_DIR"), "/../scenarios/table3_aibc.toml");
    let cases: Vec<Vec<String>> = vec![
        vec![
            "compare".into(),
            "--seeds".into(),
            "2".into(),
            "--set".into(),
            format!("sim.seed={max}"),
            "--out".into(),
            integration::scratch("seeds-compare").display().to_string(),
        ],
        vec!["sim".into(), "--seeds".into(), "2".into(), "--set".into(), format!("sim.seed={max}")],
        vec!["test".into(), scenario.into(), "--seeds".into(), format!("{max}..=9223372036854775808")],
    ];
    for args in cases {
        let mut c = quadstep!();
        c.args(&args).args(["--set", "sim.duration=0.1"]);
        let o = run(c, LIMIT);
        let e = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{args:?}: {e}");
        assert!(e.contains("sim.seed") && e.contains(&max), "{args:?}: {e}");
        assert!(!e.contains("panicked"), "{e}");
    }
    // The one shard of a real sweep of 2 seeds, its seeds made 3: its 2 flights are not 3 seeds'.
    let dir = integration::scratch("merge-mismatch");
    let mut c = quadstep!();
    c.args(["sim", "--controller", "aibc", "--seeds", "2", "--shard", "0/1", "--out"]).arg(&dir);
    c.args(["--set", "sim.duration=0.1"]);
    let o = run(c, LIMIT);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let shard = std::fs::read_dir(&dir).unwrap().map(|e| e.unwrap().path()).find(|p| p.join("shard.json").exists());
    let shard = shard.unwrap_or_else(|| dir.clone());
    let file = shard.join("shard.json");
    let mut v: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&file).unwrap()).unwrap();
    v["seeds"] = 3.into();
    std::fs::write(&file, v.to_string()).unwrap();
    let mut c = quadstep!();
    c.args(["merge"]).arg(&shard);
    let o = run(c, LIMIT);
    let e = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{e}");
    assert!(e.contains("2 flight(s) of 1 controller(s) × 3 seed(s)") && e.contains("not a sweep"), "{e}");
    assert!(!e.contains("panicked"), "{e}");
}

/// Refused by the front door before anything flies, naming the flag (not as a run's failure, nor by a
/// child process as "your controller").
#[test]
fn values_a_run_cannot_take_are_refused_before_it_flies() {
    let scenario = concat!(env!("CARGO_MANIFEST_DIR"), "/../scenarios/table3_aibc.toml");
    let cases: &[(&[&str], &str)] = &[
        (&["soak", "--set", "lockstep.pace=free"], "soak flies at real time only"),
        (&["fly", "--controller-cmd", " "], "an empty command"),
        (&["test", scenario, "--pace", "realtime", "--speed", "100"], "--speed 100: allowed range is 0.05 to 20"),
        (&["fly", "--controller", "betaflight", "--vehicle", "quad", "--lock-wait=-1"], "--lock-wait -1"),
        (&["fly", "--controller", "betaflight", "--vehicle", "quad", "--rc-lost-at=nan"], "--rc-lost-at NaN"),
        (&["conform", "--instance", "bad name"], "allowed are 1–64 characters"),
        (&["config", "--set", "controller.kind=AIBC"], "did you mean `aibc`?"),
        (&["config", "--set", "sim.seed=18446744073709551615"], "whole numbers go up to 9223372036854775807"),
    ];
    for (args, needle) in cases {
        let mut c = quadstep!();
        c.args(*args);
        let o = run(c, LIMIT);
        let e = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{args:?}: {e}");
        assert!(e.contains(needle), "{args:?}: wants `{needle}` in: {e}");
        assert!(!e.contains("your controller refused"), "{args:?}: blamed on the controller: {e}");
    }
}
