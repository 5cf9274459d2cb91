"""``vocalgrid rig fit``: the rig as it was when a recording was made, fitted to the recording itself.

Real rigs move between calibration and recording: the LPU rolls and tilts a little in its mount, the sensor
is read out with another crop. The labeller finds that change from the frames (the lattice's orientation
gives the roll; the dots' epipolar residuals the rest, :func:`vocalgrid.toolkit.labelling.label_frame`), as a
turn of the LPU about its origin. :func:`fit_rig` runs it on a recording and returns the fitted rig with
what moved; ``vocalgrid rig fit RECORDING --rig hle --out fitted.json`` writes that rig for reuse
(``vocalgrid label RECORDING --rig fitted.json`` then labels without a correction of its own).
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from vocalgrid.toolkit.geometry import Rig
from vocalgrid.toolkit.labelling import MAX_LPU_CORRECTION_RAD, EpipolarGeometry, corrected_rig
from vocalgrid.toolkit.labelling.roll import MAX_ROLL_DEG, lpu_axis
from vocalgrid.toolkit.tracking import Anchor

__all__ = ["RigFit", "describe_correction", "what_moved", "fit_rig", "SEARCHED"]

#: What the fit searches, in words (for the messages that say it found nothing).
SEARCHED = (
    f"an LPU roll up to ±{MAX_ROLL_DEG:g}° about its axis and a further turn up to "
    f"±{math.degrees(MAX_LPU_CORRECTION_RAD):.1f}° about any axis (a tilt, or the crop offset of a sensor "
    "read out otherwise, which looks the same)"
)


def describe_correction(
    rig: Rig, rotation_rad: tuple[float, float, float] | np.ndarray
) -> tuple[float, float, float]:
    """An LPU turn (rotation vector, camera frame) in the words of what moves: ``(roll_deg, tilt_deg,
    shift_px)``. The roll is its part about the LPU's central axis (signed), the tilt the rest (its size);
    ``shift_px`` is how far the tilt moves the dots in the image (fx · tilt), the crop offset it stands
    for."""
    turn = np.asarray(rotation_rad, dtype=float).reshape(3)
    axis = lpu_axis(rig)
    roll = float(turn @ axis)
    tilt = float(np.linalg.norm(turn - roll * axis))
    return math.degrees(roll), math.degrees(tilt), tilt * 0.5 * (rig.camera.fx_px + rig.camera.fy_px)


def what_moved(rig: Rig, labelled: Any) -> dict[str, float]:
    """A labelling's LPU correction in the words of what moves: ``lpu_roll_deg``, ``lpu_tilt_deg``,
    ``lpu_shift_px`` (:func:`describe_correction`), and the labelled frame's median epipolar residual with
    ``rig`` as given and as corrected (``residual_before_px``, ``residual_after_px``; NaN without labels).
    ``labelled`` is a
    :class:`~vocalgrid.toolkit.tracking.StreamedLabels` (or anything with its ``lpu_correction_rad``,
    ``start_uv_px`` and ``start_beam_index``)."""
    correction = labelled.lpu_correction_rad
    roll, tilt, shift = describe_correction(rig, correction)
    uv, beams = labelled.start_uv_px, labelled.start_beam_index
    on = beams >= 0
    before = EpipolarGeometry(rig).label_residual_px(uv, beams)[on]
    after = EpipolarGeometry(corrected_rig(rig, correction)).label_residual_px(uv, beams)[on]
    return {"lpu_roll_deg": roll, "lpu_tilt_deg": tilt, "lpu_shift_px": shift,
            "residual_before_px": float(np.nanmedian(before)) if before.size else math.nan,
            "residual_after_px": float(np.nanmedian(after)) if after.size else math.nan}


@dataclass(frozen=True)
class RigFit:
    """A rig fitted to a recording.

    Attributes
    ----------
    rig : Rig
        The fitted rig (the published one with its LPU turned by ``lpu_correction_rad``).
    lpu_correction_rad : (3,) float
        The turn (rotation vector, rad, camera frame) about the LPU origin.
    lpu_roll_deg, lpu_tilt_deg, lpu_shift_px : float
        That turn in the words of what moves (:func:`describe_correction`).
    residual_before_px, residual_after_px : float
        Median distance of the labelled dots from their beams' epipolar lines, with the published rig and with
        the fitted one (undistorted px).
    dots : int
        Labelled dots of the frame it was fitted on.
    frame : int
        That frame.
    index_confidence : float
        Calibrated confidence of the grid index the fit rests on
        (:mod:`vocalgrid.toolkit.labelling.confidence`; 1 when an anchor fixed it).
    median_depth_mm : float
        Median camera depth of those dots with the fitted rig (NaN when none): outside the depths at which
        laryngoscopes film (:data:`vocalgrid.workflows.label_report.WORKING_DEPTH_MM`) the rig is likely not
        the video's.
    seconds : float
        Wall time of the fit.
    """

    rig: Rig
    lpu_correction_rad: tuple[float, float, float]
    lpu_roll_deg: float
    lpu_tilt_deg: float
    lpu_shift_px: float
    residual_before_px: float
    residual_after_px: float
    dots: int
    frame: int
    index_confidence: float
    median_depth_mm: float
    seconds: float

    def as_dict(self) -> dict[str, Any]:
        """Everything but the rig, JSON-ready."""
        record = asdict(self)
        record.pop("rig")
        record["lpu_correction_rad"] = list(self.lpu_correction_rad)
        return record


class _Discard:
    """A label sink that keeps nothing (the fit needs the start frame's labels, which come back anyway)."""

    def segmentation(self, *args: Any) -> None:
        pass

    def tracks(self, *args: Any) -> None:
        pass


def fit_rig(
    frames: Any,
    rig: Rig,
    *,
    depth_range_mm: tuple[float, float] | None = None,
    anchor: Anchor | None = None,
    min_confidence: float | None = None,
    workers: int | None = None,
    progress: Callable[[str, int, int], None] | None = None,
) -> RigFit:
    """Fit ``rig`` to the video ``frames`` (F, H, W): label it
    as :func:`vocalgrid.toolkit.tracking.label_video_stream` does and take the LPU turn its labels need.

    Raises ``ValueError`` when no rig within :data:`SEARCHED` fits (the message says so) or the video shows
    no laser pattern.
    """
    from vocalgrid.toolkit.labelling.confidence import calibrated_index_confidence
    from vocalgrid.toolkit.tracking import label_video_stream

    started = time.perf_counter()
    try:
        result = label_video_stream(
            frames,
            rig,
            _Discard(),
            depth_range_mm=depth_range_mm,
            anchor=anchor,
            min_confidence=min_confidence,
            workers=workers,
            progress=progress,
        )
    except ValueError as error:
        if str(error).startswith("empty frames"):
            raise
        raise ValueError(
            f"no rig within the range searched ({SEARCHED}) fits this recording: {error}"
        ) from None
    correction = tuple(float(v) for v in result.lpu_correction_rad)
    return RigFit(
        rig=corrected_rig(rig, correction),
        lpu_correction_rad=correction,
        **what_moved(rig, result),  # type: ignore[arg-type]
        dots=int((result.start_beam_index >= 0).sum()),
        frame=int(result.start_frame),
        index_confidence=1.0 if anchor is not None else calibrated_index_confidence(result.offset_confidence),
        median_depth_mm=result.median_depth_mm(),
        seconds=time.perf_counter() - started,
    )


def fit_rig_file(
    input_path: os.PathLike[str] | str, rig: Rig | None, rig_source: str | None = None, **options: Any
) -> tuple[RigFit, str]:
    """:func:`fit_rig` on a recording file (any input ``vocalgrid label`` takes); with ``rig`` None the
    recording's own or the HLE calibration beside it. Returns the fit and where the published rig came
    from."""
    from vocalgrid.datasets.video import open_video
    from vocalgrid.workflows.rigs import resolve_rig

    input_path = Path(input_path)
    video = open_video(input_path, lazy=True)
    try:
        published, source = resolve_rig(input_path, video.rig, video.frames.shape[1:], rig, rig_source)
        return fit_rig(video.frames, published, **options), source
    finally:
        if hasattr(video.frames, "close"):
            video.frames.close()
