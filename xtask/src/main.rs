//! `cargo xtask`: the project's command line. This is the only crate that
//! parses arguments and prints progress; every task calls into the library
//! crates.

mod args;
mod bench;
mod config;
mod distill;
mod memory;
mod output_dir;
mod progress;
mod reproduce;
mod trial;
mod vae;

use std::process::ExitCode;

type Task = fn(&[String]) -> Result<(), String>;

/// The tasks: name, summary, entry point.
const TASKS: &[(&str, &str, Task)] = &[
    (
        "bench",
        "agent steps/s (paper, quarter and eighth decoders) and `bench decoder`, against the machine's GEMM throughput",
        bench::bench,
    ),
    (
        "reproduce",
        "run every experiment of the paper and write the report",
        reproduce::reproduce,
    ),
    (
        "trial",
        "run one trial and look at it (GIF, PNG frames, trajectory CSV/JSON)",
        trial::trial,
    ),
    (
        "config",
        "print the default experiment config or check one",
        config::config,
    ),
    (
        "train-vae",
        "train the VAE on renders of the scene",
        vae::train,
    ),
    (
        "eval-vae",
        "evaluate a trained VAE (encoder, decoder placement, presence)",
        vae::eval,
    ),
    (
        "distill-decoder",
        "teach a smaller decoder to draw what the paper decoder draws",
        distill::distill,
    ),
];

fn usage() -> String {
    let mut s = String::from("usage: cargo xtask <task> [options]\n\ntasks:\n");
    for (name, summary, _) in TASKS {
        s.push_str(&format!("  {name:<12} {summary}\n"));
    }
    s.push_str("\n`cargo xtask <task> --help` explains a task's options.\n");
    s
}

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

fn main() -> ExitCode {
    default_sigpipe();
    let args: Vec<String> = std::env::args().skip(1).collect();
    let Some(name) = args.first() else {
        print!("{}", usage());
        return ExitCode::SUCCESS;
    };
    if matches!(name.as_str(), "help" | "--help" | "-h") {
        print!("{}", usage());
        return ExitCode::SUCCESS;
    }
    let Some((_, _, task)) = TASKS.iter().find(|(n, _, _)| n == name) else {
        eprintln!("error: unknown task '{name}'\n\n{}", usage());
        return ExitCode::from(2);
    };
    match task(&args[1..]) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::FAILURE
        }
    }
}
