//! `quadstep`: the front door (see `bench::cli`).

#[global_allocator]
static ALLOC: common::alloc_count::Counting = common::alloc_count::Counting;

fn main() -> std::process::ExitCode {
    bench::cli::main()
}
