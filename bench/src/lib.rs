//! `bench` is the test bench in the hardware sense: the `quadstep` launcher
//! (the front door users run), the in-process simulation it compares against,
//! the instruments (reports, tables) and the benchmarks.

/// `eprintln!` that never panics: when stderr is a pipe whose reader left (`quadstep fly 2>&1 |
/// head`), the line is lost, not the run (Rust's `eprintln!` panics on EPIPE).
#[macro_export]
macro_rules! say {
    ($($t:tt)*) => {{
        use std::io::Write as _;
        let _ = writeln!(std::io::stderr(), $($t)*);
    }};
}

/// `eprint!` likewise (no newline).
#[macro_export]
macro_rules! say_raw {
    ($($t:tt)*) => {{
        use std::io::Write as _;
        let _ = write!(std::io::stderr(), $($t)*);
    }};
}

/// `println!` likewise for stdout (`quadstep fly | head`).
#[macro_export]
macro_rules! tell {
    ($($t:tt)*) => {{
        use std::io::Write as _;
        let _ = writeln!(std::io::stdout(), $($t)*);
    }};
}

/// `print!` likewise (no newline).
#[macro_export]
macro_rules! tell_raw {
    ($($t:tt)*) => {{
        use std::io::Write as _;
        let _ = write!(std::io::stdout(), $($t)*);
    }};
}

pub mod benchmarks;
pub mod cli;
pub mod compare;
pub mod conform;
pub mod doctor;
pub mod launcher;
pub mod ls;
pub mod outputs;
pub mod quad;
pub mod replay;
pub mod report;
pub mod scenario;
pub mod sim;
pub mod sweep;
