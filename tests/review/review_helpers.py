"""Helpers of the review page's tests (a module of its own: several test folders have a conftest).

The recording is the numpy synthetic video of the HLE grid (:func:`synthetic_laser_video`: every dot's beam
and centre known), labelled as ``vocalgrid label`` labels it; ``wrong.h5`` is the same labels with every dot's
beam moved by one column (the labeller's index one beam off), written through the review session itself.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from vocalgrid.datasets import Sequence, SequenceWriter, write_sequence
from vocalgrid.toolkit.evaluation.labelling import score_labelling
from vocalgrid.toolkit.evaluation.synthetic_video import synthetic_laser_video
from vocalgrid.toolkit.geometry import hle_rig

N_FRAMES = 12


def make_recording(folder: Path, n_frames: int = N_FRAMES) -> dict:
    from vocalgrid.workflows.label import label_file
    from vocalgrid.workflows.review import ReviewSession

    rig = hle_rig()
    video = synthetic_laser_video(rig, n_frames, rng=11)
    clip = folder / "clip.h5"
    with SequenceWriter(clip, rig=rig, n_frames=n_frames, fps=video.fps) as writer:
        for f, frame in enumerate(video.frames):
            writer.write_frame(f, frame)
    labels = folder / "labels.h5"
    label_file(clip, labels, workers=1)
    wrong = folder / "wrong.h5"
    with ReviewSession.open(labels, clip) as session:
        session.apply({"op": "shift", "dx": 1, "dy": 0})
        session.save(wrong)
    return {
        "folder": folder,
        "video": clip,
        "labels": labels,
        "wrong": wrong,
        "truth_uv_px": video.beam_uv_px,
    }


def l1_against_truth(uv_px: np.ndarray, truth_uv_px: np.ndarray) -> tuple[float, int]:
    """Mean L1 grid error (beams) of labelled dots ``uv_px`` (F, X, Y, 2) against the true dots, over all
    frames, and how many dots were matched."""
    total, matched = 0.0, 0
    for f in range(len(truth_uv_px)):
        uv = uv_px[f].reshape(-1, 2)
        beams = np.flatnonzero(np.all(np.isfinite(uv), axis=-1))
        score = score_labelling(uv[beams], beams, truth_uv_px[f], n_rois=0)
        if score.n_labelled:
            total += score.l1_mean * score.n_labelled
            matched += score.n_labelled
    return (total / matched if matched else float("nan")), matched


def make_long_recording(folder: Path, labels: Path, n_frames: int = 16_000) -> tuple[Path, Path]:
    """A sequence and a labels file of ``n_frames`` frames, written cheaply: only the first block of frames is
    stored (HDF5 reads the chunks never written as black frames), the dots repeat the 64-frame block of the
    short recording's ``labels``, and no glottis mask is written (closed everywhere)."""
    import h5py
    from vocalgrid.datasets._files import provenance
    from vocalgrid.datasets.fingerprint import frames_fingerprint
    from vocalgrid.datasets.labels import LabelsWriter, read_labels
    from vocalgrid.toolkit.tracking import Tracks

    short = read_labels(labels)
    rig, block = short.rig, 64
    video = synthetic_laser_video(hle_rig(), block, rng=11)
    sequence = write_sequence(
        folder / "long-video.h5", Sequence(frames=video.frames[:1], fps=video.fps, rig=hle_rig(), gt={})
    )
    with h5py.File(
        sequence, "a"
    ) as f:  # the frames dataset made long, its chunks left unwritten past the first block
        attrs = dict(f["frames"].attrs)
        height, width = video.frames.shape[1:]
        del f["frames"]
        frames = f.create_dataset(
            "frames", (n_frames, height, width), np.uint8, chunks=(1, height, width), compression="gzip"
        )
        frames.attrs.update(attrs)
        frames[:block] = video.frames
        fingerprint = frames_fingerprint(frames)
    t = short.tracks
    picks = np.arange(block) % t.n_frames
    tracks = Tracks(
        uv_px=t.uv_px[picks],
        xyz_mm=t.xyz_mm[picks],
        valid=t.valid[picks],
        residual_px=t.residual_px[picks],
        gap_mm=t.gap_mm[picks],
        start_frame=0,
    )
    out = folder / "long-labels.h5"
    with LabelsWriter(
        out,
        rig=rig,
        n_frames=n_frames,
        method="ours",
        fps=video.fps,
        provenance_record=provenance(extra={"video": str(sequence)}),
        frames_fingerprint=fingerprint,
    ) as writer:
        for a in range(0, n_frames, block):
            n = min(block, n_frames - a)
            writer.tracks(
                a,
                Tracks(
                    uv_px=tracks.uv_px[:n],
                    xyz_mm=tracks.xyz_mm[:n],
                    valid=tracks.valid[:n],
                    residual_px=tracks.residual_px[:n],
                    gap_mm=tracks.gap_mm[:n],
                    start_frame=0,
                ),
            )
        writer.close(
            start_frame=0, roi_mask=np.ones(rig.camera.image_shape, bool), threshold=20.0, closed_frame=0
        )
    with h5py.File(out, "a") as f:
        f["glottal_area_px"][:] = 0.0
    return out, sequence
