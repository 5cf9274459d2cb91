"""surfaces.h5, measurement CSV, meshes, HLE labels and pictures of a reconstruction of synthetic folds."""

import csv

import numpy as np
import pytest
from vocalgrid.datasets import FileFormatError
from vocalgrid.datasets.surfaces import (
    MESH_KINDS,
    read_surfaces,
    write_measurements_csv,
    write_meshes,
    write_surfaces,
)
from vocalgrid.toolkit.geometry import hle_rig
from vocalgrid.toolkit.reconstruction import FitOptions


def test_surfaces_file_round_trip_keeps_every_frame(tmp_path, reconstruction):
    rec, points, _ = reconstruction
    path = write_surfaces(
        tmp_path / "surfaces.h5",
        rec,
        beam_xyz_mm=points.reshape(16, -1, 1, 3),
        fps=4000.0,
        options=FitOptions(),
    )
    back = read_surfaces(tmp_path)
    assert back.n_frames == 16
    np.testing.assert_array_equal(back.frame_index, np.arange(16))
    assert not back.fitted[4] and back.fitted[[3, 5]].all()
    for name in ("left", "right"):
        assert back.vertices_mm[name].shape == (16, rec.folds[name].model.n_vertices, 3)
        assert np.isnan(back.vertices_mm[name][4]).all()
        np.testing.assert_allclose(back.vertices_mm[name][5], rec.vertices_mm(name)[5], atol=1e-4)
        np.testing.assert_allclose(back.vertices_vf_mm(name)[5], rec.vertices_vf_mm(name)[5], atol=1e-4)
    assert path.name == "surfaces.h5"


def test_read_surfaces_rejects_other_files(tmp_path):
    (tmp_path / "surfaces.h5").write_bytes(b"not hdf5")
    with pytest.raises(FileFormatError):
        read_surfaces(tmp_path)


def test_measurement_csv_has_one_row_per_frame(tmp_path, reconstruction):
    rec, _, measurements = reconstruction
    path = write_measurements_csv(tmp_path / "m.csv", measurements, fps=4000.0, fitted=rec.fitted)
    rows = list(csv.DictReader(path.open()))
    assert [int(r["frame"]) for r in rows] == list(range(16))
    assert rows[4]["fitted"] == "0" and rows[4]["left_ap50_vertical_mm"] == ""
    assert rows[5]["fitted"] == "1" and rows[5]["glottal_area_mm2"] != ""


def test_meshes_are_named_by_frame_number(tmp_path, reconstruction):
    rec, _, _ = reconstruction
    written = write_meshes(tmp_path, rec, [3, 4, 5], kind="obj")
    assert [p.name for p in written] == ["00003.obj", "00005.obj"]
    lines = written[0].read_text().splitlines()
    n_vertices = sum(1 for line in lines if line.startswith("v "))
    assert n_vertices == 2 * rec.folds["left"].model.n_vertices



@pytest.mark.parametrize("kind", MESH_KINDS)
def test_meshes_read_back_with_both_folds_in_every_format(tmp_path, reconstruction, kind):
    import trimesh

    rec, _, _ = reconstruction
    (path,) = write_meshes(tmp_path, rec, [5], kind=kind)
    mesh = trimesh.load(path, force="mesh", process=False)
    left, right = rec.folds["left"].model.faces, rec.folds["right"].model.faces
    vertices = np.concatenate([rec.vertices_mm("left")[5], rec.vertices_mm("right")[5]])
    faces = np.concatenate([left, right + len(rec.vertices_mm("left")[5])])
    assert len(mesh.faces) == len(faces)
    # every triangle where it belongs (STL stores triangles, not shared vertices, so compare corners)
    np.testing.assert_allclose(np.asarray(mesh.triangles), vertices[faces], atol=1e-4)


def test_unknown_mesh_kind_is_refused(tmp_path, reconstruction):
    with pytest.raises(ValueError, match="mesh kind"):
        write_meshes(tmp_path, reconstruction[0], [5], kind="fbx")


def test_confidence_layer_round_trips_and_old_files_have_none(tmp_path, reconstruction):
    from vocalgrid.toolkit.reconstruction import vertex_confidence

    rec, points, _ = reconstruction
    camera = hle_rig().camera
    confidence = vertex_confidence(rec, points, camera)
    write_surfaces(
        tmp_path / "new.h5",
        rec,
        beam_xyz_mm=points.reshape(16, -1, 1, 3),
        fps=4000.0,
        options=FitOptions(),
        confidence=confidence,
    )
    back = read_surfaces(tmp_path / "new.h5")
    for name in ("left", "right"):
        assert back.seen[name].dtype == bool and back.seen[name].shape == (
            16,
            rec.folds[name].model.n_vertices,
        )
        np.testing.assert_allclose(back.dot_distance_mm[name], confidence.dot_distance_mm[name], atol=1e-5)
        assert np.isnan(back.dot_distance_mm[name][4]).all() and not back.seen[name][4].any()
    assert back.dot_spacing_mm == pytest.approx(confidence.dot_spacing_mm)
    write_surfaces(
        tmp_path / "old.h5", rec, beam_xyz_mm=points.reshape(16, -1, 1, 3), fps=4000.0, options=FitOptions()
    )
    old = read_surfaces(tmp_path / "old.h5")
    assert old.seen is None and old.dot_distance_mm is None
