import numpy as np
import pytest

from visloc.geometry.rgbd import colour_to_depth_pixels, viewing_angle_deg, visible_shares

K = np.array([[500.0, 0, 80], [0, 500.0, 60], [0, 0, 1]])


def _pose(yaw_deg: float = 0.0, centre=(0.0, 0.0, 0.0)) -> np.ndarray:
    a = np.radians(yaw_deg)
    pose = np.eye(4)
    pose[:3, :3] = [[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]]
    pose[:3, 3] = centre
    return pose


def test_colour_rays_meet_the_depth_image_through_both_focal_lengths():
    colour_K = np.array([[525.0, 0, 320], [0, 525.0, 240], [0, 0, 1]])
    depth_K = np.array([[585.0, 0, 320], [0, 585.0, 240], [0, 0, 1]])
    pixels = np.array([[320.0, 240.0], [420.0, 240.0], [320.0, 40.0]])
    found = colour_to_depth_pixels(pixels, colour_K, depth_K)
    np.testing.assert_allclose(
        found, [[320, 240], [320 + 100 * 585 / 525, 240], [320, 240 - 200 * 585 / 525]]
    )
    np.testing.assert_allclose(colour_to_depth_pixels(pixels, depth_K, depth_K), pixels)


def test_visible_share_counts_points_in_view_at_the_measured_depth():
    # A wall 2 m in front of the origin camera, seen as a flat depth image (millimetres).
    wall = np.full((120, 160), 2000, np.uint16)
    xs, ys = np.meshgrid(np.arange(0, 160, 4.0), np.arange(0, 120, 4.0))
    rays = np.column_stack([(xs.ravel() - 80) / 500, (ys.ravel() - 60) / 500, np.ones(xs.size)])
    points = rays * 2.0  # on the wall
    nearer = np.full_like(wall, 1000)  # something 1 m away hides the wall
    holes = np.zeros_like(wall)  # no depth measured
    cameras = np.stack([_pose(), _pose(180.0), _pose(), _pose(), _pose(0.0, (0.2, 0, 0))])
    depths = np.stack([wall, wall, nearer, holes, wall])
    shares = visible_shares(points, cameras, depths, K, tolerance_m=0.1)
    assert shares[0] == 1.0
    assert shares[1] == 0.0  # facing away
    assert shares[2] == 0.0  # occluded
    assert shares[3] == 0.0  # no depth
    # Moved 0.2 m sideways: the wall points within its view (a shift of 50 of 160 px) count.
    assert shares[4] == pytest.approx(1 - 50 / 160, abs=0.04)


def test_viewing_angle_between_optical_axes():
    assert viewing_angle_deg(_pose(), np.stack([_pose(30.0), _pose(-90.0)])) == pytest.approx(
        [30.0, 90.0]
    )
    pairs = viewing_angle_deg(np.stack([_pose(), _pose(10.0)]), np.stack([_pose(40.0)]))
    assert pairs.shape == (2, 1) and pairs[:, 0] == pytest.approx([40.0, 30.0])
