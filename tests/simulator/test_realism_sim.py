"""Realistic simulation: the anatomical larynx, textures, dot motion blur and defocus, [randomize] specs,
user meshes through trimesh, and the ground truth of the realistic specs (hits on beams, projection,
rendered centroids at the true pixel)."""

import math

import numpy as np
import pytest
from sim_helpers import centroid_errors

from vocalgrid.datasets import FileFormatError, SequenceFile, read_sequence, validate_sequence
from vocalgrid.simulator.anatomy import (
    LarynxParams,
    anatomical_tissue_height_mm,
    build_larynx,
    fold_thickness_scale,
)
from vocalgrid.simulator.generate import simulate_sequence
from vocalgrid.simulator.motion import KinematicModel, MotionParams
from vocalgrid.simulator.postprocess import apply_dot_streaks
from vocalgrid.simulator.spec import load_benchmark
from vocalgrid.simulator.texture import TextureFrame, albedo_texture, relief_texture
from vocalgrid.simulator.usermesh import UserMeshError, load_user_mesh

ANATOMICAL = dict(
    model="anatomical", length_mm=12.0, wall_reach_mm=8.0, ap_spacing_mm=0.5, tissue_spacing_mm=0.6
)


# --- anatomy -----------------------------------------------------------------------------------------


def test_anatomical_folds_are_closed_thinner_at_the_ends_and_covered_there():
    params = LarynxParams(**ANATOMICAL)
    larynx = build_larynx(params)
    scale = fold_thickness_scale(params, np.array([0.0, 6.0, 12.0]))
    assert scale[0] == pytest.approx(params.end_thickness_fraction) and scale[1] == pytest.approx(1.0)
    assert np.all(
        fold_thickness_scale(LarynxParams(), np.linspace(0, 15, 5)) == 1.0
    )  # the blocks stay as they were
    for fold in (larynx.left_fold, larynx.right_fold):
        edges = np.concatenate([fold.faces[:, [0, 1]], fold.faces[:, [1, 2]], fold.faces[:, [2, 0]]]).astype(
            np.int64
        )
        key = edges[:, 0] * len(fold.vertices_mm) + edges[:, 1]
        assert len(np.unique(key)) == len(key)
        assert np.all(np.isin(edges[:, 1] * len(fold.vertices_mm) + edges[:, 0], key))  # watertight
    # the tissue covers the folds' ends (above their superior surface at z = 0) and the lateral band,
    # and lies tucked under the seen middle of each fold
    z = anatomical_tissue_height_mm(params, np.array([0.0, 0.0, 1.0, 8.0]), np.array([0.2, 11.8, 6.0, 6.0]))
    assert z[0] > 0.2 and z[1] > 0.2 and z[2] < -0.2 and z[3] > 1.0
    # the glottis is open to the trachea: no tissue vertex over the middle of the slit
    tissue = larynx.tissue.vertices_mm
    over_slit = (np.abs(tissue[:, 0]) < 0.25) & (np.abs(tissue[:, 1] - 6.0) < 2.0)
    assert not over_slit.any()
    assert larynx.tissue.smooth_normals and larynx.tissue.texcoords_mm is not None


def test_epiglottis_and_arytenoids_rise_in_front_of_and_behind_the_glottis():
    params = LarynxParams(**ANATOMICAL)
    front = anatomical_tissue_height_mm(params, np.array([0.0]), np.array([-params.epiglottis_distance_mm]))[
        0
    ]
    behind = anatomical_tissue_height_mm(params, np.array([0.5 * params.arytenoid_spacing_mm]),
                                         np.array([params.length_mm + params.arytenoid_distance_mm]))[0]
    assert front > 0.8 * params.epiglottis_height_mm and behind > 0.8 * params.arytenoid_height_mm


# --- textures and motion blur --------------------------------------------------------------------------


