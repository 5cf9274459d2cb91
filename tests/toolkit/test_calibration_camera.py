"""Camera intrinsics: round trip through projected boards, rejection of bad views, clear errors."""

import cv2
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from vocalgrid.toolkit.calibration import (
    BoardDetection,
    BoardNotFound,
    BoardSpec,
    CalibrationError,
    calibrate_camera,
    coverage_map,
    detect_board,
)
from vocalgrid.toolkit.geometry import hle_camera

BOARD = BoardSpec(kind="charuco", squares=(8, 12), square_mm=3.0, marker_mm=2.25)


def _views(camera, n=14, rng=0, noise_px=0.0):
    rng = np.random.default_rng(rng)
    corners = BOARD.corner_xyz_mm()
    w, h = BOARD.size_mm
    views = []
    while len(views) < n:
        R = Rotation.from_euler("xyz", rng.uniform(-30, 30, 3), degrees=True).as_matrix()
        target = rng.uniform((0, 0), (camera.width_px, camera.height_px))
        ray = camera.unproject(target)
        centre = ray * rng.uniform(38, 60) / ray[2]
        t = centre - R @ np.array([w / 2, h / 2, 0.0])
        uv = camera.project(corners @ R.T + t)
        inside = camera.contains(uv)
        if inside.sum() < 12:
            continue
        uv = uv[inside] + noise_px * rng.standard_normal((int(inside.sum()), 2))
        views.append(BoardDetection(uv_px=uv, xyz_board_mm=corners[inside], ids=np.nonzero(inside)[0]))
    return views


def test_round_trip_recovers_K_and_distortion():
    camera = hle_camera()
    result = calibrate_camera(_views(camera), camera.image_size_px)
    got = result.camera
    assert result.rms_px < 1e-3
    np.testing.assert_allclose(
        [got.fx_px, got.fy_px, got.cx_px, got.cy_px],
        [camera.fx_px, camera.fy_px, camera.cx_px, camera.cy_px],
        atol=1e-3,
    )
    np.testing.assert_allclose(got.distortion, camera.distortion, atol=1e-3)
    assert result.kept.all() and np.all(result.std_intrinsics[:4] >= 0)
    assert result.coverage.sum() == sum(v.n_corners for v in _views(camera))


def test_noise_is_within_the_predicted_spread():
    camera = hle_camera()
    result = calibrate_camera(_views(camera, n=20, rng=1, noise_px=0.1), camera.image_size_px)
    got = result.camera
    err = np.array(
        [
            got.fx_px - camera.fx_px,
            got.fy_px - camera.fy_px,
            got.cx_px - camera.cx_px,
            got.cy_px - camera.cy_px,
        ]
    )
    assert 0.12 < result.rms_px < 0.15  # 0.1 px per coordinate: √2 · 0.1 over both
    assert np.all(np.abs(err) < 4 * result.std_intrinsics[:4])


def test_a_bad_view_is_rejected():
    camera = hle_camera()
    views = _views(camera, n=12, rng=2, noise_px=0.05)
    bad = views[3]
    views[3] = BoardDetection(
        uv_px=bad.uv_px + np.random.default_rng(0).normal(0, 3.0, bad.uv_px.shape),
        xyz_board_mm=bad.xyz_board_mm,
        ids=bad.ids,
    )
    result = calibrate_camera(views, camera.image_size_px, names=[f"v{i}" for i in range(12)])
    assert not result.kept[3] and result.kept.sum() == 11
    assert result.summary()["rejected"] == ["v3"]
    assert result.rms_px < 0.1


