"""Chunked reconstruction (issue 15): working a block of frames at a time gives today's whole-sequence
results."""

import numpy as np
import pytest
from vocalgrid.toolkit.evaluation.synthetic_video import synthetic_laser_video
from vocalgrid.toolkit.geometry import hle_rig
from vocalgrid.toolkit.reconstruction import reconstruct_labels
from vocalgrid.toolkit.reconstruction.pipeline import PackedMasks
from vocalgrid.toolkit.tracking import label_video


@pytest.fixture(scope="module")
def labelled():
    rig = hle_rig()
    video = synthetic_laser_video(rig, 60, drift_mm_per_s=0.0, rng=0)
    result = label_video(video.frames, rig)
    return rig, video.frames, result


def test_chunks_of_16_frames_equal_the_whole_sequence(labelled):
    rig, frames, labels = labelled
    args = dict(
        fps=4000.0,
        midline_uv_px=labels.segmentation.midline_px,
        glottis_mask=labels.segmentation.masks,
        frames=frames,
    )
    whole = reconstruct_labels(labels.tracks.uv_px, rig, chunk_frames=None, **args)
    chunked = reconstruct_labels(labels.tracks.uv_px, rig, chunk_frames=16, **args)
    assert whole.surfaces.fitted.sum() > 40
    for name in ("left", "right"):
        a, b = whole.surfaces.folds[name], chunked.surfaces.folds[name]
        np.testing.assert_array_equal(a.fitted, b.fitted)
        np.testing.assert_array_equal(a.n_points, b.n_points)
        np.testing.assert_allclose(a.control_net_vf_mm, b.control_net_vf_mm, rtol=0, atol=1e-9)
        np.testing.assert_allclose(
            whole.confidence.dot_distance_mm[name],
            chunked.confidence.dot_distance_mm[name],
            atol=1e-5,
            equal_nan=True,
        )
        np.testing.assert_array_equal(whole.confidence.seen[name], chunked.confidence.seen[name])
    assert whole.measurements.series.keys() == chunked.measurements.series.keys()
    for key, series in whole.measurements.series.items():
        np.testing.assert_allclose(
            series, chunked.measurements.series[key], rtol=0, atol=1e-9, equal_nan=True, err_msg=key
        )
    for key, value in whole.measurements.summary.items():
        np.testing.assert_allclose(
            value, chunked.measurements.summary[key], rtol=0, atol=1e-7, equal_nan=True, err_msg=key
        )
    np.testing.assert_array_equal(np.asarray(whole.fold_mask), np.asarray(chunked.fold_mask))


def test_lazy_masks_give_the_same_fit_as_arrays(labelled):
    rig, frames, labels = labelled
    masks = labels.segmentation.masks
    packed = PackedMasks(*masks.shape)
    packed.put(0, masks)
    np.testing.assert_array_equal(np.asarray(packed), masks)
    args = dict(fps=4000.0, chunk_frames=16, with_confidence=False)
    plain = reconstruct_labels(labels.tracks.uv_px, rig, glottis_mask=masks, **args)
    lazy = reconstruct_labels(labels.tracks.uv_px, rig, glottis_mask=packed, **args)
    for name in ("left", "right"):
        np.testing.assert_array_equal(
            plain.surfaces.folds[name].control_net_vf_mm, lazy.surfaces.folds[name].control_net_vf_mm
        )


class _ReadCounter:
    """A lazy ``(F, X, Y, 2)`` array (like an HDF5 dataset): ``shape`` and slices, recording the largest
    read."""

    def __init__(self, array: np.ndarray) -> None:
        self._array, self.shape, self.largest = array, array.shape, 0

    def __len__(self) -> int:
        return self.shape[0]

    def __getitem__(self, index):
        part = self._array[index]
        self.largest = max(self.largest, len(part))
        return part


