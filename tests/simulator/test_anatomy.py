"""Larynx meshes: closed, outward-oriented folds following the profile; mirrored folds; tissue around them."""

import math

import numpy as np
import pytest

from vocalgrid.simulator.anatomy import FoldMesh, LarynxParams, Mesh, build_larynx
from vocalgrid.toolkit.vocalfold import M5Profile


@pytest.fixture(scope="module")
def larynx():
    return build_larynx()


@pytest.fixture(scope="module")
def convergent_larynx():
    params = LarynxParams(
        profile=M5Profile(glottal_angle_rad=math.radians(20.0)),
        length_mm=12.0,
        anterior_half_gap_mm=0.1,
        posterior_half_gap_mm=0.4,
        ap_spacing_mm=0.5,
    )
    return build_larynx(params)


def directed_edges(faces: np.ndarray) -> np.ndarray:
    return np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])


def assert_closed_and_consistent(mesh: Mesh) -> None:
    """Every directed edge and its reverse appear exactly once each: watertight, consistent winding."""
    edges = directed_edges(mesh.faces).astype(np.int64)
    key = edges[:, 0] * len(mesh.vertices_mm) + edges[:, 1]
    reverse = edges[:, 1] * len(mesh.vertices_mm) + edges[:, 0]
    assert len(np.unique(key)) == len(key), "a directed edge is used twice (inconsistent winding)"
    assert np.all(np.isin(reverse, key)), "an edge has no partner (open boundary)"


def signed_volume_mm3(mesh: Mesh) -> float:
    v = mesh.vertices_mm
    a, b, c = (v[mesh.faces[:, k]] for k in range(3))
    return float(np.einsum("ij,ij->i", a, np.cross(b, c)).sum() / 6.0)


def polygon_area_mm2(xz: np.ndarray) -> float:
    x, z = xz[:, 0], xz[:, 1]
    return 0.5 * float(np.sum(x * np.roll(z, -1) - np.roll(x, -1) * z))


@pytest.mark.parametrize("which", ["larynx", "convergent_larynx"])
def test_folds_are_watertight_with_outward_normals(which, request):
    larynx = request.getfixturevalue(which)
    params = larynx.params
    expected = polygon_area_mm2(params.profile.sample(params.max_chord_mm)) * params.length_mm
    for fold in (larynx.left_fold, larynx.right_fold):
        assert_closed_and_consistent(fold)
        # Positive signed volume = outward normals; equal to area × length (the A–P shear keeps volume).
        assert signed_volume_mm3(fold) == pytest.approx(expected, rel=1e-9)


def test_fold_side_normals_are_the_profile_chord_normals(larynx):
    fold = larynx.left_fold
    n_ap, n_profile = fold.ring_shape
    side_faces = fold.faces[: 2 * (n_ap - 1) * n_profile]  # the extruded surface comes first
    normals = fold.face_normals()[: len(side_faces)]
    columns = side_faces % n_profile
    lo, hi = columns.min(axis=1), columns.max(axis=1)
    first = np.where(hi - lo == n_profile - 1, hi, lo)  # the cell between columns `first` and `first + 1`
    xz = fold.profile.point_at(fold.profile_s_mm[:n_profile])
    chord = xz[(first + 1) % n_profile] - xz[first]
    chord_normal = np.stack([chord[:, 1], -chord[:, 0]], axis=1) / np.linalg.norm(
        chord, axis=1, keepdims=True
    )
    # Left fold: profile lateral → +x, profile up → +z; outward, up to the small A–P tilt of the gap taper.
    dot = normals[:, 0] * chord_normal[:, 0] + normals[:, 2] * chord_normal[:, 1]
    assert dot.min() > 0.999


def test_no_degenerate_faces_and_types(larynx):
    for mesh in larynx.meshes:
        assert mesh.faces.dtype == np.int32 and mesh.vertices_mm.dtype == np.float64
        assert mesh.faces.shape[1] == 3 and mesh.vertices_mm.shape[1] == 3
        assert mesh.face_areas_mm2().min() > 1e-4, mesh.name
        assert not mesh.vertices_mm.flags.writeable


