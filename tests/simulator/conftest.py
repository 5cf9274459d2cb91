"""Tiny simulation fixtures: a 96 × 128 crop of the HLE camera (true focal length, distortion and dot
spacing) so renders take well under a second per frame."""

import numpy as np
import pytest

from vocalgrid.datasets import write_rig_json
from vocalgrid.toolkit.geometry import Camera, Rig, hle_rig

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


TINY_SPEC = """
format = "vocalgrid.benchmark"
format_version = "1.0.0"
name = "tiny"
seed = 5

[video]
frames = {frames}
spp = 4

[rig]
preset = "{rig}"

[camera]
distance_mm = 50.0

[motion.left]
f0_hz = 400.0
[motion.right]
f0_hz = 400.0

[laser]
power = 1.2
beam_fwhm_mm = 0.3

[sensor.field_of_view]
radius_fraction = 2.0
{extra}
"""


@pytest.fixture(scope="session")
def tiny_rig_path(tmp_path_factory):
    path = tmp_path_factory.mktemp("rig") / "hle-crop.json"
    write_rig_json(cropped_hle_rig(), path)
    return path


@pytest.fixture(scope="session")
def tiny_spec_factory(tmp_path_factory, tiny_rig_path):
    folder = tmp_path_factory.mktemp("specs")

    def make(frames: int = 3, extra: str = "", name: str = "tiny") -> str:
        path = folder / f"{name}-{frames}-{abs(hash(extra))}.toml"
        path.write_text(TINY_SPEC.format(frames=frames, rig=tiny_rig_path, extra=extra).replace('name = "tiny"', f'name = "{name}"'))
        return str(path)

    return make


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
