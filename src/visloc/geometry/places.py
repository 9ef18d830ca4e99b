"""Topological places from a camera trajectory: cluster positions and viewing directions.

Each frame is the 6-vector (position, w * viewing direction): w (metres) says how far apart two
cameras at the same spot but looking opposite ways are (2w), so a place is "here, looking that
way". k-means (scikit-learn, fixed seed) groups them; places are numbered in the order the
trajectory first enters them, and an edge joins two places the trajectory passes between.
"""

from __future__ import annotations

import numpy as np

#: A view is "near" a camera when within these of its pose (every method's correct view, and
#: the tracker's check that a frame's own pose agrees with the tracked view).
NEAR_METRES = 0.5
NEAR_DEGREES = 30.0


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
    # Imported here: scikit-learn takes over a second to import, and every CLI command would
    # pay it for the one step that clusters poses.
    from sklearn.cluster import KMeans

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
    # sin from the skew part: arccos alone resolves nothing below ~1e-6° (1 - cos underflows).
    skew = np.stack(
        [
            relative[..., 2, 1] - relative[..., 1, 2],
            relative[..., 0, 2] - relative[..., 2, 0],
            relative[..., 1, 0] - relative[..., 0, 1],
        ],
        axis=-1,
    )
    sin = np.linalg.norm(skew, axis=-1) / 2.0
    return np.degrees(np.arctan2(sin, cos))


def top_view_basis(
    positions: np.ndarray, rotations: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """The origin and (2, 3) axes of a top view, so that other points and directions can
    share the projection.

    With the cameras' rotations (N, 3, 3, camera-to-world) the view looks down the cameras'
    mean "up" (their image y axis points down: phones and robots hold cameras upright), the
    first axis the trajectory's main direction in that floor plane. Without them, or when the
    cameras agree on no up, the plane of the trajectory's two main directions (PCA).
    """
    origin = positions.mean(axis=0)
    if rotations is not None and len(rotations):
        up = -np.asarray(rotations)[:, :, 1].mean(axis=0)
        if np.linalg.norm(up) > 0.5:
            up = up / np.linalg.norm(up)
            flat = (positions - origin) - np.outer((positions - origin) @ up, up)
            _, _, main = np.linalg.svd(flat, full_matrices=False)
            first = main[0] - (main[0] @ up) * up
            if np.linalg.norm(first) < 1e-9:  # one position: any floor direction
                first = np.cross(up, np.eye(3)[np.argmin(np.abs(up))])
            first = first / np.linalg.norm(first)
            # Seen from above: (first, second, up) right-handed.
            return origin, np.stack([first, np.cross(up, first)])
    if len(positions) < 2:
        return origin, np.eye(3)[[0, 2]]
    _, _, axes = np.linalg.svd(positions - origin, full_matrices=False)
    if len(axes) < 2:
        return origin, np.eye(3)[[0, 2]]
    return origin, axes[:2]


def view_is_near(camera_pose: np.ndarray, view_pose: np.ndarray | None) -> bool:
    """The one definition of a view near a camera (4x4 camera-to-world poses), for every
    method's correct view and a tracker's followed one: within :data:`NEAR_METRES` and
    :data:`NEAR_DEGREES`."""
    if view_pose is None:
        return False
    return bool(views_near(camera_pose, np.asarray(view_pose)[None])[0])


def views_near(camera_pose: np.ndarray, view_poses: np.ndarray) -> np.ndarray:
    """:func:`view_is_near` for many views at once: which of the (N, 4, 4) ``view_poses``
    are near the camera."""
    distance = np.linalg.norm(view_poses[:, :3, 3] - camera_pose[:3, 3], axis=1)
    angle = rotation_angle_deg(np.asarray(camera_pose)[None], view_poses)
    return (distance <= NEAR_METRES) & (angle <= NEAR_DEGREES)


def capture_spacing(poses: list[np.ndarray | None]) -> float | None:
    """The median distance between consecutive posed camera-to-world poses in capture order
    (metres), None without two posed ones (or without a step between them)."""
    positions = np.array([pose[:3, 3] for pose in poses if pose is not None])
    if len(positions) < 2:
        return None
    step = float(np.median(np.linalg.norm(np.diff(positions, axis=0), axis=1)))
    return step if step > 0 else None
