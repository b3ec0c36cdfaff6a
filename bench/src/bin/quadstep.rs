//! `quadstep`: the front door (see `bench::cli`).

#[global_allocator]
static ALLOC: runtime::alloc_count::Counting = runtime::alloc_count::Counting;

fn main() -> std::process::ExitCode {
    bench::cli::main()
}
