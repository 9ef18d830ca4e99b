"""Rigid transforms p' = R p + t from 3-D correspondences: Kabsch/Umeyama and RANSAC.

RANSAC draws all minimal samples at once and solves them as one batch of 3x3 SVDs, then scores
every hypothesis against every correspondence in one array operation.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class RigidFit:
    """A rigid transform and the correspondences it explains."""

    rotation: np.ndarray  # (3, 3)
    translation: np.ndarray  # (3,)
    inliers: np.ndarray  # bool (N,)

    def matrix(self) -> np.ndarray:
        """The 4x4 homogeneous transform."""
        m = np.eye(4)
        m[:3, :3], m[:3, 3] = self.rotation, self.translation
        return m


def best_rotation(source: np.ndarray, target: np.ndarray) -> np.ndarray:
    """The proper rotation R minimising sum |R source_i - target_i|^2 (orthogonal Procrustes
    with the reflection excluded). One set (N, 3) or a batch (B, N, 3)."""
    covariance = np.swapaxes(target, -1, -2) @ source
    u, _, vt = np.linalg.svd(covariance)
    correction = np.ones(u.shape[:-1])
    correction[..., -1] = np.sign(np.linalg.det(u @ vt))
    return (u * correction[..., None, :]) @ vt


def kabsch(source: np.ndarray, target: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Least-squares R, t with target ≈ R source + t (Kabsch/Umeyama without scale).

    Works on one set (N, 3) or a batch (B, N, 3) of sets.
    """
    mu_s = source.mean(axis=-2, keepdims=True)
    mu_t = target.mean(axis=-2, keepdims=True)
    rotation = best_rotation(source - mu_s, target - mu_t)
    translation = mu_t[..., 0, :] - (rotation @ mu_s[..., 0, :, None])[..., 0]
    return rotation, translation


def similarity(source: np.ndarray, target: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
    """Least-squares s, R, t with target ≈ s R source + t (Umeyama), for (N, 3) point sets."""
    mu_s, mu_t = source.mean(axis=0), target.mean(axis=0)
    centred_s, centred_t = source - mu_s, target - mu_t
    rotation = best_rotation(centred_s[None], centred_t[None])[0]
    spread = float((centred_s**2).sum())
    scale = float((centred_t * (centred_s @ rotation.T)).sum() / spread) if spread > 0 else 1.0
    return scale, rotation, mu_t - scale * rotation @ mu_s


def ransac_rigid(
    source: np.ndarray,
    target: np.ndarray,
    *,
    threshold: float = 0.05,
    iterations: int = 500,
    seed: int = 0,
) -> RigidFit | None:
    """Robust rigid transform between matched 3-D points (metres); None with < 3 points.

    Minimal samples of 3, the hypothesis with most correspondences within ``threshold``,
    refitted on its inliers (twice, as the inlier set settles).
    """
    n = len(source)
    if n < 3:
        return None
    rng = np.random.default_rng(seed)
    samples = np.stack([rng.choice(n, 3, replace=False) for _ in range(iterations)])
    rotations, translations = kabsch(source[samples], target[samples])
    predicted = np.einsum("bij,nj->bni", rotations, source) + translations[:, None, :]
    residuals = np.linalg.norm(predicted - target[None], axis=2)
    counts = (residuals < threshold).sum(axis=1)
    inliers = residuals[int(np.argmax(counts))] < threshold
    if inliers.sum() < 3:
        return None
    for _ in range(2):
        rotation, translation = kabsch(source[inliers], target[inliers])
        refined = np.linalg.norm(source @ rotation.T + translation - target, axis=1) < threshold
        if refined.sum() < 3:
            break
        inliers = refined
    rotation, translation = kabsch(source[inliers], target[inliers])
    return RigidFit(rotation, translation, inliers)
