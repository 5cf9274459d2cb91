"""Reconstruct a recording from files: find its rig and labels (or run the labeller), fit the BM5 surfaces,
and write ``surfaces.h5``, ``measurements.csv``, ``summary.json``, meshes and pictures (``vocalgrid
reconstruct``). The array-level chain is :func:`vocalgrid.toolkit.reconstruction.reconstruct_labels`."""

from __future__ import annotations

import contextlib
import dataclasses
import fnmatch
import logging
import os
import tempfile
from collections.abc import Callable, Collection
from dataclasses import dataclass
from pathlib import Path, PurePosixPath
from typing import Any

import numpy as np
from vocalgrid.datasets.files import (
    FileFormatError,
    OutputPathError,
    StagedFolder,
    check_output_folder,
    damaged_file_error,
    provenance,
    refuse_input_as_output,
    refuse_links_out_of,
    write_json,
)
from vocalgrid.datasets.fingerprint import check_fingerprint, frames_fingerprint
from vocalgrid.datasets.hle_dataset import files_read_beside, read_manual_labels, rig_beside
from vocalgrid.datasets.labels import LABELS_FORMAT, read_labels
from vocalgrid.datasets.rig_files import DEFAULT_IMAGE_SIZE_PX, rig_to_dict
from vocalgrid.datasets.sequence import LABEL_CODES, SequenceFile
from vocalgrid.datasets.surfaces import MESH_KINDS, write_measurements_csv, write_meshes, write_surfaces
from vocalgrid.datasets.frame_rate import DEFAULT_FPS as FRAME_RATE_DEFAULT
from vocalgrid.datasets.frame_rate import (
    FrameRate,
    check_fps,
    json_frame_rate,
    resolve_frame_rate,
    stated_frame_rate,
)
from vocalgrid.datasets.video import IMAGE_SUFFIXES, open_video
from vocalgrid.toolkit.geometry import Rig
from vocalgrid.toolkit.reconstruction import (
    FitOptions,
    Reconstruction,
    StreamedConfidence,
    reconstruct_labels,
)
from vocalgrid.toolkit.reconstruction.pipeline import release_freed_memory
from vocalgrid.toolkit.tracking import label_video

__all__ = [
    "DEFAULT_FPS",
    "OUTPUT_PATTERNS",
    "OUTPUTS_MANIFEST",
    "ReconstructResult",
    "load_inputs",
    "read_previous_outputs",
    "reconstruct",
    "remove_previous_outputs",
    "OUTPUT_FOLDERS",
    "check_output_targets",
]

logger = logging.getLogger(__name__)

#: Frame rate assumed for videos and labels files that do not state one (the high-speed camera's;
#: :data:`vocalgrid.datasets.frame_rate.DEFAULT_FPS`).
DEFAULT_FPS = FRAME_RATE_DEFAULT


@dataclass(frozen=True, eq=False)
class ReconstructResult:
    """What :func:`reconstruct` did: the reconstruction (surfaces, measurements, points) and the files
    written; ``rig`` the rig it triangulated with, ``rig_source`` which that is (in words),
    ``lpu_correction_rad`` the labeller's LPU correction it includes (zeros: none), ``warnings`` for the user
    (one line each)."""

    result: Reconstruction
    paths: list[Path]
    rig: Rig | None = None
    rig_source: str = ""
    lpu_correction_rad: tuple[float, float, float] = (0.0, 0.0, 0.0)
    warnings: tuple[str, ...] = ()
    #: the frame rate the measurements use, and where it came from; the note where ``fps`` overrode the
    #: input's
    frame_rate: FrameRate | None = None
    fps_overridden: str | None = None

    @property
    def reconstruction(self):
        return self.result.surfaces

    @property
    def measurements(self):
        return self.result.measurements

    @property
    def points_of_interest(self):
        return self.result.points_of_interest

    @property
    def beam_xyz_mm(self) -> np.ndarray:
        return self.result.beam_xyz_mm

    @property
    def fit_seconds(self) -> float:
        return self.result.fit_seconds


def frame_rate_of(
    source: os.PathLike[str] | str, given: float | None = None, labels: str | None = None
) -> tuple[FrameRate, str | None]:
    """The frame rate to reconstruct ``source`` with, and where it came from
    (:func:`vocalgrid.datasets.frame_rate.resolve_frame_rate`): ``given`` wins; else a sequence's
    ``frames.attrs.fps``, our labels file's ``fps``, an HLE JSON's ``RecordedFrameRateHz``, or what a video
    states; else what the ``labels`` file states (``vocalgrid label --fps`` stores it); else
    :data:`DEFAULT_FPS`, assumed. The second value is the note where ``given`` overrides a stated rate."""
    stated, note = _stated_rate(Path(source))
    if stated is None and labels not in (None, "gt"):
        from_labels, labels_note = _stated_rate(Path(labels))
        if from_labels is not None:
            stated, note = from_labels, labels_note
    return resolve_frame_rate(stated, note, given)


