"""Reconstruct a recording from files: find its rig and labels (or run the labeller), fit the BM5 surfaces,
and write ``surfaces.h5``, ``measurements.csv``, ``summary.json``, meshes and pictures (``vocalgrid
reconstruct``). The array-level chain is :func:`vocalgrid.toolkit.reconstruction.reconstruct_labels`."""

from __future__ import annotations

import contextlib
import dataclasses
import logging
import os
import tempfile
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from vocalgrid.datasets._files import (
    FileFormatError,
    check_output_folder,
    damaged_file_error,
    provenance,
    write_json,
)
from vocalgrid.datasets.hle_dataset import read_manual_labels, rig_beside
from vocalgrid.datasets.labels import LABELS_FORMAT, read_labels
from vocalgrid.datasets.rig_files import DEFAULT_IMAGE_SIZE_PX
from vocalgrid.datasets.sequence import LABEL_CODES, SequenceFile
from vocalgrid.datasets.surfaces import MESH_KINDS, write_measurements_csv, write_meshes, write_surfaces
from vocalgrid.datasets.video import open_video
from vocalgrid.toolkit.geometry import Rig
from vocalgrid.toolkit.reconstruction import FitOptions, Reconstruction, StreamedConfidence, reconstruct_labels
from vocalgrid.toolkit.reconstruction.pipeline import release_freed_memory
from vocalgrid.toolkit.tracking import label_video

__all__ = ["DEFAULT_FPS", "OUTPUT_PATTERNS", "ReconstructResult", "load_inputs", "reconstruct", "remove_previous_outputs"]

logger = logging.getLogger(__name__)

#: Frame rate assumed for videos and labels files that do not state one (the high-speed camera's).
DEFAULT_FPS = 4000.0


@dataclass(frozen=True, eq=False)
class ReconstructResult:
    """What :func:`reconstruct` did: the reconstruction (surfaces, measurements, points) and the files written."""

    result: Reconstruction
    paths: list[Path]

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


def _labels_from(path: Path, rig: Rig, n_frames: int | None) -> dict[str, Any]:
    """Dots, glottis masks and midlines of a labels file (HLE JSON or our labels HDF5), in ``rig``'s grid."""
    if _labels_file_kind(path) == "json":
        manual = read_manual_labels(path, grid_shape=rig.grid_shape, image_shape=rig.camera.image_shape, n_frames=n_frames)
        return {"beam_uv_px": manual.beam_uv_px, "midline_uv_px": manual.glottal_midline_px, "glottis_mask": manual.glottis_masks}
    stored = read_labels(path)
    if stored.rig.grid_shape != rig.grid_shape:
        raise FileFormatError(path, "rig", f"labels are for a {stored.rig.grid_shape} grid, the rig has {rig.grid_shape}")
    if n_frames is not None and stored.tracks.uv_px.shape[0] != n_frames:
        raise FileFormatError(path, "beam_uv_px", f"has {stored.tracks.uv_px.shape[0]} frames, the video {n_frames}")
    return {"beam_uv_px": stored.tracks.uv_px, "midline_uv_px": stored.segmentation.midline_px, "glottis_mask": stored.segmentation.masks}


def _run_labeller(frames: np.ndarray, rig: Rig) -> dict[str, Any]:
    result = label_video(frames, rig)
    return {"beam_uv_px": result.tracks.uv_px, "midline_uv_px": result.segmentation.midline_px, "glottis_mask": result.segmentation.masks}


class _LazyMasks:
    """Glottis masks ``(F, H, W)`` bool read on demand from a uint8 label dataset (``m[a:b]``, ``len``, ``shape``)."""

    def __init__(self, read: Callable[[slice], np.ndarray], shape: tuple[int, int, int], code: int) -> None:
        self._read, self.shape, self._code = read, tuple(int(n) for n in shape), int(code)

    def __len__(self) -> int:
        return self.shape[0]

    def __getitem__(self, index):
        if isinstance(index, (int, np.integer)):
            return self[int(index) : int(index) + 1][0]
        return np.asarray(self._read(index)) == self._code


