"""The exploration solver on NumPy arrays: OAC (eq. 10) and OAC2 (eq. 14, Prop. 2).

Per state, with target policy ``pi_T = N(mean, diag(std**2))`` over the pre-tanh action and the
critics' upper bound modelled at ``mean`` by ``q0 + grad.(u - mean) + 1/2 (u - mean).hess.(u - mean)``,
:func:`solve` returns the exploration policy ``pi_E = N(mean_E, cov_E)`` — the same bits as
``oac2 explore`` and the Rust ``oac2::explore::solve_batch``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Literal, SupportsFloat

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ._native import ExploreError, _oac2

Method = Literal["oac", "oac2", "oac2-trust-region"]
EntropyBound = Literal["fallback", "strict"]

__all__ = ["EntropyBound", "ExploreError", "Method", "Solution", "solve"]


@dataclass(frozen=True)
class Solution:
    """The exploration policies of a batch of states (leading dimension ``N``; none for a
    single state given as 1-D arrays).

    Sample ``u = mean + factor @ z`` with ``z ~ N(0, I)``: ``cov = factor @ factor.T``.
    """

    mean: NDArray[np.float64]
    """``mu_E``, ``(N, d)``."""
    cov: NDArray[np.float64]
    """``Sigma_E``, ``(N, d, d)``."""
    factor: NDArray[np.float64]
    """``L`` with ``Sigma_E = L L^T`` (not triangular in general), ``(N, d, d)``."""
    method_used: NDArray[np.str_]
    """``"oac"`` (the closed form of eq. 10, ``Sigma_E = Sigma_T``) or ``"oac2"``, ``(N,)``."""
    concave: NDArray[np.bool_]
    """Whether ``hess`` was negative definite (``False`` without one), ``(N,)``. Always
    ``False`` for ``method="oac"``, which does not test it (eq. 10 does not use ``hess``; the
    JSON answer of ``oac2 explore`` says ``null`` there)."""
    lambda_: NDArray[np.float64]
    """KL multiplier ``lambda >= 0``, ``(N,)``."""
    omega: NDArray[np.float64]
    """Entropy multiplier ``omega >= 0``, ``(N,)``."""
    kl: NDArray[np.float64]
    """Achieved ``KL(pi_E || pi_T)``, ``(N,)``."""
    entropy: NDArray[np.float64]
    """Achieved ``entropy(pi_E)``, ``(N,)``."""
    objective: NDArray[np.float64]
    """``E[q] - q0`` under the model, ``(N,)``."""
    fallback: NDArray[np.bool_]
    """``True`` where OAC2's entropy bound could not be met within ``delta`` and the state got
    eq. 10's answer instead (Rust ``Fallback::EntropyInfeasible``, JSON
    ``"fallback": "entropy-infeasible"``), ``(N,)``. Always ``False`` with
    ``entropy_bound="strict"`` (such a state raises instead) and for ``method="oac"``."""


def _error(message: str, field: str, kind: str) -> ExploreError:
    err = ExploreError(message)
    err.state, err.field, err.index, err.kind = None, field, None, kind
    return err


def _real(x: Any, name: str) -> float:
    """A real number (an int, float or NumPy real scalar; not a bool or a string), finite."""
    if isinstance(x, (bool, np.bool_)) or not isinstance(x, (int, float, np.integer, np.floating)):
        raise TypeError(f"{name} must be a real number, got {type(x).__name__}")
    v = float(x)
    if not np.isfinite(v):
        raise _error(f"{name} = {v}: expected a finite number", name, "non_finite")
    return v


def _as_float(x: ArrayLike, name: str) -> NDArray[Any]:
    a = np.asarray(x)
    if a.dtype != np.float64 and a.dtype != np.float32:
        # Complex is a number too, but casting it would drop the imaginary part.
        if a.dtype.kind not in "biuf":
            raise _error(f"{name} must be an array of numbers, got dtype {a.dtype}", name, "dtype")
        a = a.astype(np.float64)
    return a


def solve(
    mean: ArrayLike,
    std: ArrayLike,
    grad: ArrayLike,
    hess: ArrayLike | None = None,
    *,
    delta: SupportsFloat = 23.53,
    min_entropy: SupportsFloat = -6.0,
    method: Method = "oac2",
    entropy_bound: EntropyBound = "fallback",
) -> Solution:
    """Solves the exploration problem of every state.

    Args:
        mean: ``mu_T``, ``(N, d)`` or ``(d,)`` for one state.
        std: ``sigma`` (all ``> 0``), the shape of ``mean``.
        grad: ``h``, the gradient of ``Q_UB`` w.r.t. the pre-tanh action at ``mean``.
        hess: ``H``, ``(N, d, d)`` or ``(d, d)``, symmetric; ``None`` for the linear model.
        delta: the KL budget ``delta > 0`` (paper: 23.53).
        min_entropy: ``epsilon``, the least entropy of ``pi_E`` (paper: -6; OAC2 only).
        method: ``"oac"`` (eq. 10), ``"oac2"`` (the paper's Algorithm 1: second order where
            ``hess`` is negative definite, else eq. 10) or ``"oac2-trust-region"`` (second
            order in every state).
        entropy_bound: ``"fallback"`` gives a state whose entropy bound cannot be met within
            ``delta`` eq. 10's answer, flagged in :attr:`Solution.fallback`; ``"strict"``
            raises :class:`ExploreError` for it.

    Float32 or float64 inputs in any memory order are accepted; C-contiguous float64 arrays
    are read without a copy. The states are solved in parallel (rayon) with the GIL released.

    Returns:
        A :class:`Solution`; arrays have no leading ``N`` when ``mean`` is 1-D.

    Raises:
        ExploreError: a ``ValueError`` naming the state (``state``), the input (``field``),
            the flat index within the state (``index``) and the reason (``kind``) — for bad
            shapes, NaN or infinite inputs, ``std <= 0``, an asymmetric ``hess``, ...
    """
    if method not in ("oac", "oac2", "oac2-trust-region"):
        raise _error(
            f"method must be 'oac', 'oac2' or 'oac2-trust-region', got {method!r}", "method", "method"
        )
    if entropy_bound not in ("fallback", "strict"):
        raise _error(
            f"entropy_bound must be 'fallback' or 'strict', got {entropy_bound!r}",
            "entropy_bound",
            "entropy_bound",
        )
    m = _as_float(mean, "mean")
    if m.ndim not in (1, 2):
        raise _error(f"mean must have shape (N, d) or (d,), got {m.shape}", "mean", "shape")
    single = m.ndim == 1
    s = _as_float(std, "std")
    g = _as_float(grad, "grad")
    for name, a in (("std", s), ("grad", g)):
        if a.shape != m.shape:
            raise _error(f"{name} has shape {a.shape}, expected {m.shape} (that of mean)", name, "shape")
    h = None
    if hess is not None:
        h = _as_float(hess, "hess")
        want = (*m.shape, m.shape[-1])
        if h.shape != want:
            raise _error(f"hess has shape {h.shape}, expected {want}", "hess", "shape")
    if single:
        m, s, g = m[None, :], s[None, :], g[None, :]
        h = None if h is None else h[None, :, :]
    out = _oac2.explore_solve(
        m, s, g, h, _real(delta, "delta"), _real(min_entropy, "min_entropy"), method, entropy_bound == "strict"
    )

    def take(a: NDArray[Any]) -> NDArray[Any]:
        return a[0, ...] if single else a

    used = np.where(out["method_used"] == 1, "oac2", "oac")
    return Solution(
        mean=take(out["mean"]),
        cov=take(out["cov"]),
        factor=take(out["factor"]),
        method_used=take(used),
        concave=take(out["concave"]),
        lambda_=take(out["lambda"]),
        omega=take(out["omega"]),
        kl=take(out["kl"]),
        entropy=take(out["entropy"]),
        objective=take(out["objective"]),
        fallback=take(out["fallback"]),
    )