def test_a_view_whose_corners_lie_on_one_line_is_left_out_not_a_crash():
    # a small board seen at the image edge can show a single row of ChArUco corners; OpenCV's initial
    # homography fails on it (calib-hle-small --seed 11, cam-027: 6 corners in one row)
    camera = hle_camera()
    views = _views(camera, n=12, rng=4, noise_px=0.05)
    row = views[5].xyz_board_mm[:, 1] == views[5].xyz_board_mm[0, 1]
    assert row.sum() >= 2
    line = views[5]
    views[5] = BoardDetection(
        uv_px=np.repeat(line.uv_px[row], 3, axis=0)[:6] + 0.01 * np.arange(6)[:, None],
        xyz_board_mm=np.repeat(line.xyz_board_mm[row], 3, axis=0)[:6]
        + np.c_[0.3 * np.arange(6), np.zeros((6, 2))],
        ids=np.arange(6),
    )
    result = calibrate_camera(views, camera.image_size_px, names=[f"v{i}" for i in range(12)])
    assert not result.kept[5] and result.kept.sum() == 11
    assert result.rms_px < 0.1


def test_too_few_views_is_a_clear_error():
    camera = hle_camera()
    views = _views(camera, n=2) + [None]
    with pytest.raises(CalibrationError, match=r"at least 3 views.*no board in: c"):
        calibrate_camera(views, camera.image_size_px, names=["a", "b", "c"])


def test_board_not_found_names_the_image():
    with pytest.raises(BoardNotFound, match="empty.png"):
        detect_board(np.full((512, 256), 128, np.uint8), BOARD, name="empty.png")
    with pytest.raises(BoardNotFound, match="flat.png: checkerboard"):
        detect_board(
            np.full((512, 256), 128, np.uint8),
            BoardSpec(kind="checkerboard", squares=(8, 6), square_mm=2.0),
            name="flat.png",
        )


def test_rendered_board_images_are_detected_exactly():
    # a fronto-parallel pinhole view of the printed pattern: detections must match the board geometry
    for board in (BOARD, BoardSpec(kind="checkerboard", squares=(7, 5), square_mm=2.0)):
        scale = 20.0
        image = cv2.GaussianBlur(
            np.pad(board.render(scale), 40, constant_values=255), (0, 0), 1.0
        )  # optics blur
        detection = detect_board(image, board)
        expected = detection.xyz_board_mm[:, :2] * scale - 0.5 + 40
        if board.kind == "charuco":
            err = np.linalg.norm(detection.uv_px - expected, axis=1)
        else:  # a symmetric checkerboard's corner order may start at another corner: compare as point sets
            err = np.linalg.norm(detection.uv_px[:, None] - expected[None], axis=-1).min(axis=1)
        assert detection.n_corners == board.n_corners
        assert err.max() < 0.05


def test_board_spec_validation():
    with pytest.raises(ValueError, match="marker_mm"):
        BoardSpec(kind="charuco", squares=(8, 6), square_mm=2.0, marker_mm=2.5)
    with pytest.raises(ValueError, match="dictionary"):
        BoardSpec(kind="charuco", squares=(8, 6), square_mm=2.0, dictionary="DICT_NOPE")
    with pytest.raises(ValueError, match="needs 60"):
        BoardSpec(kind="charuco", squares=(10, 12), square_mm=2.0, dictionary="DICT_4X4_50")


def test_coverage_map_counts_cells():
    counts = coverage_map([np.array([[0.0, 0.0], [255.0, 511.0], [20.0, 0.0]])], (256, 512), cell_px=16)
    assert counts.shape == (32, 16) and counts[0, 0] == 1 and counts[0, 1] == 1 and counts[31, 15] == 1


def _opencv_chessboard_views():
    from pathlib import Path

    paths = sorted((Path(__file__).parents[1] / "data" / "opencv" / "chessboard").glob("left*.jpg"))
    assert len(paths) == 13
    return [cv2.imread(str(p), cv2.IMREAD_GRAYSCALE) for p in paths]


