"""Shared set-up of the Python test suite (run by `cargo xtask test`)."""

from __future__ import annotations

import os
import pathlib
import shutil

import pytest

REPO = pathlib.Path(__file__).resolve().parents[2]


@pytest.fixture(scope="session")
def oac2_bin() -> pathlib.Path:
    """The `oac2` command-line tool: $OAC2_BIN (set by `cargo xtask test`), else the release
    build of this checkout, else `oac2` on PATH."""
    env = os.environ.get("OAC2_BIN")
    candidates = [pathlib.Path(env)] if env else []
    candidates.append(REPO / "target" / "release" / "oac2")
    found = shutil.which("oac2")
    if found:
        candidates.append(pathlib.Path(found))
    for c in candidates:
        if c.is_file():
            return c
    pytest.fail("no oac2 binary: set OAC2_BIN or build it (cargo xtask test builds it)")
