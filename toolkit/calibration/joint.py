"""Joint refinement of the whole rig: one least-squares problem over the camera intrinsics and distortion,
every board pose (the intrinsics views and the board images of the laser views), the parametric LPU
(origin, rotation, α) and the laser-dot observations.

Residuals are image-space: a board corner's reprojection, and a dot's reprojection through its beam and the
board plane of its view (``uv = project(o + s·d)`` with the beam line meeting the plane). Each group is
divided by its own robust noise level (estimated from the residuals and re-estimated after every round), a
Huber loss keeps single bad detections from pulling the solution, and observations farther than
``outlier_sigma`` noise levels are dropped between rounds. The Jacobian is sparse (a corner depends on the
intrinsics and its view's pose only; a dot also on the 7 LPU parameters) and is handed to
:func:`scipy.optimize.least_squares` as a sparsity pattern; the covariance of all parameters is
``(JᵀJ)⁻¹`` scaled by the reduced χ² at the solution.

Frames and units follow ``docs/conventions.md``.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy import sparse
from scipy.sparse.linalg import LinearOperator
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation

from vocalgrid.toolkit.geometry import BeamLineLaserProjector, Camera, ParametricLaserProjector, Rig

from .intrinsics import INTRINSIC_NAMES, CalibrationError

__all__ = [
    "BoardView",
    "DotView",
    "JointCalibration",
    "refine_jointly",
    "project_opencv",
    "LPU_NAMES",
    "CameraChoice",
    "choose_free_intrinsics",
    "CAMERA_GROUPS",
]

log = logging.getLogger(__name__)

#: Names of the LPU parameters, in the order of :attr:`JointCalibration.lpu_covariance`: origin (mm),
#: small rotation about the camera axes (rad), α (rad).
LPU_NAMES = (
    "origin_x_mm",
    "origin_y_mm",
    "origin_z_mm",
    "rot_x_rad",
    "rot_y_rad",
    "rot_z_rad",
    "beam_spacing_rad",
)


@dataclass(frozen=True)
class BoardView:
    """Board corners seen in one image, with a starting pose.

    Attributes
    ----------
    name : str
    uv_px : (M, 2) array
    xyz_board_mm : (M, 3) array
    R_cam_from_board : (3, 3) array
    t_cam_from_board_mm : (3,) array
    """

    name: str
    uv_px: np.ndarray
    xyz_board_mm: np.ndarray
    R_cam_from_board: np.ndarray
    t_cam_from_board_mm: np.ndarray


@dataclass(frozen=True)
class DotView:
    """The labelled laser dots of one laser view (its board is ``board``).

    Attributes
    ----------
    board : BoardView
    dots_uv_px : (D, 2) array
    beam_index : (D,) int array
        Flat beam index per dot; ``-1`` for dots without a beam (ignored).
    """

    board: BoardView
    dots_uv_px: np.ndarray
    beam_index: np.ndarray


@dataclass(frozen=True)
class JointCalibration:
    """Result of :func:`refine_jointly`.

    Attributes
    ----------
    rig : Rig
        Refined camera with the refined parametric LPU.
    camera : Camera
    projector : ParametricLaserProjector
    std_intrinsics : (9,) array
        Standard deviations in the order of :data:`~vocalgrid.toolkit.calibration.INTRINSIC_NAMES` (k3: 0
        when fixed).
    std_lpu : (7,) array
        Standard deviations in the order of :data:`LPU_NAMES`.
    frame_covariance : (16, 16) array
        Joint covariance of the 9 intrinsics and the 7 LPU parameters (what triangulation depends on).
    sigma_corner_px, sigma_dot_px : float
        Robust noise level of the corner residuals of the intrinsics views and of the dot residuals (per
        coordinate, px).
    sigma_laser_corner_px : float
        Robust noise level of the corner residuals of the laser views' boards (each corner group is
        weighted by its own level).
    corner_rms_px, dot_rms_px : float
        Reprojection RMS (per point, both coordinates) of the inliers.
    n_corners, n_dots : int
        Inliers used.
    n_corner_outliers, n_dot_outliers : int
    board_views : tuple of BoardView
        Every board view with its refined pose (intrinsics views first, then the laser views' boards).
    view_rms_px : dict
        Per board view: corner reprojection RMS (px) of its inliers.
    dot_view_rms_px : dict
        Per laser view: dot reprojection RMS (px) of its inliers.
    iterations : int
        Function evaluations of the last round.
    free_intrinsics : tuple of str
        The camera parameters that were refined (the others kept the starting camera's values; their
        covariance rows are 0).
    """

    rig: Rig
    camera: Camera
    projector: ParametricLaserProjector
    std_intrinsics: np.ndarray
    std_lpu: np.ndarray
    frame_covariance: np.ndarray
    sigma_corner_px: float
    sigma_dot_px: float
    corner_rms_px: float
    dot_rms_px: float
    n_corners: int
    n_dots: int
    n_corner_outliers: int
    n_dot_outliers: int
    board_views: tuple[BoardView, ...]
    view_rms_px: dict[str, float]
    dot_view_rms_px: dict[str, float]
    iterations: int
    sigma_laser_corner_px: float = math.nan
    free_intrinsics: tuple[str, ...] = INTRINSIC_NAMES

    def summary(self) -> dict[str, object]:
        cam, p = self.camera, self.projector
        return {
            "fx_px": cam.fx_px, "fy_px": cam.fy_px, "cx_px": cam.cx_px, "cy_px": cam.cy_px,
            "distortion": list(cam.distortion), "std": dict(zip(INTRINSIC_NAMES,
                                                                self.std_intrinsics.tolist())),
            "origin_mm": p.origin_mm.tolist(), "beam_spacing_rad": p.beam_spacing_rad,
            "central_axis": p.central_axis.tolist(), "std_lpu": dict(zip(LPU_NAMES, self.std_lpu.tolist())),
            "sigma_corner_px": self.sigma_corner_px, "sigma_laser_corner_px": self.sigma_laser_corner_px,
            "sigma_dot_px": self.sigma_dot_px, "corner_rms_px": self.corner_rms_px,
            "dot_rms_px": self.dot_rms_px, "corners": self.n_corners, "dots": self.n_dots,
            "corner_outliers": self.n_corner_outliers, "dot_outliers": self.n_dot_outliers,
            "board_views": len(self.board_views), "free_intrinsics": list(self.free_intrinsics),
        }  # fmt: skip


def project_opencv(xyz_mm: np.ndarray, intrinsics: np.ndarray) -> np.ndarray:
    """Pixels of camera-frame points with ``intrinsics = (fx, fy, cx, cy, k1, k2, p1, p2, k3)`` (the OpenCV
    model of :meth:`Camera.project`, without its validity checks).

    Parameters
    ----------
    xyz_mm : (N, 3) float array
        Points in the camera frame (mm); z should be positive (in front of the camera).
    intrinsics : (9,) float array
        ``fx, fy, cx, cy`` (px) and the ``opencv5`` distortion coefficients ``k1, k2, p1, p2, k3``.

    Returns
    -------
    (N, 2) float array
        ``uv_px`` of the points (px; OpenCV pixel centres).
    """
    fx, fy, cx, cy, k1, k2, p1, p2, k3 = intrinsics
    x = xyz_mm[:, 0] / xyz_mm[:, 2]
    y = xyz_mm[:, 1] / xyz_mm[:, 2]
    r2 = x * x + y * y
    radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
    xd = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
    yd = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y
    return np.stack([fx * xd + cx, fy * yd + cy], axis=-1)


def _intrinsic_indices(names: Sequence[str]) -> list[int]:
    unknown = [n for n in names if n not in INTRINSIC_NAMES]
    if unknown:
        raise ValueError(
            f"free_intrinsics: {unknown} are not intrinsics (expected names of {', '.join(INTRINSIC_NAMES)})"
        )
    return sorted(INTRINSIC_NAMES.index(n) for n in set(names))


def _camera_vector(camera: Camera) -> np.ndarray:
    return np.array([camera.fx_px, camera.fy_px, camera.cx_px, camera.cy_px, *camera.distortion], dtype=float)


class _Problem:
    """Parameter layout and residuals: [intrinsics (9, k3 maybe held), poses (6 per board view), LPU (7)]."""

    def __init__(self, camera: Camera, boards: Sequence[BoardView], dot_views: Sequence[tuple[int, DotView]],
                 projector: ParametricLaserProjector, fix_k3: bool, fix_distortion: bool,
                 free: Sequence[int] | None = None) -> None:  # fmt: skip
        self.camera = camera
        self.boards = list(boards)
        self.projector = projector
        if free is None:
            self.free_intrinsics = [
                i for i in range(9) if not ((fix_k3 and i == 8) or (fix_distortion and i >= 4))
            ]
        else:
            self.free_intrinsics = sorted(set(int(i) for i in free))
        self.intrinsics0 = _camera_vector(camera)
        self.n_intr = len(self.free_intrinsics)
        self.n_views = len(self.boards)
        self.pose0 = self.n_intr
        self.lpu0 = self.pose0 + 6 * self.n_views
        self.n_params = self.lpu0 + 7
        # corners, flattened
        self.c_view = np.concatenate([np.full(len(b.uv_px), v) for v, b in enumerate(self.boards)])
        self.c_xyz = np.concatenate([b.xyz_board_mm for b in self.boards])
        self.c_uv = np.concatenate([b.uv_px for b in self.boards])
        laser_views = {v for v, _ in dot_views}
        self.c_group = np.concatenate(
            [np.full(len(b.uv_px), int(v in laser_views), np.int64) for v, b in enumerate(self.boards)]
        )
        # dots, flattened
        views, beams, uvs = [], [], []
        for v, dv in dot_views:
            ok = np.asarray(dv.beam_index) >= 0
            views.append(np.full(int(ok.sum()), v))
            beams.append(np.asarray(dv.beam_index)[ok])
            uvs.append(np.asarray(dv.dots_uv_px, dtype=float)[ok])
        self.d_view = np.concatenate(views) if views else np.zeros(0, np.int64)
        self.d_beam = np.concatenate(beams) if beams else np.zeros(0, np.int64)
        self.d_uv = np.concatenate(uvs) if uvs else np.zeros((0, 2))
        self.R0 = projector.R_cam_from_lpu.copy()
        probe = ParametricLaserProjector(grid_shape=projector.grid_shape, origin_mm=np.zeros(3),
                                         R_cam_from_lpu=np.eye(3),
                                         beam_spacing_rad=projector.beam_spacing_rad,
                                         centring=projector.centring)  # fmt: skip
        self.i_x, self.i_y = probe.centred_indices()
        self.sign = -1.0 if projector.mirrored else 1.0
        self.c_keep = np.ones(len(self.c_uv), bool)
        self.d_keep = np.ones(len(self.d_uv), bool)
        self.sigma_c = np.ones(2)  # per corner group: intrinsics views, laser views' boards
        self.sigma_d = 1.0
        self.dot_weight = 1.0

    # ---------------------------------------------------------------- packing

    def x0(self) -> np.ndarray:
        x = np.zeros(self.n_params)
        x[: self.n_intr] = self.intrinsics0[self.free_intrinsics]
        for v, b in enumerate(self.boards):
            x[self.pose0 + 6 * v : self.pose0 + 6 * v + 3] = Rotation.from_matrix(
                b.R_cam_from_board
            ).as_rotvec()
            x[self.pose0 + 6 * v + 3 : self.pose0 + 6 * v + 6] = b.t_cam_from_board_mm
        x[self.lpu0 : self.lpu0 + 3] = self.projector.origin_mm
        x[self.lpu0 + 6] = math.log(self.projector.beam_spacing_rad)
        return x

    def intrinsics(self, x: np.ndarray) -> np.ndarray:
        full = self.intrinsics0.copy()
        full[self.free_intrinsics] = x[: self.n_intr]
        return full

    def poses(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        block = x[self.pose0 : self.lpu0].reshape(-1, 6)
        return Rotation.from_rotvec(block[:, :3]).as_matrix(), block[:, 3:]

    def lpu(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
        p = x[self.lpu0 :]
        R = Rotation.from_rotvec(p[3:6]).as_matrix() @ self.R0  # small rotation about the camera axes
        alpha = math.exp(p[6])
        return p[:3], R, alpha

    def directions(self, R: np.ndarray, alpha: float) -> np.ndarray:
        m = np.stack(
            [
                self.sign * np.tan(self.i_x * alpha),
                self.sign * np.tan(self.i_y * alpha),
                np.ones_like(self.i_x),
            ],
            axis=-1,
        )
        d = m @ R.T
        return d / np.linalg.norm(d, axis=1, keepdims=True)

    # ---------------------------------------------------------------- residuals

    def predictions(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        intr = self.intrinsics(x)
        Rs, ts = self.poses(x)
        xyz = np.einsum("nij,nj->ni", Rs[self.c_view], self.c_xyz) + ts[self.c_view]
        corner_uv = project_opencv(xyz, intr)
        origin, R, alpha = self.lpu(x)
        d = self.directions(R, alpha)[self.d_beam]
        normal = Rs[self.d_view, :, 2]
        point = ts[self.d_view]
        s = np.sum(normal * (point - origin), axis=1) / np.sum(normal * d, axis=1)
        hits = origin + s[:, None] * d
        dot_uv = project_opencv(hits, intr)
        return corner_uv, dot_uv

    def residuals(self, x: np.ndarray) -> np.ndarray:
        corner_uv, dot_uv = self.predictions(x)
        rc = ((corner_uv - self.c_uv) / self.sigma_c[self.c_group][:, None])[self.c_keep].ravel()
        rd = ((dot_uv - self.d_uv)[self.d_keep] * (self.dot_weight / self.sigma_d)).ravel()
        return np.concatenate([rc, rd])

    def jacobian(self, x: np.ndarray) -> sparse.csr_matrix:
        """Forward-difference Jacobian over the sparsity pattern: one evaluation per global parameter, and
        one per pose coordinate for all views at once (their rows do not overlap)."""
        r0 = self.residuals(x)
        pattern = self.sparsity().tocsc()
        data = np.zeros(pattern.nnz)
        steps = 1e-7 * np.maximum(np.abs(x), 1e-2)
        steps[self.pose0 : self.lpu0] = np.tile([1e-7, 1e-7, 1e-7, 1e-6, 1e-6, 1e-6], self.n_views)
        groups = [[c] for c in range(self.n_intr)] + [[c] for c in range(self.lpu0, self.n_params)]
        groups += [list(range(self.pose0 + k, self.lpu0, 6)) for k in range(6)]
        for group in groups:
            xp = x.copy()
            xp[group] += steps[group]
            dr = self.residuals(xp) - r0
            for c in group:
                lo, hi = pattern.indptr[c], pattern.indptr[c + 1]
                data[lo:hi] = dr[pattern.indices[lo:hi]] / steps[c]
        return sparse.csc_matrix((data, pattern.indices, pattern.indptr), shape=pattern.shape).tocsr()

    def sparsity(self) -> sparse.csr_matrix:
        rows, cols = [], []
        n_c = int(self.c_keep.sum())
        views_c = self.c_view[self.c_keep]
        r = np.arange(2 * n_c)
        for block, views, offset, with_lpu in ((r, views_c, 0, False),
                                               (np.arange(2 * int(self.d_keep.sum())),
                                                self.d_view[self.d_keep], 2 * n_c, True)):  # fmt: skip
            if not len(block):
                continue
            point = block // 2
            for c in range(self.n_intr):
                rows.append(block + offset)
                cols.append(np.full(len(block), c))
            for k in range(6):
                rows.append(block + offset)
                cols.append(self.pose0 + 6 * views[point] + k)
            if with_lpu:
                for k in range(7):
                    rows.append(block + offset)
                    cols.append(np.full(len(block), self.lpu0 + k))
        rows_a, cols_a = np.concatenate(rows), np.concatenate(cols)
        n_rows = 2 * n_c + 2 * int(self.d_keep.sum())
        return sparse.csr_matrix(
            (np.ones(len(rows_a), np.int8), (rows_a, cols_a)), shape=(n_rows, self.n_params)
        )


def _solve(problem: _Problem, x0: np.ndarray, huber_sigma: float):
    """``least_squares`` (trust region, Huber loss) in preconditioned coordinates ``x = x0 + T·z``, where
    ``T = L⁻ᵀ`` and ``L Lᵀ = JᵀJ`` at ``x0``: the Jacobian in ``z`` is the sparse ``J`` times ``T``, handed
    over as a linear operator, so the trust-region subproblems (LSMR) see a well-conditioned problem. Without
    the preconditioner the focal length, the distortion and the board depths are correlated so strongly that
    LSMR's inexact steps stall."""
    J0 = problem.jacobian(x0)
    JTJ = (J0.T @ J0).toarray()
    scale = np.sqrt(np.clip(np.diag(JTJ), 1e-300, None))
    normed = JTJ / np.outer(scale, scale) + 1e-12 * np.eye(len(x0))
    L = np.linalg.cholesky(normed)
    T = np.linalg.solve(L.T, np.eye(len(x0))) / scale[:, None]  # x = x0 + T z
    TT = T.T.copy()

    def fun(z: np.ndarray) -> np.ndarray:
        return problem.residuals(x0 + T @ z)

    def jac(z: np.ndarray) -> LinearOperator:
        Jx = problem.jacobian(x0 + T @ z)
        JxT = Jx.T.tocsr()
        return LinearOperator(
            (Jx.shape[0], len(x0)),
            matvec=lambda v: Jx @ (T @ np.ravel(v)),
            rmatvec=lambda u: TT @ (JxT @ np.ravel(u)),
            matmat=lambda V: Jx @ (T @ V),
            rmatmat=lambda U: TT @ (JxT @ U),
            dtype=float,
        )

    # tolerances 1e-10: with the edge-refined corners (σ ≈ 0.012 px) 1e-12 took 30-40 more evaluations per
    # round for changes below 1e-4 px in cx, cy and 1e-5 mm in the triangulation (calib-hle, -small, -noend)
    solution = least_squares(fun, np.zeros(len(x0)), jac=jac, method="trf", loss="huber", f_scale=huber_sigma,
                             xtol=1e-10, ftol=1e-10, gtol=1e-10, max_nfev=60, tr_solver="lsmr")  # fmt: skip
    solution.x = x0 + T @ solution.x
    solution.jac = problem.jacobian(solution.x)
    return solution


def _robust_sigma(residual_xy: np.ndarray) -> float:
    if residual_xy.size == 0:
        return 1.0
    r = residual_xy.ravel()
    return max(1.4826 * float(np.median(np.abs(r - np.median(r)))), 1e-4)


def _group_sigma(residual_xy: np.ndarray, group: np.ndarray, keep: np.ndarray, separate: bool) -> np.ndarray:
    """Robust noise level of the corner residuals per group (0: intrinsics views, 1: laser views' boards),
    or one level for both (``separate`` false, or a group too small to estimate its own)."""
    both = _robust_sigma(residual_xy[keep])
    out = np.full(2, both)
    if separate:
        for g in (0, 1):
            sel = keep & (group == g)
            if sel.sum() >= 20:
                out[g] = _robust_sigma(residual_xy[sel])
    return out


def refine_jointly(
    camera: Camera,
    projector: ParametricLaserProjector,
    board_views: Sequence[BoardView],
    dot_views: Sequence[DotView],
    *,
    fix_k3: bool = False,
    fix_distortion: bool = False,
    huber_sigma: float = 2.5,
    outlier_sigma: float = 5.0,
    rounds: int = 3,
    dot_weight: float = 1.0,
    laser_boards: bool = True,
    corner_groups: bool = True,
    free_intrinsics: Sequence[str] | None = None,
) -> JointCalibration:
    """Refine camera, board poses and the parametric LPU together (see the module docstring).

    Parameters
    ----------
    camera : Camera
        Starting camera (e.g. from :func:`calibrate_camera`); its distortion model must be ``opencv5``.
    projector : ParametricLaserProjector
        Starting LPU (camera frame, mm; e.g. from :func:`calibrate_lpu`); its grid shape, centring and
        mirroring are kept.
    board_views : sequence of BoardView
        Views used for the corners only (the intrinsics views): corners (px) and board points (board frame,
        mm) with a starting pose ``R_cam_from_board``, ``t_cam_from_board_mm``. May be empty.
    dot_views : sequence of DotView
        The laser views: their boards' corners and their labelled dots (px, flat beam index).
    fix_k3, fix_distortion : bool
        Hold k3 (or all five distortion coefficients) at their starting values.
    huber_sigma : float
        Residuals beyond this many noise levels are down-weighted (Huber).
    outlier_sigma : float
        Points (corner or dot) whose residual exceeds this many noise levels are dropped between rounds.
    rounds : int
        Solve → re-estimate noise → drop outliers, this many times.
    dot_weight : float
        Extra factor on the dot residuals (after their division by the dots' noise level).
    laser_boards : bool
        Whether the corners of the laser views' boards count (a diagnostic: without them only the dots fix
        those views' board poses).
    corner_groups : bool
        Estimate a separate noise level for the corners of the intrinsics views and of the laser views'
        boards (each group with at least 20 corners), instead of one for all corners.
    free_intrinsics : sequence of str, optional
        Names (of :data:`~vocalgrid.toolkit.calibration.INTRINSIC_NAMES`) of the camera parameters to refine;
        the others keep the starting camera's values (overrides ``fix_k3`` and ``fix_distortion``; ``()``
        holds the camera as given). :func:`choose_free_intrinsics` picks them from held-out laser views.

    Returns
    -------
    JointCalibration
        The refined rig (camera, and parametric LPU in the camera frame, mm), every board view with its
        refined pose, the standard deviations and the 16 × 16 covariance of the 9 intrinsics and 7 LPU
        parameters, the robust noise levels (px) and the inliers' reprojection RMS (px) overall and per view.

    Raises
    ------
    CalibrationError
        Without laser views, or with fewer than 20 labelled dots.
    ValueError
        For a name in ``free_intrinsics`` that is not an intrinsic, or a camera whose distortion model is not
        ``opencv5`` (the only one the refinement models).
    """
    if camera.distortion_model != "opencv5":
        raise ValueError(
            "the joint refinement models only the opencv5 distortion, got a camera of the "
            f"{camera.distortion_model} model"
        )
    if not dot_views:
        raise CalibrationError("the joint refinement needs laser views with labelled dots")
    free = None if free_intrinsics is None else _intrinsic_indices(free_intrinsics)
    if not laser_boards:  # diagnostics: the laser views' corners do not count
        dot_views = [DotView(BoardView(dv.board.name, dv.board.uv_px[:0], dv.board.xyz_board_mm[:0],
                                       dv.board.R_cam_from_board, dv.board.t_cam_from_board_mm),
                             dv.dots_uv_px, dv.beam_index) for dv in dot_views]  # fmt: skip
    boards = list(board_views) + [dv.board for dv in dot_views]
    first_laser = len(board_views)
    problem = _Problem(
        camera,
        boards,
        [(first_laser + k, dv) for k, dv in enumerate(dot_views)],
        projector,
        fix_k3,
        fix_distortion,
        free,
    )
    problem.dot_weight = float(dot_weight)
    if len(problem.d_uv) < 20:
        raise CalibrationError(f"the joint refinement needs labelled dots, got {len(problem.d_uv)}")
    x = problem.x0()
    corner_uv, dot_uv = problem.predictions(x)
    problem.sigma_c = _group_sigma(
        corner_uv - problem.c_uv, problem.c_group, np.ones(len(problem.c_uv), bool), corner_groups
    )
    problem.sigma_d = _robust_sigma(dot_uv - problem.d_uv)
    solution = None
    for k in range(max(1, int(rounds))):
        last = k == max(1, int(rounds)) - 1
        solution = _solve(problem, x, huber_sigma)
        x = solution.x
        log.info(
            "joint least squares: cost %.6g, nfev %d, status %d (%s)",
            solution.cost,
            solution.nfev,
            solution.status,
            solution.message,
        )
        corner_uv, dot_uv = problem.predictions(x)
        ec = np.linalg.norm(corner_uv - problem.c_uv, axis=1)
        ed = np.linalg.norm(dot_uv - problem.d_uv, axis=1)
        sigma_c = _group_sigma(corner_uv - problem.c_uv, problem.c_group, problem.c_keep, corner_groups)
        sigma_d = _robust_sigma((dot_uv - problem.d_uv)[problem.d_keep])
        if last:
            break
        problem.sigma_c, problem.sigma_d = sigma_c, sigma_d
        # a 2-D Gaussian's distance exceeds t·σ with probability exp(−t²/2)
        problem.c_keep = ec <= outlier_sigma * problem.sigma_c[problem.c_group]
        problem.d_keep = ed <= outlier_sigma * problem.sigma_d
        log.info("joint round %d: σ corner %.3f / %.3f px (intrinsics / laser views), σ dot %.3f px, "
                 "outliers %d corners, %d dots", k + 1,
                 problem.sigma_c[0], problem.sigma_c[1],
                 problem.sigma_d, int((~problem.c_keep).sum()), int((~problem.d_keep).sum()))  # fmt: skip
    assert solution is not None
    # covariance at the solution, with the final noise levels and plain (non-robust) weights
    J = solution.jac
    J = J.tocsr() if sparse.issparse(J) else sparse.csr_matrix(J)
    r = problem.residuals(x)
    dof = max(1, J.shape[0] - J.shape[1])
    chi2 = float(r @ r) / dof
    JTJ = (J.T @ J).toarray()
    scale = np.sqrt(np.clip(np.diag(JTJ), 1e-300, None))
    try:
        cov = np.linalg.inv(JTJ / np.outer(scale, scale)) / np.outer(scale, scale) * chi2
    except np.linalg.LinAlgError:
        cov = np.full(JTJ.shape, np.nan)
    intr = problem.intrinsics(x)
    cam = Camera(fx_px=intr[0], fy_px=intr[1], cx_px=intr[2], cy_px=intr[3], width_px=camera.width_px,
                 height_px=camera.height_px, distortion=tuple(intr[4:]))  # fmt: skip
    origin, R, alpha = problem.lpu(x)
    lpu = ParametricLaserProjector(grid_shape=projector.grid_shape, origin_mm=origin, R_cam_from_lpu=R,
                                   beam_spacing_rad=alpha, centring=projector.centring,
                                   mirrored=projector.mirrored)  # fmt: skip
    # covariance blocks: intrinsics (9, fixed ones zero) and LPU (α in rad, not log α)
    index = np.full(9, -1)
    index[problem.free_intrinsics] = np.arange(problem.n_intr)
    frame_index = [int(i) for i in index] + list(range(problem.lpu0, problem.lpu0 + 7))
    frame = np.zeros((16, 16))
    for a, ia in enumerate(frame_index):
        for b, ib in enumerate(frame_index):
            if ia >= 0 and ib >= 0:
                frame[a, b] = cov[ia, ib]
    frame[15, :] *= alpha
    frame[:, 15] *= alpha
    std = np.sqrt(np.clip(np.diag(frame), 0, None))
    Rs, ts = problem.poses(x)
    refined = tuple(BoardView(b.name, b.uv_px, b.xyz_board_mm, Rs[v], ts[v]) for v, b in enumerate(boards))
    view_rms = {}
    for v, b in enumerate(boards):
        sel = (problem.c_view == v) & problem.c_keep
        view_rms[b.name] = float(np.sqrt(np.mean(ec[sel] ** 2))) if sel.any() else math.nan
    dot_rms = {}
    for k, dv in enumerate(dot_views):
        sel = (problem.d_view == first_laser + k) & problem.d_keep
        dot_rms[dv.board.name] = float(np.sqrt(np.mean(ed[sel] ** 2))) if sel.any() else math.nan
    return JointCalibration(
        rig=Rig(camera=cam, projector=lpu), camera=cam, projector=lpu, std_intrinsics=std[:9],
        std_lpu=std[9:], frame_covariance=frame, sigma_corner_px=float(sigma_c[0]),
        sigma_laser_corner_px=float(sigma_c[1]), sigma_dot_px=sigma_d,
        corner_rms_px=float(np.sqrt(np.mean(ec[problem.c_keep] ** 2))),
        dot_rms_px=float(np.sqrt(np.mean(ed[problem.d_keep] ** 2))), n_corners=int(problem.c_keep.sum()),
        n_dots=int(problem.d_keep.sum()), n_corner_outliers=int((~problem.c_keep).sum()),
        n_dot_outliers=int((~problem.d_keep).sum()), board_views=refined, view_rms_px=view_rms,
        dot_view_rms_px=dot_rms, iterations=int(solution.nfev),
        free_intrinsics=tuple(INTRINSIC_NAMES[i] for i in problem.free_intrinsics),
    )  # fmt: skip


def beam_lines_from(joint: JointCalibration, dot_views: Sequence[DotView]) -> BeamLineLaserProjector:
    """Free per-beam lines through the dots' hits on the refined board planes, seen by the refined camera
    (beams seen too little keep the refined parametric line)."""
    from .beams import fit_beam_lines

    cam = joint.camera
    planes = {b.name: b for b in joint.board_views}
    index, hits = [], []
    for dv in dot_views:
        b = planes[dv.board.name]
        rays = cam.unproject(np.asarray(dv.dots_uv_px, dtype=float))
        normal = b.R_cam_from_board[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            s = (b.t_cam_from_board_mm @ normal) / (rays @ normal)
        hits.append(rays * s[:, None])
        index.append(np.asarray(dv.beam_index))
    n = joint.projector.n_beams
    lines = fit_beam_lines(index, hits, n)
    p_origins, p_dirs = joint.projector.beams()
    fitted = lines.fitted
    origins = np.where(fitted[:, None], lines.points_mm, p_origins)
    dirs = np.where(fitted[:, None], lines.directions, p_dirs)
    return BeamLineLaserProjector(grid_shape=joint.projector.grid_shape, origins_mm=origins, directions=dirs)


# ------------------------------------------------------------------------- camera refinement from laser views

#: The camera parameter groups the laser views may refine when no intrinsics views are given, in the order
#: they are tried: the focal lengths, the principal point, both.
CAMERA_GROUPS: dict[str, tuple[str, ...]] = {"focal": ("fx_px", "fy_px"), "centre": ("cx_px", "cy_px")}


@dataclass(frozen=True)
class CameraChoice:
    """Which camera parameters the laser views refine when no intrinsics views are given
    (:func:`choose_free_intrinsics`).

    Attributes
    ----------
    free_intrinsics : tuple of str
        The chosen parameters (``()``: the camera is kept as given).
    groups : tuple of str
        The chosen groups of :data:`CAMERA_GROUPS` (``()``: none).
    candidates : tuple of str
        Every candidate tried: ``"none"``, ``"focal"``, ``"centre"``, ``"focal+centre"``.
    held_out : tuple of float
        Per candidate, the held-out score: the mean of two means of squared residuals, of the held-out
        views' corners (board pose from the corners with the candidate's camera) and of their dots (the
        candidate's beams cut by that board), each in units of its noise level and capped at
        ``outlier_sigma²`` per point.
    held_out_dot_rms_px, held_out_corner_rms_px : tuple of float
        Per candidate, the RMS (px, per point) of the held-out dots and corners below the cap.
    folds : int
        Laser views are held out in this many interleaved folds.
    margin : float
        A larger set is chosen only if it lowers the held-out score by this fraction.
    detail : str
        One sentence for reports.
    """

    free_intrinsics: tuple[str, ...]
    groups: tuple[str, ...]
    candidates: tuple[str, ...]
    held_out: tuple[float, ...]
    held_out_dot_rms_px: tuple[float, ...]
    held_out_corner_rms_px: tuple[float, ...]
    folds: int
    margin: float
    detail: str

    def summary(self) -> dict[str, object]:
        return {
            "free_intrinsics": list(self.free_intrinsics), "groups": list(self.groups), "folds": self.folds,
            "margin": self.margin, "held_out": {c: {"score": s, "dot_rms_px": d, "corner_rms_px": k}
                         for c, s, d, k in zip(self.candidates, self.held_out, self.held_out_dot_rms_px,
                                               self.held_out_corner_rms_px)},
            "detail": self.detail,
        }  # fmt: skip


def _held_out_residuals(joint: JointCalibration, views: Sequence[DotView]) -> tuple[np.ndarray, np.ndarray]:
    """Corner and dot residuals (px, (M, 2) and (D, 2)) of views the fit did not see: each board's pose
    from its own corners with the fitted camera, the fitted beams cut by that board."""
    from .laser_views import board_pose

    cam = joint.camera
    intr = _camera_vector(cam)
    origins, dirs = joint.projector.beams()
    corner_r, dot_r = [], []
    for dv in views:
        b = dv.board
        try:
            R, t, _ = board_pose(b.uv_px, b.xyz_board_mm, cam, name=b.name)
        except CalibrationError:
            continue
        corner_r.append(project_opencv(b.xyz_board_mm @ R.T + t, intr) - b.uv_px)
        ok = np.asarray(dv.beam_index) >= 0
        beam = np.asarray(dv.beam_index)[ok]
        o, d = origins[beam], dirs[beam]
        normal = R[:, 2]
        s = ((t - o) @ normal) / (d @ normal)
        dot_r.append(project_opencv(o + s[:, None] * d, intr) - np.asarray(dv.dots_uv_px, dtype=float)[ok])
    cat = lambda parts: np.concatenate(parts) if parts else np.zeros((0, 2))  # noqa: E731
    return cat(corner_r), cat(dot_r)


def choose_free_intrinsics(
    camera: Camera,
    projector: ParametricLaserProjector,
    dot_views: Sequence[DotView],
    *,
    folds: int = 4,
    margin: float = 0.02,
    outlier_sigma: float = 5.0,
    rounds: int = 2,
    **options: object,
) -> CameraChoice:
    """Which of fx, fy, cx, cy the laser views can fix better than the given ``camera`` (no intrinsics views).

    The laser views' boards alone constrain the camera frame weakly, and the dots pull it with their
    biases: refining fx, fy, cx, cy from them can make a good camera worse. So each candidate set (none, the
    focal lengths, the principal point, both; the distortion is always kept) is judged on laser views it
    did not see: the views are split into ``folds`` interleaved folds; for each fold the joint problem is
    solved on the other views, the held-out boards' poses are taken from their corners with the fitted
    camera, and the fitted beams are cut by those boards. The candidates are tried in that order, and each
    replaces the set chosen so far only if it lowers the held-out score (corners and dots in units of their
    noise levels) by more than ``margin`` against it; when none does, the camera is kept as given. The two
    groups count alike in the score: a wrong camera shows in the held-out corners (on rendered views, 2 px
    of principal point raised their RMS from 0.029 to 0.037 px, 1 % of focal length to 0.054 px) far more
    than in the dots. ``options`` go to :func:`refine_jointly`.

    Parameters
    ----------
    camera : Camera
        The given camera (``opencv5``), e.g. from a previous calibration; its distortion is never refined.
    projector : ParametricLaserProjector
        Starting LPU (camera frame, mm).
    dot_views : sequence of DotView
        At least three laser views: their boards' corners with starting poses, and their labelled dots.
    folds : int
        Interleaved folds of held-out laser views (at least 2, at most the number of views).
    margin : float
        Least relative drop of the held-out score for a candidate to replace the set chosen so far.
    outlier_sigma : float
        Outlier limit of :func:`refine_jointly` (noise levels); also caps each held-out point's squared
        residual at ``outlier_sigma²`` noise levels in the score.
    rounds : int
        Rounds of the fit of all views (camera held) that sets the noise levels; each fold's fit runs one.
    **options
        Further options of :func:`refine_jointly` (``huber_sigma``, ``dot_weight``, ...; ``fix_distortion``
        and ``free_intrinsics`` are ignored).

    Returns
    -------
    CameraChoice
        The chosen parameter names (pass them as ``free_intrinsics`` to :func:`refine_jointly`), the groups,
        every candidate's held-out score and held-out RMS (px) of dots and corners, the folds, the margin
        and a sentence for reports.

    Raises
    ------
    CalibrationError
        With fewer than 3 laser views (nothing to hold out).
    """
    views = list(dot_views)
    if len(views) < 3:
        raise CalibrationError(
            f"choosing the camera parameters to refine needs at least 3 laser views, got {len(views)}"
        )
    k = max(2, min(int(folds), len(views)))
    options = dict(options)
    options.pop("fix_distortion", None)
    options.pop("free_intrinsics", None)
    # noise levels for the scores: from a fit of all views with the camera held (the same for every candidate)
    full = refine_jointly(
        camera,
        projector,
        [],
        views,
        free_intrinsics=(),
        rounds=rounds,
        outlier_sigma=outlier_sigma,
        **options,
    )  # type: ignore[arg-type]
    sigma_c = (
        full.sigma_laser_corner_px if math.isfinite(full.sigma_laser_corner_px) else full.sigma_corner_px
    )
    sigma_d = full.sigma_dot_px
    # the folds start from that fit (its LPU and board poses): one round each is enough
    poses = {b.name: b for b in full.board_views}
    views = [DotView(poses.get(v.board.name, v.board), v.dots_uv_px, v.beam_index) for v in views]
    names = {"none": (), "focal": CAMERA_GROUPS["focal"], "centre": CAMERA_GROUPS["centre"],
             "focal+centre": CAMERA_GROUPS["focal"] + CAMERA_GROUPS["centre"]}  # fmt: skip
    cap = outlier_sigma**2
    scores, dot_rms, corner_rms = {}, {}, {}
    for cand, free in names.items():
        ec, ed = [], []
        for f in range(k):
            train = [v for i, v in enumerate(views) if i % k != f]
            test = [v for i, v in enumerate(views) if i % k == f]
            try:
                fit = refine_jointly(camera, full.projector, [], train, free_intrinsics=free, rounds=1,
                                     outlier_sigma=outlier_sigma,
                                     **options)  # type: ignore[arg-type]  # fmt: skip
            except CalibrationError:
                continue
            rc, rd = _held_out_residuals(fit, test)
            ec.append(np.sum(rc**2, axis=1) / sigma_c**2)
            ed.append(np.sum(rd**2, axis=1) / sigma_d**2)
        e_c = np.concatenate(ec) if ec else np.zeros(0)
        e_d = np.concatenate(ed) if ed else np.zeros(0)
        # the two groups count alike: the corners (few, precise) are what shows a wrong camera, the dots
        # (many, noisy, biased by the print underneath) would otherwise drown them
        group_means = [float(np.mean(np.minimum(e, cap))) for e in (e_c, e_d) if e.size]
        scores[cand] = float(np.mean(group_means)) if group_means else math.inf
        dot_rms[cand] = (
            float(np.sqrt(np.mean(e_d[e_d < cap]) * sigma_d**2)) if np.any(e_d < cap) else math.nan
        )
        corner_rms[cand] = (
            float(np.sqrt(np.mean(e_c[e_c < cap]) * sigma_c**2)) if np.any(e_c < cap) else math.nan
        )
    best = "none"
    for cand in ("focal", "centre", "focal+centre"):
        if scores[cand] < scores[best] * (1.0 - margin):
            best = cand
    groups = () if best == "none" else tuple(best.split("+"))
    listing = ", ".join(f"{c} {scores[c]:.4f}" for c in names)
    if best == "none":
        detail = ("camera kept as given: freeing fx, fy or cx, cy did not lower the held-out error of the "
                  f"laser views by {margin:.0%} ({k} folds; score, none / focal / centre / both: "
                  f"{listing})")  # fmt: skip
    else:
        detail = (f"refined {', '.join(names[best])} from the laser views: it lowered their held-out error "
                  f"by {1 - scores[best] / scores['none']:.1%} ({k} folds; score: {listing})")  # fmt: skip
    log.info("camera refinement from the laser views: %s", detail)
    return CameraChoice(free_intrinsics=tuple(names[best]), groups=groups, candidates=tuple(names),
                        held_out=tuple(scores.values()), held_out_dot_rms_px=tuple(dot_rms.values()),
                        held_out_corner_rms_px=tuple(corner_rms.values()), folds=k, margin=float(margin),
                        detail=detail)  # fmt: skip
