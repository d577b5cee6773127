"""Agent.step throughput from Python at batch 1 and 64 beside the Rust
figures of `cargo xtask bench` (the eighth-width network): printed in the
run's summary as a ratio, not asserted."""

import json
import time

import numpy as np

import aif_attention as aif
from conftest import EIGHTH, REPORT, xtask


def python_steps_per_s(batch, seconds=0.5):
    """Agent steps per second of Agent.step on `batch` agents in the set-up
    of `cargo xtask bench`: the network alone (no calibration picture), the
    reach task's belief bounds, the sphere at Posner targets, no action;
    from the median step, as the bench takes it."""
    c = aif.Config()
    c["decoder.calibration"] = "none"
    c["posner.camera"] = "ideal"
    r = aif.plan_trials("exo-valid", ctoa=0, n=batch, config=c)
    images = []
    for k in range(batch):
        w = aif.SimulatedWorld(c)
        w.place_sphere([r[f"target_{a}"][k] for a in "xyz"])
        images.append(w.render()[0])
    image = np.concatenate(images)
    cue, camera = np.zeros((batch, 3)), np.zeros((batch, 2))
    agent = aif.Agent(c, weights=EIGHTH, batch=batch, task="reach")
    agent.init(image, cue, camera)
    agent.step(image, cue, camera)
    times, started = [], time.perf_counter()
    while len(times) < 5 or time.perf_counter() - started < seconds:
        t = time.perf_counter()
        agent.step(image, cue, camera)
        times.append(time.perf_counter() - t)
    return batch / float(np.median(times))


def test_step_throughput_against_rust():
    ours = {b: python_steps_per_s(b) for b in (1, 64)}
    rust = json.loads(xtask("bench", "--json", "--batch", 64).strip().splitlines()[-1])
    for b in (1, 64):
        theirs = rust[f"eighth_steps_per_s_batch{b}"]
        assert ours[b] > 0 and theirs > 0
        REPORT.append(
            f"Agent.step, eighth-width network, batch {b:>2}: Python {ours[b]:8.0f} agent steps/s, "
            f"Rust (cargo xtask bench) {theirs:8.0f}: ratio {ours[b] / theirs:.2f}"
        )