def test_names_and_kinds(larynx):
    assert [(m.name, m.kind) for m in larynx.meshes] == [
        ("left_fold", "left_fold"),
        ("right_fold", "right_fold"),
        ("larynx_wall", "tissue"),
        ("trachea", "trachea"),
    ]
    assert larynx.left_fold.side == 1 and larynx.right_fold.side == -1
    assert larynx.fold("right_fold") is larynx.right_fold


@pytest.mark.parametrize("which", ["larynx", "convergent_larynx"])
def test_right_fold_mirrors_the_left_fold(which, request):
    larynx = request.getfixturevalue(which)
    left, right = larynx.left_fold, larynx.right_fold
    np.testing.assert_array_equal(right.vertices_mm, left.vertices_mm * [-1.0, 1.0, 1.0])
    np.testing.assert_array_equal(right.faces, left.faces[:, [0, 2, 1]])
    np.testing.assert_array_equal(right.profile_s_mm, left.profile_s_mm)
    assert np.all(left.vertices_mm[:, 0] > 0)  # left fold at +x, never touching the midline at rest


@pytest.mark.parametrize("which", ["larynx", "convergent_larynx"])
def test_vertex_parametrisation_reproduces_the_vertices(which, request):
    larynx = request.getfixturevalue(which)
    params = larynx.params
    for fold in (larynx.left_fold, larynx.right_fold):
        ring = slice(0, fold.ring_count)
        xz = fold.profile.point_at(fold.profile_s_mm[ring])
        gap = params.half_gap_mm(fold.ap_y_mm[ring])
        np.testing.assert_allclose(fold.vertices_mm[ring, 0], fold.side * (gap + xz[:, 0]), atol=1e-12)
        np.testing.assert_allclose(fold.vertices_mm[ring, 1], fold.ap_y_mm[ring], atol=1e-12)
        np.testing.assert_allclose(fold.vertices_mm[ring, 2], xz[:, 1], atol=1e-12)
        assert np.all(np.isnan(fold.profile_s_mm[fold.ring_count :]))  # the two cap centres


def test_fold_resolution(larynx):
    params = larynx.params
    fold = larynx.left_fold
    rows = fold.vertices_mm[: fold.ring_count].reshape(*fold.ring_shape, 3)
    along_profile = np.linalg.norm(np.diff(rows, axis=1, append=rows[:, :1]), axis=2)
    s_mm = fold.profile_s_mm[: fold.ring_shape[1]]
    s_mid = 0.5 * (s_mm + np.append(s_mm[1:], fold.profile.length_mm))
    starts = np.array(fold.profile.segment_start_s_mm)
    on_arc = np.array(
        [
            type(fold.profile.segments[k]).__name__ == "ArcSegment"
            for k in np.searchsorted(starts, s_mid, side="right") - 1
        ]
    )
    assert on_arc.sum() > 20 and (~on_arc).sum() > 20
    assert along_profile[:, on_arc].max() <= params.max_chord_mm + 1e-12  # ≤ 0.05 mm on arcs
    assert along_profile[:, ~on_arc].max() <= params.line_chord_mm + 1e-12
    assert np.diff(fold.ap_rows_mm).max() <= params.ap_spacing_mm + 1e-12
    np.testing.assert_allclose(fold.ap_rows_mm[[0, -1]], [0.0, params.length_mm])


def test_half_gap_at_the_medial_tip(convergent_larynx):
    params = convergent_larynx.params
    fold = convergent_larynx.left_fold
    rows = fold.vertices_mm[: fold.ring_count].reshape(*fold.ring_shape, 3)
    np.testing.assert_allclose(rows[..., 0].min(axis=1), params.half_gap_mm(fold.ap_rows_mm), atol=1e-12)
    assert rows[0, :, 0].min() == pytest.approx(0.1) and rows[-1, :, 0].min() == pytest.approx(0.4)


