"""The examples: the Posner sweep runs, the ROS node's logic works without
ROS."""

import importlib.util
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import numpy as np

import aif_attention as aif
from conftest import EIGHTH, REPO

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


def test_posner_sweep_runs(tmp_path):
    figure = tmp_path / "posner.png"
    done = subprocess.run(
        [sys.executable, EXAMPLES / "posner.py", "--trials", "2", "--ctoas", "100", "300", "--fast", "--out", figure],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert done.returncode == 0, done.stderr
    lines = done.stdout.splitlines()
    assert lines[0].split() == ["CTOA", *aif.CONDITIONS]
    assert lines[1].startswith(" 100") and lines[2].startswith(" 300")
    try:
        import matplotlib  # noqa: F401
    except ImportError:
        assert "matplotlib is not installed" in done.stdout
    else:
        assert figure.is_file()


def readme_example():
    """The Python block of the README's "From Python" section."""
    text = (REPO / "README.md").read_text()
    section = text.split("## From Python", 1)[1].split("\n## ", 1)[0]
    return section.split("```python\n", 1)[1].split("```", 1)[0]


def test_the_readme_example_runs():
    code = readme_example()
    assert "aif_attention" in code
    done = subprocess.run(
        [sys.executable, "-c", code],
        capture_output=True,
        text=True,
        timeout=300,
        cwd=REPO,
    )
    assert done.returncode == 0, done.stderr
    lines = done.stdout.split("\n")[:-1]
    assert [line.split()[0] for line in lines] == ["exo-valid", "exo-invalid"], done.stdout
    means = [float(line.split()[1]) for line in lines]
    assert all(np.isfinite(m) and 1 <= m <= 1000 for m in means), means


def load_ros_node():
    spec = importlib.util.spec_from_file_location("ros_node", EXAMPLES / "ros_node.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_ros_node_imports_without_ros_and_steps_the_agent():
    ros_node = load_ros_node()
    assert "rclpy" not in sys.modules
    # a 64 x 48 bgr8 image, grey with a red patch below and right of the
    # centre, 4 bytes of row padding
    height, width, step = 48, 64, 64 * 3 + 4
    pixels = np.full((height, step), 204, dtype=np.uint8)
    for r in range(32, 40):
        for c in range(40, 48):
            pixels[r, 3 * c : 3 * c + 3] = [0, 0, 255]  # blue, green, red
    image = ros_node.image_to_array(height, width, "bgr8", step, pixels.tobytes())
    assert image.shape == (1, 3, 32, 32) and image.dtype == np.float32
    # rows 22-26 and columns 20-23 sample the patch
    assert image[0, 0, 24, 21] == 1.0 and image[0, 1, 24, 21] == 0.0 and image[0, 2, 24, 21] == 0.0
    assert image[0, 0, 20, 21] == np.float32(0.8)
    assert np.isclose(image[0, 0, 0, 0], 0.8)
    controller = ros_node.AttentionController(aif.Agent(task="reach", weights=EIGHTH), "bottom-up")
    controller.on_orientation(1.0, -2.0)
    for _ in range(30):
        pitch, yaw = controller.on_image(height, width, "bgr8", step, pixels.tobytes())
    # toward the patch: a larger pitch looks down, a smaller yaw turns right
    assert pitch > 1.0 and yaw < -2.0, (pitch, yaw)
    rgb = SimpleNamespace(height=2, width=2, encoding="rgb8", step=6, data=bytes(range(12)))
    small = ros_node.image_to_array(rgb.height, rgb.width, rgb.encoding, rgb.step, rgb.data)
    assert small.shape == (1, 3, 32, 32) and small[0, 0, 0, 0] == 0.0 and small[0, 2, 31, 31] == 11 / 255
