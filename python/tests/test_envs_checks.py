"""gymnasium env_checker-style checks of oac2.envs.make_vec: spaces, dtypes, the VectorEnv
API, seeding, copies, the auto-reset modes, and named errors."""

from __future__ import annotations

import inspect
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.vector import AutoresetMode, VectorEnv

import oac2
from oac2.envs import TASK_IDS, make_vec


@pytest.mark.parametrize("env_id", TASK_IDS)
def test_spaces_equal_gymnasiums(env_id: str) -> None:
    ours = make_vec(env_id, 4, seed=0)
    g = gym.make_vec(env_id, 4, vectorization_mode="sync")
    assert isinstance(ours, VectorEnv)
    assert ours.single_observation_space == g.single_observation_space
    assert ours.single_action_space == g.single_action_space
    assert ours.observation_space == g.observation_space
    assert ours.action_space == g.action_space
    assert ours.num_envs == 4
    assert ours.metadata["autoreset_mode"] == AutoresetMode.NEXT_STEP
    assert ours.dt == pytest.approx(g.envs[0].unwrapped.dt)  # type: ignore[attr-defined]
    g.close()


@pytest.mark.parametrize("env_id", TASK_IDS)
def test_reset_and_step_return_gymnasium_types(env_id: str) -> None:
    env = make_vec(env_id, 3, seed=2)
    obs, infos = env.reset(seed=5)
    assert isinstance(obs, np.ndarray) and obs.dtype == np.float64
    assert obs in env.observation_space
    assert isinstance(infos, dict)
    env.action_space.seed(0)
    for _ in range(20):
        obs, rew, term, trunc, infos = env.step(env.action_space.sample())
        assert obs in env.observation_space and obs.shape == (3, env.single_observation_space.shape[0])  # type: ignore[index]
        assert rew.dtype == np.float64 and rew.shape == (3,)
        assert term.dtype == np.bool_ and trunc.dtype == np.bool_ and term.shape == trunc.shape == (3,)
        for key in env.term_names:
            if key in infos:
                assert infos["_" + key].dtype == np.bool_ and infos[key].shape == (3,)
    env.close()
    assert env.closed


def test_seeding_is_deterministic() -> None:
    def rollout(env: oac2.envs.MujocoVectorEnv, seed: int | None) -> list[np.ndarray]:
        out = [env.reset(seed=seed)[0]]
        actions = np.random.default_rng(0).uniform(-1, 1, size=(30, 5, 3)).astype(np.float32)
        out += [env.step(a)[0] for a in actions]
        return out

    a, b = make_vec("Hopper-v5", 5, seed=9), make_vec("Hopper-v5", 5, seed=9)
    ra, rb = rollout(a, None), rollout(b, None)
    assert all(np.array_equal(x, y) for x, y in zip(ra, rb, strict=True))
    assert all(np.array_equal(x, y) for x, y in zip(rollout(a, 4), rollout(b, 4), strict=True))
    c = make_vec("Hopper-v5", 5)
    assert not np.array_equal(c.reset(seed=3)[0], a.reset(seed=4)[0])
    assert np.array_equal(c.reset(seed=4)[0], a.reset(seed=4)[0])
    # Instances draw from their own streams: instance 0 does not depend on N.
    one = make_vec("Hopper-v5", 1)
    assert np.array_equal(one.reset(seed=4)[0][0], a.reset(seed=4)[0][0])


def test_copy_false_returns_the_environment_buffers() -> None:
    env = make_vec("Ant-v5", 2, seed=0, copy=False)
    obs0, _ = env.reset()
    obs1, rew1, *_ = env.step(np.zeros((2, 8), dtype=np.float32))
    obs2, rew2, *_ = env.step(np.zeros((2, 8), dtype=np.float32))
    assert obs1 is obs2 and rew1 is rew2 and obs0 is obs1
    fresh = make_vec("Ant-v5", 2, seed=0)
    f0, _ = fresh.reset()
    f1, *_ = fresh.step(np.zeros((2, 8)))
    assert f1 is not f0


def test_get_state_set_state_round_trip() -> None:
    env = make_vec("Walker2d-v5", 2, seed=1)
    env.reset()
    env.step(np.full((2, 6), 0.3, dtype=np.float32))
    qpos, qvel = env.get_state(1)
    after = env.step(np.full((2, 6), -0.2, dtype=np.float32))[0][1]
    env.set_state(1, qpos, qvel)
    again = env.step(np.full((2, 6), -0.2, dtype=np.float32))[0][1]
    # set_state = mj_resetData + set + mj_forward, as Gymnasium's: warm starts are cleared, so
    # the two steps agree closely but need not be the same bits.
    assert np.allclose(after, again, atol=1e-6)
    assert qpos.shape == (9,) and qvel.shape == (9,)


