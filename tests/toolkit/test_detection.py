"""Dot detection on synthetic frames: sub-pixel accuracy, masks, highlight rejection, spacing estimate."""

import numpy as np
import pytest

from vocalgrid.toolkit.detection import Dots, detect_dots, estimate_dot_spacing_px


def grid_frame(spacing=10.0, sigma=1.5, shape=(120, 100), offset=(0.3, 0.6), noise=1.0, seed=0):
    rng = np.random.default_rng(seed)
    rows, cols = np.mgrid[0 : shape[0], 0 : shape[1]]
    us = np.arange(15, shape[1] - 10, spacing) + offset[0]
    vs = np.arange(15, shape[0] - 10, spacing) + offset[1]
    centres = np.array(
        [(u + 0.37 * (j % 3), v - 0.21 * (i % 4)) for i, u in enumerate(us) for j, v in enumerate(vs)]
    )
    image = np.full(shape, 40.0)
    for u, v in centres:
        image += 180 * np.exp(-((cols - u) ** 2 + (rows - v) ** 2) / (2 * sigma**2))
    image += rng.normal(0, noise, shape)
    return np.clip(image, 0, 255).astype(np.uint8), centres


def nearest_errors(found, truth):
    d = np.linalg.norm(found[:, None] - truth[None], axis=-1)
    return d.min(axis=1), d.min(axis=0)


def test_finds_every_dot_to_subpixel_precision():
    frame, truth = grid_frame()
    dots = detect_dots(frame, spacing_px=10.0)
    assert isinstance(dots, Dots)
    to_truth, to_found = nearest_errors(dots.uv_px, truth)
    assert len(dots) == len(truth)
    assert to_found.max() < 0.15  # uint8 quantisation and noise only
    assert np.all(dots.score > 4) and np.all(dots.peak > 100)


def test_spacing_is_estimated_from_the_frame():
    frame, truth = grid_frame(spacing=9.0)
    assert estimate_dot_spacing_px(frame) == pytest.approx(9.0, abs=0.6)
    dots = detect_dots(frame)  # spacing estimated
    assert len(dots) == len(truth)
    assert np.isnan(estimate_dot_spacing_px(np.full((64, 64), 30, np.uint8)))
    assert len(detect_dots(np.full((64, 64), 30, np.uint8))) == 0


def test_masks_remove_dots():
    frame, truth = grid_frame()
    exclude = np.zeros(frame.shape, bool)
    exclude[:, :50] = True
    dots = detect_dots(frame, spacing_px=10.0, exclude_mask=exclude)
    assert len(dots) == int(np.sum(truth[:, 0] >= 50))
    roi = ~exclude
    assert len(detect_dots(frame, spacing_px=10.0, roi_mask=roi)) == len(dots)
    with pytest.raises(ValueError, match="exclude_mask"):
        detect_dots(frame, spacing_px=10.0, exclude_mask=np.zeros((3, 3), bool))


def test_large_specular_highlight_is_rejected():
    frame, truth = grid_frame(noise=0.5)
    rows, cols = np.mgrid[0 : frame.shape[0], 0 : frame.shape[1]]
    blob = 250 * np.exp(-((cols - 50.0) ** 2 + (rows - 60.0) ** 2) / (2 * 6.0**2))  # far larger than a dot
    frame = np.clip(frame.astype(float) + blob, 0, 255).astype(np.uint8)
    dots = detect_dots(frame, spacing_px=10.0)
    assert np.min(np.linalg.norm(dots.uv_px - [50.0, 60.0], axis=1)) > 3.0
    # an elongated highlight (a bright line along a fold edge) is rejected too
    line = np.zeros(frame.shape)
    line[20:100, 80:82] = 200  # between two columns of dots
    lined = np.clip(grid_frame(noise=0.5)[0].astype(float) + line, 0, 255).astype(np.uint8)
    found = detect_dots(lined, spacing_px=10.0).uv_px
    assert np.sum(np.abs(found[:, 0] - 80.5) < 2.0) <= 1  # of 8 maxima along the line
    assert np.sum(np.linalg.norm(found[:, None] - truth[None], axis=-1).min(axis=1) < 0.5) >= len(truth) - 16


