"""run_trials and reproduce against the Rust runner (`cargo xtask
reproduce`, run at test time), a trial by hand in Python against
run_trials, the GIL, the progress, and bad input."""

import json
import math
import re
import threading
import time

import numpy as np
import pytest

import aif_attention as aif
from conftest import EIGHTH, SEED

COLUMNS = [
    "trial",
    "condition",
    "ctoa",
    "seed",
    "cue_x",
    "cue_y",
    "cue_z",
    "target_x",
    "target_y",
    "target_z",
    "target_distance_px",
    "rt",
    "reach_time",
]


def time_of(text):
    """A trials.csv RT: steps, NaN for a miss or an empty field."""
    return math.nan if text in ("miss", "") else float(text)


def assert_rows_equal(result, rows):
    """The per-trial dict equals trials.csv's rows, at the CSV's precision."""
    assert len(result["trial"]) == len(rows)
    for k, row in enumerate(rows):
        assert result["trial"][k] == int(row["trial"]), row
        assert result["condition"][k] == row["condition"], row
        assert result["ctoa"][k] == (int(row["ctoa"]) if row["ctoa"] else -1), row
        for axis in "xyz":
            assert f"{result[f'cue_{axis}'][k]:.4f}" == row[f"cue_{axis}"], row
            assert f"{result[f'target_{axis}'][k]:.4f}" == row[f"target_{axis}"], row
        assert f"{result['target_distance_px'][k]:.3f}" == row["target_distance_px"], row
        for column in ["rt", "reach_time"]:
            ours, theirs = result[column][k], time_of(row[column])
            assert ours == theirs or (math.isnan(ours) and math.isnan(theirs)), (column, row)


def test_run_trials_equals_the_rust_runner(small, rust_run):
    config, _ = small
    _, rows, _ = rust_run
    posner = aif.run_trials(aif.CONDITIONS, ctoa=100, n=4, seed=SEED, config=config, weights=EIGHTH)
    reach = aif.run_trials(aif.REACH, n=2, seed=SEED, config=config, weights=EIGHTH)
    assert_rows_equal(posner, [r for r in rows if not r["condition"].startswith("reach")])
    assert_rows_equal(reach, [r for r in rows if r["condition"].startswith("reach")])
    # the detections are not all misses: the comparison compares numbers
    assert np.isfinite(posner["rt"]).sum() >= 8
    # one condition alone gives the same trials as in the batch of four
    alone = aif.run_trials("exo-invalid", n=4, seed=SEED, config=config, weights=EIGHTH)
    rows = [r for r in rows if r["condition"] == "exo-invalid"]
    assert_rows_equal(alone, rows)


def test_columns_and_their_types(small):
    config, _ = small
    r = aif.run_trials(["endo-valid", "reach-top-down"], n=2, config=config, fast=True, progress=False)
    assert list(r) == COLUMNS
    assert all(len(v) == 4 for v in r.values())
    assert r["trial"].dtype == np.int64 and r["ctoa"].dtype == np.int64
    assert r["seed"].dtype == np.uint64 and r["condition"].dtype.kind == "U"
    for k in COLUMNS[4:]:
        assert r[k].dtype == np.float64, k
    assert list(r["ctoa"]) == [100, 100, -1, -1]
    assert list(r["condition"]) == ["endo-valid", "endo-valid", "reach-top-down", "reach-top-down"]
    # a sweep: CTOA by CTOA, the conditions in the order given
    s = aif.run_trials(["exo-valid", "endo-valid"], ctoa=[0, 300], n=1, config=config, fast=True, progress=False)
    assert list(zip(s["ctoa"], s["condition"])) == [
        (0, "exo-valid"),
        (0, "endo-valid"),
        (300, "exo-valid"),
        (300, "endo-valid"),
    ]


