"""Every camera distortion model through the rig file, the camera file and the HLE pair (which refuses what it
cannot hold)."""

import json

import numpy as np
import pytest

from vocalgrid.datasets import (
    FileFormatError,
    load_rig,
    read_camera,
    read_rig_json,
    rig_to_dict,
    write_hle_pair,
    write_rig_json,
)
from vocalgrid.datasets.rig_files import CAMERA_FORMAT, write_camera_json
from vocalgrid.toolkit.geometry import Camera, Plane, Rig, hle_rig, triangulate

#: One camera per model, every coefficient non-zero (a dropped or reordered coefficient changes the numbers).
CAMERAS = {
    "opencv5": hle_rig().camera,
    "opencv8": Camera(fx_px=610.0, fy_px=604.5, cx_px=131.2, cy_px=262.7,
                      distortion=(0.31, -0.07, 1.3e-3, -8e-4, 0.012, 0.72, 0.05, 0.004),
                      distortion_model="opencv8"),
    "fisheye": Camera(fx_px=420.0, fy_px=421.5, cx_px=127.9, cy_px=254.4,
                      distortion=(0.041, -0.012, 0.0035, -0.0007), distortion_model="fisheye"),
}  # fmt: skip


def rig_of(model: str) -> Rig:
    return Rig(camera=CAMERAS[model], projector=hle_rig().projector)


@pytest.mark.parametrize("model", sorted(CAMERAS))
def test_each_model_round_trips_through_the_rig_file_and_triangulates_to_1e9_mm(tmp_path, model):
    rig = rig_of(model)
    path = tmp_path / "rig.json"
    write_rig_json(rig, path)
    data = json.loads(path.read_text())
    assert data["camera"]["model"] == model and len(data["camera"]["distortion"]) == len(
        rig.camera.distortion
    )
    back = read_rig_json(path)
    assert back.camera == rig.camera  # every parameter, the model included, exactly
    # synthetic dots: the beams' hits on a tilted plane, projected through the model, triangulated with the
    # read rig
    plane = Plane(point_mm=np.array([0.0, 0.0, 60.0]), normal=np.array([0.3, -0.2, 1.0]))
    hits = rig.beam_hits(plane)
    xyz = hits.xyz_mm.reshape(-1, 3)
    uv = back.camera.project(xyz)
    seen = back.camera.contains(uv)
    assert seen.sum() > 100
    origins, directions = back.beams()
    result = triangulate(back.camera, uv[seen], origins[seen], directions[seen])
    error = np.linalg.norm(result.xyz_mm - xyz[seen], axis=-1)
    assert result.valid.all()
    assert error.max() <= 1e-9, error.max()
    assert result.residual_px.max() <= 1e-9


def test_a_rig_file_without_a_camera_model_reads_as_opencv5(tmp_path):
    data = rig_to_dict(hle_rig()) | {"format_version": "1.0.0"}
    del data["camera"]["model"]
    path = tmp_path / "old.json"
    path.write_text(json.dumps(data))
    camera = read_rig_json(path).camera
    assert camera.distortion_model == "opencv5" and camera == hle_rig().camera


@pytest.mark.parametrize(
    "change, message",
    [
        (lambda c: c.update(model="kannala"), "one of"),
        (lambda c: c.update(model="fisheye"), r"shape \(4,\)"),  # five numbers for a four-coefficient model
        (lambda c: c.update(model="opencv8"), r"shape \(8,\)"),
        (lambda c: c.update(model="fisheye", distortion=[150.0, 0.0, 0.0, 0.0]), "k1 = 150"),
    ],
)
def test_a_camera_model_that_does_not_fit_its_coefficients_is_refused_by_field(tmp_path, change, message):
    data = rig_to_dict(hle_rig())
    change(data["camera"])
    path = tmp_path / "rig.json"
    path.write_text(json.dumps(data))
    with pytest.raises(FileFormatError, match=message) as info:
        read_rig_json(path)
    assert info.value.field in ("camera.model", "camera.distortion")


@pytest.mark.parametrize("model", ["opencv8", "fisheye"])
def test_the_hle_pair_refuses_models_it_cannot_hold_before_writing(tmp_path, model):
    with pytest.raises(ValueError, match="only OpenCV's 5-coefficient distortion model") as info:
        write_hle_pair(rig_of(model), tmp_path / "cam.json", tmp_path / "laser.json")
    assert model in str(info.value)
    assert not list(tmp_path.iterdir())  # neither file written


def test_the_hle_pair_still_writes_opencv5(tmp_path):
    write_hle_pair(rig_of("opencv5"), tmp_path / "cam.json", tmp_path / "laser.json")
    assert len(json.loads((tmp_path / "cam.json").read_text())["DistortionCoefficients"]) == 5
    assert load_rig(camera=tmp_path / "cam.json", laser=tmp_path / "laser.json").camera == CAMERAS["opencv5"]


@pytest.mark.parametrize("model", sorted(CAMERAS))
def test_a_camera_file_of_any_model_is_read_back(tmp_path, model):
    path = tmp_path / "camera.json"
    write_camera_json(CAMERAS[model], path, extra={"calibration": {"rms_px": 0.1}})
    data = json.loads(path.read_text())
    assert data["format"] == CAMERA_FORMAT and data["camera"]["model"] == model
    assert read_camera(path) == CAMERAS[model]
    with pytest.raises(FileFormatError, match="vocalgrid.rig"):  # a camera alone is not a rig
        load_rig(path)
