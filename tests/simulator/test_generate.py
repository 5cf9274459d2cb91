"""Simulated sequences: ground truth consistent with itself and with the rendered pixels, determinism,
the benchmark runner (skip, resume, process pool, Dask)."""

import dataclasses
import os
import time

import numpy as np
import pytest

from sim_helpers import QUIET, centroid_errors, numpy_ray_hits_triangles
from vocalgrid.datasets import SequenceFile, read_sequence, validate_sequence
from vocalgrid.simulator.anatomy import Mesh, build_larynx
from vocalgrid.simulator.generate import simulate_benchmark, simulate_sequence
from vocalgrid.simulator.motion import KinematicModel
from vocalgrid.simulator.pose import cam_from_larynx
from vocalgrid.simulator.scene import AppearanceParams, LarynxScene, LaserParams
from vocalgrid.simulator.spec import load_benchmark

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def tiny_sequence(tmp_path_factory, tiny_spec_factory):
    benchmark = load_benchmark(tiny_spec_factory(frames=3))
    sequence = benchmark.sequences[0]
    path = tmp_path_factory.mktemp("seq") / "tiny.h5"
    result = simulate_sequence(sequence.spec, seed=sequence.seed, out_path=path)
    return sequence, path, result


def test_file_is_valid_and_complete(tiny_sequence):
    sequence, path, result = tiny_sequence
    assert validate_sequence(path) == []
    data = read_sequence(path)
    assert data.frames.shape == (3, 128, 96) and data.frames.dtype == np.uint8
    assert (
        data.fps == 4000.0
        and data.provenance["seed"] == sequence.seed
        and "exposure_scale" in data.provenance
    )
    assert set(data.gt["surface/left/vertices"].shape[::2]) == {3}
    assert result.n_frames == 3 and result.seconds["render"] > 0
    visible = data.gt["beam_visible"]
    assert visible.sum(axis=(1, 2)).min() > 40  # the crop holds ~ 90 dots at 50 mm
    assert np.all(np.isin(data.gt["beam_label"][visible], [2, 3, 4]))  # seen dots lie on folds or tissue
    labels = np.unique(data.gt["labels"])
    assert {2, 3}.issubset(labels)


def test_beam_hits_lie_on_their_beams_and_project_to_their_pixels(tiny_sequence):
    _, path, _ = tiny_sequence
    with SequenceFile(path) as seq:
        rig = seq.rig
        origins, directions = rig.beams()
        xyz = seq.truth("beam_xyz_mm").reshape(3, -1, 3)
        uv = seq.truth("beam_uv_px").reshape(3, -1, 2)
        visible = seq.truth("beam_visible").reshape(3, -1)
    for f in range(3):
        hit = np.all(np.isfinite(xyz[f]), axis=-1)
        offset = xyz[f][hit] - origins[hit]
        np.testing.assert_allclose(np.linalg.norm(np.cross(offset, directions[hit]), axis=-1), 0.0, atol=1e-9)
        np.testing.assert_allclose(rig.camera.project(xyz[f][visible[f]]), uv[f][visible[f]], atol=1e-9)
        assert np.all(np.isnan(uv[f][~visible[f]]))


def test_beam_hits_agree_with_an_independent_ray_cast(tiny_sequence):
    """Rebuild frame 1's meshes from the spec and intersect the beams with numpy (Möller–Trumbore)."""
    sequence, path, _ = tiny_sequence
    spec = sequence.spec
    rig = spec.rig.build()
    larynx = build_larynx(spec.larynx)
    model = KinematicModel(spec.motion)
    pose = cam_from_larynx(rig, spec.camera, np.array([0.0, 0.5 * larynx.params.length_mm, 0.0]))
    t = spec.motion.frame_times_s(3)[1]
    meshes = [
        (larynx.left_fold, True),
        (larynx.right_fold, True),
        (larynx.tissue, False),
        (larynx.trachea, False),
    ]
    vertices = np.concatenate(
        [pose.apply(model.deform(m, t).vertices_mm if moving else m.vertices_mm) for m, moving in meshes]
    )
    offsets = np.cumsum([0] + [len(m.vertices_mm) for m, _ in meshes])[:-1]
    faces = np.concatenate([m.faces + o for (m, _), o in zip(meshes, offsets)])
    origins, directions = rig.beams()
    with SequenceFile(path) as seq:
        xyz = seq.truth("beam_xyz_mm", 1).reshape(-1, 3)
        visible = seq.truth("beam_visible", 1).ravel()
    pick = np.flatnonzero(visible)[::7]
    distance = numpy_ray_hits_triangles(origins[pick], directions[pick], vertices, faces)
    np.testing.assert_allclose(np.linalg.norm(xyz[pick] - origins[pick], axis=-1), distance, atol=2e-3)