def test_reproduce_equals_cargo_xtask_reproduce(small, rust_run, tmp_path):
    config, _ = small
    rust_dir, rows, summary = rust_run
    out = tmp_path / "py"
    result = aif.reproduce(out=out, seed=SEED, config=config, weights=EIGHTH)
    assert_rows_equal(result, rows)
    for name in ["trials.csv", "summary_posner.csv", "summary_reach.csv"]:
        assert (out / name).read_text() == (rust_dir / name).read_text(), name
    assert json.loads((out / "summary.json").read_text()) == summary
    for name in ["report.md", "config.toml", "rt_histogram.png"]:
        assert (out / name).is_file(), name
    expected = config.copy()
    expected["seed"] = SEED
    assert aif.Config.from_toml(out / "config.toml") == expected
    # a non-empty out is refused, unless forced
    with pytest.raises(FileExistsError, match="not empty"):
        aif.reproduce(out=out, config=config, weights=EIGHTH)
    file = tmp_path / "file"
    file.write_text("x")
    with pytest.raises(FileExistsError, match="is a file"):
        aif.reproduce(out=file, config=config, weights=EIGHTH)


def test_reproduce_trials_and_force(tmp_path):
    c = aif.Config()
    c["ctoas"] = [100]
    c["timeline.max_target_steps"] = 100
    out = tmp_path / "out"
    out.mkdir()
    (out / "old").write_text("x")
    r = aif.reproduce(out=out, trials=1, config=c, fast=True, force=True, progress=False)
    # --trials 1: one Posner trial per condition, 3 reach trials per mode
    assert list(r["condition"]).count("exo-valid") == 1
    assert list(r["condition"]).count("reach-top-down") == 3
    assert (out / "trials.csv").is_file() and not (out / "old").exists()
    no_files = aif.reproduce(trials=1, config=c, fast=True, progress=False)
    for k in ["rt", "reach_time"]:
        assert np.array_equal(no_files[k], r[k], equal_nan=True)


def trial_by_hand(config, result, k, weights):
    """Runs trial `k` of a run_trials result in a Python loop: the world
    staged phase by phase, the agent stepped on what it renders, the
    camera moved by the agent's action in the reach task. Returns the RT
    (Posner) or the reach time, NaN when the trial ends without one."""
    condition = str(result["condition"][k])
    reach = condition.startswith("reach")
    mode = condition.removeprefix("reach-") if reach else "none"
    cue = [result[f"cue_{a}"][k] for a in "xyz"]
    target = [result[f"target_{a}"][k] for a in "xyz"]
    init, shown = config["timeline.init_steps"], config["timeline.cue_steps"]
    onset = init if reach else init + shown + int(result["ctoa"][k])
    longest, radius = config["timeline.max_target_steps"], config["timeline.reach_radius"]
    world = aif.SimulatedWorld(config, seed=result["seed"][k], task="reach" if reach else "posner")
    agent = aif.Agent(config, weights=weights, task="reach" if reach else "posner")
    t = 0
    while True:
        if t == 0 or (not reach and t == init + shown):
            world.park_sphere()
            world.hide_cue()
        elif not reach and t == init:
            if condition.startswith("endo"):
                world.show_cue(cue)
            else:
                world.place_sphere(cue)
        if t == onset:
            world.hide_cue()
            world.place_sphere(target)
        senses = world.render()
        if t == 0:
            agent.init(*senses)
        action = agent.step(*senses, mode)
        if t >= onset:
            steps = t - onset + 1
            done = bool(agent.detected[0])
            if reach:
                done = done and math.hypot(*agent.beliefs[0, 0, 5:7]) < radius
            if done or steps >= longest:
                return float(steps) if done else math.nan
        if mode != "none":
            world.apply(action[0])
        t += 1


