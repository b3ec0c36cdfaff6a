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

/// The 6-DoF quad's tick, law and plant: AIBC-6 and CPID-6 (their jets, allocation), the rigid
/// body's RK4 and its sensor, over a disturbed, noisy helix.
#[test]
fn a_tick_of_the_quad_and_its_laws_allocates_nothing() {
    use common::quad::QuadTrajectory;
    use ctrl_proc::quad::aibc::{Aibc6, Aibc6Config};
    use ctrl_proc::quad::cpid::{Cpid6, Cpid6Config};
    use ctrl_proc::quad::QuadController;
    use vehicles::quad::{Quad, QuadDisturbance};
    let tr = QuadTrajectory::Helix { start: [0.0, 0.0, 1.0], radius: 1.0, omega: 0.5, climb: 0.1, psi: 0.3 };
    let mut laws: [Box<dyn QuadController>; 2] =
        [Box::new(Aibc6::new(Aibc6Config::default()).unwrap()), Box::new(Cpid6::new(Cpid6Config::default()).unwrap())];
    for law in laws.iter_mut() {
        let p = vehicles::quad::QuadParams::default();
        let mut quad = Quad::new(p, QuadDisturbance::default(), &common::config::NoiseConfig::default(), 4).unwrap();
        quad.set(vehicles::quad::QuadState { p: [0.0, 0.0, 1.0], ..Default::default() }, [p.hover_speed(); 4]);
        let before = allocs();
        for k in 0..2000 {
            let t = k as f64 * 1e-3;
            let y = quad.sample();
            let out = law.update(&y, &tr.at(t));
            quad.step_rotors(t, 1e-3, out.omega);
        }
        assert_eq!(allocs() - before, 0, "{}: the quad's tick allocated", law.name());
    }
}
