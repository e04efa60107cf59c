"""oac2.train / oac2.resume / oac2.load_policy: the same runs as the command-line tool, bit for
bit; Ctrl-C-style stops resume exactly; bad configurations raise TrainError naming the key."""

from __future__ import annotations

import json
import pathlib
import re
import signal
import struct
import subprocess
import sys
import time
from typing import Any

import numpy as np
import pytest
from numpy.typing import NDArray

import oac2

REPO = pathlib.Path(__file__).resolve().parents[2]

# A small Pendulum run: 5 epochs of 100 steps after a 200-step warm-up, small networks.
SMALL: dict[str, Any] = {
    "env": "Pendulum-v1",
    "algo": "oac2",
    "seed": 3,
    "total_steps": 700,
    "warmup": 200,
    "epoch_steps": 100,
    "eval_episodes": 2,
    "checkpoint_every": 1,
    "replay_capacity": 1000,
    "sac": {"hidden": [32, 32], "batch_size": 64},
}


@pytest.fixture(scope="module")
def reference_run(tmp_path_factory: pytest.TempPathFactory) -> pathlib.Path:
    """One uninterrupted Python run of SMALL."""
    run = tmp_path_factory.mktemp("train") / "ref"
    summary = oac2.train(run, SMALL, progress=False)
    assert summary["env_steps"] == 700
    assert summary["epochs"] == 5
    return run


def test_train_gives_the_command_line_tools_run(
    reference_run: pathlib.Path, oac2_bin: pathlib.Path, tmp_path: pathlib.Path
) -> None:
    cfg = tmp_path / "config.toml"
    cfg.write_text(oac2.runs.resolve_config(SMALL))
    cli_run = tmp_path / "cli"
    subprocess.run(
        [str(oac2_bin), "train", "--config", str(cfg), "--out", str(cli_run)],
        check=True,
        capture_output=True,
    )
    for name in ["config.toml", "metrics.csv", "summary.json"]:
        assert (reference_run / name).read_bytes() == (cli_run / name).read_bytes(), name


def test_progress_callback_sees_every_epoch(tmp_path: pathlib.Path) -> None:
    seen: list[dict[str, Any]] = []
    oac2.train(tmp_path / "run", SMALL, progress=seen.append)
    assert [p["epoch"] for p in seen] == [1, 2, 3, 4, 5]
    assert [p["env_steps"] for p in seen] == [300, 400, 500, 600, 700]
    assert all(p["epochs"] == 5 and np.isfinite(p["eval_return_mean"]) for p in seen)


def test_progress_true_prints_a_line_per_epoch(tmp_path: pathlib.Path, capsys: pytest.CaptureFixture[str]) -> None:
    oac2.train(tmp_path / "run", SMALL)
    lines = capsys.readouterr().err.splitlines()
    assert len(lines) == 5 and lines[0].startswith("oac2: epoch 1/5, 300/700 steps, eval return ")
    # From the second epoch on: the speed and the time left.
    assert all(re.search(r"[0-9.]+ steps/s, [0-9.]+ (s|min|h) left$", l) for l in lines[1:]), lines


def test_progress_speed_is_that_of_the_latest_epochs(capsys: pytest.CaptureFixture[str]) -> None:
    from oac2.runs import _RATE_EPOCHS, _EpochPrinter

    printer = _EpochPrinter()

    def epoch(k: int, now: float) -> None:
        p = {"epoch": k, "epochs": 100, "env_steps": 1000 * k, "total_steps": 100_000}
        printer({**p, "eval_return_mean": 0.0}, now=now)

    # Five epochs at 1 s each, a stop of an hour, then epochs of 10 s (100 steps/s).
    t = 0.0
    for k in range(1, 6):
        epoch(k, t)
        t += 1.0
    t += 3600.0
    for k in range(6, 6 + _RATE_EPOCHS + 5):
        epoch(k, t)
        t += 10.0
    lines = capsys.readouterr().err.splitlines()
    speeds = [float(m.group(1)) for l in lines if (m := re.search(r", ([0-9.]+) steps/s", l))]
    assert len(speeds) == len(lines) - 1, lines
    # While the stop is in the window the speed is far below 100; once the window holds only
    # the latest epochs it is exactly theirs, whatever came before.
    assert speeds[4] < 5.0, lines[5]
    # speeds[i] is epoch i + 2's: at epoch 25 the window (the 20 epochs before) still reaches
    # back to epoch 5, before the stop; at epoch 26 it starts at epoch 6, after it.
    assert speeds[23] < 50.0, lines[24]
    assert speeds[24] == 100.0, lines[25]
    assert speeds[-1] == 100.0, lines[-1]
    assert lines[-1].endswith(f"{(100 - (5 + _RATE_EPOCHS + 5)) * 10 / 60:.0f} min left"), lines[-1]