def _stated_rate(source: Path) -> tuple[float | None, str]:
    kind = _labels_file_kind(source)
    if kind == "json":
        stated = json_frame_rate(source)
        note = (
            f"RecordedFrameRateHz of {source.name}"
            if stated is not None
            else f"{source.name} has no RecordedFrameRateHz"
        )
    elif kind == "labels":
        stated = read_labels_header(source)["fps_stated"]
        note = (
            f"the fps of {source.name}"
            if stated is not None
            else f"{source.name} states no frame rate (its video stated none)"
        )
    elif kind == "sequence":
        with SequenceFile(source) as seq:
            stated, note = seq.fps, f"frames.attrs.fps of {source.name}"
    else:
        stated, note = stated_frame_rate(
            source,
            "png" if source.is_dir() else "image" if source.suffix.lower() in IMAGE_SUFFIXES else "video",
        )
    return stated, note


def _require_midline(source: Path, labels: str | None, midline: Any) -> None:
    """Refuse labels whose glottal midline is NaN in every frame: it sets each frame's vocal-fold axes, so no
    frame could be fitted (the message names the file and its field, not the fewest points)."""
    if midline is None:
        return
    midline = np.asarray(midline, dtype=float)
    if not midline.size or np.isfinite(midline).any():
        return
    if labels is None and _labels_file_kind(source) not in ("json", "labels"):
        raise ValueError(
            f"{source}: our labeller's glottis segmentation found the glottis open in none of its "
            f"{len(midline)} frames, so there is no glottal midline to set the vocal-fold axes and no frame "
            "can be fitted"
        )
    path = source if labels in (None, "gt") else Path(labels)
    field = "GlottalMidline" if path.suffix.lower() == ".json" else "glottal_midline_px"
    raise FileFormatError(
        path,
        field,
        f"is NaN in every frame (all {len(midline)}): the glottal midline sets each frame's "
        "vocal-fold axes, so no frame can be fitted (a midline is needed in the frames where the glottis is "
        "open)",
    )


def _labels_file_kind(path: Path) -> str:
    """``"json"`` (HLE layout), ``"labels"`` (our labels HDF5), ``"sequence"`` or ``"video"``."""
    if path.suffix.lower() == ".json":
        return "json"
    if path.suffix.lower() in (".h5", ".hdf5") and path.is_file():
        import h5py

        try:
            with h5py.File(path, "r") as handle:
                fmt = handle.attrs.get("format")
        except OSError as error:
            raise FileFormatError(path, None, f"not a readable HDF5 file: {error}") from None
        except (RuntimeError, KeyError) as error:
            raise damaged_file_error(path, error) from None
        fmt = fmt.decode() if isinstance(fmt, bytes) else fmt
        return "labels" if fmt == LABELS_FORMAT else "sequence"
    return "video"


def _labels_from(path: Path, rig: Rig | None, n_frames: int | None) -> dict[str, Any]:
    """Dots, glottis masks and midlines of a labels file (HLE JSON or our labels HDF5), in ``rig``'s grid
    (ours also: their rig, LPU correction and the video's fingerprint)."""
    if _labels_file_kind(path) == "json":
        manual = read_manual_labels(
            path, grid_shape=rig.grid_shape, image_shape=rig.camera.image_shape, n_frames=n_frames
        )
        # (the fingerprint vocalgrid label stores in its JSON; None in HLE files: checked, or warned of, all
        # the same)
        return {
            "beam_uv_px": manual.beam_uv_px,
            "midline_uv_px": manual.glottal_midline_px,
            "glottis_mask": manual.glottis_masks,
            "frames_fingerprint": manual.frames_fingerprint,
        }
    stored = read_labels(path)
    rig = rig or stored.rig
    if stored.rig.grid_shape != rig.grid_shape:
        raise FileFormatError(
            path, "rig", f"labels are for a {stored.rig.grid_shape} grid, the rig has {rig.grid_shape}"
        )
    if n_frames is not None and stored.tracks.uv_px.shape[0] != n_frames:
        raise FileFormatError(
            path, "beam_uv_px", f"has {stored.tracks.uv_px.shape[0]} frames, the video {n_frames}"
        )
    return {
        "beam_uv_px": stored.tracks.uv_px,
        "midline_uv_px": stored.segmentation.midline_px,
        "glottis_mask": stored.segmentation.masks,
        "labels_rig": stored.rig,
        "lpu_correction_rad": stored.lpu_correction_rad,
        "frames_fingerprint": stored.frames_fingerprint,
    }


def _run_labeller(frames: np.ndarray, rig: Rig) -> dict[str, Any]:
    from vocalgrid.toolkit.labelling import corrected_rig

    result = label_video(frames, rig)
    return {
        "beam_uv_px": result.tracks.uv_px,
        "midline_uv_px": result.segmentation.midline_px,
        "glottis_mask": result.segmentation.masks,
        "labels_rig": corrected_rig(rig, result.lpu_correction_rad),
        "lpu_correction_rad": result.lpu_correction_rad,
    }


