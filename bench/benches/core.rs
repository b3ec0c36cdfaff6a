//! Benchmarks of the core: one update of each controller and one RK4 step.
//!
//! `cargo bench -p bench --bench core`. Each sample times a batch of 64 calls on
//! a real flight's states and divides by 64 (CLOCK_MONOTONIC reads cost ~20 ns,
//! too much to time one ~100 ns call alone); 20 000 batches give the median and
//! the p99 of the per-call time.

use common::config::{Config, ControllerKind};
use common::Trajectory;
use ctrl_proc::{AnyController, Controller};
use plant_proc::Plant;
use runtime::realtime::now_ns;

const BATCH: usize = 64;
const BATCHES: usize = 20_000;

fn pct(v: &mut [f64], p: f64) -> f64 {
    v.sort_by(f64::total_cmp);
    v[((v.len() - 1) as f64 * p) as usize]
}

fn main() {
    let cfg = Config::default();
    let traj = Trajectory::from_config(&cfg.trajectory);
    // Record a flight's samples so every controller sees realistic inputs.
    let mut plant = Plant::new(&cfg);
    let mut aibc = AnyController::of_kind(&cfg, ControllerKind::Aibc).unwrap();
    let n = cfg.sim.ticks() as usize;
    let mut samples = Vec::with_capacity(n);
    let mut commands = Vec::with_capacity(n);
    for k in 0..n {
        let t = k as f64 * cfg.sim.h;
        let y = plant.sample();
        let out = aibc.update(&y, &traj.at(t));
        samples.push((t, y, traj.at(t), *plant.state()));
        commands.push(plant.actuator().wrench(out.omega1, out.omega2));
        plant.step(t, cfg.sim.h, commands[k]);
    }
    println!("{:<18} {:>10} {:>10}", "ns per call", "p50", "p99");
    for kind in ControllerKind::ALL {
        let mut c = AnyController::of_kind(&cfg, kind).unwrap();
        let mut per_call = Vec::with_capacity(BATCHES);
        let mut i = 0;
        for _ in 0..BATCHES {
            let t0 = now_ns();
            for _ in 0..BATCH {
                let (_, y, r, _) = &samples[i % n];
                std::hint::black_box(c.update(std::hint::black_box(y), r));
                i += 1;
            }
            per_call.push((now_ns() - t0) as f64 / BATCH as f64);
        }
        let p50 = pct(&mut per_call, 0.5);
        let p99 = pct(&mut per_call, 0.99);
        println!("{:<18} {:>10.1} {:>10.1}", format!("{}_update", kind.name()), p50, p99);
    }
    let mut p = Plant::new(&cfg);
    let mut per_call = Vec::with_capacity(BATCHES);
    let mut i = 0;
    for _ in 0..BATCHES {
        let t0 = now_ns();
        for _ in 0..BATCH {
            let (t, _, _, s) = &samples[i % n];
            p.set_state(*s);
            p.step(*t, cfg.sim.h, std::hint::black_box(commands[i % n]));
            std::hint::black_box(p.state());
            i += 1;
        }
        per_call.push((now_ns() - t0) as f64 / BATCH as f64);
    }
    let p50 = pct(&mut per_call, 0.5);
    let p99 = pct(&mut per_call, 0.99);
    println!("{:<18} {:>10.1} {:>10.1}", "rk4_step", p50, p99);
}
