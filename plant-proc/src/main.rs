//! `plant-proc`: the simulated quadrotor as a process, the clock master of the loop.

use clap::Parser;

#[global_allocator]
static ALLOC: runtime::alloc_count::Counting = runtime::alloc_count::Counting;

#[derive(Parser)]
#[command(name = "plant-proc", version, about = "quadstep plant: clock master of the lockstep loop")]
struct Cli {
    #[command(flatten)]
    args: plant_proc::cli::PlantArgs,
}

fn main() -> std::process::ExitCode {
    let mut args = Cli::parse().args;
    // Run by hand, the plant waits for its controller until it is interrupted (or as long as
    // `--wait-for-controller` says); the launcher's plant role waits lockstep.startup_timeout_ms.
    args.wait_for_controller.get_or_insert(plant_proc::cli::WaitFor::FOREVER);
    plant_proc::cli::main(args)
}
