"""Benchmark (not a test): oac2.explore.solve on 256 OAC2 states of d = 6 against scipy's
SLSQP on the same states, with the peer script's instances and solver
(``../shared/peers/bench3_oac2_scipy.py``, diagonal parameterisation, analytic Jacobians).

Prints µs per state for ``oac2.explore.solve`` (the public wrapper), the extension call alone
(``oac2 native``: the Rust ``solve_batch_into`` plus one PyO3 call), and SLSQP, and the ratio.
Usage: ``python python/bench/bench_explore.py [--peers DIR] [--reps 9]``.
"""

from __future__ import annotations

import argparse
import importlib.metadata
import importlib.util
import os
import pathlib
import statistics
import time
from collections.abc import Callable

import numpy as np

import oac2.explore
from oac2 import _native

DEFAULT_PEERS = pathlib.Path(__file__).resolve().parents[3] / "shared" / "peers"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--peers", type=pathlib.Path, default=DEFAULT_PEERS)
    ap.add_argument("--reps", type=int, default=9)
    ap.add_argument("--slsqp-states", type=int, default=32)
    args = ap.parse_args()
    spec = importlib.util.spec_from_file_location("bench3", args.peers / "bench3_oac2_scipy.py")
    assert spec is not None and spec.loader is not None, f"no peer script in {args.peers}"
    peer = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(peer)
    print(f"load average before: {os.getloadavg()}")
    # SLSQP's speed is its scipy release's as much as the machine's.
    packages = ("oac2", "numpy", "scipy")
    print("versions:", ", ".join(f"{p} {importlib.metadata.version(p)}" for p in packages))
    rng = np.random.default_rng(0)
    insts = [peer.make_instance(rng, 6) for _ in range(256)]
    mean = np.array([p["mu_T"] for p in insts])
    std = np.sqrt(np.array([p["s_T"] for p in insts]))
    grad = np.array([p["h"] for p in insts])
    hess = np.array([p["H"] for p in insts])
    delta, eps = float(peer.DELTA), float(peer.EPS_ENT)

    def ours() -> None:
        oac2.explore.solve(mean, std, grad, hess, delta=delta, min_entropy=eps)

    def native() -> None:
        _native._oac2.explore_solve(mean, std, grad, hess, delta, eps, "oac2", False)

    def per_call(f: Callable[[], None], k: int = 200) -> float:
        t0 = time.perf_counter()
        for _ in range(k):
            f()
        return (time.perf_counter() - t0) / k

    ours()
    native()
    t_ours, t_native = [], []
    for _ in range(args.reps):
        t_ours.append(per_call(ours))
        t_native.append(per_call(native))
    slsqp = []
    for p in insts[: args.slsqp_states]:
        t0 = time.perf_counter()
        peer.solve(peer.DiagProblem(p), analytic=True)
        slsqp.append(time.perf_counter() - t0)
    def us(x: list[float]) -> float:
        return 1e6 * statistics.median(x) / 256

    s_us = 1e6 * statistics.median(slsqp)
    print(f"oac2.explore.solve, 256 states d = 6: {us(t_ours):.2f} µs/state (median of {args.reps})")
    print(f"oac2 native (extension call):         {us(t_native):.2f} µs/state; wrapper overhead "
          f"{100 * (statistics.median(t_ours) / statistics.median(t_native) - 1):.1f} %")
    print(f"scipy SLSQP per state (peer, diag):   {s_us:.0f} µs ({len(slsqp)} states)")
    print(f"SLSQP / oac2.explore.solve per state: {s_us / us(t_ours):.0f}x")
    print(f"load average after: {os.getloadavg()}")


if __name__ == "__main__":
    main()
