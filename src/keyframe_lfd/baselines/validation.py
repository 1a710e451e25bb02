"""The argument checks the baselines share: numeric arrays, finite values, quaternions, a start
(mean and covariance), counts and the generator, each failing with a ``ValueError`` (a
``TypeError`` for the generator) that names the argument and what was expected."""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import ArrayLike

#: Quaternion norms below this are treated as zero (no rotation can be recovered from them).
_QUAT_NORM_EPS = 1e-12


def _float_array(x: ArrayLike, name: str) -> np.ndarray:
    try:
        return np.array(x, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name}: expected a numeric array, got {type(x).__name__}") from exc


def _check_finite(arr: np.ndarray, name: str) -> None:
    bad = ~np.isfinite(arr)
    if np.any(bad):
        idx = np.argwhere(bad)
        first = tuple(int(i) for i in idx[0])
        kinds = sorted({"NaN" if np.isnan(v) else ("inf" if v > 0 else "-inf") for v in arr[bad]})
        raise ValueError(
            f"{name}: expected finite values, got {len(idx)} non-finite ({', '.join(kinds)}), "
            f"first at index {first if len(first) != 1 else first[0]}"
        )


def _check_quats(q: np.ndarray, name: str) -> np.ndarray:
    norms = np.linalg.norm(q, axis=-1)
    if np.any(norms < _QUAT_NORM_EPS):
        first = tuple(int(i) for i in np.argwhere(norms < _QUAT_NORM_EPS)[0])
        raise ValueError(f"{name}: expected non-zero quaternions, got a zero one at {first}")
    return norms


def _check_reference(reference_quats: ArrayLike, m: int | None = None) -> np.ndarray:
    ref = _float_array(reference_quats, "reference_quats")
    if ref.ndim != 2 or ref.shape[1] != 4 or (m is not None and ref.shape[0] != m):
        want = f"({m}, 4)" if m is not None else "(m, 4)"
        raise ValueError(f"reference_quats: expected shape {want}, got {ref.shape}")
    if ref.shape[0] < 1:
        raise ValueError("reference_quats: expected at least one keyframe, got none")
    _check_finite(ref, "reference_quats")
    _check_quats(ref, "reference_quats")
    return ref


def _check_mean_cov(mean: ArrayLike, covariance: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
    mu = _float_array(mean, "mean")
    if mu.ndim != 1 or mu.size < 1:
        raise ValueError(f"mean: expected shape (d,) with d >= 1, got {mu.shape}")
    _check_finite(mu, "mean")
    cov = _float_array(covariance, "covariance")
    d = mu.size
    if cov.shape != (d, d):
        raise ValueError(f"covariance: expected shape ({d}, {d}) to match mean, got {cov.shape}")
    _check_finite(cov, "covariance")
    if not np.allclose(cov, cov.T, rtol=1e-10, atol=1e-14 * np.max(np.abs(cov))):
        raise ValueError("covariance: expected a symmetric matrix")
    cov = 0.5 * (cov + cov.T)
    try:
        np.linalg.cholesky(cov)
    except np.linalg.LinAlgError:
        eig = float(np.linalg.eigvalsh(cov).min())
        raise ValueError(
            f"covariance: expected a positive definite matrix, smallest eigenvalue {eig:.3g}"
        ) from None
    return mu, cov


def _check_positive_int(value: Any, name: str, minimum: int = 1, what: str = "") -> int:
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < minimum:
        raise ValueError(f"{name}: expected an integer >= {minimum}{what}, got {value!r}")
    return int(value)


def _check_rng(rng: Any) -> np.random.Generator:
    if not isinstance(rng, np.random.Generator):
        raise TypeError(f"rng: expected a numpy.random.Generator, got {type(rng).__name__}")
    return rng
