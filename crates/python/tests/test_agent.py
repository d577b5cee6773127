"""Agent: construction, every method and property, the weights' lookup,
and bad input for each argument."""

import numpy as np
import pytest

import aif_attention as aif
from conftest import EIGHTH


def senses(batch, positions=None):
    """The senses of `batch` worlds with the sphere at `positions` (ideal
    camera, so the image is that of the staged scene at once)."""
    c = aif.Config()
    c["posner.camera"] = "ideal"
    images, cues, cameras = [], [], []
    for b in range(batch):
        w = aif.SimulatedWorld(c, seed=b)
        if positions is not None:
            w.place_sphere(positions[b])
        image, cue, camera = w.render()
        images.append(image)
        cues.append(cue)
        cameras.append(camera)
    return np.concatenate(images), np.concatenate(cues), np.concatenate(cameras)


POSITIONS = [[4.0, 0.5, 1.2], [4.0, -1.0, 0.4], [4.0, 0.0, 1.0]]


@pytest.fixture(scope="module")
def three():
    return senses(3, POSITIONS)


def test_properties_before_and_after(three):
    a = aif.Agent(weights=EIGHTH, batch=3)
    assert a.batch == 3 and a.task == "posner" and a.weights.endswith("vae-eighth.bin")
    assert a.config == aif.Config() and "batch=3" in repr(a)
    for p in ["beliefs", "prediction", "visual_precision", "detected", "actions"]:
        assert getattr(a, p) is None, p
    a.init(*three)
    assert a.beliefs.shape == (3, 2, 16) and a.beliefs.dtype == np.float64
    # the cue and camera senses and the initial amplitude (2)
    assert np.array_equal(a.beliefs[:, 0, 0:3], three[1])
    assert np.array_equal(a.beliefs[:, 0, 3:5], three[2])
    assert np.all(a.beliefs[:, 0, 13] == 2.0) and np.all(a.beliefs[:, 1] == 0.0)
    assert a.prediction is None and a.visual_precision is None
    assert a.detected.dtype == np.bool_ and a.detected.shape == (3,)
    assert np.array_equal(a.actions, np.zeros((3, 2)))
    action = a.step(*three)
    assert action.shape == (3, 2) and action.dtype == np.float64 and np.all(action == 0)
    assert a.prediction.shape == (3, 3, 32, 32) and a.prediction.dtype == np.float64
    assert a.visual_precision.shape == (3, 32, 32) and np.all(a.visual_precision > 0)
    f = a.free_energy()
    assert f.shape == (3,) and f.dtype == np.float64 and np.all(np.isfinite(f))
    assert np.array_equal(a.free_energy(*three), f)


def test_a_batch_is_its_agents_stepped_alone(three):
    together = aif.Agent(weights=EIGHTH, batch=3)
    together.init(*three)
    for _ in range(5):
        together.step(*three)
    for b in range(3):
        alone = aif.Agent(weights=EIGHTH, batch=1)
        one = tuple(x[b : b + 1] for x in three)
        alone.init(*one)
        for _ in range(5):
            alone.step(*one)
        assert np.array_equal(alone.beliefs[0], together.beliefs[b]), b
        assert np.array_equal(alone.prediction[0], together.prediction[b]), b
        assert np.array_equal(alone.free_energy(), together.free_energy()[b : b + 1]), b


def test_the_agent_detects_a_sphere_in_view():
    s = senses(1, [[4.0, 0.3, 1.3]])
    a = aif.Agent(weights=EIGHTH)
    a.init(*senses(1))  # an empty scene first
    steps = 0
    while not a.detected[0] and steps < 300:
        a.step(*s)
        steps += 1
    assert a.detected[0], "no detection within 300 steps"
    assert a.beliefs[0, 0, 7] > a.config["agent.detection_threshold"]


def test_free_energy_leaves_the_state_as_it_was(three):
    plain, probed = aif.Agent(weights=EIGHTH, batch=3), aif.Agent(weights=EIGHTH, batch=3)
    plain.init(*three)
    probed.init(*three)
    probed.free_energy()
    for _ in range(4):
        plain.step(*three)
        probed.step(*three)
        prediction = probed.prediction
        probed.free_energy()
        probed.free_energy(*senses(3))
        assert np.array_equal(probed.prediction, prediction)
    assert np.array_equal(plain.beliefs, probed.beliefs)
    assert np.array_equal(plain.prediction, probed.prediction)
    with pytest.raises(ValueError, match="together"):
        probed.free_energy(three[0])


def test_modes(three):
    a = aif.Agent(weights=EIGHTH, batch=3, task="reach")
    assert a.task == "reach"
    a.init(*three)
    moved = np.zeros((3, 2))
    for _ in range(20):
        moved = a.step(*three, ["bottom-up", "none", "top-down"])
    assert np.any(moved[0] != 0) and np.all(moved[1] == 0)
    a.step(*three, "none")
    a.step(*three, mode=None)
    for bad, error in [
        ("sideways", ValueError),
        (["none", "none"], ValueError),
        (["none", "none", "up"], ValueError),
        (["none", "none", 3], TypeError),
        (3, TypeError),
    ]:
        with pytest.raises(error, match="mode"):
            a.step(*three, bad)