def test_lazy_dots_are_read_a_block_at_a_time_with_the_same_fit(labelled):
    rig, frames, labels = labelled
    args = dict(
        fps=4000.0,
        midline_uv_px=labels.segmentation.midline_px,
        glottis_mask=labels.segmentation.masks,
        frames=frames,
        chunk_frames=16,
        with_confidence=False,
    )
    plain = reconstruct_labels(labels.tracks.uv_px, rig, **args)
    lazy_uv = _ReadCounter(labels.tracks.uv_px)
    lazy = reconstruct_labels(lazy_uv, rig, **args)
    assert 0 < lazy_uv.largest <= 16  # never the whole sequence's dots
    np.testing.assert_array_equal(plain.beam_xyz_mm, lazy.beam_xyz_mm)
    for name in ("left", "right"):
        np.testing.assert_array_equal(
            plain.surfaces.folds[name].control_net_vf_mm, lazy.surfaces.folds[name].control_net_vf_mm
        )
    for key, series in plain.measurements.series.items():
        np.testing.assert_array_equal(series, lazy.measurements.series[key], err_msg=key)


def test_the_fundamental_scan_memory_does_not_grow_with_the_record(monkeypatch):
    """The 2000-frequency periodogram of the glottal area held (frequencies × frames × 3) design matrices:
    ~1.8 GB on a 16,000-frame recording (the peak of issue 15). In blocks of frequencies it stays bounded,
    same result."""
    import tracemalloc

    from vocalgrid.toolkit.reconstruction import fundamental, measurements

    fps = 4000.0
    t = np.arange(4000) / fps
    signal = 1.5 * np.cos(2 * np.pi * 131.0 * t + 0.3) + 0.05 * np.random.default_rng(0).standard_normal(
        len(t)
    )
    signal[::97] = np.nan
    tracemalloc.start()
    try:
        blocked = fundamental(signal, fps)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < 120e6  # all 2000 frequencies at once: ~450 MB for these 4,000 frames
    assert blocked[0] == pytest.approx(131.0, rel=1e-3)
    monkeypatch.setattr(measurements, "_ENERGY_BLOCK_ELEMENTS", 2**40)  # every frequency in one block
    assert fundamental(signal, fps) == blocked  # identical, not only close


def test_the_cycle_gif_is_encoded_from_frames_rendered_one_at_a_time(tmp_path, monkeypatch):
    """``write_gif`` takes a generator and keeps neither the RGB renders it has encoded nor their RGB images
    (a cycle is up to 48 renders of 640 × 480); the file is byte for byte the one written from a list."""
    import gc
    import weakref

    from PIL import Image
    from vocalgrid.workflows.pictures import write_gif

    rng = np.random.default_rng(1)
    pictures = [np.clip(rng.normal(128, 40, (40, 56, 3)), 0, 255).astype(np.uint8) for _ in range(6)]
    alive: list[weakref.ref] = []  # every render and every RGB image made of one
    most_alive = 0
    fromarray = Image.fromarray

    def tracked_fromarray(*args, **kwargs):
        image = fromarray(*args, **kwargs)
        alive.append(weakref.ref(image))
        return image

    monkeypatch.setattr(Image, "fromarray", tracked_fromarray)

    def rendered():
        nonlocal most_alive
        for picture in pictures:
            gc.collect()
            most_alive = max(most_alive, sum(ref() is not None for ref in alive))
            frame = picture.copy()  # a fresh render, referenced only by the writer
            alive.append(weakref.ref(frame))
            yield frame
            del frame

    write_gif(tmp_path / "streamed.gif", rendered(), duration_ms=40)
    assert most_alive <= 3  # the first frame's image (kept by the encoder) and the one being encoded
    monkeypatch.setattr(Image, "fromarray", fromarray)
    write_gif(tmp_path / "listed.gif", pictures, duration_ms=40)
    assert (tmp_path / "streamed.gif").read_bytes() == (tmp_path / "listed.gif").read_bytes()
