"""Shared pieces of the robustness tests: tiny sequence files, damaged copies, rig files, the one-line-error
check.

(A module of its own, not conftest.py: several test folders have a conftest, and ``from conftest import``
would pick whichever was imported first.)"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from vocalgrid.datasets import Sequence, rig_to_dict, write_sequence
from vocalgrid.toolkit.geometry import hle_rig

N_FRAMES = 2


def make_sequence(path: Path, *, truth: bool = False, n_frames: int = N_FRAMES) -> Path:
    """A two-frame (``n_frames``) sequence with the HLE rig; with ``truth`` a complete (if empty: no beam
    visible) ``gt/``."""
    rig = hle_rig()
    height, width = rig.camera.image_shape
    nx, ny = rig.grid_shape
    rng = np.random.default_rng(0)
    frames = rng.integers(0, 255, (n_frames, height, width), dtype=np.uint8)
    gt: dict[str, np.ndarray] = {}
    if truth:
        labels = np.zeros((n_frames, height, width), np.uint8)
        labels[:, 200:300, 120:130] = 1  # a glottis strip, so the exports have a mask to write
        gt = {
            "beam_uv_px": np.full((n_frames, nx, ny, 2), np.nan),
            "beam_xyz_mm": np.full((n_frames, nx, ny, 3), np.nan),
            "beam_visible": np.zeros((n_frames, nx, ny), bool),
            "beam_label": np.zeros((n_frames, nx, ny), np.uint8),
            "depth_mm": np.full((n_frames, height, width), np.nan, np.float32),
            "labels": labels,
            "glottal_area_px": np.full(n_frames, 1000.0),
            "glottal_area_mm2": np.full(n_frames, 2.0),
        }
    write_sequence(path, Sequence(frames=frames, fps=4000.0, rig=rig, gt=gt))
    return path


def damage_global_heap(path: Path) -> Path:
    """Overwrite the signature of the HDF5 global heap (where variable-length string attributes live): the
    file still opens, but reading its metadata fails with "bad global heap collection signature"."""
    data = bytearray(path.read_bytes())
    at = data.find(b"GCOL")
    assert at >= 0, "the test file has no global heap"
    data[at:at + 4] = b"XXXX"
    path.write_bytes(bytes(data))
    return path


def write_rig(path: Path, change=None) -> Path:
    """Our rig JSON of the HLE rig, after ``change(document)``."""
    document = rig_to_dict(hle_rig())
    if change is not None:
        change(document)
    path.write_text(json.dumps(document))
    return path


def one_line_error(err: str, *needles: str) -> str:
    """Assert that stderr is one ``vocalgrid …: error: …`` line holding every needle (no traceback); return
    it."""
    lines = [line for line in err.splitlines() if line.strip()]
    assert "Traceback" not in err, err
    assert len(lines) == 1, err
    assert ": error: " in lines[0], err
    for needle in needles:
        assert needle in lines[0], (needle, lines[0])
    return lines[0]
