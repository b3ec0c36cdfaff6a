//! The `quadstep` front door built inside the test package, so that the process
//! tests get its path from Cargo (`CARGO_BIN_EXE_quadstep-under-test`).

#[global_allocator]
static ALLOC: runtime::alloc_count::Counting = runtime::alloc_count::Counting;

fn main() -> std::process::ExitCode {
    bench::cli::main()
}