#: The reference focal length of OpenCV's chessboard samples (px): OpenCV's own ``findChessboardCorners`` +
#: ``cornerSubPix`` + ``calibrateCamera`` with the ``cornerSubPix`` window of least RMS (the maintainers'
#: reference, issue 24). Windows of 11 × 11 … 19 × 19 px give 532.8 … 533.2 px at RMS 0.18 … 0.20 px, least at
#: 17 × 17 (533.0 px, 0.180 px; see test_opencv_reference_is_its_least_rms_window). The 535.916 px of OpenCV's
#: file (left_intrinsics.yml) comes from its sample's 23 × 23 px window, which reaches the neighbouring
#: corners in the tilted views (RMS 0.41 px).
OPENCV_CHESSBOARD_FX_PX = 533.0


def _opencv_classic_corners(views, half_px):
    criteria = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 30, 1e-4)
    corners = []
    for gray in views:
        found, uv = cv2.findChessboardCorners(
            gray, (9, 6), flags=cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE
        )
        assert found
        corners.append(cv2.cornerSubPix(gray, uv, (half_px, half_px), (-1, -1), criteria))
    return corners


def test_opencv_chessboard_samples_use_all_views_without_pulled_corners():
    # OpenCV's 13 sample views (9 × 6 inner corners, 25 mm): every view below 0.3 px and fx within 0.2 % of
    # the reference (OPENCV_CHESSBOARD_FX_PX), as the corners re-located in a distortion- and perspective-free
    # (fronto-parallel) resampling of each view also give (533.0 px, BENCHMARKS.md)
    from vocalgrid.toolkit.calibration import calibrate_camera_from_images

    board = BoardSpec(kind="checkerboard", squares=(10, 7), square_mm=25.0)
    result = calibrate_camera_from_images(_opencv_chessboard_views(), board)
    assert result.kept.all() and result.kept.size == 13
    assert result.rms_px < 0.2 and np.nanmax(result.view_rms_px) < 0.3
    assert abs(result.camera.fx_px / OPENCV_CHESSBOARD_FX_PX - 1) < 0.002
    assert abs(result.camera.fx_px - OPENCV_CHESSBOARD_FX_PX) < 3 * result.std_intrinsics[0] < 1.5
    assert abs(result.camera.fy_px / result.camera.fx_px - 1) < 0.001


def test_opencv_reference_is_its_least_rms_window():
    # where the reference comes from: OpenCV's own procedure (classic detector, cornerSubPix, calibrateCamera
    # with its default model) with each cornerSubPix window from 11 × 11 to 19 × 19 px; the window of least
    # RMS gives the reference, and all of them agree to 0.1 %. OpenCV's sample window (23 × 23 px,
    # FIX_ASPECT_RATIO) gives its file's 535.916 px at twice the RMS: that window pulls corners of the tilted
    # views by up to 6 px
    views = _opencv_chessboard_views()
    board = BoardSpec(kind="checkerboard", squares=(10, 7), square_mm=25.0)
    objects = [board.corner_xyz_mm().astype(np.float32)] * len(views)
    fits = {}
    for half in range(5, 10):
        rms, K, *_ = cv2.calibrateCamera(
            objects, _opencv_classic_corners(views, half), (640, 480), None, None
        )
        fits[2 * half + 1] = (rms, K[0, 0])
    best_rms, best_fx = min(fits.values())
    assert best_rms < 0.19 and abs(best_fx - OPENCV_CHESSBOARD_FX_PX) < 0.1
    assert all(abs(fx / OPENCV_CHESSBOARD_FX_PX - 1) < 0.001 and rms < 0.21 for rms, fx in fits.values())
    rms_theirs, K_theirs, *_ = cv2.calibrateCamera(objects, _opencv_classic_corners(views, 11), (640, 480),
                                                   np.eye(3), None,
                                                   flags=cv2.CALIB_FIX_ASPECT_RATIO)  # fmt: skip
    assert abs(K_theirs[0, 0] - 535.916) < 1.0 and rms_theirs > 2 * best_rms
    # our own corners on the same classic detections (the spacing-scaled window) agree with the reference
    ours = []
    for gray, theirs in zip(views, _opencv_classic_corners(views, 8)):
        uv = detect_board(gray, board).uv_px.astype(np.float32)
        ours.append(
            uv[::-1].copy()
            if np.linalg.norm(uv[0] - theirs[0, 0]) > np.linalg.norm(uv[-1] - theirs[0, 0])
            else uv
        )
    rms_ours, K_ours, *_ = cv2.calibrateCamera(objects, ours, (640, 480), None, None)
    assert abs(K_ours[0, 0] / best_fx - 1) < 0.002 and rms_ours < 0.2


