"""M5 profile: construction from the point formulas, continuity, ψ sign and limit, sampling, landmarks."""

import math

import numpy as np
import pytest

from vocalgrid.toolkit.vocalfold import ArcSegment, LineSegment, M5Profile

ANGLES_DEG = [-30.0, -20.0, -10.0, -5.0, 0.0, 5.0, 10.0, 20.0, 30.0]


def profile_at(deg: float, **options) -> M5Profile:
    return M5Profile(glottal_angle_rad=math.radians(deg), **options)


def joins(profile: M5Profile):
    """(segment before, segment after) for every join of the closed contour."""
    segs = profile.segments
    return [(segs[k], segs[(k + 1) % len(segs)]) for k in range(len(segs))]


def end_tangent(seg) -> np.ndarray:
    return seg.tangent_at(seg.length_mm)


@pytest.mark.parametrize("deg", ANGLES_DEG)
def test_every_join_is_continuous_and_arc_joins_are_tangent(deg):
    profile = profile_at(deg)
    for before, after in joins(profile):
        np.testing.assert_allclose(
            before.end_xz_mm, after.start_xz_mm, atol=1e-12, err_msg=f"{before.name}->{after.name}"
        )
        if isinstance(before, ArcSegment) or isinstance(after, ArcSegment):
            np.testing.assert_allclose(
                end_tangent(before),
                after.tangent_at(0.0),
                atol=1e-12,
                err_msg=f"C1 at {before.name}->{after.name}",
            )


@pytest.mark.parametrize("deg", ANGLES_DEG)
def test_numerical_one_sided_derivatives_agree_at_arc_joins(deg):
    # Independent of the segments' own tangents: differentiate point_at across each join.
    profile = profile_at(deg)
    h = 1e-6
    for s_join, seg in zip(profile.segment_start_s_mm[1:5], profile.segments[1:5]):
        left = (profile.point_at(s_join) - profile.point_at(s_join - h)) / h
        right = (profile.point_at(s_join + h) - profile.point_at(s_join)) / h
        np.testing.assert_allclose(left, right, atol=1e-5, err_msg=seg.name)
        np.testing.assert_allclose(np.linalg.norm(right), 1.0, atol=1e-5)  # unit speed: s is arclength


@pytest.mark.parametrize("deg", ANGLES_DEG)
def test_lateral_corners_close_the_section_with_the_expected_turns(deg):
    profile = profile_at(deg)
    inferior, lateral, superior = (
        profile.segment("inferior"),
        profile.segment("lateral"),
        profile.segment("superior"),
    )
    np.testing.assert_allclose(
        lateral.tangent_at(0.0), [0.0, 1.0], atol=1e-12
    )  # lateral wall goes straight up
    np.testing.assert_allclose(superior.tangent_at(0.0), [-1.0, 0.0], atol=1e-12)  # superior surface medially
    slope = end_tangent(inferior)
    assert math.degrees(math.atan2(-slope[1], slope[0])) == pytest.approx(40.0, abs=1e-9)


@pytest.mark.parametrize("deg", [d for d in ANGLES_DEG if d != 0])
def test_medial_surface_tilts_by_half_the_glottal_angle_and_convergent_narrows_upwards(deg):
    profile = profile_at(deg)
    medial = profile.segment("medial")
    top, bottom = medial.start_xz_mm, medial.end_xz_mm
    tilt = math.atan2(bottom[0] - top[0], top[1] - bottom[1])  # lateral offset per unit of descent
    assert tilt == pytest.approx(math.radians(deg) / 2, abs=1e-12)
    if deg > 0:  # convergent: the fold is more medial at the top, the glottis narrows towards the exit
        assert top[0] < bottom[0]
        assert (
            profile.landmarks().medial_tip.s_mm < profile.landmarks().exit_tangent.s_mm
        )  # tip on the exit arc
    else:
        assert top[0] > bottom[0]
        assert (
            profile.landmarks().medial_tip.s_mm > profile.landmarks().entrance_tangent.s_mm
        )  # on the entrance arc


