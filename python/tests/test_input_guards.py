"""Bad input found by probing the API: each is a named error (or a ``TypeError`` for a wrong
Python type), never a truncated value, a silent infinity, an aborted interpreter or a lost
file."""

from __future__ import annotations

import os
import pathlib
import stat
from typing import Any

import numpy as np
import pytest

import oac2
from oac2.envs import make_vec
from oac2.explore import solve

SMALL: dict[str, Any] = {
    "env": "Pendulum-v1",
    "algo": "sac",
    "seed": 0,
    "total_steps": 400,
    "warmup": 200,
    "epoch_steps": 100,
    "eval_episodes": 1,
    "sac": {"hidden": [8, 8]},
}


def _problem(n: int = 3, d: int = 2) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    return np.zeros((n, d)), np.ones((n, d)), np.ones((n, d))


# -- explore.solve ---------------------------------------------------------------------------


@pytest.mark.parametrize("method", ["oac", "oac2", "oac2-trust-region"])
def test_a_covariance_that_overflows_is_an_error_for_its_state(method: str) -> None:
    """σ = 1e200 has a finite factor L but L Lᵀ = 1e400: as `oac2 explore`, an error naming
    the state, not an infinite covariance."""
    mean, std, grad = _problem()
    std[1] = 1e200
    with pytest.raises(oac2.ExploreError) as e:
        solve(mean, std, grad, method=method)  # type: ignore[arg-type]
    assert (e.value.state, e.value.kind) == (1, "overflow")
    std[1] = 1e150  # Σ = 1e300: representable
    assert np.isfinite(solve(mean, std, grad, method=method).cov).all()  # type: ignore[arg-type]


@pytest.mark.parametrize("method", ["oac", "oac2"])
def test_of_several_overflowing_covariances_the_lowest_state_is_named(method: str) -> None:
    """The covariances are formed in parallel; the error is still the first state's."""
    mean, std, grad = _problem(n=64)
    for k in (57, 9, 40):
        std[k] = 1e200
    with pytest.raises(oac2.ExploreError) as e:
        solve(mean, std, grad, method=method)  # type: ignore[arg-type]
    assert (e.value.state, e.value.kind) == (9, "overflow")


def test_outputs_too_large_to_allocate_are_an_error_not_an_abort() -> None:
    if pathlib.Path("/proc/sys/vm/overcommit_memory").read_text().strip() == "1":
        pytest.skip("this kernel grants any allocation (vm.overcommit_memory = 1)")
    d = 400_000  # 3.2 MB of input, 1.28 TB of factor and as much of covariance
    with pytest.raises(oac2.ExploreError) as e:
        solve(np.zeros(d), np.ones(d), np.ones(d), method="oac")
    assert e.value.kind == "out_of_memory"


def test_complex_and_non_numeric_scalars_are_refused() -> None:
    mean, std, grad = _problem()
    with pytest.raises(oac2.ExploreError) as e:
        solve(mean + 1j, std, grad)
    assert e.value.field == "mean" and e.value.kind == "dtype"
    for bad in ["1", True, None]:
        with pytest.raises(TypeError, match="delta"):
            solve(mean, std, grad, delta=bad)  # type: ignore[arg-type]
    with pytest.raises(oac2.ExploreError) as e:
        solve(mean, std, grad, method="oac", min_entropy=float("nan"))
    assert e.value.field == "min_entropy"
    same = solve(mean, std, grad, delta=np.float32(23.53), min_entropy=np.int64(-6))
    assert np.array_equal(same.mean, solve(mean, std, grad, delta=float(np.float32(23.53))).mean)


# -- make_vec --------------------------------------------------------------------------------


def test_instance_indices_are_integers_in_range() -> None:
    env = make_vec("Hopper-v5", 2, seed=0)
    env.reset()
    q, v = env.get_state(1)
    for bad in [1.7, "1", None]:
        with pytest.raises(TypeError, match="index"):
            env.get_state(bad)  # type: ignore[arg-type]
        with pytest.raises(TypeError, match="index"):
            env.set_state(bad, q, v)  # type: ignore[arg-type]
        with pytest.raises(TypeError, match="index"):
            env.observe(bad)  # type: ignore[arg-type]
    for bad_index in [-1, 2, 10**20]:
        with pytest.raises(oac2.EnvError) as e:
            env.get_state(bad_index)
        assert e.value.field == "index"
    assert np.array_equal(env.get_state(np.int64(1))[0], q)


