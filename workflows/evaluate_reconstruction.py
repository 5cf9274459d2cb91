"""Score a reconstruction (``surfaces.h5``) against a simulated sequence's true surfaces.

Compared region (stated in every report): per frame and fold, the true surface's vertices that the camera
sees (depth test against ``gt/depth_mm`` and on or next to the fold's pixels in ``gt/labels``; see
:func:`vocalgrid.toolkit.evaluation.reconstruction.visible_vertices`) **and** that lie within
``support_factor`` × the median dot spacing of that fold's true laser dots in that frame (the region the
laser grid samples); the fitted surface's vertices within the same distance of those dots. Distances go
to the *whole* other surface. Frames that are not fitted are counted, not scored.

Visible surface (``visible_surface`` in the report, beside it): every pixel the camera sees of each fold
(``gt/labels``), its true depth (``gt/depth_mm``) back-projected to a 3-D point, and that point's distance to
the whole fitted mesh of the fold; per fold and frame, pooled per fold and over both folds, with the
medial-edge band (pixels within ``band_px`` of the glottis, or of the other fold where the glottis is closed)
and the pixels farther than ``far_px`` from every true dot reported separately. This is what a user sees of
the reconstruction, measured or not.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import numpy as np
from scipy.spatial import cKDTree
from vocalgrid.datasets.files import FileFormatError
from vocalgrid.datasets.sequence import LABEL_CODES, SequenceFile
from vocalgrid.datasets.surfaces import read_surfaces
from vocalgrid.toolkit.evaluation.reconstruction import (
    SurfaceErrors,
    VisibleSurfaceErrors,
    measurement_errors,
    supported,
    surface_errors,
    triangulation_errors_by_depth,
    visible_surface_errors,
    visible_vertices,
)
from vocalgrid.toolkit.reconstruction import SIDES, PointsOfInterest, measure

__all__ = ["REGION_NOTE", "evaluate_reconstruction"]

REGION_NOTE = (
    "compared: true vertices seen by the camera (depth test vs gt/depth_mm, on the fold's label) within "
    "support_factor x median dot spacing of that fold's true dots, and fitted vertices within the same "
    "distance of those dots; distances are point-to-surface to the whole other mesh. Chamfer = "
    "mean(pred->gt) + mean(gt->pred), unsquared point-to-surface."
)
VISIBLE_NOTE = (
    "visible surface: every fold pixel of gt/labels, its gt/depth_mm back-projected, distance to the whole "
    "fitted mesh of that fold; medial band = pixels within band_px of the glottis (of the other fold where "
    "closed); far = pixels more than far_px from every true dot."
)


def check_video(surfaces_path: Path, gt: os.PathLike[str] | str) -> list[str]:
    """Refuse a reconstruction of another video than the sequence ``gt`` (by the video fingerprint in the
    provenance of its ``surfaces.h5``: :class:`~vocalgrid.datasets.fingerprint.VideoMismatchError`); a warning
    (in the list returned) where it has none (an older file, or made from labels alone without one)."""
    import h5py
    from vocalgrid.datasets.files import text_attr
    from vocalgrid.datasets.fingerprint import check_fingerprint, parse_fingerprint
    from vocalgrid.datasets.video import open_video

    with h5py.File(surfaces_path, "r") as f:
        try:
            record = json.loads(text_attr(f.attrs.get("provenance", "{}")))
        except (TypeError, ValueError, RecursionError):
            record = {}
    stored = parse_fingerprint(record.get("video_fingerprint")) if isinstance(record, dict) else None
    with open_video(gt, lazy=True).frames as frames:
        warning = check_fingerprint(stored, frames, made=surfaces_path, video=gt, what="surfaces")
    return [warning] if warning else []


def _check_mesh(path: Path, group: str, vertices: np.ndarray, faces: np.ndarray, n_frames: int) -> None:
    """``FileFormatError`` naming ``path`` and ``group/vertices`` or ``group/faces`` unless the vertices are
    (F, V, 3) and the faces (T, 3) integer indices into them (0 … V − 1)."""
    vertices, faces = np.asarray(vertices), np.asarray(faces)
    if vertices.ndim != 3 or vertices.shape[0] != n_frames or vertices.shape[2] != 3:
        raise FileFormatError(
            path,
            f"{group}/vertices",
            f"must be (F, V, 3) with F = {n_frames} frames, got shape {vertices.shape}",
        )
    if (
        faces.ndim != 2
        or faces.shape[1] != 3
        or not (np.issubdtype(faces.dtype, np.integer) or faces.size == 0)
    ):
        raise FileFormatError(
            path,
            f"{group}/faces",
            f"must be (T, 3) integer vertex indices, got {faces.dtype} of shape {faces.shape}",
        )
    n_vertices = vertices.shape[1]
    if faces.size and (int(faces.min()) < 0 or int(faces.max()) >= n_vertices):
        raise FileFormatError(
            path,
            f"{group}/faces",
            f"indexes vertices {int(faces.min())} … {int(faces.max())}, but the mesh has "
            f"{n_vertices} (indices 0 … {n_vertices - 1})",
        )


def _median_dot_spacing_mm(dots: np.ndarray) -> float:
    if len(dots) < 2:
        return float("nan")
    distance, _ = cKDTree(dots).query(dots, k=2)
    return float(np.median(distance[:, 1]))


def evaluate_reconstruction(
    pred: os.PathLike[str] | str,
    gt: os.PathLike[str] | str,
    *,
    frame_step: int = 1,
    support_factor: float = 1.0,
    depth_tolerance_mm: float = 0.25,
    band_px: float = 3.0,
    far_px: float = 10.0,
) -> dict[str, Any]:
    """Surface, triangulation and measurement errors of a reconstruction (mm).

    Parameters
    ----------
    pred : path
        A reconstruction folder (with ``surfaces.h5`` and ``summary.json``) or the ``surfaces.h5`` itself.
    gt : path
        The simulated sequence it was made from.
    frame_step : int
        Score every ``frame_step``-th frame's surfaces (measurements always use every frame).
    support_factor : float
        Compared region's radius around the dots, in median dot spacings.
    depth_tolerance_mm : float
        Slack of the visibility depth test.
    band_px : float
        Width of the medial-edge band of the visible-surface measure (px from the glottis).
    far_px : float
        Visible fold pixels farther than this from every true dot are also reported on their own.

    Returns
    -------
    dict
        ``surface`` (per fold and ``both``: mean, median, P95, Hausdorff, Chamfer and the one-sided terms),
        ``visible_surface`` (per fold and ``both``: mean, median, P95, max, ``medial_band``,
        ``far_from_dots``; ``per_frame``: the same per frame and fold),
        ``triangulation_by_depth``, ``measurements`` (pred, truth, abs error), frame counts, the region note.
    """
    if frame_step < 1:
        raise ValueError(f"frame_step must be ≥ 1, got {frame_step}")
    surfaces = read_surfaces(pred)
    pred_dir = surfaces.path.parent
    with SequenceFile(gt) as seq:
        warnings = check_video(
            surfaces.path, gt
        )  # first: a reconstruction of another video is refused as such
        if not seq.has_truth or not seq.surface_names():
            raise FileFormatError(gt, "gt/surface", "missing: not a simulated sequence with true surfaces")
        if seq.n_frames != surfaces.n_frames:
            raise FileFormatError(
                surfaces.path, "frame_index", f"has {surfaces.n_frames} frames, the sequence {seq.n_frames}"
            )
        camera = seq.rig.camera
        beam_xyz = seq.truth("beam_xyz_mm")
        visible = seq.truth("beam_visible")
        beam_label = seq.truth("beam_label") if seq.has("beam_label") else None
        gt_vertices = {n: seq.truth(f"surface/{n}/vertices") for n in SIDES}
        gt_faces = {n: seq.truth(f"surface/{n}/faces") for n in SIDES}
        for n in SIDES:  # a mesh whose triangles index past its vertices is a file's fault, named as such
            _check_mesh(Path(gt), f"gt/surface/{n}", gt_vertices[n], gt_faces[n], seq.n_frames)
            _check_mesh(surfaces.path, n, surfaces.vertices_mm[n], surfaces.faces[n], surfaces.n_frames)
        area_truth = seq.truth("glottal_area_mm2")
        n_frames = seq.n_frames
        gt_fps = seq.fps
        per_fold: dict[str, list[SurfaceErrors]] = {n: [] for n in SIDES}
        seen_fold: dict[str, list[VisibleSurfaceErrors]] = {n: [] for n in SIDES}
        seen_frames: list[dict[str, Any]] = []
        beam_uv = seq.truth("beam_uv_px")
        for f in range(0, n_frames, frame_step):
            depth = seq.truth("depth_mm", f)
            labels = seq.truth("labels", f)
            dots_all = beam_xyz[f][visible[f]]
            spacing = _median_dot_spacing_mm(dots_all)
            dots_uv = beam_uv[f][visible[f]]
            row: dict[str, Any] = {"frame": f}
            for name in SIDES:
                if surfaces.fold_fitted[name][f]:
                    other = next(n for n in SIDES if n != name)
                    seen = visible_surface_errors(
                        surfaces.vertices_mm[name][f].astype(float),
                        surfaces.faces[name],
                        depth,
                        labels,
                        LABEL_CODES[f"{name}_fold"],
                        camera.unproject,
                        glottis_code=LABEL_CODES["glottis"],
                        other_code=LABEL_CODES[f"{other}_fold"],
                        dots_uv_px=dots_uv,
                        band_px=band_px,
                        far_px=far_px,
                    )
                    seen_fold[name].append(seen)
                    summary = seen.summary()
                    row[name] = {
                        "mean_mm": summary["mean_mm"],
                        "p95_mm": summary["p95_mm"],
                        "n": summary["n"],
                        "medial_band_mean_mm": summary["medial_band"]["mean_mm"],
                    }
                if not surfaces.fold_fitted[name][f] or not np.isfinite(spacing):
                    continue
                code = LABEL_CODES[f"{name}_fold"]
                if beam_label is not None:
                    dots = beam_xyz[f][visible[f] & (beam_label[f] == code)]
                else:
                    dots = dots_all
                radius = support_factor * spacing
                pv = surfaces.vertices_mm[name][f].astype(float)
                gv = gt_vertices[name][f].astype(float)
                pred_mask = supported(pv, dots, radius)
                gt_mask = supported(gv, dots, radius) & visible_vertices(
                    gv, camera.project, depth, tolerance_mm=depth_tolerance_mm, labels=labels, label_code=code
                )
                per_fold[name].append(
                    surface_errors(
                        pv, surfaces.faces[name], gv, gt_faces[name], pred_mask=pred_mask, gt_mask=gt_mask
                    )
                )
            seen_frames.append(row)
    surface_report = {}
    pooled = []
    unscored: dict[str, str] = {}
    for name in SIDES:
        errors = SurfaceErrors(
            np.concatenate([e.pred_to_gt_mm for e in per_fold[name]]) if per_fold[name] else np.zeros(0),
            np.concatenate([e.gt_to_pred_mm for e in per_fold[name]]) if per_fold[name] else np.zeros(0),
        )
        pooled.append(errors)
        surface_report[name] = errors.summary() | {"frames_scored": len(per_fold[name])}
        why = _why_unscored(
            name,
            gt_vertices[name],
            surfaces.fold_fitted[name],
            errors.pred_to_gt_mm.size and errors.gt_to_pred_mm.size,
        )
        if why:
            unscored[name] = surface_report[name]["note"] = why
    both = SurfaceErrors(
        np.concatenate([e.pred_to_gt_mm for e in pooled]), np.concatenate([e.gt_to_pred_mm for e in pooled])
    )
    # "both" pools both folds: with one of them unscored it would be the other alone under another name
    surface_report["both"] = (
        both.summary()
        if not unscored
        else _not_pooled(SurfaceErrors(np.zeros(0), np.zeros(0)).summary(), unscored)
    )
    visible_report: dict[str, Any] = {
        name: VisibleSurfaceErrors.pool(seen_fold[name]).summary() | {"frames_scored": len(seen_fold[name])}
        for name in SIDES
    }
    unseen = {
        name: (
            f"the {name} fold is fitted in no frame"
            if not len(seen_fold[name])
            else f"no pixel of the {name} fold is scored"
        )
        for name in SIDES
        if not visible_report[name]["n"]
    }
    for name, why in unseen.items():
        visible_report[name]["note"] = why
    visible_report["both"] = VisibleSurfaceErrors.pool(
        [e for name in SIDES for e in seen_fold[name]]
    ).summary()
    if unseen:
        visible_report["both"] = _not_pooled(VisibleSurfaceErrors.pool([]).summary(), unseen)
    visible_report["per_frame"] = seen_frames
    visible_report["band_px"] = band_px
    visible_report["far_px"] = far_px

    truth_xyz = np.where(visible[..., None], beam_xyz, np.nan)
    pred_xyz = np.where(np.isfinite(truth_xyz), surfaces.beam_xyz_mm, np.nan)
    triangulation = triangulation_errors_by_depth(pred_xyz, truth_xyz)
    detected = np.all(np.isfinite(surfaces.beam_xyz_mm), axis=-1)

    measurement_report = _measurement_report(surfaces, gt_vertices, area_truth, pred_dir, gt_fps)
    frame_rate = {"pred_fps": surfaces.fps, "gt_fps": gt_fps}
    if not np.isclose(surfaces.fps, gt_fps, rtol=1e-9):
        frame_rate["note"] = (
            f"the reconstruction was measured at {surfaces.fps:g} fps but {Path(gt).name} was recorded at "
            f"{gt_fps:g} fps: its velocities, F0 and times are off by the factor {surfaces.fps / gt_fps:.4g} "
            f"(the truth is measured at {gt_fps:g} fps)"
        )
    return {
        "pred": str(surfaces.path),
        "gt": str(gt),
        "n_frames": n_frames,
        "n_fitted": int(surfaces.fitted.sum()),
        "frame_step": frame_step,
        "support_factor": support_factor,
        "region": REGION_NOTE,
        "surface": surface_report,
        "visible_region": VISIBLE_NOTE,
        "visible_surface": visible_report,
        "triangulation_by_depth": triangulation,
        "dots": {
            "true_visible": int(visible.sum()),
            "predicted": int(detected.sum()),
            "predicted_and_visible": int((detected & visible).sum()),
        },
        "measurements": measurement_report,
        "frame_rate": frame_rate,
        "warnings": warnings,
    }


def _why_unscored(name: str, truth: np.ndarray, fitted: np.ndarray, scored: bool) -> str | None:
    """Why fold ``name`` has no surface score (None: it has one)."""
    if scored:
        return None
    if not np.isfinite(truth).any():
        return (f"the truth's {name} fold is NaN in every frame (gt/surface/{name}/vertices): there is "
                "nothing to score it against")
    if not np.any(fitted):
        return f"the {name} fold is fitted in no frame"
    return f"no vertex of the {name} fold lies in the compared region in any scored frame"


def _not_pooled(empty: dict[str, Any], unscored: dict[str, str]) -> dict[str, Any]:
    """The ``both`` entry where a fold has no score: undefined (NaN), with the reason, not the other fold's
    alone."""
    return empty | {"note": "not scored: both folds are needed and " + "; ".join(unscored.values())}


def _measurement_report(surfaces, gt_vertices: dict[str, np.ndarray], area_truth: np.ndarray, pred_dir: Path,
                        gt_fps: float | None = None) -> dict[str, Any]:
    """Measurements of the fit (at its frame rate) and of the true surfaces (at the sequence's: ``gt_fps``),
    in the fit's vocal-fold frame at the same points."""
    summary_path = pred_dir / "summary.json"
    if not summary_path.is_file():
        return {"note": f"{summary_path} missing: no measurement comparison"}
    summary = json.loads(summary_path.read_text())
    poi_dict = {k: v for k, v in summary["points_of_interest"].items() if k != "names"}
    poi = PointsOfInterest(**{k: tuple(v) if isinstance(v, list) else v for k, v in poi_dict.items()})
    R, origin = surfaces.R_cam_from_vf, surfaces.origin_mm
    ok = np.all(np.isfinite(R.reshape(len(R), -1)), axis=1)

    def to_vf(vertices: np.ndarray) -> np.ndarray:
        out = np.einsum(
            "fji,fnj->fni",
            np.where(ok[:, None, None], R, np.eye(3)),
            vertices.astype(float) - np.where(ok[:, None], origin, 0.0)[:, None, :],
        )
        out[~ok] = np.nan
        return out

    pred_vf = {n: surfaces.vertices_vf_mm(n) for n in SIDES}
    truth_vf = {n: to_vf(gt_vertices[n]) for n in SIDES}
    for n in SIDES:  # compare on the same frames
        truth_vf[n][~surfaces.fold_fitted[n]] = np.nan
    predicted = measure(pred_vf, poi, surfaces.fps)
    truth = measure(truth_vf, poi, surfaces.fps if gt_fps is None else gt_fps)
    keys = [
        k
        for k in predicted.summary
        if k.endswith(("_amplitude_mm", "_phase_rad", "_velocity_mm_per_s")) or k == "f0_hz"
    ]
    errors = measurement_errors({k: predicted.summary[k] for k in keys}, truth.summary)
    area_pred = predicted.series["glottal_area_mm2"]
    area_same = truth.series["glottal_area_mm2"]
    both = np.isfinite(area_pred) & np.isfinite(area_same)
    series_errors = {}
    for key in predicted.series:
        a, b = predicted.series[key], truth.series[key]
        m = np.isfinite(a) & np.isfinite(b)
        if m.any() and key.endswith(("_displacement_mm", "area_mm2")):
            series_errors[key] = float(np.mean(np.abs(a[m] - b[m])))
    return {
        "definition": "same geometric measurement on the true mesh, in the fit's vocal-fold frame, same "
                      "points of interest",
        "points_of_interest": summary["points_of_interest"],
        "pred": {k: predicted.summary[k] for k in keys},
        "truth": {k: truth.summary[k] for k in keys},
        "abs_error": errors,
        "series_mean_abs_error": series_errors,
        "glottal_area_vs_gt_file_mm2": {
            "note": "gt/glottal_area_mm2 covers the whole fold length; ours the A-P range the grid sees",
            "mean_abs_error": float(np.mean(np.abs(area_pred[both] - area_truth[both])))
            if both.any()
            else float("nan"),
            "mean_abs_error_same_definition": float(np.mean(np.abs(area_pred[both] - area_same[both])))
            if both.any()
            else float("nan"),
        },
    }