# ------------------------------------------------------- ChArUco corners from the board pose, along the edges

SMALL = BoardSpec(kind="charuco", squares=(4, 8), square_mm=3.0, marker_mm=2.25)
PINHOLE_K = np.array([[600.0, 0.0, 128.0], [0.0, 600.0, 256.0], [0.0, 0.0, 1.0]])


def _sampled_view(board, R, t, *, size=(256, 512), noise_dn=0.0, rng=0, ppm=80.0):
    """A pinhole view of the printed board: the pattern warped into a 4× finer image, averaged over each
    pixel (as a sensor's pixels do), dark surroundings, optional Gaussian noise; and the true corners."""
    from vocalgrid.toolkit.geometry import Camera

    camera = Camera.from_matrix(PINHOLE_K, np.zeros(5), image_size_px=size)
    texture = board.render(ppm).astype(np.float32) * 0.8 + 20.0
    board_from_texture = np.array([[1 / ppm, 0, 0.5 / ppm], [0, 1 / ppm, 0.5 / ppm], [0, 0, 1]])
    fine_from_image = np.array([[4.0, 0, 1.5], [0, 4.0, 1.5], [0, 0, 1]])
    H = fine_from_image @ PINHOLE_K @ np.column_stack([R[:, 0], R[:, 1], t]) @ board_from_texture
    fine = cv2.warpPerspective(
        texture, H, (4 * size[0], 4 * size[1]), flags=cv2.INTER_LINEAR, borderValue=5.0
    )
    image = cv2.resize(fine, size, interpolation=cv2.INTER_AREA)
    image = image + noise_dn * np.random.default_rng(rng).standard_normal(image.shape)
    truth = camera.project(board.corner_xyz_mm() @ R.T + t)
    return np.clip(image, 0, 255).astype(np.uint8), camera, truth


def test_corners_next_to_markers_cut_by_the_image_edge_are_added_from_the_board_pose():
    # the board's right column of squares runs past the image edge: its markers are cut, so OpenCV's
    # interpolation drops the corners next to them although they are in the image
    R = Rotation.from_euler("xyz", [8.0, -6.0, 3.0], degrees=True).as_matrix()
    t = np.array([1.0, -12.0, 50.0])
    image, camera, truth = _sampled_view(SMALL, R, t, noise_dn=1.0)
    inside = np.all((truth >= 6) & (truth <= np.array(camera.image_size_px) - 7), axis=1)
    plain = detect_board(image, SMALL)
    full = detect_board(image, SMALL, camera=camera)
    assert plain.n_corners < inside.sum()  # what this test is about
    assert full.n_added == inside.sum() - plain.n_corners and set(full.ids) == set(np.flatnonzero(inside))
    assert full.n_edge_refined == full.n_corners
    np.testing.assert_allclose(full.xyz_board_mm, SMALL.corner_xyz_mm()[full.ids])
    assert np.abs(full.uv_px - truth[full.ids]).max() < 0.05
    # without the camera's help, or with it switched off, the detection is OpenCV's (+ cornerSubPix)
    same = detect_board(image, SMALL, camera=camera, complete=False, edges=False)
    np.testing.assert_array_equal(same.ids, plain.ids)
    np.testing.assert_allclose(same.uv_px, plain.uv_px)


