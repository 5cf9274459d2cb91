"""BM5 surface, fold frame, fitting and measurements on synthetic folds with a known answer."""

import numpy as np
import pytest
from scipy.interpolate import BSpline
from scipy.spatial.transform import Rotation
from vocalgrid.toolkit.geometry import hle_rig
from vocalgrid.toolkit.reconstruction import (
    BM5Model,
    FitOptions,
    PointsOfInterest,
    fit_fold,
    fit_sequence,
    fundamental,
    glottal_area_mm2,
    measure,
    midlines_from_masks,
)
from vocalgrid.toolkit.reconstruction.bspline import (
    SpanPolynomials,
    basis_compact,
    basis_matrix,
    clamped_uniform_knots,
)
from vocalgrid.toolkit.reconstruction.synthetic import synthetic_folds
from vocalgrid.toolkit.vocalfold import M5Profile


@pytest.fixture(scope="module")
def camera():
    return hle_rig().camera


@pytest.fixture(scope="module")
def model():
    return BM5Model(M5Profile(depth_mm=6.0), side=+1, ap_range_mm=(-6.0, 6.0), medial_offset_mm=0.2)


def test_basis_matches_scipy_and_span_polynomials():
    knots = clamped_uniform_knots(11)
    x = np.linspace(0, 1, 203)
    np.testing.assert_allclose(
        basis_matrix(x, knots), BSpline.design_matrix(x, knots, 3).toarray(), atol=1e-14
    )
    fast = SpanPolynomials(knots)(x, derivative=True)
    slow = basis_compact(x, knots, derivative=True)
    for a, b in zip(fast, slow):
        np.testing.assert_allclose(a, b, atol=1e-12)


def test_template_follows_the_m5_profile(model):
    assert model.profile_error_mm < 0.05
    vertices = model.evaluate(model.control_net_mm)
    assert vertices.shape == (model.eval_v * model.eval_u, 3)
    # the superior surface is at z = 0 and the fold lies at x >= its medial offset (minus spline overshoot)
    assert vertices[:, 2].max() == pytest.approx(0.0, abs=0.05)
    assert vertices[:, 0].min() > 0.2 - 0.05
    # outward normals: the superior surface's face normals point up (+z)
    tri = vertices[model.faces]
    normal = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    top = tri[:, :, 2].min(axis=1) > -0.01
    assert np.all(normal[top, 2] > 0)


def test_mirrored_fold_has_outward_faces_too():
    right = BM5Model(M5Profile(depth_mm=6.0), side=-1, ap_range_mm=(0.0, 10.0))
    vertices = right.evaluate(right.control_net_mm)
    assert vertices[:, 0].max() < 0.05
    tri = vertices[right.faces]
    normal = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    top = tri[:, :, 2].min(axis=1) > -0.01
    assert np.all(normal[top, 2] > 0)


def test_points_sampled_from_a_bm5_recover_it_exactly(model):
    rng = np.random.default_rng(3)
    net = np.array(model.control_net_mm)
    free = ~model.constrained
    free[:, 0] = False
    net[free] += rng.normal(0.0, 0.3, (free.sum(), 3))
    uv = rng.uniform(0.0, 1.0, (2, 600, 2))
    points = np.stack([model.point_at(net, uv[f, :, 0], uv[f, :, 1]) for f in range(2)])
    options = FitOptions(smoothness=0.0, template_weight=0.0, temporal_weight=0.0, iterations=1)
    fit = fit_fold(model, points, np.ones(2, bool), options, parameters_uv=uv, update_parameters=False)
    np.testing.assert_allclose(fit.control_net_vf_mm, np.stack([net, net]), atol=1e-9)
    assert np.all(fit.rms_residual_mm < 1e-9)


def test_unknown_parameters_fit_the_surface_closely(camera):
    data = synthetic_folds(camera, n_frames=12, rng=1, samples=(16, 12))
    reconstruction = fit_sequence(data.points_xyz_mm, camera, fps=4000.0, midline_uv_px=data.midline_uv_px)
    assert reconstruction.fitted.all()
    for name in ("left", "right"):  # a sanity bound: the template here differs from the truth's
        assert np.nanmax(reconstruction.folds[name].rms_residual_mm) < 0.1
        assert np.nanmedian(reconstruction.folds[name].rms_residual_mm) < 0.06


