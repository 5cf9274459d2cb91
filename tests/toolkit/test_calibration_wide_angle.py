"""Checkerboards in large wide-angle views (issue 24): found on a reduced copy of the image, refined at full
size, detected on several threads; and the generated endoscope views the benchmark uses."""

from pathlib import Path

import cv2
import numpy as np
import pytest

from vocalgrid.toolkit.calibration import BoardNotFound, BoardSpec, calibrate_camera_from_images, detect_board
from vocalgrid.toolkit.calibration.boards import _reduced_levels, _refine_up
from vocalgrid.toolkit.evaluation.synthetic_boards import (
    ENDOSCOPE_BOARD,
    endoscope_camera,
    wide_angle_checkerboard_views,
)


def _oriented(uv, truth):
    """The corners in the truth's order (a 10 × 7 board may be reported from either end)."""
    return uv[::-1] if np.linalg.norm(uv[0] - truth[0]) > np.linalg.norm(uv[-1] - truth[0]) else uv


@pytest.fixture(scope="module")
def two_views():
    return wide_angle_checkerboard_views(2, rng=3)


def test_generated_views_show_the_board_where_the_truth_says(two_views):
    views = two_views
    assert (
        len(views.images) == 2 and views.images[0].shape == (1232, 1664) and views.images[0].dtype == np.uint8
    )
    np.testing.assert_array_equal(
        cv2.imdecode(np.frombuffer(views.jpeg[1], np.uint8), cv2.IMREAD_GRAYSCALE), views.images[1]
    )
    assert views.truth_uv_px.shape == (2, ENDOSCOPE_BOARD.n_corners, 2)
    assert np.all(views.camera.contains(views.truth_uv_px.reshape(-1, 2), margin_px=20))
    assert views.camera.distortion[0] == pytest.approx(-0.30)
    # the truth is the board pose through the camera, and the corners found at full size lie on it
    R = cv2.Rodrigues(views.rvecs[0])[0]
    np.testing.assert_allclose(
        views.camera.project(ENDOSCOPE_BOARD.corner_xyz_mm() @ R.T + views.tvecs[0]), views.truth_uv_px[0]
    )
    for image, truth in zip(views.images, views.truth_uv_px):
        error = np.linalg.norm(
            _oriented(detect_board(image, ENDOSCOPE_BOARD, reduce=False).uv_px, truth) - truth, axis=1
        )
        assert error.max() < 0.5 and np.sqrt(np.mean(error**2)) < 0.15


def test_generated_views_follow_the_rng():
    a = wide_angle_checkerboard_views(1, rng=5, image_size_px=(416, 308), board_fraction=(0.5, 0.6))
    b = wide_angle_checkerboard_views(1, rng=5, image_size_px=(416, 308), board_fraction=(0.5, 0.6))
    c = wide_angle_checkerboard_views(1, rng=6, image_size_px=(416, 308), board_fraction=(0.5, 0.6))
    assert a.jpeg == b.jpeg and a.jpeg != c.jpeg
    with pytest.raises(ValueError, match="checkerboard"):
        wide_angle_checkerboard_views(1, board=BoardSpec(kind="charuco", squares=(5, 7), square_mm=2.0))


def test_reduced_detection_ends_where_the_full_size_detection_does(two_views):
    # found on the 416 × 308 px copy, refined level by level: the corners end where OpenCV's sector-based
    # detector at full size and the same cornerSubPix put them (the refinement converges to the same points)
    for image, truth in zip(two_views.images, two_views.truth_uv_px):
        reduced = detect_board(image, ENDOSCOPE_BOARD)
        full = detect_board(image, ENDOSCOPE_BOARD, reduce=False)
        assert reduced.scale == 4 and full.scale == 1 and full.method == "sector"
        assert np.abs(_oriented(reduced.uv_px, truth) - _oriented(full.uv_px, truth)).max() < 2e-3


