//! What a run leaves behind: every file, MCAP channels and counts, .hgrm,
//! PNG/SVG, and replay bit for bit (and a divergence when a sample is altered).

use std::path::Path;
use std::time::Duration;

use integration::{gentle, instance, json, quadstep, run, scratch, serial};

const LIMIT: Duration = Duration::from_secs(180);

fn fly(test: &str, extra: &[&str]) -> std::path::PathBuf {
    let out = scratch(test);
    let mut c = quadstep!();
    c.args(["fly", "--instance", &instance(test), "--out"]).arg(&out).args(gentle()).args(extra);
    // No system fonts reachable: the plots must draw their text with the bundled font.
    c.env("FONTCONFIG_FILE", "/dev/null").env("XDG_DATA_DIRS", "/nonexistent");
    let o = run(c, LIMIT);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    out
}

fn check_png(p: &Path) {
    let b = std::fs::read(p).unwrap();
    assert_eq!(&b[..8], b"\x89PNG\r\n\x1a\n", "{}", p.display());
    assert_eq!(&b[12..16], b"IHDR");
    let w = u32::from_be_bytes(b[16..20].try_into().unwrap());
    let h = u32::from_be_bytes(b[20..24].try_into().unwrap());
    assert_eq!((w, h), (1000, 600), "{}", p.display());
    assert!(b.len() > 5000, "{} suspiciously small", p.display());
}

fn check_svg(p: &Path) {
    let t = std::fs::read_to_string(p).unwrap();
    assert!(t.contains("<svg") && t.trim_end().ends_with("</svg>") && t.contains("<text"), "{}", p.display());
}

#[test]
fn a_run_writes_every_file_and_the_mcap_reads_back() {
    let _g = serial();
    let out = fly("files", &["--pace", "realtime", "--ticks", "1000"]);
    for f in ["config.toml", "report.json", "trace.csv", "trace.mcap", "plant.json", "ctrl.json"] {
        assert!(out.join(f).metadata().map(|m| m.len() > 0).unwrap_or(false), "missing {f}");
    }
    // config.toml is the resolved config, every default written out, and loads back.
    let cfg = common::Config::load(Some(&out.join("config.toml")), &[]).unwrap();
    assert_eq!(cfg.sim.ticks(), 1000);
    assert!(std::fs::read_to_string(out.join("config.toml")).unwrap().contains("[controller.aibc]"));
    for h in ["compute", "round_trip", "one_way", "wake_lateness", "slack"] {
        let t = std::fs::read_to_string(out.join(format!("{h}.hgrm"))).unwrap();
        let rows = bench::outputs::hgrm_points(&t);
        let count = json(&out.join("report.json"))["latency_ns"][h]["count"].as_u64().unwrap();
        // HdrHistogram writes a row per percentile step its values reach: a narrow distribution
        // gives only a few (seen: 3 and 4 rows for `slack`, whose values sit in one bucket when
        // the controller answers at once), so the count of rows proves nothing. What holds for
        // any distribution: rows when there are values, both columns never decreasing.
        assert!(!rows.is_empty() || count == 0, "{h}.hgrm has no rows for {count} values");
        assert!(rows.windows(2).all(|w| w[1].0 >= w[0].0 && w[1].1 >= w[0].1), "{h}.hgrm rows are not monotonic");
        let total = t
            .lines()
            .rev()
            .filter(|l| !l.starts_with('#'))
            .find_map(|l| l.split_whitespace().nth(2)?.parse::<u64>().ok());
        assert_eq!(total, Some(count), "{h}: last TotalCount");
    }
    for stem in [
        "fig5_x",
        "fig6_z",
        "fig7_9_force",
        "fig7_9_torque",
        "fig7_9_rotors",
        "timing_latency",
        "timing_accounting",
        "fig11_virtual",
        "latency_round_trip",
        "latency_wake_lateness",
    ] {
        check_png(&out.join(format!("{stem}.png")));
        check_svg(&out.join(format!("{stem}.svg")));
    }
    let bytes = std::fs::read(out.join("trace.mcap")).unwrap();
    let mut counts = std::collections::BTreeMap::<String, u64>::new();
    let mut spans = Vec::new();
    for m in mcap::MessageStream::new(&bytes).unwrap() {
        let m = m.unwrap();
        let schema = m.channel.schema.as_ref().unwrap();
        // The controller's side and quadstep's own topics in JSON with a JSON schema; the
        // well-known Foxglove ones in protobuf, with the SDK's descriptors.
        if schema.name.starts_with("foxglove.") {
            assert_eq!((m.channel.message_encoding.as_str(), schema.encoding.as_str()), ("protobuf", "protobuf"));
            assert!(!m.data.is_empty() || m.channel.topic == "/events", "{}", m.channel.topic);
        } else {
            assert_eq!((m.channel.message_encoding.as_str(), schema.encoding.as_str()), ("json", "jsonschema"));
            let v: serde_json::Value = serde_json::from_slice(&m.data).unwrap();
            assert!(v["t"].is_f64() || v["t"].is_u64());
            assert_eq!(m.log_time, (v["t"].as_f64().unwrap() * 1e9).round() as u64, "log time = simulated time");
        }
        if m.channel.topic == "/events" {
            spans.push(m.log_time);
        }
        *counts.entry(m.channel.topic.clone()).or_default() += 1;
    }
    let r = json(&out.join("report.json"));
    let on_time = r["on_time"].as_u64().unwrap();
    // A tick the plant skipped (its own stall, bounded lag) published no sample: only its truth.
    let skipped = r["plant"]["skipped_ticks"].as_u64().unwrap();
    assert_eq!(counts["/sample"], 1000 - skipped);
    assert_eq!(counts["/command"], on_time, "one command per tick that had one");
    for topic in ["/truth", "/reference", "/command/applied", "/latency", "/tf", "/scene"] {
        assert_eq!(counts[topic], 1000, "{topic}: one per tick");
    }
    // Each run of misses starts one /log line and ends one more with its /events span.
    let misses = r["deadline_misses"].as_u64().unwrap();
    assert_eq!(misses == 0, !counts.contains_key("/log"), "{counts:?}");
    assert!(spans.len() as u64 <= misses, "{} spans for {misses} misses", spans.len());
}

