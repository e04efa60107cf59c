"""oac2 from Python: the verified exploration solver and batched MuJoCo v5 tasks.

- :func:`oac2.explore.solve` — OAC (eq. 10) and OAC2 (eq. 14, Prop. 2) exploration policies
  for a batch of states, on NumPy arrays.
- :func:`oac2.envs.make_vec` — Hopper, HalfCheetah, Ant, Walker2d and InvertedPendulum v5 as a
  ``gymnasium.vector.VectorEnv`` stepped in parallel by the Rust core.
- :func:`oac2.train` / :func:`oac2.resume` — SAC, OAC and OAC2 training runs (the loop of
  ``oac2 train``, same run folder, same numbers); :func:`oac2.load_policy` — a run's policy on
  NumPy observations; :func:`oac2.verify_run` — does this machine compute a recorded run's
  numbers (``oac2 verify-run``).

Errors are :class:`ExploreError`, :class:`EnvError` and :class:`TrainError`, all ``ValueError``
subclasses whose attributes (``state``/``index``/``path``, ``field``, ``kind``) say where the
problem is.
"""

from __future__ import annotations

from ._native import EnvError, ExploreError, TrainError, __version__
from . import envs, explore, runs
from .runs import Policy, Verification, load_policy, resume, train, verify_run

__all__ = [
    "EnvError",
    "ExploreError",
    "Policy",
    "TrainError",
    "Verification",
    "__version__",
    "envs",
    "explore",
    "load_policy",
    "resume",
    "runs",
    "train",
    "verify_run",
]
