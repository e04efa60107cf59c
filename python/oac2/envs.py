"""Batched MuJoCo v5 tasks as a ``gymnasium.vector.VectorEnv``.

``make_vec("Hopper-v5", 64)`` steps 64 Hoppers in parallel in the Rust core (one ``MjModel``,
64 ``MjData``, rayon, GIL released) with Gymnasium v5 semantics: the same observations,
rewards, flags and reward terms as ``gymnasium.make_vec("Hopper-v5", 64)`` from the same
states and actions (bit for bit on MuJoCo 3.17.0). Reset noise comes from per-instance ChaCha
streams, not NumPy's generator, so episodes start from other (equally distributed) states;
:meth:`MujocoVectorEnv.set_state` puts any instance in a given state.

Importing the module registers the tasks with Gymnasium as ``oac2/<id>``
(:func:`register_envs`): ``gymnasium.make_vec("oac2/Hopper-v5", 64)`` is ``make_vec``.
"""

from __future__ import annotations

import operator
from typing import Any, SupportsFloat, SupportsIndex

import numpy as np
from gymnasium import spaces
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space
from numpy.typing import ArrayLike, NDArray

from ._native import EnvError, _oac2

__all__ = ["NAMESPACE", "TASK_IDS", "EnvError", "MujocoVectorEnv", "make_vec", "register_envs"]

TASK_IDS: tuple[str, ...] = tuple(_oac2.TASK_IDS)
"""The environment ids :func:`make_vec` knows."""

NAMESPACE = "oac2"
"""Gymnasium's namespace of the ids :func:`register_envs` adds (``"oac2/Hopper-v5"``, ...)."""

# Reward terms Gymnasium reports as Python ints (an int64 column in a vector env's infos).
_INT_TERMS = {("InvertedPendulum-v5", "reward_survive")}


def _error(message: str, field: str, kind: str, index: int | None = None) -> EnvError:
    err = EnvError(message)
    err.index, err.field, err.kind = index, field, kind
    return err


def _num_envs(value: Any) -> int:
    """``num_envs`` as an integer from 1 to ``MAX_INSTANCES`` (a float is refused, not
    truncated; a count that would not fit the extension's ``usize`` is refused by name)."""
    try:
        n = operator.index(value)
    except TypeError:
        raise _error(
            f"invalid environment option `num_envs` = {value!r}: an integer", "num_envs", "invalid_option"
        ) from None
    if not 1 <= n <= _oac2.MAX_INSTANCES:
        raise _error(
            f"invalid environment option `num_envs` = {n}: between 1 and {_oac2.MAX_INSTANCES} (2^20)",
            "num_envs",
            "invalid_option",
        )
    return n


def _real_array(value: ArrayLike, field: str) -> NDArray[Any]:
    """``value`` as a float32/float64 array (other real dtypes become float64). Complex input
    is refused (casting would drop the imaginary part); so are strings and objects."""
    a = np.asarray(value)
    if a.dtype == np.float32 or a.dtype == np.float64:
        return a
    if a.dtype.kind not in "biuf":
        raise TypeError(f"{field} must be a real numeric array, got dtype {a.dtype}")
    return a.astype(np.float64)