def test_bad_input_is_refused():
    with pytest.raises(ValueError, match="frame"):
        detect_dots(np.zeros((4, 4, 3)))
    with pytest.raises(ValueError, match="finite"):
        detect_dots(np.full((16, 16), np.nan))
    with pytest.raises(ValueError, match="spacing_px"):
        detect_dots(np.zeros((16, 16)), spacing_px=1.0)


def _plain_gaussian_centroid(image, background, u, v, cols, rows, *, sigma_px, radius, iterations=4):
    """The final centroid written out dot by dot with the full 2-D Gaussian weight (the reference the
    separable, cached implementation must reproduce)."""
    height, width = image.shape
    u, v = np.array(u, float), np.array(v, float)
    for k in range(len(u)):
        for _ in range(iterations):
            cu = min(max(int(np.round(u[k])), 0), width - 1)
            cv = min(max(int(np.round(v[k])), 0), height - 1)
            pv, pu = np.mgrid[cv - radius : cv + radius + 1, cu - radius : cu + radius + 1]
            window = (image[np.clip(pv, 0, height - 1), np.clip(pu, 0, width - 1)]
                      - background[np.clip(pv, 0, height - 1), np.clip(pu, 0, width - 1)])
            window = np.maximum(window - np.median(window), 0.0).astype(np.float64)  # float32, as the frame
            weight = window * np.exp(-((pu - u[k]) ** 2 + (pv - v[k]) ** 2) / (2.0 * sigma_px**2))
            if weight.sum() <= 0:
                break
            nu, nv = (weight * pu).sum() / weight.sum(), (weight * pv).sum() / weight.sum()
            if np.hypot(nu - cols[k], nv - rows[k]) <= radius:
                u[k], v[k] = nu, nv
    return u, v


@pytest.mark.parametrize("source", ["simulated", "CF", "DD"])
def test_gaussian_centroid_equals_the_plain_2d_weighting(source):
    import cv2
    from pathlib import Path

    from vocalgrid.toolkit.detection.dots import _gaussian_centroid

    if source == "simulated":
        frame, _ = grid_frame(noise=4.0)
        spacing = 10.0
    else:
        path = Path(__file__).resolve().parents[1] / "data" / "hle" / f"{source}_gray_inpainted.png"
        frame = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
        spacing = estimate_dot_spacing_px(frame)
    image = frame.astype(np.float32)
    background = cv2.GaussianBlur(image, (0, 0), 0.5 * spacing)
    dots = detect_dots(frame, spacing_px=spacing)
    rows, cols = np.round(dots.uv_px[:, 1]).astype(int), np.round(dots.uv_px[:, 0]).astype(int)
    # start a little off the dots so that windows move between iterations
    u0, v0 = dots.uv_px[:, 0] + 0.6, dots.uv_px[:, 1] - 0.55
    radius, sigma = max(1, int(round(0.3 * spacing))), 0.7 * 0.15 * spacing
    got = _gaussian_centroid(image, background, u0, v0, cols, rows, sigma_px=sigma, radius=radius)
    want = _plain_gaussian_centroid(image, background, u0, v0, cols, rows, sigma_px=sigma, radius=radius)
    assert len(dots) > 50
    np.testing.assert_allclose(got[0], want[0], rtol=0, atol=1e-9)
    np.testing.assert_allclose(got[1], want[1], rtol=0, atol=1e-9)