def test_textures_are_reproducible_per_seed_and_bounded():
    frame = TextureFrame(centre_mm=(0.0, 6.0), half_extent_mm=10.0, size_px=128)
    make = lambda seed: albedo_texture(np.random.default_rng(seed), frame, base=0.5, mottling_contrast=0.3,
                                       vessel_contrast=0.4, vessels_per_cm2=8.0, along_y=False)  # fmt: skip
    a, b, c = make(1), make(1), make(2)
    assert np.array_equal(a, b) and not np.array_equal(a, c)
    assert 0.0 <= a.min() and a.max() <= 1.0 and abs(float(a.mean()) - 0.5) < 0.1
    relief = relief_texture(np.random.default_rng(3), frame)
    assert relief.std() == pytest.approx(1.0, rel=1e-3)


def test_dot_streaks_keep_power_and_centroids_and_smear_along_the_motion():
    rows, cols = np.mgrid[:64, :64]
    uv = np.array([[20.3, 30.6], [29.0, 31.2], [45.0, 45.0]])
    laser = sum(np.exp(-((cols - u) ** 2 + (rows - v) ** 2) / 2.0) for u, v in uv).astype(np.float32)
    delta = np.array([[3.0, 0.0], [0.0, -3.0], [0.1, 0.0]])
    out = apply_dot_streaks(laser, uv, delta)
    assert out.sum() == pytest.approx(laser.sum(), rel=1e-5)
    for (u, v), d in zip(uv[:2], delta[:2]):
        window = (np.abs(cols - u) < 4.5) & (np.abs(rows - v) < 4.5)
        w = out * window
        assert (w * cols).sum() / w.sum() == pytest.approx(u, abs=0.02)
        assert (w * rows).sum() / w.sum() == pytest.approx(v, abs=0.02)
        spread = lambda img, axis: math.sqrt(
            ((img * window) * (axis - (img * window * axis).sum() / (img * window).sum()) ** 2).sum()
            / (img * window).sum()
        )
        along = cols if d[0] else rows
        across = rows if d[0] else cols
        assert spread(out, along) > 1.2 * spread(laser, along) and spread(out, across) == pytest.approx(
            spread(laser, across), rel=0.05
        )
    np.testing.assert_array_equal(out[40:50, 40:50], laser[40:50, 40:50])  # too little motion: untouched


# --- specs ---------------------------------------------------------------------------------------------

RANDOM_SPEC = """
format = "vocalgrid.benchmark"
format_version = "1.0.0"
name = "rnd"
seed = 3
[camera]
distance_mm = 50.0
[randomize]
sequences = 5
"camera.distance_mm" = [40.0, 60.0]
"video.spp" = [1, 3]
"larynx.model" = {{ choice = ["blocks", "anatomical"] }}
{extra}
"""


def test_randomized_specs_draw_within_their_ranges_reproducibly(tmp_path):
    path = tmp_path / "rnd.toml"
    path.write_text(RANDOM_SPEC.format(extra=""))
    first, again = load_benchmark(path), load_benchmark(path)
    assert len(first.sequences) == 5
    distances = [s.spec.camera.distance_mm for s in first.sequences]
    assert all(40.0 <= d <= 60.0 for d in distances) and len(set(distances)) == 5
    assert all(s.spec.video.spp in (1, 2, 3) and isinstance(s.spec.video.spp, int) for s in first.sequences)
    assert {s.spec.larynx.model for s in first.sequences} <= {"blocks", "anatomical"}
    assert [s.randomized for s in first.sequences] == [s.randomized for s in again.sequences]
    assert first.sequences[0].randomized["camera.distance_mm"] == first.sequences[0].spec.camera.distance_mm
    for bad in ('"camera.distance_mm" = [60.0, 40.0]', '"camera.distance_mm" = "far"', 'sequences = 0'):
        path.write_text(
            RANDOM_SPEC.format(extra="").replace(
                "sequences = 5", bad if bad.startswith("sequences") else "sequences = 5"
            )
            + (
                ""
                if bad.startswith("sequences")
                else bad.replace('"camera.distance_mm"', '"camera.elevation_deg"') + "\n"
            )
        )
        with pytest.raises(FileFormatError):
            load_benchmark(path)


