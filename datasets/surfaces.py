"""Reconstruction files and runners: ``surfaces.h5``, per-frame meshes, measurement CSV, and the
runners that reconstruct a sequence (``vocalgrid reconstruct``) and score it (``vocalgrid evaluate
reconstruction``).

``surfaces.h5`` (``vocalgrid.surfaces``, version 1.0.0), one entry per video frame (none dropped):

=============================== ====================== ==================================================
name                            shape, type            meaning
=============================== ====================== ==================================================
``frame_index``                 (F,) int64             video frame number of each entry (0 … F − 1)
``fitted``                      (F,) bool              both folds fitted in this frame
``frame/R_cam_from_vf``         (F, 3, 3) float64      vocal-fold frame axes in camera coordinates
``frame/origin_mm``             (F, 3) float64         its origin, camera frame
``frame/valid``                 (F,) bool              the frame could be estimated
``<fold>/vertices``             (F, V, 3) float32      BM5 mesh, camera frame, mm; NaN where not fitted
``<fold>/faces``                (T, 3) int32           triangles (outward)
``<fold>/control_net_mm``       (F, n_v, n_u, 3)       control net, camera frame
``<fold>/control_net_vf_mm``    (F, n_v, n_u, 3)       control net, vocal-fold frame
``<fold>/fitted``, ``n_points`` (F,)                   per-fold flag, points used
``<fold>/rms_residual_mm``      (F,)                   RMS point-to-surface residual of the fit
``points/beam_xyz_mm``          (F, X, Y, 3) float64   the triangulated dots that were fitted (NaN = none)
=============================== ====================== ==================================================

``<fold>`` is ``left`` (x > 0 in the vocal-fold frame) or ``right``. Each fold group's attributes hold
the knot vectors, the net and mesh sizes, the A–P range and the template profile. Root attributes:
``format``, ``format_version``, ``fps``, ``provenance`` (JSON) and ``options`` (JSON).
"""

from __future__ import annotations

import csv
import dataclasses
import json
import logging
import os
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from vocalgrid.toolkit.geometry import Rig
from vocalgrid.toolkit.reconstruction import (
    FitOptions,
    Measurements,
    PointsOfInterest,
    SurfaceReconstruction,
    default_points_of_interest,
    fit_sequence,
    measure,
)
from vocalgrid.toolkit.tracking import label_video

from ._files import FileFormatError, atomic_path, atomic_write, parse_format_version, provenance
from .hle_dataset import HLE_CAMERA_FILE, HLE_LASER_FILE, find_hle_calibration, hle_rig, read_manual_labels
from .labels import LABELS_FORMAT, read_labels
from .rig_files import DEFAULT_IMAGE_SIZE_PX
from .sequence import LABEL_CODES, SequenceFile
from .video import open_video

__all__ = [
    "SURFACES_FORMAT",
    "ReconstructResult",
    "SurfacesFile",
    "load_inputs",
    "read_surfaces",
    "reconstruct",
    "triangulate_labels",
    "write_measurements_csv",
    "write_meshes",
    "write_surfaces",
]

logger = logging.getLogger(__name__)

SURFACES_FORMAT = "vocalgrid.surfaces"
SURFACES_VERSION = "1.0.0"
FOLDS = ("left", "right")


def _h5py():
    import h5py

    return h5py


# ------------------------------------------------------------------------------------------ labels in


def triangulate_labels(rig: Rig, beam_uv_px: np.ndarray, *, max_gap_mm: float | None = None) -> np.ndarray:
    """Triangulate labelled dots ``(F, X, Y, 2)`` (NaN = none) into ``(F, X, Y, 3)`` camera-frame points (mm).

    Invalid triangulations (behind the camera or LPU, or beyond ``max_gap_mm``) are NaN.
    """
    uv = np.asarray(beam_uv_px, dtype=float)
    n_frames = uv.shape[0]
    flat = uv.reshape(n_frames, -1, 2)
    out = np.full(flat.shape[:2] + (3,), np.nan)
    ok = np.all(np.isfinite(flat), axis=-1)
    frame, beam = np.nonzero(ok)
    if len(frame):
        tri = rig.triangulate(flat[frame, beam], beam, max_gap_mm=max_gap_mm)
        xyz = np.where(tri.valid[:, None], tri.xyz_mm, np.nan)
        out[frame, beam] = xyz
    return out.reshape(uv.shape[:3] + (3,))


