"""oac2.explore.solve: the same bits as `oac2 explore` (the Rust API), batched and single;
named errors."""

from __future__ import annotations

import json
import pathlib
import subprocess
import zlib
from typing import Any

import numpy as np
import pytest
from numpy.typing import NDArray

import oac2
from oac2.explore import Method, Solution, solve

METHODS: tuple[Method, ...] = ("oac", "oac2", "oac2-trust-region")


def random_problems(
    rng: np.random.Generator, n: int, d: int, kind: str
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """`n` states of dimension `d`; `kind` = concave / indefinite / diagonal Hessians."""
    mean = rng.normal(size=(n, d))
    std = np.exp(rng.uniform(-2.0, 0.5, size=(n, d)))
    grad = rng.normal(size=(n, d)) * 3.0
    a = rng.normal(size=(n, d, d))
    sym = (a + np.transpose(a, (0, 2, 1))) / 2.0
    if kind == "concave":
        hess = -(a @ np.transpose(a, (0, 2, 1))) - 0.1 * np.eye(d)
    elif kind == "diagonal":
        hess = np.zeros((n, d, d))
        idx = np.arange(d)
        hess[:, idx, idx] = rng.normal(size=(n, d))
    else:
        hess = sym
    return mean, std, grad, hess


def cli_answers(oac2_bin: pathlib.Path, lines: list[dict[str, Any]]) -> list[dict[str, Any]]:
    text = "".join(json.dumps(line) + "\n" for line in lines)
    out = subprocess.run(
        [str(oac2_bin), "explore"], input=text, capture_output=True, text=True, check=False
    )
    answers = [json.loads(a) for a in out.stdout.splitlines()]
    assert len(answers) == len(lines), out.stderr
    return answers


def assert_bits(ours: Any, theirs: Any, what: str) -> None:
    a = np.asarray(ours, dtype=np.float64)
    b = np.asarray(theirs, dtype=np.float64)
    assert a.shape == b.shape, what
    assert np.array_equal(a.view(np.uint64), b.view(np.uint64)), (
        f"{what}: not bit-identical, max |diff| {np.max(np.abs(a - b))}"
    )


def check_against_cli(sol: Solution, k: int, ans: dict[str, Any], single: bool) -> None:
    def at(x: NDArray[Any]) -> Any:
        return x if single else x[k]

    assert "error" not in ans, ans
    assert_bits(at(sol.mean), ans["mean"], "mean")
    assert_bits(at(sol.cov), ans["cov"], "cov")
    for name in ("omega", "kl", "entropy", "objective"):
        assert_bits(at(getattr(sol, name)), ans[name], name)
    assert_bits(at(sol.lambda_), ans["lambda"], "lambda")
    assert str(at(sol.method_used)) == ans["method_used"]
    if ans["concave"] is None:
        # "oac" does not test concavity: null in JSON, False in the arrays.
        assert not bool(at(sol.concave))
    else:
        assert bool(at(sol.concave)) == ans["concave"]
    assert bool(at(sol.fallback)) == (ans["fallback"] == "entropy-infeasible")


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("kind", ["concave", "indefinite", "diagonal", "linear"])
def test_solve_is_bit_identical_to_oac2_explore(
    oac2_bin: pathlib.Path, method: Method, kind: str
) -> None:
    rng = np.random.default_rng(zlib.crc32(f"{method}/{kind}".encode()))
    lines: list[dict[str, Any]] = []
    sols: list[tuple[Solution, int]] = []
    for d in (1, 2, 3, 6, 8, 11):
        # min_entropy = 4 makes some states' entropy bound infeasible (the fallback).
        for min_entropy in (-6.0, 4.0):
            mean, std, grad, hess = random_problems(rng, 7, d, kind)
            h = None if kind == "linear" else hess
            sol = solve(mean, std, grad, h, delta=2.5, min_entropy=min_entropy, method=method)
            for k in range(7):
                line: dict[str, Any] = {
                    "mean": mean[k].tolist(),
                    "std": std[k].tolist(),
                    "grad": grad[k].tolist(),
                    "delta": 2.5,
                    "min_entropy": min_entropy,
                    "method": method,
                }
                if h is not None:
                    line["hess"] = h[k].tolist()
                lines.append(line)
                sols.append((sol, k))
    for (sol, k), ans in zip(sols, cli_answers(oac2_bin, lines), strict=True):
        check_against_cli(sol, k, ans, single=False)
    # Paper mode answers non-concave states by eq. 10 without looking at the entropy bound.
    if method == "oac2-trust-region" or (method == "oac2" and kind == "concave"):
        assert any(bool(s.fallback[k]) for s, k in sols), "no fallback case was exercised"


@pytest.mark.parametrize("method", METHODS)
def test_single_state_equals_its_row_of_a_batch(method: Method) -> None:
    rng = np.random.default_rng(5)
    mean, std, grad, hess = random_problems(rng, 9, 6, "indefinite")
    batch = solve(mean, std, grad, hess, method=method)
    for k in range(9):
        one = solve(mean[k], std[k], grad[k], hess[k], method=method)
        assert one.mean.shape == (6,) and one.cov.shape == (6, 6) and one.kl.shape == ()
        for name in ("mean", "cov", "factor", "lambda_", "omega", "kl", "entropy", "objective"):
            assert_bits(getattr(one, name), getattr(batch, name)[k], name)
        assert one.method_used == batch.method_used[k]


def test_paper_defaults_and_result_types() -> None:
    sol = solve([0.0, 0.0], [1.0, 0.5], [1.0, -2.0], [[-1.0, 0.2], [0.2, -0.5]])
    assert sol.method_used == "oac2" and bool(sol.concave)
    assert float(sol.kl) <= 23.53 * (1 + 1e-9)
    assert np.allclose(sol.factor @ sol.factor.T, sol.cov, rtol=0, atol=1e-12)
    batch = solve(np.zeros((3, 2)), np.ones((3, 2)), np.ones((3, 2)), method="oac")
    assert batch.mean.dtype == np.float64 and batch.mean.flags.c_contiguous
    assert batch.concave.dtype == np.bool_ and batch.fallback.dtype == np.bool_
    assert batch.method_used.tolist() == ["oac"] * 3
    assert np.allclose(batch.kl, 23.53)


def test_float32_and_fortran_order_inputs_give_the_same_answers() -> None:
    rng = np.random.default_rng(11)
    mean, std, grad, hess = random_problems(rng, 16, 5, "concave")
    m32, s32, g32, h32 = (x.astype(np.float32) for x in (mean, std, grad, hess))
    ref = solve(*(x.astype(np.float64) for x in (m32, s32, g32, h32)))
    got = solve(m32, s32, g32, h32)
    assert_bits(got.mean, ref.mean, "float32 mean")
    assert_bits(got.cov, ref.cov, "float32 cov")
    fortran = solve(*(np.asfortranarray(x) for x in (mean, std, grad, hess)))
    c_order = solve(mean, std, grad, hess)
    assert_bits(fortran.mean, c_order.mean, "F-order mean")
    assert_bits(fortran.factor, c_order.factor, "F-order factor")
    strided = solve(mean[::2], std[::2], grad[::2], hess[::2])
    assert_bits(strided.mean, c_order.mean[::2], "strided mean")


def test_non_finite_input_names_state_field_and_index() -> None:
    rng = np.random.default_rng(3)
    mean, std, grad, hess = random_problems(rng, 5, 3, "concave")
    mean[3, 1] = np.nan
    with pytest.raises(oac2.ExploreError) as e:
        solve(mean, std, grad, hess)
    assert isinstance(e.value, ValueError)
    assert (e.value.state, e.value.field, e.value.index, e.value.kind) == (3, "mean", 1, "non_finite")
    assert "state 3" in str(e.value)


def test_bad_std_hessian_delta_and_strict_entropy_are_named() -> None:
    rng = np.random.default_rng(4)
    mean, std, grad, hess = random_problems(rng, 4, 3, "concave")
    bad_std = std.copy()
    bad_std[2, 0] = -1.0
    with pytest.raises(oac2.ExploreError) as e:
        solve(mean, bad_std, grad, hess)
    assert (e.value.state, e.value.field, e.value.index) == (2, "std", 0)
    bad_h = hess.copy()
    bad_h[1, 0, 2] += 1.0
    with pytest.raises(oac2.ExploreError) as e:
        solve(mean, std, grad, bad_h)
    assert (e.value.state, e.value.field, e.value.kind) == (1, "hess", "asymmetric_hessian")
    with pytest.raises(oac2.ExploreError) as e:
        solve(mean, std, grad, hess, delta=-1.0)
    assert e.value.field == "delta"
    with pytest.raises(oac2.ExploreError) as e:
        solve(mean, std, grad, hess, min_entropy=50.0, entropy_bound="strict")
    assert (e.value.state, e.value.field, e.value.kind) == (0, "min_entropy", "infeasible_entropy_bound")
    flagged = solve(mean, std, grad, hess, min_entropy=50.0)
    assert flagged.fallback.all() and (flagged.method_used == "oac").all()


def test_bad_shapes_are_named() -> None:
    z = np.zeros((4, 3))
    with pytest.raises(oac2.ExploreError) as e:
        solve(z, np.ones((4, 2)), z)
    assert (e.value.field, e.value.kind) == ("std", "shape")
    with pytest.raises(oac2.ExploreError) as e:
        solve(z, np.ones((4, 3)), z, np.zeros((4, 3, 2)))
    assert e.value.field == "hess"
    with pytest.raises(oac2.ExploreError) as e:
        solve(np.zeros((2, 2, 2)), np.ones((2, 2, 2)), np.zeros((2, 2, 2)))
    assert e.value.field == "mean"
    with pytest.raises(oac2.ExploreError) as e:
        solve(z, np.ones((4, 3)), z, method="sac")  # type: ignore[arg-type]
    assert e.value.field == "method"
    with pytest.raises(oac2.ExploreError) as e:
        solve(np.zeros((2, 0)), np.ones((2, 0)), np.zeros((2, 0)))
    assert e.value.kind == "zero_dimension"
