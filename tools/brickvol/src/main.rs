//! `brickvol`: build, inspect, verify, extract and benchmark bricked multiresolution volume stores.
//!
//! `cli` holds the clap types; `cmd::NAME` does the work of each command; `output` writes output
//! files safely (temporary name, rename on success); `plot` draws PNG plots; `progress` draws bars.

mod cli;
mod cmd;
mod errors;
mod limits;
mod output;
mod plot;
mod progress;

use std::process::ExitCode;

/// `println!` that ends the process quietly when stdout is closed (`brickvol info | head`) instead
/// of panicking on the broken pipe.
#[macro_export]
macro_rules! outln {
    ($($t:tt)*) => {
        $crate::out_line(&format!($($t)*))
    };
}

pub fn out_line(line: &str) {
    use std::io::Write;
    let mut out = std::io::stdout().lock();
    if let Err(e) = writeln!(out, "{line}")
        && e.kind() == std::io::ErrorKind::BrokenPipe
    {
        std::process::exit(0);
    }
}

fn main() -> ExitCode {
    let cli = cli::Cli::parse_args();
    match cmd::run(cli.command) {
        Ok(code) => code,
        // Every error exits 2; `verify` (and `demo`) return 1 themselves for a damaged store.
        Err(e) => {
            eprintln!("error: {}", errors::render(&e));
            ExitCode::from(2)
        }
    }
}