def _lazy_labels_file(path: Path, rig: Rig | None, n_frames: int | None, stack: contextlib.ExitStack) -> dict[str, Any]:
    """Dots and glottis masks (read on demand), midlines (in memory: small) of our labels HDF5, kept open on ``stack``."""
    import h5py

    stored = read_labels_header(path)
    rig = rig or stored["rig"]
    if stored["rig"].grid_shape != rig.grid_shape:
        raise FileFormatError(path, "rig", f"labels are for a {stored['rig'].grid_shape} grid, the rig has {rig.grid_shape}")
    handle = stack.enter_context(h5py.File(path, "r"))
    uv = handle["beam_uv_px"]  # read a block at a time by the chain (never held whole)
    if n_frames is not None and uv.shape[0] != n_frames:
        raise FileFormatError(path, "beam_uv_px", f"has {uv.shape[0]} frames, the video {n_frames}")
    dataset = handle["labels"]
    masks = _LazyMasks(lambda index: dataset[index], dataset.shape, LABEL_CODES["glottis"])
    return {"rig": rig, "fps": stored["fps"], "beam_uv_px": uv, "midline_uv_px": np.asarray(handle["glottal_midline_px"], dtype=float), "glottis_mask": masks}


def read_labels_header(path: Path) -> dict[str, Any]:
    """Rig and fps of our labels file, and that it holds the datasets a reconstruction reads."""
    import json

    import h5py
    from vocalgrid.datasets.rig_files import rig_from_dict

    try:
        with h5py.File(path, "r") as f:
            rig = rig_from_dict(json.loads(f["rig"].attrs["json"]), path)
            fps = float(f.attrs["fps"]) if "fps" in f.attrs else None
            for name in ("beam_uv_px", "labels", "glottal_midline_px"):
                if name not in f:
                    raise FileFormatError(path, name, "missing")
    except (OSError, KeyError, ValueError, TypeError) as error:
        if isinstance(error, FileFormatError):
            raise
        raise FileFormatError(path, None, f"not a readable labels file: {error}") from None
    return {"rig": rig, "fps": fps or DEFAULT_FPS}


def _lazy_inputs(source: Path, *, labels: str | None, rig: Rig | None, stack: contextlib.ExitStack) -> dict[str, Any] | None:
    """:func:`load_inputs` with the video and the glottis masks read on demand (None: a case it does not cover,
    the HLE JSON labels, which are read whole)."""
    kind = _labels_file_kind(source)
    if kind == "json" or (labels is not None and labels != "gt" and Path(labels).suffix.lower() == ".json"):
        return None
    if kind == "labels":
        if labels is not None:
            raise ValueError(f"{source} is itself a labels file: do not also give separate labels")
        return _lazy_labels_file(source, rig, None, stack)
    if kind == "video" and labels == "gt":
        raise ValueError("labels 'gt' need a simulated sequence file (.h5) with ground truth")
    video = open_video(source, lazy=True)
    frames = video.frames
    stack.callback(frames.close)
    if kind == "sequence":
        seq = stack.enter_context(SequenceFile(source))
        rig_used, fps = rig or seq.rig, seq.fps
    else:
        rig_used, fps = rig or rig_beside(source, frames.shape[1:])[0], video.fps or DEFAULT_FPS
    if labels == "gt":
        if not seq.has_truth:
            raise FileFormatError(source, "gt", "missing: labels 'gt' need a simulated sequence with ground truth")
        masks = _LazyMasks(lambda index: seq.truth("labels", index), (seq.n_frames, *frames.shape[1:]), LABEL_CODES["glottis"])
        found = {"beam_uv_px": seq.truth("beam_uv_px"), "midline_uv_px": None, "glottis_mask": masks}
    elif labels is None:  # our labeller, streamed into a temporary labels file, then read from it on demand
        from .label import label_file

        folder = Path(stack.enter_context(tempfile.TemporaryDirectory(prefix="vocalgrid-reconstruct-")))
        label_file(source, folder / "labels.h5", rig=rig_used)
        release_freed_memory()  # the labeller's buffers (many in its worker threads) are freed: give them back
        found = _lazy_labels_file(folder / "labels.h5", rig_used, len(frames), stack)
    else:
        found = _lazy_labels_file(Path(labels), rig_used, len(frames), stack)
    found.update(rig=rig_used, fps=fps, frames=frames)
    return found


