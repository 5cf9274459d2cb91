"""surfaces.h5, measurement CSV, meshes, HLE labels and pictures of a reconstruction of synthetic folds."""

import csv
import json

import numpy as np
import pytest
from vocalgrid.datasets import FileFormatError
from vocalgrid.datasets.surfaces import (
    load_inputs,
    read_surfaces,
    write_measurements_csv,
    write_meshes,
    write_surfaces,
)
from vocalgrid.toolkit.geometry import hle_rig
from vocalgrid.toolkit.reconstruction import FitOptions, default_points_of_interest, fit_sequence, measure
from vocalgrid.toolkit.reconstruction.synthetic import synthetic_folds


@pytest.fixture(scope="module")
def reconstruction():
    camera = hle_rig().camera
    data = synthetic_folds(camera, n_frames=16, rng=7)
    points = data.points_xyz_mm.copy()
    points[4] = np.nan  # a frame without dots: kept in place, marked
    rec = fit_sequence(points, camera, fps=4000.0, midline_uv_px=data.midline_uv_px)
    folds = {n: rec.vertices_vf_mm(n) for n in rec.folds}
    return rec, points, measure(folds, default_points_of_interest(rec), 4000.0)


def test_surfaces_file_round_trip_keeps_every_frame(tmp_path, reconstruction):
    rec, points, _ = reconstruction
    path = write_surfaces(tmp_path / "surfaces.h5", rec, beam_xyz_mm=points.reshape(16, -1, 1, 3), fps=4000.0, options=FitOptions())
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
    ply = write_meshes(tmp_path, rec, [5], kind="ply")[0]
    assert ply.read_text().startswith("ply\n")


def test_reconstruction_inputs_from_an_hle_labels_file(tmp_path):
    """An HLE JSON as the source: dots in our beam indexing (Offset added), midline and glottis from it."""
    from vocalgrid.toolkit.geometry import ParametricLaserProjector, Rig

    hle = hle_rig()
    rig = Rig(camera=hle.camera, projector=ParametricLaserProjector(
        grid_shape=(5, 6), origin_mm=hle.projector.origin_mm, R_cam_from_lpu=hle.projector.R_cam_from_lpu, beam_spacing_rad=0.02))
    points = np.full((2, 3, 4, 2), np.nan)
    points[0, 1, 2] = [10.0, 20.0]
    document = {
        "2DPoints": np.where(np.isnan(points), None, points).tolist(), "Offset": [2, 1],
        "GlottalMidline": [[[100, 200], [101, 300]]] * 2, "GlottalSegmentation": [[[100, 200], [104, 250], [101, 300]]] * 2,
    }
    path = tmp_path / "labels.json"
    path.write_text(json.dumps(document))
    inputs = load_inputs(path, labels=None, rig=rig)
    uv = inputs["beam_uv_px"]
    assert uv.shape == (2, 5, 6, 2)
    np.testing.assert_array_equal(uv[0, 3, 3], [10.0, 20.0])
    assert np.isfinite(uv).sum() == 2
    assert inputs["midline_uv_px"].shape == (2, 2, 2) and inputs["glottis_mask"].shape == (2, 512, 256)
    assert inputs["glottis_mask"][0].any()
    with pytest.raises(ValueError, match="calibration"):
        load_inputs(path, labels=None, rig=None)
    path.write_text(json.dumps({"Offset": [0, 0]}))
    with pytest.raises(FileFormatError, match="2DPoints"):
        load_inputs(path, labels=None, rig=rig)


@pytest.mark.slow
def test_pictures_are_non_empty_images_of_the_right_size(tmp_path, reconstruction):
    import cv2
    from PIL import Image
    from vocalgrid.datasets.surface_pictures import RENDER_SIZE_PX, write_pictures

    rec, _, measurements = reconstruction
    written = write_pictures(tmp_path, rec, measurements, render_frames=[2, 4], fps=4000.0, max_cycle_frames=3)
    names = sorted(p.name for p in written)
    assert names == ["cycle.gif", "measurements.png", "render_00002.png"]  # frame 4 is not fitted
    image = cv2.imread(str(tmp_path / "render_00002.png"))
    assert image.shape == (RENDER_SIZE_PX[1], RENDER_SIZE_PX[0], 3)
    assert image.std() > 5  # not a blank picture
    gif = Image.open(tmp_path / "cycle.gif")
    assert gif.size == RENDER_SIZE_PX and gif.n_frames == 3
    plot = cv2.imread(str(tmp_path / "measurements.png"))
    assert plot.shape == (900, 900, 3) and plot.std() > 5
