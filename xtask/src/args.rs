//! The command line (clap, derive): the tasks, the options they share, and
//! the value parsers that check what a value must be before any work.
//! Each task's own options live beside the task (`reproduce::ReproduceArgs`,
//! ...); their doc comments are the `--help` text.

use clap::builder::{PossibleValue, RangedU64ValueParser, StringValueParser, TypedValueParser};
use clap::{Parser, Subcommand};
use std::ffi::OsStr;
use std::marker::PhantomData;
use std::path::{Path, PathBuf};

/// The project's command line: every experiment of the paper, one trial step
/// by step, configs, the VAE's training and evaluation, the benchmarks and
/// the tests.
///
/// `cargo xtask <task> --help` explains a task's options.
#[derive(Debug, Parser)]
#[command(
    name = "xtask",
    bin_name = "cargo xtask",
    version,
    arg_required_else_help = true,
    max_term_width = 100
)]
pub struct Cli {
    /// The task to run.
    #[command(subcommand)]
    pub task: Task,
}

/// The tasks. Each variant's doc is its `--help`: the first line the
/// summary, the rest the long description.
#[derive(Debug, Subcommand)]
pub enum Task {
    /// Agent steps/s (paper, quarter and eighth decoders) and `bench decoder`, against the machine's GEMM throughput
    ///
    /// `bench` (or `bench agent`): agent steps/s at batch 1 and at a large
    /// batch (paper-size decoder, weights/vae-paper.bin or random weights;
    /// the quarter and eighth widths too), the decoder's GFLOP/s within those
    /// steps, faer f32 GEMM GFLOP/s and the ratio, and the scene renderer's
    /// time per image. `bench decoder`: the decoder crate's own bench.
    /// `bench pair`: batch-1 decoder passes with the decoder's helper
    /// thread against rayon's and std's scoped threads.
    Bench(crate::bench::BenchArgs),
    /// Run every experiment of the paper and write the report
    ///
    /// Runs the Posner task, the CTOA sweep, the covert-shift traces, the
    /// reach task and the precision figure; writes per-trial and summary
    /// CSVs, summary.json, the figures and report.md. A run writes into
    /// `.<out>.partial` beside `--out` and moves it onto `--out` only when it
    /// has finished. With `--batch-size` it runs the plan in chunks and keeps
    /// each finished chunk there, so that the same command with `--resume`
    /// continues a stopped run.
    Reproduce(crate::reproduce::ReproduceArgs),
    /// Run one trial and look at it (GIF, PNG frames, trajectory CSV/JSON)
    ///
    /// A Posner trial (`--condition`) or a reach trial (`--action` without
    /// `--condition`), written as an animated GIF (sensed image | the
    /// decoder's prediction), PNG frames and a per-step trajectory. Without
    /// --gif, --frames or --trajectory it writes results/trial/trial.gif and
    /// results/trial/trajectory.csv.
    Trial(crate::trial::TrialArgs),
    /// Print the default experiment config or check one
    ///
    /// Experiment configs (TOML) hold every duration, trial count, model
    /// constant, the convention and the seed; `reproduce --config F` and
    /// `trial --config F` use them.
    Config(crate::config::ConfigArgs),
    /// Train the VAE on renders of the scene
    ///
    /// With progress, checkpoints, --resume and a report directory
    /// (docs/training.md).
    TrainVae(crate::vae::TrainArgs),
    /// Evaluate a trained VAE (encoder, decoder placement, presence)
    ///
    /// Encoder accuracy, presence, reconstruction and decoder placement on
    /// fresh renders.
    EvalVae(crate::vae::EvalArgs),
    /// Teach a smaller decoder to draw what the paper decoder draws
    ///
    /// Over the latents the agent visits, slopes included, with progress,
    /// checkpoints and --resume (docs/training.md).
    DistillDecoder(crate::distill::DistillArgs),
    /// Shift a student's encoder to read the empty scene as its teacher's does
    ///
    /// The agent reads its encoder once per trial, on the empty scene every
    /// trial starts with, and starts from that reading. This adds the
    /// teacher-student difference on that image to the student's posterior
    /// mean (the encoder head's bias) and writes the result; the decoder and
    /// the posterior's spread are unchanged. Prints both readings before and
    /// after (docs/training.md).
    AnchorEncoder(crate::anchor::AnchorArgs),
    /// Run the Rust tests, then the Python package's tests in a virtual environment
    ///
    /// The steps, in the workspace root: `cargo test --workspace`;
    /// `python3 -m venv target/python-venv` (skipped when that environment
    /// exists); in it, `pip install -r crates/python/requirements-test.txt`,
    /// `pip install ./crates/python` and `python -m pytest
    /// crates/python/tests`. The first step that fails ends the task with a
    /// message naming it; at the end each step's time is printed. Delete
    /// target/python-venv to start the environment afresh.
    Test(crate::testing::TestArgs),
    /// Print a shell completion script for the command `xtask`
    ///
    /// The script completes the command `xtask`; make that name run
    /// `cargo xtask`, e.g. with the shell function
    /// `xtask() { cargo xtask "$@"; }`, then load the script:
    /// `source <(cargo xtask completions bash)` (bash),
    /// `cargo xtask completions fish | source` (fish), or for zsh
    /// `cargo xtask completions zsh > ~/.zfunc/_xtask` with `~/.zfunc` in
    /// `fpath` before `compinit`.
    Completions {
        /// The shell to write the script for
        #[arg(value_enum)]
        shell: clap_complete::Shell,
    },
}

