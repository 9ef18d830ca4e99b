"""Topological places from a camera trajectory: cluster positions and viewing directions.

Each frame is the 6-vector (position, w * viewing direction): w (metres) says how far apart two
cameras at the same spot but looking opposite ways are (2w), so a place is "here, looking that
way". k-means (scikit-learn, fixed seed) groups them; places are numbered in the order the
trajectory first enters them, and an edge joins two places the trajectory passes between.
"""

from __future__ import annotations

import numpy as np
from sklearn.cluster import KMeans


def pose_embedding(poses: np.ndarray, heading_weight: float) -> np.ndarray:
    """(N, 6) rows (x, y, z, w·dx, w·dy, w·dz) from (N, 4, 4) camera-to-world poses."""
    positions = poses[:, :3, 3]
    directions = poses[:, :3, 2]
    directions = directions / np.linalg.norm(directions, axis=1, keepdims=True)
    return np.hstack([positions, heading_weight * directions])


def cluster_poses(
    poses: np.ndarray, n_places: int, heading_weight: float = 1.0, seed: int = 0
) -> tuple[np.ndarray, np.ndarray]:
    """Place label per pose (0..K-1, in order of first visit) and the (K, 6) cluster centres."""
    if len(poses) == 0:
        raise ValueError("no poses to cluster")
    n_places = max(1, min(n_places, len(poses)))
    embedding = pose_embedding(poses, heading_weight)
    kmeans = KMeans(n_clusters=n_places, n_init=10, random_state=seed).fit(embedding)
    raw = kmeans.labels_
    _, first_seen = np.unique(raw, return_index=True)
    visit_order = np.argsort(first_seen)  # raw labels sorted by first appearance
    relabel = np.empty_like(visit_order)
    relabel[visit_order] = np.arange(len(visit_order))
    return relabel[raw], kmeans.cluster_centers_[visit_order]


def assign_to_places(poses: np.ndarray, centres: np.ndarray, heading_weight: float) -> np.ndarray:
    """The nearest place centre of each pose, in the embedding used to cluster them."""
    embedding = pose_embedding(poses, heading_weight)
    distances = ((embedding[:, None, :] - centres[None, :, :]) ** 2).sum(axis=2)
    return distances.argmin(axis=1)


def trajectory_edges(labels: np.ndarray) -> list[tuple[int, int, int]]:
    """(a, b, count) for each unordered pair of places consecutive frames pass between."""
    labels = np.asarray(labels)
    steps = np.stack([labels[:-1], labels[1:]], axis=1)
    steps = steps[steps[:, 0] != steps[:, 1]]
    if len(steps) == 0:
        return []
    pairs, counts = np.unique(np.sort(steps, axis=1), axis=0, return_counts=True)
    return [(int(a), int(b), int(c)) for (a, b), c in zip(pairs, counts, strict=True)]


def nearest_rotation(matrices: np.ndarray) -> np.ndarray:
    """The rotation nearest each 3x3 matrix (..., 3, 3) in the Frobenius norm (SVD)."""
    u, _, vt = np.linalg.svd(matrices)
    # Flip the last axis where U·Vᵀ would be a reflection.
    sign = np.sign(np.linalg.det(u @ vt))
    u = u.copy()
    u[..., :, 2] *= sign[..., None]
    return u @ vt


def rotation_angle_deg(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Angle in degrees of the relative rotation between camera-to-world poses (broadcasting).

    Both rotations are first made exactly orthonormal: recorded poses are often slightly off
    (7-Scenes' have determinants near 0.9998), and the trace formula would read that scale as
    an angle — about 0.7° between two identical orientations.
    """
    relative = np.einsum(
        "...ji,...jk->...ik", nearest_rotation(a[..., :3, :3]), nearest_rotation(b[..., :3, :3])
    )
    cos = (np.trace(relative, axis1=-2, axis2=-1) - 1.0) / 2.0
    return np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))
