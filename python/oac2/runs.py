"""Training runs from Python: :func:`train`, :func:`resume`, :func:`load_policy`,
:func:`verify_run`.

``oac2.train("runs/hopper_oac2", env="Hopper-v5", algo="oac2", total_steps=100_000)`` runs the
same loop as ``oac2 train`` (the same run folder: ``config.toml``, ``metrics.csv``,
``timing.csv``, ``events.jsonl``, checkpoints, ``summary.json``; the same numbers bit for bit)
on the calling thread with the GIL released. Ctrl-C writes a checkpoint, then raises
``KeyboardInterrupt``; :func:`resume` continues the run exactly where it stopped.
:func:`load_policy` reads a run's newest checkpoint and gives its deterministic policy on NumPy
observations.
"""

from __future__ import annotations

import collections
import json
import operator
import os
import pathlib
import sys
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ._native import TrainError, _oac2

__all__ = [
    "Policy",
    "ProgressCallback",
    "TrainError",
    "Verification",
    "load_policy",
    "resolve_config",
    "resume",
    "train",
    "verify_run",
]

ProgressCallback = Callable[[dict[str, Any]], object]
"""Called after every epoch with ``env_steps``, ``total_steps``, ``epoch``, ``epochs`` and
``eval_return_mean``; an exception it raises stops the run after a checkpoint."""

PathLike = str | os.PathLike[str]


def _error(message: str, kind: str, *, field: str | None = None, path: str | None = None) -> TrainError:
    """A :class:`TrainError` with its attributes set, as the extension raises them."""
    err = TrainError(message)
    err.field, err.path, err.kind = field, path, kind
    return err


def _integer(value: Any, field: str, lo: int, hi: int) -> int:
    """``value`` as an integer in ``lo … hi`` (a float is refused, not truncated)."""
    try:
        n = operator.index(value)
    except TypeError:
        raise _error(f"`{field}` = {value!r}: expected an integer", "invalid_config", field=field) from None
    if not lo <= n <= hi:
        raise _error(f"`{field}` = {n}: expected {lo} … {hi}", "invalid_config", field=field)
    return n


def _duration(seconds: float) -> str:
    """``42 s``, ``17 min``, ``3.2 h``."""
    if seconds < 90:
        return f"{seconds:.0f} s"
    if seconds < 90 * 60:
        return f"{seconds / 60:.0f} min"
    return f"{seconds / 3600:.1f} h"


# How many of the latest epochs the speed and time left of ``progress=True`` are measured over
# (the CLI's plain log does the same): a paused run or a machine shared for a while leaves the
# estimate once these epochs have passed.
_RATE_EPOCHS = 20


class _EpochPrinter:
    """``progress=True``: one line per epoch on stderr, with the speed over the last
    ``_RATE_EPOCHS`` epochs of this call (never through the first epoch's fast warm-up steps)
    and the time left at that speed."""

    def __init__(self) -> None:
        self._recent: collections.deque[tuple[float, int]] = collections.deque(
            maxlen=_RATE_EPOCHS
        )

    def __call__(self, p: dict[str, Any], now: float | None = None) -> None:
        now = time.monotonic() if now is None else now
        steps = int(p["env_steps"])
        line = (
            f"oac2: epoch {p['epoch']}/{p['epochs']}, {steps}/{p['total_steps']} steps, "
            f"eval return {p['eval_return_mean']:.1f}"
        )
        if self._recent:
            t0, s0 = self._recent[0]
            if now > t0 and steps > s0:
                rate = (steps - s0) / (now - t0)
                left = (int(p["total_steps"]) - steps) / rate
                line += f", {rate:.1f} steps/s, {_duration(left)} left"
        self._recent.append((now, steps))
        print(line, file=sys.stderr, flush=True)


def _callback(progress: bool | ProgressCallback) -> ProgressCallback | None:
    if progress is True:
        return _EpochPrinter()
    if progress is False:
        return None
    if not callable(progress):
        raise TypeError(f"progress must be a bool or a callable, got {type(progress).__name__}")
    return progress


def resolve_config(config: PathLike | Mapping[str, Any] | None = None, **settings: Any) -> str:
    """The configuration :func:`train` would run, as the TOML text of its ``config.toml``.

    ``config`` is a TOML file (as ``oac2 train --config``) or a dict with the same keys
    (``{"env": "Hopper-v5", "sac": {"lr": 3e-4}}``); ``settings`` override it key by key
    (``env=``, ``algo=``, ``seed=``, ``total_steps=``, ``sac={...}``, ``explore={...}``,
    ``env_options={...}``, or a dotted key as ``**{"sac.lr": 1e-3}``). Unknown keys and bad
    values raise :class:`TrainError` naming them.
    """
    base: str | None = None
    origin = "<oac2.train config>"
    overrides: dict[str, Any] = {}
    if isinstance(config, Mapping):
        overrides = _merged({}, dict(config))
    elif config is not None:
        path = pathlib.Path(config)
        try:
            base = path.read_text(encoding="utf-8")
        except (OSError, UnicodeDecodeError) as e:
            raise _error(f"cannot read configuration {path}: {e}", "read", path=str(path)) from e
        origin = str(path)
    for key, value in settings.items():
        _merged(overrides, _nested(key, value))
    return _oac2.resolve_config_toml(base, origin, overrides)