# ------------------------------------------------------------------------------------------ writing


def write_surfaces(
    path: os.PathLike[str] | str,
    reconstruction: SurfaceReconstruction,
    *,
    beam_xyz_mm: np.ndarray,
    fps: float,
    options: FitOptions,
    record: dict[str, Any] | None = None,
) -> Path:
    """Write ``surfaces.h5`` (layout in the module docstring) atomically; returns the path."""
    h5py = _h5py()
    frames = reconstruction.frames

    def write(tmp: Path) -> None:
        with h5py.File(tmp, "w") as f:
            f.attrs["format"] = SURFACES_FORMAT
            f.attrs["format_version"] = SURFACES_VERSION
            f.attrs["fps"] = float(fps)
            f.attrs["provenance"] = json.dumps(record or provenance(), default=str)
            f.attrs["options"] = json.dumps(_options_dict(options))
            f["frame_index"] = np.arange(reconstruction.n_frames, dtype=np.int64)
            f["fitted"] = reconstruction.fitted
            f["frame/R_cam_from_vf"] = frames.R_cam_from_vf
            f["frame/origin_mm"] = frames.origin_mm
            f["frame/valid"] = frames.valid
            for name in FOLDS:
                fit = reconstruction.folds[name]
                g = f.create_group(name)
                vertices = reconstruction.vertices_mm(name).astype(np.float32)
                g.create_dataset("vertices", data=vertices, chunks=(1,) + vertices.shape[1:], compression="gzip", compression_opts=4)
                g["faces"] = fit.model.faces.astype(np.int32)
                g["control_net_mm"] = reconstruction.control_net_mm(name)
                g["control_net_vf_mm"] = fit.control_net_vf_mm
                g["fitted"] = fit.fitted
                g["n_points"] = fit.n_points
                g["rms_residual_mm"] = fit.rms_residual_mm
                model = fit.model
                g.attrs["side"] = model.side
                g.attrs["knots_u"] = model.knots_u
                g.attrs["knots_v"] = model.knots_v
                g.attrs["net_shape"] = (model.n_v, model.n_u)
                g.attrs["mesh_shape"] = (model.eval_v, model.eval_u)
                g.attrs["ap_range_mm"] = model.ap_range_mm
                g.attrs["profile"] = json.dumps(_profile_dict(model.profile))
            f.create_dataset("points/beam_xyz_mm", data=np.asarray(beam_xyz_mm, dtype=float), compression="gzip", compression_opts=4)

    atomic_path(path, write)
    return Path(path)


def _profile_dict(profile) -> dict[str, float]:
    return {k: getattr(profile, k) for k in ("thickness_mm", "exit_radius_mm", "glottal_angle_rad", "depth_mm", "inferior_slope_rad")}


def _options_dict(options: FitOptions) -> dict[str, Any]:
    out = {f.name: getattr(options, f.name) for f in dataclasses.fields(options) if f.name != "profile"}
    out["profile"] = None if options.profile is None else _profile_dict(options.profile)
    return out


@dataclass(frozen=True, eq=False)
class SurfacesFile:
    """The contents of a ``surfaces.h5`` (arrays as described in the module docstring)."""

    path: Path
    fps: float
    frame_index: np.ndarray
    fitted: np.ndarray
    R_cam_from_vf: np.ndarray
    origin_mm: np.ndarray
    vertices_mm: dict[str, np.ndarray]
    faces: dict[str, np.ndarray]
    fold_fitted: dict[str, np.ndarray]
    ap_range_mm: dict[str, tuple[float, float]]
    profile: dict[str, dict[str, float]]
    beam_xyz_mm: np.ndarray

    @property
    def n_frames(self) -> int:
        return len(self.frame_index)

    def vertices_vf_mm(self, name: str) -> np.ndarray:
        """Vertices of fold ``name`` in the vocal-fold frame, (F, V, 3)."""
        return np.einsum("fji,fnj->fni", self.R_cam_from_vf, self.vertices_mm[name].astype(float) - self.origin_mm[:, None, :])