def test_spacing_of_a_sparse_lattice_on_texture_is_not_mistaken_for_its_diagonal():
    # 40 % of the HLE grid's dots, faint, on blurred texture (what rendered realistic frames look like): a
    # weak bump of texture at a half-diagonal place used to turn the answer into √2 × the spacing
    import cv2
    from scipy.spatial import cKDTree

    from vocalgrid.toolkit.evaluation.synthetic_video import faint_dot_frame
    from vocalgrid.toolkit.geometry import Plane, hle_rig

    rig = hle_rig()
    right, diagonal = 0, 0
    for seed in range(10):
        rng = np.random.default_rng(seed)
        hits = rig.beam_hits(Plane.at_depth(rng.uniform(45.0, 80.0)))
        uv = hits.uv_px[hits.inside]
        image = faint_dot_frame(uv[rng.random(len(uv)) < 0.4], rng=seed).astype(float)
        texture = cv2.GaussianBlur(rng.normal(size=image.shape), (0, 0), 3.0)
        image = np.clip(image + 6.0 * texture / texture.std(), 0, 255).astype(np.uint8)
        distance, _ = cKDTree(uv).query(uv, k=2)
        ratio = estimate_dot_spacing_px(image, rig=rig) / np.median(distance[:, 1])
        right += abs(ratio - 1.0) < 0.15
        diagonal += abs(ratio - np.sqrt(2.0)) < 0.1
    assert diagonal == 0  # the old rule: 3 of 10 came out √2 too large
    assert right >= 5  # measured 6 of 10 (the old rule 3); the others land near the search range's low end


@pytest.mark.parametrize(
    "name", ["invivo-real-turned-3.png", "invivo-real-turned-10.png", "invivo-real-turned-22.png"]
)
def test_spacing_without_a_rig_on_realistic_renders(name):
    # textured, noisy renders (tests/data/renders/SOURCE.md) on which the spectrum alone gave 4.2, 39 and 6.5
    # px: the lattice scan finds the band of the dots' lattice and the answer is the mean lattice step
    import json
    from pathlib import Path

    import cv2

    folder = Path(__file__).resolve().parents[1] / "data" / "renders"
    truth = json.loads((folder / "truth.json").read_text())[name]
    image = cv2.imread(str(folder / name), cv2.IMREAD_GRAYSCALE)
    spacing = estimate_dot_spacing_px(image)
    # the mean lattice step is a little longer than the nearest-neighbour distance (measured 1.02–1.06 ×)
    assert 0.97 < spacing / truth["median_neighbour_distance_px"] < 1.1
    assert (
        abs(truth["spectrum_alone_px"] / truth["median_neighbour_distance_px"] - 1.0) > 0.2
    )  # what it fixes


def test_video_spacing_is_the_median_of_the_frames_estimates():
    from vocalgrid.toolkit.detection import estimate_video_spacing_px
    from vocalgrid.toolkit.evaluation.synthetic_video import faint_dot_frame
    from vocalgrid.toolkit.geometry import Plane, hle_rig

    rig = hle_rig()
    frames = []
    for depth in (50.0, 60.0, 70.0):
        hits = rig.beam_hits(Plane.at_depth(depth))
        frames.append(faint_dot_frame(hits.uv_px[hits.inside], rng=int(depth)))
    each = [estimate_dot_spacing_px(frame, rig=rig) for frame in frames]
    assert each[0] != each[2]  # the depths give different spacings
    for workers in (1, 2):
        assert estimate_video_spacing_px(frames, rig=rig, workers=workers) == float(np.median(each))
    assert np.isnan(estimate_video_spacing_px([np.full((64, 64), 30, np.uint8)] * 2))
    with pytest.raises(ValueError, match="same size"):
        estimate_video_spacing_px([frames[0], frames[0][:100]])


