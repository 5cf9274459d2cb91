"""Labellers on small noise-free synthetic frames (beam hits on planes and curved surfaces), and input
checks."""

import math

import numpy as np
import pytest

from vocalgrid.toolkit.geometry import ParametricLaserProjector, Plane, Rig, hle_rig
from vocalgrid.toolkit.labelling import METHODS, Correspondence, label_frame


def rig_31x31():
    """A dense 31×31 LPU on the HLE mounting (symmetric centring, 0.5° spacing)."""
    hle = hle_rig()
    projector = ParametricLaserProjector(
        grid_shape=(31, 31),
        origin_mm=hle.projector.origin_mm,
        R_cam_from_lpu=hle.projector.R_cam_from_lpu,
        beam_spacing_rad=math.radians(0.5),
        centring="symmetric",
        mirrored=True,
    )
    return Rig(camera=hle.camera, projector=projector)


def plane_frame(rig, depth_mm, normal=(0.0, 0.0, 1.0)):
    """Dots (M, 2) and their true flat beam index (M,) for the beams hitting a plane inside the image."""
    hits = rig.beam_hits(Plane(np.array([0.0, 0.0, depth_mm]), np.array(normal)))
    truth = np.flatnonzero(hits.inside)
    return hits.uv_px[truth], truth


def sphere_frame(rig, centre_mm, radius_mm):
    """Dots where the beams first hit a sphere (a convex curved surface facing the camera)."""
    origins, directions = rig.beams()
    w = origins - centre_mm
    b = np.sum(w * directions, axis=1)
    disc = b * b - (np.sum(w * w, axis=1) - radius_mm**2)
    hit = disc > 0
    s = -b - np.sqrt(np.where(hit, disc, 0.0))
    xyz = origins + s[:, None] * directions
    uv = rig.camera.project(xyz)
    inside = hit & (s > 0) & rig.camera.contains(uv)
    truth = np.flatnonzero(inside)
    return uv[truth], truth


def drop(uv, truth, fraction, seed):
    keep = np.random.default_rng(seed).random(len(truth)) >= fraction
    return uv[keep], truth[keep]


def assert_exact(result, truth, min_coverage=1.0):
    labelled = result.beam_index >= 0
    assert np.all(result.beam_index[labelled] == truth[labelled]), "wrong labels"
    assert labelled.mean() >= min_coverage
    assert np.all(np.isfinite(result.xyz_mm[labelled])) and np.all(np.isnan(result.xyz_mm[~labelled]))


@pytest.mark.parametrize(
    "depth_mm, normal", [(45.0, (0, 0, 1)), (60.0, (0.25, -0.1, 1.0)), (78.0, (-0.2, 0.2, 1.0))]
)
def test_ours_labels_tilted_planes_exactly(depth_mm, normal):
    rig = hle_rig()
    uv, truth = plane_frame(rig, depth_mm, normal)
    assert len(truth) > 150  # the grid is clipped at the right image border here
    result = label_frame(uv, rig)
    assert isinstance(result, Correspondence) and result.method == "ours"
    assert_exact(result, truth)
    assert np.nanmax(result.residual_px) < 1e-6


def test_ours_labels_a_curved_surface_with_missing_dots():
    rig = hle_rig()
    uv, truth = sphere_frame(rig, np.array([2.0, 3.0, 62.0]), 12.0)
    uv, truth = drop(uv, truth, 0.15, seed=1)
    assert len(truth) > 100
    assert_exact(label_frame(uv, rig), truth, min_coverage=0.98)


def test_ours_labels_a_dense_31x31_grid_with_spurious_dots():
    rig = rig_31x31()
    uv, truth = plane_frame(rig, 70.0, (0.15, 0.2, 1.0))
    uv, truth = drop(uv, truth, 0.1, seed=2)
    rng = np.random.default_rng(3)
    spurious = rng.uniform(uv.min(axis=0), uv.max(axis=0), size=(15, 2))
    dots = np.concatenate([uv, spurious])
    result = label_frame(dots, rig)
    assert result.grid_shape == (31, 31)
    labels = result.beam_index[: len(truth)]
    assert np.all(labels[labels >= 0] == truth[labels >= 0])
    assert np.mean(labels >= 0) >= 0.98
    assert np.sum(result.beam_index[len(truth):] >= 0) <= 2  # spurious dots stay (almost all) unlabelled


def test_ours_depends_on_the_data_not_on_a_fixed_depth_range():
    """Far surfaces (beyond the paper's 40–80 mm sweep along the beam) are labelled as well."""
    rig = hle_rig()
    uv, truth = plane_frame(rig, 95.0, (0.1, 0.0, 1.0))
    assert_exact(label_frame(uv, rig), truth)