def same_rig(a: Rig, b: Rig) -> bool:
    """Whether two rigs are the same camera and LPU, to rounding (a rig read back from a file, a turn
    undone)."""
    ca, cb = a.camera, b.camera
    if (
        ca.image_shape != cb.image_shape
        or a.grid_shape != b.grid_shape
        or ca.distortion_model != cb.distortion_model
    ):
        return False
    intrinsics = [np.array([c.fx_px, c.fy_px, c.cx_px, c.cy_px, *c.distortion]) for c in (ca, cb)]
    (oa, da), (ob, db) = a.beams(), b.beams()
    return (np.allclose(*intrinsics, rtol=1e-9, atol=1e-12) and np.allclose(oa, ob, rtol=0.0, atol=1e-6)
            and np.allclose(da, db, rtol=0.0, atol=1e-9))


def _settle_rig(
    found: dict[str, Any],
    *,
    given: Rig | None,
    given_source: str | None,
    base: Rig | None,
    base_source: str | None,
    labels_name: str,
    rig_as_given: bool,
) -> dict[str, Any]:
    """Choose the rig of a reconstruction and say which it is (``rig``, ``rig_source``, ``lpu_correction_rad``
    applied, ``warnings``), from the labels' rig where they have one (``labels_rig``: ours or the labeller's,
    the labeller's LPU correction included) unless ``rig_as_given``: then the given rig, else ``base`` (the
    video's own), else the labels' rig with the correction undone."""
    from vocalgrid.toolkit.labelling import corrected_rig

    labels_rig = found.pop("labels_rig", None)
    correction = tuple(float(v) for v in found.pop("lpu_correction_rad", None) or (0.0, 0.0, 0.0))
    warnings = list(found.get("warnings", ()))
    reference, reference_source = (
        (given, given_source or "the given rig") if given is not None else (base, base_source)
    )
    zero = (0.0, 0.0, 0.0)
    if labels_rig is None:  # the truth or HLE JSON labels: no rig of their own
        found.update(rig_source=reference_source or "given", lpu_correction_rad=zero, warnings=warnings)
        return found
    turned = any(correction)
    degrees = float(np.degrees(np.linalg.norm(correction)))
    plain = corrected_rig(labels_rig, tuple(-v for v in correction)) if turned else labels_rig
    if rig_as_given:
        rig = reference if reference is not None else plain
        source = (
            reference_source
            if reference is not None
            else f"the rig of {labels_name} without its LPU correction"
        )
        if turned:
            source += (
                f" (as given: the LPU correction of {degrees:.2f}° stored with {labels_name} is not applied)"
            )
        applied = zero
    else:
        rig, applied = labels_rig, correction
        matches = reference is not None and same_rig(reference, plain)
        source = reference_source if matches else f"the rig of {labels_name}"
        if turned:
            source += (f", with the LPU turned by {degrees:.2f}° (the correction the labeller fitted to "
                       f"{labels_name})")
        if reference is not None and not matches:
            warnings.append(
                f"{labels_name} were made with another rig than {reference_source}: reconstructing with the "
                f"labels' rig (--rig-as-given: with {reference_source})"
            )
    if rig.grid_shape != labels_rig.grid_shape:
        raise ValueError(
            f"{labels_name} are for a {labels_rig.grid_shape} grid, the rig ({source}) has {rig.grid_shape}"
        )
    found.update(rig=rig, rig_source=source, lpu_correction_rad=applied, warnings=warnings)
    return found


class _LazyMasks:
    """Glottis masks ``(F, H, W)`` bool read on demand from a uint8 label dataset (``m[a:b]``, ``len``,
    ``shape``)."""

    def __init__(self, read: Callable[[slice], np.ndarray], shape: tuple[int, int, int], code: int) -> None:
        self._read, self.shape, self._code = read, tuple(int(n) for n in shape), int(code)

    def __len__(self) -> int:
        return self.shape[0]

    def __getitem__(self, index):
        if isinstance(index, (int, np.integer)):
            return self[int(index) : int(index) + 1][0]
        return np.asarray(self._read(index)) == self._code


def _lazy_labels_file(
    path: Path, rig: Rig | None, n_frames: int | None, stack: contextlib.ExitStack
) -> dict[str, Any]:
    """Dots and glottis masks (read on demand), midlines (in memory: small) of our labels HDF5, kept open on
    ``stack``."""
    import h5py

    stored = read_labels_header(path)
    rig = rig or stored["rig"]
    if stored["rig"].grid_shape != rig.grid_shape:
        raise FileFormatError(
            path, "rig", f"labels are for a {stored['rig'].grid_shape} grid, the rig has {rig.grid_shape}"
        )
    handle = stack.enter_context(h5py.File(path, "r"))
    uv = handle["beam_uv_px"]  # read a block at a time by the chain (never held whole)
    if n_frames is not None and uv.shape[0] != n_frames:
        raise FileFormatError(path, "beam_uv_px", f"has {uv.shape[0]} frames, the video {n_frames}")
    dataset = handle["labels"]
    masks = _LazyMasks(lambda index: dataset[index], dataset.shape, LABEL_CODES["glottis"])
    return {
        "rig": rig,
        "fps": stored["fps"],
        "beam_uv_px": uv,
        "midline_uv_px": np.asarray(handle["glottal_midline_px"], dtype=float),
        "glottis_mask": masks,
        "labels_rig": stored["rig"],
        "lpu_correction_rad": stored["lpu_correction_rad"],
        "frames_fingerprint": stored["frames_fingerprint"],
    }