def _lattice_with_faint_part(seed=0):
    """A lattice turned by 12° (spacing 10 px): bright dots in the upper part, faint ones (a fifth of the
    brightness) in the lower part, and as many faint texture blobs off the lattice as faint dots."""
    rng = np.random.default_rng(seed)
    shape = (160, 140)
    rows, cols = np.mgrid[0 : shape[0], 0 : shape[1]]
    turn = np.radians(12.0)
    a = 10.0 * np.array([np.cos(turn), np.sin(turn)])
    b = 10.0 * np.array([-np.sin(turn), np.cos(turn)])
    points = np.array([(70.3, 20.6) + i * a + j * b for i in range(-9, 10) for j in range(-2, 16)])
    points = points[
        (points[:, 0] > 12)
        & (points[:, 0] < shape[1] - 12)
        & (points[:, 1] > 12)
        & (points[:, 1] < shape[0] - 12)
    ]
    faint = points[:, 1] > 80
    blobs = []
    while len(blobs) < faint.sum():
        p = rng.uniform((12, 82), (shape[1] - 12, shape[0] - 12))
        if np.min(np.linalg.norm(points - p, axis=1)) > 4.0 and all(
            np.linalg.norm(q - p) > 5.0 for q in blobs
        ):
            blobs.append(p)
    blobs = np.array(blobs)
    image = np.full(shape, 40.0)
    for (u, v), amplitude in zip(
        np.vstack([points, blobs]), np.r_[np.where(faint, 30.0, 150.0), np.full(len(blobs), 30.0)]
    ):
        image += amplitude * np.exp(-((cols - u) ** 2 + (rows - v) ** 2) / (2 * 1.5**2))
    image += rng.normal(0, 2.0, shape)
    return np.clip(image, 0, 255).astype(np.uint8), points, faint, blobs, np.array([a, b])


def test_lattice_basis_recovers_the_steps_of_a_turned_lattice():
    from vocalgrid.toolkit.detection.lattice import lattice_basis

    _, points, _, _, steps = _lattice_with_faint_part()
    basis = lattice_basis(points, 10.0)
    for step in steps:  # each true step is one of the two found, up to sign
        assert (
            min(np.linalg.norm(basis - step, axis=1).min(), np.linalg.norm(basis + step, axis=1).min()) < 0.05
        )
    assert lattice_basis(points[:5], 10.0) is None


def test_lattice_support_keeps_faint_dots_on_the_lattice_and_not_the_texture():
    frame, points, faint, blobs, _ = _lattice_with_faint_part()
    plain = detect_dots(frame, spacing_px=10.0, lattice_support=False)
    grown = detect_dots(frame, spacing_px=10.0)  # lattice_support=True, the default
    every = detect_dots(frame, spacing_px=10.0, adaptive_threshold=False)  # every maximum above the noise

    def share_found(found, truth):
        return float(np.mean(np.min(np.linalg.norm(truth[:, None] - found[None], axis=-1), axis=1) < 1.0))

    # Otsu's split keeps the bright dots only; the faint dots share the weak population with the blobs
    assert share_found(plain.uv_px, points[~faint]) == 1.0
    assert share_found(plain.uv_px, points[faint]) < 0.2
    # without the split, most faint dots come back, and half the blobs with them (some faint dots lose their
    # maximum to a blob beside them)
    assert share_found(every.uv_px, points[faint]) > 0.75 and share_found(every.uv_px, blobs) > 0.3
    # the lattice of the bright dots brings back nearly all of those faint dots, and not the blobs
    assert share_found(grown.uv_px, points[~faint]) == 1.0
    assert share_found(grown.uv_px, points[faint]) >= 0.9 * share_found(every.uv_px, points[faint])
    assert share_found(grown.uv_px, blobs) < 0.05


def test_faint_dots_the_lattice_kept_are_followed_into_the_next_frames():
    from vocalgrid.toolkit.detection import detect_dots_video

    frame, points, faint, _, _ = _lattice_with_faint_part()
    key, followed = detect_dots_video(np.stack([frame, frame]), spacing_px=10.0, keyframe_every=2)
    assert len(followed) == len(key)  # the same frame again: every dot of the key frame is still seen
    distance = np.min(np.linalg.norm(followed.uv_px[:, None] - key.uv_px[None], axis=-1), axis=1)
    # the follower's fixed-window centroid, not the detector's (a faint dot beside a blob moves most)
    assert np.median(distance) < 0.05 and distance.max() < 1.0
