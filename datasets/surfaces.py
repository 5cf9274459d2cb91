"""Reconstruction files: ``surfaces.h5``, per-frame meshes (OBJ / PLY / STL / GLB through trimesh) and the
measurement CSV. The runner that writes them is :mod:`vocalgrid.workflows.reconstruct`.

``surfaces.h5`` (``vocalgrid.surfaces``, version 1.1.0), one entry per video frame (none dropped):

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
``<fold>/dot_distance_mm``      (F, V) float32         per vertex: distance to the nearest of the fold's
                                                       triangulated dots (mm); NaN where not fitted (1.1)
``<fold>/seen``                 (F, V) bool            per vertex: the camera sees it (unoccluded, in the
                                                       image, on the folds' visible region) (1.1)
``points/beam_xyz_mm``          (F, X, Y, 3) float64   the triangulated dots that were fitted (NaN = none)
=============================== ====================== ==================================================

``<fold>`` is ``left`` (x > 0 in the vocal-fold frame) or ``right``. Each fold group's attributes hold
the knot vectors, the net and mesh sizes, the A–P range and the template profile. Root attributes:
``format``, ``format_version``, ``fps``, ``provenance`` (JSON), ``options`` (JSON) and, from 1.1,
``dot_spacing_mm`` (median dot spacing: within about one of it from a dot a vertex is measured). Version
1.1.0 only adds the confidence datasets; readers of 1.0 files get None for them.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from vocalgrid.toolkit.reconstruction import (
    SIDES,
    FitOptions,
    Measurements,
    SurfaceReconstruction,
    VertexConfidence,
)

from .files import (
    FileFormatError,
    atomic_path,
    atomic_write,
    damaged_file_error,
    dumps_json,
    number_attr,
    parse_format_version,
    provenance,
    text_attr,
)

__all__ = [
    "MESH_KINDS",
    "SURFACES_FORMAT",
    "SurfacesFile",
    "read_surfaces",
    "write_measurements_csv",
    "write_meshes",
    "write_surfaces",
]

SURFACES_FORMAT = "vocalgrid.surfaces"
SURFACES_VERSION = "1.1.0"
#: Mesh file kinds :func:`write_meshes` writes (through trimesh).
MESH_KINDS = ("obj", "ply", "stl", "glb")


def _h5py():
    import h5py

    return h5py


# ------------------------------------------------------------------------------------------ writing


def write_surfaces(
    path: os.PathLike[str] | str,
    reconstruction: SurfaceReconstruction,
    *,
    beam_xyz_mm: np.ndarray,
    fps: float,
    options: FitOptions,
    record: dict[str, Any] | None = None,
    confidence: VertexConfidence | None = None,
    chunk_frames: int = 64,
) -> Path:
    """Write ``surfaces.h5`` (layout in the module docstring) atomically; returns the path.

    Without ``confidence`` the per-vertex confidence datasets are left out (as in a 1.0 file). The vertices
    (and the confidence of a :class:`~vocalgrid.toolkit.reconstruction.StreamedConfidence`, which has a
    ``block(a, b)``) are evaluated and written ``chunk_frames`` frames at a time: memory stays bounded by a
    block, never the whole sequence's meshes.

    Parameters
    ----------
    path : str or os.PathLike
        The target ``surfaces.h5``.
    reconstruction : SurfaceReconstruction
        The fitted folds of F frames (vertices in mm, camera frame, evaluated here block by block).
    beam_xyz_mm : (F, X, Y, 3) float array
        Keyword-only: the triangulated dots that were fitted, mm, camera frame; NaN where there is none.
    fps : float
        Keyword-only: the recording rate (Hz), stored as the ``fps`` attribute.
    options : FitOptions
        Keyword-only: the fit options, stored as JSON in ``options``.
    record : dict, optional
        Keyword-only: the provenance record (JSON-able); default:
        :func:`~vocalgrid.datasets.files.provenance`.
    confidence : VertexConfidence or StreamedConfidence, optional
        Keyword-only: per-vertex ``dot_distance_mm`` (F, V) and ``seen`` (F, V) per fold, and
        ``dot_spacing_mm``; left out when ``None``.
    chunk_frames : int
        Keyword-only: frames evaluated and written at a time (≥ 1).

    Returns
    -------
    pathlib.Path
        ``path`` as a ``Path``.
    """
    h5py = _h5py()
    frames = reconstruction.frames

    def write(tmp: Path) -> None:
        with h5py.File(tmp, "w") as f:
            f.attrs["format"] = SURFACES_FORMAT
            f.attrs["format_version"] = SURFACES_VERSION
            f.attrs["fps"] = float(fps)
            f.attrs["provenance"] = dumps_json(record or provenance(), indent=None)
            f.attrs["options"] = dumps_json(_options_dict(options), indent=None)
            if confidence is not None:
                f.attrs["dot_spacing_mm"] = float(confidence.dot_spacing_mm)
            f["frame_index"] = np.arange(reconstruction.n_frames, dtype=np.int64)
            f["fitted"] = reconstruction.fitted
            f["frame/R_cam_from_vf"] = frames.R_cam_from_vf
            f["frame/origin_mm"] = frames.origin_mm
            f["frame/valid"] = frames.valid
            n_frames = reconstruction.n_frames
            for name in SIDES:
                fit = reconstruction.folds[name]
                g = f.create_group(name)
                model = fit.model
                n_vertices = model.eval_u * model.eval_v
                g.create_dataset(
                    "vertices",
                    (n_frames, n_vertices, 3),
                    np.float32,
                    chunks=(1, n_vertices, 3),
                    compression="gzip",
                    compression_opts=4,
                )
                g["faces"] = model.faces.astype(np.int32)
                g.create_dataset("control_net_mm", fit.control_net_vf_mm.shape, np.float64)
                g["control_net_vf_mm"] = fit.control_net_vf_mm
                g["fitted"] = fit.fitted
                g["n_points"] = fit.n_points
                g["rms_residual_mm"] = fit.rms_residual_mm
                if confidence is not None:
                    shape = (1, n_vertices)
                    g.create_dataset(
                        "dot_distance_mm",
                        (n_frames, n_vertices),
                        np.float32,
                        chunks=shape,
                        compression="gzip",
                        compression_opts=4,
                    )
                    g.create_dataset(
                        "seen",
                        (n_frames, n_vertices),
                        bool,
                        chunks=shape,
                        compression="gzip",
                        compression_opts=4,
                    )
                g.attrs["side"] = model.side
                g.attrs["knots_u"] = model.knots_u
                g.attrs["knots_v"] = model.knots_v
                g.attrs["net_shape"] = (model.n_v, model.n_u)
                g.attrs["mesh_shape"] = (model.eval_v, model.eval_u)
                g.attrs["ap_range_mm"] = model.ap_range_mm
                g.attrs["profile"] = dumps_json(_profile_dict(model.profile), indent=None)
            for a in range(0, n_frames, chunk_frames):
                b = min(a + chunk_frames, n_frames)
                if confidence is not None and hasattr(confidence, "block"):
                    distance, seen = confidence.block(a, b)
                elif confidence is not None:
                    distance = {name: confidence.dot_distance_mm[name][a:b] for name in SIDES}
                    seen = {name: confidence.seen[name][a:b] for name in SIDES}
                for name in SIDES:
                    f[f"{name}/vertices"][a:b] = reconstruction.vertices_mm(name, a, b).astype(np.float32)
                    f[f"{name}/control_net_mm"][a:b] = reconstruction.control_net_mm(name, a, b)
                    if confidence is not None:
                        f[f"{name}/dot_distance_mm"][a:b] = np.asarray(distance[name], dtype=np.float32)
                        f[f"{name}/seen"][a:b] = seen[name]
            f.create_dataset(
                "points/beam_xyz_mm",
                data=np.asarray(beam_xyz_mm, dtype=float),
                compression="gzip",
                compression_opts=4,
            )

    atomic_path(path, write)
    return Path(path)


def _profile_dict(profile) -> dict[str, float]:
    return {
        k: getattr(profile, k)
        for k in ("thickness_mm", "exit_radius_mm", "glottal_angle_rad", "depth_mm", "inferior_slope_rad")
    }


def _options_dict(options: FitOptions) -> dict[str, Any]:
    out = {f.name: getattr(options, f.name) for f in dataclasses.fields(options) if f.name != "profile"}
    out["profile"] = None if options.profile is None else _profile_dict(options.profile)
    return out


@dataclass(frozen=True, eq=False)
class SurfacesFile:
    """The contents of a ``surfaces.h5`` (arrays as described in the module docstring).

    ``dot_distance_mm`` and ``seen`` (per fold, (F, V)) are None for 1.0 files, which have no confidence."""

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
    dot_distance_mm: dict[str, np.ndarray] | None = None
    seen: dict[str, np.ndarray] | None = None
    dot_spacing_mm: float = float("nan")

    @property
    def n_frames(self) -> int:
        return len(self.frame_index)

    def vertices_vf_mm(self, name: str) -> np.ndarray:
        """Vertices of fold ``name`` in the vocal-fold frame, (F, V, 3)."""
        return np.einsum(
            "fji,fnj->fni",
            self.R_cam_from_vf,
            self.vertices_mm[name].astype(float) - self.origin_mm[:, None, :],
        )


def read_surfaces(path: os.PathLike[str] | str) -> SurfacesFile:
    """Read and check a ``surfaces.h5`` (a folder is taken to hold ``surfaces.h5``).

    Parameters
    ----------
    path : str or os.PathLike
        The ``surfaces.h5`` that :func:`vocalgrid.reconstruct_file` (``vocalgrid reconstruct``) wrote, or its
        folder.

    Returns
    -------
    SurfacesFile
        Per fold ``vertices_mm`` (F, V, 3, camera frame, mm) and ``faces``, the vocal-fold frames
        (``R_cam_from_vf``, ``origin_mm``), ``fitted`` (F,) and ``beam_xyz_mm`` (F, X, Y, 3), ``fps`` (Hz).

    Raises
    ------
    FileFormatError
        Naming the file and field for a missing, foreign, newer-major or inconsistent file.

    Examples
    --------
    >>> from vocalgrid.datasets import write_sequence
    >>> from vocalgrid.toolkit.evaluation.synthetic_video import synthetic_laser_video
    >>> rig = vg.load_rig("hle")
    >>> video = synthetic_laser_video(rig, 4, rng=0)  # numpy-rendered dots, each dot's beam known
    >>> _ = write_sequence("video.h5", vg.Sequence(frames=video.frames, fps=video.fps, rig=rig))
    >>> _ = vg.label_file("video.h5", "labels.h5", workers=1)
    >>> _ = vg.reconstruct_file("labels.h5", "out", pictures=False)
    >>> surfaces = vg.read_surfaces("out")
    >>> surfaces.n_frames, sorted(surfaces.vertices_mm), surfaces.beam_xyz_mm.shape
    (4, ['left', 'right'], (4, 18, 18, 3))
    """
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
    try:
        with f:
            return _read_surfaces(f, path)
    except FileFormatError:
        raise
    except (OSError, RuntimeError, KeyError) as error:
        raise damaged_file_error(path, error) from None
    except (TypeError, ValueError, AttributeError) as error:
        raise FileFormatError(path, None, f"unexpected content ({error})") from None


def _read_surfaces(f, path: Path) -> SurfacesFile:
    fmt = text_attr(f.attrs.get("format"))
    if fmt != SURFACES_FORMAT:
        raise FileFormatError(path, "format", f"expected {SURFACES_FORMAT!r}, got {fmt!r}")
    parse_format_version(path, text_attr(f.attrs.get("format_version")), supported_major=1)
    fps = number_attr(f.attrs.get("fps"))
    if fps is None or not (np.isfinite(fps) and fps > 0):
        raise FileFormatError(
            path, "fps", f"must be one positive frame rate (Hz), got {f.attrs.get('fps')!r}"
        )
    for name in (
        "frame_index",
        "fitted",
        "frame/R_cam_from_vf",
        "frame/origin_mm",
        "points/beam_xyz_mm",
    ) + tuple(f"{n}/vertices" for n in SIDES):
        if name not in f:
            raise FileFormatError(path, name, "missing")
    n_frames = len(f["frame_index"])
    for name in SIDES:
        if f[f"{name}/vertices"].shape[0] != n_frames:
            raise FileFormatError(
                path,
                f"{name}/vertices",
                f"has {f[f'{name}/vertices'].shape[0]} frames, frame_index {n_frames}",
            )
    profile = {}
    for n in SIDES:
        try:
            profile[n] = json.loads(text_attr(f[n].attrs["profile"]))
        except (KeyError, TypeError, json.JSONDecodeError) as error:
            raise FileFormatError(path, f"{n}.attrs.profile", f"not a JSON profile ({error})") from None
    return SurfacesFile(
        path=path,
        fps=float(fps),
        frame_index=np.asarray(f["frame_index"]),
        fitted=np.asarray(f["fitted"]),
        R_cam_from_vf=np.asarray(f["frame/R_cam_from_vf"]),
        origin_mm=np.asarray(f["frame/origin_mm"]),
        vertices_mm={n: np.asarray(f[f"{n}/vertices"]) for n in SIDES},
        faces={n: np.asarray(f[f"{n}/faces"]) for n in SIDES},
        fold_fitted={n: np.asarray(f[f"{n}/fitted"]) for n in SIDES},
        ap_range_mm={n: tuple(float(v) for v in f[n].attrs["ap_range_mm"]) for n in SIDES},
        profile=profile,
        beam_xyz_mm=np.asarray(f["points/beam_xyz_mm"]),
        dot_distance_mm=_confidence(f, path, "dot_distance_mm", n_frames),
        seen=_confidence(f, path, "seen", n_frames),
        dot_spacing_mm=float(f.attrs.get("dot_spacing_mm", float("nan"))),
    )


def _confidence(f, path: Path, name: str, n_frames: int) -> dict[str, np.ndarray] | None:
    """A per-vertex confidence dataset of both folds, or None when the file has none (1.0)."""
    if not all(f"{n}/{name}" in f for n in SIDES):
        return None
    out = {}
    for n in SIDES:
        data = np.asarray(f[f"{n}/{name}"])
        expected = f[f"{n}/vertices"].shape[:2]
        if data.shape != expected:
            raise FileFormatError(path, f"{n}/{name}", f"has shape {data.shape}, the vertices {expected}")
        out[n] = data
    return out


def write_meshes(
    folder: os.PathLike[str] | str,
    reconstruction: SurfaceReconstruction,
    frames: list[int],
    *,
    kind: str = "obj",
) -> list[Path]:
    """Both folds of each frame in ``frames`` as one mesh file ``NNNNN.<kind>`` (camera frame, mm), via
    trimesh.

    ``kind`` is one of :data:`MESH_KINDS`. Frames that are not fitted are skipped (their number is simply
    absent), so a file name is always its video frame number.

    Parameters
    ----------
    folder : str or os.PathLike
        The output folder (created with its parents if missing).
    reconstruction : SurfaceReconstruction
        The fitted folds.
    frames : list of int
        Video frame numbers (0 … F − 1) to write.
    kind : {"obj", "ply", "stl", "glb"}
        Keyword-only: the mesh format, also the file suffix.

    Returns
    -------
    list of pathlib.Path
        The files written, in the order of ``frames``; each holds the left fold's vertices (mm, camera frame)
        then the right's, with the right's triangles offset accordingly.

    Raises
    ------
    ValueError
        ``kind`` is not one of :data:`MESH_KINDS`.
    ImportError
        trimesh is not installed.
    """
    import trimesh

    if kind not in MESH_KINDS:
        raise ValueError(f"mesh kind must be one of {', '.join(MESH_KINDS)}, got {kind!r}")
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    written = []
    faces = {n: reconstruction.folds[n].model.faces for n in SIDES}
    for f in frames:
        if not reconstruction.fitted[f]:
            continue
        vertices = {n: reconstruction.vertices_mm(n, f, f + 1) for n in SIDES}  # one frame at a time
        v = np.concatenate([vertices["left"][0], vertices["right"][0]])
        t = np.concatenate([faces["left"], faces["right"] + len(vertices["left"][0])])
        mesh = trimesh.Trimesh(vertices=v, faces=t, process=False)
        path = folder / f"{f:05d}.{kind}"
        atomic_path(path, lambda tmp, mesh=mesh: mesh.export(tmp, file_type=kind))
        written.append(path)
    return written


def write_measurements_csv(
    path: os.PathLike[str] | str, measurements: Measurements, *, fps: float, fitted: np.ndarray
) -> Path:
    """One row per video frame: ``frame``, ``time_s``, ``fitted`` and every series (mm, mm², mm/s); NaN empty.

    Parameters
    ----------
    path : str or os.PathLike
        The target ``.csv`` file (written atomically).
    measurements : Measurements
        Its ``series`` maps each name to an (F,) float array (the unit is in the name: mm, mm², mm/s); one
        column each, in the mapping's order, written with 6 decimals.
    fps : float
        Keyword-only: the recording rate (Hz): ``time_s = frame / fps``.
    fitted : (F,) bool array
        Keyword-only: whether each frame was fitted (written as 1 / 0); its length sets the number of rows.

    Returns
    -------
    pathlib.Path
        ``path`` as a ``Path``.
    """
    names = list(measurements.series)
    n_frames = len(fitted)
    with atomic_write(path) as handle:
        writer = csv.writer(handle)
        writer.writerow(["frame", "time_s", "fitted", *names])
        for f in range(n_frames):
            values = [measurements.series[n][f] for n in names]
            writer.writerow(
                [f, f"{f / fps:.6f}", int(bool(fitted[f]))]
                + ["" if not np.isfinite(x) else f"{x:.6f}" for x in values]
            )
    return Path(path)
