"""Realism statistics on synthetic frames whose statistics are known by construction."""

import math

import cv2
import numpy as np
import pytest

from vocalgrid.toolkit.evaluation.realism import (
    dot_statistics,
    frame_realism,
    glottis_shape,
    highlight_density,
    local_background,
    summarize_realism,
)


def lattice_frame(
    *, background=60.0, amplitude=15.0, sigma_px=1.1, spacing_px=9, noise_dn=0.0, seed=0, shape=(200, 160)
):
    """Gaussian dots centred on whole pixels of a square lattice over a flat background (+ white noise)."""
    height, width = shape
    rows, cols = np.mgrid[0:height, 0:width]
    centres = np.array(
        [(u, v) for v in range(10, height - 10, spacing_px) for u in range(10, width - 10, spacing_px)], float
    )
    frame = np.full(shape, background)
    for u, v in centres:
        frame += amplitude * np.exp(-((cols - u) ** 2 + (rows - v) ** 2) / (2 * sigma_px**2))
    frame += np.random.default_rng(seed).normal(0.0, noise_dn, shape)
    return frame, centres


def test_contrast_peak_spacing_and_sigma_of_clean_dots():
    frame, uv = lattice_frame()
    stats = frame_realism(frame, uv)
    assert stats.n_dots == len(uv)
    assert stats.contrast == pytest.approx(15.0 / 60.0, rel=0.01)  # bg: the median includes faint tails
    assert stats.peak_dn == pytest.approx(15.0, rel=0.01)
    assert stats.spacing_px == pytest.approx(9.0)
    # the 5 × 5 window trims the tails: a sampled Gaussian of σ 1.1 has √(moment / 2) = 1.02 there
    r, c = np.mgrid[-2:3, -2:3]
    w = np.exp(-(r**2 + c**2) / (2 * 1.1**2))
    assert stats.sigma_px == pytest.approx(math.sqrt((w * (r**2 + c**2)).sum() / w.sum() / 2), rel=0.01)
    assert stats.mean_grey == pytest.approx(frame.mean())


def test_sigma_grows_with_the_dot_size():
    sigmas = [frame_realism(*lattice_frame(sigma_px=s)).sigma_px for s in (0.7, 1.0, 1.3)]
    assert sigmas[0] < sigmas[1] < sigmas[2]
    assert sigmas[1] == pytest.approx(1.0, rel=0.05)


def test_noise_is_the_robust_std_of_the_high_passed_frame():
    plain, _ = lattice_frame(amplitude=0.0, noise_dn=1.5, seed=3)
    assert frame_realism(plain, np.zeros((0, 2))).noise_dn == pytest.approx(1.5, rel=0.05)
    frame, uv = lattice_frame(noise_dn=1.5, seed=3)
    stats = frame_realism(frame, uv)
    assert 1.5 < stats.noise_dn < 2.0  # the dots' own pixels add to the spread of the high-passed frame
    assert stats.peak_over_noise == pytest.approx(stats.peak_dn / stats.noise_dn)
    assert 13.5 <= stats.peak_dn <= 15.0 + 4 * 1.5  # the noisy local median and the max over 3 × 3 pixels


def test_dots_near_the_border_and_nan_dots_are_left_out():
    frame, _ = lattice_frame()
    stats = dot_statistics(frame, np.array([[1.0, 50.0], [np.nan, np.nan], [10.0, 10.0]]))
    assert len(stats.peak_dn) == 1


def test_unlit_background_has_no_contrast_and_no_lit_pixels():
    frame = np.zeros((64, 64))
    stats = frame_realism(frame, np.array([[30.0, 30.0]]))
    assert math.isnan(stats.contrast) and math.isnan(stats.median_lit_grey)
    bg, hp = local_background(frame)
    assert not bg.any() and not hp.any()


def test_highlights_are_counted_as_blobs_per_lit_area():
    frame = np.full((100, 100), 40.0)
    for r, c in [(20, 20), (50, 70), (80, 30)]:
        frame[r : r + 2, c : c + 2] = 200.0
    bg, hp = local_background(frame)
    assert highlight_density(hp, bg >= 5) == pytest.approx(3 * 1e4 / 1e4)
    assert frame_realism(frame, np.zeros((0, 2))).highlights_per_10k == pytest.approx(3.0)