@pytest.mark.parametrize("deg", ANGLES_DEG)
def test_radii_and_point_formulas(deg):
    t_mm, r0_mm = 3.0, 0.987
    profile = profile_at(deg, thickness_mm=t_mm, exit_radius_mm=r0_mm)
    half = math.radians(deg) / 2
    r_psi = r0_mm / (1 - math.sin(half))
    exit_arc, entrance_arc = profile.segment("exit_arc"), profile.segment("entrance_arc")
    assert exit_arc.radius_mm == pytest.approx(r_psi, rel=1e-12)
    assert entrance_arc.radius_mm == pytest.approx(t_mm / 2, rel=1e-12)
    marks = profile.landmarks()
    b, c, d = marks.superior_medial.xz_mm, marks.exit_tangent.xz_mm, marks.entrance_tangent.xz_mm
    # Scherer/Hájek: B = (−(W/2 + Rψ), 0), C = (−(W/2 + Rψ(1 − cos ψ/2)), −Rψ(1 + sin ψ/2)), x mirrored here.
    assert b[1] == 0.0
    np.testing.assert_allclose(c - b, [-r_psi * math.cos(half), -r_psi * (1 + math.sin(half))], atol=1e-12)
    # D at depth T + (T/2)·sin(ψ/2); the entrance-arc centre at depth T.
    assert d[1] == pytest.approx(-(t_mm + t_mm / 2 * math.sin(half)), abs=1e-12)
    assert entrance_arc.centre_xz_mm[1] == pytest.approx(-t_mm, abs=1e-12)
    # Inferior end of the entrance arc: (T/2)·sin(50°) below its centre — degrees, not sin(50 rad).
    e = marks.inferior_medial.xz_mm
    assert e[1] == pytest.approx(-t_mm - t_mm / 2 * math.sin(math.radians(50.0)), abs=1e-12)


def test_scherer_divergent_exit_radius():
    profile = profile_at(-10.0)
    assert profile.exit_radius_psi_mm == pytest.approx(0.987 / (1 + math.sin(math.radians(5.0))), rel=1e-12)
    assert profile.exit_radius_psi_mm == pytest.approx(0.90787, abs=1e-5)


def test_psi_zero_golden_points():
    marks = M5Profile().landmarks()
    expected = {
        "superior_lateral": (9.0, 0.0),
        "superior_medial": (0.987, 0.0),
        "medial_tip": (0.0, -0.987),
        "exit_tangent": (0.0, -0.987),
        "entrance_tangent": (0.0, -3.0),
        "inferior_medial": (1.5 - 1.5 * math.sin(math.radians(40)), -3.0 - 1.5 * math.cos(math.radians(40))),
    }
    for name, xz in expected.items():
        np.testing.assert_allclose(getattr(marks, name).xz_mm, xz, atol=1e-12, err_msg=name)
    e = np.array(expected["inferior_medial"])
    f = marks.inferior_lateral.xz_mm
    assert f[0] == 9.0
    assert f[1] == pytest.approx(e[1] - (9.0 - e[0]) * math.tan(math.radians(40)), abs=1e-12)


@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_small_psi_tends_to_the_psi_zero_profile(sign):
    flat, tilted = M5Profile(), M5Profile(glottal_angle_rad=sign * 1e-9)
    for a, b in zip(flat.segments, tilted.segments):
        assert a.name == b.name and type(a) is type(b)
        assert b.length_mm == pytest.approx(a.length_mm, abs=1e-6)
        for fraction in (0.0, 0.3, 0.7, 1.0):
            np.testing.assert_allclose(
                b.point_at(fraction * b.length_mm), a.point_at(fraction * a.length_mm), atol=1e-6
            )
    # At ψ = 0 the whole medial surface is at x = 0 (the tip is reported at C); for ψ → 0± the tip tends to
    # one end of it.
    tip = tilted.landmarks().medial_tip.xz_mm
    assert tip[0] == pytest.approx(0.0, abs=1e-12)
    expected_end = flat.landmarks().exit_tangent if sign > 0 else flat.landmarks().entrance_tangent
    np.testing.assert_allclose(tip, expected_end.xz_mm, atol=1e-6)


