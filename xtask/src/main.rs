//! `cargo xtask`: the project's command line. This is the only crate that
//! parses arguments and prints progress; every task calls into the library
//! crates.

use std::process::ExitCode;

/// One task: name, one-line summary.
const TASKS: &[(&str, &str)] = &[("help", "list the tasks (this text)")];

fn usage() -> String {
    let mut s = String::from("usage: cargo xtask <task> [options]\n\ntasks:\n");
    for (name, summary) in TASKS {
        s.push_str(&format!("  {name:<12} {summary}\n"));
    }
    s.push_str("\n`cargo xtask <task> --help` explains a task's options.\n");
    s
}

fn main() -> ExitCode {
    let args: Vec<String> = std::env::args().skip(1).collect();
    match args.first().map(String::as_str) {
        None | Some("help" | "--help" | "-h") => {
            print!("{}", usage());
            ExitCode::SUCCESS
        }
        Some(other) => {
            eprintln!("error: unknown task '{other}'\n\n{}", usage());
            ExitCode::from(2)
        }
    }
}
