//! One tick of each controller and of the plant allocates nothing: a counting
//! global allocator, counted per thread so that parallel tests do not interfere.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

use common::config::{Config, ControllerKind};
use common::Trajectory;
use ctrl_proc::{AnyController, Controller};
use plant_proc::Plant;

struct Counting;

thread_local! {
    static ALLOCS: Cell<u64> = const { Cell::new(0) };
}

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        let _ = ALLOCS.try_with(|c| c.set(c.get() + 1));
        System.alloc(layout)
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        System.dealloc(ptr, layout)
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        let _ = ALLOCS.try_with(|c| c.set(c.get() + 1));
        System.realloc(ptr, layout, new_size)
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

fn allocs() -> u64 {
    ALLOCS.with(|c| c.get())
}

#[test]
fn counter_sees_an_allocation() {
    // The instrument itself must work, or the test below proves nothing.
    let before = allocs();
    let v: Vec<u8> = Vec::with_capacity(16);
    std::hint::black_box(&v);
    assert!(allocs() > before);
}

/// The paper's settings and every option beyond it: the Kalman observer (with and without its
/// feedforward) and the anti-windup allocation.
fn configs() -> Vec<Config> {
    let sets = [
        &[][..],
        &["controller.observer=kalman"][..],
        &["controller.observer=kalman", "controller.kalman.compensate=true"][..],
        &["actuator.allocation=anti_windup"][..],
        &["controller.observer=kalman", "controller.kalman.compensate=true", "actuator.allocation=anti_windup"][..],
    ];
    sets.iter()
        .map(|s| Config::from_toml_str_with("", &s.iter().map(|x| x.to_string()).collect::<Vec<_>>()).unwrap())
        .collect()
}

#[test]
fn one_tick_of_each_controller_and_of_the_plant_allocates_nothing() {
    for cfg in configs() {
        let traj = Trajectory::from_config(&cfg.trajectory);
        for kind in ControllerKind::ALL {
            let mut ctrl = AnyController::of_kind(&cfg, kind).unwrap();
            let mut plant = Plant::new(&cfg);
            let before = allocs();
            for k in 0..2000u64 {
                let t = k as f64 * cfg.sim.h;
                let y = plant.sample();
                let out = ctrl.update(&y, &traj.at(t));
                plant.step_rotors(t, cfg.sim.h, out.omega1, out.omega2);
            }
            let (obs, alloc) = (cfg.controller.observer.name(), cfg.actuator.allocation.name());
            assert_eq!(allocs() - before, 0, "{kind:?} observer {obs}, allocation {alloc}: the tick allocated");
        }
    }
}
