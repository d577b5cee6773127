"""Type stubs of aif_attention (the native module aif_attention._native)."""

import os
from typing import Dict, Iterator, List, Optional, Sequence, Tuple, Union

import numpy as np
import numpy.typing as npt

__version__: str

#: The environment variable naming a directory with the weight files.
WEIGHTS_DIR_VAR: str
#: Most agents in one Agent.
MAX_BATCH: int
CONDITIONS: Tuple[str, str, str, str]
REACH: Tuple[str, str]
MODES: Tuple[str, str, str]

_Path = Union[str, "os.PathLike[str]"]
_Value = Union[bool, int, float, str, List["_Value"], Dict[str, "_Value"]]
_F32 = npt.NDArray[np.float32]
_F64 = npt.NDArray[np.float64]

class Config:
    """The experiment configuration (``cargo xtask config``), with item
    access to every dotted key; setting a key raises ``TypeError`` for a
    value of the wrong type, ``ValueError`` (naming the key) for one that
    ``cargo xtask config --check`` refuses, ``KeyError`` for an unknown key.
    """

    def __init__(self) -> None: ...
    @staticmethod
    def default() -> "Config": ...
    @staticmethod
    def from_toml(path: _Path) -> "Config": ...
    @staticmethod
    def from_toml_str(text: str) -> "Config": ...
    def to_toml(self) -> str: ...
    def keys(self) -> List[str]: ...
    def to_dict(self) -> Dict[str, _Value]: ...
    def copy(self) -> "Config": ...
    def __copy__(self) -> "Config": ...
    def __deepcopy__(self, memo: object) -> "Config": ...
    def __getitem__(self, key: str) -> _Value: ...
    def __setitem__(self, key: str, value: _Value) -> None: ...
    def __contains__(self, key: str) -> bool: ...
    def __iter__(self) -> Iterator[str]: ...
    def __len__(self) -> int: ...
    def __eq__(self, other: object) -> bool: ...

class Agent:
    """A lockstep batch of ``batch`` agents. Images: float32 ``(batch, 3, 32,
    32)``; cue senses: float64 ``(batch, 3)``; camera senses: float64
    ``(batch, 2)`` (pitch, yaw in degrees)."""

    def __init__(
        self,
        config: Optional[Config] = None,
        *,
        weights: Optional[_Path] = None,
        batch: Optional[int] = None,
        task: str = "posner",
        fast: bool = False,
    ) -> None: ...
    def init(self, image: _F32, cue: _F64, camera: _F64) -> None: ...
    def step(
        self,
        image: _F32,
        cue: _F64,
        camera: _F64,
        mode: Union[str, Sequence[str], None] = None,
    ) -> _F64:
        """One step; returns the actions, float64 ``(batch, 2)``."""
    def free_energy(
        self,
        image: Optional[_F32] = None,
        cue: Optional[_F64] = None,
        camera: Optional[_F64] = None,
    ) -> _F64:
        """Free energy per agent, float64 ``(batch,)``."""
    @property
    def beliefs(self) -> Optional[_F64]:
        """float64 ``(batch, 2, 16)``; None before ``init``."""
    @property
    def prediction(self) -> Optional[_F64]:
        """float64 ``(batch, 3, 32, 32)``; None before the first step."""
    @property
    def visual_precision(self) -> Optional[_F64]:
        """float64 ``(batch, 32, 32)``; None before the first step."""
    @property
    def detected(self) -> Optional[npt.NDArray[np.bool_]]:
        """bool ``(batch,)``; None before ``init``."""
    @property
    def actions(self) -> Optional[_F64]:
        """float64 ``(batch, 2)``; None before ``init``."""
    @property
    def batch(self) -> int: ...
    @property
    def config(self) -> Config: ...
    @property
    def task(self) -> str: ...
    @property
    def weights(self) -> str: ...

class SimulatedWorld:
    """The experiments' scene with the camera model of ``task``'s code
    state; ``render()`` returns one agent's senses as a batch of one."""

    def __init__(
        self,
        config: Optional[Config] = None,
        *,
        seed: Optional[int] = None,
        task: str = "posner",
    ) -> None: ...
    def render(self) -> Tuple[_F32, _F64, _F64]:
        """(image ``(1, 3, 32, 32)`` float32, cue ``(1, 3)``, camera ``(1, 2)``)."""
    def apply(self, action: Union[_F64, Sequence[float]]) -> None: ...
    def place_sphere(self, position: Union[_F64, Sequence[float]]) -> None: ...
    def park_sphere(self) -> None: ...
    def show_cue(self, position: Union[_F64, Sequence[float]]) -> None: ...
    def set_cue(self, sense: Union[_F64, Sequence[float]]) -> None: ...
    def hide_cue(self) -> None: ...
    def set_orientation(self, orientation: Union[_F64, Sequence[float]]) -> None: ...
    @property
    def orientation(self) -> _F64: ...
    @property
    def camera_model(self) -> str: ...
    @property
    def dt(self) -> float: ...
    @property
    def steps(self) -> int: ...

#: run_trials' and reproduce's result: ``trial`` (int64), ``condition``
#: (str), ``ctoa`` (int64, -1 for reach trials), ``seed`` (uint64),
#: ``cue_x/y/z``, ``target_x/y/z``, ``target_distance_px``, ``rt`` and
#: ``reach_time`` (float64; NaN for a miss or where it does not apply).
Trials = Dict[str, np.ndarray]

def run_trials(
    condition: Union[str, Sequence[str], None] = None,
    ctoa: Union[int, Sequence[int], None] = None,
    n: Optional[int] = None,
    seed: Optional[int] = None,
    *,
    config: Optional[Config] = None,
    weights: Optional[_Path] = None,
    fast: bool = False,
    progress: bool = True,
) -> Trials: ...
def plan_trials(
    condition: Union[str, Sequence[str], None] = None,
    ctoa: Union[int, Sequence[int], None] = None,
    n: Optional[int] = None,
    seed: Optional[int] = None,
    *,
    config: Optional[Config] = None,
) -> Trials:
    """The trials run_trials would run: ``trial``, ``condition``, ``ctoa``,
    ``seed``, ``cue_x/y/z``, ``target_x/y/z``."""

def reproduce(
    out: Optional[_Path] = None,
    *,
    fast: bool = False,
    trials: Optional[int] = None,
    seed: Optional[int] = None,
    config: Optional[Config] = None,
    weights: Optional[_Path] = None,
    force: bool = False,
    progress: bool = True,
) -> Trials: ...
def default_weights(fast: bool = False) -> str: ...