/// The name the completion scripts complete.
pub const COMPLETION_NAME: &str = "xtask";

/// Writes the completion script of `shell` for [`COMPLETION_NAME`].
pub fn write_completions(shell: clap_complete::Shell, out: &mut dyn std::io::Write) {
    let mut cmd = <Cli as clap::CommandFactory>::command();
    clap_complete::generate(shell, &mut cmd, COMPLETION_NAME, out);
}

/// The options that pick the experiment config and the VAE: shared by
/// `reproduce` and `trial`.
#[derive(Debug, Clone, clap::Args)]
pub struct ModelArgs {
    /// Experiment config TOML (see `cargo xtask config --print-default`)
    #[arg(long, value_name = "FILE")]
    pub config: Option<PathBuf>,
    /// The free-energy convention (default: the config's, reference)
    #[arg(long, value_name = "NAME", value_parser = named::<aif_filtering::Convention>(CONVENTIONS))]
    pub convention: Option<aif_filtering::Convention>,
    /// VAE weights (default weights/vae-paper.bin, or weights/vae-eighth.bin with --fast)
    #[arg(long, value_name = "FILE")]
    pub weights: Option<PathBuf>,
    /// Use the eighth-width VAE (fast mode; weights/vae-quarter.bin via --weights is the quarter width)
    #[arg(long)]
    pub fast: bool,
}

/// The names `--convention` takes.
pub const CONVENTIONS: &[&str] = &["exact", "reference"];

/// A count of at least 1 and at most `max`, as `usize`.
pub fn count_up_to(max: usize) -> impl TypedValueParser<Value = usize> {
    RangedU64ValueParser::<usize>::new().range(1..=max as u64)
}

/// A count of at least 1, as `usize`.
pub fn positive_usize() -> impl TypedValueParser<Value = usize> {
    RangedU64ValueParser::<usize>::new().range(1..)
}

/// A count of at least 1, as `u64`.
pub fn positive_u64() -> impl TypedValueParser<Value = u64> {
    RangedU64ValueParser::<u64>::new().range(1..)
}

/// A finite number greater than zero.
pub fn positive_f64(s: &str) -> Result<f64, String> {
    let v: f64 = s.parse().map_err(|e| format!("{e}"))?;
    if v.is_finite() && v > 0.0 {
        Ok(v)
    } else {
        Err(format!("{v} is not a positive number"))
    }
}