def test_a_reduced_detection_whose_corner_runs_out_of_its_window_is_not_used():
    # in this view one of the classic detector's corners on the quarter-size copy is a fifth of a square off,
    # so its cornerSubPix runs out of the window and returns the start: that detection is dropped and the next
    # one used
    views = wide_angle_checkerboard_views(1, rng=12)
    image, truth = views.images[0], views.truth_uv_px[0]
    levels = _reduced_levels(image)
    assert [level.shape for level in levels] == [(1232, 1664), (616, 832), (308, 416)]
    found, corners = cv2.findChessboardCorners(
        levels[2], (10, 7), flags=cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE
    )
    assert found and _refine_up(levels, 2, corners) is None
    detection = detect_board(image, ENDOSCOPE_BOARD)
    assert (detection.method, detection.scale) != ("classic", 4)
    uv = _oriented(detection.uv_px, truth)
    assert np.linalg.norm(uv - truth, axis=1).max() < 0.5
    assert (
        np.abs(uv - _oriented(detect_board(image, ENDOSCOPE_BOARD, reduce=False).uv_px, truth)).max() < 2e-3
    )


def test_small_images_are_not_reduced():
    # below 800 px on the longer side (OpenCV's 640 × 480 samples) the board is found at full size, as before
    gray = cv2.imread(
        str(Path(__file__).parents[1] / "data" / "opencv" / "chessboard" / "left01.jpg"), cv2.IMREAD_GRAYSCALE
    )
    assert len(_reduced_levels(gray)) == 1
    board = BoardSpec(kind="checkerboard", squares=(10, 7), square_mm=25.0)
    a, b = detect_board(gray, board), detect_board(gray, board, reduce=False)
    assert a.scale == 1 and a.method == "sector"
    np.testing.assert_array_equal(a.uv_px, b.uv_px)


def test_no_board_on_any_level_names_the_image():
    image = np.full((1232, 1664), 90, np.uint8)
    with pytest.raises(BoardNotFound, match="empty.png: checkerboard with 10×7"):
        detect_board(image, ENDOSCOPE_BOARD, name="empty.png")


def test_threads_give_the_same_calibration():
    # 832 × 616 px views (found on the 416 × 308 px copy): the same result on one thread and on two, fx within
    # 0.2 % of the truth with every view used
    views = wide_angle_checkerboard_views(10, rng=4, image_size_px=(832, 616))
    one = calibrate_camera_from_images(list(views.images), ENDOSCOPE_BOARD, workers=1)
    two = calibrate_camera_from_images(list(views.images), ENDOSCOPE_BOARD, workers=2)
    assert one.kept.all() and sum(d.scale == 2 for d in one.detections) >= 8
    for a, b in zip(one.detections, two.detections):
        np.testing.assert_array_equal(a.uv_px, b.uv_px)
    assert one.camera.fx_px == two.camera.fx_px and one.rms_px == two.rms_px
    truth = endoscope_camera((832, 616))
    assert abs(one.camera.fx_px / truth.fx_px - 1) < 0.002 and abs(one.camera.fy_px / truth.fy_px - 1) < 0.002
    with pytest.raises(ValueError, match="workers"):
        calibrate_camera_from_images(list(views.images), ENDOSCOPE_BOARD, workers=0)


def test_threads_give_the_same_charuco_calibration():
    # the ChArUco path (two detection passes, corners completed from the board pose) on OpenCV's tutorial
    # views
    paths = sorted((Path(__file__).parents[1] / "data" / "opencv" / "charuco").glob("img_*.jpg"))
    images = [cv2.imread(str(p), cv2.IMREAD_GRAYSCALE) for p in paths]
    board = BoardSpec(
        kind="charuco", squares=(5, 7), square_mm=40.0, marker_mm=20.0, dictionary="DICT_6X6_250"
    )
    one = calibrate_camera_from_images(images, board, workers=1)
    two = calibrate_camera_from_images(images, board, workers=2)
    assert one.camera.fx_px == two.camera.fx_px and one.camera.cy_px == two.camera.cy_px
    assert [d.n_corners for d in one.detections] == [d.n_corners for d in two.detections]
