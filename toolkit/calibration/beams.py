"""The beams fitted to the indexed 3-D hits of all views: a free line per beam, and the parametric LPU.

Arrays in (flat beam index and 3-D hit per dot, camera frame, mm), small frozen results out: one 3-D line
per beam (centroid and first right singular vector, :func:`fit_beam_lines`), the lines' least-squares
common origin (:func:`common_origin`) and a nonlinear least-squares fit of the parametric model (origin,
rotation, α, centring) with point-to-ray residuals (:func:`fit_parametric`). The mirroring is a
convention, not a measurable property (a mirrored grid equals a non-mirrored one turned by 180°, see
``docs/conventions.md``): the result is mirrored, as the HLE files are. Which beam made which dot is fixed
before, by :mod:`~vocalgrid.toolkit.calibration.grid_index`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation

from vocalgrid.toolkit.geometry import ParametricLaserProjector

from .intrinsics import CalibrationError

__all__ = ["BeamLines", "ParametricFit", "fit_beam_lines", "common_origin", "fit_parametric"]


#: ``centring="auto"`` takes the symmetric centring only when its RMS is lower by more than this fraction.
_CENTRING_MARGIN = 0.01


@dataclass(frozen=True)
class BeamLines:
    """Free 3-D lines fitted per beam (flat order; NaN for beams seen in fewer than two views).

    Attributes
    ----------
    points_mm : (N, 3) array
        Centroid of each beam's hits.
    directions : (N, 3) array
        Unit direction (into the scene).
    rms_mm : (N,) array
        RMS point-to-line distance of each beam's hits.
    n_views : (N,) int array
        Views in which each beam was seen.
    """

    points_mm: np.ndarray
    directions: np.ndarray
    rms_mm: np.ndarray
    n_views: np.ndarray

    @property
    def fitted(self) -> np.ndarray:
        return np.isfinite(self.directions[:, 0])


@dataclass(frozen=True)
class ParametricFit:
    """The fitted parametric LPU and its statistics.

    Attributes
    ----------
    projector : ParametricLaserProjector
    rms_mm : float
        RMS point-to-ray distance over the hits used.
    beam_rms_mm : (N,) array
        Per-beam RMS point-to-ray distance (NaN for beams without hits).
    std_origin_mm : (3,) array
    std_rotation_rad : (3,) array
        Standard deviation of small rotations about the camera axes.
    std_beam_spacing_rad : float
    cost_by_centring : dict
        Final RMS (mm) of each centring tried.
    n_points, n_outliers : int
    """

    projector: ParametricLaserProjector
    rms_mm: float
    beam_rms_mm: np.ndarray
    std_origin_mm: np.ndarray
    std_rotation_rad: np.ndarray
    std_beam_spacing_rad: float
    cost_by_centring: dict[str, float]
    n_points: int
    n_outliers: int


def fit_beam_lines(
    beam_index: Sequence[np.ndarray],
    hits_xyz_mm: Sequence[np.ndarray],
    n_beams: int,
    *,
    min_points: int = 3,
    min_span_fraction: float = 0.25,
) -> BeamLines:
    """A 3-D line per beam through its hits over all views (centroid + first right singular vector).

    A beam gets a line only with at least ``min_points`` hits spread along it over at least
    ``min_span_fraction`` of the largest spread of any beam (short, few-point lines are poorly determined);
    the others stay NaN.

    Parameters
    ----------
    beam_index : sequence of (P_i,) int arrays
        Per view, the flat beam index ``n = x·Y + y`` of each dot (negative: not indexed, ignored).
    hits_xyz_mm : sequence of (P_i, 3) float arrays
        Per view, the 3-D hit of each dot (camera frame, mm); rows with a non-finite coordinate are ignored.
    n_beams : int
        Number of beams N (``X·Y``); the length of the results.
    min_points : int
        Fewest hits (at least 2) a beam needs to get a line.
    min_span_fraction : float
        Least spread of a beam's hits along its line, as a fraction of the largest spread of any beam.

    Returns
    -------
    BeamLines
        Per beam (flat order, N rows): the centroid of its hits (camera frame, mm), the unit direction
        (oriented to camera +z, into the scene), the RMS point-to-line distance (mm), all NaN for beams
        without a line, and the number of hits (one per view in which it was seen).
    """
    index = np.concatenate([np.asarray(b) for b in beam_index])
    xyz = np.concatenate([np.asarray(h) for h in hits_xyz_mm])
    ok = (index >= 0) & np.all(np.isfinite(xyz), axis=1)
    index, xyz = index[ok], xyz[ok]
    points = np.full((n_beams, 3), np.nan)
    directions = np.full((n_beams, 3), np.nan)
    rms = np.full(n_beams, np.nan)
    n_views = np.bincount(index, minlength=n_beams)
    order = np.argsort(index, kind="stable")
    index, xyz = index[order], xyz[order]
    unique, start, count = np.unique(index, return_index=True, return_counts=True)
    span = np.zeros(n_beams)
    for n, s, c in zip(unique, start, count):
        if c < max(2, min_points):
            continue
        pts = xyz[s : s + c]
        centre = pts.mean(axis=0)
        _, _, vt = np.linalg.svd(pts - centre, full_matrices=False)
        d = vt[0] if vt[0, 2] > 0 else -vt[0]
        along = (pts - centre) @ d
        off = (pts - centre) - np.outer(along, d)
        points[n], directions[n] = centre, d
        rms[n] = float(np.sqrt(np.mean(np.sum(off**2, axis=1))))
        span[n] = float(along.max() - along.min())
    short = span < min_span_fraction * span.max()
    points[short], directions[short], rms[short] = np.nan, np.nan, np.nan
    return BeamLines(points_mm=points, directions=directions, rms_mm=rms, n_views=n_views)


def common_origin(points_mm: np.ndarray, directions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Least-squares common point of lines (``Σ(I − ddᵀ) o = Σ(I − ddᵀ) p``) and each line's distance from it.

    Parameters
    ----------
    points_mm : (N, 3) float array
        A point on each line (camera frame, mm), e.g. :attr:`BeamLines.points_mm`.
    directions : (N, 3) float array
        Unit direction of each line; rows with a non-finite entry (unfitted beams) are ignored.

    Returns
    -------
    origin_mm : (3,) float array
        The point minimising the summed squared distance to the lines (camera frame, mm).
    distance_mm : (N,) float array
        Distance of each line from that point (mm; NaN for the ignored lines).

    Raises
    ------
    CalibrationError
        When fewer than two lines are finite.
    """
    ok = np.all(np.isfinite(directions), axis=1)
    if ok.sum() < 2:
        raise CalibrationError(f"a common origin needs at least 2 beam lines, got {int(ok.sum())}")
    p, d = points_mm[ok], directions[ok]
    projector = np.eye(3)[None] - d[:, :, None] * d[:, None, :]
    origin = np.linalg.solve(projector.sum(axis=0), np.einsum("nij,nj->i", projector, p))
    distance = np.full(len(directions), np.nan)
    off = (origin - p) - np.sum((origin - p) * d, axis=1, keepdims=True) * d
    distance[ok] = np.linalg.norm(off, axis=1)
    return origin, distance


