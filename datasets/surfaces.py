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

from ._files import FileFormatError, atomic_path, atomic_write, parse_format_version, provenance
from .sequence import LABEL_CODES, SequenceFile

__all__ = [
    "SURFACES_FORMAT",
    "ReconstructResult",
    "SurfacesFile",
    "read_hle_glottis",
    "read_hle_labels",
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


def _read_labels_json(path: os.PathLike[str] | str) -> dict[str, Any]:
    """An HLE labels document; unlike calibration files these hold the ``NaN`` literal for unseen dots."""
    path = Path(path)
    if not path.is_file():
        raise FileFormatError(path, None, "no such file")
    try:
        document = json.loads(path.read_text(encoding="utf-8"))
    except (UnicodeDecodeError, ValueError) as error:
        raise FileFormatError(path, None, f"not valid JSON ({error})") from None
    if not isinstance(document, dict):
        raise FileFormatError(path, None, "must hold a JSON object")
    return document


def read_hle_labels(path: os.PathLike[str] | str, grid_shape: tuple[int, int]) -> tuple[np.ndarray, np.ndarray | None]:
    """Dot positions from an HLE-layout labels JSON.

    Parameters
    ----------
    path : path
        JSON with ``2DPoints`` (F × X' × Y' × 2 or F × N' × 2 in flat order, (x, y) px, NaN = not seen) and
        optionally ``Offset`` ([dx, dy], added to the stored grid indices to give the beam indices) and
        ``GlottalMidline`` (F × 2 × 2).
    grid_shape : (X, Y)
        The rig's grid.

    Returns
    -------
    beam_uv_px : ndarray of shape (F, X, Y, 2)
        NaN where a beam has no dot.
    midline_uv_px : ndarray of shape (F, 2, 2) or None
    """
    document = _read_labels_json(path)
    if "2DPoints" not in document:
        raise FileFormatError(path, "2DPoints", "missing")
    try:
        points = np.array(document["2DPoints"], dtype=float)
    except (TypeError, ValueError):
        raise FileFormatError(path, "2DPoints", "must be a regular F × X × Y × 2 (or F × N × 2) array") from None
    nx, ny = grid_shape
    offset = np.array(document.get("Offset", [0, 0]), dtype=float)
    if offset.shape != (2,) or not np.all(offset == np.round(offset)):
        raise FileFormatError(path, "Offset", f"must be two integers, got {document.get('Offset')!r}")
    if points.ndim == 3 and points.shape[2] == 2:
        n_stored = points.shape[1]
        sx = nx if n_stored == nx * ny else None
        if sx is None:
            raise FileFormatError(path, "2DPoints", f"flat layout with {n_stored} dots per frame does not match the {nx}×{ny} grid")
        points = points.reshape(points.shape[0], nx, ny, 2)
    if points.ndim != 4 or points.shape[3] != 2:
        raise FileFormatError(path, "2DPoints", f"must be F × X × Y × 2, got shape {points.shape}")
    out = np.full((points.shape[0], nx, ny, 2), np.nan)
    dx, dy = int(offset[0]), int(offset[1])
    xs, ys = np.arange(points.shape[1]) + dx, np.arange(points.shape[2]) + dy
    keep_x, keep_y = (xs >= 0) & (xs < nx), (ys >= 0) & (ys < ny)
    out[:, xs[keep_x][:, None], ys[keep_y][None, :]] = points[:, keep_x][:, :, keep_y]
    midline = None
    if "GlottalMidline" in document:
        try:
            midline = np.array(document["GlottalMidline"], dtype=float).reshape(points.shape[0], 2, 2)
        except (TypeError, ValueError):
            raise FileFormatError(path, "GlottalMidline", "must be F × 2 × 2") from None
    return out, midline


def read_hle_glottis(path: os.PathLike[str] | str, image_shape: tuple[int, int]) -> np.ndarray | None:
    """Glottis masks (F, H, W) rasterised from an HLE labels JSON's ``GlottalSegmentation`` polygons (px); None if absent."""
    import cv2

    document = _read_labels_json(path)
    polygons = document.get("GlottalSegmentation")
    if polygons is None:
        return None
    masks = np.zeros((len(polygons),) + tuple(image_shape), np.uint8)
    for f, polygon in enumerate(polygons):
        try:
            points = np.array(polygon, dtype=float).reshape(-1, 2)
        except (TypeError, ValueError):
            raise FileFormatError(path, f"GlottalSegmentation[{f}]", "must be a list of (x, y) points") from None
        if len(points) >= 3 and np.all(np.isfinite(points)):
            cv2.fillPoly(masks[f], [np.round(points).astype(np.int32)], 1)
    return masks.astype(bool)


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


def load_inputs(source: os.PathLike[str] | str, *, labels: str | None, rig: Rig | None) -> dict[str, Any]:
    """Rig, fps, dot labels and glottis midline input of a reconstruction.

    ``source`` is a sequence file (rig and fps from the file) or an HLE labels JSON (then ``rig`` is
    required). ``labels``: ``"gt"`` (the sequence's true dots ``gt/beam_uv_px``), a path to an HLE-layout
    labels JSON, or None (run the labeller: not available yet). The glottal midline comes from the labels
    file's ``GlottalMidline`` if present, else from the sequence's glottis mask (``gt/labels == glottis``;
    until the segmentation module exists).
    """
    source = Path(source)
    out: dict[str, Any] = {"midline_uv_px": None, "glottis_mask": None}
    if source.suffix.lower() == ".json":
        if rig is None:
            raise ValueError("an HLE labels JSON carries no calibration: give --rig (or --camera and --laser)")
        uv, midline = read_hle_labels(source, rig.grid_shape)
        document = _read_labels_json(source)
        masks = read_hle_glottis(source, rig.camera.image_shape)
        out.update(rig=rig, fps=float(document.get("RecordedFrameRateHz", 4000.0)), beam_uv_px=uv, midline_uv_px=midline, glottis_mask=masks)
        if midline is None and masks is None:
            raise FileFormatError(source, "GlottalMidline", "missing (and no GlottalSegmentation): the fold frame needs the glottal midline")
        return out
    with SequenceFile(source) as seq:
        out["rig"] = rig or seq.rig
        out["fps"] = seq.fps
        if labels is None:
            raise ValueError(
                "the labeller (vocalgrid.toolkit.labelling / tracking) is not available yet: "
                "give --labels gt (simulated sequences) or --labels LABELS.json (HLE layout)"
            )
        if labels == "gt":
            out["beam_uv_px"] = seq.truth("beam_uv_px")
        else:
            uv, midline = read_hle_labels(labels, out["rig"].grid_shape)
            if len(uv) != seq.n_frames:
                raise FileFormatError(labels, "2DPoints", f"has {len(uv)} frames, the video {seq.n_frames}")
            out["beam_uv_px"] = uv
            out["midline_uv_px"] = midline
            out["glottis_mask"] = read_hle_glottis(labels, out["rig"].camera.image_shape)
        if out["midline_uv_px"] is None and out["glottis_mask"] is None:
            if not seq.has("labels"):
                raise FileFormatError(source, "gt/labels", "missing: no glottis segmentation to take the midline from")
            out["glottis_mask"] = seq.truth("labels") == LABEL_CODES["glottis"]
    return out


def reconstruct(
    source: os.PathLike[str] | str,
    out_dir: os.PathLike[str] | str,
    *,
    labels: str | None = "gt",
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