def test_a_corner_is_not_added_where_the_board_is_covered():
    R = Rotation.from_euler("xyz", [8.0, -6.0, 3.0], degrees=True).as_matrix()
    t = np.array([1.0, -12.0, 50.0])
    image, camera, truth = _sampled_view(SMALL, R, t, noise_dn=1.0)
    full = detect_board(image, SMALL, camera=camera)
    added = sorted(set(full.ids) - set(detect_board(image, SMALL).ids))
    covered = image.copy()
    u, v = truth[added[0]]
    covered[int(v) - 6 : int(v) + 7, int(u) - 6 : int(u) + 7] = 120  # something in front of the corner
    again = detect_board(covered, SMALL, camera=camera)
    assert added[0] not in again.ids and set(again.ids) == set(full.ids) - {added[0]}


def test_edges_locate_corners_better_than_corner_subpix():
    # noisy pixel-averaged views at 45-60 mm, tilted: the edges that meet at each corner locate it several
    # times better than cornerSubPix's window inside the white frame around the markers
    rng = np.random.default_rng(3)
    plain_err, edge_err = [], []
    for k in range(6):
        R = Rotation.from_euler(
            "xyz", [*rng.uniform(-30, 30, 2), rng.uniform(-20, 20)], degrees=True
        ).as_matrix()
        centre = np.array([*rng.uniform(-2, 2, 2), rng.uniform(45, 60)])  # of the board, camera frame (mm)
        t = centre - R @ np.array([6.0, 12.0, 0.0])
        image, camera, truth = _sampled_view(SMALL, R, t, noise_dn=3.0, rng=k)
        plain = detect_board(image, SMALL)
        edges = detect_board(image, SMALL, camera=camera, complete=False)
        assert edges.n_edge_refined == edges.n_corners == plain.n_corners
        plain_err.append(plain.uv_px - truth[plain.ids])
        edge_err.append(edges.uv_px - truth[edges.ids])
    rms_plain = np.sqrt(np.mean(np.concatenate(plain_err) ** 2))
    rms_edges = np.sqrt(np.mean(np.concatenate(edge_err) ** 2))
    assert rms_edges < 0.5 * rms_plain and rms_edges < 0.03, (rms_plain, rms_edges)


def test_camera_calibration_adds_the_corners_at_the_image_edge():
    # small-board views at random places of the image, many cut by its edge: the second detection pass (with
    # the first pass's camera) finds the corners OpenCV leaves out and the views it cannot use at all
    from vocalgrid.toolkit.calibration import calibrate_camera_from_images

    rng = np.random.default_rng(5)
    images, truths = [], []
    while len(images) < 14:
        R = Rotation.from_euler(
            "xyz", [*rng.uniform(-30, 30, 2), rng.uniform(-20, 20)], degrees=True
        ).as_matrix()
        centre = np.array([*rng.uniform(-0.2, 0.2, 1) * 50, *rng.uniform(-0.42, 0.42, 1) * 50, 0.0]) + [
            0,
            0,
            rng.uniform(42, 60),
        ]
        image, camera, truth = _sampled_view(
            SMALL, R, centre - R @ np.array([6.0, 12.0, 0.0]), noise_dn=2.0, rng=len(images)
        )
        if np.sum(camera.contains(truth, margin_px=8.0)) >= 8:
            images.append(image)
            truths.append(truth)
    plain = calibrate_camera_from_images(images, SMALL, complete_corners=False, fix_k3=True)
    full = calibrate_camera_from_images(images, SMALL, fix_k3=True)
    assert full.n_corners.sum() > 1.15 * plain.n_corners.sum() and full.kept.sum() >= plain.kept.sum()
    assert full.rms_px < 0.5 * plain.rms_px
    got = full.camera
    err = np.array([got.fx_px - 600.0, got.fy_px - 600.0, got.cx_px - 128.0, got.cy_px - 256.0])
    assert np.all(np.abs(err) < np.maximum(4 * full.std_intrinsics[:4], 0.05)) and np.all(
        full.std_intrinsics[:4] < 0.5 * plain.std_intrinsics[:4]
    )
    d = full.detections[int(np.argmax([0 if x is None else x.n_added for x in full.detections]))]
    assert d.n_added > 0 and d.n_edge_refined > 0