def read_labels_header(path: Path) -> dict[str, Any]:
    """Rig and fps of our labels file, the labeller's LPU correction (zeros: none) and the video's fingerprint
    (None: a 1.0 file), checked as :func:`vocalgrid.datasets.labels.read_labels_header` checks them."""
    import h5py
    from vocalgrid.datasets.labels import read_labels_header as read_header

    try:
        with h5py.File(path, "r") as f:
            header = read_header(path, f)
    except (OSError, KeyError, ValueError, TypeError) as error:
        if isinstance(error, FileFormatError):
            raise
        raise FileFormatError(path, None, f"not a readable labels file: {error}") from None
    return {
        "rig": header.rig,
        "fps": header.fps or DEFAULT_FPS,
        "fps_stated": header.fps,
        "lpu_correction_rad": header.lpu_correction_rad,
        "frames_fingerprint": header.frames_fingerprint,
    }

def _lazy_inputs(
    source: Path,
    *,
    labels: str | None,
    rig: Rig | None,
    stack: contextlib.ExitStack,
    rig_source: str | None = None,
    rig_as_given: bool = False,
) -> dict[str, Any] | None:
    """:func:`load_inputs` with the video and the glottis masks read on demand (None: a case it does not
    cover, the HLE JSON labels, which are read whole)."""
    kind = _labels_file_kind(source)
    if kind == "json" or (labels is not None and labels != "gt" and Path(labels).suffix.lower() == ".json"):
        return None
    settle = {"given": rig, "given_source": rig_source, "rig_as_given": rig_as_given}
    if kind == "labels":
        if labels is not None:
            raise ValueError(f"{source} is itself a labels file: do not also give separate labels")
        found = _lazy_labels_file(source, rig, None, stack)
        found["video_fingerprint"] = found.pop("frames_fingerprint")
        return _settle_rig(
            found, base=None, base_source=None, labels_name=f"the labels in {source}", **settle
        )
    if kind == "video" and labels == "gt":
        raise ValueError("labels 'gt' need a simulated sequence file (.h5) with ground truth")
    video = open_video(source, lazy=True)
    frames = video.frames
    stack.callback(frames.close)
    if kind == "sequence":
        seq = stack.enter_context(SequenceFile(source))
        base, base_source = seq.rig, f"the rig stored in {source}"
        rig_used, fps = rig or seq.rig, seq.fps
    else:
        base, base_source = _rig_beside(
            source, frames.shape[1:], needed=rig is None and (labels in (None, "gt") or rig_as_given)
        )
        rig_used, fps = rig or base, video.fps or DEFAULT_FPS
    if labels == "gt":
        if not seq.has_truth:
            raise FileFormatError(
                source, "gt", "missing: labels 'gt' need a simulated sequence with ground truth"
            )
        masks = _LazyMasks(
            lambda index: seq.truth("labels", index),
            (seq.n_frames, *frames.shape[1:]),
            LABEL_CODES["glottis"],
        )
        found = {"beam_uv_px": seq.truth("beam_uv_px"), "midline_uv_px": None, "glottis_mask": masks}
        labels_name = "the true dots"
    elif labels is None:  # our labeller, streamed into a temporary labels file, then read from it on demand
        from .label import label_file

        folder = Path(stack.enter_context(tempfile.TemporaryDirectory(prefix="vocalgrid-reconstruct-")))
        label_file(source, folder / "labels.h5", rig=rig_used)
        # the labeller's buffers (many in its worker threads) are freed: give them back
        release_freed_memory()
        found = _lazy_labels_file(folder / "labels.h5", rig_used, len(frames), stack)
        labels_name = "this run's labels"
    else:
        found = _lazy_labels_file(Path(labels), rig_used, len(frames), stack)
        labels_name = f"the labels in {labels}"
    _check_labels_video(found, labels, frames, source)  # (the labeller's own are of this video)
    found.update(rig=rig_used, fps=fps, frames=frames)
    return _settle_rig(found, base=base, base_source=base_source, labels_name=labels_name, **settle)


def _rig_beside(source: Path, image_shape: tuple[int, int], *, needed: bool) -> tuple[Rig | None, str | None]:
    """The HLE calibration beside a video and where it was found; (None, None) where there is none and it is
    not ``needed`` (our labels bring their rig)."""
    from vocalgrid.datasets.hle_dataset import RigNotFoundError

    try:
        return rig_beside(source, image_shape)
    except RigNotFoundError:
        if needed:
            raise
        return None, None