def load_inputs(source: os.PathLike[str] | str, *, labels: str | None, rig: Rig | None) -> dict[str, Any]:
    """Rig, fps, dot labels and glottis input of a reconstruction.

    ``source`` is a sequence file (rig and fps from the file), a labels file (our HDF5, which holds its rig,
    or an HLE JSON), or a video (``.avi`` / ``.mp4`` / PNG folder). Without ``rig``, files without a
    calibration use the HLE pair found beside them (the HLE dataset layout).
    ``labels``: ``"gt"`` (a simulated sequence's true dots), a labels file (HLE JSON or our HDF5), or None:
    run our labeller (:func:`vocalgrid.toolkit.tracking.label_video`) on the video. The glottal midline and
    masks come with the labels (the labeller's segmentation, the file's ``GlottalMidline`` /
    ``GlottalSegmentation``); with ``"gt"`` from the sequence's ``gt/labels``. Sequence files and videos
    also give their ``frames`` (the folds' visible outline is found in them); labels files alone do not.
    """
    source = Path(source)
    kind = _labels_file_kind(source)
    if kind in ("json", "labels"):
        if labels is not None:
            raise ValueError(f"{source} is itself a labels file: do not also give separate labels")
        if kind == "labels":
            stored = read_labels(source)
            return {"rig": rig or stored.rig, "fps": stored.fps or DEFAULT_FPS, **_labels_from(source, rig or stored.rig, None)}
        rig = rig or rig_beside(source, (DEFAULT_IMAGE_SIZE_PX[1], DEFAULT_IMAGE_SIZE_PX[0]))[0]
        return {"rig": rig, "fps": DEFAULT_FPS, **_labels_from(source, rig, None)}
    if kind == "video":
        if labels == "gt":
            raise ValueError("labels 'gt' need a simulated sequence file (.h5) with ground truth")
        video = open_video(source)
        rig = rig or rig_beside(source, video.frames.shape[1:])[0]
        found = _run_labeller(video.frames, rig) if labels is None else _labels_from(Path(labels), rig, len(video.frames))
        return {"rig": rig, "fps": video.fps or DEFAULT_FPS, "frames": video.frames, **found}
    with SequenceFile(source) as seq:
        rig_used = rig or seq.rig
        out: dict[str, Any] = {"rig": rig_used, "fps": seq.fps, "frames": seq.frames()}
        if labels == "gt":
            if not seq.has_truth:
                raise FileFormatError(source, "gt", "missing: labels 'gt' need a simulated sequence with ground truth")
            out.update(beam_uv_px=seq.truth("beam_uv_px"), midline_uv_px=None, glottis_mask=seq.truth("labels") == LABEL_CODES["glottis"])
        elif labels is None:
            out.update(_run_labeller(out["frames"], rig_used))
        else:
            out.update(_labels_from(Path(labels), rig_used, seq.n_frames))
    return out


#: What :func:`reconstruct` writes into its folder (a new run first removes these, so no stale render, GIF
#: or mesh of an earlier run is left beside the new results; nothing else in the folder is touched).
OUTPUT_PATTERNS = ("surfaces.h5", "measurements.csv", "summary.json", "measurements.png", "cycle.gif", "render_*.png",
                   *(f"meshes/[0-9]*.{kind}" for kind in MESH_KINDS))


