"""Rig files: round trips in every layout and clear errors naming file and field."""

import json

import h5py
import numpy as np
import pytest
import scipy.io

from vocalgrid.datasets import (
    FileFormatError,
    load_rig,
    read_camera,
    read_hle_camera,
    read_hle_laser,
    read_matlab_calibration,
    read_projector,
    read_rig_json,
    rig_to_dict,
    write_hle_pair,
    write_rig_json,
)
from vocalgrid.toolkit.geometry import ParametricLaserProjector, Rig, hle_rig


def same_beams(a: Rig, b: Rig) -> None:
    for got, want in zip(a.beams(), b.beams()):
        np.testing.assert_allclose(got, want, atol=1e-15, rtol=0)
    np.testing.assert_allclose(a.camera.K, b.camera.K, atol=0)
    assert a.camera.distortion == b.camera.distortion
    assert a.camera.image_size_px == b.camera.image_size_px


def symmetric_rig() -> Rig:
    p = hle_rig().projector
    lpu = ParametricLaserProjector(
        grid_shape=(31, 31), origin_mm=p.origin_mm, R_cam_from_lpu=p.R_cam_from_lpu,
        beam_spacing_rad=0.008, centring="symmetric", mirrored=False,
    )
    return Rig(camera=hle_rig().camera, projector=lpu)


@pytest.mark.parametrize(
    "rig",
    [hle_rig(), symmetric_rig(), Rig(camera=hle_rig().camera, projector=hle_rig().projector.to_beam_lines())],
    ids=["hle", "symmetric-31", "beam-lines"],
)
def test_rig_json_round_trip(tmp_path, rig):
    path = tmp_path / "rig.json"
    write_rig_json(rig, path)
    same_beams(read_rig_json(path), rig)
    data = json.loads(path.read_text())
    assert (
        data["format"] == "vocalgrid.rig" and data["format_version"] == "1.1.0"
    )  # 1.1: camera.model may name other models
    assert data["camera"]["model"] == "opencv5"
    assert data["units"]["length"] == "mm"
    assert {"vocalgrid_version", "command_line", "created_utc"} <= data["provenance"].keys()
    assert not list(tmp_path.glob(".*part"))  # atomic write leaves no temporary file


def test_hle_pair_round_trip_and_layout(tmp_path):
    rig = hle_rig()
    write_hle_pair(rig, tmp_path / "cam.json", tmp_path / "laser.json")
    laser = json.loads((tmp_path / "laser.json").read_text())
    assert set(laser) == {"Rotation", "Translation", "Alpha", "Dimensions"} and laser["Dimensions"] == [
        18,
        18,
    ]
    assert {"Intrinsic", "DistortionCoefficients"} <= set(json.loads((tmp_path / "cam.json").read_text()))
    same_beams(load_rig(camera=tmp_path / "cam.json", laser=tmp_path / "laser.json"), rig)


def test_non_mirrored_rig_is_written_to_hle_exactly(tmp_path):
    p = hle_rig().projector
    rig = Rig(
        camera=hle_rig().camera,
        projector=ParametricLaserProjector(
            grid_shape=(18, 18),
            origin_mm=p.origin_mm,
            R_cam_from_lpu=p.R_cam_from_lpu,
            beam_spacing_rad=0.01,
            mirrored=False,
        ),
    )
    write_hle_pair(rig, tmp_path / "c.json", tmp_path / "l.json")
    back = load_rig(camera=tmp_path / "c.json", laser=tmp_path / "l.json")
    np.testing.assert_allclose(back.beams()[1], rig.beams()[1], atol=1e-15)


def test_rigs_without_an_hle_form_are_refused_before_writing(tmp_path):
    with pytest.raises(ValueError, match="symmetric"):
        write_hle_pair(symmetric_rig(), tmp_path / "c.json", tmp_path / "l.json")
    with pytest.raises(ValueError, match="beam lines"):
        write_hle_pair(
            Rig(camera=hle_rig().camera, projector=hle_rig().projector.to_beam_lines()),
            tmp_path / "c.json",
            tmp_path / "l.json",
        )
    assert not list(tmp_path.iterdir())


