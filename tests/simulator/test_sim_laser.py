"""The laser-grid emitter, checked against the toolkit's geometry (never against the emitter's own code).

Every expected dot position comes from ``Rig.beam_hits`` / ``Camera.project`` and every expected beam
line from ``ParametricLaserProjector.beams()``; the emitter finds beams by its own analytic inverse, so a
convention bug on either side (centring, mirroring, index order, frames) shows up as a position error.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from scipy import ndimage

from vocalgrid.simulator.camera import RayCamera, subpixel_offsets_px
from vocalgrid.simulator.laser import (
    FWHM_PER_SIGMA,
    PLUGIN_NAME,
    build_laser_emitter,
    is_laser_emitter,
    laser_integrator,
    laser_emitter_dict,
    register_laser_plugin,
    render_laser_image,
)
from vocalgrid.simulator.runtime import import_drjit, import_mitsuba
from vocalgrid.toolkit.geometry import (
    BeamLineLaserProjector,
    Camera,
    ParametricLaserProjector,
    Plane,
    Rig,
    hle_rig,
)

#: Ideal square-pixel pinhole camera with the HLE image size (px → mm on a fronto-parallel plane is exact).
PINHOLE = Camera(fx_px=600.0, fy_px=600.0, cx_px=140.0, cy_px=270.0, width_px=256, height_px=512)


@pytest.fixture(scope="module")
def mi():
    return import_mitsuba()


@pytest.fixture(scope="module")
def rig():
    return hle_rig()


@pytest.fixture(scope="module")
def hle_rays(rig):
    """The full distorted HLE frame at 4 spp (computing the rays once costs ≈ 0.5 s)."""
    return RayCamera(rig.camera, spp=4)


def rotation(axis, angle_rad):
    axis = np.asarray(axis, dtype=float) / np.linalg.norm(axis)
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + math.sin(angle_rad) * k + (1 - math.cos(angle_rad)) * k @ k


def plane_shape(mi, plane: Plane, half_size_mm=150.0):
    """A two-sided diffuse rectangle on ``plane`` (Mitsuba's rectangle spans [-1, 1]² in its local xy)."""
    n = plane.normal
    a = np.cross(n, [0.0, 1.0, 0.0]) if abs(n[1]) < 0.9 else np.cross(n, [1.0, 0.0, 0.0])
    a /= np.linalg.norm(a)
    b = np.cross(n, a)
    matrix = np.eye(4)
    matrix[:3, 0], matrix[:3, 1] = a * half_size_mm, b * half_size_mm
    matrix[:3, 2], matrix[:3, 3] = n, plane.point_mm
    return {
        "type": "rectangle",
        "to_world": mi.ScalarTransform4f(matrix.tolist()),
        "bsdf": {
            "type": "twosided",
            "bsdf": {"type": "diffuse", "reflectance": {"type": "uniform", "value": 0.5}},
        },
    }


def scene_with(mi, emitter, *shapes, **named):
    items = {"type": "scene", "laser": emitter}
    items.update({f"shape_{k}": shape for k, shape in enumerate(shapes)})
    items.update(named)
    return mi.load_dict(items)


def refine_centroid(image, uv_px, *, col0=0, row0=0, sigma_px=1.5, radius_px=5, iterations=25):
    """Iterated Gaussian-weighted intensity centroid (unbiased for a symmetric spot), full-image px."""
    c = np.asarray(uv_px, dtype=float) - (col0, row0)
    h, w = image.shape
    for _ in range(iterations):
        u0, v0 = int(round(c[0])), int(round(c[1]))
        cols = slice(max(u0 - radius_px, 0), min(u0 + radius_px + 1, w))
        rows = slice(max(v0 - radius_px, 0), min(v0 + radius_px + 1, h))
        patch = image[rows, cols]
        vv, uu = np.mgrid[rows, cols]
        weight = patch * np.exp(-((uu - c[0]) ** 2 + (vv - c[1]) ** 2) / (2 * sigma_px**2))
        if weight.sum() <= 0:
            return np.array([np.nan, np.nan])
        c = np.array([(weight * uu).sum(), (weight * vv).sum()]) / weight.sum()
    return c + (col0, row0)


def detect_dots(image, *, col0=0, row0=0, threshold=0.2):
    """Sub-pixel positions (K, 2) of all local maxima above ``threshold · max``."""
    peaks = (image == ndimage.maximum_filter(image, size=5)) & (image > threshold * image.max())
    rows, cols = np.nonzero(peaks)
    found = np.array([refine_centroid(image, (c, r)) for r, c in zip(rows, cols)]).reshape(-1, 2)
    return found + (col0, row0)


def window_sum(image, uv_px, radius_px=3):
    u, v = int(round(uv_px[0])), int(round(uv_px[1]))
    rows = slice(max(v - radius_px, 0), v + radius_px + 1)
    return float(image[rows, max(u - radius_px, 0) : u + radius_px + 1].sum())


def compare_dots(found_uv, expected_uv, camera, margin_px=6.0):
    """Distances from each expected in-frame dot to the nearest found dot, and from each found dot (away from
    the border) to the nearest expected one (catches spurious dots)."""
    inside = camera.contains(expected_uv, margin_px=margin_px)
    expected = expected_uv[inside]
    d = np.linalg.norm(expected[:, None] - found_uv[None], axis=-1)
    found_inside = camera.contains(found_uv, margin_px=margin_px)
    return d.min(axis=1), d[:, found_inside].min(axis=0)


# ------------------------------------------------------------------------------------------ plugin basics


def test_plugin_registers_once_and_keeps_sampling_weight_in_traverse(mi, rig):
    assert register_laser_plugin() == PLUGIN_NAME
    assert register_laser_plugin() == PLUGIN_NAME  # idempotent
    emitter = build_laser_emitter(rig.projector, beam_fwhm_mm=0.4, sampling_weight=0.0)
    also = mi.load_dict(laser_emitter_dict(rig.projector))
    assert is_laser_emitter(emitter) and is_laser_emitter(also)
    assert not is_laser_emitter(mi.load_dict({"type": "point"}))
    # (Mitsuba refuses a scene whose emitters all have sampling_weight 0, hence the lamp.)
    scene = scene_with(mi, emitter, plane_shape(mi, Plane.at_depth(50.0)), lamp={"type": "point"})
    # The caller's handle stays valid for per-frame updates.
    assert any(e is emitter for e in scene.emitters())
    params = mi.traverse(scene)
    assert params["laser.sampling_weight"] == 0.0
    # The pose survives the plugin dict in double precision; the projector describes what is rendered.
    np.testing.assert_array_equal(emitter.projector.origin_mm, rig.projector.origin_mm)
    np.testing.assert_allclose(emitter.projector.R_cam_from_lpu, rig.projector.R_cam_from_lpu, atol=1e-15)
    assert emitter.beam_fwhm_mm == 0.4 and emitter.beam_sigma_mm == pytest.approx(0.4 / 2.3548, rel=1e-4)
    np.testing.assert_array_equal(emitter.beam_powers, np.ones(324))


def test_bad_arguments_are_refused_by_name(mi, rig):
    lines = rig.projector.to_beam_lines()
    assert isinstance(lines, BeamLineLaserProjector)
    with pytest.raises(ValueError, match="ParametricLaserProjector"):
        build_laser_emitter(lines)
    with pytest.raises(ValueError, match="ParametricLaserProjector"):
        laser_emitter_dict(lines)
    with pytest.raises(ValueError, match="beam_fwhm_mm"):
        build_laser_emitter(rig.projector, beam_fwhm_mm=0.0)
    with pytest.raises(ValueError, match="beam_divergence_rad"):
        build_laser_emitter(rig.projector, beam_divergence_rad=-1e-3)
    with pytest.raises(ValueError, match="neighbourhood"):
        build_laser_emitter(rig.projector, neighbourhood=-1)
    emitter = build_laser_emitter(rig.projector)
    with pytest.raises(ValueError, match="shape"):
        emitter.set_beam_powers(np.ones(323))
    with pytest.raises(ValueError, match=r"beam_powers\[5\]"):
        emitter.set_beam_powers(np.where(np.arange(324) == 5, -1.0, 1.0))
    with pytest.raises(ValueError, match="beam_powers"):
        emitter.set_beam_powers(np.full(324, np.nan))
    emitter.set_beam_powers(np.arange(324.0).reshape(18, 18))  # (X, Y) is accepted, flattened as n = x·Y + y
    assert emitter.beam_powers[3 * 18 + 7] == 3 * 18 + 7
    with pytest.raises(ValueError, match="grid_shape"):
        emitter.set_projector(dataclasses.replace(rig.projector, grid_shape=(31, 31)))


def test_render_helper_needs_a_laser(mi):
    scene = mi.load_dict({"type": "scene", "light": {"type": "point", "position": [0.0, 0.0, 0.0]}})
    with pytest.raises(ValueError, match="laser"):
        render_laser_image(scene, RayCamera(PINHOLE, spp=1, window_px=(0, 0, 2, 2)))


# ------------------------------------------------------------------------------------------ conventions


@pytest.mark.slow
@pytest.mark.parametrize(
    "plane",
    [
        Plane.at_depth(50.0),
        Plane.at_depth(80.0),
        Plane(point_mm=np.array([0.0, 0.0, 65.0]), normal=np.array([0.45, -0.2, 1.0])),  # tilted ≈ 27°
    ],
    ids=["z50", "z80", "tilted"],
)
def test_dots_land_where_the_toolkit_projects_the_beam_hits(mi, rig, hle_rays, plane):
    emitter = build_laser_emitter(rig.projector)
    image = render_laser_image(scene_with(mi, emitter, plane_shape(mi, plane)), hle_rays)
    expected = rig.beam_hits(plane).uv_px
    found = detect_dots(image)
    to_found, to_expected = compare_dots(found, expected, rig.camera)
    assert len(to_found) > 150  # most of the grid is in view (the HLE grid is clipped at the right border)
    assert np.median(to_found) <= 0.05 and to_found.max() <= 0.2, (np.median(to_found), to_found.max())
    assert to_expected.max() <= 0.2  # no spurious dots


@pytest.mark.slow
@pytest.mark.parametrize(
    ("grid", "centring", "mirrored"),
    [(18, "symmetric", True), (18, "hle", False), (31, "symmetric", False), (31, "hle", True)],
)
def test_grid_sizes_and_centrings(mi, hle_rays, grid, centring, mirrored):
    projector = ParametricLaserProjector(
        grid_shape=(grid, grid),
        origin_mm=np.array([3.0, -2.0, -6.0]),
        R_cam_from_lpu=rotation([1.0, -0.7, 0.2], math.radians(5.0)),
        beam_spacing_rad=0.28 / grid,  # a fan of ±8°
        centring=centring,
        mirrored=mirrored,
    )
    rig = Rig(camera=hle_rig().camera, projector=projector)
    emitter = build_laser_emitter(projector, beam_fwhm_mm=0.25)
    plane = Plane.at_depth(60.0)
    scene = scene_with(mi, emitter, plane_shape(mi, plane))
    image = render_laser_image(scene, hle_rays)
    to_found, to_expected = compare_dots(detect_dots(image), rig.beam_hits(plane).uv_px, rig.camera)
    assert len(to_found) > 0.5 * grid * grid
    assert np.median(to_found) <= 0.05 and to_found.max() <= 0.2, (np.median(to_found), to_found.max())
    assert to_expected.max() <= 0.2
    # The central axis R[:, 2] carries a beam iff its centred index i = 0 exists: x = X/2 for the HLE centring
    # (even X), x = (X − 1)/2 for the symmetric one (odd X), e.g. the middle beam (15, 15) of a 31×31 grid.
    axis_hit = plane.intersect(projector.origin_mm[None], projector.central_axis[None])[1][0]
    axis_uv = rig.camera.project(axis_hit)
    peak = image.max()
    on_axis = (centring == "symmetric") == (grid % 2 == 1)
    if on_axis:
        middle = (grid // 2) * grid + grid // 2
        assert np.linalg.norm(refine_centroid(image, axis_uv) - axis_uv) <= 0.05
        powers = np.ones(grid * grid)
        powers[middle] = 0.0
        emitter.set_beam_powers(powers)
        dark = render_laser_image(scene, hle_rays)
        assert window_sum(dark, axis_uv, radius_px=1) < 1e-3 * window_sum(image, axis_uv, radius_px=1)
    else:
        # half a beam off the axis in x and y: the axis falls between four dots.
        assert image[int(round(axis_uv[1])), int(round(axis_uv[0]))] < 0.3 * peak


# ------------------------------------------------------------------------------------------ beam profile


def dot_covariance_px(image, col0, row0, spp):
    """Intensity covariance (2×2, px²) of a single dot, minus the spread of the pixel sample positions."""
    rows, cols = np.mgrid[row0 : row0 + image.shape[0], col0 : col0 + image.shape[1]]
    total = image.sum()
    mean = np.array([(image * cols).sum(), (image * rows).sum()]) / total
    du, dv = cols - mean[0], rows - mean[1]
    uv = (image * du * dv).sum()
    cov = np.array([[(image * du * du).sum(), uv], [uv, (image * dv * dv).sum()]])
    return cov / total - np.cov(subpixel_offsets_px(spp).T, bias=True), mean


def measure_single_beam(mi, projector, beam, depth_mm, *, beam_fwhm_mm, beam_divergence_rad=0.0, spp=16):
    """Render beam ``beam`` alone on the plane z = depth with the PINHOLE camera. Returns its covariance in
    mm² on the plane (exact scale z/f for a fronto-parallel plane), in px², and the toolkit's range (mm)
    and unit direction of the beam."""
    rig = Rig(camera=PINHOLE, projector=projector)
    plane = Plane.at_depth(depth_mm)
    hits = rig.beam_hits(plane)
    uv = hits.uv_px[beam]
    col0, row0 = int(round(uv[0])) - 15, int(round(uv[1])) - 15
    powers = np.zeros(projector.n_beams)
    powers[beam] = 1.0
    emitter = build_laser_emitter(
        projector, beam_fwhm_mm=beam_fwhm_mm, beam_powers=powers, beam_divergence_rad=beam_divergence_rad
    )
    rays = RayCamera(PINHOLE, spp=spp, window_px=(col0, row0, 31, 31))
    image = render_laser_image(scene_with(mi, emitter, plane_shape(mi, plane)), rays).astype(float)
    cov_px, mean = dot_covariance_px(image, col0, row0, spp)
    assert np.linalg.norm(mean - uv) < 0.02
    scale = depth_mm / PINHOLE.fx_px
    # Radiometry: the beam's power P = 1 lands on the plane, a diffuse surface of albedo ρ = 0.5 reflects
    # radiance ρ/π·E, and a pixel covers (z/f)² mm², so Σ L·(z/f)² = ρ·P/π.
    assert image.sum() * scale**2 == pytest.approx(0.5 / math.pi, rel=0.01)
    _, directions = projector.beams()
    return cov_px * scale**2, cov_px, hits.range_mm[beam], directions[beam]


def expected_footprint_mm2(sigma_mm, direction):
    """Covariance on a plane z = const of a Gaussian beam of std σ (perpendicular) along unit ``direction``:
    r² = |δ|² − (δ·u)² for an in-plane offset δ, so Σ = σ² (I + u_xy u_xyᵀ / u_z²)."""
    u_xy = direction[:2]
    return sigma_mm**2 * (np.eye(2) + np.outer(u_xy, u_xy) / direction[2] ** 2)


@pytest.mark.slow
def test_beams_are_collimated_constant_mm_width_shrinking_in_pixels(mi, rig):
    fwhm = 0.36
    sigma = fwhm / FWHM_PER_SIGMA
    for beam in (rig.projector.flat_index(8, 9), rig.projector.flat_index(13, 10)):
        widths_mm, widths_px = [], []
        for depth in (50.0, 80.0):
            cov_mm, cov_px, _, direction = measure_single_beam(
                mi, rig.projector, beam, depth, beam_fwhm_mm=fwhm
            )
            np.testing.assert_allclose(cov_mm, expected_footprint_mm2(sigma, direction), rtol=0.02, atol=2e-4)
            widths_mm.append(FWHM_PER_SIGMA * np.linalg.det(cov_mm) ** 0.25)  # geometric-mean FWHM
            widths_px.append(FWHM_PER_SIGMA * np.linalg.det(cov_px) ** 0.25)
        assert widths_mm[1] == pytest.approx(widths_mm[0], rel=0.02)  # same size in mm at both depths
        assert widths_px[0] / widths_px[1] == pytest.approx(80.0 / 50.0, rel=0.02)  # ∝ 1/z in the image
        assert 3.5 < widths_px[0] < 5.5 and 2.2 < widths_px[1] < 3.5


@pytest.mark.slow
def test_divergence_widens_the_beam_as_specified(mi, rig):
    fwhm, theta = 0.3, 3e-3  # θ: half angle of the 1/e² radius w = 2σ, so σ² = σ0² + (θ s / 2)²
    beam = rig.projector.flat_index(6, 10)
    cov_mm, _, range_mm, direction = measure_single_beam(
        mi, rig.projector, beam, 80.0, beam_fwhm_mm=fwhm, beam_divergence_rad=theta
    )
    sigma = math.sqrt((fwhm / FWHM_PER_SIGMA) ** 2 + (theta * range_mm / 2) ** 2)
    assert sigma > 1.2 * fwhm / FWHM_PER_SIGMA  # the effect is large enough to be seen
    np.testing.assert_allclose(cov_mm, expected_footprint_mm2(sigma, direction), rtol=0.03, atol=2e-4)


# ------------------------------------------------------------------------------------------ occlusion, powers


def line_sphere_distance(origins, directions, centre):
    """Distance from ``centre`` to each line (unit directions) and the line parameter of the closest point."""
    offset = centre - origins
    s = np.einsum("ij,ij->i", offset, directions)
    return np.linalg.norm(offset - s[:, None] * directions, axis=-1), s


@pytest.mark.slow
def test_only_the_first_hit_is_lit_and_occluders_cast_shadows(mi, rig, hle_rays):
    sigma = 0.36 / FWHM_PER_SIGMA
    plane = Plane.at_depth(60.0)
    origins, directions = rig.beams()
    # A ball of radius 1.6 mm at z ≈ 30 mm near beam (12, 9): it shadows 14 beams with visible plane dots.
    beam = rig.projector.flat_index(12, 9)
    s_centre = (30.0 - origins[beam, 2]) / directions[beam, 2]
    centre = origins[beam] + s_centre * directions[beam] + [0.2, -0.1, 0.0]
    radius = 1.6
    ball = {"type": "sphere", "center": centre.tolist(), "radius": radius, "bsdf": {"type": "diffuse"}}
    emitter = build_laser_emitter(rig.projector)
    open_image = render_laser_image(scene_with(mi, emitter, plane_shape(mi, plane)), hle_rays)
    blocked_image = render_laser_image(scene_with(mi, emitter, plane_shape(mi, plane), ball=ball), hle_rays)

    hits = rig.beam_hits(plane)
    beam_to_ball, _ = line_sphere_distance(origins, directions, centre)
    # The camera (at the origin) must see a plane dot for the test to mean anything.
    sight_lines = hits.xyz_mm / np.linalg.norm(hits.xyz_mm, axis=-1, keepdims=True)
    camera_to_ball, _ = line_sphere_distance(np.zeros_like(sight_lines), sight_lines, centre)
    seen = hits.inside & rig.camera.contains(hits.uv_px, margin_px=5) & (camera_to_ball > radius + 0.5)
    shadowed = seen & (beam_to_ball < radius - 4 * sigma)
    clear = seen & (beam_to_ball > radius + 4 * sigma)
    assert shadowed.sum() >= 10 and clear.sum() > 100
    for n in np.flatnonzero(shadowed):
        assert window_sum(blocked_image, hits.uv_px[n]) < 1e-3 * window_sum(open_image, hits.uv_px[n])
    for n in np.flatnonzero(clear):
        unchanged = window_sum(open_image, hits.uv_px[n])
        assert window_sum(blocked_image, hits.uv_px[n]) == pytest.approx(unchanged, rel=1e-4)
    # ... and the shadowed beams light the ball instead, where the toolkit's line meets it first.
    ball_lit = 0
    for n in np.flatnonzero(shadowed):
        d, s = line_sphere_distance(origins[n : n + 1], directions[n : n + 1], centre)
        first = origins[n] + (s[0] - math.sqrt(radius**2 - d[0] ** 2)) * directions[n]
        facing_camera = np.dot(first - centre, -first) > 0.3 * radius * np.linalg.norm(first)
        if facing_camera:
            uv = rig.camera.project(first)
            # (a curved, shaded spot: its centroid is not exactly the hit's projection)
            assert np.linalg.norm(refine_centroid(blocked_image, uv, sigma_px=2.5) - uv) < 1.0
            ball_lit += 1
    assert ball_lit >= 3


@pytest.mark.slow
def test_per_beam_power_scales_exactly_that_dot(mi, rig, hle_rays):
    plane = Plane.at_depth(50.0)
    emitter = build_laser_emitter(rig.projector)
    scene = scene_with(mi, emitter, plane_shape(mi, plane))
    beam = rig.projector.flat_index(11, 6)
    uv = rig.beam_hits(plane).uv_px[beam]
    assert rig.camera.contains(uv, margin_px=20)
    base = render_laser_image(scene, hle_rays).astype(float)
    powers = np.ones(rig.projector.n_beams)
    powers[beam] = 0.0
    emitter.set_beam_powers(powers)
    off = render_laser_image(scene, hle_rays).astype(float)
    powers[beam] = 2.0
    emitter.set_beam_powers(powers)
    doubled = render_laser_image(scene, hle_rays).astype(float)

    removed = base - off
    rows, cols = np.mgrid[0 : removed.shape[0], 0 : removed.shape[1]]
    distance_px = np.hypot(cols - uv[0], rows - uv[1])
    assert removed.min() >= -1e-6  # switching a beam off never adds light
    assert np.all(removed[distance_px > 20.0] == 0.0)  # only that dot changed (exactly, beyond its block) ...
    assert np.abs(removed[distance_px > 8.0]).sum() <= 1e-3 * removed.sum()
    assert np.linalg.norm(refine_centroid(removed, uv) - uv) <= 0.05  # ... and it is the dot at beam's hit
    assert window_sum(off, uv, radius_px=1) < 1e-3 * window_sum(base, uv, radius_px=1)
    np.testing.assert_allclose(doubled - base, removed, atol=1e-5 * base.max())  # doubling adds one more dot


@pytest.mark.slow
def test_power_and_pose_updates_reuse_the_compiled_kernel(mi, rig):
    dr = import_drjit()
    plane = Plane.at_depth(55.0)
    emitter = build_laser_emitter(rig.projector)
    scene = scene_with(mi, emitter, plane_shape(mi, plane))
    rays = RayCamera(rig.camera, spp=4, window_px=(130, 200, 120, 200))
    params = mi.traverse(scene)

    def render_and_kernels():
        with dr.scoped_set_flag(dr.JitFlag.KernelHistory):
            image = render_laser_image(scene, rays, params=params)
            kernels = {k["hash"] for k in dr.kernel_history([dr.KernelType.JIT])}
        return image, kernels

    render_and_kernels()  # warm up
    _, first = render_and_kernels()
    moved = dataclasses.replace(
        rig.projector,
        origin_mm=rig.projector.origin_mm + [0.8, -0.5, 0.3],
        R_cam_from_lpu=rotation([0.2, 1.0, 0.1], math.radians(1.5)) @ rig.projector.R_cam_from_lpu,
    )
    emitter.set_pose(origin_mm=moved.origin_mm, R_cam_from_lpu=moved.R_cam_from_lpu)
    emitter.set_beam_powers(np.random.default_rng(4).uniform(0.7, 1.3, rig.projector.n_beams))
    image, second = render_and_kernels()
    assert second == first  # same kernels: the pose and powers are kernel inputs, not constants
    expected = Rig(camera=rig.camera, projector=moved).beam_hits(plane).uv_px - (130, 200)
    window = dataclasses.replace(rig.camera, width_px=120, height_px=200)
    to_found, _ = compare_dots(detect_dots(image), expected, window)
    assert len(to_found) > 40 and np.median(to_found) <= 0.05 and to_found.max() <= 0.2


@pytest.mark.slow
def test_render_helper_switches_other_emitters_off_and_restores_them(mi, rig):
    plane = Plane.at_depth(50.0)
    rays = RayCamera(rig.camera, spp=1, window_px=(100, 250, 48, 48))
    emitter = build_laser_emitter(rig.projector, sampling_weight=0.0)  # off in the "tissue" pass
    lamp = {"type": "point", "position": [1.0, 0.0, 0.0], "intensity": {"type": "uniform", "value": 500.0}}
    scene = scene_with(mi, emitter, plane_shape(mi, plane), lamp=lamp)
    laser_only = render_laser_image(scene, rays)
    params = mi.traverse(scene)
    assert params["laser.sampling_weight"] == 0.0 and params["lamp.sampling_weight"] == 1.0  # restored
    alone_scene = scene_with(mi, build_laser_emitter(rig.projector), plane_shape(mi, plane))
    alone = render_laser_image(alone_scene, rays)
    np.testing.assert_allclose(laser_only, alone, rtol=1e-5, atol=1e-7)
    lamp_lit = rays.render(scene, laser_integrator(), seed=0)  # as the scene is: lamp on, laser off
    assert lamp_lit.min() > 0.01 and laser_only.min() == 0.0 and laser_only.max() > 0.5