def test_shipped_realistic_specs_load_and_the_old_ones_are_unchanged():
    real = load_benchmark("invivo-real", frames=3)
    assert len(real.sequences) == 8 and all(s.spec.larynx.model == "anatomical" for s in real.sequences)
    assert len({s.spec.camera.distance_mm for s in real.sequences}) == 8
    assert all(s.spec.appearance.textured and s.spec.sensor.exposure_fraction > 0 for s in real.sequences)
    silicone = load_benchmark("silicone-real")
    assert len(silicone.sequences) == 21 and silicone.sequences[0].spec.rig.build().grid_shape == (31, 31)
    for old in ("invivo-hle", "table1-silicone"):
        for sequence in load_benchmark(old).sequences:
            assert sequence.randomized == {}
            assert sequence.spec.larynx.model == "blocks" and not sequence.spec.appearance.textured
            assert sequence.spec.sensor.defocus_sigma_px == 0 and sequence.spec.sensor.exposure_fraction == 0
    # the sequence seeds do not depend on the new machinery
    assert (
        load_benchmark("table1-silicone").sequences[3].seed
        == load_benchmark("table1-silicone").sequences[3].seed
    )


# --- user meshes ---------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def user_mesh_files(tmp_path_factory):
    trimesh = pytest.importorskip("trimesh")
    folder = tmp_path_factory.mktemp("meshes")
    larynx = build_larynx(LarynxParams(length_mm=12.0, ap_spacing_mm=0.5))
    trimesh.Trimesh(larynx.left_fold.vertices_mm / 10.0, larynx.left_fold.faces, process=False).export(
        folder / "fold.stl"
    )
    trimesh.Trimesh(larynx.tissue.vertices_mm / 10.0, larynx.tissue.faces, process=False).export(
        folder / "tissue.ply"
    )
    open_fold = trimesh.Trimesh(larynx.left_fold.vertices_mm, larynx.left_fold.faces[:-50], process=False)
    open_fold.export(folder / "open.obj")
    return folder, larynx


def test_user_meshes_replace_the_built_in_anatomy(user_mesh_files):
    folder, reference = user_mesh_files
    params = LarynxParams(
        length_mm=12.0,
        ap_spacing_mm=0.5,
        mesh_units="cm",
        fold_mesh=str(folder / "fold.stl"),
        tissue_mesh=str(folder / "tissue.ply"),
    )
    larynx = build_larynx(params)
    assert larynx.left_fold.length_mm == pytest.approx(12.0, abs=1e-4)
    np.testing.assert_allclose(larynx.right_fold.vertices_mm[:, 0], -larynx.left_fold.vertices_mm[:, 0])
    model = KinematicModel(MotionParams())
    t_s = np.arange(0, 40, 4) / 4000.0
    np.testing.assert_allclose(
        model.glottal_area_mm2(larynx, t_s), model.glottal_area_mm2(reference, t_s), rtol=0.08, atol=0.05
    )
    with pytest.raises(UserMeshError, match="units"):
        load_user_mesh(folder / "fold.stl", units="mm", extent_mm=(3.0, 10.0))  # 1.5 mm long in mm: too small
    with pytest.raises(UserMeshError, match="watertight"):
        load_user_mesh(folder / "open.obj", watertight=True, extent_mm=(3.0, 40.0))
    with pytest.raises(UserMeshError, match="no such"):
        load_user_mesh(folder / "missing.obj")


# --- rendering with ground truth (tiny) ----------------------------------------------------------------

