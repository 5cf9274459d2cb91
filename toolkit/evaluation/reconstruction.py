"""Surface metrics of the reconstruction (arrays in, numbers out; mm, camera frame).

- :func:`point_to_mesh_distance` — exact distance of points to a triangle mesh (candidate triangles from a
  k-d tree of triangle centres, then the exact point–triangle distance).
- :func:`visible_vertices` — which vertices of a true surface the camera sees (depth test against the
  true depth map) and :func:`supported` — which points lie within a radius of the measured dots.
- :func:`surface_errors` — both one-sided distances (mean, median, P95, max), the symmetric Hausdorff
  distance and the Chamfer distance (variant below).
- :func:`visible_fold_points` and :func:`visible_surface_errors` — the whole surface the camera sees: every
  fold pixel's true depth back-projected, its distance to the fitted mesh, the medial-edge band (pixels near
  the glottis) and the pixels far from every dot reported separately.
- :func:`triangulation_errors_by_depth` — per-dot 3-D error binned by depth.
- :func:`measurement_errors` — absolute differences of matching measurements.

Chamfer variant: ``chamfer_mm = mean_pred_to_gt_mm + mean_gt_to_pred_mm``, the **sum** of the two one-sided
**mean, unsquared point-to-surface** distances (not point-to-point, not squared, not halved).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.ndimage import distance_transform_edt, maximum_filter
from scipy.spatial import cKDTree

__all__ = [
    "SurfaceErrors",
    "VisibleSurfaceErrors",
    "measurement_errors",
    "point_to_mesh_distance",
    "point_triangle_distance",
    "supported",
    "surface_errors",
    "triangulation_errors_by_depth",
    "visible_fold_points",
    "visible_surface_errors",
    "visible_vertices",
]


def point_triangle_distance(points: np.ndarray, a: np.ndarray, b: np.ndarray, c: np.ndarray) -> np.ndarray:
    """Exact Euclidean distance of points to triangles, element-wise.

    Parameters
    ----------
    points, a, b, c : ndarray of shape (..., 3)
        Points and triangle corners (broadcast together), mm.

    Returns
    -------
    ndarray of shape (...)
        Distance (mm) to the closest point of the (closed) triangle.
    """
    p = np.asarray(points, dtype=float)
    ab, ac, ap = b - a, c - a, p - a
    d1 = np.einsum("...k,...k->...", ab, ap)
    d2 = np.einsum("...k,...k->...", ac, ap)
    bp = p - b
    d3 = np.einsum("...k,...k->...", ab, bp)
    d4 = np.einsum("...k,...k->...", ac, bp)
    cp = p - c
    d5 = np.einsum("...k,...k->...", ab, cp)
    d6 = np.einsum("...k,...k->...", ac, cp)
    va = d3 * d6 - d5 * d4
    vb = d5 * d2 - d1 * d6
    vc = d1 * d4 - d3 * d2
    with np.errstate(invalid="ignore", divide="ignore"):
        # interior (barycentric) solution, then override by the regions outside
        denom = va + vb + vc
        v = np.where(denom != 0, vb / denom, 0.0)
        w = np.where(denom != 0, vc / denom, 0.0)
        closest = a + v[..., None] * ab + w[..., None] * ac
        # edge ab
        t_ab = np.where(d1 - d3 != 0, d1 / (d1 - d3), 0.0)
        edge_ab = (vc <= 0) & (d1 >= 0) & (d3 <= 0)
        closest = np.where(edge_ab[..., None], a + t_ab[..., None] * ab, closest)
        # edge ac
        t_ac = np.where(d2 - d6 != 0, d2 / (d2 - d6), 0.0)
        edge_ac = (vb <= 0) & (d2 >= 0) & (d6 <= 0)
        closest = np.where(edge_ac[..., None], a + t_ac[..., None] * ac, closest)
        # edge bc
        den_bc = (d4 - d3) + (d5 - d6)
        t_bc = np.where(den_bc != 0, (d4 - d3) / den_bc, 0.0)
        edge_bc = (va <= 0) & ((d4 - d3) >= 0) & ((d5 - d6) >= 0)
        closest = np.where(edge_bc[..., None], b + t_bc[..., None] * (c - b), closest)
    # vertex regions
    closest = np.where(((d1 <= 0) & (d2 <= 0))[..., None], a, closest)
    closest = np.where(((d3 >= 0) & (d4 <= d3))[..., None], b, closest)
    closest = np.where(((d6 >= 0) & (d5 <= d6))[..., None], c, closest)
    return np.linalg.norm(p - closest, axis=-1)


def point_to_mesh_distance(
    points_mm: np.ndarray, vertices_mm: np.ndarray, faces: np.ndarray, *, candidates: int = 16
) -> np.ndarray:
    """Distance of each point to a triangle mesh (mm).

    The ``candidates`` triangles whose centres are nearest to a point are tested exactly; with meshes whose
    triangles are small compared with their curvature radius this is the exact distance.

    Parameters
    ----------
    points_mm : ndarray of shape (N, 3)
        Query points (mm), in the mesh's frame (e.g. the camera frame).
    vertices_mm : ndarray of shape (V, 3)
        Mesh vertices (mm).
    faces : ndarray of int, shape (T, 3)
        Triangles as indices into ``vertices_mm``.
    candidates : int
        Triangles tested per point (those with the nearest centroids; all of them when there are fewer).

    Returns
    -------
    ndarray of shape (N,)
        Distance (mm); NaN for non-finite points. Triangles with a non-finite corner are ignored.
    """
    points = np.asarray(points_mm, dtype=float).reshape(-1, 3)
    vertices = np.asarray(vertices_mm, dtype=float)
    faces = np.asarray(faces)
    corners = vertices[faces]  # (T, 3, 3)
    good = np.all(np.isfinite(corners.reshape(len(faces), -1)), axis=1)
    corners = corners[good]
    out = np.full(len(points), np.nan)
    finite = np.all(np.isfinite(points), axis=1)
    if not len(corners) or not finite.any():
        return out
    k = min(candidates, len(corners))
    _, nearest = cKDTree(corners.mean(axis=1)).query(points[finite], k=k)
    nearest = nearest.reshape(-1, k)
    tri = corners[nearest]  # (N, k, 3, 3)
    distance = point_triangle_distance(
        points[finite][:, None, :], tri[..., 0, :], tri[..., 1, :], tri[..., 2, :]
    )
    out[finite] = distance.min(axis=1)
    return out


def visible_vertices(
    vertices_mm: np.ndarray,
    project,
    depth_mm: np.ndarray,
    *,
    tolerance_mm: float = 0.25,
    labels: np.ndarray | None = None,
    label_code: int | None = None,
) -> np.ndarray:
    """Which surface vertices the camera sees, by a depth test against the true depth map.

    A vertex is seen when it projects inside the image, onto a pixel of ``label_code`` (if labels are
    given, in the 3 × 3 neighbourhood), and is no deeper than the 3 × 3 maximum of the depth map there plus
    ``tolerance_mm`` (the maximum allows for steep surfaces sampled only at pixel centres).

    Parameters
    ----------
    vertices_mm : ndarray of shape (V, 3)
        Camera frame.
    project : callable
        ``project(xyz_mm (V, 3)) -> uv_px (V, 2)`` (e.g. ``Camera.project``).
    depth_mm : ndarray of shape (H, W)
        True z-depth per pixel (NaN on background).
    tolerance_mm : float
        How far (mm, camera z) behind the 3 × 3 maximum depth a vertex may lie and still be seen.
    labels : ndarray of shape (H, W), optional
        True label per pixel ``labels[row, col]``; used only together with ``label_code``.
    label_code : int, optional
        The label a seen vertex must have within the 3 × 3 pixels around its projection.

    Returns
    -------
    ndarray of bool, shape (V,)
        True for the vertices seen (projection rounded to the nearest pixel centre inside the image).
    """
    vertices = np.asarray(vertices_mm, dtype=float)
    height, width = depth_mm.shape
    uv = project(vertices)
    col = np.rint(uv[:, 0])
    row = np.rint(uv[:, 1])
    inside = np.isfinite(col) & np.isfinite(row) & (col >= 0) & (col < width) & (row >= 0) & (row < height)
    seen = np.zeros(len(vertices), bool)
    ci = col[inside].astype(int)
    ri = row[inside].astype(int)
    depth_max = maximum_filter(np.nan_to_num(depth_mm, nan=-np.inf), size=3)
    ok = vertices[inside, 2] <= depth_max[ri, ci] + tolerance_mm
    if labels is not None and label_code is not None:
        near_label = maximum_filter((labels == label_code).astype(np.uint8), size=3).astype(bool)
        ok &= near_label[ri, ci]
    seen[np.flatnonzero(inside)[ok]] = True
    return seen


def supported(points_mm: np.ndarray, dots_mm: np.ndarray, radius_mm: float) -> np.ndarray:
    """Whether each point lies within ``radius_mm`` of a measured dot; points (N, 3), dots (M, 3) → (N,) bool.

    Parameters
    ----------
    points_mm : (N, 3) float array
        Points to test (mm, camera frame), e.g. visible true-surface vertices; a point with a NaN is never
        supported.
    dots_mm : (M, 3) float array
        Triangulated dots (mm, same frame); rows with a non-finite value are left out.
    radius_mm : float
        Largest Euclidean distance (mm, inclusive) from a point to its nearest dot.

    Returns
    -------
    (N,) bool array
        True where a dot lies within ``radius_mm``; all False when there is no finite dot.
    """
    points = np.asarray(points_mm, dtype=float).reshape(-1, 3)
    dots = np.asarray(dots_mm, dtype=float).reshape(-1, 3)
    dots = dots[np.all(np.isfinite(dots), axis=1)]
    if not len(dots):
        return np.zeros(len(points), bool)
    distance, _ = cKDTree(dots).query(np.nan_to_num(points, nan=1e12))
    return distance <= radius_mm


@dataclass(frozen=True)
class SurfaceErrors:
    """Distances between a predicted and a true surface (mm).

    Attributes
    ----------
    pred_to_gt_mm, gt_to_pred_mm : ndarray of shape (N,), (M,)
        One-sided point-to-surface distances of the compared vertices.
    mean_mm, median_mm, p95_mm : float
        Over both directions pooled.
    hausdorff_mm : float
        ``max(max pred→gt, max gt→pred)``.
    chamfer_mm : float
        ``mean pred→gt + mean gt→pred`` (unsquared point-to-surface; see the module docstring).
    """

    pred_to_gt_mm: np.ndarray
    gt_to_pred_mm: np.ndarray

    @property
    def pooled_mm(self) -> np.ndarray:
        return np.concatenate([self.pred_to_gt_mm, self.gt_to_pred_mm])

    @property
    def mean_mm(self) -> float:
        return float(np.mean(self.pooled_mm)) if self.pooled_mm.size else float("nan")

    @property
    def median_mm(self) -> float:
        return float(np.median(self.pooled_mm)) if self.pooled_mm.size else float("nan")

    @property
    def p95_mm(self) -> float:
        return float(np.percentile(self.pooled_mm, 95)) if self.pooled_mm.size else float("nan")

    @property
    def hausdorff_mm(self) -> float:
        return float(np.max(self.pooled_mm)) if self.pooled_mm.size else float("nan")

    @property
    def chamfer_mm(self) -> float:
        if not (self.pred_to_gt_mm.size and self.gt_to_pred_mm.size):
            return float("nan")
        return float(np.mean(self.pred_to_gt_mm) + np.mean(self.gt_to_pred_mm))

    def summary(self) -> dict[str, float]:
        """All figures as a flat dict (mm)."""
        one = {}
        for name, values in (("pred_to_gt", self.pred_to_gt_mm), ("gt_to_pred", self.gt_to_pred_mm)):
            one[f"{name}_mean_mm"] = float(np.mean(values)) if values.size else float("nan")
            one[f"{name}_median_mm"] = float(np.median(values)) if values.size else float("nan")
            one[f"{name}_p95_mm"] = float(np.percentile(values, 95)) if values.size else float("nan")
            one[f"{name}_max_mm"] = float(np.max(values)) if values.size else float("nan")
        return {
            "mean_mm": self.mean_mm,
            "median_mm": self.median_mm,
            "p95_mm": self.p95_mm,
            "hausdorff_mm": self.hausdorff_mm,
            "chamfer_mm": self.chamfer_mm,
            **one,
            "n_pred": int(self.pred_to_gt_mm.size),
            "n_gt": int(self.gt_to_pred_mm.size),
        }


def surface_errors(
    pred_vertices_mm: np.ndarray,
    pred_faces: np.ndarray,
    gt_vertices_mm: np.ndarray,
    gt_faces: np.ndarray,
    *,
    pred_mask: np.ndarray | None = None,
    gt_mask: np.ndarray | None = None,
) -> SurfaceErrors:
    """Point-to-surface distances both ways between two meshes of one frame.

    Parameters
    ----------
    pred_vertices_mm, gt_vertices_mm : ndarray of shape (V, 3), (W, 3)
        Vertices of the predicted and the true mesh (mm, one common frame, e.g. the camera frame).
    pred_faces, gt_faces : ndarray of int, shape (T, 3), (S, 3)
        Their triangles, as indices into the vertex arrays.
    pred_mask, gt_mask : ndarray of bool, shape (V,), (W,), optional
        Vertices that are compared (the region both should cover); distances are always to the whole
        other surface. Default: all (predicted vertices with a non-finite coordinate are always left out).

    Returns
    -------
    SurfaceErrors
        The finite one-sided distances (mm): predicted vertices → true mesh, true vertices → predicted mesh.
    """
    pred = np.asarray(pred_vertices_mm, dtype=float)
    gt = np.asarray(gt_vertices_mm, dtype=float)
    pm = np.ones(len(pred), bool) if pred_mask is None else np.asarray(pred_mask, bool)
    gm = np.ones(len(gt), bool) if gt_mask is None else np.asarray(gt_mask, bool)
    pm = pm & np.all(np.isfinite(pred), axis=1)
    to_gt = point_to_mesh_distance(pred[pm], gt, gt_faces)
    to_pred = point_to_mesh_distance(gt[gm], pred, pred_faces)
    return SurfaceErrors(pred_to_gt_mm=to_gt[np.isfinite(to_gt)], gt_to_pred_mm=to_pred[np.isfinite(to_pred)])


def triangulation_errors_by_depth(
    pred_xyz_mm: np.ndarray, gt_xyz_mm: np.ndarray, *, bin_mm: float = 5.0
) -> list[dict[str, float]]:
    """Per-dot 3-D error ``‖pred − gt‖`` (mm) binned by the true depth ``z``.

    Parameters
    ----------
    pred_xyz_mm, gt_xyz_mm : ndarray of shape (..., 3)
        Matching dots (same beam, same frame), camera frame; pairs with a NaN are skipped.
    bin_mm : float
        Depth bin width (mm), bins aligned to multiples of it.

    Returns
    -------
    list of dict
        One per non-empty bin: ``depth_min_mm``, ``depth_max_mm``, ``n``, ``mean_mm``, ``median_mm``,
        ``p95_mm``, ``max_mm``; plus a last entry over all depths (``depth_min_mm`` = −inf).
    """
    pred = np.asarray(pred_xyz_mm, dtype=float).reshape(-1, 3)
    gt = np.asarray(gt_xyz_mm, dtype=float).reshape(-1, 3)
    ok = np.all(np.isfinite(pred), axis=1) & np.all(np.isfinite(gt), axis=1)
    error = np.linalg.norm(pred[ok] - gt[ok], axis=1)
    depth = gt[ok, 2]

    def stats(values: np.ndarray, low: float, high: float) -> dict[str, float]:
        return {
            "depth_min_mm": low,
            "depth_max_mm": high,
            "n": int(values.size),
            "mean_mm": float(np.mean(values)),
            "median_mm": float(np.median(values)),
            "p95_mm": float(np.percentile(values, 95)),
            "max_mm": float(np.max(values)),
        }

    rows = []
    if error.size:
        bins = np.floor(depth / bin_mm).astype(int)
        for b in np.unique(bins):
            rows.append(stats(error[bins == b], b * bin_mm, (b + 1) * bin_mm))
        rows.append(stats(error, float("-inf"), float("inf")))
    return rows


def measurement_errors(pred: dict[str, float], truth: dict[str, float]) -> dict[str, float]:
    """``|pred[k] − truth[k]|`` for every key both hold with finite values (phases wrapped to [0, π]).

    Parameters
    ----------
    pred, truth : dict of str to float
        Named measurements (units in the names, e.g. ``amplitude_mm``); keys ending in ``_rad`` are phases
        (radians), whose difference is wrapped to [−π, π) before the absolute value.

    Returns
    -------
    dict of str to float
        Per shared key with finite values in both, sorted by key, the absolute difference (the key's unit).
    """
    out = {}
    for key in sorted(set(pred) & set(truth)):
        a, b = float(pred[key]), float(truth[key])
        if not (np.isfinite(a) and np.isfinite(b)):
            continue
        difference = a - b
        if key.endswith("_rad"):
            difference = (difference + np.pi) % (2 * np.pi) - np.pi
        out[key] = abs(difference)
    return out


def visible_fold_points(
    depth_mm: np.ndarray, labels: np.ndarray, label_code: int, unproject
) -> tuple[np.ndarray, np.ndarray]:
    """The 3-D points of every pixel of one fold the camera sees: its true z-depth along the pixel's ray.

    Parameters
    ----------
    depth_mm : ndarray of shape (H, W)
        True z-depth per pixel (NaN on background).
    labels : ndarray of shape (H, W)
        True label per pixel.
    label_code : int
        The fold's label.
    unproject : callable
        ``unproject(uv_px (N, 2)) -> unit rays (N, 3)`` (e.g. ``Camera.unproject``).

    Returns
    -------
    points_mm : ndarray of shape (N, 3)
        Camera frame.
    pixels_rc : ndarray of int, shape (N, 2)
        Their (row, column).
    """
    depth = np.asarray(depth_mm, dtype=float)
    rows, cols = np.nonzero((np.asarray(labels) == label_code) & np.isfinite(depth))
    if not len(rows):
        return np.zeros((0, 3)), np.zeros((0, 2), int)
    rays = unproject(np.stack([cols, rows], axis=-1).astype(float))
    points = rays * (depth[rows, cols] / rays[:, 2])[:, None]
    good = np.all(np.isfinite(points), axis=1)
    return points[good], np.stack([rows, cols], axis=-1)[good]


@dataclass(frozen=True)
class VisibleSurfaceErrors:
    """Distances (mm) of the visible fold pixels' true 3-D points to the fitted surface, one fold and frame.

    Attributes
    ----------
    distance_mm : ndarray of shape (N,)
        Per visible fold pixel, the distance of its true point to the fitted mesh of that fold.
    medial_band : ndarray of bool, shape (N,)
        The pixel lies within ``band_px`` of a glottis pixel (or, where the glottis is closed, of the other
        fold's pixels): the medial edge.
    far_from_dots : ndarray of bool, shape (N,)
        The pixel lies more than ``far_px`` from every visible true dot.
    """

    distance_mm: np.ndarray
    medial_band: np.ndarray
    far_from_dots: np.ndarray

    @staticmethod
    def pool(items: list["VisibleSurfaceErrors"]) -> "VisibleSurfaceErrors":
        if not items:
            return VisibleSurfaceErrors(np.zeros(0), np.zeros(0, bool), np.zeros(0, bool))
        return VisibleSurfaceErrors(
            np.concatenate([e.distance_mm for e in items]),
            np.concatenate([e.medial_band for e in items]),
            np.concatenate([e.far_from_dots for e in items]),
        )

    def summary(self) -> dict[str, float]:
        """Mean, median, P95, max over all pixels, over the medial band and over the pixels far from dots."""

        def stats(values: np.ndarray) -> dict[str, float]:
            if not values.size:
                return {
                    "n": 0,
                    "mean_mm": float("nan"),
                    "median_mm": float("nan"),
                    "p95_mm": float("nan"),
                    "max_mm": float("nan"),
                }
            return {
                "n": int(values.size),
                "mean_mm": float(np.mean(values)),
                "median_mm": float(np.median(values)),
                "p95_mm": float(np.percentile(values, 95)),
                "max_mm": float(np.max(values)),
            }

        n = max(self.distance_mm.size, 1)
        return stats(self.distance_mm) | {
            "medial_band": stats(self.distance_mm[self.medial_band]),
            "far_from_dots": stats(self.distance_mm[self.far_from_dots])
            | {"fraction": float(self.far_from_dots.sum() / n)},
        }


def visible_surface_errors(
    pred_vertices_mm: np.ndarray,
    pred_faces: np.ndarray,
    depth_mm: np.ndarray,
    labels: np.ndarray,
    label_code: int,
    unproject,
    *,
    glottis_code: int,
    other_code: int | None = None,
    dots_uv_px: np.ndarray | None = None,
    band_px: float = 3.0,
    far_px: float = 10.0,
) -> VisibleSurfaceErrors:
    """Error of a fitted fold over every pixel of it the camera sees (one frame).

    Each fold pixel's true point (:func:`visible_fold_points`) is compared with the *whole* fitted mesh of
    that fold (point-to-surface). The medial-edge band is the pixels within ``band_px`` of a ``glottis_code``
    pixel, or, in frames without glottis pixels, of an ``other_code`` (other fold) pixel; ``far_from_dots``
    marks pixels farther than ``far_px`` from every dot of ``dots_uv_px`` ((M, 2) column, row; NaN rows
    ignored).

    Parameters
    ----------
    pred_vertices_mm : (V, 3) float array
        Vertices of the fitted mesh of this fold (mm, camera frame).
    pred_faces : (T, 3) int array
        Its triangles, as indices into ``pred_vertices_mm``.
    depth_mm : (H, W) float array
        True z-depth per pixel (mm, camera frame; NaN on background).
    labels : (H, W) int array
        True label per pixel ``labels[row, col]``.
    label_code : int
        Label of this fold's pixels.
    unproject : callable
        ``unproject(uv_px (N, 2)) -> unit rays (N, 3)`` in the camera frame (e.g. ``Camera.unproject``).
    glottis_code : int
        Label of the glottis pixels, which define the medial band.
    other_code : int, optional
        Label of the other fold, used for the band in frames without glottis pixels (closed glottis).
    dots_uv_px : (M, 2) float array, optional
        Visible dot positions ``(u, v) = (column, row)`` px; without them no pixel is far from dots, with
        none finite every pixel is.
    band_px : float
        Width (px, Euclidean distance between pixel centres, inclusive) of the medial band.
    far_px : float
        Distance (px, exclusive) from the nearest dot beyond which a pixel is far from the dots.

    Returns
    -------
    VisibleSurfaceErrors
        One entry per visible fold pixel whose true point and distance to the mesh are finite.
    """
    labels = np.asarray(labels)
    points, rc = visible_fold_points(depth_mm, labels, label_code, unproject)
    distance = point_to_mesh_distance(points, pred_vertices_mm, pred_faces)
    edge = labels == glottis_code
    if not edge.any() and other_code is not None:
        edge = labels == other_code
    if edge.any():
        band = distance_transform_edt(~edge)[rc[:, 0], rc[:, 1]] <= band_px
    else:
        band = np.zeros(len(rc), bool)
    far = np.zeros(len(rc), bool)
    if dots_uv_px is not None:
        dots = np.asarray(dots_uv_px, dtype=float).reshape(-1, 2)
        dots = dots[np.all(np.isfinite(dots), axis=1)]
        if len(dots):
            d, _ = cKDTree(dots).query(rc[:, ::-1].astype(float))
            far = d > far_px
        else:
            far[:] = True
    ok = np.isfinite(distance)
    return VisibleSurfaceErrors(distance[ok], band[ok], far[ok])
