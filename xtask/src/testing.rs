//! `cargo xtask test`: the workspace's Rust tests, then the Python
//! package's tests in a virtual environment under `target/` (created with
//! `python3 -m venv` when missing, reused when present), filled from the
//! package's pinned test requirements and the package itself. Each step runs
//! in the workspace root; the first that fails ends the task with an error
//! naming it.

use std::ffi::{OsStr, OsString};
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Instant;

/// The Python package, relative to the workspace root.
pub const PYTHON_PACKAGE: &str = "crates/python";

/// The virtual environment of the Python tests, relative to the workspace root.
pub const VENV: &str = "target/python-venv";

/// Options of `cargo xtask test` (none).
#[derive(Debug, clap::Args)]
pub struct TestArgs {}

/// One command of the task.
#[derive(Debug, Clone)]
pub struct Step {
    /// What it does, as the messages name it.
    pub what: String,
    /// The program and its arguments.
    pub command: Vec<OsString>,
    /// A hint added to the message when it fails.
    pub hint: Option<String>,
}

impl Step {
    fn new(what: &str, command: &[&OsStr]) -> Self {
        Self {
            what: what.to_string(),
            command: command.iter().map(|s| s.to_os_string()).collect(),
            hint: None,
        }
    }

    /// The command as one would type it.
    pub fn shown(&self) -> String {
        self.command
            .iter()
            .map(|a| a.to_string_lossy().into_owned())
            .collect::<Vec<_>>()
            .join(" ")
    }
}

/// The workspace root (the parent of this crate's directory).
fn workspace_root() -> PathBuf {
    let xtask = Path::new(env!("CARGO_MANIFEST_DIR"));
    xtask.parent().unwrap_or(xtask).to_path_buf()
}

/// The interpreter of the virtual environment at `venv`.
fn venv_python(venv: &Path) -> PathBuf {
    if cfg!(windows) {
        venv.join("Scripts").join("python.exe")
    } else {
        venv.join("bin").join("python")
    }
}

/// The Python steps for the package at `package` (its requirements in
/// `requirements-test.txt`, its tests in `tests/`), in the environment at
/// `venv`, which is created when it has no interpreter yet.
pub fn python_steps(venv: &Path, package: &Path) -> Vec<Step> {
    let python = venv_python(venv);
    let reused = python.exists();
    let mut steps = Vec::new();
    if !reused {
        steps.push(Step::new(
            "create the virtual environment",
            &[
                "python3".as_ref(),
                "-m".as_ref(),
                "venv".as_ref(),
                venv.as_os_str(),
            ],
        ));
    }
    let requirements = package.join("requirements-test.txt");
    let tests = package.join("tests");
    let pip = |what: &str, rest: &[&OsStr]| {
        let mut command: Vec<&OsStr> = vec![
            python.as_os_str(),
            "-m".as_ref(),
            "pip".as_ref(),
            "install".as_ref(),
            "--disable-pip-version-check".as_ref(),
        ];
        command.extend_from_slice(rest);
        Step::new(what, &command)
    };
    steps.push(pip(
        "install the pinned test requirements",
        &["-r".as_ref(), requirements.as_os_str()],
    ));
    steps.push(pip("install the Python package", &[package.as_os_str()]));
    steps.push(Step::new(
        "run the Python tests",
        &[
            python.as_os_str(),
            "-m".as_ref(),
            "pytest".as_ref(),
            tests.as_os_str(),
        ],
    ));
    if reused {
        let hint = format!(
            "it ran in the existing environment {}; delete it to start afresh",
            venv.display()
        );
        for s in &mut steps {
            s.hint = Some(hint.clone());
        }
    }
    steps
}

/// Runs `steps` in `dir`, one after another; `Ok` holds each step's
/// seconds, `Err` names the first step that failed and how.
pub fn run_steps(steps: &[Step], dir: &Path) -> Result<Vec<f64>, String> {
    let n = steps.len();
    let mut seconds = Vec::with_capacity(n);
    for (k, step) in steps.iter().enumerate() {
        let name = format!("step {} of {n} ({})", k + 1, step.what);
        let shown = step.shown();
        eprintln!("== {name}: {shown}");
        let (program, args) = step
            .command
            .split_first()
            .ok_or_else(|| format!("{name}: no command"))?;
        let started = Instant::now();
        let status = Command::new(program)
            .args(args)
            .current_dir(dir)
            .status()
            .map_err(|e| format!("{name} could not start `{shown}`: {e}"))?;
        if !status.success() {
            let how = match status.code() {
                Some(5) if step.what == "run the Python tests" => {
                    "pytest collected no tests (exit status 5)".to_string()
                }
                Some(code) => format!("exit status {code}"),
                None => "killed by a signal".to_string(),
            };
            let hint = step
                .hint
                .as_ref()
                .map_or(String::new(), |h| format!(" ({h})"));
            return Err(format!("{name} failed: `{shown}`: {how}{hint}"));
        }
        seconds.push(started.elapsed().as_secs_f64());
    }
    Ok(seconds)
}

