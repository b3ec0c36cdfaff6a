//! `quadstep-esc`: the ESC bridge as a process, in the plant's place.

#[global_allocator]
static ALLOC: common::alloc_count::Counting = common::alloc_count::Counting;

fn main() -> std::process::ExitCode {
    esc_bridge::cli::main_from_env()
}