def test_glottis_length_over_width_of_an_ellipse():
    mask = np.zeros((200, 100), np.uint8)
    cv2.ellipse(mask, (50, 100), (6, 60), 0, 0, 360, 1, -1)  # half-axes 6 (width) and 60 (length)
    shape = glottis_shape(mask > 0)
    assert shape.length_px == pytest.approx(121, rel=0.03)  # drawn with both end pixels: 2·60 + 1
    assert shape.width_px == pytest.approx(13, rel=0.05)
    assert shape.length_over_width == pytest.approx(121 / 13, rel=0.06)
    assert glottis_shape(np.zeros((10, 10), bool)) is None


def test_summary_ranges():
    a = frame_realism(*lattice_frame(amplitude=10.0))
    b = frame_realism(*lattice_frame(amplitude=20.0))
    summary = summarize_realism([a, b])
    assert summary.low["contrast"] == pytest.approx(10 / 60, rel=0.01)
    assert summary.high["contrast"] == pytest.approx(20 / 60, rel=0.01)
    assert summary.median["contrast"] == pytest.approx(0.5 * (a.contrast + b.contrast))


def test_workflow_on_real_like_images(tmp_path):
    from vocalgrid.workflows.realism import (
        evaluate_realism,
        find_real_frames,
        realism_markdown,
        realism_picture,
    )

    frame, _ = lattice_frame(shape=(256, 128), amplitude=20.0, noise_dn=1.0, spacing_px=8)
    image = np.clip(np.rint(frame), 0, 255).astype(np.uint8)
    cv2.imwrite(str(tmp_path / "A.png"), image)
    mask = np.zeros(image.shape, np.uint8)
    cv2.ellipse(mask, (64, 128), (4, 40), 0, 0, 360, 255, -1)
    cv2.imwrite(str(tmp_path / "A_glottis_mask.png"), mask)
    assert find_real_frames([tmp_path]) == [tmp_path / "A.png"]
    report = evaluate_realism([tmp_path], [])
    stats = report.real[0].summary.median
    assert stats["contrast"] == pytest.approx(20 / 60, rel=0.2)
    assert stats["spacing_px"] == pytest.approx(8.0, abs=0.5)
    assert stats["glottis_length_over_width"] == pytest.approx(81 / 9, rel=0.1)
    table = realism_markdown(report)
    assert "real: A" in table and "dot contrast" in table
    assert realism_picture(report).shape[0] == 512


# --- scene-level statistics ----------------------------------------------------------------------------

from pathlib import Path  # noqa: E402

from vocalgrid.toolkit.evaluation.realism import (  # noqa: E402
    FOV_MARGIN_PX,
    field_of_view_disc,
    scene_statistics,
)

HLE = Path(__file__).resolve().parents[1] / "data" / "hle"


def disc_frame(*, grey=60.0, radius=100, shape=(320, 240)):
    """A flat grey disc (the endoscope's field of view) on black, and the disc itself."""
    height, width = shape
    rows, cols = np.mgrid[0:height, 0:width]
    disc = (cols - width / 2) ** 2 + (rows - height / 2) ** 2 <= radius**2
    return np.where(disc, grey, 0.0).astype(np.float32), disc


def test_field_of_view_is_the_bright_disc_less_its_margin_even_with_a_black_glottis():
    frame, disc = disc_frame()
    frame[150:170, 115:125] = 0.0  # a black glottis inside the disc stays in the field of view
    found = field_of_view_disc(frame)
    rows, cols = np.mgrid[0 : frame.shape[0], 0 : frame.shape[1]]
    r = np.hypot(cols - frame.shape[1] / 2, rows - frame.shape[0] / 2)
    # the lit level (15 % of the typical grey, on a σ = 3 px smoothing) lies ≈ 3 px outside a hard rim
    assert found[r <= 100 - FOV_MARGIN_PX].all()
    assert not found[r > 100 - FOV_MARGIN_PX + 4].any()
    assert found[160, 120]


