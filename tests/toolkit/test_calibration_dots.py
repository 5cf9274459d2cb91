"""The board dot detector on synthetic images (Gaussian dots on a lattice, with and without a board)."""

import numpy as np

from vocalgrid.toolkit.calibration import BoardSpec, detect_laser_dots
from vocalgrid.toolkit.calibration.dots import subtract_background


def _dots_image(
    shape=(200, 160), spacing=9.3, sigma=1.4, amplitude=180.0, offset=(12.3, 15.7), angle=0.1, rng=0
):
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
    board = (
        BoardSpec(kind="charuco", squares=(8, 10), square_mm=1.0, marker_mm=0.75)
        .render(20.0)[:200, :160]
        .astype(float)
    )
    albedo = 0.15 + 0.85 * board / 255.0
    board_image = 120.0 * albedo + rng.normal(0, 2.0, albedo.shape)
    laser_image = 0.3 * 120.0 * albedo + image * albedo + rng.normal(0, 2.0, albedo.shape)
    plain = detect_laser_dots(laser_image, background=board_image)
    distance = np.linalg.norm(plain.uv_px[:, None] - centres[None], axis=-1).min(axis=1)
    assert np.all(distance < 3.0)  # no detections on the texture
    found = detect_laser_dots(laser_image, background=board_image, flatten_background=True)
    distance = np.linalg.norm(found.uv_px[:, None] - centres[None], axis=-1).min(axis=1)
    assert (
        np.mean(distance < 0.5) > 0.95
    )  # flattened: dots on the print's edges are not pulled to the white side
    assert len(found.uv_px) > 0.8 * len(centres)  # dots on the dark print are dimmer but found
    residual = subtract_background(0.3 * board_image, board_image)
    assert np.abs(residual).max() < 1.0


def _dots_on_checker(rng=0):
    """Dots on a lattice over a checker of 7-px squares (albedo 0.8 / 0.12, as the rendered boards), every
    other dot centred on a square's edge; the laser image keeps 30 % of the board's light."""
    image, centres, rng = _dots_image(spacing=10.5, sigma=1.3, offset=(14.0, 17.0), angle=0.0, rng=rng)
    rows, cols = np.mgrid[0 : image.shape[0], 0 : image.shape[1]]
    # square edges at u = 14 + 10.5 k and v = 17 + 10.5 k fall through half of the dots
    white = (((cols - 14) // 7 + (rows - 17) // 7) % 2 == 0)
    albedo = np.where(white, 0.8, 0.12)
    board_image = 200.0 * albedo + rng.normal(0, 1.5, albedo.shape)
    laser_image = 0.3 * 200.0 * albedo + image * albedo / 0.8 + rng.normal(0, 1.5, albedo.shape)
    return laser_image, board_image, centres


def _errors(found, centres):
    distance = np.linalg.norm(found.uv_px[:, None] - centres[None], axis=-1)
    nearest = distance.argmin(axis=1)
    keep = distance.min(axis=1) < 3.0
    return found.uv_px[keep] - centres[nearest[keep]]


def test_dot_centres_are_not_pulled_towards_the_white_print():
    laser_image, board_image, centres = _dots_on_checker()
    plain = _errors(
        detect_laser_dots(laser_image, background=board_image, reflectance_correction=False), centres
    )
    found = detect_laser_dots(laser_image, background=board_image)
    corrected = _errors(found, centres)
    assert len(corrected) > 0.9 * len(centres)
    rms_plain, rms_corrected = np.sqrt(np.mean(plain**2)), np.sqrt(np.mean(corrected**2))
    assert rms_plain > 0.3  # the plain centroid leans towards the white squares
    assert rms_corrected < 0.4 * rms_plain
    # without a board image (one image per view) the centres are the plain ones
    single = detect_laser_dots(laser_image)
    assert np.allclose(single.uv_px, detect_laser_dots(laser_image, reflectance_correction=False).uv_px)


def test_ambient_scale_is_fitted_on_the_board_when_it_fills_little_of_the_image():
    rng = np.random.default_rng(3)
    radiance = np.zeros((200, 160))
    radiance[60:120, 40:100] = 180.0  # a board on 11 % of the image, dark surroundings
    black_level = 2.0  # the sensor's offset is in both images, unscaled
    board_image = black_level + radiance + rng.normal(0, 0.5, radiance.shape)
    laser_image = black_level + 0.3 * radiance + rng.normal(0, 0.5, radiance.shape)
    residual = subtract_background(laser_image, board_image)
    assert np.abs(residual[60:120, 40:100]).max() < 5.0  # the fitted scale ≈ 0.3, not ≈ 1 (the surroundings)
