"""Bad input files: each is refused with one line naming the file and the field, exit status 2 (never a
traceback), and `dataset validate` goes on past a broken file."""

from __future__ import annotations

import json
import shutil
import warnings

import h5py
import numpy as np
import pytest
from robust_helpers import damage_global_heap, make_sequence, one_line_error, write_rig
from vocalgrid.datasets import (
    FileFormatError,
    SequenceFile,
    load_rig,
    read_sequence,
    validate_sequence,
    write_hle_pair,
)
from vocalgrid.datasets.labels import read_labels, write_labels
from vocalgrid.toolkit.geometry import Camera, ParametricLaserProjector, hle_rig
from vocalgrid.toolkit.segmentation import GlottisSegmentation
from vocalgrid.toolkit.tracking import Tracks

# ----------------------------------------------------------------------------------- 1: fps of the wrong kind


@pytest.mark.parametrize("fps", ["4000", b"fast", np.array([4000.0, 1.0]), True, -5.0, np.nan])
def test_a_sequence_fps_that_is_not_one_positive_number_is_a_file_format_error(tmp_path, fps):
    path = make_sequence(tmp_path / "clip.h5")
    with h5py.File(path, "a") as f:
        f["frames"].attrs["fps"] = fps
    with pytest.raises(FileFormatError) as caught:
        SequenceFile(path)
    assert caught.value.path == path and caught.value.field == "frames.attrs.fps"
    assert "positive frame rate" in str(caught.value)
    assert validate_sequence(path) == [str(caught.value)]


def test_dataset_validate_names_a_string_fps_and_exits_1(tmp_path, cli):
    path = make_sequence(tmp_path / "clip.h5")
    with h5py.File(path, "a") as f:
        f["frames"].attrs["fps"] = "4000 Hz"
    status, out, err = cli("dataset", "validate", path)
    assert status == 1 and err == ""
    assert f"PROBLEM  {path}: field 'frames.attrs.fps'" in out and "'4000 Hz'" in out


def test_other_header_attributes_of_the_wrong_kind_are_file_format_errors(tmp_path):
    for name, value, field in (("format", np.arange(3), "format"), ("format_version", 1, "format_version"),
                               ("provenance", "{not json", "provenance")):
        path = make_sequence(tmp_path / f"{name}.h5")
        with h5py.File(path, "a") as f:
            f.attrs[name] = value
        with pytest.raises(FileFormatError) as caught:
            read_sequence(path)
        assert caught.value.field == field and caught.value.path == path
    path = make_sequence(tmp_path / "rig.h5")
    with h5py.File(path, "a") as f:
        f["rig"].attrs["json"] = 17
    with pytest.raises(FileFormatError, match="field 'rig'"):
        SequenceFile(path)


# ----------------------------------------------------------------------------------- 2: damaged HDF5 metadata


def test_damaged_sequence_metadata_is_a_file_format_error_naming_the_file(tmp_path):
    path = damage_global_heap(make_sequence(tmp_path / "clip.h5"))
    with h5py.File(path, "r") as f, pytest.raises(OSError, match="global heap"):
        f.attrs["format"]  # what used to escape as a traceback
    with pytest.raises(FileFormatError) as caught:
        SequenceFile(path)
    assert caught.value.path == path
    assert "damaged" in str(caught.value) and "bad global heap collection signature" in str(caught.value)
    assert validate_sequence(path) == [str(caught.value)]


def test_dataset_validate_goes_on_after_a_damaged_file(tmp_path, cli):
    make_sequence(tmp_path / "a-good.h5")
    damage_global_heap(make_sequence(tmp_path / "b-damaged.h5"))
    make_sequence(tmp_path / "c-good.h5")
    status, out, err = cli("dataset", "validate", tmp_path)
    assert status == 1 and "Traceback" not in err
    assert f"ok       {tmp_path / 'a-good.h5'}" in out and f"ok       {tmp_path / 'c-good.h5'}" in out
    assert f"PROBLEM  {tmp_path / 'b-damaged.h5'}: cannot be read: the file is damaged" in out
    assert "2 of 3 file(s) valid" in out


