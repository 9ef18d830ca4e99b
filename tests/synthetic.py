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
