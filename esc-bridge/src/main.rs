//! `quadstep-esc`: the ESC bridge as a process, in the plant's place.

#[global_allocator]
static ALLOC: runtime::alloc_count::Counting = runtime::alloc_count::Counting;

fn main() -> std::process::ExitCode {
    esc_bridge::cli::main_from_env()
}