def _option_text(value: Any) -> str:
    """A task option as the Rust option parser reads it."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (tuple, list, np.ndarray)):
        return ",".join(repr(float(v)) for v in value)
    if isinstance(value, (float, np.floating)):
        return repr(float(value))
    if isinstance(value, (int, np.integer)):
        return str(int(value))
    return str(value)


class MujocoVectorEnv(VectorEnv[NDArray[np.float64], NDArray[Any], NDArray[Any]]):
    """``num_envs`` instances of one MuJoCo v5 task; build it with :func:`make_vec`.

    Spaces are Gymnasium's: observations ``Box(-inf, inf, (obs_dim,), float64)``, actions
    ``Box(ctrlrange, float32)``, batched with ``gymnasium.vector.utils.batch_space``.
    ``metadata["autoreset_mode"]`` is the :class:`gymnasium.vector.AutoresetMode` in use.
    """

    metadata: dict[str, Any] = {"autoreset_mode": AutoresetMode.NEXT_STEP, "render_modes": []}

    def __init__(
        self,
        env_id: str,
        num_envs: SupportsIndex,
        *,
        seed: int | None = None,
        autoreset_mode: str | AutoresetMode = AutoresetMode.NEXT_STEP,
        copy: bool = True,
        **task_options: Any,
    ) -> None:
        """See :func:`make_vec`."""
        options = [(str(k), _option_text(v)) for k, v in task_options.items()]
        self._env: _oac2.BatchEnv | None = _oac2.BatchEnv(env_id, _num_envs(num_envs), options)
        env = self._env
        self.env_id = env_id
        self.num_envs = env.num_envs
        self.autoreset_mode = (
            autoreset_mode if isinstance(autoreset_mode, AutoresetMode) else AutoresetMode(autoreset_mode)
        )
        env.set_autoreset_mode(self.autoreset_mode.value)
        self.metadata = {**self.metadata, "autoreset_mode": self.autoreset_mode}
        if not isinstance(copy, (bool, np.bool_)):
            raise TypeError(f"copy must be a bool, got {type(copy).__name__}")
        self.copy = bool(copy)
        self.render_mode = None
        self.single_observation_space = spaces.Box(-np.inf, np.inf, (env.obs_dim,), np.float64)
        self.single_action_space = spaces.Box(
            np.asarray(env.action_low, dtype=np.float32),
            np.asarray(env.action_high, dtype=np.float32),
            dtype=np.float32,
        )
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self.term_names: tuple[str, ...] = tuple(env.term_names)
        """The reward terms each step reports in ``infos`` (Gymnasium's ``info`` keys)."""
        n, od = self.num_envs, env.obs_dim
        self._obs = np.zeros((n, od), dtype=np.float64)
        self._final_obs = np.zeros((n, od), dtype=np.float64)
        self._rewards = np.zeros(n, dtype=np.float64)
        self._terminations = np.zeros(n, dtype=np.bool_)
        self._truncations = np.zeros(n, dtype=np.bool_)
        self._terms = np.zeros((n, len(self.term_names)), dtype=np.float64)
        self._reset_rows = np.zeros(n, dtype=np.bool_)
        self._ended = np.zeros(n, dtype=np.bool_)
        self._f32_actions = False
        if seed is None:
            seed = int(np.random.SeedSequence().entropy) % 2**64  # type: ignore[arg-type]
        self._first_seed: int | None = self._check_seed(seed)
        self._reset_keys = tuple(k for k, _ in env.reset_info(0))

    # -- helpers ---------------------------------------------------------------------------

    def _live(self) -> _oac2.BatchEnv:
        if self._env is None:
            raise _error("the environment is closed", "env", "closed")
        return self._env

    @staticmethod
    def _check_seed(seed: Any) -> int:
        if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)):
            raise TypeError(f"seed must be an int or None, got {type(seed).__name__}")
        if not 0 <= int(seed) < 2**64:
            raise _error(f"seed must be in [0, 2**64), got {seed}", "seed", "invalid_option")
        return int(seed)

    def _column(self, name: str, values: NDArray[np.float64]) -> NDArray[Any]:
        """A term's column in the dtype Gymnasium's infos give it."""
        if (self.env_id, name) in _INT_TERMS:
            return values.astype(np.int64)
        if name == "reward_ctrl" and self._f32_actions:
            # NumPy computes weight * sum(square(action)) in float32 for float32 actions (the
            # Rust core does the same arithmetic, so the value is exact in float32).
            return values.astype(np.float32)
        return values

    def _reset_infos(self, rows: NDArray[np.bool_], infos: dict[str, Any]) -> None:
        """Adds the reset ``info`` of the instances in ``rows`` (Gymnasium's layout: a value
        array and a ``_key`` mask per key)."""
        if not self._reset_keys or not rows.any():
            return
        env = self._live()
        idx = np.flatnonzero(rows)
        for key in self._reset_keys:
            if key not in infos:
                infos[key] = self._column(key, np.zeros(self.num_envs, dtype=np.float64))
                infos["_" + key] = np.zeros(self.num_envs, dtype=np.bool_)
        for i in idx:
            for key, value in env.reset_info(int(i)):
                infos[key][i] = value
                infos["_" + key][i] = True

    def _step_terms(self, rows: NDArray[np.bool_]) -> dict[str, Any]:
        """The reward terms of the instances in ``rows`` as Gymnasium's infos layout."""
        out: dict[str, Any] = {}
        if not rows.any():
            return out
        all_rows = bool(rows.all())
        for j, key in enumerate(self.term_names):
            values = self._terms[:, j].copy()
            if not all_rows:
                values[~rows] = 0.0
            out[key] = self._column(key, values)
            out["_" + key] = rows.copy()
        return out

    # -- the VectorEnv API -----------------------------------------------------------------

    def reset(
        self,
        *,
        seed: int | None = None,
        options: dict[str, Any] | None = None,
    ) -> tuple[NDArray[np.float64], dict[str, Any]]:
        """Resets every instance (or those in ``options["reset_mask"]``, a bool array of shape
        ``(num_envs,)``, as Gymnasium's vector envs do).

        ``seed`` (an int in ``[0, 2**64)``) re-seeds instance ``i``'s reset stream to
        ``(seed, i)``; ``None`` continues the streams (the first reset uses ``make_vec``'s
        ``seed``). Returns ``(obs, infos)`` with the reset ``info`` terms (``x_position``, ...).
        """
        env = self._live()
        if seed is not None:
            seed = self._check_seed(seed)
            super().reset(seed=seed)
        elif self._first_seed is not None:
            seed = self._first_seed
        self._first_seed = None
        mask: NDArray[np.bool_] | None = None
        if options is not None and not isinstance(options, dict):
            raise TypeError(f"options must be a dict or None, got {type(options).__name__}")
        if options is not None and "reset_mask" in options:
            m = options["reset_mask"]
            if not isinstance(m, np.ndarray):
                raise TypeError(f"options['reset_mask'] must be a numpy array, got {type(m)}")
            if m.shape != (self.num_envs,):
                raise _error(
                    f"options['reset_mask'] must have shape ({self.num_envs},), got {m.shape}",
                    "reset_mask",
                    "shape",
                )
            if m.dtype != np.bool_:
                raise TypeError(f"options['reset_mask'] must have dtype bool, got {m.dtype}")
            if not m.any():
                raise _error("options['reset_mask'] selects no instance", "reset_mask", "empty")
            mask = np.ascontiguousarray(m)
        env.reset(seed, mask, self._obs)
        rows = np.ones(self.num_envs, dtype=np.bool_) if mask is None else mask
        self._ended[rows] = False
        self._terminations[rows] = False
        self._truncations[rows] = False
        infos: dict[str, Any] = {}
        self._reset_infos(rows, infos)
        return (self._obs.copy() if self.copy else self._obs), infos

    def step(
        self, actions: ArrayLike
    ) -> tuple[
        NDArray[np.float64], NDArray[np.float64], NDArray[np.bool_], NDArray[np.bool_], dict[str, Any]
    ]:
        """Steps every instance with ``actions`` (``(num_envs, act_dim)``, float32 or float64).

        Returns ``(obs, rewards, terminations, truncations, infos)``. ``infos`` holds each
        reward term (``x_velocity``, ``reward_forward``, ...) with its ``_key`` mask, as
        Gymnasium's vector envs lay it out; where an instance was reset in this step it holds
        that instance's reset ``info`` instead, and with ``SameStep`` the ended episode's last
        observation and terms are in ``infos["final_obs"]`` and ``infos["final_info"]``.
        With ``copy=False`` the returned arrays are the environment's own buffers, overwritten
        by the next step (no allocation per step).
        """
        env = self._live()
        a = _real_array(actions, "actions")
        want = (self.num_envs, self.single_action_space.shape[0])  # type: ignore[index]
        if a.shape != want:
            raise _error(f"actions have shape {a.shape}, expected {want}", "actions", "shape")
        if self.autoreset_mode == AutoresetMode.DISABLED and self._ended.any():
            i = int(np.flatnonzero(self._ended)[0])
            raise _error(
                f"instance {i} ended its episode; reset it (options={{'reset_mask': ...}}) "
                "before stepping (autoreset_mode=Disabled)",
                "actions",
                "episode_ended",
                index=i,
            )
        self._f32_actions = a.dtype == np.float32
        env.step(
            a,
            self._obs,
            self._final_obs,
            self._rewards,
            self._terminations,
            self._truncations,
            self._terms,
            self._reset_rows,
        )
        ended = self._terminations | self._truncations
        if self.autoreset_mode == AutoresetMode.NEXT_STEP:
            reset_rows = self._reset_rows
        elif self.autoreset_mode == AutoresetMode.SAME_STEP:
            reset_rows = ended
        else:
            reset_rows = np.zeros(self.num_envs, dtype=np.bool_)
            self._ended = ended
        infos: dict[str, Any] = {}
        if self.autoreset_mode == AutoresetMode.SAME_STEP and ended.any():
            final_obs = np.full(self.num_envs, None, dtype=object)
            for i in np.flatnonzero(ended).tolist():
                final_obs[i] = self._final_obs[i].copy()
            infos["final_obs"] = final_obs
            infos["_final_obs"] = ended.copy()
            infos["final_info"] = self._step_terms(ended)
            infos["_final_info"] = ended.copy()
        infos.update(self._step_terms(~reset_rows))
        self._reset_infos(reset_rows, infos)
        if self.copy:
            return (
                self._obs.copy(),
                self._rewards.copy(),
                self._terminations.copy(),
                self._truncations.copy(),
                infos,
            )
        return self._obs, self._rewards, self._terminations, self._truncations, infos

    def close_extras(self, **kwargs: Any) -> None:
        """Frees the instances."""
        self._env = None

    # -- MuJoCo state ----------------------------------------------------------------------

    def set_state(self, index: SupportsIndex, qpos: ArrayLike, qvel: ArrayLike) -> None:
        """Puts instance ``index`` in state ``(qpos, qvel)`` as Gymnasium's
        ``MujocoEnv.set_state`` does (``mj_resetData``, set, ``mj_forward``) and restarts its
        episode clock. With ``NextStep``, for an instance whose episode ended in the last step
        this *is* its reset: the next step reports this state's observation."""
        env = self._live()
        i = self._index(index)
        q, v = _real_array(qpos, "qpos"), _real_array(qvel, "qvel")
        for name, x in (("qpos", q), ("qvel", v)):
            if x.ndim != 1:
                raise _error(f"{name} must be 1-D, got shape {x.shape}", name, "shape", index=i)
        env.set_state(
            i,
            np.ascontiguousarray(q, dtype=np.float64),
            np.ascontiguousarray(v, dtype=np.float64),
        )

    def get_state(self, index: SupportsIndex) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Copies of instance ``index``'s ``(qpos, qvel)``."""
        env = self._live()
        return env.get_state(self._index(index))

    def observe(self, index: SupportsIndex) -> NDArray[np.float64]:
        """Instance ``index``'s observation of its current state (e.g. after :meth:`set_state`)."""
        env = self._live()
        out = np.empty(env.obs_dim, dtype=np.float64)
        env.observe(self._index(index), out)
        return out

    def _index(self, index: Any) -> int:
        """An instance index: an integer (a float is refused, not truncated) below
        ``num_envs``."""
        try:
            i = operator.index(index)
        except TypeError:
            raise TypeError(f"index must be an integer, got {type(index).__name__}") from None
        if not 0 <= i < self.num_envs:
            raise _error(f"index {i} is not an instance index (0 … {self.num_envs - 1})", "index", "invalid_option")
        return i

    @property
    def unstable_resets(self) -> int:
        """Instances reset because MuJoCo flagged them unstable (reported as truncated)."""
        return self._live().unstable_resets

    @property
    def dt(self) -> float:
        """Seconds per environment step (``timestep * frame_skip``), as ``MujocoEnv.dt``."""
        env = self._live()
        return env.timestep * env.frame_skip