def test_commands_that_read_a_damaged_sequence_print_one_line_and_exit_2(tmp_path, cli):
    path = damage_global_heap(make_sequence(tmp_path / "clip.h5", truth=True))
    status, _, err = cli("dataset", "preview", path, "--out", tmp_path / "p.png")
    assert status == 2
    one_line_error(err, str(path), "damaged")
    assert not (tmp_path / "p.png").exists()
    status, _out, err = cli("export", "hle", path, "--out", tmp_path / "hle-out")
    assert status == 2
    one_line_error(err, str(path), "damaged")


def _labels(rig):
    nx, ny = rig.grid_shape
    height, width = rig.camera.image_shape
    f = 2
    tracks = Tracks(
        uv_px=np.full((f, nx, ny, 2), np.nan),
        xyz_mm=np.full((f, nx, ny, 3), np.nan),
        valid=np.zeros((f, nx, ny), bool),
        residual_px=np.full((f, nx, ny), np.nan),
        gap_mm=np.full((f, nx, ny), np.nan),
        start_frame=0,
    )
    segmentation = GlottisSegmentation(
        masks=np.zeros((f, height, width), bool),
        roi_mask=np.ones((height, width), bool),
        area_px=np.zeros(f),
        midline_px=np.full((f, 2, 2), np.nan),
        closed_frame=0,
        threshold=10.0,
    )
    return tracks, segmentation


def test_labels_reader_turns_damage_and_odd_attributes_into_file_format_errors(tmp_path):
    rig = hle_rig()
    tracks, segmentation = _labels(rig)
    path = write_labels(
        tmp_path / "labels.h5", rig=rig, tracks=tracks, segmentation=segmentation, method="ours", fps=4000.0
    )
    assert read_labels(path).fps == 4000.0
    for name, value in (
        ("fps", "fast"),
        ("start_frame", "zero"),
        ("provenance", "{"),
        ("format", np.arange(2)),
    ):
        broken = tmp_path / f"{name}.h5"
        shutil.copy(path, broken)
        with h5py.File(broken, "a") as f:
            f.attrs[name] = value
        with pytest.raises(FileFormatError) as caught:
            read_labels(broken)
        assert caught.value.path == broken and caught.value.field == name
    damaged = tmp_path / "damaged.h5"
    shutil.copy(path, damaged)
    damage_global_heap(damaged)
    with pytest.raises(FileFormatError, match="damaged") as caught:
        read_labels(damaged)
    assert caught.value.path == damaged


# -------------------------------------------------------------------------------- 6 and 11: absurd rig values


ABSURD = {
    "image 100000²": (
        lambda d: d["camera"].__setitem__("image_size_px", [100000, 100000]),
        "camera.image_size_px",
        "1 … 16384 px",
    ),
    "fx 1e308": (
        lambda d: d["camera"]["K"][0].__setitem__(0, 1e308),
        "camera.K",
        "fx_px = 1e+308 px is outside the sane range 1 … 1e+06 px",
    ),
    "fy 1e-3": (lambda d: d["camera"]["K"][1].__setitem__(1, 1e-3), "camera.K", "fy_px"),
    "cx 1e9": (lambda d: d["camera"]["K"][0].__setitem__(2, 1e9), "camera.K", "cx_px"),
    "k1 1e6": (
        lambda d: d["camera"]["distortion"].__setitem__(0, 1e6),
        "camera.distortion",
        "k1 = 1e+06 is outside the sane range −100 … 100",
    ),
    "p2 5": (lambda d: d["camera"]["distortion"].__setitem__(3, 5.0), "camera.distortion", "p2"),
    "k3 1e9": (lambda d: d["camera"]["distortion"].__setitem__(4, 1e9), "camera.distortion", "k3"),
    "grid 100000²": (
        lambda d: d["projector"].__setitem__("grid_shape", [100000, 100000]),
        "projector.grid_shape",
        "1 … 1000 beams",
    ),
    "origin 1e12 mm": (
        lambda d: d["projector"].__setitem__("origin_mm", [1e12, 0.0, 0.0]),
        "projector",
        "outside the sane range",
    ),
}