def load_inputs(
    source: os.PathLike[str] | str,
    *,
    labels: str | None,
    rig: Rig | None,
    rig_source: str | None = None,
    rig_as_given: bool = False,
) -> dict[str, Any]:
    """Rig, fps, dot labels and glottis input of a reconstruction.

    ``source`` is a sequence file (rig and fps from the file), a labels file (our HDF5, which holds its rig,
    or an HLE JSON), or a video (``.avi`` / ``.mp4`` / PNG folder). Without ``rig``, files without a
    calibration use the HLE pair found beside them (the HLE dataset layout).
    ``labels``: ``"gt"`` (a simulated sequence's true dots), a labels file (HLE JSON or our HDF5), or None:
    run our labeller (:func:`vocalgrid.toolkit.tracking.label_video`) on the video. The glottal midline and
    masks come with the labels (the labeller's segmentation, the file's ``GlottalMidline`` /
    ``GlottalSegmentation``); with ``"gt"`` from the sequence's ``gt/labels``. Sequence files and videos
    also give their ``frames`` (the folds' visible outline is found in them); labels files alone do not.

    The rig is that of the labels where they have one (our labels files and our labeller: the rig they were
    triangulated with, the labeller's LPU correction included), else ``rig``, else the source's own;
    ``rig_as_given`` takes ``rig`` (else the source's own) in every case. ``rig_source`` says where ``rig``
    came from. Our labels file given with a video must have been made from it (its frames' fingerprint,
    :mod:`vocalgrid.datasets.fingerprint`; :class:`~vocalgrid.datasets.fingerprint.VideoMismatchError`
    otherwise). Besides the inputs, the dict holds ``rig_source`` (which rig, in words),
    ``lpu_correction_rad`` (the correction applied), ``video_fingerprint`` and ``warnings``.
    """
    source = Path(source)
    kind = _labels_file_kind(source)
    settle = {"given": rig, "given_source": rig_source, "rig_as_given": rig_as_given}
    if kind in ("json", "labels"):
        if labels is not None:
            raise ValueError(f"{source} is itself a labels file: do not also give separate labels")
        if kind == "labels":
            stored = read_labels(source)
            found = {
                "rig": rig or stored.rig,
                "fps": stored.fps or DEFAULT_FPS,
                **_labels_from(source, rig or stored.rig, None),
            }
            found["video_fingerprint"] = found.pop("frames_fingerprint")
            return _settle_rig(
                found, base=None, base_source=None, labels_name=f"the labels in {source}", **settle
            )
        base, base_source = (
            (None, None)
            if rig is not None
            else rig_beside(source, (DEFAULT_IMAGE_SIZE_PX[1], DEFAULT_IMAGE_SIZE_PX[0]))
        )
        rig = rig or base
        found = {"rig": rig, "fps": json_frame_rate(source) or DEFAULT_FPS, **_labels_from(source, rig, None)}
        found["video_fingerprint"] = found.pop("frames_fingerprint")
        return _settle_rig(
            found, base=base, base_source=base_source, labels_name=f"the labels in {source}", **settle
        )
    ours = labels not in (None, "gt") and _labels_file_kind(Path(labels)) == "labels"
    labels_name = (
        "this run's labels"
        if labels is None
        else "the true dots"
        if labels == "gt"
        else f"the labels in {labels}"
    )
    if kind == "video":
        if labels == "gt":
            raise ValueError("labels 'gt' need a simulated sequence file (.h5) with ground truth")
        video = open_video(source)
        base, base_source = _rig_beside(
            source, video.frames.shape[1:], needed=rig is None and (not ours or rig_as_given)
        )
        rig = rig or base
        found = (
            _run_labeller(video.frames, rig)
            if labels is None
            else _labels_from(Path(labels), rig, len(video.frames))
        )
        found = {"rig": rig, "fps": video.fps or DEFAULT_FPS, "frames": video.frames, **found}
        _check_labels_video(found, labels, video.frames, source)
        return _settle_rig(found, base=base, base_source=base_source, labels_name=labels_name, **settle)
    with SequenceFile(source) as seq:
        rig_used = rig or seq.rig
        out: dict[str, Any] = {"rig": rig_used, "fps": seq.fps, "frames": seq.frames()}
        if labels == "gt":
            if not seq.has_truth:
                raise FileFormatError(
                    source, "gt", "missing: labels 'gt' need a simulated sequence with ground truth"
                )
            out.update(
                beam_uv_px=seq.truth("beam_uv_px"),
                midline_uv_px=None,
                glottis_mask=seq.truth("labels") == LABEL_CODES["glottis"],
            )
        elif labels is None:
            out.update(_run_labeller(out["frames"], rig_used))
        else:
            out.update(_labels_from(Path(labels), rig_used, seq.n_frames))
        _check_labels_video(out, labels, out["frames"], source)
        base, base_source = seq.rig, f"the rig stored in {source}"
    return _settle_rig(out, base=base, base_source=base_source, labels_name=labels_name, **settle)


def _check_labels_video(found: dict[str, Any], labels: str | None, frames: Any, source: Path) -> None:
    """Refuse our labels file made from another video than ``source`` (a warning where it cannot be checked);
    set ``video_fingerprint``, that of the video reconstructed."""
    if (
        labels not in (None, "gt") and "frames_fingerprint" in found
    ):  # a labels file (an HLE JSON's may be None: a warning)
        warning = check_fingerprint(found["frames_fingerprint"], frames, made=labels, video=source)
        found["warnings"] = [warning] if warning else []
    found["video_fingerprint"] = found.pop("frames_fingerprint", None) or frames_fingerprint(frames)