def read_surfaces(path: os.PathLike[str] | str) -> SurfacesFile:
    """Read and check a ``surfaces.h5`` (a folder is taken to hold ``surfaces.h5``)."""
    h5py = _h5py()
    path = Path(path)
    if path.is_dir():
        path = path / "surfaces.h5"
    if not path.is_file():
        raise FileFormatError(path, None, "no such file")
    try:
        f = h5py.File(path, "r")
    except OSError as error:
        raise FileFormatError(path, None, f"not a readable HDF5 file: {error}") from None
    with f:
        fmt = f.attrs.get("format")
        if fmt != SURFACES_FORMAT:
            raise FileFormatError(path, "format", f"expected {SURFACES_FORMAT!r}, got {fmt!r}")
        parse_format_version(path, f.attrs.get("format_version"), supported_major=1)
        for name in ("frame_index", "fitted", "frame/R_cam_from_vf", "frame/origin_mm", "points/beam_xyz_mm") + tuple(f"{n}/vertices" for n in FOLDS):
            if name not in f:
                raise FileFormatError(path, name, "missing")
        n_frames = len(f["frame_index"])
        for name in FOLDS:
            if f[f"{name}/vertices"].shape[0] != n_frames:
                raise FileFormatError(path, f"{name}/vertices", f"has {f[f'{name}/vertices'].shape[0]} frames, frame_index {n_frames}")
        return SurfacesFile(
            path=path,
            fps=float(f.attrs["fps"]),
            frame_index=np.asarray(f["frame_index"]),
            fitted=np.asarray(f["fitted"]),
            R_cam_from_vf=np.asarray(f["frame/R_cam_from_vf"]),
            origin_mm=np.asarray(f["frame/origin_mm"]),
            vertices_mm={n: np.asarray(f[f"{n}/vertices"]) for n in FOLDS},
            faces={n: np.asarray(f[f"{n}/faces"]) for n in FOLDS},
            fold_fitted={n: np.asarray(f[f"{n}/fitted"]) for n in FOLDS},
            ap_range_mm={n: tuple(float(v) for v in f[n].attrs["ap_range_mm"]) for n in FOLDS},
            profile={n: json.loads(f[n].attrs["profile"]) for n in FOLDS},
            beam_xyz_mm=np.asarray(f["points/beam_xyz_mm"]),
        )


def write_meshes(folder: os.PathLike[str] | str, reconstruction: SurfaceReconstruction, frames: list[int], *, kind: str = "obj") -> list[Path]:
    """Both folds of each frame in ``frames`` as one mesh file ``NNNNN.obj`` / ``.ply`` (camera frame, mm).

    Frames that are not fitted are skipped (their number is simply absent), so a file name is always its
    video frame number.
    """
    if kind not in ("obj", "ply"):
        raise ValueError(f"kind must be 'obj' or 'ply', got {kind!r}")
    folder = Path(folder)
    written = []
    vertices = {n: reconstruction.vertices_mm(n) for n in FOLDS}
    faces = {n: reconstruction.folds[n].model.faces for n in FOLDS}
    for f in frames:
        if not reconstruction.fitted[f]:
            continue
        v = np.concatenate([vertices["left"][f], vertices["right"][f]])
        t = np.concatenate([faces["left"], faces["right"] + len(vertices["left"][f])])
        path = folder / f"{f:05d}.{kind}"
        with atomic_write(path) as handle:
            if kind == "obj":
                handle.write(f"# vocalgrid BM5 surfaces, frame {f}, camera frame, mm\n")
                handle.write("".join(f"v {x:.5f} {y:.5f} {z:.5f}\n" for x, y, z in v))
                handle.write("".join(f"f {a + 1} {b + 1} {c + 1}\n" for a, b, c in t))
            else:
                handle.write(f"ply\nformat ascii 1.0\ncomment vocalgrid BM5 surfaces, frame {f}, camera frame, mm\n")
                handle.write(f"element vertex {len(v)}\nproperty float x\nproperty float y\nproperty float z\n")
                handle.write(f"element face {len(t)}\nproperty list uchar int vertex_indices\nend_header\n")
                handle.write("".join(f"{x:.5f} {y:.5f} {z:.5f}\n" for x, y, z in v))
                handle.write("".join(f"3 {a} {b} {c}\n" for a, b, c in t))
        written.append(path)
    return written


