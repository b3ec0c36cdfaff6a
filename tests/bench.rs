//! `quadstep bench` end to end on a short run: every variant reported, counts match the
//! ticks asked for, bench.json and every .hgrm parse. No timing assertions.

use std::path::Path;
use std::time::Duration;

use integration::{json, quadstep, run, scratch, serial};

const LIMIT: Duration = Duration::from_secs(240);
const TICKS: u64 = 300;

const VARIANTS: [&str; 22] = [
    "shm_limit",
    "iceoryx2_pingpong",
    "lockstep_spin",
    "lockstep_spin_quad",
    "lockstep_block",
    "lockstep_uds",
    "lockstep_udp",
    "lockstep_zenoh",
    "lockstep_zenoh_lowlatency",
    "realtime_plant_wake",
    "realtime_round_trip",
    "realtime_halt_plant_wake",
    "realtime_halt_round_trip",
    "realtime_cyclic_wake",
    "realtime_cyclic_spin_wake",
    "realtime_block_plant_wake",
    "realtime_block_round_trip",
    "realtime_load_cyclic_wake",
    "realtime_load_plant_wake",
    "realtime_load_round_trip",
    "realtime_zenoh_round_trip",
    "realtime_zenoh_netns_round_trip",
];

/// Rows of numbers of an .hgrm file; returns the last row's TotalCount.
fn hgrm_total(path: &Path) -> u64 {
    let t = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let mut lines = t.lines();
    assert!(lines.next().unwrap().contains("TotalCount"), "{}: header", path.display());
    let rows: Vec<Vec<f64>> = lines
        .filter(|l| !l.trim().is_empty())
        .take_while(|l| !l.starts_with('#'))
        .map(|l| {
            l.split_whitespace()
                .map(|x| x.parse().unwrap_or_else(|_| panic!("{}: `{l}` is not numbers", path.display())))
                .collect()
        })
        .collect();
    assert!(!rows.is_empty(), "{}: no rows", path.display());
    assert!(rows.iter().all(|r| r.len() >= 3), "{}: short row", path.display());
    assert!(t.contains("#[Max"), "{}: footer", path.display());
    rows.last().unwrap()[2] as u64
}