@pytest.mark.parametrize("case", sorted(ABSURD))
def test_absurd_rig_values_are_refused_at_load_naming_field_and_range(tmp_path, case):
    change, field, text = ABSURD[case]
    path = write_rig(tmp_path / "rig.json", change)
    with pytest.raises(FileFormatError) as caught:
        load_rig(path)
    assert caught.value.path == path and caught.value.field == field
    assert text in str(caught.value)


@pytest.mark.parametrize("case", ["image 100000²", "fx 1e308", "k1 1e6"])
def test_rig_show_refuses_absurd_values_in_one_line_without_nan_tables(tmp_path, cli, case):
    change, field, text = ABSURD[case]
    path = write_rig(tmp_path / "rig.json", change)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the old failure: RuntimeWarning: overflow, then tables of NaN
        status, out, err = cli("rig", "show", "--rig", path)
    assert status == 2 and out == "" and "nan" not in out
    one_line_error(err, str(path), f"field '{field}'", text)


def test_hle_camera_files_and_image_size_option_get_the_same_ranges(tmp_path, cli):
    camera, laser = tmp_path / "camera_calibration.json", tmp_path / "laser_calibration.json"
    write_hle_pair(hle_rig(), camera, laser)
    document = json.loads(camera.read_text())
    document["DistortionCoefficients"][0] = 1e6
    camera.write_text(json.dumps(document))
    status, _, err = cli("rig", "show", "--camera", camera, "--laser", laser)
    assert status == 2
    one_line_error(err, str(camera), "field 'DistortionCoefficients'", "sane range")
    document["DistortionCoefficients"][0] = -0.3
    document["ImageSize"] = [100000, 100000]
    camera.write_text(json.dumps(document))
    status, _, err = cli("rig", "show", "--camera", camera, "--laser", laser)
    assert status == 2
    one_line_error(err, str(camera), "field 'ImageSize'", "16384")
    del document["ImageSize"]
    camera.write_text(json.dumps(document))
    with pytest.raises(SystemExit) as caught:  # argparse: usage + one error line, status 2
        cli("rig", "show", "--camera", camera, "--laser", laser, "--image-size", "100000x100000")
    assert caught.value.code == 2


def test_the_toolkit_objects_refuse_absurd_sizes_themselves():
    with pytest.raises(ValueError, match="width_px = 100000 px is outside the sane range 1 … 16384 px"):
        Camera(fx_px=600.0, fy_px=600.0, cx_px=128.0, cy_px=256.0, width_px=100000, height_px=512)
    with pytest.raises(ValueError, match="k1"):
        Camera(fx_px=600.0, fy_px=600.0, cx_px=128.0, cy_px=256.0, distortion=(1e6, 0, 0, 0, 0))
    p = hle_rig().projector
    with pytest.raises(ValueError, match="grid_shape"):
        ParametricLaserProjector(
            grid_shape=(5000, 5000),
            origin_mm=p.origin_mm,
            R_cam_from_lpu=p.R_cam_from_lpu,
            beam_spacing_rad=1e-4,
            centring="hle",
            mirrored=True,
        )


def test_a_sequence_of_an_absurd_frame_count_is_refused_before_anything_is_written(tmp_path):
    from vocalgrid.datasets import SequenceWriter

    with pytest.raises(ValueError, match="n_frames = 100000000 is outside the sane range 1 … 1000000"):
        SequenceWriter(tmp_path / "clip.h5", rig=hle_rig(), n_frames=100_000_000, fps=4000.0)
    assert list(tmp_path.iterdir()) == []