def test_rendered_dot_centroids_match_the_ground_truth(tiny_spec_factory, tmp_path):
    """Intensity centroids of the dots in a noise-free, speckle-free render vs gt/beam_uv_px."""
    sequence = load_benchmark(tiny_spec_factory(frames=1, extra=QUIET)).sequences[0]
    path = tmp_path / "quiet.h5"
    simulate_sequence(sequence.spec, seed=1, out_path=path)
    data = read_sequence(path)
    frame = data.frames[0].astype(float)
    uv = data.gt["beam_uv_px"][0].reshape(-1, 2)
    labels = data.gt["beam_label"][0].ravel()
    visible = data.gt["beam_visible"][0].ravel() & np.isin(labels, [2, 3])
    errors = centroid_errors(frame, uv[visible])
    assert len(errors) > 30
    assert np.median(errors) <= 0.2


def test_occluded_beams_are_not_visible(tmp_path):
    """A plate between the camera and a lit plane hides some dots; the beams themselves pass beside it."""
    from sim_helpers import cropped_hle_rig

    rig = cropped_hle_rig()

    def quad(name, kind, corners):
        return Mesh(
            name=name,
            kind=kind,
            vertices_mm=np.array(corners, float),
            faces=np.array([[0, 1, 2], [0, 2, 3]], np.int32),
        )

    wall = quad("larynx_wall", "tissue", [[-40, -40, 60], [-40, 40, 60], [40, 40, 60], [40, -40, 60]])
    plate = quad("left_fold", "left_fold", [[1.5, -1.5, 20], [1.5, 1.5, 20], [3.5, 1.5, 20], [3.5, -1.5, 20]])
    scene = LarynxScene(
        rig,
        [wall, plate],
        appearance=AppearanceParams(),
        laser=LaserParams(),
        beam_powers=np.ones(324),
        spp=1,
    )
    truth = scene.beam_truth()
    origins, directions = rig.beams()
    on_wall = truth.label == 4
    # analytic: the camera ray to each wall hit crosses z = 20 at hit·(20/60); inside the plate → occluded
    crossing = truth.xyz_mm[:, :2] * (20.0 / 60.0)
    behind_plate = on_wall & (crossing[:, 0] > 1.5) & (crossing[:, 0] < 3.5) & (np.abs(crossing[:, 1]) < 1.5)
    assert behind_plate.sum() >= 3
    assert not truth.unoccluded[behind_plate].any()
    assert truth.unoccluded[on_wall & ~behind_plate].all()
    assert on_wall.sum() == 324  # the plate sits beside the beams (1.5 mm right of the rightmost at z = 20)


def test_same_seed_same_bytes_other_seed_other_noise(tiny_spec_factory, tmp_path):
    sequence = load_benchmark(tiny_spec_factory(frames=2)).sequences[0]
    a = simulate_sequence(sequence.spec, seed=11, out_path=tmp_path / "a.h5").path
    b = simulate_sequence(sequence.spec, seed=11, out_path=tmp_path / "b.h5").path
    c = simulate_sequence(sequence.spec, seed=12, out_path=tmp_path / "c.h5").path
    A, B, C = (read_sequence(p) for p in (a, b, c))
    np.testing.assert_array_equal(A.frames, B.frames)
    for name in ("beam_uv_px", "labels", "depth_mm", "surface/left/vertices"):
        np.testing.assert_array_equal(A.gt[name], B.gt[name])
    assert not np.array_equal(A.frames, C.frames)


def test_benchmark_runner_skips_finished_files_and_cleans_stale_parts(tiny_spec_factory, tmp_path):
    spec = tiny_spec_factory(frames=1, extra='[sweep]\n"camera.distance_mm" = [48.0, 52.0]\n', name="pair")
    benchmark = load_benchmark(spec)
    assert [s.name for s in benchmark.sequences] == ["pair-000-distance_mm48", "pair-001-distance_mm52"]
    legacy = tmp_path / ".pair-000-distance_mm48.h5.999.part"  # a temporary of an older vocalgrid, long stale
    legacy.write_bytes(b"half")
    os.utime(legacy, (time.time() - 2 * 3600, time.time() - 2 * 3600))
    staged = tmp_path / ".vocalgrid-tmp-host-999999999-abc"  # a killed writer's staging folder, a day old
    staged.mkdir()
    (staged / "pair-000-distance_mm48.h5").write_bytes(b"half")
    os.utime(staged / "pair-000-distance_mm48.h5", (time.time() - 2 * 86400,) * 2)
    os.utime(staged, (time.time() - 2 * 86400,) * 2)
    done = simulate_benchmark(benchmark, tmp_path)
    assert [r.skipped for r in done] == [False, False]
    assert not legacy.exists() and not staged.exists()
    again = simulate_benchmark(benchmark, tmp_path)
    assert [r.skipped for r in again] == [True, True]
    first, second = (read_sequence(r.path) for r in done)
    assert first.provenance["swept"] == {"camera.distance_mm": 48.0}
    assert not np.array_equal(first.gt["depth_mm"], second.gt["depth_mm"])