def test_hle_camera_without_image_size_defaults_to_256_by_512(tmp_path):
    path = tmp_path / "camera_calibration.json"
    path.write_text(
        json.dumps(
            {
                "Intrinsic": hle_rig().camera.K.tolist(),
                "DistortionCoefficients": [-0.39, 0.92, -0.009, -0.003, 0.0],
            }
        )
    )
    assert read_hle_camera(path).image_size_px == (256, 512)
    assert read_hle_camera(path, image_size_px=(320, 640)).image_size_px == (320, 640)


def test_matlab_v5_structs(tmp_path):
    rig = hle_rig()
    p = rig.projector
    path = tmp_path / "calib.mat"
    scipy.io.savemat(
        path,
        {
            "cam": {"A": rig.camera.K, "kc": np.array(rig.camera.distortion)[:, None]},
            "lsr": {
                "R": p.R_cam_from_lpu,
                "t": p.origin_mm[:, None],
                "alpha": p.beam_spacing_rad,
                "Lambda": 405.0,
                "lsrArrayDims": [18, 18],
            },
        },
    )
    structs = read_matlab_calibration(path)
    assert set(structs) == {"cam", "lsr"}
    same_beams(load_rig(path), rig)
    same_beams(load_rig(camera=path, laser=path), rig)


def test_matlab_lsr_without_dims_falls_back_to_18_by_18(tmp_path):
    p = hle_rig().projector
    path = tmp_path / "lsr.mat"
    scipy.io.savemat(path, {"lsr": {"R": p.R_cam_from_lpu, "t": p.origin_mm, "alpha": p.beam_spacing_rad}})
    assert read_projector(path).grid_shape == (18, 18)


def test_matlab_v73_structs(tmp_path):
    rig = hle_rig()
    path = tmp_path / "cam73.mat"
    with h5py.File(path, "w") as f:  # MATLAB stores column-major: h5py sees transposes
        cam = f.create_group("cam")
        cam["A"] = rig.camera.K.T
        cam["kc"] = np.array(rig.camera.distortion)[None, :]
    np.testing.assert_allclose(read_camera(path).K, rig.camera.K)


def test_matlab_file_without_the_structs(tmp_path):
    path = tmp_path / "other.mat"
    scipy.io.savemat(path, {"K": np.eye(3)})
    with pytest.raises(FileFormatError, match="neither a 'cam' nor an 'lsr'"):
        read_matlab_calibration(path)
    garbage = tmp_path / "garbage.mat"
    garbage.write_bytes(b"MATLAB? no" * 30)
    with pytest.raises(FileFormatError, match="garbage.mat"):
        read_camera(garbage)


def test_load_rig_presets_and_misuse(tmp_path):
    same_beams(load_rig("hle"), hle_rig())
    with pytest.raises(ValueError, match="preset"):
        load_rig("no-such-rig")
    with pytest.raises(ValueError, match="not both"):
        load_rig("hle", camera="c.json", laser="l.json")
    with pytest.raises(ValueError, match="both a camera file and a laser file"):
        load_rig(camera="c.json")
    write_hle_pair(hle_rig(), tmp_path / "c.json", tmp_path / "l.json")
    with pytest.raises(FileFormatError, match="HLE file"):
        load_rig(tmp_path / "l.json")


# ----------------------------------------------------------------------------------------- error messages


def hle_laser_dict():
    p = hle_rig().projector
    return {
        "Rotation": p.R_cam_from_lpu.tolist(),
        "Translation": p.origin_mm.tolist(),
        "Alpha": p.beam_spacing_rad,
        "Dimensions": [18, 18],
    }


def hle_camera_dict():
    return {
        "Intrinsic": hle_rig().camera.K.tolist(),
        "DistortionCoefficients": list(hle_rig().camera.distortion),
    }