#[test]
fn replay_reproduces_free_and_realtime_runs_and_reports_an_altered_sample() {
    let _g = serial();
    for pace in ["free", "realtime"] {
        let out = fly(&format!("replay-{pace}"), &["--pace", pace, "--ticks", "1500"]);
        let mut c = quadstep!();
        c.args(["replay"]).arg(&out).arg("--json");
        let o = run(c, LIMIT);
        assert!(o.status.success(), "{pace}: {}", String::from_utf8_lossy(&o.stderr));
        let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
        assert_eq!(v["identical"], true, "{pace}: {v}");
        // Every sample the controller answered (a real-time run may lose some to the VM's hiccups).
        let answered = json(&out.join("ctrl.json"))["answered"].as_u64().unwrap();
        assert_eq!(v["commands"].as_u64().unwrap(), answered);
        assert!(answered > 1400, "{answered}");
        // Alter one recorded sample: replay must name the first divergent tick.
        let path = out.join("ctrl_record.bin");
        let mut recs: Vec<runtime::record::CtrlRecord> = runtime::record::read(&path).unwrap();
        recs[700].sample.state[common::wire::slot::POS] += 1e-3;
        // Under load a real-time controller may lose samples: record 700 is not always tick 700.
        let altered_tick = recs[700].sample.header.tick;
        runtime::record::write(&path, &recs).unwrap();
        let mut c = quadstep!();
        c.args(["replay"]).arg(&out);
        let o = run(c, LIMIT);
        let s = String::from_utf8_lossy(&o.stdout);
        assert_eq!(o.status.code(), Some(1), "{pace}: divergence must fail: {s}");
        assert!(s.contains(&format!("tick {altered_tick} (record 700)")), "{pace}: {s}");
    }
}

#[test]
fn compare_with_three_seeds_prints_the_three_controllers_and_the_paper() {
    let _g = serial();
    let out = scratch("compare");
    let mut c = quadstep!();
    c.args(["compare", "--seeds", "3", "--quiet", "--out"]).arg(&out).args(gentle());
    let o = run(c, LIMIT);
    let s = String::from_utf8_lossy(&o.stdout);
    assert!(o.status.success(), "{}\n{s}", String::from_utf8_lossy(&o.stderr));
    for needle in ["cpid", "ibc", "aibc", "0.0314", "0.0229", "0.0037", "0.0055", "0.0145", "0.0043", "round trip"] {
        assert!(s.contains(needle), "`{needle}` missing in:\n{s}");
    }
    let md = std::fs::read_to_string(out.join("compare.md")).unwrap();
    assert_eq!(
        md.lines().filter(|l| l.starts_with("| aibc") || l.starts_with("| ibc") || l.starts_with("| cpid")).count(),
        3
    );
    for f in ["fig10_force.png", "fig10_force.svg", "fig10_torque.png", "fig10_torque.svg"] {
        assert!(out.join(f).metadata().unwrap().len() > 1000, "{f}");
    }
    for k in ["cpid", "ibc", "aibc"] {
        // Folders are named after the seed inside them: 1, 2, 3 (sim.seed = 1).
        for s in 1..=3 {
            let dir = out.join(format!("{k}-seed{s}"));
            assert!(dir.join("report.json").exists(), "{}", dir.display());
            let cfg = std::fs::read_to_string(dir.join("config.toml")).unwrap();
            assert_eq!(common::config::Config::from_toml_str(&cfg).unwrap().sim.seed, s);
        }
    }
}
