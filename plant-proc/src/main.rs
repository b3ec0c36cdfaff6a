//! `plant-proc`: the simulated quadrotor as a process, the clock master of the loop.

use clap::Parser;

#[global_allocator]
static ALLOC: common::alloc_count::Counting = common::alloc_count::Counting;

#[derive(Parser)]
#[command(name = "plant-proc", version, about = "quadstep plant: clock master of the lockstep loop")]
struct Cli {
    #[command(flatten)]
    args: plant_proc::cli::PlantArgs,
}

fn main() -> std::process::ExitCode {
    plant_proc::cli::main(Cli::parse().args)
}
