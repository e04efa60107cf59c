"""The installed package: imported from another directory, it is the installed copy and
loads the `mujoco` wheel's libmujoco.so.3.17.0 (no second copy)."""

from __future__ import annotations

import pathlib
import subprocess
import sys

import oac2

PROBE = """
import oac2, oac2.envs
env = oac2.envs.make_vec("Hopper-v5", 2, seed=0)
env.reset()
maps = open("/proc/self/maps").read().split("\\n")
libs = sorted({line.split()[-1] for line in maps if "libmujoco" in line})
print(oac2.__file__)
print("\\n".join(libs))
"""


def test_import_from_another_directory_uses_the_installed_package(tmp_path: pathlib.Path) -> None:
    out = subprocess.run(
        [sys.executable, "-c", PROBE], cwd=tmp_path, capture_output=True, text=True, check=True
    ).stdout.split()
    module, libs = pathlib.Path(out[0]), out[1:]
    assert "site-packages" in module.parts, module
    assert len(libs) == 1, libs
    lib = pathlib.Path(libs[0])
    assert lib.name == "libmujoco.so.3.17.0"
    assert lib.parent == module.parent.parent / "mujoco"


def test_version_and_errors_are_exported() -> None:
    assert oac2.__version__
    assert issubclass(oac2.ExploreError, ValueError) and issubclass(oac2.EnvError, ValueError)
