"""oac2.envs.make_vec against gymnasium.make_vec(..., vectorization_mode="sync") on MuJoCo
3.17.0: from Gymnasium's own reset states and the same actions, 300 steps of observations,
rewards, flags and infos (reward terms, reset info, final_obs/final_info) are the same bits,
auto-reset steps included, in both auto-reset modes."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.vector import AutoresetMode, SyncVectorEnv, VectorEnv
from numpy.typing import NDArray

from oac2.envs import TASK_IDS, MujocoVectorEnv, make_vec

STEPS = 300
N = 3


def same_bits(a: Any, b: Any, what: str) -> None:
    a, b = np.asarray(a), np.asarray(b)
    assert a.shape == b.shape, f"{what}: shape {a.shape} != {b.shape}"
    assert a.dtype == b.dtype, f"{what}: dtype {a.dtype} != {b.dtype}"
    if a.dtype == object:
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            assert (x is None) == (y is None), f"{what}[{i}]"
            if x is not None:
                same_bits(x, y, f"{what}[{i}]")
        return
    if a.dtype.kind == "f":
        ok = np.array_equal(a, b, equal_nan=True) and np.array_equal(np.signbit(a), np.signbit(b))
        assert ok, f"{what}: max |diff| {np.max(np.abs(a - b))}"
    else:
        assert np.array_equal(a, b), f"{what}: {a} != {b}"


# Ant's `distance_from_origin` is `np.linalg.norm(qpos[0:2])`, i.e. BLAS `ddot` of two
# numbers: whether the kernel fuses the second product depends on the BLAS build and the CPU
# (the golden files were recorded where it does, and the Rust core follows them; NumPy 2.4's
# OpenBLAS on some CPUs does not). The two differ by at most one rounding of the sum.
ONE_ROUNDING_KEYS = {"distance_from_origin"}


def same_infos(ours: dict[str, Any], theirs: dict[str, Any], what: str) -> None:
    assert set(ours) == set(theirs), f"{what}: keys {sorted(ours)} != {sorted(theirs)}"
    for key, value in theirs.items():
        if isinstance(value, dict):
            same_infos(ours[key], value, f"{what}[{key}]")
        elif key in ONE_ROUNDING_KEYS:
            assert ours[key].dtype == value.dtype, f"{what}[{key}] dtype"
            np.testing.assert_array_max_ulp(ours[key], value, maxulp=1)
        else:
            same_bits(ours[key], value, f"{what}[{key}]")


def gym_state(g: SyncVectorEnv, i: int) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    data = g.envs[i].unwrapped.data  # type: ignore[attr-defined]
    return data.qpos.copy(), data.qvel.copy()


def adopt_reset(ours: MujocoVectorEnv, g: SyncVectorEnv, i: int) -> None:
    ours.set_state(i, *gym_state(g, i))


def patch_reset_rows(ours: MujocoVectorEnv, rows: NDArray[np.bool_], obs: NDArray[np.float64], infos: dict[str, Any]) -> None:
    """After set_state (SAME_STEP, initial reset): the reported reset rows, recomputed from
    the adopted states."""
    assert ours._env is not None
    for i in np.flatnonzero(rows).tolist():
        obs[i] = ours.observe(int(i))
        for key, value in ours._env.reset_info(int(i)):
            infos[key][i] = value


AnyVectorEnv = VectorEnv[Any, Any, Any]
Wrap = Callable[[AnyVectorEnv], AnyVectorEnv]


def run_parity(
    env_id: str,
    mode: AutoresetMode,
    *,
    max_episode_steps: int | None = None,
    seed: int = 7,
    wrap: Wrap | None = None,
    **options: Any,
) -> dict[str, int]:
    """300 steps side by side; with `wrap`, both are stepped through the same Gymnasium
    vector wrappers (built twice, one chain per side), the states adopted underneath."""
    spec = gym.spec(env_id)
    if max_episode_steps is not None:
        spec = dataclasses.replace(spec, max_episode_steps=max_episode_steps)
        options["max_episode_steps"] = max_episode_steps
    g = gym.make_vec(spec, N, vectorization_mode="sync", vector_kwargs={"autoreset_mode": mode}, **options)
    assert isinstance(g, SyncVectorEnv)
    ours = make_vec(env_id, N, seed=1, autoreset_mode=mode, **options)
    gw: AnyVectorEnv = g if wrap is None else wrap(g)
    ow: AnyVectorEnv = ours if wrap is None else wrap(ours)
    gobs, ginfo = gw.reset(seed=seed)
    oobs, oinfo = ow.reset()
    for i in range(N):
        adopt_reset(ours, g, i)
    patch_reset_rows(ours, np.ones(N, dtype=np.bool_), oobs, oinfo)
    same_bits(oobs, gobs, "reset obs")
    same_infos(oinfo, ginfo, "reset infos")
    rng = np.random.default_rng(seed)
    space = g.single_action_space
    assert isinstance(space, gym.spaces.Box)
    pending = np.zeros(N, dtype=np.bool_)
    counts = {"terminated": 0, "truncated": 0, "episodes": 0}
    for t in range(STEPS):
        actions = rng.uniform(space.low, space.high, size=(N, space.shape[0])).astype(np.float32)
        gobs, grew, gterm, gtrunc, ginfo = gw.step(actions)
        if mode == AutoresetMode.NEXT_STEP:
            # Gymnasium reset these instances in this step: adopt its reset states first.
            for i in np.flatnonzero(pending).tolist():
                adopt_reset(ours, g, i)
            oobs, orew, oterm, otrunc, oinfo = ow.step(actions)
            pending = gterm | gtrunc
        else:
            assert wrap is None, "SAME_STEP patches the reset rows after the step: no wrappers"
            oobs, orew, oterm, otrunc, oinfo = ours.step(actions)
            ended = gterm | gtrunc
            for i in np.flatnonzero(ended).tolist():
                adopt_reset(ours, g, i)
            patch_reset_rows(ours, ended, oobs, oinfo)
        where = f"{env_id} {mode.value} step {t}"
        same_bits(orew, grew, f"{where} rewards")
        same_bits(oterm, gterm, f"{where} terminations")
        same_bits(otrunc, gtrunc, f"{where} truncations")
        same_bits(oobs, gobs, f"{where} obs")
        for info in (oinfo, ginfo):
            # RecordEpisodeStatistics' wall-clock time of each episode: the one field that
            # cannot agree.
            if "episode" in info:
                assert info["episode"].pop("t").shape == (N,)
        same_infos(oinfo, ginfo, f"{where} infos")
        counts["episodes"] += int(np.sum(ginfo.get("_episode", False)))
        counts["terminated"] += int(gterm.sum())
        counts["truncated"] += int(gtrunc.sum())
    gw.close()
    ow.close()
    return counts


@pytest.mark.parametrize("mode", [AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP], ids=lambda m: m.value)
@pytest.mark.parametrize("env_id", TASK_IDS)
def test_gymnasium_parity_300_steps(env_id: str, mode: AutoresetMode) -> None:
    counts = run_parity(env_id, mode)
    if env_id in ("Hopper-v5", "Walker2d-v5", "InvertedPendulum-v5"):
        assert counts["terminated"] > 0, "no auto-reset was exercised"


@pytest.mark.parametrize("mode", [AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP], ids=lambda m: m.value)
def test_gymnasium_parity_through_truncation(mode: AutoresetMode) -> None:
    counts = run_parity("HalfCheetah-v5", mode, max_episode_steps=70)
    assert counts["truncated"] >= 4 * N
    counts = run_parity("Ant-v5", mode, max_episode_steps=90, seed=3)
    assert counts["truncated"] + counts["terminated"] >= N


def test_gymnasium_vector_wrappers_see_the_same_numbers() -> None:
    """A drop-in VectorEnv: Gymnasium's own vector wrappers on top of it compute the numbers
    they compute on SyncVectorEnv (episode returns and lengths, running reward normalisation,
    action clipping), through auto-resets."""
    from gymnasium.wrappers import vector as wrappers

    def chain(env: AnyVectorEnv) -> AnyVectorEnv:
        clipped = wrappers.ClipAction(env)
        normalised = wrappers.NormalizeReward(clipped, gamma=0.99)
        return wrappers.RecordEpisodeStatistics(normalised)

    counts = run_parity("Hopper-v5", AutoresetMode.NEXT_STEP, wrap=chain)
    assert counts["episodes"] >= N, f"only {counts['episodes']} episodes ended"


def test_gymnasium_parity_with_task_options() -> None:
    run_parity(
        "Hopper-v5",
        AutoresetMode.NEXT_STEP,
        ctrl_cost_weight=0.01,
        healthy_z_range=(0.5, float("inf")),
        reset_noise_scale=0.02,
    )
    run_parity("Ant-v5", AutoresetMode.SAME_STEP, include_cfrc_ext_in_observation=False, contact_cost_weight=1e-3)
