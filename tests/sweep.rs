//! Sweeps: `sim --jobs J` and `sim --shard i/n` + `quadstep merge` give exactly the single run's
//! table (JSON compared as text: every float bit for bit), and bad sweep arguments are refused.

use std::time::Duration;

use integration::{quadstep, run, scratch, serial};

const LIMIT: Duration = Duration::from_secs(300);
const SWEEP: [&str; 8] = ["sim", "--controller", "all", "--seeds", "4", "--set", "sim.duration=1.0", "--json"];

fn stdout_of(args: &[&str]) -> String {
    let mut c = quadstep!();
    c.args(args);
    let o = run(c, LIMIT);
    assert!(o.status.success(), "{args:?}: {}", String::from_utf8_lossy(&o.stderr));
    String::from_utf8(o.stdout).unwrap()
}

#[test]
fn merged_shards_and_parallel_jobs_equal_the_single_run_exactly() {
    let _g = serial();
    let single = stdout_of(&SWEEP);
    assert!(single.contains("\"per_seed\""), "{single}");
    let parallel = stdout_of(&[&SWEEP[..], &["--jobs", "2"]].concat());
    assert_eq!(parallel, single, "--jobs 2 differs from the single run");
    let dirs: Vec<String> = (0..3).map(|i| scratch(&format!("shard{i}")).display().to_string()).collect();
    for (i, d) in dirs.iter().enumerate() {
        let shard = format!("{i}/3");
        let mut c = quadstep!();
        c.args(&SWEEP[..7]).args(["--shard", &shard, "--out", d, "--jobs", "2"]);
        let o = run(c, LIMIT);
        assert!(o.status.success(), "shard {shard}: {}", String::from_utf8_lossy(&o.stderr));
    }
    // Given in another order than their indices: merge sorts by flight, not by argument.
    let merged = stdout_of(&["merge", "--json", &dirs[2], &dirs[0], &dirs[1]]);
    assert_eq!(merged, single, "merged shards differ from the single run");
    // The table too (not only the JSON).
    let table = stdout_of(&SWEEP[..7]);
    assert_eq!(stdout_of(&["merge", &dirs[1], &dirs[2], &dirs[0]]), table);
    // A missing shard is refused by name.
    let mut c = quadstep!();
    c.args(["merge", &dirs[0], &dirs[2]]);
    let o = run(c, LIMIT);
    assert_eq!(o.status.code(), Some(runtime::outcome::EXIT_CONFIG as i32), "a bad argument of merge");
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(e.contains("missing 1/3"), "{e}");
}

#[test]
fn bad_sweep_arguments_name_the_flag_and_the_range() {
    for (args, flag) in [
        (&["sim", "--jobs", "0"][..], "--jobs 0: allowed range is 1 to 256"),
        (&["sim", "--shard", "3/3", "--out", "/tmp"][..], "--shard 3/3: expected i/n"),
        (&["sim", "--shard", "x", "--out", "/tmp"][..], "--shard x: expected i/n"),
    ] {
        let mut c = quadstep!();
        c.args(args);
        let o = run(c, LIMIT);
        assert_eq!(o.status.code(), Some(runtime::outcome::EXIT_CONFIG as i32), "{args:?}");
        let e = String::from_utf8_lossy(&o.stderr);
        assert!(e.contains(flag), "{args:?}: {e}");
    }
}