def _nested(key: str, value: Any) -> dict[str, Any]:
    """``"sac.lr", 1e-3`` as ``{"sac": {"lr": 1e-3}}``."""
    out: dict[str, Any] = {}
    at = out
    parts = key.split(".")
    for p in parts[:-1]:
        at[p] = {}
        at = at[p]
    at[parts[-1]] = value
    return out


def _plain(value: Any) -> Any:
    """NumPy scalars and arrays as the Python numbers and lists TOML takes."""
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    return value


def _merged(into: dict[str, Any], over: Mapping[str, Any]) -> dict[str, Any]:
    """``over`` merged into ``into`` (tables key by key; dotted keys split), in place. A key
    given both as a value and as a table (``sac=5`` and ``sac.lr``) is refused."""
    for k, v in over.items():
        if "." in k:
            _merged(into, _nested(k, v))
            continue
        if (k in into) and (isinstance(v, Mapping) != isinstance(into[k], dict)):
            raise _error(f"`{k}` is given both as a value and as a table", "invalid_config", field=k)
        if isinstance(v, Mapping) and isinstance(into.get(k), dict):
            _merged(into[k], v)
        elif isinstance(v, Mapping):
            into[k] = _merged({}, v)
        else:
            into[k] = _plain(v)
    return into


def train(
    run_dir: PathLike,
    config: PathLike | Mapping[str, Any] | None = None,
    *,
    force: bool = False,
    progress: bool | ProgressCallback = True,
    **settings: Any,
) -> dict[str, Any]:
    """Trains an agent into the run folder ``run_dir``, as ``oac2 train --out run_dir`` does.

    The configuration is the defaults (the paper's settings), then ``config`` (a TOML file or a
    dict), then ``settings`` (see :func:`resolve_config`). A folder that already holds files is
    refused unless ``force``. ``progress`` prints one line per epoch to stderr (``True``), nothing
    (``False``), or calls a function with a dict per epoch. The number of threads is rayon's
    (``RAYON_NUM_THREADS``); the results do not depend on it.

    Returns the run's ``summary.json`` as a dict. Ctrl-C, or an exception from ``progress``,
    stops the run after a checkpoint and is raised then; :func:`resume` continues it. Raises
    :class:`TrainError` for a bad configuration or run folder.
    """
    text = resolve_config(config, **settings)
    summary = _oac2.train_run(text, os.fspath(run_dir), force, _callback(progress))
    result: dict[str, Any] = json.loads(summary)
    return result


def resume(run_dir: PathLike, *, progress: bool | ProgressCallback = True) -> dict[str, Any]:
    """Continues the run in ``run_dir`` from its newest checkpoint, exactly where it stopped
    (as ``oac2 resume``); returns its ``summary.json`` as a dict. Raises :class:`TrainError`
    when there is no checkpoint or the run has finished."""
    summary = _oac2.resume_run(os.fspath(run_dir), _callback(progress))
    result: dict[str, Any] = json.loads(summary)
    return result


