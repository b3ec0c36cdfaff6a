//! The ESC bridge built inside the test package, so that the process tests get
//! its path from Cargo (`CARGO_BIN_EXE_quadstep-esc-under-test`).

#[global_allocator]
static ALLOC: runtime::alloc_count::Counting = runtime::alloc_count::Counting;

fn main() -> std::process::ExitCode {
    esc_bridge::cli::main_from_env()
}