def write_measurements_csv(path: os.PathLike[str] | str, measurements: Measurements, *, fps: float, fitted: np.ndarray) -> Path:
    """One row per video frame: ``frame``, ``time_s``, ``fitted`` and every series (mm, mm², mm/s); NaN empty."""
    names = list(measurements.series)
    n_frames = len(fitted)
    with atomic_write(path) as handle:
        writer = csv.writer(handle)
        writer.writerow(["frame", "time_s", "fitted", *names])
        for f in range(n_frames):
            values = [measurements.series[n][f] for n in names]
            writer.writerow([f, f"{f / fps:.6f}", int(bool(fitted[f]))] + ["" if not np.isfinite(x) else f"{x:.6f}" for x in values])
    return Path(path)


# ------------------------------------------------------------------------------------------ runner


@dataclass(frozen=True, eq=False)
class ReconstructResult:
    """What :func:`reconstruct` did: the reconstruction, its measurements and the files written."""

    reconstruction: SurfaceReconstruction
    measurements: Measurements
    points_of_interest: PointsOfInterest
    beam_xyz_mm: np.ndarray
    paths: list[Path]
    fit_seconds: float


#: Frame rate assumed for videos and labels files that do not state one (the high-speed camera's).
_DEFAULT_FPS = 4000.0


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


def _calibration_beside(source: Path, image_shape: tuple[int, int]) -> Rig:
    """The HLE calibration pair next to ``source`` (the HLE dataset layout), or a clear error."""
    found = find_hle_calibration(source)
    if found is None:
        raise ValueError(
            f"{source} carries no calibration and no {HLE_CAMERA_FILE} + {HLE_LASER_FILE} lies in its folder or "
            "the two above: give --rig (or --camera and --laser)"
        )
    return hle_rig(*found, image_shape)


