"""Camera calibration with each distortion model, and ``model="auto"``'s held-out choice between them, on
generated checkerboard views through a fisheye lens and through a mild opencv5 lens
(toolkit/evaluation/synthetic_boards)."""

import numpy as np
import pytest

from vocalgrid.toolkit.calibration import CalibrationError, calibrate_camera_from_images, refine_jointly
from vocalgrid.toolkit.calibration.intrinsics import AUTO_MARGIN, calibrate_camera, intrinsic_names
from vocalgrid.toolkit.calibration.rig import calibrate_rig, require_lpu_camera
from vocalgrid.toolkit.evaluation.synthetic_boards import (
    ENDOSCOPE_BOARD,
    endoscope_camera,
    wide_angle_checkerboard_views,
)
from vocalgrid.toolkit.geometry import Camera, hle_rig

SIZE = (640, 480)
#: A mild endoscope lens of the classic model: views through it give the richer models nothing to fit.
MILD = Camera(fx_px=420.0, fy_px=420.0, cx_px=322.0, cy_px=237.0, width_px=SIZE[0], height_px=SIZE[1],
              distortion=(-0.12, 0.03, 2e-4, -1e-4, 0.0))  # fmt: skip


@pytest.fixture(scope="module")
def fisheye_views():
    return wide_angle_checkerboard_views(
        12, rng=2, image_size_px=SIZE, model="fisheye", board_fraction=(0.3, 0.5), blur_px=(0.6, 1.0)
    )


@pytest.fixture(scope="module")
def mild_views():
    return wide_angle_checkerboard_views(12, rng=2, image_size_px=SIZE, camera=MILD, blur_px=(0.6, 1.0))


def test_the_generator_takes_a_model_and_keeps_its_default():
    assert endoscope_camera().distortion_model == "opencv5" and endoscope_camera().distortion[
        0
    ] == pytest.approx(-0.30)
    for model in ("opencv8", "fisheye"):
        camera = endoscope_camera(SIZE, model=model)
        assert camera.distortion_model == model and any(camera.distortion)
    with pytest.raises(ValueError, match="model must be one of"):
        endoscope_camera(model="kannala")


@pytest.mark.slow
def test_auto_picks_fisheye_on_fisheye_views(fisheye_views):
    result = calibrate_camera_from_images(
        list(fisheye_views.images), ENDOSCOPE_BOARD, model="auto", workers=2
    )
    choice = result.model_choice
    assert choice is not None and choice.model == "fisheye" and result.camera.distortion_model == "fisheye"
    scores = choice.held_out_rms_px
    assert set(scores) == {"opencv5", "opencv8", "fisheye"}
    assert scores["fisheye"] < (1.0 - AUTO_MARGIN) * scores["opencv5"], (
        scores
    )  # the polynomial cannot follow a 125° lens
    truth = fisheye_views.camera
    assert (
        abs(result.camera.fx_px / truth.fx_px - 1) < 0.005
        and abs(result.camera.fy_px / truth.fy_px - 1) < 0.005
    )
    assert result.rms_px < 0.2
    assert (
        result.summary()["model_choice"]["model"] == "fisheye"
        and result.summary()["distortion_model"] == "fisheye"
    )
    assert "held-out RMS" in choice.detail


@pytest.mark.slow
def test_auto_keeps_opencv5_on_views_through_a_mild_opencv5_lens(mild_views):
    result = calibrate_camera_from_images(list(mild_views.images), ENDOSCOPE_BOARD, model="auto", workers=2)
    assert result.model_choice.model == "opencv5" and result.camera.distortion_model == "opencv5"
    assert all(np.isfinite(v) for v in result.model_choice.held_out_rms_px.values())
    assert result.kept.all()  # every view used
    assert abs(result.camera.fx_px / MILD.fx_px - 1) < 0.005
    # the same views with the model given: the same camera as auto's final calibration
    given = calibrate_camera_from_images(list(mild_views.images), ENDOSCOPE_BOARD, model="opencv5", workers=2)
    assert given.camera == result.camera and given.model_choice is None


@pytest.mark.slow
def test_each_model_calibrates_with_its_own_coefficients_and_standard_deviations(fisheye_views):
    detections = calibrate_camera_from_images(
        list(fisheye_views.images), ENDOSCOPE_BOARD, workers=2
    ).detections
    fisheye = calibrate_camera(detections, SIZE, model="fisheye")
    assert fisheye.camera.distortion_model == "fisheye" and fisheye.intrinsic_names == intrinsic_names(
        "fisheye"
    )
    assert (
        fisheye.std_intrinsics.shape == (8,)
        and np.all(np.isfinite(fisheye.std_intrinsics))
        and np.all(fisheye.std_intrinsics > 0)
    )
    np.testing.assert_allclose(fisheye.camera.distortion, fisheye_views.camera.distortion, atol=0.01)
    rational = calibrate_camera(detections, SIZE, model="opencv8")
    assert rational.camera.distortion_model == "opencv8" and rational.std_intrinsics.shape == (12,)
    assert rational.summary()["std"].keys() == set(intrinsic_names("opencv8"))
    held_k4 = calibrate_camera(detections, SIZE, model="fisheye", fix_k3=True)
    assert held_k4.camera.distortion[3] == 0.0


def test_bad_models_are_refused():
    with pytest.raises(ValueError, match="model must be one of"):
        calibrate_camera([], SIZE, model="pinhole")
    with pytest.raises(CalibrationError, match="not fisheye"):
        calibrate_rig([np.zeros((8, 8), np.uint8)], [], ENDOSCOPE_BOARD, (18, 18), model="fisheye")
    with pytest.raises(CalibrationError, match="opencv5 or opencv8"):
        require_lpu_camera(endoscope_camera(SIZE, model="fisheye"))
    rig = hle_rig()
    fisheye = Camera(fx_px=400.0, fy_px=400.0, cx_px=128.0, cy_px=256.0, distortion_model="fisheye")
    with pytest.raises(ValueError, match="only the opencv5"):
        refine_jointly(fisheye, rig.projector, [], [])
