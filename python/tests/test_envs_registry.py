"""The ``oac2/<id>`` ids in Gymnasium's registry: ``gymnasium.make_vec`` by id builds
``oac2.envs.make_vec`` with the caller's options, the specs carry Gymnasium's limits, and the
one-instance modes build Gymnasium's own classes."""

from __future__ import annotations

import pathlib
import subprocess
import sys
import warnings

import gymnasium as gym
import numpy as np
import pytest

import oac2
from oac2.envs import NAMESPACE, TASK_IDS, MujocoVectorEnv, make_vec, register_envs

STEPS = 25


def _rollout(env: gym.vector.VectorEnv, seed: int) -> list[tuple[np.ndarray, ...]]:
    """Observations, rewards and flags of ``STEPS`` steps from ``reset(seed=seed)``."""
    obs, _ = env.reset(seed=seed)
    space = env.single_action_space
    assert isinstance(space, gym.spaces.Box)
    actions = np.random.default_rng(seed).uniform(
        space.low, space.high, size=(STEPS, env.num_envs, space.shape[0])
    ).astype(np.float32)
    out: list[tuple[np.ndarray, ...]] = [(obs,)]
    for a in actions:
        obs, rew, term, trunc, _ = env.step(a)
        out.append((obs, rew, term, trunc))
    return out


@pytest.mark.parametrize("task", TASK_IDS)
def test_make_vec_by_id_is_oac2s_vector_env_with_the_same_numbers(task: str) -> None:
    by_id = gym.make_vec(f"{NAMESPACE}/{task}", 3, seed=4)
    assert isinstance(by_id.unwrapped, MujocoVectorEnv) and by_id.num_envs == 3
    assert by_id.unwrapped.spec is not None and by_id.unwrapped.spec.id == f"oac2/{task}"
    direct = make_vec(task, 3, seed=4)
    for a, b in zip(_rollout(by_id, 11), _rollout(direct, 11), strict=True):
        for x, y in zip(a, b, strict=True):
            assert np.array_equal(x, y)
    by_id.close()
    direct.close()


def test_options_reach_the_environment() -> None:
    """A task option given to ``gymnasium.make_vec`` changes what ``make_vec`` with the same
    option computes, and nothing else."""

    def ctrl_terms(env: gym.vector.VectorEnv) -> np.ndarray:
        env.reset(seed=3)
        _, _, _, _, infos = env.step(np.full((2, 8), 0.5, dtype=np.float32))
        env.close()
        return np.asarray(infos["reward_ctrl"])

    by_id = ctrl_terms(gym.make_vec("oac2/Ant-v5", 2, seed=1, ctrl_cost_weight=0.3))
    direct = ctrl_terms(make_vec("Ant-v5", 2, seed=1, ctrl_cost_weight=0.3))
    default = ctrl_terms(make_vec("Ant-v5", 2, seed=1))
    assert np.array_equal(by_id, direct)
    assert np.allclose(by_id, default * 0.3 / 0.5)


def test_the_specs_carry_gymnasiums_limits_and_the_callers_episode_length() -> None:
    for task in TASK_IDS:
        ours, theirs = gym.spec(f"oac2/{task}"), gym.spec(task)
        assert ours.namespace == "oac2" and ours.name == theirs.name
        assert ours.version == theirs.version
        assert ours.max_episode_steps == theirs.max_episode_steps
        assert ours.reward_threshold == theirs.reward_threshold
        assert ours.entry_point == theirs.entry_point
        assert gym.envs.registration.EnvSpec.from_json(ours.to_json()) == ours
    env = gym.make_vec("oac2/Hopper-v5", 2, seed=0, max_episode_steps=5, terminate_when_unhealthy=False)
    env.reset(seed=0)
    truncated = [env.step(np.zeros((2, 3), dtype=np.float32))[3] for _ in range(5)]
    assert [bool(t.any()) for t in truncated] == [False] * 4 + [True]
    assert truncated[-1].all()
    env.close()


def test_the_one_instance_modes_build_gymnasiums_own_classes() -> None:
    sync = gym.make_vec("oac2/Hopper-v5", 2, vectorization_mode="sync")
    assert isinstance(sync, gym.vector.SyncVectorEnv)
    assert type(sync.envs[0].unwrapped).__module__ == "gymnasium.envs.mujoco.hopper_v5"
    sync.close()
    one = gym.make("oac2/HalfCheetah-v5")
    assert type(one.unwrapped).__name__ == "HalfCheetahEnv"
    one.close()


def test_registering_again_changes_nothing() -> None:
    before = {i: gym.spec(i) for i in register_envs()}
    assert sorted(before) == sorted(f"oac2/{t}" for t in TASK_IDS)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        again = register_envs()
    assert [str(w.message) for w in caught] == []
    assert all(gym.spec(i) is before[i] for i in again)


def test_bad_options_by_id_raise_the_named_error() -> None:
    with pytest.raises(oac2.EnvError) as e:
        gym.make_vec("oac2/Hopper-v5", 2, frame_skp=3)
    assert e.value.field == "frame_skp" and e.value.kind == "unknown_option"
    with pytest.raises(oac2.EnvError) as e:
        gym.make_vec("oac2/Walker2d-v5", 0)
    assert isinstance(e.value, ValueError)


def test_the_module_prefix_imports_oac2(tmp_path: pathlib.Path) -> None:
    """``"oac2.envs:oac2/Hopper-v5"`` works in a process that never imported oac2."""
    probe = (
        "import sys, gymnasium as gym\n"
        "assert 'oac2' not in sys.modules\n"
        "e = gym.make_vec('oac2.envs:oac2/Hopper-v5', 2, seed=0)\n"
        "print(type(e.unwrapped).__module__, type(e.unwrapped).__name__, e.num_envs)\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", probe], cwd=tmp_path, capture_output=True, text=True, check=True
    )
    assert out.stdout.split() == ["oac2.envs", "MujocoVectorEnv", "2"]