def test_a_stop_from_python_checkpoints_and_resumes_exactly(
    reference_run: pathlib.Path, tmp_path: pathlib.Path
) -> None:
    run = tmp_path / "stopped"

    def interrupt_at_epoch_2(p: dict[str, Any]) -> None:
        if p["epoch"] == 2:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        oac2.train(run, SMALL, progress=interrupt_at_epoch_2)
    assert not (run / "summary.json").exists()
    assert len((run / "metrics.csv").read_text().splitlines()) < 6
    summary = oac2.resume(run, progress=False)
    want = json.loads((reference_run / "summary.json").read_text())
    assert summary["params_sha256"] == want["params_sha256"]
    assert (run / "metrics.csv").read_bytes() == (reference_run / "metrics.csv").read_bytes()
    with pytest.raises(oac2.TrainError) as e:
        oac2.resume(run, progress=False)
    assert e.value.kind == "already_finished"


def test_ctrl_c_checkpoints_then_raises_keyboard_interrupt(tmp_path: pathlib.Path) -> None:
    run = tmp_path / "sigint"
    long = {**SMALL, "total_steps": 200 + 100 * 400}
    # The child takes Ctrl-C as Python does by default even when this test was started with
    # SIGINT ignored (a background job of a shell without job control passes that on, and
    # Python then installs no handler).
    script = (
        "import signal; signal.signal(signal.SIGINT, signal.default_int_handler); "
        f"import oac2; oac2.train({str(run)!r}, {long!r}, progress=False)"
    )
    proc = subprocess.Popen([sys.executable, "-c", script], stderr=subprocess.PIPE, text=True)
    metrics = run / "metrics.csv"
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and (not metrics.exists() or len(metrics.read_text().splitlines()) < 3):
        time.sleep(0.05)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode != 0 and "KeyboardInterrupt" in err, err
    assert not (run / "summary.json").exists()
    epochs_done = len(metrics.read_text().splitlines()) - 1
    assert 2 <= epochs_done < 400
    assert any((run / "checkpoint").iterdir())
    # The run goes on from its checkpoint (exactness: the test above).
    assert oac2.load_policy(run).seed == 3


def test_a_callback_error_stops_the_run_and_is_raised(tmp_path: pathlib.Path) -> None:
    def fail(p: dict[str, Any]) -> None:
        raise RuntimeError(f"callback failed at epoch {p['epoch']}")

    with pytest.raises(RuntimeError, match="epoch 1"):
        oac2.train(tmp_path / "run", SMALL, progress=fail)
    assert any((tmp_path / "run" / "checkpoint").iterdir())


@pytest.mark.parametrize(
    ("settings", "needle"),
    [
        ({"total_step": 100}, "total_step"),
        ({"sac": {"lr": "fast"}}, "lr"),
        ({"sac.hidden": [64, 0]}, "sac.hidden"),
        ({"epoch_steps": 0}, "epoch_steps"),
        ({"env": "NoSuchTask-v0"}, "NoSuchTask-v0"),
        ({"algo": "ppo"}, "ppo"),
        ({"explore": {"delta": -1.0}}, "delta"),
    ],
)
def test_bad_configurations_name_the_key(settings: dict[str, Any], needle: str, tmp_path: pathlib.Path) -> None:
    with pytest.raises(oac2.TrainError) as e:
        oac2.train(tmp_path / "run", SMALL, progress=False, **settings)
    assert needle in str(e.value)
    # Nothing was written for a configuration that does not start.
    assert not (tmp_path / "run").exists()


def test_values_python_cannot_write_as_toml_are_type_errors() -> None:
    with pytest.raises(TypeError, match="sac.lr"):
        oac2.runs.resolve_config(SMALL, sac={"lr": object()})


def test_a_folder_with_a_run_is_kept_unless_forced(reference_run: pathlib.Path, tmp_path: pathlib.Path) -> None:
    before = (reference_run / "metrics.csv").read_bytes()
    with pytest.raises(oac2.TrainError) as e:
        oac2.train(reference_run, SMALL, progress=False)
    assert e.value.kind == "run_folder_exists"
    assert e.value.path is not None and pathlib.Path(e.value.path) == reference_run
    assert (reference_run / "metrics.csv").read_bytes() == before
    copy = tmp_path / "copy"
    oac2.train(copy, SMALL, progress=False)
    summary = oac2.train(copy, SMALL, progress=False, force=True)
    assert summary["params_sha256"] == json.loads((reference_run / "summary.json").read_text())["params_sha256"]


