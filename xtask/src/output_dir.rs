//! Where a run's files go. A run writes into a staging directory beside
//! `--out` (`.<name>.partial`), which records the run's identity, and the
//! staging directory replaces `--out` only when the run has written
//! everything. So a directory never holds the files of two runs: a killed or
//! failed run leaves `--out` as it was, a finished one replaces it whole.
//!
//! A non-empty `--out` is refused unless `--force` is given. A staging
//! directory left by a killed run is continued with `--resume`, only if its
//! identity is this run's (the message names what differs), or discarded
//! with `--force`.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// File in the staging and output directories that records the run.
pub const IDENTITY_FILE: &str = "run-identity.json";

/// What makes a run's outcomes: named text fields (the config as TOML, the
/// weights' checksum, the trial plan's checksum, ...). Two runs with the
/// same identity write the same bytes.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct RunIdentity {
    fields: BTreeMap<String, String>,
}

impl RunIdentity {
    /// Adds (or replaces) one field.
    pub fn with(mut self, name: &str, value: impl Into<String>) -> Self {
        self.fields.insert(name.to_string(), value.into());
        self
    }

    fn to_json(&self) -> String {
        serde_json::to_string_pretty(&self.fields).unwrap_or_default()
    }

    fn from_json(text: &str) -> Option<Self> {
        serde_json::from_str(text)
            .ok()
            .map(|fields| Self { fields })
    }

    /// What differs from `other`, one phrase per field; a field holding
    /// TOML (named `config`) is compared key by key.
    pub fn differences(&self, other: &Self) -> Vec<String> {
        let mut out = Vec::new();
        for (name, a, b) in changes(&self.fields, &other.fields) {
            match (name, a, b) {
                ("config", Some(a), Some(b)) => out.extend(
                    toml_differences(a, b)
                        .into_iter()
                        .map(|d| format!("config {d}")),
                ),
                _ => out.push(describe(name, a, b)),
            }
        }
        out
    }
}

/// The keys of either map whose values differ, in order, with both values.
fn changes<'a>(
    a: &'a BTreeMap<String, String>,
    b: &'a BTreeMap<String, String>,
) -> Vec<(&'a str, Option<&'a String>, Option<&'a String>)> {
    let keys: std::collections::BTreeSet<&String> = a.keys().chain(b.keys()).collect();
    keys.into_iter()
        .map(|k| (k.as_str(), a.get(k), b.get(k)))
        .filter(|(_, x, y)| x != y)
        .collect()
}

/// `key (before -> now)`, long values cut, a missing one `absent`.
fn describe(key: &str, a: Option<&String>, b: Option<&String>) -> String {
    const MAX: usize = 60;
    let show = |v: Option<&String>| match v {
        None => "absent".to_string(),
        Some(v) if v.chars().count() <= MAX => v.clone(),
        Some(v) => format!("{}...", v.chars().take(MAX).collect::<String>()),
    };
    format!("{key} ({} -> {})", show(a), show(b))
}

/// The dotted keys whose values differ between two TOML texts, with both
/// values (the whole text as one difference if either does not parse).
fn toml_differences(a: &str, b: &str) -> Vec<String> {
    let (Ok(a), Ok(b)) = (a.parse::<toml::Table>(), b.parse::<toml::Table>()) else {
        return vec!["text".into()];
    };
    let (mut fa, mut fb) = (BTreeMap::new(), BTreeMap::new());
    flatten("", &toml::Value::Table(a), &mut fa);
    flatten("", &toml::Value::Table(b), &mut fb);
    changes(&fa, &fb)
        .into_iter()
        .map(|(k, x, y)| describe(k, x, y))
        .collect()
}

fn flatten(prefix: &str, v: &toml::Value, out: &mut BTreeMap<String, String>) {
    match v {
        toml::Value::Table(t) => {
            for (k, v) in t {
                let key = if prefix.is_empty() {
                    k.clone()
                } else {
                    format!("{prefix}.{k}")
                };
                flatten(&key, v, out);
            }
        }
        other => {
            out.insert(prefix.to_string(), other.to_string());
        }
    }
}

/// A run's staging directory, replacing `out` on [`StagedOutput::finish`].
/// Dropped unfinished, it removes itself unless it holds resumable work.
#[derive(Debug)]
pub struct StagedOutput {
    out: PathBuf,
    staging: PathBuf,
    keep_unfinished: bool,
    finished: bool,
}

/// Whether `dir` holds anything (a missing directory holds nothing).
fn is_non_empty(dir: &Path) -> Result<bool, String> {
    match std::fs::read_dir(dir) {
        Ok(mut entries) => Ok(entries.next().is_some()),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(false),
        Err(e) => Err(format!("could not read {}: {e}", dir.display())),
    }
}