def test_a_rigid_motion_of_the_points_moves_the_fit_with_them(camera):
    data = synthetic_folds(camera, n_frames=10, rng=2)
    first = fit_sequence(data.points_xyz_mm, camera, fps=4000.0, midline_uv_px=data.midline_uv_px)
    rotation = Rotation.from_rotvec([0.05, -0.08, 0.3]).as_matrix()
    shift = np.array([1.5, -2.0, 4.0])
    moved_points = data.points_xyz_mm @ rotation.T + shift
    ends_vf = np.array([[0.0, -6.0, 0.0], [0.0, 6.0, 0.0]])
    ends_cam = (ends_vf @ data.R_cam_from_vf.T + data.origin_mm) @ rotation.T + shift
    moved_midline = np.repeat(camera.project(ends_cam)[None], len(moved_points), axis=0)
    second = fit_sequence(moved_points, camera, fps=4000.0, midline_uv_px=moved_midline)
    for name in ("left", "right"):
        expected = first.vertices_mm(name) @ rotation.T + shift
        difference = np.linalg.norm(second.vertices_mm(name) - expected, axis=-1)
        # Not exactly equivariant: the camera stays put, so the midline is back-projected along other rays
        # onto a plane fitted to vibrating points; micrometres, against a 4.7 mm, 20° motion.
        assert np.mean(difference) < 0.005
        assert np.max(difference) < 0.02


def test_frames_with_few_or_no_points_are_marked_not_dropped(camera):
    data = synthetic_folds(camera, n_frames=20, rng=4)
    points = data.points_xyz_mm.copy()
    points[5] = np.nan  # no points at all
    points[9, 3:] = np.nan  # three points
    options = FitOptions(min_points=12)
    reconstruction = fit_sequence(
        points, camera, fps=4000.0, midline_uv_px=data.midline_uv_px, options=options
    )
    assert reconstruction.n_frames == 20
    assert not reconstruction.fitted[5] and not reconstruction.fitted[9]
    assert reconstruction.fitted[[0, 4, 6, 8, 10, 19]].all()
    vertices = reconstruction.vertices_mm("left")
    assert vertices.shape[0] == 20
    assert np.isnan(vertices[5]).all() and np.isfinite(vertices[6]).all()


def test_outliers_do_not_pull_the_surface(camera):
    data = synthetic_folds(camera, n_frames=8, rng=5)
    clean = fit_sequence(data.points_xyz_mm, camera, fps=4000.0, midline_uv_px=data.midline_uv_px)
    points = data.points_xyz_mm.copy()
    rng = np.random.default_rng(0)
    bad = rng.choice(points.shape[1], 8, replace=False)
    points[:, bad, 2] += rng.choice([-3.0, 3.0], size=(points.shape[0], 8))
    noisy = fit_sequence(points, camera, fps=4000.0, midline_uv_px=data.midline_uv_px)
    for name in ("left", "right"):
        difference = np.linalg.norm(noisy.vertices_mm(name) - clean.vertices_mm(name), axis=-1)
        assert np.median(difference) < 0.05


def test_midline_of_a_tilted_mask():
    mask = np.zeros((100, 60), bool)
    for row in range(20, 81):
        col = int(round(30 + 0.1 * (row - 50)))
        mask[row, col - 1 : col + 2] = True
    (ends,), (count,) = midlines_from_masks(mask[None])
    assert count == mask.sum()
    np.testing.assert_allclose(ends[:, 1], [20, 80])
    np.testing.assert_allclose(ends[:, 0], [27, 33], atol=0.1)
    (closed,), _ = midlines_from_masks(np.zeros((1, 10, 10), bool))
    assert np.isnan(closed).all()


