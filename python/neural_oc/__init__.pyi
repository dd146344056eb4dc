"""Type stubs of neural_oc (the compiled module neural_oc._neural_oc)."""

import os
from pathlib import Path
from typing import Any, Callable, Dict, List, Optional, Sequence, Tuple, Union, overload

import numpy as np
import numpy.typing as npt

_Path = Union[str, "os.PathLike[str]"]
_Array = npt.ArrayLike
_Shock = Union[str, Tuple[float, Sequence[float]]]
_Size = Union[str, Tuple[int, int]]
# safety_filter=: off, the run's [safety_filter] (True), or a dict of its keys (gamma, margin,
# reach, max_splits) that replace the run's.
_Filter = Union[bool, Dict[str, float], None]

class Error(Exception):
    """Every error of neural_oc (the CLI's message)."""

class ConfigError(Error):
    file: Optional[str]
    key: Optional[str]

class CheckpointError(Error):
    path: str

class DeviceError(Error): ...
class DimensionError(Error): ...
class InvalidInputError(Error): ...
class LockedError(Error): ...
class DivergedError(Error): ...
class TooLargeError(Error): ...
class NonFiniteResultError(Error): ...

class IoError(Error):
    path: str

class Controller:
    """The feedback law of a trained run; x of shape (d,) or (n, d), float32 or float64."""

    @property
    def state_dim(self) -> int: ...
    @property
    def control_dim(self) -> int: ...
    def control(self, t: float, x: _Array) -> np.ndarray:
        """u*(t, x): shape (c,) or (n, c), the dtype of x (a batch as matrix products)."""
    def value(self, t: float, x: _Array) -> Union[np.floating[Any], np.ndarray]:
        """Φ(x, t): shape () or (n,)."""
    def gradient(self, t: float, x: _Array) -> np.ndarray:
        """∇ₛΦ = (∇ₓΦ, ∂ₜΦ): shape (d+1,) or (n, d+1)."""
    def step(self, t: float, x: _Array, dt: float) -> np.ndarray:
        """One RK4 step of the closed loop: the new state, shaped as x. With the safety filter
        (``Run.controller(safety_filter=True)``) a step that would step over a barrier is done
        as half steps instead, each state of a batch on its own."""

class Run:
    """A run directory (from train or import_weights)."""

    def __init__(self, path: _Path, *, device: Optional[str] = None) -> None: ...
    @property
    def path(self) -> Path: ...
    @property
    def config(self) -> Dict[str, Any]: ...
    def metrics(self) -> List[Dict[str, Any]]: ...
    def eval(
        self,
        x0: Optional[Sequence[float]] = None,
        nt: int = 50,
        shock: Optional[_Shock] = None,
        last: bool = False,
    ) -> Dict[str, Any]: ...
    def eval_states(
        self,
        x: _Array,
        nt: int = 50,
        shock: Optional[_Shock] = None,
        last: bool = False,
    ) -> Dict[str, np.ndarray]:
        """eval's columns for each state of x (n, d): float64 arrays of shape (n,)."""
    def certify(self, safety_filter: _Filter = False) -> Dict[str, Any]:
        """The certify phase's check of the best parameters (eval --certify [--safety-filter] --json)."""
    def rollout(
        self, x0: Optional[Sequence[float]] = None, nt: int = 50
    ) -> Tuple[np.ndarray, np.ndarray, np.ndarray]: ...
    def baseline(
        self,
        x0: Optional[Sequence[float]] = None,
        *,
        t0: Optional[float] = None,
        nt: int = 50,
        shock: Optional[_Shock] = None,
        warm_start: bool = False,
        max_iters: int = 1000,
        out: Optional[_Path] = None,
    ) -> Dict[str, Any]:
        """`baseline --json`'s dict, with times (nt+1,), states (nt+1, d), controls (nt, c)."""
    def compare(
        self,
        *,
        nt: int = 50,
        warm_start: bool = False,
        safety_filter: _Filter = False,
        last: bool = False,
        out: Optional[_Path] = None,
    ) -> Dict[str, Any]:
        """`compare --json`'s dict: {"problem", "nt", "rows"}."""
    @overload
    def plot(
        self,
        path: _Path,
        *,
        x0: Optional[Sequence[float]] = None,
        nt: int = 50,
        shock: Optional[_Shock] = None,
        safety_filter: _Filter = False,
        baseline: Optional[_Path] = None,
        size: Optional[_Size] = None,
        last: bool = False,
        from_compare: None = None,
    ) -> Path:
        """One rollout drawn to path (.svg, .png, .gif); returns path."""
    @overload
    def plot(
        self,
        path: _Path,
        *,
        size: Optional[_Size] = None,
        from_compare: _Path,
    ) -> List[Path]:
        """Fig. 2 from a compare(out=...) folder into the folder path; returns the files."""
    def controller(self, *, safety_filter: _Filter = False) -> Controller: ...
    def resume(
        self,
        iters: Optional[int] = None,
        *,
        progress: bool = True,
        callback: Optional[Callable[[Dict[str, Any]], None]] = None,
        reset_optimizer: bool = False,
    ) -> "Run": ...
    def export(self, path: _Path, *, outputs: Optional[Sequence[str]] = None) -> None: ...

def train(
    config: Union[None, _Path, Dict[str, Any]] = None,
    *,
    out: Optional[_Path] = None,
    iters: Optional[int] = None,
    seed: Optional[int] = None,
    device: Optional[str] = None,
    progress: bool = True,
    callback: Optional[Callable[[Dict[str, Any]], None]] = None,
) -> Run: ...
def import_weights(
    file: _Path,
    out: _Path,
    config: Optional[_Path] = None,
    *,
    problem: Optional[str] = None,
    alph: Optional[Sequence[float]] = None,
    device: Optional[str] = None,
) -> Run: ...
def scenarios() -> List[str]: ...
