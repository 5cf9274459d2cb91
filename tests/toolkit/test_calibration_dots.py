"""The board dot detector on synthetic images (Gaussian dots on a lattice, with and without a board)."""

import numpy as np

from vocalgrid.toolkit.calibration import BoardSpec, detect_laser_dots
from vocalgrid.toolkit.calibration.dots import subtract_background


def _dots_image(shape=(200, 160), spacing=9.3, sigma=1.4, amplitude=180.0, offset=(12.3, 15.7), angle=0.1, rng=0):
    rng = np.random.default_rng(rng)
    rows, cols = np.mgrid[0 : shape[0], 0 : shape[1]].astype(float)
    c, s = np.cos(angle), np.sin(angle)
    centres = []
    for i in range(-2, 25):
        for j in range(-2, 25):
            u = offset[0] + spacing * (c * i - s * j)
            v = offset[1] + spacing * (s * i + c * j)
            if 5 < u < shape[1] - 5 and 5 < v < shape[0] - 5:
                centres.append((u, v))
    centres = np.array(centres)
    image = np.zeros(shape)
    for u, v in centres:
        image += amplitude * np.exp(-((cols - u) ** 2 + (rows - v) ** 2) / (2 * sigma**2))
    return image, centres, rng


def test_dots_are_found_with_subpixel_accuracy():
    image, centres, rng = _dots_image()
    noisy = image + 10.0 + rng.normal(0, 2.0, image.shape)
    found = detect_laser_dots(noisy)
    assert len(found.uv_px) == len(centres)
    distance = np.linalg.norm(found.uv_px[:, None] - centres[None], axis=-1).min(axis=1)
    assert np.max(distance) < 0.1
    assert abs(found.spacing_px - 9.3) < 0.5


def test_no_dots_in_noise():
    rng = np.random.default_rng(1)
    found = detect_laser_dots(50.0 + rng.normal(0, 2.0, (200, 160)))
    assert len(found.uv_px) < 3


def test_board_texture_is_removed_with_the_board_image():
    image, centres, rng = _dots_image()
    board = BoardSpec(kind="charuco", squares=(8, 10), square_mm=1.0, marker_mm=0.75).render(20.0)[:200, :160].astype(float)
    albedo = 0.15 + 0.85 * board / 255.0
    board_image = 120.0 * albedo + rng.normal(0, 2.0, albedo.shape)
    laser_image = 0.3 * 120.0 * albedo + image * albedo + rng.normal(0, 2.0, albedo.shape)
    plain = detect_laser_dots(laser_image, background=board_image)
    distance = np.linalg.norm(plain.uv_px[:, None] - centres[None], axis=-1).min(axis=1)
    assert np.all(distance < 3.0)  # no detections on the texture
    found = detect_laser_dots(laser_image, background=board_image, flatten_background=True)
    distance = np.linalg.norm(found.uv_px[:, None] - centres[None], axis=-1).min(axis=1)
    assert np.mean(distance < 0.5) > 0.95  # flattened: dots on the print's edges are not pulled to the white side
    assert len(found.uv_px) > 0.8 * len(centres)  # dots on the dark print are dimmer but found
    residual = subtract_background(0.3 * board_image, board_image)
    assert np.abs(residual).max() < 1.0