/// A value parsed with `T`'s own `FromStr` (so every spelling the library
/// accepts is accepted, and its message explains a refusal), advertising
/// `names` as the possible values in `--help` and the completions.
pub fn named<T>(names: &'static [&'static str]) -> Named<T> {
    Named {
        names,
        parsed: PhantomData,
    }
}

/// See [`named`].
pub struct Named<T> {
    names: &'static [&'static str],
    parsed: PhantomData<fn() -> T>,
}

impl<T> Clone for Named<T> {
    fn clone(&self) -> Self {
        named(self.names)
    }
}

impl<T> TypedValueParser for Named<T>
where
    T: std::str::FromStr + Clone + Send + Sync + 'static,
    T::Err: std::fmt::Display,
{
    type Value = T;

    fn parse_ref(
        &self,
        cmd: &clap::Command,
        arg: Option<&clap::Arg>,
        value: &OsStr,
    ) -> Result<T, clap::Error> {
        StringValueParser::new()
            .try_map(|s| s.parse::<T>().map_err(|e| e.to_string()))
            .parse_ref(cmd, arg, value)
    }

    fn possible_values(&self) -> Option<Box<dyn Iterator<Item = PossibleValue> + '_>> {
        Some(Box::new(self.names.iter().map(|n| PossibleValue::new(*n))))
    }
}

/// Refuses, before any work, an option that names a file but is given a
/// directory or nothing (found only when the file is written otherwise).
pub fn file_paths(paths: &[(&str, &Path)]) -> Result<(), String> {
    for (option, path) in paths {
        if path.as_os_str().is_empty() || path.is_dir() {
            return Err(format!(
                "{option} {:?}: give a file path, not a directory",
                path.display().to_string()
            ));
        }
    }
    Ok(())
}

#[cfg(test)]
pub mod tests {
    use super::*;
    use clap::CommandFactory;

    /// Parses `cargo xtask <args>`; the error is clap's rendered message.
    pub fn parse(args: &[&str]) -> Result<Task, String> {
        Cli::try_parse_from(std::iter::once("xtask").chain(args.iter().copied()))
            .map(|c| c.task)
            .map_err(|e| e.render().to_string())
    }

    #[test]
    fn the_command_line_is_consistent() {
        Cli::command().debug_assert();
    }

    #[test]
    fn repeated_options_flags_with_values_and_unknown_options_are_errors() {
        let Ok(Task::Reproduce(r)) = parse(&["reproduce", "--seed", "3", "--fast"]) else {
            panic!("reproduce --seed 3 --fast does not parse");
        };
        assert_eq!(r.seed, Some(3));
        assert!(r.model.fast);
        let Ok(Task::Reproduce(r)) = parse(&["reproduce", "--seed=4"]) else {
            panic!("--seed=4 does not parse");
        };
        assert_eq!(r.seed, Some(4));
        for (bad, says) in [
            (
                &["reproduce", "--seed", "3", "--seed", "4"][..],
                "cannot be used multiple times",
            ),
            (
                &["reproduce", "--fast", "--fast"],
                "cannot be used multiple times",
            ),
            (
                &["reproduce", "--fast=no"],
                "unexpected value 'no' for '--fast'",
            ),
            (
                &["reproduce", "--seed"],
                "a value is required for '--seed <S>'",
            ),
            (&["reproduce", "--other"], "unexpected argument '--other'"),
            (&["reproduce", "seed"], "unexpected argument 'seed'"),
            (
                &["reproduce", "--seed", "18446744073709551616"],
                "invalid value '18446744073709551616' for '--seed <S>'",
            ),
            (&["no-such-task"], "unrecognized subcommand 'no-such-task'"),
        ] {
            let e = parse(bad).unwrap_err();
            assert!(e.starts_with("error: ") && e.contains(says), "{bad:?}: {e}");
        }
    }