impl StagedOutput {
    /// Checks `out` and opens the staging directory for a run of
    /// `identity`. `resume`: continue the staging directory a killed run
    /// left, which must have this identity; `force`: replace a non-empty
    /// `out` and discard a staging directory left behind;
    /// `keep_unfinished`: leave the staging directory when the run fails
    /// (it holds checkpoints a `--resume` can use).
    pub fn begin(
        out: &Path,
        identity: &RunIdentity,
        force: bool,
        resume: bool,
        keep_unfinished: bool,
    ) -> Result<Self, String> {
        let name = out
            .file_name()
            .and_then(|n| n.to_str())
            .filter(|n| !n.is_empty() && *n != "." && *n != "..")
            .ok_or_else(|| {
                format!(
                    "--out {:?}: give a directory of its own (a name, not empty, '.' or '..')",
                    out.display().to_string()
                )
            })?;
        let parent = out.parent().filter(|p| !p.as_os_str().is_empty());
        let staging = parent
            .unwrap_or(Path::new("."))
            .join(format!(".{name}.partial"));
        if out.exists() && !out.is_dir() {
            return Err(format!(
                "--out {}: exists and is not a directory",
                out.display()
            ));
        }
        if is_non_empty(out)? && !force {
            return Err(format!(
                "--out {} already holds files (another run's results?); give --force to replace them, or another --out",
                out.display()
            ));
        }
        let identity_path = staging.join(IDENTITY_FILE);
        if staging.exists() {
            if resume {
                let text = std::fs::read_to_string(&identity_path).map_err(|e| {
                    format!(
                        "--resume: {} has no readable run identity ({e}); give --force to discard it",
                        staging.display()
                    )
                })?;
                let stored = RunIdentity::from_json(&text).ok_or_else(|| {
                    format!(
                        "--resume: {} is not a run identity; give --force to discard the unfinished run",
                        identity_path.display()
                    )
                })?;
                let differs = stored.differences(identity);
                if !differs.is_empty() {
                    return Err(format!(
                        "--resume: the unfinished run in {} is not this run; it differs in: {}. Run it again as it was, or give --force (without --resume) to discard it",
                        staging.display(),
                        differs.join("; ")
                    ));
                }
            } else if force {
                std::fs::remove_dir_all(&staging)
                    .map_err(|e| format!("could not remove {}: {e}", staging.display()))?;
            } else {
                return Err(format!(
                    "an unfinished run is in {}: --resume continues it (with the same options), --force discards it",
                    staging.display()
                ));
            }
        } else if resume {
            return Err(format!(
                "--resume: there is no unfinished run to continue ({} does not exist)",
                staging.display()
            ));
        }
        std::fs::create_dir_all(&staging)
            .map_err(|e| format!("could not create {}: {e}", staging.display()))?;
        std::fs::write(&identity_path, identity.to_json())
            .map_err(|e| format!("could not write {}: {e}", identity_path.display()))?;
        Ok(Self {
            out: out.to_path_buf(),
            staging,
            keep_unfinished,
            finished: false,
        })
    }

    /// The directory the run writes into.
    pub fn dir(&self) -> &Path {
        &self.staging
    }

    /// Moves the staged files into place, replacing `out` (which
    /// [`StagedOutput::begin`] found empty, or was told to replace).
    pub fn finish(mut self) -> Result<PathBuf, String> {
        if self.out.exists() {
            std::fs::remove_dir_all(&self.out)
                .map_err(|e| format!("could not replace {}: {e}", self.out.display()))?;
        }
        std::fs::rename(&self.staging, &self.out).map_err(|e| {
            format!(
                "could not move {} to {}: {e}",
                self.staging.display(),
                self.out.display()
            )
        })?;
        self.finished = true;
        Ok(self.out.clone())
    }
}