def test_same_step_mode_reports_final_obs_and_final_info() -> None:
    env = make_vec("InvertedPendulum-v5", 4, seed=0, autoreset_mode="SameStep")
    assert env.metadata["autoreset_mode"] == AutoresetMode.SAME_STEP
    env.reset()
    seen = False
    for _ in range(100):
        obs, rew, term, trunc, infos = env.step(np.full((4, 1), 3.0, dtype=np.float32))
        ended = term | trunc
        if ended.any():
            seen = True
            assert np.array_equal(infos["_final_obs"], ended)
            i = int(np.flatnonzero(ended)[0])
            assert infos["final_obs"][i].shape == (4,)
            assert infos["final_info"]["reward_survive"].dtype == np.int64
            assert not np.array_equal(infos["final_obs"][i], obs[i])
    assert seen


def test_disabled_mode_needs_a_masked_reset() -> None:
    env = make_vec("InvertedPendulum-v5", 2, seed=0, autoreset_mode=AutoresetMode.DISABLED)
    env.reset()
    push = np.array([[3.0], [0.0]], dtype=np.float32)
    for _ in range(100):
        _, _, term, trunc, _ = env.step(push)
        if term[0]:
            break
    assert term[0]
    with pytest.raises(oac2.EnvError) as e:
        env.step(push)
    assert e.value.index == 0
    obs, infos = env.reset(options={"reset_mask": np.array([True, False])})
    env.step(push)


# Gymnasium keyword arguments that are about rendering, not the task.
RENDER_ONLY = {
    "default_camera_config",
    "camera_id",
    "camera_name",
    "render_mode",
    "width",
    "height",
    "visual_options",
}


@pytest.mark.parametrize("env_id", TASK_IDS)
def test_the_options_are_gymnasiums_keyword_arguments(env_id: str) -> None:
    """A misspelt option is refused with the list of the task's options, and that list is
    the keyword arguments of Gymnasium's own v5 class (bar rendering), no more, no less."""
    with pytest.raises(oac2.EnvError) as e:
        make_vec(env_id, 1, no_such_option=1)
    assert e.value.field == "no_such_option" and e.value.kind == "unknown_option"
    listed = str(e.value).split("its options: ", 1)[1]
    ours = set(listed.split(", "))
    cls = gym.spec(env_id).entry_point
    assert isinstance(cls, str)
    module, name = cls.split(":")
    init = getattr(__import__(module, fromlist=[name]), name).__init__
    params = inspect.signature(init).parameters.values()
    theirs = {p.name for p in params if p.kind is p.POSITIONAL_OR_KEYWORD and p.name != "self"}
    theirs |= {p.name for p in params if p.kind is p.KEYWORD_ONLY}
    assert ours == theirs - RENDER_ONLY | {"max_episode_steps"}


@pytest.mark.parametrize("count", [0, -1, 2.9, "4", 2**20 + 1, 10**12, 2**70])
def test_a_bad_count_of_instances_is_refused_by_name(count: Any) -> None:
    """Refused by name: a float is not truncated, and a count no machine could allocate does
    not abort the interpreter."""
    with pytest.raises(oac2.EnvError) as e:
        make_vec("Hopper-v5", count)
    assert e.value.field == "num_envs" and e.value.kind == "invalid_option"


def test_the_extensions_own_guard_refuses_a_count_it_could_not_allocate() -> None:
    with pytest.raises(oac2.EnvError) as e:
        oac2._native._oac2.BatchEnv("Ant-v5", 10**12, [])
    assert e.value.field == "num_envs" and "1000000000000" in str(e.value)
    assert make_vec("Hopper-v5", np.int64(3), seed=0).num_envs == 3


def test_bad_inputs_raise_named_errors() -> None:
    with pytest.raises(oac2.EnvError) as e:
        make_vec("Humanoid-v5", 2)
    assert e.value.field == "env_id" and isinstance(e.value, ValueError)
    with pytest.raises(oac2.EnvError) as e:
        make_vec("Hopper-v5", 2, contact_cost_weight=1.0)
    assert e.value.field == "contact_cost_weight"
    with pytest.raises(oac2.EnvError) as e:
        make_vec("Hopper-v5", 2, healthy_z_range=(1.0, 0.5))
    assert e.value.field == "healthy_z_range"
    with pytest.raises(oac2.EnvError):
        make_vec("Hopper-v5", 0)
    env = make_vec("Hopper-v5", 3, seed=0)
    env.reset()
    bad = np.zeros((3, 3))
    bad[2, 1] = np.inf
    with pytest.raises(oac2.EnvError) as e:
        env.step(bad)
    assert (e.value.index, e.value.field, e.value.kind) == (2, "actions", "non_finite_action")
    with pytest.raises(oac2.EnvError) as e:
        env.step(np.zeros((3, 2)))
    assert e.value.field == "actions"
    with pytest.raises(oac2.EnvError) as e:
        env.set_state(1, np.zeros(5), np.zeros(6))
    assert e.value.field == "qpos"
    with pytest.raises(oac2.EnvError) as e:
        env.get_state(3)
    assert e.value.field == "index"
    env.close()
    with pytest.raises(oac2.EnvError):
        env.step(np.zeros((3, 3)))