#: What :func:`reconstruct` writes into its folder (once a new run's files are all in place, those of an
#: earlier run that it did not replace are removed, so no stale render, GIF or mesh is left beside the new
#: results). Only files an earlier run listed in its :data:`OUTPUTS_MANIFEST` are removed: a user's file that
#: matches these patterns (``render_for_paper.png``, ``meshes/2019_scan.ply``) is not one of them.
OUTPUT_PATTERNS = (
    "surfaces.h5",
    "measurements.csv",
    "summary.json",
    "measurements.png",
    "cycle.gif",
    "render_*.png",
    *(f"meshes/[0-9]*.{kind}" for kind in MESH_KINDS),
)
#: The sub-folders :func:`reconstruct` writes into and clears (refused when a symbolic link leads them out of
#: the folder).
OUTPUT_FOLDERS = ("meshes",)
#: The hidden file in which a run lists the files it wrote (relative paths, with their size and modification
#: time): the next run into the folder removes those of them it does not replace, and nothing else.
OUTPUTS_MANIFEST = ".vocalgrid-outputs.json"


def _write_outputs_manifest(staging: Path, files: Collection[Path]) -> None:
    """List ``files`` (relative to ``staging``, where they lie) in the manifest written there."""
    listed = {}
    for relative in files:
        status = (staging / relative).stat()
        listed[Path(relative).as_posix()] = {"size": status.st_size, "mtime_ns": status.st_mtime_ns}
    write_json(
        staging / OUTPUTS_MANIFEST,
        {"format": "vocalgrid.reconstruction_outputs", "format_version": "1.0.0", "files": listed},
    )


def read_previous_outputs(folder: Path) -> dict[str, dict[str, Any]]:
    """The files an earlier :func:`reconstruct` run into ``folder`` wrote (from its :data:`OUTPUTS_MANIFEST`):
    relative path → ``{"size", "mtime_ns"}``. Empty where there is no manifest or it cannot be read (then
    nothing is removed). Only paths that :data:`OUTPUT_PATTERNS` describe are taken."""
    import json

    path = Path(folder) / OUTPUTS_MANIFEST
    try:
        document = (
            json.loads(path.read_text(encoding="utf-8")) if path.is_file() and not path.is_symlink() else {}
        )
    except (OSError, UnicodeDecodeError, ValueError, RecursionError):
        return {}
    files = document.get("files") if isinstance(document, dict) else None
    if not isinstance(files, dict):
        return {}
    listed = {}
    for name, stamp in files.items():
        parts = PurePosixPath(name).parts if isinstance(name, str) else ()
        ours = any(
            len(parts) == len(PurePosixPath(pattern).parts)
            and all(
                fnmatch.fnmatchcase(part, want) for part, want in zip(parts, PurePosixPath(pattern).parts)
            )
            for pattern in OUTPUT_PATTERNS
        )
        if ours and isinstance(stamp, dict):
            listed[name] = stamp
    return listed


def remove_previous_outputs(
    folder: Path, *, keep: Collection[Path] = (), previous: dict[str, dict[str, Any]] | None = None
) -> list[Path]:
    """Remove the files an earlier :func:`reconstruct` run wrote into ``folder``, except those in ``keep``
    (this run's): those ``previous`` lists (default: :func:`read_previous_outputs` of the folder), and of them
    only the ones still as that run wrote them (same size and modification time: a file changed since is the
    user's now). A file no run listed is never removed, whatever its name; nor is anything removed through a
    sub-folder that is a link leading out of ``folder``."""
    refuse_links_out_of(folder, OUTPUT_FOLDERS)
    previous = read_previous_outputs(folder) if previous is None else previous
    kept = {Path(p) for p in keep}
    removed = []
    for name, stamp in previous.items():
        path = Path(folder).joinpath(*PurePosixPath(name).parts)
        if path in kept or path.is_symlink() or not path.is_file():
            continue
        status = path.stat()
        if status.st_size != stamp.get("size") or status.st_mtime_ns != stamp.get("mtime_ns"):
            continue
        path.unlink()
        removed.append(path)
    return removed


def check_output_targets(
    out: Path, *, meshes: str | None, pictures: bool, render_frames: list[int] | None
) -> None:
    """Refuse, before any work, an output name in ``out`` that is a folder (or a ``meshes`` that is a file):
    the files whose names are known before the fit (the renders of frames not given are checked again, with
    every other file, before the first is moved into place: :meth:`StagedFolder.commit`)."""
    names = ["surfaces.h5", "measurements.csv", "summary.json", OUTPUTS_MANIFEST]
    if pictures:
        names += ["measurements.png", "cycle.gif", *(f"render_{int(f):05d}.png" for f in render_frames or ())]
    for name in names:
        if (out / name).is_dir() and not (out / name).is_symlink():
            raise OutputPathError(
                out / name,
                "is a folder, where a file is to be written: remove it or choose another --out (nothing was "
                "written)",
            )
    if (
        meshes
        and ((out / "meshes").exists() or (out / "meshes").is_symlink())
        and not (out / "meshes").is_dir()
    ):
        raise OutputPathError(
            out / "meshes",
            "is a file, where the folder of meshes is to be written: remove it or choose another --out "
            "(nothing was written)",
        )


