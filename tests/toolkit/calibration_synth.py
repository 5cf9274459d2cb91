"""Synthetic calibration views projected with numpy (no rendering), shared by the calibration tests."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from vocalgrid.toolkit.calibration import BoardSpec
from vocalgrid.toolkit.geometry import Plane, Rig


def board_pose_facing(
    rig: Rig, depth_mm: float, tilt_deg: tuple[float, float], board: BoardSpec, shift_mm=(0.0, 0.0)
):
    """R_cam_from_board, t_cam_from_board_mm: board centred on the grid's central beam at ``depth_mm``."""
    origins, directions = rig.beams()
    centre_dir = directions.mean(axis=0)
    centre_dir /= np.linalg.norm(centre_dir)
    o = origins.mean(axis=0)
    s = (depth_mm - o[2]) / centre_dir[2]
    centre = o + s * centre_dir + np.array([shift_mm[0], shift_mm[1], 0.0])
    R = Rotation.from_euler("xy", tilt_deg, degrees=True).as_matrix()
    w, h = board.size_mm
    t = centre - R @ np.array([w / 2, h / 2, 0.0])
    return R, t


def project_view(
    rig: Rig, board: BoardSpec, R, t, *, board_margin_mm: float = 0.0, rng=None, noise_px: float = 0.0
):
    """Corners (uv, xyz_board) and dots (uv, beam index) of one view; dots inside the image and the board."""
    rng = np.random.default_rng(rng)
    cam = rig.camera
    corners = board.corner_xyz_mm()
    uv = cam.project(corners @ R.T + t)
    inside = cam.contains(uv)
    plane = Plane(point_mm=t, normal=R[:, 2])
    origins, directions = rig.beams()
    _, hits = plane.intersect(origins, directions)
    local = (hits - t) @ R  # board frame
    w, h = board.size_mm
    on_board = (
        (local[:, 0] > -board_margin_mm)
        & (local[:, 0] < w + board_margin_mm)
        & (local[:, 1] > -board_margin_mm)
        & (local[:, 1] < h + board_margin_mm)
    )
    dots = cam.project(hits)
    visible = on_board & cam.contains(dots, margin_px=2.0)
    corner_uv = uv[inside] + noise_px * rng.standard_normal((int(inside.sum()), 2))
    dot_uv = dots[visible] + noise_px * rng.standard_normal((int(visible.sum()), 2))
    return corner_uv, corners[inside], dot_uv, np.nonzero(visible)[0]


def standard_poses(n: int = 16, *, rng=0):
    """(depth_mm, (tilt_x_deg, tilt_y_deg)) for n views from 40 to 90 mm, tilts up to ±30°."""
    rng = np.random.default_rng(rng)
    depths = np.linspace(40.0, 90.0, n)
    tilts = rng.uniform(-30.0, 30.0, (n, 2))
    return [(float(d), (float(a), float(b))) for d, (a, b) in zip(depths, tilts)]