def test_process_pool_matches_in_process_rendering(tiny_spec_factory, tmp_path):
    spec = tiny_spec_factory(frames=1, extra='[sweep]\n"camera.distance_mm" = [48.0, 52.0]\n', name="pool")
    benchmark = load_benchmark(spec)
    serial = simulate_benchmark(benchmark, tmp_path / "serial")
    pooled = simulate_benchmark(benchmark, tmp_path / "pool", workers=2)
    by_name = {r.path.name: r.path for r in pooled}
    for result in serial:
        np.testing.assert_array_equal(
            read_sequence(result.path).frames, read_sequence(by_name[result.path.name]).frames
        )


def test_dask_local_cluster_runs_the_same_tasks(tiny_spec_factory, tmp_path):
    distributed = pytest.importorskip("distributed")
    benchmark = load_benchmark(tiny_spec_factory(frames=1, name="dask"))
    with distributed.LocalCluster(
        n_workers=1, threads_per_worker=1, processes=True, dashboard_address=None
    ) as cluster:
        results = simulate_benchmark(benchmark, tmp_path, scheduler=cluster.scheduler_address)
    assert len(results) == 1 and validate_sequence(results[0].path) == []
    local = simulate_sequence(
        benchmark.sequences[0].spec, seed=benchmark.sequences[0].seed, out_path=tmp_path / "local.h5"
    )
    np.testing.assert_array_equal(read_sequence(results[0].path).frames, read_sequence(local.path).frames)


def test_unknown_sequence_selection_is_an_error(tiny_spec_factory, tmp_path):
    with pytest.raises(ValueError, match="no sequence"):
        simulate_benchmark(load_benchmark(tiny_spec_factory(frames=1)), tmp_path, only=["nope"])


def test_shipped_specs_load_with_their_sequence_counts():
    table1 = load_benchmark("table1-silicone")
    assert len(table1.sequences) == 21
    assert table1.sequences[0].spec.rig.build().grid_shape == (31, 31)
    angles = sorted({round(np.degrees(s.spec.camera.viewing_angle_rad)) for s in table1.sequences})
    assert angles == [-15, -10, -5, 0, 5, 10, 15]
    assert sorted({s.spec.camera.distance_mm for s in table1.sequences}) == [50.0, 65.0, 80.0]
    invivo = load_benchmark("invivo-hle", frames=7)
    assert invivo.sequences[0].spec.rig.build().grid_shape == (18, 18)
    assert all(s.spec.video.frames == 7 for s in invivo.sequences)
    assert len({s.seed for s in invivo.sequences}) == len(invivo.sequences)
    assert dataclasses.replace(invivo.sequences[0].spec.appearance) == invivo.sequences[0].spec.appearance


@pytest.mark.parametrize("winding, label", [([0, 1, 2, 3], 1), ([3, 2, 1, 0], 4)])
def test_trachea_is_glottis_only_seen_from_inside(winding, label):
    """Its normals face the lumen: a trachea wall facing the camera is seen through the glottis (label 1);
    seen from behind (its outer side, past the larynx wall at oblique views) it is other tissue (4)."""
    from sim_helpers import cropped_hle_rig

    rig = cropped_hle_rig()
    corners = np.array([[-40, -40, 60], [-40, 40, 60], [40, 40, 60], [40, -40, 60]], float)[winding]
    wall = Mesh(
        name="trachea", kind="trachea", vertices_mm=corners, faces=np.array([[0, 1, 2], [0, 2, 3]], np.int32)
    )
    scene = LarynxScene(
        rig, [wall], appearance=AppearanceParams(), laser=LaserParams(), beam_powers=np.ones(324), spp=1
    )
    pixels = scene.pixel_truth()
    assert np.all(pixels.labels == label)
    np.testing.assert_allclose(pixels.depth_mm, 60.0, atol=1e-3)
    assert np.all(scene.beam_truth().label == label)