def test_a_trial_by_hand_equals_run_trials(small):
    config, _ = small
    for condition in ["endo-invalid", "exo-valid", "reach-bottom-up"]:
        plan = aif.plan_trials(condition, n=1, seed=SEED, config=config)
        result = aif.run_trials(condition, n=1, seed=SEED, config=config, weights=EIGHTH, progress=False)
        for k, v in plan.items():
            assert np.array_equal(v, result[k]), k
        column = "reach_time" if condition.startswith("reach") else "rt"
        expected = result[column][0]
        assert not math.isnan(expected), condition
        assert trial_by_hand(config, plan, 0, EIGHTH) == expected, condition


def test_progress_goes_to_stderr(small, capfd):
    config, _ = small
    aif.run_trials("exo-valid", n=2, config=config, fast=True)
    err = capfd.readouterr().err
    # the last line: trials done, time, and the rate in agent steps
    assert re.search(r"^run_trials: 2/2 trials, \d+\.\d s, \d+ agent steps/s$", err, re.M), err
    aif.run_trials("exo-valid", n=2, config=config, fast=True, progress=False)
    assert capfd.readouterr().err == ""


def test_the_gil_is_released_while_trials_run(small):
    config, _ = small
    done = []
    worker = threading.Thread(
        target=lambda: done.append(
            aif.run_trials(aif.CONDITIONS, ctoa=[100, 200], n=6, config=config, fast=True, progress=False)
        )
    )
    ticks = []
    worker.start()
    started = time.perf_counter()
    while worker.is_alive():
        ticks.append(time.perf_counter())
        sum(range(100))
    worker.join()
    took = time.perf_counter() - started
    assert done, "the run failed"
    assert took > 0.2, f"the run took {took:.3f} s: too short to tell"
    gaps = np.diff([started, *ticks, time.perf_counter()])
    # holding the GIL for the run would stall this thread for all of it
    assert gaps.max() < 0.5 * took, f"this thread stalled {gaps.max():.3f} s of {took:.3f} s"


def test_bad_arguments(small, tmp_path):
    config, _ = small
    run = lambda **kw: aif.run_trials(**{"config": config, "fast": True, "progress": False, "n": 1, **kw})  # noqa: E731
    for kw, error, message in [
        ({"condition": "nope"}, ValueError, "condition must be one of"),
        ({"condition": 3}, TypeError, "condition"),
        ({"condition": []}, ValueError, "condition"),
        ({"condition": ["exo-valid", 3]}, TypeError, r"condition\[1\]"),
        ({"condition": ["exo-valid", "exo-valid"]}, ValueError, "twice"),
        ({"ctoa": -1}, ValueError, "ctoa"),
        ({"ctoa": 1.5}, TypeError, "ctoa"),
        ({"ctoa": 10**6}, ValueError, "ctoa"),
        ({"ctoa": [100, 100]}, ValueError, "twice"),
        ({"ctoa": []}, ValueError, "ctoa"),
        ({"condition": "reach-top-down", "ctoa": 100}, ValueError, "no CTOA"),
        ({"n": 0}, ValueError, "n must"),
        ({"n": "3"}, TypeError, "n must"),
        ({"seed": -1}, ValueError, "seed"),
        ({"seed": 2**63}, ValueError, "seed"),
        ({"seed": 0.5}, TypeError, "seed"),
        ({"config": "x"}, TypeError, "config"),
        ({"weights": tmp_path / "none.bin"}, FileNotFoundError, "none.bin"),
    ]:
        with pytest.raises(error, match=message):
            run(**kw)
    for kw, error, message in [
        ({"trials": 0}, ValueError, "trials"),
        ({"trials": True}, TypeError, "trials"),
        ({"seed": -2}, ValueError, "seed"),
        ({"out": ""}, ValueError, "out"),
        ({"config": 1}, TypeError, "config"),
        ({"weights": tmp_path}, FileNotFoundError, "not a file"),
    ]:
        with pytest.raises(error, match=message):
            aif.reproduce(**{"fast": True, "progress": False, **kw})
    assert run(condition="exo_valid")["condition"][0] == "exo-valid"