@pytest.mark.parametrize(
    "change, field, message",
    [
        (lambda d: d.pop("Rotation"), "Rotation", "missing"),
        (lambda d: d.update(Rotation=[[1, 0, 0], [0, 1, 0]]), "Rotation", "shape"),
        (lambda d: d.update(Rotation=[[1, 0, 0], [0, 1, 0], [0, 0, 1.1]]), "Rotation", "orthonormal"),
        (lambda d: d.update(Rotation=[[1, 0, 0], [0, 1, 0], [0, 0, -1]]), "Rotation", "reflection"),
        (lambda d: d.update(Translation=[0, "a", 0]), "Translation", "numbers"),
        (lambda d: d.update(Alpha=-0.01), "Alpha", "positive"),
        (lambda d: d.update(Alpha=True), "Alpha", "not true/false"),
        (lambda d: d.update(Dimensions=[18]), "Dimensions", "two positive integers"),
        (lambda d: d.update(Dimensions=[18, 17.5]), "Dimensions", "two positive integers"),
    ],
)
def test_hle_laser_errors_name_file_and_field(tmp_path, change, field, message):
    data = hle_laser_dict()
    change(data)
    path = tmp_path / "laser_calibration.json"
    path.write_text(json.dumps(data))
    with pytest.raises(FileFormatError, match=message) as info:
        read_hle_laser(path)
    assert info.value.field == field and info.value.path == path
    assert str(path) in str(info.value) and field in str(info.value)


def test_nan_in_a_calibration_is_refused(tmp_path):
    path = tmp_path / "laser.json"
    path.write_text(json.dumps(hle_laser_dict()).replace("0.9763344428320264", "NaN"))
    with pytest.raises(FileFormatError, match="not a number JSON allows"):
        read_hle_laser(path)


@pytest.mark.parametrize(
    "change, field, message",
    [
        (lambda d: d.update(Intrinsic=[[-600, 0, 128], [0, 600, 256], [0, 0, 1]]), "Intrinsic", "positive"),
        (lambda d: d.update(Intrinsic=[[600, 0, 128], [0, 600, 256]]), "Intrinsic", "shape"),
        (lambda d: d.update(DistortionCoefficients=[0.1, 0.2]), "DistortionCoefficients", "4 or 5"),
        (lambda d: d.pop("DistortionCoefficients"), "DistortionCoefficients", "missing"),
    ],
)
def test_hle_camera_errors_name_file_and_field(tmp_path, change, field, message):
    data = hle_camera_dict()
    change(data)
    path = tmp_path / "camera_calibration.json"
    path.write_text(json.dumps(data))
    with pytest.raises(FileFormatError, match=message) as info:
        read_hle_camera(path)
    assert info.value.field == field


@pytest.mark.parametrize(
    "change, field, message",
    [
        (lambda d: d.update(format_version="2.0.0"), "format_version", "not supported"),
        (lambda d: d.update(format_version=1), "format_version", "string"),
        (lambda d: d.update(format="something.else"), "format", "expected"),
        (lambda d: d["camera"].pop("K"), "camera.K", "missing"),
        (lambda d: d["camera"].update(image_size_px=[256]), "camera.image_size_px", "shape"),
        (lambda d: d["projector"].update(model="spline"), "projector.model", "one of"),
        (lambda d: d["projector"].update(centring="middle"), "projector.centring", "one of"),
        (lambda d: d["projector"].update(mirrored="yes"), "projector.mirrored", "true or false"),
        (lambda d: d["units"].update(length="cm"), "units.length", "'mm'"),
    ],
)
def test_rig_json_errors_name_file_and_field(tmp_path, change, field, message):
    data = rig_to_dict(hle_rig())
    change(data)
    path = tmp_path / "rig.json"
    path.write_text(json.dumps(data))
    with pytest.raises(FileFormatError, match=message) as info:
        read_rig_json(path)
    assert info.value.field == field


def test_minor_versions_are_read(tmp_path):
    data = rig_to_dict(hle_rig()) | {"format_version": "1.7.2", "future_key": {"anything": 1}}
    path = tmp_path / "rig.json"
    path.write_text(json.dumps(data))
    same_beams(read_rig_json(path), hle_rig())


@pytest.mark.parametrize(
    "content, message",
    [
        (b"\x89PNG\r\n\x1a\n\x00\x00", "not JSON"),
        (b"{'single': 'quotes'}", "not JSON"),
        (b"[1, 2, 3]", "JSON object"),
        (b"", "not JSON"),
    ],
)
def test_not_json_at_all(tmp_path, content, message):
    path = tmp_path / "laser_calibration.json"
    path.write_bytes(content)
    with pytest.raises(FileFormatError, match=message) as info:
        read_hle_laser(path)
    assert info.value.path == path


def test_missing_file_and_folder(tmp_path):
    with pytest.raises(FileFormatError, match="no such file"):
        read_rig_json(tmp_path / "absent.json")
    with pytest.raises(FileFormatError, match="folder"):
        read_rig_json(tmp_path)