class Policy:
    """The deterministic policy of a run's newest checkpoint; build it with :func:`load_policy`.

    ``act(obs)`` maps observations (``(obs_dim,)`` or ``(N, obs_dim)``) to ``tanh(μ_T)`` scaled
    to the task's action bounds — the action oac2's evaluation takes.
    """

    def __init__(self, native: _oac2.Policy) -> None:
        self._native = native

    @property
    def env(self) -> str:
        """The task id, e.g. ``Hopper-v5``."""
        return self._native.env

    @property
    def algo(self) -> str:
        """The exploration rule the run trained with (``sac``, ``oac``, ``oac2``, …)."""
        return self._native.algo

    @property
    def seed(self) -> int:
        """The run's seed."""
        return self._native.seed

    @property
    def obs_dim(self) -> int:
        """Observation width."""
        return self._native.obs_dim

    @property
    def act_dim(self) -> int:
        """Action width."""
        return self._native.act_dim

    @property
    def action_low(self) -> NDArray[np.float64]:
        """Lower action bounds of the task."""
        return np.asarray(self._native.action_low, dtype=np.float64)

    @property
    def action_high(self) -> NDArray[np.float64]:
        """Upper action bounds of the task."""
        return np.asarray(self._native.action_high, dtype=np.float64)

    @property
    def config_toml(self) -> str:
        """The run's configuration (its ``config.toml``)."""
        return self._native.config_toml

    @property
    def params_sha256(self) -> str:
        """SHA-256 of every network parameter (``summary.json`` records it at the end)."""
        return self._native.params_sha256

    def act(self, obs: ArrayLike, *, scaled: bool = True) -> NDArray[np.float64]:
        """Deterministic actions for ``obs`` (``(obs_dim,)`` → ``(act_dim,)``, ``(N, obs_dim)``
        → ``(N, act_dim)``), float64; in ``[-1, 1]`` when not ``scaled``. The network runs in
        float32 (a lone row on the one-state path, so its last bits may differ from the same row
        in a batch). Raises :class:`TrainError` for a wrong width or non-finite observations."""
        a = np.asarray(obs)
        if a.dtype not in (np.float32, np.float64):
            a = a.astype(np.float64)
        single = a.ndim == 1
        rows = a.reshape(1, -1) if single else a
        if rows.ndim != 2 or rows.shape[1] != self.obs_dim:
            raise _error(f"obs has shape {a.shape}: expected ({self.obs_dim},) or (N, {self.obs_dim})", "shape", field="obs")
        if not np.all(np.isfinite(rows)):
            bad = int(np.argwhere(~np.isfinite(rows))[0][0])
            raise _error(f"obs row {bad} is not finite", "non_finite", field="obs")
        out = self._native.act(rows, rows.shape[0], scaled)
        return out[0] if single else out

    def evaluate(self, episodes: int = 10, *, seed: int | None = None) -> dict[str, Any]:
        """Runs ``episodes`` evaluation episodes (as ``oac2 eval``; ``seed`` defaults to the
        run's): ``{"mean": …, "std": …, "returns": [...]}``."""
        mean, std, returns = self._native.evaluate(
            _integer(episodes, "episodes", 1, _oac2.MAX_INSTANCES),
            self.seed if seed is None else _integer(seed, "seed", 0, 2**64 - 1),
        )
        return {"mean": mean, "std": std, "returns": returns}

    def export(self, path: PathLike, *, force: bool = False) -> dict[str, int]:
        """Writes the actor as a safetensors file (as ``oac2 export``); an existing file is
        kept unless ``force``. Returns the counts of tensors, parameters and bytes."""
        tensors, parameters, size = self._native.export(os.fspath(path), force)
        return {"tensors": tensors, "parameters": parameters, "bytes": size}

    def __repr__(self) -> str:
        return f"Policy(env={self.env!r}, algo={self.algo!r}, seed={self.seed})"


def load_policy(run_dir: PathLike) -> Policy:
    """The policy of the newest checkpoint in ``run_dir`` (reads only). Raises
    :class:`TrainError` when the folder has no checkpoint."""
    return Policy(_oac2.Policy(os.fspath(run_dir)))


@dataclass(frozen=True)
class Verification:
    """What :func:`verify_run` found.

    ``mismatches`` lists every value that differs as ``{"epoch", "column", "recorded",
    "computed"}`` (the texts of ``metrics.csv``); ``params_sha256`` is ``{"recorded",
    "computed"}`` when every epoch of a finished run was replayed, else ``None``.
    """

    passed: bool
    epochs: int
    recorded_epochs: int
    values: int
    mismatches: list[dict[str, Any]]
    params_sha256: dict[str, str] | None


def verify_run(
    run_dir: PathLike,
    epochs: int | str = 1,
    *,
    scratch: PathLike | None = None,
    progress: bool | ProgressCallback = False,
) -> Verification:
    """Trains the first ``epochs`` epochs (``"all"``: every recorded one) of the run in
    ``run_dir`` again from its ``config.toml``, as ``oac2 verify-run`` does, and compares the
    ``metrics.csv`` rows value by value; for every epoch of a finished run also the parameters'
    SHA-256 with ``summary.json``'s. The replay runs in a scratch folder made in ``scratch``
    (default: the temporary directory) and removed afterwards; ``run_dir`` is only read.

    A difference is not an error: it is in the result (``passed`` is ``False``). Raises
    :class:`TrainError` for a folder that cannot be replayed (``kind``: ``not_a_folder``,
    ``not_a_run`` — e.g. SB3's run folders —, ``bad_metrics``, ``no_epochs``,
    ``epochs_out_of_range``, ``columns``, ``scratch``) and for a bad ``epochs``; Ctrl-C stops
    the replay and raises ``KeyboardInterrupt``.
    """
    if epochs == "all":
        count: int | None = None
    elif isinstance(epochs, (str, bool)):
        raise _error(f"`epochs` = {epochs!r}: expected an integer >= 1 or 'all'", "invalid_config", field="epochs")
    else:
        count = _integer(epochs, "epochs", 1, 2**64 - 1)
    text = _oac2.verify_run(
        os.fspath(run_dir),
        count,
        None if scratch is None else os.fspath(scratch),
        _callback(progress),
    )
    found: dict[str, Any] = json.loads(text)
    return Verification(**found)
