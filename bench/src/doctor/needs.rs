//! What the configured loop asks of the host (its cores, pinning, real-time steps, waits, budget):
//! what both the checks and the probe of `quadstep doctor` start from.

use common::config::{Config, WaitStrategy};

/// What the configured loop asks of the host.
#[derive(Debug, Clone, PartialEq)]
pub struct LoopNeeds {
    /// The plant's core and the controller's.
    pub cores: [usize; 2],
    /// Pin each side to its core.
    pub pin: bool,
    /// SCHED_FIFO asked for, and its priority.
    pub sched_fifo: Option<i32>,
    /// mlockall asked for.
    pub mlockall: bool,
    /// The PM QoS request asked for (`realtime.cpu_dma_latency`: idle cores poll).
    pub cpu_dma_latency: bool,
    /// A refused real-time step is fatal (`realtime.required`).
    pub required: bool,
    /// The plant's and the controller's wait.
    pub waits: [WaitStrategy; 2],
    /// The deadline budget (µs).
    pub budget_us: u64,
    /// The tick period (ns).
    pub period_ns: u64,
}

impl LoopNeeds {
    /// The loop `cfg` configures, on `cores` when given.
    pub fn of(cfg: &Config, cores: Option<[usize; 2]>) -> Self {
        let r = &cfg.realtime;
        Self {
            cores: cores.unwrap_or([r.plant_core, r.ctrl_core]),
            pin: r.pin,
            sched_fifo: r.sched_fifo.then_some(r.priority),
            mlockall: r.mlockall,
            cpu_dma_latency: r.cpu_dma_latency,
            required: r.required,
            waits: [cfg.lockstep.plant_wait, cfg.lockstep.ctrl_wait],
            budget_us: cfg.lockstep.budget_us,
            period_ns: cfg.lockstep.period_ns(cfg.sim.h),
        }
    }

    /// The loop's distinct cores.
    pub fn distinct_cores(&self) -> Vec<usize> {
        let mut v = self.cores.to_vec();
        v.dedup();
        v
    }
}
