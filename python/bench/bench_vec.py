"""Benchmark (not a test): oac2.envs.make_vec against Gymnasium's vector envs and EnvPool.

For Hopper-v5 and Ant-v5 and N = 1, 16, 64 this times env steps/s with uniform random actions
(drawn before timing) for, in the same process with repetitions interleaved:

- ``oac2``: ``oac2.envs.make_vec(env_id, N)`` (NEXT_STEP, copies returned, infos built);
- ``oac2 native``: the extension's ``BatchEnv.step`` into preallocated buffers (the Rust
  ``BatchEnv`` step plus one PyO3 call: the floor ``make_vec``'s Python layer adds to);
- ``gym sync``: ``gymnasium.make_vec(env_id, N, vectorization_mode="sync")``;
- ``gym async``: ``gymnasium.vector.AsyncVectorEnv`` with 2 worker processes, each stepping
  N/2 of the instances (a ``SyncVectorEnv`` per worker; 1 worker for N = 1);
- ``envpool``: ``envpool.make_gymnasium(env_id, num_envs=N, num_threads=2)``, if importable
  (``pip install envpool==1.2.7``).

Prints a table of median env steps/s and, per contender, the median over repetitions of
``oac2 / contender``, then a ceiling: the seconds per env step spent in the MuJoCo calls that
any vector env with the same semantics must also make (``mj_step`` with the frame skip,
``mj_resetData`` and ``mj_forward`` of the resets, ``mj_rnePostConstraint`` where the task reads
``cfrc_ext``: Ant), timed call by call on Sync instances of their own — N instances stepped in
turn as Sync does, and one instance alone, whose data stays in the caches; the smaller of the
two. With everything else free and two threads scaling perfectly, no vector env could step
faster than two env steps in that time, and that speed over a contender's is the most anyone
could gain on it on this machine.
Usage: ``python python/bench/bench_vec.py [--reps 5] [--seconds 0.5] [--threads 2]``.
"""

from __future__ import annotations

import argparse
import contextlib
import importlib.metadata
import os
import statistics
import time
from collections.abc import Callable
from typing import Any

import gymnasium as gym
import mujoco  # type: ignore[import-untyped]
import numpy as np

import oac2.envs
from oac2 import _native

Stepper = Callable[[np.ndarray], Any]


class _SyncChunk(gym.Env[Any, Any]):
    """A Gymnasium env holding a SyncVectorEnv of k instances (one AsyncVectorEnv worker)."""

    def __init__(self, env_id: str, k: int) -> None:
        self.venv = gym.make_vec(env_id, k, vectorization_mode="sync")
        self.observation_space = self.venv.observation_space
        self.action_space = self.venv.action_space

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> Any:
        obs, _ = self.venv.reset(seed=seed)
        return obs, {}

    def step(self, action: Any) -> Any:
        obs, rew, term, trunc, _ = self.venv.step(action)
        return obs, float(rew.sum()), False, False, {}

    def close(self) -> None:
        self.venv.close()


