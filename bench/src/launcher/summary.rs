//! The summary a person reads after a flight: the report in words and tables, never Rust's
//! debug format.

use super::*;

fn pct_row(name: &str, p: &Percentiles) -> String {
    let us = |v: u64| v as f64 / 1000.0;
    if p.count == 0 {
        return format!("  {name:<14} (not measured at this pace)\n");
    }
    format!(
        "  {name:<14} {:>9.2} {:>9.2} {:>9.2} {:>9.2} {:>10.2} {:>8}\n",
        us(p.p50),
        us(p.p90),
        us(p.p99),
        us(p.p999),
        us(p.max),
        p.count
    )
}

fn pct_row_of(name: &str, p: &Option<Percentiles>, side: &ProcessReport, who: &str) -> String {
    match p {
        Some(p) => pct_row(name, p),
        None => format!("  {name:<14} (no results: {who} {})\n", side.state()),
    }
}

/// The human summary of a `fly` (a side that died is named, never given numbers).
pub fn summary_text(r: &RunReport) -> String {
    summary_text_of("fly", r)
}

/// [`summary_text`] headed by the command that flew it (`fly`, `soak`).
pub fn summary_text_of(command: &str, r: &RunReport) -> String {
    let controller = if r.controller_cmd.is_some() && !r.controller_named { "your controller" } else { r.controller };
    let mut s =
        format!("quadstep {command}: {controller} | pace {} | wait {} | instance {}\n", r.pace, r.wait, r.instance);
    s.push_str(&flight_line(r));
    if let Some(g) = r.plant.as_ref().and_then(|p| p.ground) {
        s.push_str(&format!(
            "ground: {} touchdown(s), the fastest at {:.2} m/s, the last at {:.2} m/s; {} at the end\n",
            g.touchdowns,
            g.fastest_touchdown_mps,
            g.last_touchdown_mps,
            if g.on_ground_at_end { "on the ground" } else { "in the air" }
        ));
    }
    s.push_str(&ticks_line(r));
    s.push_str(&miss_warning(r));
    match (&r.ctrl, &r.controller_cmd) {
        (None, Some(cmd)) => s.push_str(&format!(
            "controller: your command `{cmd}` (pid {}), {}; it writes no ctrl.json, so compute and one-way latencies \
             are its own to measure\n",
            r.processes.ctrl.pid,
            r.processes.ctrl.state()
        )),
        (None, None) => {
            s.push_str(&format!("ctrl: {}, no results (no compute or one-way latencies)\n", r.processes.ctrl.state()))
        }
        _ => {}
    }
    match (r.ticks_per_s, r.realtime_factor) {
        (Some(t), Some(f)) => {
            s.push_str(&format!("throughput: {t:.0} ticks/s, real-time factor {f:.2}\n"));
        }
        _ => s.push_str("throughput: unknown (the plant left no results)\n"),
    }
    s.push_str(&latency_table(r));
    s.push_str(&realtime_lines(r));
    let kib = |v: Option<u64>| v.map_or("-".to_string(), |k| k.to_string());
    let memory = |peak: Option<u64>, locked: Option<u64>| format!("{} KiB, locked {} KiB", kib(peak), kib(locked));
    s.push_str(&format!(
        "peak RSS: plant {}, ctrl {}\n",
        r.plant.as_ref().map_or("-".to_string(), |p| memory(p.memory.peak_rss_kib, p.memory.locked_kib)),
        r.ctrl.as_ref().map_or("-".to_string(), |c| memory(c.memory.peak_rss_kib, c.memory.locked_kib)),
    ));
    let figures = if r.vehicle == "quad" {
        "trace.mcap, *.hgrm, quad_*.png|svg, latency_*.png|svg"
    } else {
        "trace.mcap, *.hgrm, fig*.png|svg, latency_*.png|svg"
    };
    s.push_str(&format!("outputs: {}/{{report.json, config.toml, trace.csv, {figures}}}\n", r.out.display()));
    if let Some(o) = &r.outputs {
        s.push_str(&outputs_lines(o));
    }
    s
}