def test_larynx_wall_hides_the_void_around_the_folds(larynx):
    params, wall = larynx.params, larynx.tissue
    assert_open_sheet_is_consistent(wall)
    normals = wall.face_normals()
    assert normals[:, 2].min() > 0  # a height field facing the camera above
    # Its inner edge (the first ring) is tucked below the superior fold surface, inside the folds' footprint
    # at the sides and past the fold ends in A–P, so every vertical line outside the glottis meets tissue or
    # fold.
    first_ring = wall.vertices_mm[np.isclose(wall.vertices_mm[:, 2], -params.tuck_depth_mm)]
    assert len(first_ring) > 100
    outer_x = params.anterior_half_gap_mm + params.profile.depth_mm
    assert np.abs(first_ring[:, 0]).max() < outer_x
    assert first_ring[:, 1].min() > 0.0 and first_ring[:, 1].max() < params.length_mm
    # The rim reaches well beyond the folds and rises above them.
    assert np.abs(wall.vertices_mm[:, 0]).max() > outer_x + 3.0
    assert wall.vertices_mm[:, 2].max() == pytest.approx(params.wall_height_mm)
    # Where the wall is above the superior fold surface it is outside the moving medial band.
    above = wall.vertices_mm[wall.vertices_mm[:, 2] > 0.0]
    inside_fold_band = (above[:, 1] > 0.0) & (above[:, 1] < params.length_mm)
    superior_medial_x = params.profile.landmarks().superior_medial.xz_mm[0]
    assert np.abs(above[inside_fold_band, 0]).min() > superior_medial_x + 3.0


def assert_open_sheet_is_consistent(mesh: Mesh) -> None:
    edges = directed_edges(mesh.faces).astype(np.int64)
    key = edges[:, 0] * len(mesh.vertices_mm) + edges[:, 1]
    assert len(np.unique(key)) == len(key), "inconsistent winding"


def test_trachea_is_below_the_glottis_and_faces_its_lumen(larynx):
    params, trachea, fold = larynx.params, larynx.trachea, larynx.left_fold
    assert_open_sheet_is_consistent(trachea)
    bottom_of_folds = fold.vertices_mm[:, 2].min()
    assert trachea.vertices_mm[:, 2].max() <= bottom_of_folds + 1.0 + 1e-12
    assert trachea.vertices_mm[:, 2].min() == pytest.approx(bottom_of_folds + 1.0 - params.trachea_length_mm)
    normals = trachea.face_normals()
    centres = trachea.vertices_mm[trachea.faces].mean(axis=1)
    radial = centres[:, :2] - [0.0, params.length_mm / 2]
    wall = np.abs(normals[:, 2]) < 1e-9
    assert wall.sum() > 0.9 * len(normals)
    assert np.all(np.einsum("ij,ij->i", normals[wall, :2], radial[wall]) < 0)  # inwards
    assert np.all(normals[~wall, 2] > 0.999)  # bottom cap faces up
    # The tube's cross-section contains the whole glottis footprint (|x| ≤ max gap, 0 ≤ y ≤ L).
    ring = trachea.vertices_mm[np.isclose(trachea.vertices_mm[:, 2], trachea.vertices_mm[:, 2].max())]
    assert np.abs(ring[:, 0]).max() > params.posterior_half_gap_mm + 1.0
    assert ring[:, 1].min() < 0.0 and ring[:, 1].max() > params.length_mm


@pytest.mark.parametrize(
    "options, name",
    [
        ({"length_mm": 0.0}, "length_mm"),
        ({"anterior_half_gap_mm": -0.1}, "anterior_half_gap_mm"),
        ({"max_chord_mm": float("inf")}, "max_chord_mm"),
        ({"ap_spacing_mm": -1.0}, "ap_spacing_mm"),
        ({"ventricular_inset_mm": 8.5}, "ventricular_inset_mm"),
        ({"commissure_inset_mm": 8.0}, "commissure_inset_mm"),
        ({"profile": "M5"}, "profile"),
    ],
)
def test_invalid_parameters_name_the_parameter(options, name):
    with pytest.raises(ValueError, match=name):
        LarynxParams(**options)