def make_vec(
    env_id: str,
    num_envs: SupportsIndex,
    *,
    seed: int | None = None,
    autoreset_mode: str | AutoresetMode = AutoresetMode.NEXT_STEP,
    copy: bool = True,
    **task_options: SupportsFloat | str | bool | tuple[float, float],
) -> MujocoVectorEnv:
    """``num_envs`` instances of a MuJoCo v5 task as a ``gymnasium.vector.VectorEnv``.

    Args:
        env_id: one of :data:`TASK_IDS` (``"Hopper-v5"``, ``"HalfCheetah-v5"``, ``"Ant-v5"``,
            ``"Walker2d-v5"``, ``"InvertedPendulum-v5"``).
        num_envs: the number of instances, an integer from 1 to 2^20.
        seed: seeds the reset streams for the first :meth:`~MujocoVectorEnv.reset` without a
            seed (``None``: from the OS's entropy).
        autoreset_mode: Gymnasium's ``AutoresetMode`` (``NEXT_STEP``, its default;
            ``SAME_STEP``, with ``infos["final_obs"]``/``infos["final_info"]``; ``DISABLED``).
        copy: return fresh arrays from ``reset``/``step`` (``True``, like Gymnasium) or the
            environment's own buffers (``False``: no allocation per step).
        **task_options: Gymnasium's keyword arguments of the task (``ctrl_cost_weight=0.01``,
            ``terminate_when_unhealthy=False``, ``healthy_z_range=(0.5, float("inf"))``, ...),
            plus ``frame_skip``, ``max_episode_steps`` (default 1000, Gymnasium's TimeLimit)
            and ``xml_file``.

    Raises:
        EnvError: an unknown ``env_id`` or option, or a bad option value (``field`` names it).
    """
    return MujocoVectorEnv(
        env_id, num_envs, seed=seed, autoreset_mode=autoreset_mode, copy=copy, **task_options
    )