/// "flight: …" with the plant's metrics, or why there are none.
fn flight_line(r: &RunReport) -> String {
    let Some(p) = &r.plant else {
        return format!(
            "plant: {}, no results (no flight metrics, no tick accounting, no trace)\n",
            r.processes.plant.state()
        );
    };
    let m = &p.metrics;
    format!(
        "flight: {} ticks, rmse_x {:.5} m, {}rmse_z {:.5} m, saturation share {:.4}, torque roughness {:.1} N·m/s, {} {:.2}°{}\n",
        p.ticks,
        m.rmse_x,
        m.rmse_y.map_or(String::new(), |y| format!("rmse_y {y:.5} m, ")),
        m.rmse_z,
        m.saturation_share,
        m.torque_roughness,
        if m.rmse_y.is_some() { "max tilt" } else { "max |θ|" },
        m.max_abs_theta_deg,
        match m.diverged {
            Some(d) => format!(", DIVERGED ({d}) at tick {}", m.diverged_at_tick.unwrap_or(0)),
            None => String::new(),
        }
    )
}

/// A warning when more than 1 % of the ticks missed their deadline, with what the report knows
/// of why; empty otherwise.
pub fn miss_warning(r: &RunReport) -> String {
    let Some(p) = &r.plant else { return String::new() };
    if p.ticks == 0 || p.deadline_misses * 100 <= p.ticks {
        return String::new();
    }
    let mut why = Vec::new();
    for (side, g) in [("plant", &r.realtime.plant), ("controller", &r.realtime.ctrl)] {
        if let Some(g) = g {
            if !g.sched_fifo {
                why.push(format!("the {side} ran without SCHED_FIFO"));
            }
            if g.core.is_some() && !g.pinned {
                why.push(format!("the {side} was not pinned"));
            }
        }
    }
    if p.failsafe_entries > 0 {
        why.push(format!("failsafe was entered {} time(s): the controller was late or gone", p.failsafe_entries));
    }
    if why.is_empty() {
        why.push("nothing in the set-up explains it: this host's wake-ups (run `quadstep doctor`)".to_string());
    }
    format!(
        "WARNING: {} of {} ticks ({:.1} %) missed their deadline; {}\n",
        p.deadline_misses,
        p.ticks,
        p.deadline_misses as f64 * 100.0 / p.ticks as f64,
        why.join("; ")
    )
}

/// "exit 0", or "killed by a signal" when there is no exit code.
fn exit_words(code: Option<i32>) -> String {
    code.map_or("killed by a signal".to_string(), |c| format!("exit {c}"))
}

/// "ticks: …": the plant's tick accounting and how both ended.
fn ticks_line(r: &RunReport) -> String {
    let ctrl_end = match &r.ctrl {
        Some(c) => format!("{} ({})", c.ending, exit_words(r.ctrl_exit)),
        None if r.controller_cmd.is_some() => format!("your command, {}", r.processes.ctrl.state()),
        None => format!("{}, no results", r.processes.ctrl.state()),
    };
    match &r.plant {
        Some(p) => format!(
            "ticks: {} on time + {} missed = {}; stale commands {}; rejected {}\nending: plant: {} ({}); controller: {}\n",
            p.on_time,
            p.deadline_misses,
            p.on_time + p.deadline_misses,
            p.stale_commands,
            p.rejected,
            p.ending,
            exit_words(r.plant_exit),
            ctrl_end
        ) + &dropped_line(p.records_dropped, r.ctrl.as_ref().map_or(0, |c| c.records_dropped)),
        None => format!("ticks: unknown (the plant left no results)\nending: controller: {ctrl_end}\n"),
    }
}