def test_non_contiguous_inputs_are_read_in_order(three):
    image, cue, camera = three
    flipped = image[:, :, ::-1, :]
    assert not flipped.flags["C_CONTIGUOUS"]
    a, b = aif.Agent(weights=EIGHTH, batch=3), aif.Agent(weights=EIGHTH, batch=3)
    a.init(flipped, cue, camera)
    b.init(np.ascontiguousarray(flipped), cue.copy(), camera.copy())
    assert np.array_equal(a.step(flipped, cue, camera), b.step(np.ascontiguousarray(flipped), cue, camera))
    assert np.array_equal(a.beliefs, b.beliefs)


def test_step_before_init(three):
    a = aif.Agent(weights=EIGHTH, batch=3)
    with pytest.raises(RuntimeError, match="init"):
        a.step(*three)
    with pytest.raises(RuntimeError, match="init"):
        a.free_energy()


def bad_senses(three):
    """(argument index, bad value, exception, message) for each argument."""
    image, cue, camera = three
    nan_image = image.copy()
    nan_image[1, 0, 5, 7] = np.nan
    inf_cue = cue.copy()
    inf_cue[2, 1] = np.inf
    return [
        (0, image.astype(np.float64), TypeError, "image must have dtype float32"),
        (0, image.tolist(), TypeError, "image must be a numpy.ndarray"),
        (0, image[:2], ValueError, r"image must have shape \(3, 3, 32, 32\), got \(2, 3, 32, 32\)"),
        (0, image[..., :31], ValueError, "image must have shape"),
        (0, image[0], ValueError, "image must have shape"),
        (0, nan_image, ValueError, r"image\[1, 0, 5, 7\] = nan"),
        (1, cue.astype(np.int64), TypeError, "cue must have dtype float64"),
        (1, cue[:, :2], ValueError, "cue must have shape"),
        (1, inf_cue, ValueError, r"cue\[2, 1\] = inf"),
        (1, None, TypeError, "cue"),
        (2, camera.astype(np.float32), TypeError, "camera must have dtype float64"),
        (2, camera.T, ValueError, "camera must have shape"),
        (2, np.full((3, 2), np.nan), ValueError, r"camera\[0, 0\] = nan"),
    ]


def test_bad_senses_name_their_argument(three):
    a = aif.Agent(weights=EIGHTH, batch=3)
    for method in ["init", "step", "free_energy"]:
        if method == "step":
            a.init(*three)
        for k, bad, error, message in bad_senses(three):
            if method == "free_energy" and bad is None:
                continue  # free_energy takes None for "the last senses"
            args = list(three)
            args[k] = bad
            with pytest.raises(error, match=message):
                getattr(a, method)(*args)
    # a refused call changes nothing
    before = a.beliefs
    for k, bad, error, _ in bad_senses(three):
        args = list(three)
        args[k] = bad
        with pytest.raises(error):
            a.step(*args)
    assert np.array_equal(a.beliefs, before)


def test_bad_constructor_arguments(tmp_path):
    for batch, error in [(0, ValueError), (-1, ValueError), (aif.MAX_BATCH + 1, ValueError), (1.5, TypeError), ("2", TypeError), (True, TypeError)]:
        with pytest.raises(error, match="batch"):
            aif.Agent(weights=EIGHTH, batch=batch)
    assert aif.Agent(weights=EIGHTH, batch=np.int64(2)).batch == 2
    with pytest.raises(ValueError, match="task"):
        aif.Agent(weights=EIGHTH, task="nope")
    with pytest.raises(TypeError, match="config"):
        aif.Agent("config.toml", weights=EIGHTH)
    with pytest.raises(TypeError):
        aif.Agent(weights=3)
    with pytest.raises(FileNotFoundError, match="nope.bin"):
        aif.Agent(weights=tmp_path / "nope.bin")
    with pytest.raises(FileNotFoundError, match="not a file"):
        aif.Agent(weights=tmp_path)
    junk = tmp_path / "junk.bin"
    junk.write_bytes(b"not a network")
    with pytest.raises(ValueError, match="weights"):
        aif.Agent(weights=junk)
    bad = aif.Config()
    bad["decoder.calibration"] = "none"
    assert aif.Agent(bad, weights=EIGHTH).config["decoder.calibration"] == "none"


def test_default_weights(tmp_path, monkeypatch):
    # the source tree the package was built from holds the shipped networks
    assert aif.default_weights().endswith("vae-paper.bin")
    assert aif.default_weights(fast=True).endswith("vae-eighth.bin")
    assert aif.Agent(fast=True).weights == aif.default_weights(fast=True)
    # the environment variable comes first
    (tmp_path / "vae-eighth.bin").write_bytes(EIGHTH.read_bytes())
    monkeypatch.setenv(aif.WEIGHTS_DIR_VAR, str(tmp_path))
    assert aif.default_weights(fast=True) == str(tmp_path / "vae-eighth.bin")
    assert aif.Agent(fast=True).weights == str(tmp_path / "vae-eighth.bin")
    # and a directory without the file is passed over, naming it
    monkeypatch.setenv(aif.WEIGHTS_DIR_VAR, str(tmp_path / "empty"))
    assert aif.default_weights(fast=True).endswith("weights/vae-eighth.bin")


def test_a_rust_panic_reaches_python_as_a_runtime_error():
    from aif_attention import _native

    # PyO3 would raise PanicException, a BaseException, without the guard
    with pytest.raises(RuntimeError, match="internal error.*boom"):
        _native._panic_inside_guard("boom")
