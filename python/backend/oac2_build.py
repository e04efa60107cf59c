"""PEP 517 build backend of the `oac2` Python package: maturin, after pointing the Rust build
at MuJoCo 3.17.0 from the `mujoco` wheel of the build environment.

mujoco-rs links against ``$MUJOCO_DYNAMIC_LINK_DIR/libmujoco.so``; the wheel ships only
``mujoco/libmujoco.so.3.17.0``. So before handing over to maturin this makes a folder holding a
``libmujoco.so`` link to the wheel's library (``<target>/python-mujoco-link``) and sets
``MUJOCO_DYNAMIC_LINK_DIR`` to it, and sets ``PYO3_BUILD_EXTENSION_MODULE`` (no libpython
linking). At run time the extension finds the installed ``mujoco`` package's copy through its
rpath ``$ORIGIN/../mujoco`` (build.rs), so no second copy is shipped.
"""

from __future__ import annotations

import os
import pathlib
from typing import Any

import maturin

MUJOCO_VERSION = "3.17.0"


def _provision() -> None:
    if "MUJOCO_DYNAMIC_LINK_DIR" in os.environ and os.environ.get("OAC2_KEEP_MUJOCO_DIR"):
        return
    import mujoco  # a build requirement (pyproject.toml)

    if mujoco.__version__ != MUJOCO_VERSION:
        raise RuntimeError(
            f"oac2 needs mujoco=={MUJOCO_VERSION} to build, found {mujoco.__version__}"
        )
    lib = pathlib.Path(mujoco.__file__).resolve().parent / f"libmujoco.so.{MUJOCO_VERSION}"
    if not lib.is_file():
        raise RuntimeError(f"the mujoco package has no {lib.name} (looked in {lib.parent})")
    target = pathlib.Path(os.environ.get("CARGO_TARGET_DIR", "target")).resolve()
    link_dir = target / "python-mujoco-link"
    link_dir.mkdir(parents=True, exist_ok=True)
    link = link_dir / "libmujoco.so"
    if link.is_symlink() or link.exists():
        link.unlink()
    link.symlink_to(lib)
    os.environ["MUJOCO_DYNAMIC_LINK_DIR"] = str(link_dir)
    os.environ["PYO3_BUILD_EXTENSION_MODULE"] = "1"


def build_wheel(
    wheel_directory: str,
    config_settings: dict[str, Any] | None = None,
    metadata_directory: str | None = None,
) -> str:
    _provision()
    return str(maturin.build_wheel(wheel_directory, config_settings, metadata_directory))


def build_editable(
    wheel_directory: str,
    config_settings: dict[str, Any] | None = None,
    metadata_directory: str | None = None,
) -> str:
    _provision()
    return str(maturin.build_editable(wheel_directory, config_settings, metadata_directory))


build_sdist = maturin.build_sdist
get_requires_for_build_wheel = maturin.get_requires_for_build_wheel
get_requires_for_build_sdist = maturin.get_requires_for_build_sdist
get_requires_for_build_editable = maturin.get_requires_for_build_editable
prepare_metadata_for_build_wheel = maturin.prepare_metadata_for_build_wheel
prepare_metadata_for_build_editable = maturin.prepare_metadata_for_build_editable
