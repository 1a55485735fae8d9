"""The one interface every aircraft backend offers, so learning code never knows which aircraft it flies."""

from __future__ import annotations

from typing import Any, Protocol

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]


class Aircraft(Protocol):
    """A batch of N aircraft: reset to trims, hold/step normalised commands, observe 18 columns."""

    name: str
    dt_s: float
    t_s: float
    params: Any

    @property
    def n(self) -> int: ...

    @property
    def trim_commands(self) -> FloatArray: ...

    def reset_to(self, vt_fps: npt.ArrayLike, h_ft: npt.ArrayLike) -> FloatArray: ...

    def hold(self, commands: FloatArray) -> None: ...

    def step(self, commands: FloatArray, n_steps: int = 1) -> None: ...

    def observation(self) -> FloatArray: ...