@pytest.mark.parametrize("deg", ANGLES_DEG)
@pytest.mark.parametrize("chord_mm", [0.05, 0.2])
def test_sampling_bounds_the_chords_and_keeps_the_landmarks(deg, chord_mm):
    profile = profile_at(deg)
    s = profile.sample_s_mm(chord_mm)
    points = profile.sample(chord_mm)
    assert np.all(np.diff(s) > 0) and s[0] == 0.0 and s[-1] < profile.length_mm
    closed = np.vstack([points, points[:1]])
    chords = np.linalg.norm(np.diff(closed, axis=0), axis=1)
    assert chords.max() <= chord_mm + 1e-12
    assert chords.min() > 1e-6
    for mark in profile.landmarks().as_dict().values():
        assert np.min(np.abs(s - mark.s_mm)) < 1e-12 or mark.s_mm == pytest.approx(0.0), mark.name
    # Arc samples lie on their circles.
    for seg, start in zip(profile.segments, profile.segment_start_s_mm):
        if isinstance(seg, ArcSegment):
            inside = points[(s > start) & (s < start + seg.length_mm)]
            np.testing.assert_allclose(
                np.linalg.norm(inside - seg.centre_xz_mm, axis=1), seg.radius_mm, atol=1e-12
            )


@pytest.mark.parametrize("deg", ANGLES_DEG)
def test_medial_tip_is_the_most_medial_point_at_x_zero(deg):
    profile = profile_at(deg)
    dense = profile.sample(0.01)
    tip = profile.landmarks().medial_tip
    assert tip.xz_mm[0] == pytest.approx(0.0, abs=1e-12)
    assert dense[:, 0].min() >= -1e-12
    np.testing.assert_allclose(profile.point_at(tip.s_mm), tip.xz_mm, atol=1e-12)


@pytest.mark.parametrize("deg", [-20.0, 0.0, 20.0])
def test_arclength_parametrisation_and_area(deg):
    profile = profile_at(deg)
    s = np.append(profile.sample_s_mm(0.001), profile.length_mm)  # joins are samples: no corner is cut
    points = profile.point_at(s)
    assert np.linalg.norm(np.diff(points, axis=0), axis=1).sum() == pytest.approx(profile.length_mm, rel=1e-8)
    np.testing.assert_allclose(points[0], points[-1], atol=1e-12)  # closed
    x, z = points[:, 0], points[:, 1]
    shoelace = 0.5 * np.sum(x[:-1] * z[1:] - x[1:] * z[:-1])
    assert shoelace == pytest.approx(profile.area_mm2, rel=1e-8)  # > 0: counter-clockwise
    assert profile.area_mm2 > 0


@pytest.mark.parametrize("deg", [-30.0, 0.0, 30.0])
def test_outward_normals_point_out_of_the_convex_section(deg):
    profile = profile_at(deg)
    s = profile.sample_s_mm(0.1)
    points, normals = profile.point_at(s), profile.normal_at(s)
    centroid = points.mean(axis=0)
    assert np.all(np.einsum("ij,ij->i", points - centroid, normals) > 0)
    np.testing.assert_allclose(np.linalg.norm(normals, axis=1), 1.0, atol=1e-12)


def test_point_at_rejects_arclengths_outside_the_contour():
    profile = M5Profile()
    with pytest.raises(ValueError, match="s_mm"):
        profile.point_at(-0.1)
    with pytest.raises(ValueError, match="s_mm"):
        profile.point_at(profile.length_mm + 0.1)
    with pytest.raises(ValueError, match="max_chord_mm"):
        profile.sample(0.0)


@pytest.mark.parametrize(
    "options, name",
    [
        ({"thickness_mm": 0.0}, "thickness_mm"),
        ({"exit_radius_mm": -1.0}, "exit_radius_mm"),
        ({"depth_mm": 0.5}, "depth_mm"),
        ({"glottal_angle_rad": math.radians(110.0)}, "glottal_angle_rad"),
        (
            {"glottal_angle_rad": math.radians(80.0)},
            "glottal_angle_rad",
        ),  # exit arc swallows the medial surface
        ({"glottal_angle_rad": float("nan")}, "glottal_angle_rad"),
        ({"inferior_slope_rad": 0.0}, "inferior_slope_rad"),
    ],
)
def test_invalid_parameters_name_the_parameter(options, name):
    with pytest.raises(ValueError, match=name):
        M5Profile(**options)


def test_segments_are_the_documented_chain():
    profile = M5Profile()
    names = [seg.name for seg in profile.segments]
    assert names == ["superior", "exit_arc", "medial", "entrance_arc", "inferior", "lateral"]
    kinds = [type(seg) for seg in profile.segments]
    assert kinds == [LineSegment, ArcSegment, LineSegment, ArcSegment, LineSegment, LineSegment]
    with pytest.raises(ValueError, match="name"):
        profile.segment("posterior")