def test_arrays_of_the_wrong_kind_or_shape_are_refused() -> None:
    env = make_vec("Hopper-v5", 2, seed=0)
    env.reset()
    with pytest.raises(TypeError, match="actions"):
        env.step(np.zeros((2, 3)) + 1j)
    q, v = env.get_state(0)
    with pytest.raises(TypeError, match="qpos"):
        env.set_state(0, q + 1j, v)
    for q2 in (q[None], q[:, None]):
        with pytest.raises(oac2.EnvError) as e:
            env.set_state(0, q2, v)
        assert e.value.field == "qpos" and e.value.kind == "shape"
    with pytest.raises(TypeError, match="options"):
        env.reset(options=[1])  # type: ignore[arg-type]
    with pytest.raises(TypeError, match="copy"):
        make_vec("Hopper-v5", 1, copy="no")  # type: ignore[arg-type]


@pytest.mark.parametrize(
    ("option", "value"),
    [
        ("reset_noise_scale", float("inf")),
        ("ctrl_cost_weight", float("inf")),
        ("healthy_reward", -float("inf")),
        ("frame_skip", 10**12),
        ("frame_skip", 1001),
    ],
)
def test_options_that_give_no_usable_episode_are_refused(option: str, value: Any) -> None:
    """An infinite weight or noise scale gives non-finite rewards or states; a frame_skip of
    10¹² makes a step that never returns."""
    with pytest.raises(oac2.EnvError) as e:
        make_vec("Hopper-v5", 2, seed=0, **{option: value})
    assert e.value.field == option


def test_numpy_scalars_are_options_like_python_numbers() -> None:
    def first_reward(**opts: Any) -> float:
        env = make_vec("Hopper-v5", 1, seed=0, **opts)
        env.reset(seed=0)
        return float(env.step(np.full((1, 3), 0.5))[1][0])

    assert first_reward(ctrl_cost_weight=np.float64(0.01)) == first_reward(ctrl_cost_weight=0.01)
    assert first_reward(frame_skip=np.int64(3)) == first_reward(frame_skip=3)


# -- training, configurations, run folders ---------------------------------------------------


def test_an_empty_run_dir_is_refused_and_the_working_directory_untouched(
    tmp_path: pathlib.Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """``""`` put every run file into the working directory, replacing a run there without
    ``force``."""
    monkeypatch.chdir(tmp_path)
    (tmp_path / "config.toml").write_text("mine\n")
    for force in (False, True):
        with pytest.raises(oac2.TrainError) as e:
            oac2.train("", SMALL, force=force, progress=False)
        assert e.value.field == "run folder"
    assert sorted(os.listdir(tmp_path)) == ["config.toml"]
    assert (tmp_path / "config.toml").read_text() == "mine\n"


def test_settings_take_numpy_scalars_and_refuse_a_key_given_twice_over() -> None:
    plain = oac2.runs.resolve_config(SMALL, total_steps=500, sac={"lr": 1e-3, "hidden": [8, 8]})
    numpy = oac2.runs.resolve_config(
        SMALL, total_steps=np.int64(500), sac={"lr": np.float64(1e-3), "hidden": np.array([8, 8])}
    )
    assert numpy == plain
    with pytest.raises(oac2.TrainError) as e:
        oac2.runs.resolve_config(SMALL, **{"sac": 5, "sac.lr": 1.0})
    assert e.value.field == "sac"


def test_a_config_file_that_is_not_utf8_is_a_read_error(tmp_path: pathlib.Path) -> None:
    path = tmp_path / "bin.toml"
    path.write_bytes(b"\xff\xfe total_steps = 1\n")
    with pytest.raises(oac2.TrainError) as e:
        oac2.runs.resolve_config(path)
    assert e.value.kind == "read" and e.value.path == str(path)


@pytest.mark.parametrize(
    ("key", "value"),
    [("sac.lr", 1e300), ("sac.init_log_alpha", 1000.0), ("sac.target_entropy", 1e308), ("explore.delta", 1e308)],
)
def test_values_that_overflow_the_first_updates_are_refused_before_the_run(
    key: str, value: float, tmp_path: pathlib.Path
) -> None:
    settings: dict[str, Any] = {key: value}
    with pytest.raises(oac2.TrainError) as e:
        oac2.train(tmp_path / "run", SMALL, progress=False, **settings)
    assert e.value.field == key
    assert not (tmp_path / "run").exists()


def test_export_never_replaces_a_device_or_a_folder(tmp_path: pathlib.Path) -> None:
    run = tmp_path / "run"
    oac2.train(run, SMALL, progress=False)
    policy = oac2.load_policy(run)
    for target in (pathlib.Path("/dev/null"), tmp_path):
        with pytest.raises(oac2.TrainError) as e:
            policy.export(target, force=True)
        assert "not a regular file" in str(e.value)
    assert stat.S_ISCHR(os.stat("/dev/null").st_mode)
