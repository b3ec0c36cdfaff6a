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
