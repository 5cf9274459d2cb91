"""Chunked reconstruction (issue 15): working a block of frames at a time gives today's whole-sequence results."""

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
    args = dict(fps=4000.0, midline_uv_px=labels.segmentation.midline_px, glottis_mask=labels.segmentation.masks, frames=frames)
    whole = reconstruct_labels(labels.tracks.uv_px, rig, chunk_frames=None, **args)
    chunked = reconstruct_labels(labels.tracks.uv_px, rig, chunk_frames=16, **args)
    assert whole.surfaces.fitted.sum() > 40
    for name in ("left", "right"):
        a, b = whole.surfaces.folds[name], chunked.surfaces.folds[name]
        np.testing.assert_array_equal(a.fitted, b.fitted)
        np.testing.assert_array_equal(a.n_points, b.n_points)
        np.testing.assert_allclose(a.control_net_vf_mm, b.control_net_vf_mm, rtol=0, atol=1e-9)
        np.testing.assert_allclose(whole.confidence.dot_distance_mm[name], chunked.confidence.dot_distance_mm[name], atol=1e-5, equal_nan=True)
        np.testing.assert_array_equal(whole.confidence.seen[name], chunked.confidence.seen[name])
    assert whole.measurements.series.keys() == chunked.measurements.series.keys()
    for key, series in whole.measurements.series.items():
        np.testing.assert_allclose(series, chunked.measurements.series[key], rtol=0, atol=1e-9, equal_nan=True, err_msg=key)
    for key, value in whole.measurements.summary.items():
        np.testing.assert_allclose(value, chunked.measurements.summary[key], rtol=0, atol=1e-7, equal_nan=True, err_msg=key)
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
        np.testing.assert_array_equal(plain.surfaces.folds[name].control_net_vf_mm, lazy.surfaces.folds[name].control_net_vf_mm)