def _read_safetensors(path: pathlib.Path) -> dict[str, NDArray[np.float32]]:
    """A safetensors file by its format (8-byte little-endian header length, JSON header,
    raw little-endian data), without the safetensors package."""
    raw = path.read_bytes()
    (n,) = struct.unpack("<Q", raw[:8])
    header = json.loads(raw[8 : 8 + n])
    data = raw[8 + n :]
    out = {}
    for name, t in header.items():
        if name == "__metadata__":
            continue
        assert t["dtype"] == "F32"
        lo, hi = t["data_offsets"]
        out[name] = np.frombuffer(data[lo:hi], dtype="<f4").reshape(t["shape"])
    return out


def test_policy_acts_as_its_exported_network(reference_run: pathlib.Path, tmp_path: pathlib.Path) -> None:
    policy = oac2.load_policy(reference_run)
    assert (policy.env, policy.algo, policy.seed, policy.obs_dim, policy.act_dim) == ("Pendulum-v1", "oac2", 3, 3, 1)
    assert policy.params_sha256 == json.loads((reference_run / "summary.json").read_text())["params_sha256"]
    info = policy.export(tmp_path / "policy.safetensors")
    assert info["tensors"] == 6
    w = _read_safetensors(tmp_path / "policy.safetensors")
    obs = np.random.default_rng(0).uniform(-1.0, 1.0, (50, 3))
    h = obs.astype(np.float32)
    for i in range(3):
        h = h @ w[f"policy.layer{i}.weight"].T + w[f"policy.layer{i}.bias"]
        if i < 2:
            h = np.maximum(h, 0)
    want = np.tanh(h[:, :1].astype(np.float64))
    got = policy.act(obs, scaled=False)
    assert got.shape == (50, 1) and got.dtype == np.float64
    np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-6)
    # Scaled to Pendulum's [-2, 2] (low + ½(a + 1)(high − low)); one row in, one action out;
    # float32 input as well.
    scaled = -2.0 + 0.5 * (got + 1.0) * 4.0
    np.testing.assert_array_equal(policy.act(obs), scaled)
    # A lone row takes the one-state f32 path: the same action up to f32 rounding.
    np.testing.assert_allclose(policy.act(obs[7]), scaled[7], rtol=1e-6, atol=1e-7)
    np.testing.assert_array_equal(policy.act(obs.astype(np.float32)), policy.act(obs.astype(np.float32).astype(np.float64)))
    # Any memory order: a Fortran-ordered copy and a strided view give the same actions.
    np.testing.assert_array_equal(policy.act(np.asfortranarray(obs)), policy.act(obs))
    np.testing.assert_array_equal(policy.act(np.repeat(obs, 2, axis=0)[::2]), policy.act(obs))


def test_policy_rejects_bad_observations(reference_run: pathlib.Path) -> None:
    policy = oac2.load_policy(reference_run)
    with pytest.raises(oac2.TrainError) as e:
        policy.act(np.zeros((4, 5)))
    assert e.value.field == "obs" and "(N, 3)" in str(e.value)
    bad = np.zeros((4, 3))
    bad[2, 1] = np.nan
    with pytest.raises(oac2.TrainError, match="row 2"):
        policy.act(bad)


@pytest.mark.parametrize(
    ("episodes", "seed", "field"),
    [(0, 1, "episodes"), (-1, 1, "episodes"), (2.5, 1, "episodes"), (2**20 + 1, 1, "episodes"),
     (10**30, 1, "episodes"), (1, -1, "seed"), (1, 2**64, "seed"), (1, 1.5, "seed")],
)
def test_policy_evaluate_refuses_bad_counts_and_seeds_by_name(
    reference_run: pathlib.Path, episodes: Any, seed: Any, field: str
) -> None:
    """Each is a named ``TrainError``: no float truncated, no ``OverflowError``, no episode run."""
    with pytest.raises(oac2.TrainError) as e:
        oac2.load_policy(reference_run).evaluate(episodes, seed=seed)
    assert e.value.field == field and e.value.kind == "invalid_config"