#[test]
fn bench_reports_every_variant_with_counts_and_parseable_histograms() {
    let _g = serial();
    let out = scratch("bench");
    let mut c = quadstep!();
    // Two rounds: the median of an even count (the mean of the middle two) and the round files.
    c.args(["bench", "--ticks", &TICKS.to_string(), "--rounds", "2", "--json", "--out"]).arg(&out);
    let o = run(c, LIMIT);
    assert!(o.status.success(), "stderr: {}", String::from_utf8_lossy(&o.stderr));
    let printed: serde_json::Value = serde_json::from_slice(&o.stdout).expect("--json prints bench.json");
    let r = json(&out.join("bench.json"));
    assert_eq!(printed, r, "--json prints what bench.json holds");
    let host = &r["host"];
    assert!(host["kernel"]["release"].is_string() && host["kernel"]["preemption"]["model"].is_string(), "{host}");
    assert!(!host["cores"]["online"].as_array().unwrap().is_empty(), "{host}");

    let rt_ticks = r["realtime_ticks"].as_u64().unwrap();
    assert_eq!(rt_ticks, TICKS.min(5000));
    let variants = r["variants"].as_array().unwrap();
    let names: Vec<&str> = variants.iter().map(|v| v["name"].as_str().unwrap()).collect();
    // The two-namespace flight needs CAP_NET_ADMIN and `ip`: where they are missing it is skipped
    // with the reason kept, never silently.
    let netns_skipped = r["realtime_zenoh_netns_skipped"].as_str();
    let want: Vec<&str> = VARIANTS
        .iter()
        .copied()
        .filter(|v| netns_skipped.is_none() || *v != "realtime_zenoh_netns_round_trip")
        .collect();
    assert_eq!(names, want, "skipped: {netns_skipped:?}");
    if let Some(why) = netns_skipped {
        assert!(
            why.starts_with("ip ") || why.starts_with("the flight in the namespace failed"),
            "the reason is ip's own words or the flight's: {why}"
        );
    }
    for v in variants {
        let name = v["name"].as_str().unwrap();
        let count = v["count"].as_u64().unwrap();
        assert!(count > 0, "{name}: empty");
        for k in ["p50_ns", "p90_ns", "p99_ns", "p999_ns", "max_ns"] {
            assert!(v[k].is_u64(), "{name}.{k}");
        }
        let p = |k: &str| v[k].as_u64().unwrap();
        assert!(p("p50_ns") <= p("p90_ns") && p("p90_ns") <= p("p99_ns") && p("p99_ns") <= p("p999_ns"), "{name}");
        assert!(p("p999_ns") <= p("max_ns"), "{name}");
        let expected = match name {
            "realtime_cyclic_wake" | "realtime_cyclic_spin_wake" | "realtime_load_cyclic_wake" => Some(rt_ticks),
            // A flight's wake-ups: the ticks not skipped; its round trips: the ticks on time.
            n if n.starts_with("realtime_") => None,
            _ => Some(TICKS),
        };
        if let Some(n) = expected {
            assert_eq!(count, n, "{name}: count");
        } else {
            assert!(count <= rt_ticks, "{name}: {count} > {rt_ticks}");
        }
        // The histogram beside the medians is one round's: its count is that round's.
        let rounds = r["each_round"].as_array().unwrap();
        let of_rounds: Vec<u64> = rounds
            .iter()
            .map(|round| {
                round["variants"].as_array().unwrap().iter().find(|x| x["name"] == name).unwrap()["count"]
                    .as_u64()
                    .unwrap()
            })
            .collect();
        assert!(of_rounds.contains(&hgrm_total(&out.join(format!("{name}.hgrm")))), "{name}.hgrm: {of_rounds:?}");
        for (k, n) in of_rounds.iter().enumerate() {
            let file = out.join(format!("round-{}", k + 1)).join(format!("{name}.hgrm"));
            assert_eq!(hgrm_total(&file), *n, "{}: last TotalCount", file.display());
        }
        // Each median lies within its rounds' min–max.
        let i = names.iter().position(|n| *n == name).unwrap();
        for k in ["p50_ns", "p99_ns", "count"] {
            let spread = &r["min_max"]["variants"][i][k];
            let (lo, hi) = (spread[0].as_u64().unwrap(), spread[1].as_u64().unwrap());
            assert!(lo <= v[k].as_u64().unwrap() && v[k].as_u64().unwrap() <= hi, "{name}.{k}: {spread}");
        }
        for k in ["p50_vs_shm_limit", "p99_vs_shm_limit", "p50_vs_lockstep_spin", "p99_vs_lockstep_spin"] {
            assert!(v[k].is_number(), "{name}.{k}");
        }
    }
    // The measuring loops of our own variants allocate nothing; iceoryx2 0.10 at most one per loan.
    let allocs = |n: &str| variants.iter().find(|v| v["name"] == n).unwrap()["allocations_in_loop"].as_u64().unwrap();
    for n in ["shm_limit", "lockstep_uds", "lockstep_udp", "realtime_cyclic_wake", "realtime_cyclic_spin_wake"] {
        assert_eq!(allocs(n), 0, "{n}: allocations in the loop");
    }
    assert!(allocs("iceoryx2_pingpong") <= TICKS, "one allocation per loan at most");
    // The per-call figures of both vehicles' cores are there and ordered.
    for k in ["aibc_update_ns", "rk4_step_ns", "aibc6_update_ns", "quad_rk4_step_ns"] {
        let c = &r[k];
        let p = |q: &str| c[q].as_u64().unwrap_or_else(|| panic!("{k}.{q}: {c}"));
        assert!(p("p50") > 0 && p("p50") <= p("p99") && p("p99") <= p("p999"), "{k}: {c}");
    }
    // The AIBC update one call at a time at each pace, and the controller's compute of two flights.
    for pace in ["back_to_back", "paced_spin", "paced_sleep", "paced_warm"] {
        let c = &r["aibc_update_paced_ns"][pace];
        let p = |q: &str| c[q].as_u64().unwrap_or_else(|| panic!("{pace}.{q}: {c}"));
        assert!(p("p50") > 0 && p("p50") <= p("p99") && p("p99") <= p("p999"), "{pace}: {c}");
    }
    for flight in ["free_spin", "realtime", "realtime_halt"] {
        assert!(
            r["ctrl_compute_p50_ns"][flight].as_u64().is_some_and(|v| v > 0),
            "{flight}: {}",
            r["ctrl_compute_p50_ns"]
        );
    }
    assert_eq!(r["rounds"], 2);
    let rounds = r["each_round"].as_array().unwrap();
    assert_eq!(rounds.len(), 2);
    for round in rounds {
        // Accounting holds within a round (medians of two sums need not add up).
        let rt_round_trip =
            round["variants"].as_array().unwrap().iter().find(|v| v["name"] == "realtime_round_trip").unwrap();
        let misses = round["realtime_deadline_misses"].as_u64().unwrap();
        assert_eq!(rt_round_trip["count"].as_u64().unwrap() + misses, rt_ticks, "on time + missed = real-time ticks");
        let zenoh =
            round["variants"].as_array().unwrap().iter().find(|v| v["name"] == "realtime_zenoh_round_trip").unwrap();
        let misses = round["realtime_zenoh_deadline_misses"].as_u64().unwrap();
        assert_eq!(zenoh["count"].as_u64().unwrap() + misses, rt_ticks, "over Zenoh too");
        if netns_skipped.is_none() {
            let netns = round["variants"]
                .as_array()
                .unwrap()
                .iter()
                .find(|v| v["name"] == "realtime_zenoh_netns_round_trip")
                .unwrap();
            let misses = round["realtime_zenoh_netns_deadline_misses"].as_u64().unwrap();
            assert_eq!(netns["count"].as_u64().unwrap() + misses, rt_ticks, "over two namespaces too");
        }
        for side in ["plant", "ctrl"] {
            let kib = round["peak_rss_realtime_kib"][side].as_u64();
            assert!(kib.is_some_and(|k| k > 0), "peak_rss_realtime_kib.{side}: {kib:?}");
        }
        assert_eq!(round["host"]["kernel"], r["host"]["kernel"], "one host");
        for side in ["plant", "ctrl"] {
            // The real set-up (mlockall with MCL_ONFAULT): the spinning loops took no page fault.
            assert_eq!(round["page_faults_in_loop"][side], 0, "page_faults_in_loop.{side}");
        }
    }
    for (flight, shares) in r["cpu_share"].as_object().unwrap() {
        let s: Vec<f64> = shares.as_array().unwrap().iter().map(|x| x.as_f64().unwrap()).collect();
        assert!(s.len() == 2 && s.iter().all(|x| (0.0..=1.05).contains(x)), "cpu_share.{flight}: {s:?}");
    }
    let load = &r["realtime_load"];
    assert_eq!(load["ticks"].as_u64().unwrap(), rt_ticks, "the loaded flight runs every tick");
    assert!(load["skipped_ticks"].as_u64().unwrap() <= load["deadline_misses"].as_u64().unwrap());

    for k in ["in_process", "iceoryx2_spin", "iceoryx2_block", "uds"] {
        assert!(r["throughput_ticks_per_s"][k].as_f64().unwrap() > 0.0, "throughput.{k}");
    }
    for c in ["aibc_update_ns", "rk4_step_ns"] {
        for k in ["p50", "p99", "p999"] {
            assert!(r[c][k].as_u64().unwrap() > 0, "{c}.{k}");
        }
    }
    for side in ["plant", "ctrl"] {
        assert!(r["peak_rss_kib"][side].as_u64().unwrap() > 0, "peak_rss_kib.{side}");
        assert!(r["peak_rss_lock_all_kib"][side].as_u64().unwrap() > 0, "peak_rss_lock_all_kib.{side}");
        assert!(r["page_faults_in_loop"][side].is_u64(), "page_faults_in_loop.{side}");
    }
    assert!(!r["targets"].as_array().unwrap().is_empty());
}

#[test]
fn bench_refuses_zero_ticks() {
    let mut c = quadstep!();
    c.args(["bench", "--ticks", "0", "--out"]).arg(scratch("bench0"));
    let o = run(c, Duration::from_secs(30));
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("--ticks 0"));
    let mut c = quadstep!();
    c.args(["bench", "--rounds", "0", "--out"]).arg(scratch("bench0"));
    let o = run(c, Duration::from_secs(30));
    assert_eq!(o.status.code(), Some(2));
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(e.contains("--rounds 0") && e.contains("1 to 50"), "{e}");
}
