"""Helpers of the simulator tests: a cropped HLE rig for tiny renders and a brute-force ray caster.

(A module of its own, not conftest.py: several test folders have a conftest, and ``from conftest import``
would pick whichever was imported first.)"""

import numpy as np

from vocalgrid.toolkit.geometry import Camera, Rig, hle_rig

#: Spec lines that switch off the render's random looks and sensor noise (exact comparisons with the truth).
QUIET = """
[look]
speckle_contrast = 0.0
halo_strength = 0.0
[sensor]
shot_noise = false
read_noise_e = 0.0
"""

CROP = (130, 200, 96, 128)  # col0, row0, width, height of the HLE frame, around the grid at 45-55 mm


def cropped_hle_rig() -> Rig:
    hle = hle_rig()
    col0, row0, width, height = CROP
    cam = hle.camera
    camera = Camera(
        fx_px=cam.fx_px, fy_px=cam.fy_px, cx_px=cam.cx_px - col0, cy_px=cam.cy_px - row0,
        width_px=width, height_px=height, distortion=cam.distortion,
    )
    return Rig(camera=camera, projector=hle.projector)



def numpy_ray_hits_triangles(origins, directions, vertices, faces):
    """Brute-force Möller–Trumbore: distance to the nearest triangle along each ray (inf on a miss)."""
    a, b, c = (vertices[faces[:, k]] for k in range(3))
    e1, e2 = b - a, c - a
    out = np.full(len(origins), np.inf)
    for i, (o, d) in enumerate(zip(origins, directions)):
        p = np.cross(d, e2)
        det = np.einsum("ij,ij->i", e1, p)
        ok = np.abs(det) > 1e-12
        inv = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
        s = o - a
        u = np.einsum("ij,ij->i", s, p) * inv
        q = np.cross(s, e1)
        v = (q @ d) * inv
        t = np.einsum("ij,ij->i", e2, q) * inv
        hit = ok & (u >= 0) & (v >= 0) & (u + v <= 1) & (t > 1e-9)
        if hit.any():
            out[i] = t[hit].min()
    return out


def centroid_errors(frame, uv, *, skip_flat=False):
    """Distances (px) between each dot position ``uv`` (N, 2) and the intensity centroid of the 7x7 window of
    ``frame`` around it (grey above the window's 40th percentile as weight); dots within 3 px of the border
    are left out, and with ``skip_flat`` so are windows with no grey above that percentile."""
    errors = []
    for u, v in uv:
        col, row = int(round(u)), int(round(v))
        if not (3 <= col < frame.shape[1] - 3 and 3 <= row < frame.shape[0] - 3):
            continue
        window = frame[row - 3 : row + 4, col - 3 : col + 4]
        weights = np.clip(window - np.percentile(window, 40), 0, None)
        if skip_flat and weights.sum() == 0:
            continue
        rr, cc = np.mgrid[row - 3 : row + 4, col - 3 : col + 4]
        errors.append(
            np.hypot((weights * cc).sum() / weights.sum() - u, (weights * rr).sum() / weights.sum() - v)
        )
    return np.array(errors)