def test_policy_evaluates_as_the_command_line_tool(reference_run: pathlib.Path, oac2_bin: pathlib.Path) -> None:
    result = oac2.load_policy(reference_run).evaluate(3, seed=11)
    assert len(result["returns"]) == 3
    assert result["mean"] == pytest.approx(float(np.mean(result["returns"])))
    out = subprocess.run(
        [str(oac2_bin), "eval", str(reference_run), "--episodes", "3", "--seed", "11"],
        check=True,
        capture_output=True,
        text=True,
    ).stdout
    m = re.search(r"return (-?[0-9.]+) ± ([0-9.]+)", out)
    assert m is not None, out
    assert f"{result['mean']:.2f}" == m.group(1) and f"{result['std']:.2f}" == m.group(2)


def test_load_policy_needs_a_checkpoint(tmp_path: pathlib.Path) -> None:
    with pytest.raises(oac2.TrainError) as e:
        oac2.load_policy(tmp_path)
    assert e.value.kind in ("no_checkpoint", "checkpoint")


def test_verify_run_replays_every_epoch_and_the_parameter_hash(reference_run: pathlib.Path) -> None:
    before = {p.name: p.read_bytes() for p in reference_run.iterdir() if p.is_file()}
    v = oac2.verify_run(reference_run, "all")
    assert v.passed and v.mismatches == []
    assert (v.epochs, v.recorded_epochs, v.values) == (5, 5, 5 * 17)
    assert v.params_sha256 is not None
    summary = json.loads((reference_run / "summary.json").read_text())
    assert v.params_sha256 == {"recorded": summary["params_sha256"], "computed": summary["params_sha256"]}
    first = oac2.verify_run(reference_run)
    assert first.passed and first.epochs == 1 and first.params_sha256 is None
    after = {p.name: p.read_bytes() for p in reference_run.iterdir() if p.is_file()}
    assert after == before, "verify_run wrote into the run folder"


def test_verify_run_names_each_changed_value(reference_run: pathlib.Path, tmp_path: pathlib.Path) -> None:
    import shutil

    run = tmp_path / "edited"
    shutil.copytree(reference_run, run)
    lines = (run / "metrics.csv").read_text().splitlines()
    header = lines[0].split(",")
    col = header.index("actor_loss")
    row = lines[3].split(",")
    old, row[col] = row[col], "1.5"
    lines[3] = ",".join(row)
    (run / "metrics.csv").write_text("\n".join(lines) + "\n")
    v = oac2.verify_run(run, 4, scratch=tmp_path)
    assert not v.passed
    assert v.mismatches == [{"epoch": 3, "column": "actor_loss", "recorded": "1.5", "computed": old}]
    # The scratch folder was removed: only the copied run is left.
    assert [p.name for p in tmp_path.iterdir()] == ["edited"]


def test_a_committed_reproduction_run_replays_its_first_epoch() -> None:
    run = REPO / "docs" / "reproduction" / "Hopper-v5_oac2_s0"
    v = oac2.verify_run(run)
    assert v.passed, v.mismatches
    assert (v.epochs, v.recorded_epochs) == (1, 90)


@pytest.mark.parametrize(
    ("epochs", "kind", "needle"),
    [
        (0, "invalid_config", "`epochs` = 0: expected 1"),
        (1.5, "invalid_config", "expected an integer"),
        ("some", "invalid_config", "expected an integer >= 1 or 'all'"),
        (True, "invalid_config", "expected an integer >= 1 or 'all'"),
        (6, "epochs_out_of_range", "--epochs 6: expected 1 to 5"),
    ],
)
def test_verify_run_refuses_a_bad_epoch_count_by_name(
    reference_run: pathlib.Path, epochs: Any, kind: str, needle: str
) -> None:
    with pytest.raises(oac2.TrainError, match=re.escape(needle)) as e:
        oac2.verify_run(reference_run, epochs)
    assert e.value.kind == kind
    assert e.value.field == "epochs"


def test_verify_run_refuses_folders_it_cannot_replay(tmp_path: pathlib.Path) -> None:
    cases = [
        (tmp_path / "missing", "not_a_folder", "is not a folder"),
        (tmp_path, "not_a_run", "has no config.toml"),
        (REPO / "docs" / "reproduction" / "Hopper-v5_sb3-sac_s0", "not_a_run", "a peer's run"),
    ]
    for path, kind, needle in cases:
        with pytest.raises(oac2.TrainError, match=re.escape(needle)) as e:
            oac2.verify_run(path)
        assert e.value.kind == kind, path
        assert e.value.path == str(path)
