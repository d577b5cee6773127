//! `cargo xtask`: the project's command line. This is the only crate that
//! parses arguments and prints progress; every task calls into the library
//! crates.

mod anchor;
mod args;
mod bench;
mod config;
mod distill;
mod memory;
mod output_dir;
mod progress;
mod reproduce;
mod testing;
mod trial;
mod vae;

use args::{Cli, Task};
use clap::Parser;
use std::ffi::OsString;
use std::process::ExitCode;

/// A closed stdout (`cargo xtask trial ... | head -1`) ends the process
/// quietly, as it does any Unix command-line tool, instead of a panic in
/// `println!` (Rust ignores SIGPIPE by default).
fn default_sigpipe() {
    #[cfg(unix)]
    // SAFETY: called first in `main`, before any other thread exists;
    // SIG_DFL is a valid disposition for SIGPIPE.
    unsafe {
        libc::signal(libc::SIGPIPE, libc::SIG_DFL);
    }
}

/// Runs the task; `given` is its options as typed (after the task's name),
/// which some tasks record in their outputs.
fn run(task: &Task, given: &[String]) -> Result<(), String> {
    match task {
        Task::Bench(a) => bench::bench(a),
        Task::Reproduce(a) => reproduce::reproduce(a, given),
        Task::Trial(a) => trial::trial(a),
        Task::Config(a) => config::config(a),
        Task::TrainVae(a) => vae::train(a, given),
        Task::EvalVae(a) => vae::eval(a),
        Task::DistillDecoder(a) => distill::distill(a, given),
        Task::AnchorEncoder(a) => anchor::anchor(a, given),
        Task::Test(a) => testing::test(a),
        Task::Completions { shell } => {
            args::write_completions(*shell, &mut std::io::stdout());
            Ok(())
        }
    }
}

fn main() -> ExitCode {
    default_sigpipe();
    let argv: Vec<OsString> = std::env::args_os().collect();
    // usage errors, --help and --version end here (clap's exit codes: 2, 0)
    let cli = Cli::parse_from(&argv);
    // the task's name is the first argument: the command has no options of its own
    let given: Vec<String> = argv
        .iter()
        .skip(2)
        .map(|a| a.to_string_lossy().into_owned())
        .collect();
    match run(&cli.task, &given) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::FAILURE
        }
    }
}
