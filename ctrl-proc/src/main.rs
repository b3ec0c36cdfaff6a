//! `ctrl-proc`: the controller as a process; answers each sample with a rotor command.

use clap::Parser;

#[global_allocator]
static ALLOC: runtime::alloc_count::Counting = runtime::alloc_count::Counting;

#[derive(Parser)]
#[command(name = "ctrl-proc", version, about = "quadstep controller: answers samples with rotor commands")]
struct Cli {
    #[command(flatten)]
    args: ctrl_proc::cli::CtrlArgs,
}

fn main() -> std::process::ExitCode {
    ctrl_proc::cli::main(Cli::parse().args)
}