def test_a_flat_disc_has_no_texture_edges_or_bright_structures_and_a_known_glottis_ratio():
    frame, _ = disc_frame()
    glottis = np.zeros(frame.shape, bool)
    glottis[130:190, 116:124] = True
    frame[glottis] = 15.0
    stats = scene_statistics(frame, glottis_mask=glottis)
    assert stats.texture == pytest.approx(0.0, abs=1e-4)  # the glottis is left out of the tissue
    assert stats.bright_structures == pytest.approx(0.0, abs=1e-6)
    assert stats.glottis_over_ring == pytest.approx(15.0 / 60.0, rel=1e-6)
    fov_area = field_of_view_disc(frame).sum()
    assert stats.fov_fraction == pytest.approx(fov_area / frame.size)
    # the moment ellipse's full major axis of a 60-px bar: 4 · √(60² / 12 + 1/12)
    assert stats.glottis_length_over_fov == pytest.approx(
        4 * math.sqrt((60**2 + 1) / 12) / (2 * math.sqrt(fov_area / math.pi)), rel=0.01
    )
    # the edges see the glottis's rim only (less than a tenth of the disc): its 90th percentile stays 0
    assert stats.edges == pytest.approx(0.0, abs=1e-3)


def test_texture_grows_in_proportion_to_the_amplitude_of_mid_frequency_mottling():
    frame, disc = disc_frame()
    rows, cols = np.mgrid[0 : frame.shape[0], 0 : frame.shape[1]]
    wave = np.sin(2 * np.pi * cols / 40.0) * np.sin(2 * np.pi * rows / 40.0)  # 40 px: mid frequency
    values = [scene_statistics(np.where(disc, frame + a * wave, 0.0)).texture for a in (3.0, 6.0)]
    assert values[0] > 0.01
    assert values[1] == pytest.approx(2 * values[0], rel=0.1)
    # the same amplitude at a laser-dot scale (a 5-px period) barely counts: it is no tissue texture
    fine = np.sin(2 * np.pi * cols / 5.0) * np.sin(2 * np.pi * rows / 5.0)
    assert scene_statistics(np.where(disc, frame + 6.0 * fine, 0.0)).texture < 0.2 * values[1]


def test_edges_are_the_gradient_of_a_ramp_over_the_mean_grey():
    frame, disc = disc_frame()
    cols = np.arange(frame.shape[1], dtype=np.float32)
    ramp = np.where(disc, 30.0 + 0.25 * cols[None, :], 0.0)
    stats = scene_statistics(ramp, fov_mask=field_of_view_disc(ramp))
    mean = ramp[field_of_view_disc(ramp)].mean()
    assert stats.edges == pytest.approx(0.25 / mean, rel=0.02)


def test_small_bright_ridges_count_large_highlights_do_not():
    frame, disc = disc_frame()
    ridges = frame.copy()
    ridges[60:260:8, 60:180] += 30.0  # thin bright lines (2.5 % of the disc)
    assert scene_statistics(ridges).bright_structures == pytest.approx(
        30.0 / ridges[field_of_view_disc(ridges)].mean(), rel=0.05
    )
    blob = frame.copy()
    blob[130:190, 90:150] += 30.0  # one large highlight, wider than the 9 × 9 top-hat
    assert scene_statistics(blob).bright_structures < 0.02


def test_an_inpainted_glottis_is_not_measured_but_its_outline_is():
    frame, _ = disc_frame()
    glottis = np.zeros(frame.shape, bool)
    glottis[130:190, 116:124] = True  # inpainted: it has the tissue's grey
    stats = scene_statistics(frame, glottis_mask=glottis)
    assert stats.glottis_over_ring == pytest.approx(1.0)
    ignored = scene_statistics(frame, glottis_mask=glottis, ignore_mask=glottis)
    assert math.isnan(ignored.glottis_over_ring)
    assert ignored.glottis_length_over_fov == pytest.approx(stats.glottis_length_over_fov)
    with pytest.raises(ValueError, match="glottis_mask"):
        scene_statistics(frame, glottis_mask=glottis[:10])


def _hle(name):
    read = lambda suffix: cv2.imread(str(HLE / f"{name}{suffix}.png"), cv2.IMREAD_GRAYSCALE)  # noqa: E731
    return read("_gray_inpainted"), read("_glottis_mask") > 127, read("_overlay_mask") > 127