def remove_previous_outputs(folder: Path) -> list[Path]:
    """Remove the files an earlier :func:`reconstruct` run wrote into ``folder`` (:data:`OUTPUT_PATTERNS`)."""
    removed = [path for pattern in OUTPUT_PATTERNS for path in folder.glob(pattern) if path.is_file()]
    for path in removed:
        path.unlink()
    return removed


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
) -> ReconstructResult:
    """Reconstruct a recording and write ``surfaces.h5``, ``measurements.csv``, ``summary.json``, meshes, pictures.

    Parameters
    ----------
    source : path
        Sequence ``.h5``, labels file (our ``.h5`` or HLE ``.json``) or video.
    out_dir : path
        Output folder (created).
    labels : {"gt"} or path or None
        See :func:`load_inputs`.
    rig : Rig, optional
        Overrides the source's rig (needed where none is stored or found beside it).
    options : FitOptions, optional
    render_frames : list of int, optional
        Frames rendered as PNG (default: three frames spread over the sequence).
    meshes : {"obj", "ply", "stl", "glb"} or None
        Also write one mesh file per fitted frame.
    pictures : bool
        Write the renders and plots.
    progress : callable, optional
        ``progress(stage, fraction)``.
    """
    options = options or FitOptions()
    if meshes is not None and meshes not in MESH_KINDS:
        raise ValueError(f"mesh kind must be one of {', '.join(MESH_KINDS)}, got {meshes!r}")
    out = check_output_folder(out_dir)
    with contextlib.ExitStack() as stack:
        inputs = _lazy_inputs(Path(source), labels=labels, rig=rig, stack=stack) or load_inputs(source, labels=labels, rig=rig)
        return _reconstruct(source, out, inputs, labels=labels, options=options, render_frames=render_frames, meshes=meshes,
                            pictures=pictures, progress=progress, command_line=command_line)


def _reconstruct(source, out: Path, inputs: dict[str, Any], *, labels, options: FitOptions, render_frames, meshes, pictures, progress,
                 command_line) -> ReconstructResult:
    rig_used: Rig = inputs["rig"]
    n_frames = len(inputs["beam_uv_px"])
    bad = [f for f in render_frames or () if not 0 <= f < n_frames]
    if bad:
        raise ValueError(f"frames to render {bad} lie outside the recording's frames 0 … {n_frames - 1}")
    remove_previous_outputs(out)
    result = reconstruct_labels(
        inputs["beam_uv_px"], rig_used, fps=inputs["fps"], midline_uv_px=inputs["midline_uv_px"],
        glottis_mask=inputs["glottis_mask"], frames=inputs.get("frames"), options=options, progress=progress, with_confidence=False,
    )
    # the per-vertex confidence (F × V per fold) is computed a block at a time as surfaces.h5 is written
    result = dataclasses.replace(result, confidence=StreamedConfidence(result.surfaces, result.beam_xyz_mm, rig_used.camera, fold_mask=result.fold_mask))
    surfaces, measurements, poi = result.surfaces, result.measurements, result.points_of_interest
    extra = {"source": str(source), "labels": str(labels)}
    record = provenance(extra={**extra, "command_line": command_line} if command_line else extra)
    paths = [write_surfaces(out / "surfaces.h5", surfaces, beam_xyz_mm=result.beam_xyz_mm, fps=inputs["fps"], options=options, record=record, confidence=result.confidence)]
    paths.append(write_measurements_csv(out / "measurements.csv", measurements, fps=inputs["fps"], fitted=surfaces.fitted))
    summary = {
        "format": "vocalgrid.reconstruction_summary",
        "format_version": "1.0.0",
        "n_frames": surfaces.n_frames,
        "n_fitted": int(surfaces.fitted.sum()),
        "unfitted_frames": np.flatnonzero(~surfaces.fitted).tolist(),
        "fit_seconds": result.fit_seconds,
        "points_of_interest": {"names": poi.names, **dataclasses.asdict(poi)},
        "measurements": measurements.summary,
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

        paths.extend(write_pictures(out, surfaces, measurements, render_frames=render_frames, fps=inputs["fps"], confidence=result.confidence))
    return ReconstructResult(result, paths)