impl Drop for StagedOutput {
    fn drop(&mut self) {
        if !self.finished && !self.keep_unfinished {
            let _ = std::fs::remove_dir_all(&self.staging);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn scratch(name: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("aif-output-dir-{}-{name}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).unwrap();
        d
    }

    fn id(seed: u64) -> RunIdentity {
        RunIdentity::default()
            .with("config", format!("seed = {seed}\n[posner]\ntrials = 4\n"))
            .with("weights fnv1a64", "00ff")
    }

    fn files(dir: &Path) -> Vec<String> {
        let mut v: Vec<String> = std::fs::read_dir(dir)
            .map(|r| {
                r.filter_map(|e| e.ok())
                    .map(|e| e.file_name().to_string_lossy().into_owned())
                    .collect()
            })
            .unwrap_or_default();
        v.sort();
        v
    }

    /// A run in `base/out` that writes `names` and finishes, or stops
    /// after `stop_after` of them (a failure: the staging is dropped).
    fn run(
        base: &Path,
        seed: u64,
        names: &[&str],
        stop_after: Option<usize>,
        force: bool,
    ) -> Result<(), String> {
        let staged = StagedOutput::begin(&base.join("out"), &id(seed), force, false, false)?;
        for (k, n) in names.iter().enumerate() {
            if stop_after == Some(k) {
                return Err("stopped".into());
            }
            std::fs::write(staged.dir().join(n), format!("seed {seed}")).unwrap();
        }
        staged.finish().map(|_| ())
    }

    #[test]
    fn a_finished_run_replaces_the_directory_whole_and_a_failed_one_leaves_it() {
        let base = scratch("replace");
        run(&base, 1, &["a", "b", "other"], None, false).unwrap();
        let out = base.join("out");
        assert_eq!(files(&out), ["a", "b", "other", IDENTITY_FILE]);
        // a non-empty --out is refused without --force, and left as it was
        let e = run(&base, 2, &["a"], None, false).unwrap_err();
        assert!(e.contains("--force"), "{e}");
        assert_eq!(files(&out), ["a", "b", "other", IDENTITY_FILE]);
        // a run that fails part way under --force leaves the old run whole
        for stop in 0..3 {
            let e = run(&base, 3, &["a", "b", "c"], Some(stop), true).unwrap_err();
            assert_eq!(e, "stopped");
            assert_eq!(files(&out), ["a", "b", "other", IDENTITY_FILE]);
            assert_eq!(std::fs::read_to_string(out.join("a")).unwrap(), "seed 1");
            assert!(
                !base.join(".out.partial").exists(),
                "a failed run cleans up"
            );
        }
        // with --force a finished run replaces every file: no leftovers
        run(&base, 4, &["a", "c"], None, true).unwrap();
        assert_eq!(files(&out), ["a", "c", IDENTITY_FILE]);
        assert!(std::fs::read_to_string(out.join(IDENTITY_FILE))
            .unwrap()
            .contains("seed = 4"));
        let _ = std::fs::remove_dir_all(&base);
    }

    #[test]
    fn a_killed_run_is_resumed_only_with_its_own_identity() {
        let base = scratch("resume");
        let out = base.join("out");
        // a killed run: the staging directory stays, `out` never appears
        let staged = StagedOutput::begin(&out, &id(1), false, false, true).unwrap();
        std::fs::write(staged.dir().join("chunk-0.json"), "x").unwrap();
        std::mem::forget(staged);
        assert!(!out.exists());
        // without --resume or --force it is refused
        let e = StagedOutput::begin(&out, &id(1), false, false, true).unwrap_err();
        assert!(e.contains("--resume") && e.contains("--force"), "{e}");
        // another seed: refused, naming the key
        let e = StagedOutput::begin(&out, &id(2), false, true, true).unwrap_err();
        assert!(e.contains("config seed (1 -> 2)"), "{e}");
        let other_weights = id(1).with("weights fnv1a64", "0100");
        let e = StagedOutput::begin(&out, &other_weights, false, true, true).unwrap_err();
        assert!(e.contains("weights fnv1a64 (00ff -> 0100)"), "{e}");
        // the same identity continues with the chunk in place
        let staged = StagedOutput::begin(&out, &id(1), false, true, true).unwrap();
        assert!(staged.dir().join("chunk-0.json").exists());
        staged.finish().unwrap();
        assert_eq!(files(&out), ["chunk-0.json", IDENTITY_FILE]);
        // nothing left to resume
        let e = StagedOutput::begin(&base.join("new"), &id(1), false, true, true).unwrap_err();
        assert!(e.contains("no unfinished run"), "{e}");
        let _ = std::fs::remove_dir_all(&base);
    }

    #[test]
    fn an_empty_or_dot_out_is_refused() {
        for bad in ["", ".", "..", "a/.."] {
            let e = StagedOutput::begin(Path::new(bad), &id(0), true, false, false).unwrap_err();
            assert!(e.contains("directory of its own"), "{bad:?}: {e}");
        }
        let base = scratch("file");
        let f = base.join("f");
        std::fs::write(&f, "x").unwrap();
        let e = StagedOutput::begin(&f, &id(0), true, false, false).unwrap_err();
        assert!(e.contains("not a directory"), "{e}");
        let _ = std::fs::remove_dir_all(&base);
    }

    #[test]
    fn differences_name_each_changed_key() {
        let a = id(1).with("batch size", "100");
        let b = id(1).with("batch size", "50");
        assert_eq!(a.differences(&b), ["batch size (100 -> 50)"]);
        assert!(a.differences(&a).is_empty());
        let c = RunIdentity::default().with("config", "seed = 1\n[posner]\ntrials = 5\n");
        let d = RunIdentity::default().with("config", "seed = 1\n[posner]\ntrials = 4\nnew = 1\n");
        assert_eq!(
            c.differences(&d),
            [
                "config posner.new (absent -> 1)",
                "config posner.trials (5 -> 4)"
            ]
        );
    }
}
