"""SimulatedWorld: rendering, staging, the camera models, and bad input."""

import numpy as np
import pytest

import aif_attention as aif

GREY = np.float32(0.8)


def ideal(noise=None):
    c = aif.Config()
    c["posner.camera"] = "ideal"
    if noise is not None:
        c["agent.action.noise_variance"] = noise
    return c


def test_render_gives_one_agents_senses():
    w = aif.SimulatedWorld()
    assert w.camera_model == "ros" and w.dt == 0.4 and w.steps == 0
    image, cue, camera = w.render()
    assert image.shape == (1, 3, 32, 32) and image.dtype == np.float32
    assert cue.shape == (1, 3) and cue.dtype == np.float64
    assert camera.shape == (1, 2) and camera.dtype == np.float64
    assert np.all(image == GREY) and np.all(cue == 0) and np.all(camera == 0)
    assert w.steps == 1 and "ros" in repr(w)


def test_place_and_park_the_sphere():
    w = aif.SimulatedWorld(ideal())
    assert w.camera_model == "ideal"
    w.place_sphere([4.0, 0.0, 1.0])  # straight ahead
    image = w.render()[0][0]
    assert image[0, 16, 16] > 0.9 and image[1, 16, 16] < 0.1
    assert image[0, 0, 0] == GREY
    w.park_sphere()
    assert np.all(w.render()[0] == GREY)
    w.place_sphere(np.array([4.0, 1.0, 1.0]))  # to the left
    image = w.render()[0][0]
    assert image[0, 16, :16].sum() > image[0, 16, 16:].sum()


def test_the_ros_camera_latches_the_image_every_second_step():
    w = aif.SimulatedWorld()
    w.render()  # step 0: latched
    w.place_sphere([4.0, 0.0, 1.0])
    assert np.all(w.render()[0] == GREY), "step 1 keeps the latched image"
    assert w.render()[0][0, 0, 16, 16] > 0.9, "step 2 latches the new one"


def test_cue():
    w = aif.SimulatedWorld()
    w.show_cue([4.0, 0.0, 1.0])
    assert np.allclose(w.render()[1], [[0.0, 0.0, 1.0]])
    w.show_cue([4.0, 1.0, 2.0])
    u, v, strength = w.render()[1][0]
    assert u < 0 and v < 0 and strength == 1.0  # left and up of the centre
    w.hide_cue()
    assert np.all(w.render()[1] == 0)
    w.set_cue([0.25, -0.5, 1.0])
    assert np.array_equal(w.render()[1], [[0.25, -0.5, 1.0]])


def test_apply_moves_the_camera():
    w = aif.SimulatedWorld(ideal(noise=0.0))
    w.apply(np.array([[1.0, 2.0]]))
    assert np.allclose(w.orientation, [0.4, 0.8])
    assert np.allclose(w.render()[2], [[0.4, 0.8]])
    w.set_orientation([0.0, 10.0])
    assert np.allclose(w.orientation, [0.0, 10.0])
    # with action noise: the same seed the same draws, another seed others
    a, b, c = (aif.SimulatedWorld(ideal(), seed=s) for s in (5, 5, 6))
    for w in (a, b, c):
        w.apply([1.0, 1.0])
    assert np.array_equal(a.orientation, b.orientation)
    assert not np.array_equal(a.orientation, c.orientation)
    assert np.allclose(a.orientation, [0.4, 0.4], atol=0.05)


def test_the_ros_camera_moves_at_its_rate():
    w = aif.SimulatedWorld(task="reach")
    w.render()
    w.apply([0.0, 50.0])  # desired yaw: 20 degrees
    for _ in range(4):
        w.render()
    yaw = w.orientation[1]
    assert 0.0 < yaw < 20.0, yaw


def test_bad_input_names_the_argument():
    w = aif.SimulatedWorld()
    for method, arg in [("place_sphere", "position"), ("show_cue", "position"), ("set_cue", "sense")]:
        f = getattr(w, method)
        with pytest.raises(TypeError, match=arg):
            f("x")
        with pytest.raises(ValueError, match=arg):
            f([1.0, 2.0])
        with pytest.raises(ValueError, match=arg):
            f([4.0, float("nan"), 1.0])
        with pytest.raises(TypeError, match=arg):
            f(np.zeros(3, dtype=np.float32))
        with pytest.raises(TypeError, match=arg):
            f([4.0, "a", 1.0])
        with pytest.raises(ValueError, match=arg):
            f(np.zeros((2, 3)))
    with pytest.raises(ValueError, match="behind the camera"):
        w.show_cue([-1.0, 0.0, 1.0])
    for bad, error in [([1.0], ValueError), ([1.0, np.inf], ValueError), (None, TypeError), (np.zeros(2, dtype=int), TypeError)]:
        with pytest.raises(error, match="action"):
            w.apply(bad)
    with pytest.raises(ValueError, match="orientation"):
        w.set_orientation([np.nan, 0.0])
    for seed, error in [(-1, ValueError), (2**64, ValueError), (1.5, TypeError), ("1", TypeError)]:
        with pytest.raises(error, match="seed"):
            aif.SimulatedWorld(seed=seed)
    assert aif.SimulatedWorld(seed=2**64 - 1).steps == 0
    with pytest.raises(ValueError, match="task"):
        aif.SimulatedWorld(task="other")
    with pytest.raises(TypeError, match="config"):
        aif.SimulatedWorld(3)