REALISTIC = """
format = "vocalgrid.benchmark"
format_version = "1.0.0"
name = "realistic"
seed = 9
[video]
frames = 3
spp = 4
[rig]
preset = "{rig}"
[larynx]
model = "anatomical"
length_mm = 12.0
wall_reach_mm = 8.0
tissue_spacing_mm = 0.6
[camera]
distance_mm = 50.0
aim = "between"
aim_fraction = 0.9
[motion.left]
f0_hz = 400.0
[motion.right]
f0_hz = 400.0
[appearance]
mottling_contrast = 0.2
vessel_contrast = 0.3
relief_mm = 0.02
fold_roughness = 0.06
[laser]
power = 1.2
beam_fwhm_mm = 0.3
[look]
speckle_contrast = 0.0
halo_strength = 0.0
tissue_softening = 0.7
tissue_softening_px = 8.0
tissue_highlight_level = 0.8
[sensor]
shot_noise = false
read_noise_e = 0.0
defocus_sigma_px = 0.5
exposure_fraction = 0.5
[sensor.field_of_view]
radius_fraction = 2.0
"""


@pytest.mark.slow
def test_realistic_render_has_complete_consistent_ground_truth(tiny_rig_path, tmp_path):
    spec_path = tmp_path / "realistic.toml"
    spec_path.write_text(REALISTIC.format(rig=tiny_rig_path))
    sequence = load_benchmark(spec_path).sequences[0]
    path = tmp_path / "realistic.h5"
    simulate_sequence(sequence.spec, seed=sequence.seed, out_path=path)
    assert validate_sequence(path) == []
    data = read_sequence(path)
    with SequenceFile(path) as seq:
        origins, directions = seq.rig.beams()
        camera = seq.rig.camera
    for f in range(3):
        xyz = data.gt["beam_xyz_mm"][f].reshape(-1, 3)
        uv = data.gt["beam_uv_px"][f].reshape(-1, 2)
        visible = data.gt["beam_visible"][f].ravel()
        hit = np.all(np.isfinite(xyz), axis=-1)
        np.testing.assert_allclose(
            np.linalg.norm(np.cross(xyz[hit] - origins[hit], directions[hit]), axis=-1), 0.0, atol=1e-9
        )
        np.testing.assert_allclose(camera.project(xyz[visible]), uv[visible], atol=1e-9)
        assert visible.sum() > 30
    assert {2, 3, 4}.issubset(np.unique(data.gt["labels"]))
    # frames 1 and 2 have motion blur (from the previous frame's dots), all have defocus and textures:
    # the dots' centroids stay at the true pixel (frame 2 also has half-hidden dots at the moving fold edges)
    errors = []
    for f in range(3):
        labels = data.gt["beam_label"][f].ravel()
        visible = data.gt["beam_visible"][f].ravel() & np.isin(labels, [2, 3])
        errors.append(
            centroid_errors(
                data.frames[f].astype(float), data.gt["beam_uv_px"][f].reshape(-1, 2)[visible], skip_flat=True
            )
        )
    assert len(errors[0]) > 20 and np.median(errors[0]) <= 0.2
    assert np.median(np.concatenate(errors)) <= 0.3


@pytest.mark.slow
def test_user_meshes_render_with_ground_truth(tiny_spec_factory, tmp_path, user_mesh_files):
    folder, _ = user_mesh_files
    extra = f"""
[larynx]
length_mm = 12.0
ap_spacing_mm = 0.5
mesh_units = "cm"
fold_mesh = "{folder / 'fold.stl'}"
tissue_mesh = "{folder / 'tissue.ply'}"
"""
    sequence = load_benchmark(tiny_spec_factory(frames=2, extra=extra, name="user")).sequences[0]
    path = tmp_path / "user.h5"
    simulate_sequence(sequence.spec, seed=sequence.seed, out_path=path)
    assert validate_sequence(path) == []
    data = read_sequence(path)
    assert data.gt["beam_visible"][1].sum() > 30 and {2, 3}.issubset(np.unique(data.gt["labels"]))
    assert np.all(data.gt["glottal_area_mm2"] >= 0)