class _VectorEntryPoint:
    """The ``vector_entry_point`` of ``oac2/<env_id>``: ``gymnasium.make_vec`` calls it with
    ``num_envs`` and the keyword arguments (the spec's ``max_episode_steps`` among them)."""

    def __init__(self, env_id: str) -> None:
        self.env_id = env_id

    def __call__(self, num_envs: SupportsIndex = 1, **kwargs: Any) -> MujocoVectorEnv:
        return make_vec(self.env_id, num_envs, **kwargs)

    def __repr__(self) -> str:
        return f"oac2.envs.make_vec({self.env_id!r}, num_envs, **kwargs)"


def _entry_point_name(task: str) -> str:
    """The module attribute holding ``task``'s vector entry point (``_vector_Hopper_v5``)."""
    return "_vector_" + task.replace("-", "_")


# One module attribute per task, so each spec names its entry point by a "module:attribute"
# string as Gymnasium's own specs do (a spec with a callable cannot be written as JSON).
for _task in TASK_IDS:
    globals()[_entry_point_name(_task)] = _VectorEntryPoint(_task)
del _task


def register_envs() -> list[str]:
    """Registers ``oac2/<id>`` with Gymnasium for each of :data:`TASK_IDS` (done on
    ``import oac2``; calling it again changes nothing) and returns those ids.

    ``gymnasium.make_vec("oac2/Hopper-v5", 64, seed=0, ctrl_cost_weight=0.01)`` is then
    :func:`make_vec` (the spec's ``vector_entry_point``, Gymnasium's default mode when a spec
    has one), so code written against ``gymnasium.make_vec`` switches by its id alone;
    ``"oac2.envs:oac2/Hopper-v5"`` imports this module first. Each spec copies
    ``max_episode_steps`` and ``reward_threshold`` from Gymnasium's own spec of the task, and
    its single-instance ``entry_point`` is Gymnasium's class: ``gymnasium.make("oac2/Hopper-v5")``
    and the ``"sync"``/``"async"`` modes build Gymnasium's own environments (the same numbers;
    oac2 has no one-instance class), which makes the two a switch of ``vectorization_mode``.
    """
    import gymnasium as gym

    ids = []
    for task in TASK_IDS:
        env_id = f"{NAMESPACE}/{task}"
        entry = f"{__name__}:{_entry_point_name(task)}"
        ids.append(env_id)
        known = gym.registry.get(env_id)
        if known is not None and known.vector_entry_point == entry:
            continue
        own = gym.spec(task)
        gym.register(
            id=env_id,
            entry_point=own.entry_point,
            vector_entry_point=entry,
            max_episode_steps=own.max_episode_steps,
            reward_threshold=own.reward_threshold,
        )
    return ids


register_envs()
