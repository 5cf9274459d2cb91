"""Small HLE-layout datasets for tests: a synthetic laser video per subject, exported with ``hle_export``.

``write_hle_dataset(root, {"AA": dict(...), ...})`` writes ``root/camera_calibration.json``,
``root/laser_calibration.json`` (without ``ImageSize``, like the public HLE files) and per subject
``root/XX/XX.avi`` + ``root/XX/XX.json``, and returns the true beam positions ``(F, X, Y, 2)`` per subject.

Subject options: ``frames``; ``offset`` (dx, dy): store the dots in a grid shifted by the offset (stored cell
(i, j) = beam (i + dx, j + dy)) and write that Offset, as HLE files do; ``label_shift`` (sx, sy): write
``Offset + shift`` instead, i.e. manual labels that are wrong by exactly that shift; ``flat``: store 2DPoints
as F × N × 2; ``point_order="yx"``: store (row, column).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from vocalgrid.datasets import Sequence, write_hle_pair
from vocalgrid.datasets.hle_export import export_hle
from vocalgrid.datasets.sequence import LABEL_CODES, write_sequence
from vocalgrid.toolkit.evaluation.synthetic_video import synthetic_laser_video
from vocalgrid.toolkit.geometry import hle_rig


def _stored(values: np.ndarray, shift: tuple[int, int]) -> np.ndarray:
    """values (F, X, Y, C) in beam indexing -> stored grid where cell (i, j) holds beam (i + sx, j + sy)."""
    out = np.full_like(values, np.nan)
    nx, ny = values.shape[1:3]
    sx, sy = shift
    for i in range(nx):
        for j in range(ny):
            if 0 <= i + sx < nx and 0 <= j + sy < ny:
                out[:, i, j] = values[:, i + sx, j + sy]
    return out


def write_subject(
    root: Path,
    name: str,
    rig,
    *,
    frames: int = 6,
    offset=(0, 0),
    label_shift=(0, 0),
    flat: bool = False,
    point_order: str = "xy",
    seed: int = 0,
) -> np.ndarray:
    nx, ny = rig.grid_shape
    video = synthetic_laser_video(rig, frames, rng=seed)
    uv = video.beam_uv_px
    visible = np.all(np.isfinite(uv), axis=-1)
    flat_index = np.arange(nx * ny)
    xyz = np.full((frames, nx, ny, 3), np.nan)
    for f in range(frames):
        seen = visible[f].ravel()
        tri = rig.triangulate(uv[f].reshape(-1, 2)[seen], flat_index[seen])
        xyz[f].reshape(-1, 3)[seen] = tri.xyz_mm
    h, w = rig.camera.image_shape
    gt = {
        "beam_uv_px": uv, "beam_xyz_mm": xyz, "beam_visible": visible,
        "depth_mm": np.full((frames, h, w), np.nan, np.float32),
        "labels": video.glottis.astype(np.uint8) * np.uint8(LABEL_CODES["glottis"]),
        "glottal_area_px": video.glottis.sum(axis=(1, 2)).astype(float),
        "glottal_area_mm2": np.full(frames, np.nan),
    }
    scratch = root / ".scratch"
    scratch.mkdir(parents=True, exist_ok=True)
    sequence = write_sequence(
        scratch / f"{name}.h5", Sequence(frames=video.frames, fps=video.fps, rig=rig, gt=gt)
    )
    export_hle(sequence, root / name, video="avi")
    sequence.unlink()
    json_path = root / name / f"{name}.json"
    document = json.loads(json_path.read_text())
    # store the labels in a grid shifted by the offset (cells that would be outside the grid left empty)
    claimed = (offset[0] + label_shift[0], offset[1] + label_shift[1])
    keep = _stored(np.ones((frames, nx, ny, 1)), claimed)  # the cells whose claimed beam lies inside the grid
    points = np.where(np.isfinite(keep), _stored(uv, offset), np.nan)
    points3 = np.where(np.isfinite(keep), _stored(xyz, offset), np.nan)
    if point_order == "yx":
        points = points[..., ::-1]
    document["2DPoints"] = (points.reshape(frames, nx * ny, 2) if flat else points).tolist()
    document["3DPoints"] = points3.reshape(frames, nx * ny, 3).tolist()
    document["Offset"] = [int(claimed[0]), int(claimed[1])]
    json_path.write_text(json.dumps(document))
    return uv


def write_hle_dataset(root: Path, subjects: dict[str, dict], *, rig=None) -> dict[str, np.ndarray]:
    rig = rig or hle_rig()
    root.mkdir(parents=True, exist_ok=True)
    write_hle_pair(rig, root / "camera_calibration.json", root / "laser_calibration.json")
    camera = json.loads((root / "camera_calibration.json").read_text())
    camera.pop("ImageSize")  # the public files store no image size
    (root / "camera_calibration.json").write_text(json.dumps(camera))
    truths = {
        name: write_subject(root, name, rig, seed=k, **options)
        for k, (name, options) in enumerate(subjects.items())
    }
    scratch = root / ".scratch"
    if scratch.exists():
        scratch.rmdir()
    return truths