def _model_directions_lpu(
    grid_shape: tuple[int, int], alpha: float, centring: str, mirrored: bool
) -> np.ndarray:
    probe = ParametricLaserProjector(grid_shape=grid_shape, origin_mm=np.zeros(3), R_cam_from_lpu=np.eye(3),
                                     beam_spacing_rad=alpha, centring=centring,
                                     mirrored=mirrored)  # fmt: skip
    m = probe.directions_lpu()
    return m / np.linalg.norm(m, axis=1, keepdims=True)


def _initial_alpha(lines: BeamLines, grid_shape: tuple[int, int]) -> float:
    nx, ny = grid_shape
    d = lines.directions.reshape(nx, ny, 3)
    angles = []
    for a, b in ((d[1:, :], d[:-1, :]), (d[:, 1:], d[:, :-1])):
        cos = np.sum(a * b, axis=-1)
        angles.append(np.arccos(np.clip(cos[np.isfinite(cos)], -1, 1)))
    values = np.concatenate(angles)
    if values.size == 0:
        raise CalibrationError("no two neighbouring beams were fitted: cannot estimate the beam spacing")
    return float(np.median(values))


def _kabsch(model: np.ndarray, measured: np.ndarray) -> np.ndarray:
    u, _, vt = np.linalg.svd(measured.T @ model)
    sign = np.sign(np.linalg.det(u @ vt))
    return u @ np.diag([1.0, 1.0, sign]) @ vt