def test_measurements_of_a_translated_slab():
    # A flat "fold" whose top rises 0.3 sin(ωt) and whose edge sits 0.5 + 0.2 sin(ωt) from the midline.
    fps, f0, n = 4000.0, 200.0, 80
    t = np.arange(n) / fps
    y, lat = np.meshgrid(np.linspace(-3, 3, 31), np.linspace(0, 2, 21))
    base = np.stack([lat.ravel(), y.ravel(), np.zeros(lat.size)], axis=-1)
    left = np.repeat(base[None], n, axis=0)
    left[..., 0] += 0.5 + 0.2 * np.sin(2 * np.pi * f0 * t)[:, None]
    left[..., 2] += 0.3 * np.sin(2 * np.pi * f0 * t)[:, None]
    right = left.copy()
    right[..., 0] *= -1
    poi = PointsOfInterest(
        ap_y_mm=(0.0,), area_range_mm=(-2.0, 2.0), superior_depth_mm=0.1, inferior_depth_mm=0.2
    )
    result = measure({"left": left, "right": right}, poi, fps)
    s = result.summary
    assert s["f0_hz"] == pytest.approx(f0, rel=1e-3)
    assert s["left_ap50_vertical_amplitude_mm"] == pytest.approx(0.3, rel=0.03)
    assert s["left_ap50_lateral_amplitude_mm"] == pytest.approx(0.2, rel=0.03)
    assert abs(s["left_minus_right_lateral_phase_rad"]) < 1e-6
    area = glottal_area_mm2(left, right, (-2.0, 2.0))
    np.testing.assert_allclose(area, 4.0 * 2 * (0.5 + 0.2 * np.sin(2 * np.pi * f0 * t)), rtol=1e-9)
    assert np.nanmax(result.series["left_ap50_vertical_velocity_mm_per_s"]) == pytest.approx(
        0.3 * 2 * np.pi * f0, rel=0.05
    )


def test_fundamental_phase_convention():
    fps = 4000.0
    t = np.arange(200) / fps
    f0, amplitude, phase = fundamental(2.0 * np.cos(2 * np.pi * 150.0 * t + 0.7), fps)
    assert f0 == pytest.approx(150.0, rel=1e-3)
    assert amplitude == pytest.approx(2.0, rel=1e-3)
    assert phase == pytest.approx(0.7, abs=1e-2)


def test_glottal_edges_from_a_known_opening(camera):
    from vocalgrid.toolkit.reconstruction import FoldFrames, glottal_edges
    from vocalgrid.toolkit.reconstruction.synthetic import camera_from_vf_looking_down

    R, origin = camera_from_vf_looking_down(50.0)
    frames = FoldFrames(R_cam_from_vf=R[None], origin_mm=origin[None], valid=np.array([True]))
    # pixels whose centres fall in the slit |x| <= 0.4 mm, |y| <= 3 mm of the glottal plane
    rows, cols = np.mgrid[0 : camera.height_px, 0 : camera.width_px]
    rays = camera.unproject(np.stack([cols.ravel(), rows.ravel()], axis=-1).astype(float))
    xyz_vf = (rays * (50.0 / rays[:, 2:3]) - origin) @ R
    mask = ((np.abs(xyz_vf[:, 0]) <= 0.4) & (np.abs(xyz_vf[:, 1]) <= 3.0)).reshape(
        1, camera.height_px, camera.width_px
    )
    bin_y, left_x, right_x = glottal_edges(mask, frames, camera, bin_mm=0.5)
    inner = np.abs(bin_y) < 2.5
    half_pixel = 0.5 * 50.0 / camera.fx_px
    np.testing.assert_allclose(left_x[0, inner], 0.4, atol=2 * half_pixel)
    np.testing.assert_allclose(right_x[0, inner], -0.4, atol=2 * half_pixel)
    assert np.isnan(left_x[0, np.abs(bin_y) > 3.5]).all()


def test_glottal_edge_slopes_are_the_viewing_rays(camera):
    """Each edge's line x = x_edge + slope·z passes through the camera centre (it is the edge pixel's ray)."""
    from vocalgrid.toolkit.reconstruction import FoldFrames, glottal_edges

    R = Rotation.from_euler("y", 8.0, degrees=True).as_matrix() @ np.diag([1.0, -1.0, -1.0])  # oblique view
    origin = np.array([0.0, 0.0, 50.0])
    frames = FoldFrames(R_cam_from_vf=R[None], origin_mm=origin[None], valid=np.array([True]))
    rows, cols = np.mgrid[0 : camera.height_px, 0 : camera.width_px]
    rays = camera.unproject(np.stack([cols.ravel(), rows.ravel()], axis=-1).astype(float))
    normal = R[:, 2]
    xyz_vf = (rays * ((origin @ normal) / (rays @ normal))[:, None] - origin) @ R
    mask = ((np.abs(xyz_vf[:, 0]) <= 0.4) & (np.abs(xyz_vf[:, 1]) <= 3.0)).reshape(
        1, camera.height_px, camera.width_px
    )
    bin_y, left_x, right_x, left_slope, right_slope = glottal_edges(
        mask, frames, camera, bin_mm=0.5, with_slopes=True
    )
    centre_vf = (-origin) @ R  # the camera centre in the vocal-fold frame
    inner = np.abs(bin_y) < 2.5
    for x, slope in ((left_x, left_slope), (right_x, right_slope)):
        assert (
            np.isfinite(slope[0, inner]).all() and np.abs(slope[0, inner]).max() > 0.05
        )  # oblique: not vertical
        np.testing.assert_allclose(x[0, inner] + slope[0, inner] * centre_vf[2], centre_vf[0], atol=0.3)


