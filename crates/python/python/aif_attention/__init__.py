"""An active-inference model of covert and overt visual attention.

The agent, the simulated world, the experiment configuration and the
experiments' lockstep runner of the Rust workspace, with NumPy arrays in
and out:

>>> import aif_attention as aif
>>> config = aif.Config()
>>> config["agent.dt"]
0.4

``Config`` holds the experiment configuration (``cargo xtask config``),
``Agent`` a lockstep batch of agents, ``SimulatedWorld`` the scene of the
experiments, ``run_trials`` and ``reproduce`` run the experiments and return
a dict of per-trial NumPy arrays, ``plan_trials`` gives the trials without
running them.
"""

from importlib.metadata import PackageNotFoundError, version

from ._native import (
    MAX_BATCH,
    WEIGHTS_DIR_VAR,
    Agent,
    Config,
    SimulatedWorld,
    default_weights,
    plan_trials,
    reproduce,
    run_trials,
)

try:
    __version__ = version("aif-attention")
except PackageNotFoundError:  # imported from a source tree, not installed
    __version__ = "unknown"

#: The Posner conditions, in report order.
CONDITIONS = ("endo-valid", "endo-invalid", "exo-valid", "exo-invalid")
#: The reach task's action modes, as ``run_trials`` names them.
REACH = ("reach-bottom-up", "reach-top-down")
#: The action modes of ``Agent.step``.
MODES = ("none", "bottom-up", "top-down")

__all__ = [
    "Agent",
    "CONDITIONS",
    "Config",
    "MAX_BATCH",
    "MODES",
    "REACH",
    "SimulatedWorld",
    "WEIGHTS_DIR_VAR",
    "__version__",
    "default_weights",
    "plan_trials",
    "reproduce",
    "run_trials",
]