def fit_parametric(
    beam_index: np.ndarray,
    hits_xyz_mm: np.ndarray,
    grid_shape: tuple[int, int],
    *,
    lines: BeamLines,
    origin_mm: np.ndarray,
    centring: str = "auto",
    mirrored: bool = True,
    outlier_sigma: float = 5.0,
) -> ParametricFit:
    """Fit origin, rotation and α of the parametric LPU to 3-D hits with point-to-ray residuals.

    Parameters
    ----------
    beam_index : (P,) int array
        Beam of each hit (flat order ``n = x·Y + y``; negative: not indexed, ignored).
    hits_xyz_mm : (P, 3) array
        The hits (camera frame, mm; rows with a non-finite coordinate are ignored). At least 10 are needed.
    grid_shape : (X, Y)
        Grid dimensions (beams along x and y).
    lines : BeamLines
        Free lines per beam (:func:`fit_beam_lines`); their directions give the starting rotation and α.
    origin_mm : (3,) array
        Starting origin of the LPU (camera frame, mm), e.g. from :func:`common_origin`.
    centring : {"auto", "hle", "symmetric"}
        ``"auto"`` fits both and keeps ``"hle"`` unless ``"symmetric"`` has a point-to-ray RMS lower by more
        than 1 %: on real and simulated data the two are nearly indistinguishable (on ``calib-hle`` they
        differ by 0.06 %, within what camera-model errors produce), and the HLE centring is the one the HLE
        files can hold.
    mirrored : bool
        The convention of the result (both describe the same beams).
    outlier_sigma : float
        Hits farther than this many robust standard deviations from their ray are dropped, once.

    Returns
    -------
    ParametricFit
        The fitted :class:`ParametricLaserProjector` (origin and ``R_cam_from_lpu`` in the camera frame, mm;
        α in rad) with its point-to-ray RMS (mm, overall and per beam), standard deviations from the
        Jacobian, the RMS of each centring tried and the counts of hits used and dropped.

    Raises
    ------
    CalibrationError
        With fewer than 10 usable hits, or no two neighbouring fitted beams to start α from.
    """
    beam_index = np.asarray(beam_index, dtype=np.int64)
    xyz = np.asarray(hits_xyz_mm, dtype=float)
    ok = (beam_index >= 0) & np.all(np.isfinite(xyz), axis=1)
    beam_index, xyz = beam_index[ok], xyz[ok]
    if len(xyz) < 10:
        raise CalibrationError(f"the parametric fit needs hits, got {len(xyz)}")
    centrings = ("hle", "symmetric") if centring == "auto" else (centring,)
    alpha0 = _initial_alpha(lines, grid_shape)
    fitted = lines.fitted
    results = {}
    for cent in centrings:
        model0 = _model_directions_lpu(grid_shape, alpha0, cent, mirrored)
        R0 = _kabsch(model0[fitted], lines.directions[fitted])
        i_x, i_y = ParametricLaserProjector(grid_shape=grid_shape, origin_mm=np.zeros(3),
                                            R_cam_from_lpu=np.eye(3), beam_spacing_rad=alpha0,
                                            centring=cent).centred_indices()  # fmt: skip
        sign = -1.0 if mirrored else 1.0

        def directions(params: np.ndarray) -> np.ndarray:
            R = R0 @ Rotation.from_rotvec(params[3:6]).as_matrix()
            alpha = math.exp(params[6])
            m = np.stack([sign * np.tan(i_x * alpha), sign * np.tan(i_y * alpha), np.ones_like(i_x)], axis=-1)
            d = m @ R.T
            return d / np.linalg.norm(d, axis=1, keepdims=True)

        def residuals(params: np.ndarray, index: np.ndarray, points: np.ndarray) -> np.ndarray:
            d = directions(params)[index]
            rel = points - params[:3]
            return (rel - np.sum(rel * d, axis=1, keepdims=True) * d).ravel()

        x0 = np.concatenate([origin_mm, np.zeros(3), [math.log(alpha0)]])
        index, points = beam_index, xyz
        n_outliers = 0
        for attempt in range(2):
            solution = least_squares(
                residuals, x0, args=(index, points), method="lm", x_scale="jac", xtol=1e-12, ftol=1e-12
            )
            dist = np.linalg.norm(solution.fun.reshape(-1, 3), axis=1)
            robust = float(np.median(dist)) / 1.1774  # σ of a 2-D Gaussian from the median distance
            keep = dist <= outlier_sigma * max(robust, 1e-9)
            if attempt == 0 and not keep.all():
                n_outliers = int((~keep).sum())
                index, points, x0 = index[keep], points[keep], solution.x
                continue
            break
        dist = np.linalg.norm(solution.fun.reshape(-1, 3), axis=1)
        rms = float(np.sqrt(np.mean(dist**2)))
        results[cent] = (rms, solution, R0, directions, index, dist, n_outliers)
    best = centrings[0]
    if len(centrings) == 2 and results["symmetric"][0] < (1.0 - _CENTRING_MARGIN) * results["hle"][0]:
        # the two centrings differ only through tan(i·α) ≠ i·tan(α), which small systematic errors (an
        # imperfect camera model) can mimic: keep the HLE centring (writable as the HLE pair) unless the
        # symmetric one fits clearly better
        best = "symmetric"
    rms, solution, R0, _, index, dist, n_outliers = results[best]
    params = solution.x
    R = R0 @ Rotation.from_rotvec(params[3:6]).as_matrix()
    alpha = math.exp(params[6])
    projector = ParametricLaserProjector(grid_shape=grid_shape, origin_mm=params[:3], R_cam_from_lpu=R,
                                         beam_spacing_rad=alpha, centring=best,
                                         mirrored=mirrored)  # fmt: skip
    J = solution.jac
    dof = max(1, J.shape[0] - J.shape[1])
    sigma2 = float(np.sum(solution.fun**2)) / dof
    try:
        cov = np.linalg.inv(J.T @ J) * sigma2
        std = np.sqrt(np.clip(np.diag(cov), 0, None))
    except np.linalg.LinAlgError:
        std = np.full(7, np.nan)
    n_beams = grid_shape[0] * grid_shape[1]
    sums = np.bincount(index, weights=dist**2, minlength=n_beams)
    counts = np.bincount(index, minlength=n_beams)
    with np.errstate(invalid="ignore", divide="ignore"):
        beam_rms = np.where(counts > 0, np.sqrt(sums / np.maximum(counts, 1)), np.nan)
    # rotation std: body-frame perturbation → camera-frame small angles have the same magnitudes
    return ParametricFit(
        projector=projector,
        rms_mm=rms,
        beam_rms_mm=beam_rms,
        std_origin_mm=std[:3],
        std_rotation_rad=np.abs(R0 @ std[3:6]),
        std_beam_spacing_rad=float(alpha * std[6]),
        cost_by_centring={k: v[0] for k, v in results.items()},
        n_points=int(len(index)),
        n_outliers=n_outliers,
    )