def test_fold_regions_find_the_bright_fold_between_dots():
    import cv2
    from vocalgrid.toolkit.reconstruction import fold_regions

    image = np.full((120, 100), 45, np.uint8)
    image[20:100, 15:85] = 110  # the fold plateau
    image[20:100, 49:51] = 10  # a glottis slit
    dots = np.array([[c, r] for r in range(30, 95, 8) for c in range(22, 80, 8) if not 46 <= c <= 53], float)
    for c, r in dots:
        cv2.circle(image, (int(c), int(r)), 2, 255, -1)
    video = np.stack([image, np.full_like(image, 45)])  # the second frame has no contrast
    regions = fold_regions(video, np.stack([dots, dots]))
    truth = np.zeros_like(image, bool)
    truth[20:100, 15:85] = True
    truth[20:100, 49:51] = False
    assert (regions[0] & truth).sum() / (regions[0] | truth).sum() > 0.9
    assert not regions[1].any()


def test_outline_reaches_beyond_the_dots(camera):
    """A template sized with the fold outline covers the outline's A–P range and lateral extent."""
    from vocalgrid.toolkit.reconstruction import build_template

    rng = np.random.default_rng(1)
    x, y = np.meshgrid(np.linspace(0.5, 4.0, 8), np.linspace(-4.0, 4.0, 12))
    points = np.stack([x.ravel(), y.ravel(), np.zeros(x.size)], axis=-1)[None] + rng.normal(
        0, 0.01, (1, x.size, 3)
    )
    plain = build_template(points, +1, FitOptions(), spacing_mm=0.7)
    # outline rays from a camera 50 mm above, through the border of a larger fold (|y| ≤ 7, x ≤ 6)
    border_y = np.linspace(-7, 7, 80)
    border = np.concatenate(
        [
            np.stack([np.full(80, 6.0), border_y], -1),
            np.stack([np.linspace(0.5, 6, 40), np.full(40, 7.0)], -1),
            np.stack([np.linspace(0.5, 6, 40), np.full(40, -7.0)], -1),
        ]
    )
    targets = np.concatenate([border, np.zeros((len(border), 1))], axis=-1)
    centre = np.tile([0.0, 0.0, 50.0], (len(targets), 1))
    rays = targets - centre
    sized = build_template(
        points,
        +1,
        FitOptions(),
        spacing_mm=0.7,
        outline_rays_vf=(centre, rays / np.linalg.norm(rays, axis=1, keepdims=True)),
    )
    assert plain.ap_range_mm[0] > -5.0 and plain.ap_range_mm[1] < 5.0
    assert sized.ap_range_mm[0] < -6.8 and sized.ap_range_mm[1] > 6.8
    assert (
        sized.medial_offset_mm + sized.profile.depth_mm
        > 5.9
        > plain.medial_offset_mm + plain.profile.depth_mm
    )


def test_vertex_confidence_marks_the_dots_and_what_the_camera_sees(camera):
    from vocalgrid.toolkit.reconstruction import vertex_confidence

    data = synthetic_folds(camera, n_frames=4, rng=3)
    rec = fit_sequence(data.points_xyz_mm, camera, fps=4000.0, midline_uv_px=data.midline_uv_px)
    confidence = vertex_confidence(rec, data.points_xyz_mm, camera)
    for name, fit in rec.folds.items():
        seen, distance = confidence.seen[name], confidence.dot_distance_mm[name]
        assert seen.shape == distance.shape == (4, fit.model.n_vertices)
        vf = rec.vertices_vf_mm(name)
        top = vf[..., 2] > vf[..., 2].max() - 0.05  # the flat superior surface faces the camera
        inferior = vf[..., 2] < vf[..., 2].min() + 0.5  # the underside never does
        assert seen[top].mean() > 0.9 and not seen[inferior].any()
        assert np.nanmin(distance) < 0.1 and confidence.measured(name).any()
    # a visible region that excludes everything leaves nothing seen
    nothing = np.zeros((4,) + camera.image_shape, bool)
    nothing[:, 0, 0] = True
    assert not any(
        vertex_confidence(rec, data.points_xyz_mm, camera, fold_mask=nothing).seen[n].any() for n in rec.folds
    )
