"""Generated test images: textured scenes and small homography views of them."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np


def textured_scene(seed: int, size: tuple[int, int] = (240, 320)) -> np.ndarray:
    """An RGB image full of corners and blobs (hundreds of SIFT features), unique per seed."""
    rng = np.random.default_rng(seed)
    height, width = size
    image = cv2.GaussianBlur(rng.uniform(0, 255, (height, width)).astype(np.float32), (0, 0), 3)
    for _ in range(60):
        x, y = rng.integers(0, width), rng.integers(0, height)
        w, h = rng.integers(6, 40), rng.integers(6, 40)
        value = float(rng.uniform(0, 255))
        if rng.random() < 0.5:
            cv2.rectangle(image, (int(x), int(y)), (int(x + w), int(y + h)), value, -1)
        else:
            cv2.circle(image, (int(x), int(y)), int(w // 2), value, -1)
    grey = np.clip(image, 0, 255).astype(np.uint8)
    tint = rng.uniform(0.6, 1.0, 3)
    return np.clip(grey[:, :, None] * tint[None, None, :], 0, 255).astype(np.uint8)


def random_homography(seed: int, size: tuple[int, int], strength: float = 1.0) -> np.ndarray:
    """A mild random homography (rotation, scale, shift, a little perspective) about the centre."""
    rng = np.random.default_rng(seed)
    height, width = size
    angle = np.radians(rng.uniform(-8, 8) * strength)
    scale = 1.0 + rng.uniform(-0.08, 0.08) * strength
    centre = np.array([[1, 0, -width / 2], [0, 1, -height / 2], [0, 0, 1]])
    back = np.array([[1, 0, width / 2], [0, 1, height / 2], [0, 0, 1]])
    rot = np.array(
        [
            [scale * np.cos(angle), -scale * np.sin(angle), rng.uniform(-8, 8) * strength],
            [scale * np.sin(angle), scale * np.cos(angle), rng.uniform(-8, 8) * strength],
            [rng.uniform(-1e-4, 1e-4) * strength, rng.uniform(-1e-4, 1e-4) * strength, 1],
        ]
    )
    return back @ rot @ centre


def warped_view(image: np.ndarray, homography: np.ndarray) -> np.ndarray:
    """The image seen through a homography (borders reflected, so no blank wedges)."""
    height, width = image.shape[:2]
    return cv2.warpPerspective(image, homography, (width, height), borderMode=cv2.BORDER_REFLECT)


def write_image(path: Path, rgb: np.ndarray) -> Path:
    """Save an RGB array with OpenCV (format from the suffix)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(path), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR)):
        raise OSError(f"could not write {path}")
    return path


def write_places(root: Path, n_places: int = 3, views: int = 3) -> dict[str, list[Path]]:
    """A folders-layout dataset: one textured scene per place, a few warped views of each."""
    written: dict[str, list[Path]] = {}
    for p in range(n_places):
        scene = textured_scene(100 + p)
        name = f"room-{p}"
        written[name] = [
            write_image(
                root / name / f"view-{v}.png",
                warped_view(scene, random_homography(1000 * p + v, scene.shape[:2])),
            )
            for v in range(views)
        ]
    return written


#: The intrinsics of the generated RGB-D frames (640x480, like a Kinect).
RGBD_K = np.array([[525.0, 0.0, 320.0], [0.0, 525.0, 240.0], [0.0, 0.0, 1.0]])
#: The generated scene: a textured wall at z = WALL_Z metres, WALL_HALF metres each side of 0.
WALL_Z = 2.5
WALL_HALF = (2.4, 1.8)


def look_pose(position: tuple[float, float, float], yaw_deg: float = 0.0) -> np.ndarray:
    """A camera-to-world pose at ``position`` looking along +z, turned by ``yaw_deg`` about y."""
    yaw = np.radians(yaw_deg)
    pose = np.eye(4)
    pose[:3, :3] = [[np.cos(yaw), 0, np.sin(yaw)], [0, 1, 0], [-np.sin(yaw), 0, np.cos(yaw)]]
    pose[:3, 3] = position
    return pose


def render_wall(
    texture: np.ndarray, camera_to_world: np.ndarray, K: np.ndarray = RGBD_K
) -> tuple[np.ndarray, np.ndarray]:
    """The colour image and depth (uint16 mm) of a textured wall z = WALL_Z seen by a camera.

    Each pixel's ray meets the wall; the texture (covering x in ±WALL_HALF[0], y in
    ±WALL_HALF[1]) is sampled there, and the depth is the camera-frame z of that point.
    """
    height, width = 480, 640
    u, v = np.meshgrid(np.arange(width) + 0.0, np.arange(height) + 0.0)
    rays = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u)], -1)
    rotation, centre = camera_to_world[:3, :3], camera_to_world[:3, 3]
    world = rays @ rotation.T
    t = (WALL_Z - centre[2]) / world[..., 2]  # camera-frame depth, as the ray's z is 1
    points = centre + t[..., None] * world
    tex_h, tex_w = texture.shape[:2]
    map_x = ((points[..., 0] / WALL_HALF[0] + 1) / 2 * (tex_w - 1)).astype(np.float32)
    map_y = ((points[..., 1] / WALL_HALF[1] + 1) / 2 * (tex_h - 1)).astype(np.float32)
    colour = cv2.remap(texture, map_x, map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)
    depth = np.clip(np.rint(t * 1000.0), 0, 65535).astype(np.uint16)
    return colour, depth


def write_rgbd_frames(root: Path, poses: list[np.ndarray], seed: int = 3) -> Path:
    """A 7-Scenes-layout folder of a textured wall seen from ``poses``."""
    texture = wall_texture(seed)
    frames = root / "frames"
    frames.mkdir(parents=True, exist_ok=True)
    np.savetxt(root / "camera-intrinsics.txt", RGBD_K)
    for i, pose in enumerate(poses):
        colour, depth = render_wall(texture, pose)
        write_image(frames / f"frame-{i:06d}.color.png", colour)
        cv2.imwrite(str(frames / f"frame-{i:06d}.depth.png"), depth)
        np.savetxt(frames / f"frame-{i:06d}.pose.txt", pose)
    return root


def wall_texture(seed: int = 3) -> np.ndarray:
    """The texture :func:`write_rgbd_frames` paints on the wall."""
    return cv2.resize(textured_scene(seed, (480, 640)), (1280, 960))


def seed_build_options():
    """The feature settings the seed methods were measured with: one SIFT pass at OpenCV's
    contrast threshold, every feature (no feature budget)."""
    from visloc.features.options import SiftOptions
    from visloc.mapping.build import BuildOptions

    return BuildOptions(sift=SiftOptions(target_features=0, n_features=0))
