"""Fréchet distance and diversity of feature sets; Bailando's FID_k, FID_g, Div_k, Div_g; GenDiv."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np

from dany.engine.evaluation.metrics.features import geometric_features, kinetic_features

NormSource = Literal["real", "union"]


@dataclass(frozen=True)
class FeatureStats:
    """Per-dimension mean and std used to normalise features: (x - mean) / (std + 1e-10)."""

    mean: np.ndarray
    std: np.ndarray

    @classmethod
    def fit(cls, real: np.ndarray, generated: np.ndarray | None = None, *, source: NormSource = "real"):
        """Stats of the real set (Bailando's `normalize`) or of real and generated together (``union``)."""
        if source not in ("real", "union"):
            raise ValueError(f"source must be 'real' or 'union', got {source!r}")
        data = np.asarray(real, dtype=np.float64)
        if source == "union":
            if generated is None:
                raise ValueError("source='union' needs the generated features")
            data = np.concatenate([data, np.asarray(generated, dtype=np.float64)])
        # population std (ddof=0), as numpy's default in Bailando
        return cls(mean=data.mean(axis=0), std=data.std(axis=0))

    def apply(self, features: np.ndarray) -> np.ndarray:
        """Normalised copy of features (N, D)."""
        return (np.asarray(features, dtype=np.float64) - self.mean) / (self.std + 1e-10)


def _psd_sqrt(cov: np.ndarray) -> np.ndarray:
    """Symmetric square root of a covariance; rounding's tiny negative eigenvalues count as 0."""
    vals, vecs = np.linalg.eigh(cov)
    return (vecs * np.sqrt(np.clip(vals, 0.0, None))) @ vecs.T


def frechet_distance(a: np.ndarray, b: np.ndarray) -> float:
    """Fréchet distance between Gaussians fitted to feature sets a (N, D) and b (M, D).

    |mu_a - mu_b|^2 + tr(S_a) + tr(S_b) - 2 tr((S_a S_b)^(1/2)), with unbiased
    covariances (np.cov) as in Bailando's `calc_fid`. tr((S_a S_b)^(1/2)) is computed
    as the sum of singular values of S_a^(1/2) S_b^(1/2) (the same value; unlike
    scipy's sqrtm of the product it stays accurate when the covariances are
    singular, e.g. with fewer sequences than dimensions).
    """
    a = np.atleast_2d(np.asarray(a, dtype=np.float64))
    b = np.atleast_2d(np.asarray(b, dtype=np.float64))
    if len(a) < 2 or len(b) < 2:
        raise ValueError(f"need at least 2 samples in each set, got {len(a)} and {len(b)}")
    if a.shape[1] != b.shape[1]:
        raise ValueError(f"feature dimensions differ: {a.shape[1]} vs {b.shape[1]}")
    cov_a = np.atleast_2d(np.cov(a, rowvar=False))
    cov_b = np.atleast_2d(np.cov(b, rowvar=False))
    tr_covmean = np.linalg.svd(_psd_sqrt(cov_a) @ _psd_sqrt(cov_b), compute_uv=False).sum()
    diff = a.mean(axis=0) - b.mean(axis=0)
    return float(diff @ diff + np.trace(cov_a) + np.trace(cov_b) - 2.0 * tr_covmean)


def mean_pairwise_distance(features: np.ndarray, *, chunk: int = 1024) -> float:
    """Average Euclidean distance over all pairs i < j of rows of features (N, D) (Bailando's Div).

    Computed in row blocks, so memory stays O(N * chunk) for large N.
    """
    x = np.atleast_2d(np.asarray(features, dtype=np.float64))
    n = len(x)
    if n < 2:
        raise ValueError(f"need at least 2 samples, got {n}")
    total = 0.0
    for start in range(0, n, chunk):
        block = x[start : start + chunk]
        d2 = (block**2).sum(1)[:, None] + (x**2).sum(1)[None, :] - 2.0 * block @ x.T
        dist = np.sqrt(np.clip(d2, 0.0, None))
        # keep j > i only
        cols = np.arange(n)[None, :]
        rows = np.arange(start, start + len(block))[:, None]
        total += dist[cols > rows].sum()
    return float(total / (n * (n - 1) / 2))


def motion_features(
    sequences: Sequence[np.ndarray],
    fps: float = 60.0,
    *,
    bugged_accel: bool = False,
    geometric_fps: float | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Kinetic (N, 72) and geometric (N, 32) features of N joint sequences (T_i, 24, 3).

    ``geometric_fps`` defaults to ``fps``; Bailando's own numbers need 120 (see features).
    """
    kinetic = np.stack([kinetic_features(s, fps, bugged_accel=bugged_accel) for s in sequences])
    geometric = np.stack([geometric_features(s, geometric_fps or fps) for s in sequences])
    return kinetic, geometric


def gen_div(
    groups: Sequence[Sequence[np.ndarray]],
    fps: float = 60.0,
    *,
    feature: Literal["kinetic", "geometric"] = "kinetic",
    stats: FeatureStats | None = None,
) -> float:
    """GenDiv: diversity among samples generated from the same input, averaged over inputs.

    ``groups[i]`` holds S >= 2 generated sequences (T, 24, 3) for input i. Each
    sample gets per-sequence features (kinetic or geometric), normalised with
    ``stats`` (pass the real set's, e.g. ``FeatureStats.fit(real_features)``, to
    compare methods; default: stats of all samples pooled). GenDiv = mean over
    inputs of `mean_pairwise_distance` of that input's samples.
    """
    extract = kinetic_features if feature == "kinetic" else geometric_features
    feats = [np.stack([extract(s, fps) for s in group]) for group in groups]
    if not feats:
        raise ValueError("gen_div needs at least one group of samples")
    if stats is None:
        stats = FeatureStats.fit(np.concatenate(feats))
    return float(np.mean([mean_pairwise_distance(stats.apply(f)) for f in feats]))
