//! `iceoryx2_pingpong`: the bare transport of the lockstep loop — `Sample` out, `Command`
//! back over `transports::iox` (publish + notify, busy-polled `try_receive`), against an
//! echo that answers every sample with a command of the same tick and does nothing else.

use std::time::Duration;

use anyhow::{bail, Result};
use clap::Args;
use common::wire::{Command, Header, Sample, FLAG_STOP};
use runtime::histogram::LatencyHistogram;
use runtime::realtime::now_ns;
use transports::iox::{CtrlLink, PlantLink, VERSION};

use super::child::{arg, Helper};

const STALL_NS: u64 = 10_000_000_000;
const HANDSHAKE: Duration = Duration::from_secs(10);

/// Arguments of the hidden `iox-echo` role.
#[derive(Debug, Clone, Args)]
pub struct IoxEchoArgs {
    /// iceoryx2 instance.
    #[arg(long)]
    pub instance: String,
    /// Core to pin to.
    #[arg(long, default_value_t = 1)]
    pub core: usize,
}

/// The echo side: answers each sample with `Command{tick}` until a stop sample.
pub fn echo_main(a: &IoxEchoArgs) -> Result<()> {
    runtime::signals::install();
    let _ = runtime::realtime::setup(&super::free_realtime(), a.core);
    let mut link = CtrlLink::connect_ctrl(&a.instance, VERSION, HANDSHAKE, &|| runtime::signals::received().is_some())?;
    let mut since = now_ns();
    let mut idle = 0u32;
    loop {
        match link.try_receive()? {
            Some(s) => {
                if s.header.flags & FLAG_STOP != 0 {
                    return Ok(());
                }
                link.send(Command { header: Header::new(s.header.tick, 0, now_ns()), ..Default::default() })?;
                since = now_ns();
            }
            None => {
                idle = idle.wrapping_add(1);
                if idle.is_multiple_of(4096) && now_ns() - since > STALL_NS {
                    bail!("iox-echo: no sample for {} s", STALL_NS / 1_000_000_000);
                }
                std::hint::spin_loop();
            }
        }
    }
}

/// Runs `ticks` ping-pongs against an `iox-echo` helper on core 1; returns the round trips
/// and the allocations of this side's loop from tick 100 on (iceoryx2 0.10 makes one per loan).
pub fn run(ticks: u64) -> Result<(LatencyHistogram, u64)> {
    let instance = format!("{}-iox", transports::iox::fresh_instance());
    let mut helper = Helper::spawn("iox-echo", &[arg("--instance"), arg(&instance), arg("--core"), arg("1")])?;
    let mut link =
        PlantLink::connect_plant(&instance, VERSION, &common::Config::default().vehicle_info(), HANDSHAKE, &|| {
            runtime::signals::received().is_some()
        })?;
    let mut rtt = LatencyHistogram::new();
    let state = common::State::default();
    let mut mark = runtime::alloc_count::allocations();
    for k in 0..ticks {
        // Counted from tick 100 on, as the lockstep plant does: the first sends set up connections.
        if k == 100.min(ticks - 1) {
            mark = runtime::alloc_count::allocations();
        }
        let sent = now_ns();
        link.send(Sample::of(Header::new(k, 0, sent), &state))?;
        let mut spins = 0u32;
        loop {
            match link.try_receive()? {
                Some(c) if c.header.tick == k => break,
                Some(c) if c.header.tick < k => {}
                Some(c) => bail!("iceoryx2_pingpong: answer for tick {} to tick {k}", c.header.tick),
                None => {
                    spins = spins.wrapping_add(1);
                    if spins.is_multiple_of(4096) && (now_ns() - sent > STALL_NS || helper.exited()) {
                        bail!("iceoryx2_pingpong: no answer to tick {k} (the echo exited or stalled)");
                    }
                    std::hint::spin_loop();
                }
            }
        }
        rtt.record(now_ns() - sent);
    }
    let allocs = runtime::alloc_count::allocations() - mark;
    link.send(Sample::of(Header::new(ticks, FLAG_STOP, now_ns()), &state))?;
    helper.wait(Duration::from_secs(10))?;
    Ok((rtt, allocs))
}