/// `cargo xtask test`.
pub fn test(_args: &TestArgs) -> Result<(), String> {
    let root = workspace_root();
    let package = PathBuf::from(format!("./{PYTHON_PACKAGE}"));
    if !root.join(PYTHON_PACKAGE).is_dir() {
        return Err(format!(
            "the Python package {PYTHON_PACKAGE} is missing from {}",
            root.display()
        ));
    }
    let cargo = std::env::var_os("CARGO").unwrap_or_else(|| "cargo".into());
    let mut steps = vec![Step::new(
        "run the Rust tests",
        &[cargo.as_os_str(), "test".as_ref(), "--workspace".as_ref()],
    )];
    steps.extend(python_steps(Path::new(VENV), &package));
    let seconds = run_steps(&steps, &root)?;
    eprintln!("== cargo xtask test: passed");
    for (step, s) in steps.iter().zip(&seconds) {
        eprintln!("  {:>7.1} s  {}", s, step.what);
    }
    eprintln!("  {:>7.1} s  in all", seconds.iter().sum::<f64>());
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn scratch(name: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("aif-xtask-test-{}-{name}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).unwrap();
        d
    }

    #[cfg(unix)]
    #[test]
    fn the_first_failing_step_is_named_and_the_rest_do_not_run() {
        let dir = scratch("steps");
        let sh = |what: &str, script: &str| {
            Step::new(what, &["sh".as_ref(), "-c".as_ref(), script.as_ref()])
        };
        let steps = [
            sh("write a file", "echo ok > first"),
            sh("fail", "exit 3"),
            sh("never run", "echo no > third"),
        ];
        let e = run_steps(&steps, &dir).unwrap_err();
        assert_eq!(
            e,
            "step 2 of 3 (fail) failed: `sh -c exit 3`: exit status 3"
        );
        assert!(dir.join("first").exists() && !dir.join("third").exists());
        let missing = [Step::new("start nothing", &["/no/such/program".as_ref()])];
        let e = run_steps(&missing, &dir).unwrap_err();
        assert!(
            e.starts_with("step 1 of 1 (start nothing) could not start `/no/such/program`"),
            "{e}"
        );
        assert_eq!(run_steps(&steps[..1], &dir).map(|s| s.len()), Ok(1));
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn an_existing_environment_is_reused_and_named_when_a_step_fails() {
        let dir = scratch("venv");
        let venv = dir.join("venv");
        let fresh = python_steps(&venv, Path::new("./pkg"));
        let names: Vec<&str> = fresh.iter().map(|s| s.what.as_str()).collect();
        assert_eq!(
            names,
            [
                "create the virtual environment",
                "install the pinned test requirements",
                "install the Python package",
                "run the Python tests"
            ]
        );
        assert!(fresh[0].shown().starts_with("python3 -m venv "));
        assert!(fresh[1].shown().ends_with(&format!(
            "-r {}",
            Path::new("./pkg/requirements-test.txt").display()
        )));
        assert!(fresh.iter().all(|s| s.hint.is_none()));
        let python = venv_python(&venv);
        std::fs::create_dir_all(python.parent().unwrap()).unwrap();
        std::fs::write(&python, "").unwrap();
        let reused = python_steps(&venv, Path::new("./pkg"));
        assert_eq!(reused.len(), 3);
        assert!(reused[0].shown().starts_with(&python.display().to_string()));
        assert!(reused
            .iter()
            .all(|s| s.hint.as_deref().is_some_and(|h| h.contains("delete it"))));
        let _ = std::fs::remove_dir_all(&dir);
    }

    /// The Python half on a throwaway package: a venv, pytest from PyPI, a
    /// package with one passing test. Needs python3 and the network, so it
    /// runs only when asked: `cargo test -p xtask -- --ignored`.
    #[test]
    #[ignore]
    fn the_python_steps_pass_on_a_small_package_and_fail_on_a_failing_test() {
        let dir = scratch("python");
        let pkg = dir.join("pkg");
        std::fs::create_dir_all(pkg.join("tests")).unwrap();
        std::fs::create_dir_all(pkg.join("src/dummy_pkg")).unwrap();
        std::fs::write(pkg.join("requirements-test.txt"), "pytest==8.3.4\n").unwrap();
        std::fs::write(
            pkg.join("pyproject.toml"),
            "[build-system]\nrequires = [\"setuptools>=61\"]\nbuild-backend = \"setuptools.build_meta\"\n\n[project]\nname = \"dummy-pkg\"\nversion = \"0.0.1\"\n",
        )
        .unwrap();
        std::fs::write(
            pkg.join("src/dummy_pkg/__init__.py"),
            "def answer():\n    return 42\n",
        )
        .unwrap();
        std::fs::write(
            pkg.join("tests/test_answer.py"),
            "import dummy_pkg\n\ndef test_answer():\n    assert dummy_pkg.answer() == 42\n",
        )
        .unwrap();
        let venv = dir.join("venv");
        let steps = python_steps(&venv, &pkg);
        assert_eq!(steps.len(), 4);
        run_steps(&steps, &dir).unwrap();
        // the second run reuses the environment
        std::fs::write(
            pkg.join("tests/test_answer.py"),
            "import dummy_pkg\n\ndef test_answer():\n    assert dummy_pkg.answer() == 41\n",
        )
        .unwrap();
        let steps = python_steps(&venv, &pkg);
        assert_eq!(steps.len(), 3);
        let e = run_steps(&steps, &dir).unwrap_err();
        assert!(
            e.starts_with("step 3 of 3 (run the Python tests) failed"),
            "{e}"
        );
        assert!(
            e.contains("exit status 1") && e.contains("delete it"),
            "{e}"
        );
        let _ = std::fs::remove_dir_all(&dir);
    }
}