#: The real HLE frames' figures (tests/data/hle, overlays left out), as computed when the statistics were
#: defined; the real 5th–95th percentiles over these and 50 BAGLS frames were texture 0.046–0.091, edges
#: 0.030–0.068, bright structures 0.15–0.63, glottis ÷ ring 0.18–0.53.
HLE_FIGURES = {
    "CF": {"texture": 0.0910, "edges": 0.0710, "bright_structures": 0.550, "glottis_length_over_fov": 0.253},
    "DD": {"texture": 0.0898, "edges": 0.0601, "bright_structures": 0.378, "glottis_length_over_fov": 0.392},
}


@pytest.mark.parametrize("name", ["CF", "DD"])
def test_scene_statistics_of_the_real_hle_frames(name):
    frame, glottis, overlay = _hle(name)
    stats = scene_statistics(frame, glottis_mask=glottis, ignore_mask=overlay)
    for key, value in HLE_FIGURES[name].items():
        assert getattr(stats, key) == pytest.approx(value, rel=0.03), key
    assert math.isnan(stats.glottis_over_ring)  # its glottis was painted over: not the recording
    assert 0.5 < stats.fov_fraction < 0.6  # the round field, cut by the frame's sides
    # what set the simulator apart: cloudy mottling, dark vessel lines, thin bright ridges; each raises its
    # figure
    rng = np.random.default_rng(1)
    fov = field_of_view_disc(frame)
    cloud = cv2.GaussianBlur(rng.standard_normal(frame.shape).astype(np.float32), (0, 0), 6.0)
    cloudy = np.clip(frame * (1 + 0.25 * cloud / cloud.std()), 0, 255).astype(np.uint8)
    assert scene_statistics(cloudy, glottis_mask=glottis, ignore_mask=overlay).texture > 1.5 * stats.texture
    veined = frame.copy()
    for k in range(12):
        cv2.line(veined, (0, 40 * k), (255, 40 * k + 60), 0, 2)
    assert scene_statistics(veined, glottis_mask=glottis, ignore_mask=overlay).edges > 1.2 * stats.edges
    ridged = frame.copy()
    ridged[::9][fov[::9]] = 255
    assert (
        scene_statistics(ridged, glottis_mask=glottis, ignore_mask=overlay).bright_structures
        > 2 * stats.bright_structures
    )
    soft = cv2.GaussianBlur(frame, (0, 0), 3.0)
    softened = scene_statistics(soft, glottis_mask=glottis, ignore_mask=overlay)
    assert softened.edges < stats.edges and softened.bright_structures < stats.bright_structures


def test_the_workflow_reports_scene_statistics_against_the_real_range(tmp_path):
    from vocalgrid.workflows.realism import evaluate_realism, realism_markdown, scene_picture

    report = evaluate_realism([HLE], [])
    assert [item.path.name for item in report.real] == ["CF_gray_inpainted.png", "DD_gray_inpainted.png"]
    texture = report.scene_range("texture")
    assert texture.n_frames == 2
    assert texture.low == pytest.approx(np.percentile([0.0910, 0.0898], 5), rel=0.03)
    assert report.scene_range("glottis_over_ring").n_frames == 0  # both glottises are inpainted
    assert report.as_dict()["scene_real_range"]["edges"]["n_frames"] == 2
    table = realism_markdown(report)
    assert "mid-frequency texture" in table and "real p5–p95" in table
    picture = scene_picture(report)
    assert picture.ndim == 3 and picture.shape[2] == 3 and picture.shape[0] > 300


def test_evaluate_realism_cli_writes_the_scene_picture_and_the_scene_table(tmp_path, capsys):
    from vocalgrid.cli.main import main

    picture = tmp_path / "scene.png"
    status = main(["evaluate", "realism", str(HLE / "CF_gray_inpainted.png"),
                   str(HLE / "DD_gray_inpainted.png"), "--scene-picture", str(picture)])  # fmt: skip
    out = capsys.readouterr().out
    assert status == 0
    assert "small bright structures" in out and "scene-picture:" in out
    image = cv2.imread(str(picture))
    assert image is not None and image.shape[0] > 300
    other = tmp_path / "same.png"
    status = main(
        [
            "evaluate",
            "realism",
            str(HLE / "CF_gray_inpainted.png"),
            "--picture",
            str(other),
            "--scene-picture",
            str(other),
        ]
    )
    assert status == 2 and "must be different files" in capsys.readouterr().err and not other.exists()
