//! `quadstep soak` as a test: a minute at real-time pace, every tick accounted for and the
//! resident set flat. Asserts accounting and memory, never timing: on a loaded machine ticks
//! are missed, and a missed tick is still a tick accounted for.

use std::time::Duration;

use integration::{gentle, json, quadstep, run, scratch, serial};

#[test]
fn a_minute_at_real_time_pace_accounts_for_every_tick_with_a_flat_resident_set() {
    let _g = serial();
    let out = scratch("soak");
    let mut c = quadstep!();
    c.args(["soak", "--duration", "60", "--every", "10", "--out"]).arg(&out).args(gentle());
    let o = run(c, Duration::from_secs(600));
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(o.status.success(), "{stdout}\n{}", String::from_utf8_lossy(&o.stderr));
    let r = json(&out.join("report.json"));
    let n = |k: &str| r[k].as_u64().unwrap();
    assert_eq!(r["plant"]["ending"], "completed", "{r}");
    assert_eq!(n("ticks"), 60_001);
    assert_eq!(n("on_time") + n("deadline_misses"), 60_001, "every tick accounted for");
    assert_eq!(r["plant"]["ticks"], 60_001);
    // Records stop at 10 s; the rest of the minute is accounted, not recorded.
    let rows = std::fs::read_to_string(out.join("trace.csv")).unwrap().lines().count() - 1;
    assert_eq!(rows, 10_000);
    // Status lines every 10 s; RSS from the 20 s line on may not grow (buffers are preallocated,
    // records pre-faulted): a leak of one allocation per tick would be ≥ 40 000 allocations here.
    let status = r["status"].as_array().unwrap();
    assert!(status.len() >= 4, "status lines: {status:?}");
    for who in ["rss_plant_kib", "rss_ctrl_kib"] {
        let v: Vec<u64> = status.iter().filter_map(|s| s[who].as_u64()).collect();
        assert!(v.len() >= 4, "{who}: {v:?}");
        let (base, last) = (v[1], *v.last().unwrap());
        assert!(last <= base + 512, "{who} grew from {base} to {last} KiB: {v:?}");
    }
    assert!(stdout.contains("soak: RSS change"), "{stdout}");
}