    #[test]
    fn named_values_parse_with_the_library_and_list_the_names() {
        let Ok(Task::Reproduce(r)) = parse(&["reproduce", "--convention", "EXACT"]) else {
            panic!("--convention EXACT does not parse");
        };
        assert_eq!(r.model.convention, Some(aif_filtering::Convention::Exact));
        let e = parse(&["reproduce", "--convention", "other"]).unwrap_err();
        assert!(
            e.contains("invalid value 'other' for '--convention <NAME>'")
                && e.contains("unknown convention 'other' (expected 'exact' or 'reference')"),
            "{e}"
        );
        for name in CONVENTIONS {
            assert!(name.parse::<aif_filtering::Convention>().is_ok(), "{name}");
        }
    }

    #[test]
    fn trial_bounds_and_names_are_the_librarys() {
        let most = aif_experiments::experiment::MAX_TRIALS_PER_CONDITION;
        let longest = aif_experiments::experiment::MAX_PHASE_STEPS;
        let trial = |extra: &[&str]| {
            let mut words = vec!["trial", "--condition", "exo-valid"];
            words.extend_from_slice(extra);
            parse(&words)
        };
        let (below, most_s) = ((most - 1).to_string(), most.to_string());
        assert!(trial(&["--index", &below]).is_ok());
        let e = trial(&["--index", &most_s]).unwrap_err();
        assert!(e.contains("for '--index <K>'"), "{e}");
        let (longest_s, over) = (longest.to_string(), (longest + 1).to_string());
        assert!(trial(&["--ctoa", &longest_s]).is_ok());
        let e = trial(&["--ctoa", &over]).unwrap_err();
        assert!(e.contains("for '--ctoa <STEPS>'"), "{e}");
        let names: Vec<&str> = aif_experiments::Condition::ALL
            .iter()
            .map(|c| c.name())
            .collect();
        assert_eq!(names, crate::trial::CONDITIONS);
        for action in crate::trial::ACTIONS {
            assert!(action.parse::<aif_agent::ActionMode>().is_ok(), "{action}");
        }
        let Ok(Task::Trial(t)) = parse(&[
            "trial",
            "--condition",
            "endo_invalid",
            "--action",
            "top-down",
        ]) else {
            panic!("the summary.json key of a condition does not parse");
        };
        assert_eq!(t.condition, Some(aif_experiments::Condition::ALL[1]));
        assert_eq!(t.action, aif_agent::ActionMode::TopDown);
    }

    #[test]
    fn every_task_and_option_has_help_and_the_completions_name_them() {
        let cmd = Cli::command();
        for task in cmd.get_subcommands() {
            assert!(
                task.get_about().is_some(),
                "{} has no help",
                task.get_name()
            );
            let mut all: Vec<&clap::Command> = vec![task];
            all.extend(task.get_subcommands());
            for c in all {
                for a in c.get_arguments() {
                    assert!(
                        a.get_help().is_some(),
                        "{} {}: no help",
                        c.get_name(),
                        a.get_id()
                    );
                }
            }
        }
        let mut script = Vec::new();
        write_completions(clap_complete::Shell::Bash, &mut script);
        let script = String::from_utf8_lossy(&script);
        for word in [
            "reproduce",
            "--sensitivity-trials",
            "distill-decoder",
            "exo-valid",
        ] {
            assert!(script.contains(word), "the bash completions lack {word}");
        }
    }

    #[test]
    fn file_options_refuse_directories_and_empty_paths() {
        let dir = std::env::temp_dir();
        let e = file_paths(&[("--out", dir.as_path())]).unwrap_err();
        assert!(
            e.starts_with("--out") && e.contains("not a directory"),
            "{e}"
        );
        assert!(file_paths(&[("--checkpoint", Path::new(""))]).is_err());
        assert!(file_paths(&[("--out", Path::new("weights/new.bin"))]).is_ok());
    }
}
