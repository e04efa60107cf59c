"""Loads the extension module ``oac2._oac2``.

The extension links ``libmujoco.so.3.17.0`` from the installed ``mujoco`` package, found
through its rpath ``$ORIGIN/../mujoco`` (``site-packages/mujoco``). Should ``mujoco`` live in
another ``site-packages`` (e.g. a user site beside a system install), the library is loaded
from wherever ``mujoco`` is first, and the import retried.
"""

from __future__ import annotations

import ctypes
import importlib.util
import pathlib

MUJOCO_VERSION = "3.17.0"

try:
    from . import _oac2
except ImportError as first:
    if "libmujoco" not in str(first):
        raise
    spec = importlib.util.find_spec("mujoco")
    if spec is None or not spec.submodule_search_locations:
        raise ImportError(
            f"oac2 needs the mujoco=={MUJOCO_VERSION} package (pip install mujoco=={MUJOCO_VERSION})"
        ) from first
    lib = pathlib.Path(next(iter(spec.submodule_search_locations))) / f"libmujoco.so.{MUJOCO_VERSION}"
    if not lib.is_file():
        raise ImportError(f"oac2 needs mujoco=={MUJOCO_VERSION}; {lib} is missing") from first
    ctypes.CDLL(str(lib), mode=ctypes.RTLD_GLOBAL)
    from . import _oac2

ExploreError = _oac2.ExploreError
EnvError = _oac2.EnvError
TrainError = _oac2.TrainError
__version__: str = _oac2.__version__

__all__ = ["EnvError", "ExploreError", "MUJOCO_VERSION", "TrainError", "__version__", "_oac2"]