def make_contenders(env_id: str, n: int) -> dict[str, tuple[Stepper, Callable[[], None], int]]:
    """name -> (step(actions), close(), action shape's leading split)."""
    out: dict[str, tuple[Stepper, Callable[[], None], int]] = {}
    ours = oac2.envs.make_vec(env_id, n, seed=0)
    ours.reset()
    out["oac2"] = (ours.step, ours.close, 0)

    native = _native._oac2.BatchEnv(env_id, n, [])
    od, nt = native.obs_dim, len(native.term_names)
    bufs = (
        np.zeros((n, od)), np.zeros((n, od)), np.zeros(n), np.zeros(n, bool),
        np.zeros(n, bool), np.zeros((n, nt)), np.zeros(n, bool),
    )
    native.set_autoreset_mode("SameStep")
    out["oac2 native"] = (lambda a: native.step(a, *bufs), lambda: None, 0)

    sync = gym.make_vec(env_id, n, vectorization_mode="sync")
    sync.reset(seed=0)
    out["gym sync"] = (sync.step, sync.close, 0)

    workers = 1 if n == 1 else 2
    fns = [lambda k=n // workers: _SyncChunk(env_id, k) for _ in range(workers)]
    asyn = gym.vector.AsyncVectorEnv(fns, context="spawn")
    asyn.reset(seed=0)
    out["gym async"] = (asyn.step, asyn.close, workers)

    try:
        import envpool  # type: ignore[import-not-found, unused-ignore]

        pool = envpool.make_gymnasium(env_id, num_envs=n, num_threads=min(2, n), seed=0)
        pool.reset()
        out["envpool"] = (pool.step, pool.close, 0)
    except Exception as e:  # noqa: BLE001 - optional peer
        print(f"  envpool not available for {env_id}: {type(e).__name__}: {e}")
    return out


def time_steps(step: Stepper, actions: np.ndarray, n: int, seconds: float) -> float:
    """Env steps/s (`n` per vector step) over about `seconds` (cycling through `actions`)."""
    k, done, t0 = 0, 0, time.perf_counter()
    while True:
        step(actions[k % len(actions)])
        k += 1
        done += n
        if k % 8 == 0 and time.perf_counter() - t0 >= seconds:
            return done / (time.perf_counter() - t0)


# The MuJoCo calls a Gymnasium v5 step or reset makes that any implementation of the same
# semantics must make too (Gymnasium's `mujoco_env` calls them as `mujoco.<name>`). Gymnasium
# calls `mj_rnePostConstraint` after every step; only a task that reads `cfrc_ext` needs it.
_PHYSICS = ("mj_step", "mj_forward", "mj_resetData")
_READS_CFRC_EXT = ("Ant-v5",)


@contextlib.contextmanager
def _timed_physics(env_id: str, spent: list[float]) -> Any:
    """Within the block, the needed MuJoCo calls add their seconds to ``spent[0]``."""
    names = _PHYSICS + (("mj_rnePostConstraint",) if env_id in _READS_CFRC_EXT else ())
    saved = {name: getattr(mujoco, name) for name in names}

    def timed(f: Callable[..., Any]) -> Callable[..., Any]:
        def call(*args: Any, **kwargs: Any) -> Any:
            t = time.perf_counter()
            try:
                return f(*args, **kwargs)
            finally:
                spent[0] += time.perf_counter() - t

        return call

    for name, f in saved.items():
        setattr(mujoco, name, timed(f))
    try:
        yield
    finally:
        for name, f in saved.items():
            setattr(mujoco, name, f)


def physics_per_step(env_id: str, n: int, actions: np.ndarray, seconds: float) -> float:
    """Seconds per env step spent in the needed MuJoCo calls, on a fresh `gym sync` of `n`."""
    sync = gym.make_vec(env_id, n, vectorization_mode="sync")
    sync.reset(seed=0)
    acts = actions[:, :n]
    time_steps(sync.step, acts, n, 0.2)  # warm-up
    spent, steps, t0 = [0.0], 0, time.perf_counter()
    with _timed_physics(env_id, spent):
        while steps < 8 * n or time.perf_counter() - t0 < seconds:
            sync.step(acts[(steps // n) % len(acts)])
            steps += n
    sync.close()
    return spent[0] / steps


def _version(package: str) -> str:
    """The installed version of ``package``, or ``missing``."""
    try:
        return importlib.metadata.version(package)
    except importlib.metadata.PackageNotFoundError:
        return "missing"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--reps", type=int, default=5)
    ap.add_argument("--seconds", type=float, default=0.5)
    ap.add_argument("--envs", default="Hopper-v5,Ant-v5")
    ap.add_argument("--sizes", default="1,16,64")
    ap.add_argument(
        "--threads", type=int, default=2, help="cores the ceiling assumes (oac2 uses 2 here)"
    )
    args = ap.parse_args()
    if args.threads < 1:
        ap.error(f"--threads {args.threads}: expected at least 1 core")
    print(f"load average before: {os.getloadavg()}")
    packages = ("oac2", "gymnasium", "mujoco", "envpool")
    print("versions:", ", ".join(f"{p} {_version(p)}" for p in packages))
    for env_id in args.envs.split(","):
        for n in (int(s) for s in args.sizes.split(",")):
            contenders = make_contenders(env_id, n)
            space = gym.make_vec(env_id, n, vectorization_mode="sync").action_space
            assert isinstance(space, gym.spaces.Box)
            rng = np.random.default_rng(0)
            actions = rng.uniform(space.low, space.high, size=(64, *space.shape)).astype(np.float32)
            rates: dict[str, list[float]] = {name: [] for name in contenders}
            shaped = {
                name: actions.reshape(64, split, n // split, -1) if split else actions
                for name, (_, _, split) in contenders.items()
            }
            for name, (step, _, _) in contenders.items():  # warm-up
                time_steps(step, shaped[name], n, 0.2)
            in_turn: list[float] = []  # N instances stepped in turn, as Sync does
            alone: list[float] = []  # one instance: its data stays in the caches
            for _ in range(args.reps):
                for name, (step, _, _) in contenders.items():
                    rates[name].append(time_steps(step, shaped[name], n, args.seconds))
                in_turn.append(physics_per_step(env_id, n, actions, args.seconds))
                # With one instance, Sync's layout is already the one alone.
                alone.append(
                    in_turn[-1] if n == 1 else physics_per_step(env_id, 1, actions, args.seconds)
                )
            print(f"\n{env_id}, N = {n}: env steps/s (median of {args.reps}, min-max), oac2 / it")
            for name, r in rates.items():
                ratio = statistics.median(a / b for a, b in zip(rates["oac2"], r, strict=True))
                print(
                    f"  {name:12s} {statistics.median(r):>10.0f}  ({min(r):.0f}-{max(r):.0f})"
                    f"   oac2/it = {ratio:.2f}"
                )
            per_step = min(statistics.median(in_turn), statistics.median(alone))
            best = args.threads / per_step
            ceilings = ", ".join(
                f"{name} {best / statistics.median(r):.2f}x"
                for name, r in rates.items()
                if not name.startswith("oac2")
            )
            share = statistics.median(in_turn) * statistics.median(rates["gym sync"])
            print(
                f"  ceiling: the MuJoCo calls every vector env of these semantics makes take "
                f"{1e6 * statistics.median(in_turn):.1f} us per env step in Sync ({100 * share:.0f} "
                f"% of its time), {1e6 * statistics.median(alone):.1f} us on one instance alone; "
                f"with the rest free and {args.threads} threads scaling perfectly, at most "
                f"{best:.0f} env steps/s: {ceilings}"
            )
            for _, close, _ in contenders.values():
                close()
    print(f"\nload average after: {os.getloadavg()}")


if __name__ == "__main__":
    main()
