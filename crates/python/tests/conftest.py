"""Shared fixtures: the repository, the weights, a small config, and the
Rust runner's numbers for it (from `cargo xtask reproduce`, at test time)."""

import csv
import json
import os
import shlex
import subprocess
from pathlib import Path

import pytest

import aif_attention as aif

REPO = Path(__file__).resolve().parents[3]
EIGHTH = REPO / "weights" / "vae-eighth.bin"
#: The seed of the comparisons with the Rust runner (not the default 0, so
#: that the seed is seen to reach both).
SEED = 3
#: Figures printed at the end of the run (the throughput ratios).
REPORT = []


_XTASK = []


def xtask_command():
    """The xtask command: `$AIF_XTASK` when set (an xtask binary or
    command); else `cargo xtask` the first time, which builds xtask when it
    is stale, and the binary it ran from then on."""
    if os.environ.get("AIF_XTASK"):
        return shlex.split(os.environ["AIF_XTASK"])
    if _XTASK:
        return _XTASK
    return ["cargo", "xtask"]


def xtask(*args, timeout=900):
    """Runs xtask (`xtask_command`) with ARGS in the repository and returns
    its stdout; a failure raises AssertionError with its stderr."""
    command = xtask_command()
    done = subprocess.run(
        [*command, *map(str, args)],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=timeout,
    )
    if not _XTASK and command == ["cargo", "xtask"]:
        binary = REPO / os.environ.get("CARGO_TARGET_DIR", "target") / "release" / "xtask"
        if binary.is_file():
            _XTASK.append(str(binary))
    if done.returncode != 0:
        raise AssertionError(f"{' '.join(command)} {' '.join(map(str, args))} failed:\n{done.stderr[-4000:]}")
    return done.stdout


def small_config():
    """One CTOA, 4 Posner trials per condition, 2 reach trials per mode, a
    short wait for detection: a whole plan in about a second."""
    c = aif.Config()
    c["ctoas"] = [100]
    c["trials_per_condition"] = 4
    c["reach_trials"] = 2
    c["timeline.max_target_steps"] = 300
    return c


@pytest.fixture(scope="session")
def small(tmp_path_factory):
    """The small config and its TOML file."""
    path = tmp_path_factory.mktemp("config") / "small.toml"
    c = small_config()
    path.write_text(c.to_toml())
    return c, path


@pytest.fixture(scope="session")
def rust_run(small, tmp_path_factory):
    """`cargo xtask reproduce` of the small config with the eighth-width
    network at seed SEED: its directory, trials.csv rows and summary.json."""
    _, path = small
    out = tmp_path_factory.mktemp("rust") / "out"
    xtask(
        "reproduce",
        "--config",
        path,
        "--fast",
        "--seed",
        SEED,
        "--other-trials",
        0,
        "--sensitivity-trials",
        0,
        "--out",
        out,
    )
    with open(out / "trials.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    summary = json.loads((out / "summary.json").read_text())
    return out, rows, summary


def pytest_terminal_summary(terminalreporter):
    if REPORT:
        terminalreporter.section("aif_attention figures")
        for line in REPORT:
            terminalreporter.write_line(line)
