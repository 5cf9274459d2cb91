"""Fixtures shared by several test folders (helpers to import live in modules of their own, not here)."""

import numpy as np
import pytest
from vocalgrid.toolkit.geometry import hle_rig
from vocalgrid.toolkit.reconstruction import default_points_of_interest, fit_sequence, measure
from vocalgrid.toolkit.reconstruction.synthetic import synthetic_folds


@pytest.fixture(scope="session")
def reconstruction():
    """BM5 fits of 16 synthetic frames (frame 4 without dots), their points and measurements."""
    camera = hle_rig().camera
    data = synthetic_folds(camera, n_frames=16, rng=7)
    points = data.points_xyz_mm.copy()
    points[4] = np.nan  # a frame without dots: kept in place, marked
    rec = fit_sequence(points, camera, fps=4000.0, midline_uv_px=data.midline_uv_px)
    folds = {n: rec.vertices_vf_mm(n) for n in rec.folds}
    return rec, points, measure(folds, default_points_of_interest(rec), 4000.0)
