"""Config: defaults, TOML in and out, item access to every key, and the
same validation as `cargo xtask config --check`."""

import copy
import math

import numpy as np
import pytest

import aif_attention as aif
from conftest import xtask


def test_default_is_the_printed_default():
    c = aif.Config()
    assert c == aif.Config.default()
    assert c["agent.dt"] == 0.4
    assert c["trials_per_condition"] == 200
    assert c["ctoas"] == [0, 100, 200, 300, 400, 500, 600]
    assert c["agent.convention"] == "reference"
    assert "reference" in repr(c)
    # the document `cargo xtask config --print-default` prints is this one
    printed = xtask("config", "--print-default")
    assert aif.Config.from_toml_str(printed) == c
    try:
        import tomllib  # Python 3.11 on
    except ImportError:
        return
    assert tomllib.loads(printed) == tomllib.loads(c.to_toml())


def test_toml_round_trip(tmp_path):
    c = aif.Config()
    c["seed"] = 11
    c["agent.convention"] = "exact"
    path = tmp_path / "c.toml"
    path.write_text(c.to_toml())
    assert aif.Config.from_toml(path) == c
    assert aif.Config.from_toml(str(path)) == c
    assert aif.Config.from_toml_str(c.to_toml()) == c
    assert aif.Config.from_toml(path) != aif.Config()
    # and `cargo xtask config --check` takes what to_toml wrote
    assert "exact convention" in xtask("config", "--check", path)


def test_from_toml_errors(tmp_path):
    with pytest.raises(FileNotFoundError, match="nope.toml"):
        aif.Config.from_toml(tmp_path / "nope.toml")
    with pytest.raises(TypeError):
        aif.Config.from_toml(3)
    with pytest.raises(ValueError, match="dtt"):
        aif.Config.from_toml_str("[agent]\ndtt = 0.1\n")
    with pytest.raises(ValueError, match="trials_per_condition"):
        aif.Config.from_toml_str("trials_per_condition = 0\n")
    with pytest.raises(ValueError):
        aif.Config.from_toml_str("this is not toml")
    # a partial document keeps the defaults of the keys it leaves out
    partial = aif.Config.from_toml_str("seed = 5\n")
    assert partial["seed"] == 5 and partial["agent.dt"] == 0.4


def test_keys_iteration_and_tables():
    c = aif.Config()
    keys = c.keys()
    assert list(c) == keys and len(c) == len(keys)
    for k in ["agent.dt", "posner.camera", "reach.positions.y", "decoder.calibration", "timeline.init_steps"]:
        assert k in keys and k in c
    assert "agent.dtt" not in c
    assert len(set(keys)) == len(keys)
    agent = c["agent"]
    assert isinstance(agent, dict) and agent["dt"] == 0.4
    assert c.to_dict()["agent"]["visual"] == c["agent.visual"]
    with pytest.raises(TypeError, match="table"):
        c["agent"] = {"dt": 0.1}


def test_every_key_reads_and_writes_back():
    c = aif.Config()
    for key in c.keys():
        value = c[key]
        c[key] = value
        assert c[key] == value or (isinstance(value, float) and math.isnan(value)), key
    assert c == aif.Config()


def wrong_type(value):
    """A value of another type than `value`'s."""
    if isinstance(value, bool):
        return 1
    if isinstance(value, int):
        return 1.5
    if isinstance(value, float):
        return "1.0"
    if isinstance(value, str):
        return 1
    if isinstance(value, list):
        return 3
    raise AssertionError(value)


def test_every_key_refuses_a_wrong_type():
    c = aif.Config()
    for key in c.keys():
        with pytest.raises(TypeError, match=f"config\\['{key}'\\]"):
            c[key] = wrong_type(c[key])
    assert c == aif.Config(), "a refused value leaves the config unchanged"
    with pytest.raises(TypeError):
        c["agent.dt"] = True
    with pytest.raises(TypeError):
        c["ctoas"] = [0, 100.5]


def test_unknown_keys():
    c = aif.Config()
    with pytest.raises(KeyError, match="dtt"):
        c["agent.dtt"]
    with pytest.raises(KeyError, match="nope"):
        c["nope"] = 1
    with pytest.raises(KeyError):
        c["agent.dt.more"]
    with pytest.raises(TypeError):
        c[3]


def test_numpy_values_and_copies():
    c = aif.Config()
    c["agent.dt"] = np.float64(0.3)
    c["trials_per_condition"] = np.int64(7)
    c["ctoas"] = np.array([0, 100])
    c["agent.channel_weights"] = np.array([1.0, 0.5, 1.0])
    c["agent.cue_precision"] = 1  # an int for a number
    assert c["agent.dt"] == 0.3 and c["trials_per_condition"] == 7
    assert c["ctoas"] == [0, 100] and c["agent.cue_precision"] == 1.0
    d = c.copy()
    d["seed"] = 9
    assert c["seed"] == 0 and copy.copy(c) == c and copy.deepcopy(c) == c


# Values `cargo xtask config --check` refuses, each with its key.
BAD = [
    ("agent.dt", -1.0),
    ("agent.dt", float("nan")),
    ("agent.dt", 11.0),
    ("trials_per_condition", 0),
    ("reach_trials", 10**9),
    ("ctoas", [200]),
    ("ctoas", [100, 100]),
    ("seed", -1),
    ("batch_size", 0),
    ("agent.convention", "bogus"),
    ("agent.channel_weights", [1.0, 1.0]),
    ("agent.channel_weights", [0.0, 0.0, 0.0]),
    ("agent.detection_threshold", -1.0),
    ("agent.action.limit", 0.0),
    ("agent.visual.rbf_width", -2.0),
    ("posner.camera", "fast"),
    ("posner.positions.y", [2.0, -2.0]),
    ("posner.ros_timing.steps_per_tick", 0),
    ("reach.whole_belief_bound", float("inf")),
    ("timeline.reach_radius", 0.0),
    ("timeline.max_target_steps", 0),
    ("decoder.calibration", "yes"),
]


def toml_text(key, value):
    """A one-key TOML document setting dotted `key` to `value`."""
    *table, leaf = key.split(".")

    def literal(v):
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, float):
            return "nan" if math.isnan(v) else ("inf" if v == math.inf else repr(v))
        if isinstance(v, str):
            return f'"{v}"'
        if isinstance(v, list):
            return "[" + ", ".join(literal(x) for x in v) + "]"
        return str(v)

    head = f"[{'.'.join(table)}]\n" if table else ""
    return f"{head}{leaf} = {literal(value)}\n"


@pytest.mark.parametrize("key,value", BAD, ids=[f"{k}={v}" for k, v in BAD])
def test_out_of_range_values_are_refused_as_config_check_does(key, value, tmp_path):
    c = aif.Config()
    with pytest.raises(ValueError, match=f"config\\['{key}'\\]"):
        c[key] = value
    assert c == aif.Config()
    text = toml_text(key, value)
    with pytest.raises(ValueError):
        aif.Config.from_toml_str(text)
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(AssertionError, match="failed"):
        xtask("config", "--check", path)


def test_good_values_are_taken_as_config_check_takes_them(tmp_path):
    good = [("agent.dt", 0.2), ("ctoas", [100, 300]), ("posner.camera", "ideal"), ("agent.convention", "exact")]
    for key, value in good:
        c = aif.Config()
        c[key] = value
        assert c[key] == value
        path = tmp_path / "good.toml"
        path.write_text(toml_text(key, value))
        assert aif.Config.from_toml(path) == c
        assert ": ok" in xtask("config", "--check", path)