def test_fold_mesh_validates_its_parametrisation(larynx):
    fold = larynx.left_fold
    with pytest.raises(ValueError, match="profile_s_mm"):
        FoldMesh(
            name="f",
            kind="left_fold",
            vertices_mm=fold.vertices_mm,
            faces=fold.faces,
            profile=fold.profile,
            profile_s_mm=fold.profile_s_mm[:-1],
            ap_y_mm=fold.ap_y_mm,
            ring_shape=fold.ring_shape,
            length_mm=fold.length_mm,
        )
    with pytest.raises(ValueError, match="kind"):
        Mesh(name="m", kind="bone", vertices_mm=np.zeros((3, 3)), faces=np.array([[0, 1, 2]]))


def test_axis_bands_keep_their_spacing_without_slivers():
    from vocalgrid.simulator.anatomy import _axis

    x = _axis(-10.0, 10.0, [((-3.0, 3.0), 0.2), ((-6.0, 6.0), 0.4)], 1.0)
    assert x[0] == -10.0 and x[-1] == 10.0 and np.all(np.diff(x) > 0)
    gaps, mid = np.diff(x), 0.5 * (x[1:] + x[:-1])
    for (a, b), step in [((-3.0, 3.0), 0.2), ((-6.0, 6.0), 0.4), ((-10.0, 10.0), 1.0)]:
        assert gaps[(mid > a) & (mid < b)].max() <= step + 1e-9, (a, b)
    # each band sampled only where no finer band lies: no rows a fraction of a step apart
    assert gaps.min() >= 0.2 - 1e-9
    assert np.isin([-6.0, -3.0, 3.0, 6.0], np.round(x, 6)).all()


def test_anatomical_wall_has_no_slivers_and_keeps_the_spec_spacing():
    """The invivo-real wall (one sampling per band): no degenerate or sliver triangles (its earlier,
    interleaved grids had edges 1e-6 of the median long), and the spec's tissue spacing still holds."""
    from vocalgrid.simulator.spec import load_benchmark

    params = load_benchmark("invivo-real", frames=2).sequences[0].spec.larynx
    assert params.model == "anatomical"
    wall = build_larynx(params).tissue
    corners = wall.vertices_mm[wall.faces]  # (F, 3, 3)
    edges = np.linalg.norm(corners - np.roll(corners, 1, axis=1), axis=-1)  # (F, 3) mm
    areas = wall.face_areas_mm2()
    assert edges.min() >= 0.3 * np.median(edges)
    assert areas.min() >= 0.15 * np.median(areas)
    assert (edges.max(axis=1) / edges.min(axis=1)).max() <= 8.0
    s = params.tissue_spacing_mm
    depth, length = params.profile.depth_mm, params.length_mm
    y_band = (-params.epiglottis_distance_mm - 5.0, length + params.arytenoid_distance_mm + 5.0)
    for values, bands in [
        (wall.vertices_mm[:, 0], [((-3.0, 3.0), 0.5 * s), ((-depth - 7.0, depth + 7.0), s)]),
        (wall.vertices_mm[:, 1], [((0.0, length), 0.5 * s), (y_band, s)]),
    ]:
        grid = np.unique(np.round(values, 6))
        gaps, mid = np.diff(grid), 0.5 * (grid[1:] + grid[:-1])
        for (a, b), step in [*bands, ((-np.inf, np.inf), 2.5 * s)]:
            assert gaps[(mid > a) & (mid < b)].max() <= step * (1 + 1e-6), (a, b, step)
        assert gaps.min() >= 0.35 * 0.5 * s