/// "records: …" when a record writer fell so far behind at real time that ticks were flown
/// unrecorded, naming each side's count (nothing otherwise).
fn dropped_line(plant: u64, ctrl: u64) -> String {
    let mut said = Vec::new();
    if plant > 0 {
        said.push(format!("{plant} ticks flown but not in plant_record.bin or trace.csv"));
    }
    if ctrl > 0 {
        said.push(format!("{ctrl} answers not in ctrl_record.bin (so `quadstep replay` diverges there)"));
    }
    if said.is_empty() {
        return String::new();
    }
    format!("records: {} (the record writer fell a ring behind)\n", said.join("; "))
}

/// The latency table, each row from the process that measured it.
fn latency_table(r: &RunReport) -> String {
    let (pp, cp) = (&r.processes.plant, &r.processes.ctrl);
    let l = &r.latency_ns;
    let mut s = String::from("latency [µs]         p50       p90       p99     p99.9        max    count\n");
    s.push_str(&pct_row_of("compute", &l.compute, cp, "ctrl"));
    s.push_str(&pct_row_of("round_trip", &l.round_trip, pp, "plant"));
    s.push_str(&pct_row_of("one_way", &l.one_way, cp, "ctrl"));
    s.push_str(&pct_row_of("wake_lateness", &l.wake_lateness, pp, "plant"));
    s.push_str(&pct_row_of("slack", &l.slack, pp, "plant"));
    if r.flight_stack_ns.is_some() {
        // Betaflight's: the plant's Sample published → the firmware's motor packet at the adapter.
        s.push_str(&pct_row_of("flight_stack", &r.flight_stack_ns, cp, "ctrl"));
    }
    s
}

/// "real-time plant: …" and "real-time ctrl: …".
fn realtime_lines(r: &RunReport) -> String {
    let g = |x: &Option<Granted>, side: &ProcessReport| match x {
        Some(x) => {
            let yes = |asked: bool, b: bool| match (asked, b) {
                (_, true) => "granted",
                (true, false) => "refused",
                (false, false) => "off",
            };
            format!(
                "{}, SCHED_FIFO {}, mlockall {}, timer slack {}, {}",
                match (x.core, x.pinned) {
                    (Some(c), true) => format!("pinned to core {c}"),
                    (Some(c), false) => format!("pinning to core {c} refused"),
                    (None, _) => "not pinned".to_string(),
                },
                yes(x.sched_fifo_asked, x.sched_fifo),
                yes(x.mlockall_asked, x.mlockall),
                yes(true, x.timer_slack),
                // A fact either way (asked and refused, or not asked: `realtime.cpu_dma_latency`).
                if x.cpu_dma_latency { "idle cores poll (cpu_dma_latency 0)" } else { "idle cores may halt" }
            )
        }
        None => format!("unknown ({}, no results)", side.state()),
    };
    format!(
        "real-time plant:      {}\nreal-time controller: {}\n",
        g(&r.realtime.plant, &r.processes.plant),
        g(&r.realtime.ctrl, &r.processes.ctrl)
    )
}

/// The outputs skipped or failed, grouped by reason, and the stand-in MCAP when one was written.
fn outputs_lines(o: &RunOutputs) -> String {
    let mut s = String::new();
    for (label, list) in [("skipped", &o.skipped), ("failed", &o.failed)] {
        if !list.is_empty() {
            // One group per reason, in order: "fig5_x, fig6_z (needs the true flight: …)".
            let mut groups: Vec<(&str, Vec<&str>)> = Vec::new();
            for x in list {
                match groups.iter_mut().find(|(r, _)| *r == x.reason) {
                    Some((_, w)) => w.push(&x.what),
                    None => groups.push((&x.reason, vec![&x.what])),
                }
            }
            let items: Vec<String> = groups.iter().map(|(r, w)| format!("{} ({r})", w.join(", "))).collect();
            s.push_str(&format!("{label}: {}\n", items.join("; ")));
        }
    }
    if o.written.iter().any(|f| f == crate::outputs::CTRL_VIEW_MCAP) {
        s.push_str(&format!(
            "written instead: {} (the controller's /sample and /command; no /truth)\n",
            crate::outputs::CTRL_VIEW_MCAP
        ));
    }
    s
}