def reconstruct(
    source: os.PathLike[str] | str,
    out_dir: os.PathLike[str] | str,
    *,
    labels: str | None = None,
    rig: Rig | None = None,
    options: FitOptions | None = None,
    render_frames: list[int] | None = None,
    meshes: str | None = None,
    pictures: bool = True,
    progress: Callable[[str, float], None] | None = None,
    command_line: str | None = None,
    rig_source: str | None = None,
    rig_as_given: bool = False,
    fps: float | None = None,
) -> ReconstructResult:
    """Reconstruct a recording and write ``surfaces.h5``, ``measurements.csv``, ``summary.json``, meshes,
    pictures.

    The rig used, in words, and the labeller's correction applied are in the result, in ``summary.json``
    (``rig``) and in both files' provenance; so is the video's fingerprint (``video_fingerprint``), which
    ``vocalgrid evaluate reconstruction`` checks against the sequence it is given.

    Parameters
    ----------
    source : path
        Sequence ``.h5``, labels file (our ``.h5`` or HLE ``.json``) or video.
    out_dir : path
        Output folder (created). The new files are written beside an earlier run's and replace them only once
        all are complete (an interrupted run leaves the earlier results as they were). An ``out_dir`` that is
        an input, or holds one where a result goes, and a ``meshes`` link out of it are refused up front.
    labels : {"gt"} or path or None
        See :func:`load_inputs`.
    rig : Rig, optional
        Overrides the source's rig (needed where none is stored or found beside it). Labels that bring their
        own rig (our labels files, our labeller) are reconstructed with that one, the LPU correction the
        labeller fitted included (a warning where it is not ``rig``'s), unless ``rig_as_given``.
    options : FitOptions, optional
    render_frames : list of int, optional
        Frames rendered as PNG (default: three frames spread over the sequence).
    meshes : {"obj", "ply", "stl", "glb"} or None
        Also write one mesh file per fitted frame.
    pictures : bool
        Write the renders and plots.
    progress : callable, optional
        ``progress(stage, fraction)``.
    rig_source : str, optional
        Where ``rig`` came from, for the messages and the provenance.
    rig_as_given : bool
        Triangulate with ``rig`` (else the source's own) as it is, even where the labels were made with
        another or with a correction of it.
    fps : float, optional
        The recording's frame rate (Hz), for the velocities, frequencies and times; it wins over the rate the
        source states (:func:`frame_rate_of`). Where neither says, 4000 is assumed, and the result's
        ``frame_rate`` (and ``summary.json``) says so.

    Returns
    -------
    ReconstructResult
        ``result`` (the :class:`~vocalgrid.toolkit.reconstruction.Reconstruction`: surfaces, measurements,
        points), ``paths`` (the files written), the ``rig`` triangulated with and ``rig_source`` (in words),
        the ``lpu_correction_rad`` included, the ``frame_rate`` used and ``warnings`` (one line each).

    Examples
    --------
    A synthetic sequence, labelled into a file, reconstructed without pictures:

    >>> from vocalgrid.datasets import write_sequence
    >>> from vocalgrid.toolkit.evaluation.synthetic_video import synthetic_laser_video
    >>> rig = vg.load_rig("hle")
    >>> video = synthetic_laser_video(rig, 4, rng=0)  # numpy-rendered dots, each dot's beam known
    >>> _ = write_sequence("video.h5", vg.Sequence(frames=video.frames, fps=video.fps, rig=rig))
    >>> _ = vg.label_file("video.h5", "labels.h5", workers=1)
    >>> done = vg.reconstruct_file("labels.h5", "out", pictures=False)
    >>> sorted(path.name for path in done.paths)
    ['measurements.csv', 'summary.json', 'surfaces.h5']
    >>> done.result.beam_xyz_mm.shape, done.frame_rate.fps
    ((4, 18, 18, 3), 4000.0)
    """
    options = options or FitOptions()
    if meshes is not None and meshes not in MESH_KINDS:
        raise ValueError(f"mesh kind must be one of {', '.join(MESH_KINDS)}, got {meshes!r}")
    if fps is not None:
        fps = check_fps(fps)
    if rig is not None and not isinstance(rig, Rig):
        from .label import as_rig

        rig_source, rig = rig_source or str(rig), as_rig(rig)
    labels_file = labels if labels not in (None, "gt") else None
    refuse_input_as_output(
        out_dir,
        [
            ("the input", source),
            ("the labels file", labels_file),
            *files_read_beside(source, rig_given=rig is not None),
        ],
        writes=OUTPUT_PATTERNS,
    )
    out = check_output_folder(out_dir)
    refuse_links_out_of(out, OUTPUT_FOLDERS)
    check_output_targets(out, meshes=meshes, pictures=pictures, render_frames=render_frames)
    with contextlib.ExitStack() as stack:
        choice = {"rig_source": rig_source, "rig_as_given": rig_as_given}
        inputs = (_lazy_inputs(Path(source), labels=labels, rig=rig, stack=stack, **choice)
                  or load_inputs(source, labels=labels, rig=rig, **choice))
        inputs["frame_rate"], inputs["fps_overridden"] = frame_rate_of(Path(source), fps, labels)
        inputs["fps"] = inputs["frame_rate"].fps
        _require_midline(Path(source), labels, inputs["midline_uv_px"])
        # everything is written beside the previous results, which are replaced only once the new ones are
        # complete
        staged = StagedFolder(out)
        try:
            done = _reconstruct(
                source,
                staged.path,
                inputs,
                labels=labels,
                options=options,
                render_frames=render_frames,
                meshes=meshes,
                pictures=pictures,
                progress=progress,
                command_line=command_line,
            )
            refuse_links_out_of(out, OUTPUT_FOLDERS)  # (again: the fit took a while)
            _write_outputs_manifest(staged.path, staged.files())
            previous = read_previous_outputs(out)  # (read before this run's manifest replaces it)
            moved = staged.commit()
        except BaseException:
            staged.discard()
            raise
        remove_previous_outputs(out, keep=moved, previous=previous)
        return dataclasses.replace(done, paths=[out / path.relative_to(staged.path) for path in done.paths])


