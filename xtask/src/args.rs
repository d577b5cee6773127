//! A small, strict command-line parser: `--key value` options and `--flag`s;
//! anything unknown is an error naming it.

use std::collections::BTreeMap;

/// Parsed options of one task.
pub struct Args {
    values: BTreeMap<String, String>,
    flags: Vec<String>,
}

/// Declared options of a task: (name, takes a value, help).
pub type Spec = &'static [(&'static str, bool, &'static str)];

impl Args {
    /// Parses `args` against `spec`; `Err` carries the message to print.
    pub fn parse(args: &[String], spec: Spec) -> Result<Self, String> {
        let mut values = BTreeMap::new();
        let mut flags = Vec::new();
        let mut it = args.iter();
        while let Some(a) = it.next() {
            let name = a
                .strip_prefix("--")
                .ok_or_else(|| format!("unexpected argument '{a}' (options start with --)"))?;
            let (name, inline) = match name.split_once('=') {
                Some((n, v)) => (n, Some(v.to_string())),
                None => (name, None),
            };
            let Some(&(_, takes_value, _)) = spec.iter().find(|(n, _, _)| *n == name) else {
                return Err(format!("unknown option '--{name}'"));
            };
            if values.contains_key(name) || flags.iter().any(|f| f == name) {
                return Err(format!("option '--{name}' is given twice"));
            }
            if takes_value {
                let v = match inline {
                    Some(v) => v,
                    None => it
                        .next()
                        .cloned()
                        .ok_or_else(|| format!("option '--{name}' needs a value"))?,
                };
                values.insert(name.to_string(), v);
            } else if let Some(v) = inline {
                return Err(format!(
                    "'--{name}' is a flag and takes no value (got '{v}'); leave it out to turn it off"
                ));
            } else {
                flags.push(name.to_string());
            }
        }
        Ok(Self { values, flags })
    }

    /// Whether a flag was given.
    pub fn flag(&self, name: &str) -> bool {
        self.flags.iter().any(|f| f == name)
    }

    /// A string option.
    pub fn get(&self, name: &str) -> Option<&str> {
        self.values.get(name).map(String::as_str)
    }

    /// A parsed option with a default; the error names the option.
    pub fn parse_or<T: std::str::FromStr>(&self, name: &str, default: T) -> Result<T, String>
    where
        T::Err: std::fmt::Display,
    {
        match self.values.get(name) {
            None => Ok(default),
            Some(v) => v
                .parse()
                .map_err(|e| format!("invalid value '{v}' for --{name}: {e}")),
        }
    }
}

/// The help text of a task.
pub fn help(task: &str, summary: &str, spec: Spec) -> String {
    let mut s = format!("cargo xtask {task}: {summary}\n\noptions:\n");
    for (name, takes, help) in spec {
        let n = if *takes {
            format!("--{name} <value>")
        } else {
            format!("--{name}")
        };
        s.push_str(&format!("  {n:<28} {help}\n"));
    }
    s.push_str("  --help                       this text\n");
    s
}

/// Refuses, before any work, an option that names a file but is given a
/// directory or nothing (found only when the file is written otherwise).
pub fn file_paths(paths: &[(&str, &std::path::Path)]) -> Result<(), String> {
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
mod tests {
    use super::*;

    const SPEC: Spec = &[("seed", true, "a value"), ("fast", false, "a flag")];

    fn parse(args: &[&str]) -> Result<Args, String> {
        let args: Vec<String> = args.iter().map(|s| s.to_string()).collect();
        Args::parse(&args, SPEC)
    }

    #[test]
    fn options_flags_and_their_errors() {
        let a = parse(&["--seed", "3", "--fast"]).unwrap();
        assert_eq!(a.get("seed"), Some("3"));
        assert!(a.flag("fast"));
        assert_eq!(parse(&["--seed=4"]).unwrap().parse_or("seed", 0u64), Ok(4));
        let twice = parse(&["--seed", "3", "--seed", "4"]).err().unwrap();
        assert!(twice.contains("twice"), "{twice}");
        let twice = parse(&["--fast", "--fast"]).err().unwrap();
        assert!(twice.contains("twice"), "{twice}");
        let valued = parse(&["--fast=no"]).err().unwrap();
        assert!(valued.contains("takes no value"), "{valued}");
        assert!(parse(&["--seed"]).is_err());
        assert!(parse(&["--other"]).is_err());
        assert!(parse(&["seed"]).is_err());
        let big = parse(&["--seed", "18446744073709551616"]).unwrap();
        assert!(big.parse_or("seed", 0u64).is_err());
    }

    #[test]
    fn file_options_refuse_directories_and_empty_paths() {
        let dir = std::env::temp_dir();
        let e = file_paths(&[("--out", dir.as_path())]).unwrap_err();
        assert!(
            e.starts_with("--out") && e.contains("not a directory"),
            "{e}"
        );
        assert!(file_paths(&[("--checkpoint", std::path::Path::new(""))]).is_err());
        assert!(file_paths(&[("--out", std::path::Path::new("weights/new.bin"))]).is_ok());
    }
}