@pytest.mark.parametrize("method", ["ms", "ga", "rhc"])
def test_baselines_recover_a_noise_free_frame_given_its_depth_range(method):
    rig = hle_rig()
    uv, truth = plane_frame(rig, 55.0, (0.1, 0.05, 1.0))
    uv, truth = drop(uv, truth, 0.05, seed=4)
    result = label_frame(uv, rig, method=method, rng=0, depth_range_mm=(53.0, 57.0))
    assert_exact(result, truth, min_coverage=0.95)


def test_rhc_repairs_the_global_offset_of_grid_search():
    """With the paper's default sweep, MS+GA labels are shifted; RHC finds the offset (noise-free plane)."""
    rig = hle_rig()
    uv, truth = plane_frame(rig, 60.0)
    ga = label_frame(uv, rig, method="ga", rng=0)
    rhc = label_frame(uv, rig, method="rhc", rng=0)
    assert np.mean(ga.beam_index == truth) < 0.5
    assert_exact(rhc, truth, min_coverage=0.95)


def test_baselines_keep_the_paper_ordering_on_a_plane():
    rig = hle_rig()
    uv, truth = plane_frame(rig, 50.0)
    exact = {m: np.mean(label_frame(uv, rig, method=m, rng=0).beam_index == truth) for m in ("ms", "rhc")}
    assert exact["ms"] < exact["rhc"]


def test_each_method_labels_each_beam_at_most_once_and_is_reproducible():
    rig = hle_rig()
    uv, _ = sphere_frame(rig, np.array([0.0, 0.0, 58.0]), 10.0)
    noisy = uv + np.random.default_rng(5).normal(0, 0.5, uv.shape)
    for method in METHODS:
        a = label_frame(noisy, rig, method=method, rng=7)
        b = label_frame(noisy, rig, method=method, rng=7)
        labelled = a.beam_index[a.beam_index >= 0]
        assert len(np.unique(labelled)) == len(labelled)
        assert np.array_equal(a.beam_index, b.beam_index)


def test_empty_and_tiny_inputs():
    rig = hle_rig()
    for method in METHODS:
        result = label_frame(np.empty((0, 2)), rig, method=method)
        assert result.beam_index.shape == (0,) and result.xyz_mm.shape == (0, 3)
    far = np.array([[5.0, 5.0]])  # one dot in a corner no beam reaches at a sensible depth
    assert label_frame(far, rig).beam_index.shape == (1,)


def test_bad_input_names_the_parameter():
    rig = hle_rig()
    uv, _ = plane_frame(rig, 50.0)
    with pytest.raises(ValueError, match="method"):
        label_frame(uv, rig, method="voronoi")
    with pytest.raises(ValueError, match="unknown option"):
        label_frame(uv, rig, method="ours", epsilon_px=3.0)
    with pytest.raises(ValueError, match="uv_px"):
        label_frame(uv[:, :1], rig)
    with pytest.raises(ValueError, match="uv_px"):
        label_frame(np.array([[np.nan, 1.0]]), rig)
    with pytest.raises(ValueError, match="depth_range_mm"):
        label_frame(uv, rig, depth_range_mm=(80.0, 40.0))
    with pytest.raises(ValueError, match="rig"):
        label_frame(uv, "hle")


def test_correspondence_validates_its_fields():
    with pytest.raises(ValueError, match="at most once"):
        Correspondence(
            beam_index=np.array([3, 3]),
            xyz_mm=np.zeros((2, 3)),
            residual_px=np.zeros(2),
            method="x",
            grid_shape=(2, 2),
        )
    with pytest.raises(ValueError, match="beam_index"):
        Correspondence(
            beam_index=np.array([4]),
            xyz_mm=np.zeros((1, 3)),
            residual_px=np.zeros(1),
            method="x",
            grid_shape=(2, 2),
        )
    ok = Correspondence(
        beam_index=np.array([3, -1]),
        xyz_mm=np.zeros((2, 3)),
        residual_px=np.zeros(2),
        method="x",
        grid_shape=(2, 2),
    )
    assert ok.n_labelled == 1 and ok.grid_xy.tolist() == [[1, 1], [-1, -1]]


def test_ours_ignores_a_cluster_of_dots_far_from_every_beam():
    rig = hle_rig()
    uv, truth = plane_frame(rig, 50.0)
    corner = np.array([3.0, 3.0]) + 9.0 * np.stack(np.meshgrid(np.arange(3), np.arange(3)), -1).reshape(-1, 2)
    result = label_frame(np.concatenate([uv, corner]), rig)
    assert np.all(result.beam_index[len(uv):] == -1)
    assert np.array_equal(result.beam_index[: len(uv)], truth)