def _reconstruct(
    source,
    out: Path,
    inputs: dict[str, Any],
    *,
    labels,
    options: FitOptions,
    render_frames,
    meshes,
    pictures,
    progress,
    command_line,
) -> ReconstructResult:
    rig_used: Rig = inputs["rig"]
    n_frames = len(inputs["beam_uv_px"])
    bad = [f for f in render_frames or () if not 0 <= f < n_frames]
    if bad:
        raise ValueError(f"frames to render {bad} lie outside the recording's frames 0 … {n_frames - 1}")
    result = reconstruct_labels(
        inputs["beam_uv_px"],
        rig_used,
        fps=inputs["fps"],
        midline_uv_px=inputs["midline_uv_px"],
        glottis_mask=inputs["glottis_mask"],
        frames=inputs.get("frames"),
        options=options,
        progress=progress,
        with_confidence=False,
    )
    # the per-vertex confidence (F × V per fold) is computed a block at a time as surfaces.h5 is written
    result = dataclasses.replace(
        result,
        confidence=StreamedConfidence(
            result.surfaces, result.beam_xyz_mm, rig_used.camera, fold_mask=result.fold_mask
        ),
    )
    surfaces, measurements, poi = result.surfaces, result.measurements, result.points_of_interest
    extra = {
        "source": str(source),
        "labels": str(labels),
        "rig": inputs["rig_source"],
        "lpu_correction_rad": list(inputs["lpu_correction_rad"]),
        "video_fingerprint": inputs.get("video_fingerprint"),
    }
    record = provenance(extra={**extra, "command_line": command_line} if command_line else extra)
    paths = [
        write_surfaces(
            out / "surfaces.h5",
            surfaces,
            beam_xyz_mm=result.beam_xyz_mm,
            fps=inputs["fps"],
            options=options,
            record=record,
            confidence=result.confidence,
        )
    ]
    paths.append(
        write_measurements_csv(
            out / "measurements.csv", measurements, fps=inputs["fps"], fitted=surfaces.fitted
        )
    )
    summary = {
        "format": "vocalgrid.reconstruction_summary",
        "format_version": "1.1.0",
        "n_frames": surfaces.n_frames,
        "n_fitted": int(surfaces.fitted.sum()),
        "unfitted_frames": np.flatnonzero(~surfaces.fitted).tolist(),
        "fit_seconds": result.fit_seconds,
        "points_of_interest": {"names": poi.names, **dataclasses.asdict(poi)},
        "measurements": measurements.summary,
        "frame_rate": inputs["frame_rate"].as_dict() if "frame_rate" in inputs else {"fps": inputs["fps"]},
        # (1.1) the rig triangulated with: in words, the labeller's LPU correction it includes, the rig itself
        "rig": {"source": inputs["rig_source"], "lpu_correction_rad": list(inputs["lpu_correction_rad"]),
                "rig": rig_to_dict(rig_used, provenance_record={})},
        "provenance": record,
    }
    paths.append(write_json(out / "summary.json", summary))
    if render_frames is None:
        fitted_frames = np.flatnonzero(surfaces.fitted)
        picks = np.linspace(0, len(fitted_frames) - 1, min(3, len(fitted_frames))).astype(int)
        render_frames = [int(f) for f in fitted_frames[picks]] if len(fitted_frames) else []
    if meshes:
        paths.extend(write_meshes(out / "meshes", surfaces, list(range(surfaces.n_frames)), kind=meshes))
    if pictures:
        from .surface_pictures import write_pictures

        release_freed_memory()  # before the renderer's libraries and buffers come on top

        paths.extend(
            write_pictures(
                out,
                surfaces,
                measurements,
                render_frames=render_frames,
                fps=inputs["fps"],
                confidence=result.confidence,
            )
        )
    return ReconstructResult(
        result,
        paths,
        rig=rig_used,
        rig_source=inputs["rig_source"],
        lpu_correction_rad=tuple(inputs["lpu_correction_rad"]),
        warnings=tuple(inputs.get("warnings", ())),
        frame_rate=inputs.get("frame_rate"),
        fps_overridden=inputs.get("fps_overridden"),
    )
