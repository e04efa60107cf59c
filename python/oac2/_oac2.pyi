"""Type stubs of the extension module (the PyO3 layer; use oac2.explore / oac2.envs)."""

from typing import Any

import numpy as np
from numpy.typing import NDArray

__version__: str
TASK_IDS: list[str]

class ExploreError(ValueError):
    """An exploration problem that cannot be solved."""

    state: int | None
    field: str | None
    index: int | None
    kind: str

class EnvError(ValueError):
    """A bad environment input or option."""

    index: int | None
    field: str | None
    kind: str

def explore_solve(
    mean: NDArray[Any],
    std: NDArray[Any],
    grad: NDArray[Any],
    hess: NDArray[Any] | None,
    delta: float,
    min_entropy: float,
    method: str,
    strict: bool,
) -> dict[str, NDArray[Any]]: ...

class BatchEnv:
    def __init__(self, env_id: str, num_envs: int, options: list[tuple[str, str]]) -> None: ...
    @property
    def num_envs(self) -> int: ...
    @property
    def obs_dim(self) -> int: ...
    @property
    def act_dim(self) -> int: ...
    @property
    def nq(self) -> int: ...
    @property
    def nv(self) -> int: ...
    @property
    def term_names(self) -> list[str]: ...
    @property
    def action_low(self) -> list[float]: ...
    @property
    def action_high(self) -> list[float]: ...
    @property
    def frame_skip(self) -> int: ...
    @property
    def timestep(self) -> float: ...
    @property
    def unstable_resets(self) -> int: ...
    def set_autoreset_mode(self, mode: str) -> None: ...
    def reset(
        self, seed: int | None, mask: NDArray[np.bool_] | None, obs: NDArray[np.float64]
    ) -> None: ...
    def step(
        self,
        actions: NDArray[Any],
        obs: NDArray[np.float64],
        final_obs: NDArray[np.float64],
        reward: NDArray[np.float64],
        terminated: NDArray[np.bool_],
        truncated: NDArray[np.bool_],
        terms: NDArray[np.float64],
        reset_step: NDArray[np.bool_],
    ) -> None: ...
    def reset_info(self, index: int) -> list[tuple[str, float]]: ...
    def observe(self, index: int, obs: NDArray[np.float64]) -> None: ...
    def set_state(self, index: int, qpos: NDArray[Any], qvel: NDArray[Any]) -> None: ...
    def get_state(self, index: int) -> tuple[NDArray[np.float64], NDArray[np.float64]]: ...