def load_inputs(source: os.PathLike[str] | str, *, labels: str | None, rig: Rig | None) -> dict[str, Any]:
    """Rig, fps, dot labels and glottis input of a reconstruction.

    ``source`` is a sequence file (rig and fps from the file), a labels file (our HDF5, which holds its rig,
    or an HLE JSON), or a video (``.avi`` / ``.mp4`` / PNG folder). Without ``rig``, files without a
    calibration use the HLE pair found beside them (the HLE dataset layout).
    ``labels``: ``"gt"`` (a simulated sequence's true dots), a labels file (HLE JSON or our HDF5), or None:
    run our labeller (:func:`vocalgrid.toolkit.tracking.label_video`) on the video. The glottal midline and
    masks come with the labels (the labeller's segmentation, the file's ``GlottalMidline`` /
    ``GlottalSegmentation``); with ``"gt"`` from the sequence's ``gt/labels``.
    """
    source = Path(source)
    kind = _labels_file_kind(source)
    if kind in ("json", "labels"):
        if labels is not None:
            raise ValueError(f"{source} is itself a labels file: do not also give --labels")
        if kind == "labels":
            stored = read_labels(source)
            return {"rig": rig or stored.rig, "fps": stored.fps or _DEFAULT_FPS, **_labels_from(source, rig or stored.rig, None)}
        rig = rig or _calibration_beside(source, (DEFAULT_IMAGE_SIZE_PX[1], DEFAULT_IMAGE_SIZE_PX[0]))
        return {"rig": rig, "fps": _DEFAULT_FPS, **_labels_from(source, rig, None)}
    if kind == "video":
        if labels == "gt":
            raise ValueError("--labels gt needs a simulated sequence file (.h5) with ground truth")
        video = open_video(source)
        rig = rig or _calibration_beside(source, video.frames.shape[1:])
        found = _run_labeller(video.frames, rig) if labels is None else _labels_from(Path(labels), rig, len(video.frames))
        return {"rig": rig, "fps": video.fps or _DEFAULT_FPS, **found}
    with SequenceFile(source) as seq:
        rig_used = rig or seq.rig
        out: dict[str, Any] = {"rig": rig_used, "fps": seq.fps}
        if labels == "gt":
            if not seq.has_truth:
                raise FileFormatError(source, "gt", "missing: --labels gt needs a simulated sequence with ground truth")
            out.update(beam_uv_px=seq.truth("beam_uv_px"), midline_uv_px=None, glottis_mask=seq.truth("labels") == LABEL_CODES["glottis"])
        elif labels is None:
            out.update(_run_labeller(seq.frames(), rig_used))
        else:
            out.update(_labels_from(Path(labels), rig_used, seq.n_frames))
    return out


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
    """Reconstruct a sequence and write ``surfaces.h5``, ``measurements.csv``, ``summary.json``, meshes, pictures.

    Parameters
    ----------
    source : path
        Sequence ``.h5`` or HLE labels ``.json``.
    out_dir : path
        Output folder (created).
    labels : {"gt"} or path or None
        See :func:`load_inputs`.
    rig : Rig, optional
        Overrides the sequence's rig; required for an HLE JSON.
    options : FitOptions, optional
    render_frames : list of int, optional
        Frames rendered as PNG (default: three frames spread over the sequence).
    meshes : {"obj", "ply"} or None
        Also write one mesh file per fitted frame.
    pictures : bool
        Write the renders and plots.
    progress : callable, optional
        ``progress(stage, fraction)``.
    """
    import time

    options = options or FitOptions()
    inputs = load_inputs(source, labels=labels, rig=rig)
    rig_used: Rig = inputs["rig"]
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    xyz = triangulate_labels(rig_used, inputs["beam_uv_px"])
    n_frames = xyz.shape[0]
    start = time.perf_counter()
    reconstruction = fit_sequence(
        xyz.reshape(n_frames, -1, 3),
        rig_used.camera,
        fps=inputs["fps"],
        midline_uv_px=inputs["midline_uv_px"],
        glottis_mask=inputs["glottis_mask"],
        options=options,
        progress=progress,
    )
    fit_seconds = time.perf_counter() - start
    poi = default_points_of_interest(reconstruction)
    folds_vf = {n: reconstruction.vertices_vf_mm(n) for n in FOLDS}
    measurements = measure(folds_vf, poi, inputs["fps"])
    record = provenance(extra={"source": str(source), "labels": str(labels), "command_line": command_line} if command_line else {"source": str(source), "labels": str(labels)})
    paths = [write_surfaces(out / "surfaces.h5", reconstruction, beam_xyz_mm=xyz, fps=inputs["fps"], options=options, record=record)]
    paths.append(write_measurements_csv(out / "measurements.csv", measurements, fps=inputs["fps"], fitted=reconstruction.fitted))
    summary = {
        "format": "vocalgrid.reconstruction_summary",
        "format_version": "1.0.0",
        "n_frames": n_frames,
        "n_fitted": int(reconstruction.fitted.sum()),
        "unfitted_frames": np.flatnonzero(~reconstruction.fitted).tolist(),
        "fit_seconds": fit_seconds,
        "points_of_interest": {"names": poi.names, **dataclasses.asdict(poi)},
        "measurements": measurements.summary,
        "provenance": record,
    }
    with atomic_write(out / "summary.json") as handle:
        json.dump(summary, handle, indent=2, default=_json_value, allow_nan=True)
    paths.append(out / "summary.json")
    if render_frames is None:
        fitted_frames = np.flatnonzero(reconstruction.fitted)
        render_frames = [int(f) for f in fitted_frames[np.linspace(0, len(fitted_frames) - 1, min(3, len(fitted_frames))).astype(int)]] if len(fitted_frames) else []
    if meshes:
        paths.extend(write_meshes(out / "meshes", reconstruction, list(range(n_frames)), kind=meshes))
    if pictures:
        from .surface_pictures import write_pictures

        paths.extend(write_pictures(out, reconstruction, measurements, render_frames=render_frames, fps=inputs["fps"]))
    return ReconstructResult(reconstruction, measurements, poi, xyz, paths, fit_seconds)


def _json_value(value: Any) -> Any:
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    return str(value)
