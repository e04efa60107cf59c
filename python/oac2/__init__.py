"""oac2 from Python: the verified exploration solver and batched MuJoCo v5 tasks.

- :func:`oac2.explore.solve` — OAC (eq. 10) and OAC2 (eq. 14, Prop. 2) exploration policies
  for a batch of states, on NumPy arrays.
- :func:`oac2.envs.make_vec` — Hopper, HalfCheetah, Ant, Walker2d and InvertedPendulum v5 as a
  ``gymnasium.vector.VectorEnv`` stepped in parallel by the Rust core.

Errors are :class:`ExploreError` and :class:`EnvError`, both ``ValueError`` subclasses whose
attributes (``state``/``index``, ``field``, ``kind``) say where the problem is.
"""

from __future__ import annotations

from ._native import EnvError, ExploreError, __version__
from . import envs, explore

__all__ = ["EnvError", "ExploreError", "__version__", "envs", "explore"]
