"""Larynx anatomy for the simulator: extruded M5 vocal folds and the tissue around them, as triangle meshes.

Pure numpy (no renderer); the renderer gives each :class:`Mesh` a material and a label code by its
``kind``. The mesh types live in :mod:`vocalgrid.simulator.meshes` (re-exported here); user mesh files
(:mod:`vocalgrid.simulator.usermesh`, which imports only the mesh types) replace the built-in folds or
tissue when ``LarynxParams`` names them.

Larynx frame
------------
Right-handed, mm, the anatomical LPS axes:

- ``x`` lateral, **+x towards the patient's left**: the left fold lies at ``x > 0``, the right fold at
  ``x < 0``; the glottal midline is the plane ``x = 0``.
- ``y`` anterior–posterior, **+y posterior**: the anterior commissure is at ``y = 0``, the posterior
  (arytenoid) end of the folds at ``y = length_mm``.
- ``z`` vertical, **+z superior** (towards the camera above the larynx); the superior surface of the folds
  at rest lies at ``z = 0``, the trachea below at ``z < 0``.

A fold's profile point ``(x_p, z_p)`` (see :mod:`vocalgrid.toolkit.vocalfold.m5`: ``x_p`` lateral
distance from the medial tip, ``z_p`` height) at A–P position ``y`` sits at
``(side·(g(y) + x_p), y, z_p)`` with ``side = +1`` for the left and ``−1`` for the right fold and
``g(y)`` the prephonatory half-gap, linear from ``anterior_half_gap_mm`` to ``posterior_half_gap_mm``.
The right fold is the exact mirror image (x → −x) of the left one.

Meshes
------
- ``left_fold`` / ``right_fold`` (:class:`FoldMesh`): the extruded profile, closed by two end caps; a
  watertight triangle mesh with outward normals. Vertex ``j·P + i`` (``j`` the A–P row, ``i`` the
  profile sample) sits at profile arclength ``profile_s_mm[·]`` and A–P coordinate ``ap_y_mm[·]``; the
  last two vertices are the centres of the anterior and posterior caps (``profile_s_mm`` NaN).
- ``larynx_wall`` (kind ``"tissue"``): a sheet around the glottis that starts tucked under the folds'
  superior surfaces and rises over the ventricular folds to the laryngeal wall, so that a camera above
  sees tissue everywhere except through the glottis. Normals face the lumen (up).
- ``trachea`` (kind ``"trachea"``): an elliptic tube closed at the bottom, below the glottis; normals face
  the lumen (inwards, and up at the bottom cap).

The tissue shapes are plausible, not measured: they exist so that the rendered view is a larynx and not
folds floating in a void.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from scipy.interpolate import PchipInterpolator

from vocalgrid.toolkit.vocalfold import M5Profile

from .meshes import MESH_KINDS, FoldMesh, Mesh, MeshKind
from .usermesh import user_fold_pair, user_tissue

__all__ = ["MESH_KINDS", "FoldMesh", "Larynx", "LarynxParams", "Mesh", "MeshKind", "build_larynx"]

#: Fewest rows (outward steps) of the larynx wall mesh; see :func:`_wall_cross_section`.
_WALL_SAMPLES = 48


@dataclass(frozen=True)
class LarynxParams:
    """Geometry and resolution of the simulated larynx (mm).

    Parameters
    ----------
    profile : M5Profile
        Fold cross-section (both folds).
    length_mm : float
        A–P length of the folds, > 0.
    anterior_half_gap_mm, posterior_half_gap_mm : float
        Prephonatory half-gap (medial tip to midline) at ``y = 0`` and at ``y = length_mm``, ≥ 0; linear in
        between (a posterior opening when the posterior value is larger, as in Titze's ξ0).
    max_chord_mm : float
        Largest profile step of the fold meshes on arcs, > 0.
    line_chord_mm : float
        Largest profile step of the fold meshes on straight segments, > 0 (lines are exact with few
        vertices; this only bounds how smoothly the motion can bend them).
    ap_spacing_mm : float
        Largest A–P step of the fold meshes, > 0.
    ventricular_inset_mm : float
        How far (from the folds' lateral walls, medially) the larynx wall reaches under the folds' superior
        surfaces; it emerges through them about a third of the way in and so covers that lateral band.
    commissure_inset_mm : float
        How far the larynx wall reaches past the folds' anterior and posterior ends (covering the glottis
        there).
    tuck_depth_mm : float
        Depth below ``z = 0`` of the larynx wall's inner edge, hidden under the folds' superior surfaces.
    ventricular_height_mm : float
        Height of the ventricular-fold crest above the superior fold surface.
    wall_height_mm, wall_reach_mm : float
        Height of the larynx wall's outer rim, and its horizontal distance from the inner edge.
    trachea_length_mm : float
        Length of the trachea tube below the folds.
    tissue_spacing_mm : float
        Largest step of the tissue and trachea meshes, > 0.
    tissue_mesh : str, optional
        A user mesh file (OBJ, PLY, STL, GLB, ... read with trimesh) of the tissue around the folds, in the
        larynx frame, in place of the built-in wall (see :mod:`vocalgrid.simulator.usermesh`).
    fold_mesh : str, optional
        A user mesh file of the **left** fold at rest (watertight), in place of the extruded M5 fold; the
        right fold is its mirror image. Its vertices are moved by the kinematic model at the M5 profile
        position nearest to them.
    mesh_units : {"mm", "cm", "m"}
        Units of the user mesh files.
    model : {"blocks", "anatomical"}
        ``"blocks"`` (the default, and what the original specs render): folds of constant cross-section
        with flat ends inside a rounded larynx wall. ``"anatomical"``: the folds' M5 cross-section thins
        towards both ends (``end_thickness_fraction``), the tissue covers their ends so that the visible
        folds form a spindle that converges at the anterior commissure and at the vocal processes, and
        the surrounding tissue is one smooth surface with the ventricular folds, the epiglottis in front,
        the arytenoids behind and the aryepiglottic folds between them (see
        :func:`anatomical_tissue_height_mm`). ``ventricular_inset_mm`` and ``wall_*`` keep their meaning only
        for the blocks; the anatomical model uses ``wall_reach_mm`` as the tissue's extent beyond the folds
        and ``wall_height_mm`` as the height the surrounding walls rise to.
    end_thickness_fraction : float
        Anatomical model: thickness of the folds' cross-section at their ends relative to mid-length,
        in (0, 1].
    visible_width_mm : float
        Anatomical model: how far lateral of the medial tip the fold's superior surface is seen at
        mid-length (the ventricular fold covers the rest); the seen width falls to 0 at both ends.
    cover_ramp_mm : float
        Anatomical model: width over which the tissue rises from under the folds onto the ventricular fold.
    epiglottis_height_mm, epiglottis_distance_mm, epiglottis_radius_mm : float
        Anatomical model: the epiglottis, a curved ridge of this height whose crest passes this far in
        front of the anterior commissure, curving back with this radius.
    arytenoid_height_mm, arytenoid_spacing_mm, arytenoid_distance_mm : float
        Anatomical model: the two arytenoid mounds behind the folds (height, distance between them, how
        far behind the folds' posterior end).
    aryepiglottic_height_mm : float
        Anatomical model: height of the aryepiglottic folds, ridges from each arytenoid to the epiglottis.
    """

    profile: M5Profile = field(default_factory=M5Profile)
    length_mm: float = 15.0
    anterior_half_gap_mm: float = 0.05
    posterior_half_gap_mm: float = 0.3
    max_chord_mm: float = 0.05
    line_chord_mm: float = 0.2
    ap_spacing_mm: float = 0.3
    ventricular_inset_mm: float = 3.0
    commissure_inset_mm: float = 0.3
    tuck_depth_mm: float = 0.3
    ventricular_height_mm: float = 2.0
    wall_height_mm: float = 8.0
    wall_reach_mm: float = 10.0
    trachea_length_mm: float = 30.0
    tissue_spacing_mm: float = 0.4
    tissue_mesh: str | None = None
    fold_mesh: str | None = None
    mesh_units: Literal["mm", "cm", "m"] = "mm"
    model: Literal["blocks", "anatomical"] = "blocks"
    end_thickness_fraction: float = 0.6
    visible_width_mm: float = 2.0
    cover_ramp_mm: float = 1.0
    epiglottis_height_mm: float = 7.0
    epiglottis_distance_mm: float = 6.0
    epiglottis_radius_mm: float = 9.0
    arytenoid_height_mm: float = 5.0
    arytenoid_spacing_mm: float = 7.0
    arytenoid_distance_mm: float = 2.5
    aryepiglottic_height_mm: float = 4.5

    def __post_init__(self) -> None:
        if self.mesh_units not in ("mm", "cm", "m"):
            raise ValueError(f"LarynxParams.mesh_units must be 'mm', 'cm' or 'm', got {self.mesh_units!r}")
        if self.model not in ("blocks", "anatomical"):
            raise ValueError(f"LarynxParams.model must be 'blocks' or 'anatomical', got {self.model!r}")
        for name in ("visible_width_mm", "cover_ramp_mm", "epiglottis_radius_mm", "arytenoid_spacing_mm"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ValueError(f"LarynxParams.{name} must be > 0, got {value!r}")
        for name in (
            "epiglottis_height_mm",
            "epiglottis_distance_mm",
            "arytenoid_height_mm",
            "arytenoid_distance_mm",
            "aryepiglottic_height_mm",
        ):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0):
                raise ValueError(f"LarynxParams.{name} must be ≥ 0, got {value!r}")
        if not 0 < self.end_thickness_fraction <= 1:
            raise ValueError(
                f"LarynxParams.end_thickness_fraction must lie in (0, 1], got {self.end_thickness_fraction!r}"
            )
        if not isinstance(self.profile, M5Profile):
            raise ValueError(f"LarynxParams.profile must be an M5Profile, got {type(self.profile).__name__}")
        positive = (
            "length_mm",
            "max_chord_mm",
            "line_chord_mm",
            "ap_spacing_mm",
            "ventricular_inset_mm",
            "commissure_inset_mm",
            "tuck_depth_mm",
            "ventricular_height_mm",
            "wall_height_mm",
            "wall_reach_mm",
            "trachea_length_mm",
            "tissue_spacing_mm",
        )
        for name in positive + ("anterior_half_gap_mm", "posterior_half_gap_mm"):
            value = getattr(self, name)
            if not isinstance(value, (int, float)) or isinstance(value, bool) or not math.isfinite(value):
                raise ValueError(f"LarynxParams.{name} must be a finite number, got {value!r}")
            minimum_ok = value > 0 if name in positive else value >= 0
            if not minimum_ok:
                raise ValueError(
                    f"LarynxParams.{name} must be {'> 0' if name in positive else '≥ 0'}, got {value!r}"
                )
        superior_medial_x = self.profile.landmarks().superior_medial.xz_mm[0]
        if self.ventricular_inset_mm >= self.profile.depth_mm - superior_medial_x:
            raise ValueError(
                f"LarynxParams.ventricular_inset_mm must be < the flat superior surface's width "
                f"{self.profile.depth_mm - superior_medial_x:.4g} mm, got {self.ventricular_inset_mm!r}"
            )
        if 2 * self.commissure_inset_mm >= self.length_mm:
            raise ValueError(
                f"LarynxParams.commissure_inset_mm must be < length_mm / 2, got {self.commissure_inset_mm!r}"
            )
        if self.wall_reach_mm <= self.ventricular_inset_mm + 1.0:
            raise ValueError(
                "LarynxParams.wall_reach_mm must exceed ventricular_inset_mm + 1 mm, "
                f"got {self.wall_reach_mm!r}"
            )

    def half_gap_mm(self, y_mm: np.ndarray | float) -> np.ndarray:
        """Prephonatory half-gap ``g(y)`` (mm) at A–P position ``y_mm`` (any shape), linear along A–P."""
        fraction = np.asarray(y_mm, dtype=float) / self.length_mm
        return self.anterior_half_gap_mm + (self.posterior_half_gap_mm - self.anterior_half_gap_mm) * fraction


@dataclass(frozen=True, eq=False)
class Larynx:
    """The simulated larynx at rest: both folds, the larynx wall and the trachea (larynx frame, mm)."""

    params: LarynxParams
    left_fold: FoldMesh
    right_fold: FoldMesh
    tissue: Mesh
    trachea: Mesh

    @property
    def meshes(self) -> tuple[Mesh, ...]:
        """All meshes: left fold, right fold, larynx wall, trachea."""
        return (self.left_fold, self.right_fold, self.tissue, self.trachea)

    def fold(self, kind: str) -> FoldMesh:
        """The fold of ``kind`` (``"left_fold"`` or ``"right_fold"``)."""
        if kind == "left_fold":
            return self.left_fold
        if kind == "right_fold":
            return self.right_fold
        raise ValueError(f"kind must be 'left_fold' or 'right_fold', got {kind!r}")


def build_larynx(params: LarynxParams | None = None) -> Larynx:
    """Build the larynx meshes at rest.

    Parameters
    ----------
    params : LarynxParams, optional
        Geometry and resolution; the defaults when omitted.

    Returns
    -------
    Larynx
        Left and right fold (:class:`FoldMesh`), larynx wall (kind ``"tissue"``) and trachea, in the
        larynx frame (see the module docstring).

    Examples
    --------
    >>> larynx = build_larynx(LarynxParams(length_mm=15.0, ap_spacing_mm=0.25))
    >>> larynx.left_fold.vertices_mm.shape[1]
    3
    """
    params = LarynxParams() if params is None else params
    if params.fold_mesh is not None or params.tissue_mesh is not None:
        if params.fold_mesh is not None:
            folds = user_fold_pair(
                params.fold_mesh,
                units=params.mesh_units,
                profile=params.profile,
                ap_spacing_mm=params.ap_spacing_mm,
                anterior_half_gap_mm=params.anterior_half_gap_mm,
                posterior_half_gap_mm=params.posterior_half_gap_mm,
            )
        else:
            folds = (_extrude_fold(params, 1), _extrude_fold(params, -1))
        tissue = (
            user_tissue(params.tissue_mesh, units=params.mesh_units)
            if params.tissue_mesh is not None
            else None
        )
    else:
        folds, tissue = (_extrude_fold(params, side=1), _extrude_fold(params, side=-1)), None
    if tissue is None:
        tissue = _anatomical_tissue(params) if params.model == "anatomical" else _larynx_wall(params)
    return Larynx(
        params=params, left_fold=folds[0], right_fold=folds[1], tissue=tissue, trachea=_trachea(params)
    )


# --- folds ---------------------------------------------------------------------------------------------


def _grid_faces(n_rows: int, n_cols: int, *, wrap_cols: bool) -> np.ndarray:
    """Two triangles per cell of a row-major vertex grid: ``(r,c), (r+1,c), (r,c+1)`` and its partner.

    With ``(r, c)`` at ``p + r·b + c·a`` the triangles' normals point along ``b × a``.
    """
    cols = n_cols if wrap_cols else n_cols - 1
    r, c = np.meshgrid(np.arange(n_rows - 1), np.arange(cols), indexing="ij")
    c_next = (c + 1) % n_cols
    v00, v01 = r * n_cols + c, r * n_cols + c_next
    v10, v11 = (r + 1) * n_cols + c, (r + 1) * n_cols + c_next
    first = np.stack([v00, v10, v01], axis=-1).reshape(-1, 3)
    second = np.stack([v01, v10, v11], axis=-1).reshape(-1, 3)
    return np.concatenate([first, second])


def _polygon_centroid(xz: np.ndarray) -> np.ndarray:
    """Area centroid of a closed polygon, shape (2,)."""
    x, z = xz[:, 0], xz[:, 1]
    x1, z1 = np.roll(x, -1), np.roll(z, -1)
    cross = x * z1 - x1 * z
    area = 0.5 * cross.sum()
    return np.array([((x + x1) * cross).sum(), ((z + z1) * cross).sum()]) / (6.0 * area)


def _extrude_fold(params: LarynxParams, side: int) -> FoldMesh:
    """Extrude the profile along y into a closed fold mesh on ``side`` (+1 left, −1 right)."""
    s_mm = params.profile.sample_s_mm(params.max_chord_mm, line_chord_mm=params.line_chord_mm)
    xz = params.profile.point_at(s_mm)
    n_profile = len(s_mm)
    n_ap = max(2, math.ceil(params.length_mm / params.ap_spacing_mm - 1e-9) + 1)
    y_mm = np.linspace(0.0, params.length_mm, n_ap)
    gap = params.half_gap_mm(y_mm)

    thickness = fold_thickness_scale(params, y_mm)
    ring = np.empty((n_ap, n_profile, 3))
    ring[..., 0] = side * (gap[:, None] + xz[None, :, 0])
    ring[..., 1] = y_mm[:, None]
    ring[..., 2] = xz[None, :, 1] * thickness[:, None]
    centre = _polygon_centroid(xz)
    caps = np.array(
        [
            [side * (gap[0] + centre[0]), 0.0, centre[1] * thickness[0]],
            [side * (gap[-1] + centre[0]), params.length_mm, centre[1] * thickness[-1]],
        ]
    )
    vertices = np.concatenate([ring.reshape(-1, 3), caps])

    # The profile runs counter-clockwise in (lateral, up); with rows along +y, b × a is outward for side +1.
    faces = [_grid_faces(n_ap, n_profile, wrap_cols=True)]
    i = np.arange(n_profile)
    i_next = (i + 1) % n_profile
    anterior, posterior = n_ap * n_profile, n_ap * n_profile + 1
    last_row = (n_ap - 1) * n_profile
    faces.append(np.stack([np.full(n_profile, anterior), i, i_next], axis=-1))  # normal −y
    faces.append(np.stack([np.full(n_profile, posterior), last_row + i_next, last_row + i], axis=-1))  # +y
    faces = np.concatenate(faces)
    if side < 0:  # mirroring flips the orientation
        faces = faces[:, [0, 2, 1]]

    return FoldMesh(
        name="left_fold" if side > 0 else "right_fold",
        kind="left_fold" if side > 0 else "right_fold",
        vertices_mm=vertices,
        faces=faces,
        profile=params.profile,
        profile_s_mm=np.concatenate([np.tile(s_mm, n_ap), [np.nan, np.nan]]),
        ap_y_mm=np.concatenate([np.repeat(y_mm, n_profile), [0.0, params.length_mm]]),
        ring_shape=(n_ap, n_profile),
        length_mm=float(params.length_mm),
        texcoords_mm=vertices[:, :2],
    )


# --- larynx wall ---------------------------------------------------------------------------------------


def _rounded_rectangle(half_x: float, y_range: tuple[float, float], radius: float, spacing: float):
    """Counter-clockwise (seen from +z) rounded rectangle: points (N, 2) and outward unit normals (N, 2).

    The shape spans ``|x| ≤ half_x`` and ``y_range``; its corners are quarter circles of ``radius``.
    Samples are equally spaced in arclength, at most ``spacing`` apart, from the low-y end of the +x side.
    """
    centre_y = (y_range[0] + y_range[1]) / 2
    inner = np.array([half_x - radius, (y_range[1] - y_range[0]) / 2 - radius])
    # Corner centres counter-clockwise from (+x, +y); side k runs from corner k−1 to corner k with normal
    # at angle k·π/2, then corner k turns through a quarter circle.
    centres = inner * np.array([[1, 1], [-1, 1], [-1, -1], [1, -1]])
    side_lengths = 2 * inner[[1, 0, 1, 0]]
    lengths = np.ravel([[side, math.pi / 2 * radius] for side in side_lengths])
    starts = np.concatenate([[0.0], np.cumsum(lengths)])
    count = max(8, math.ceil(starts[-1] / spacing))
    u = starts[-1] * np.arange(count) / count
    piece = np.clip(np.searchsorted(starts, u, side="right") - 1, 0, len(lengths) - 1)
    local = u - starts[piece]
    k = piece // 2
    on_corner = piece % 2 == 1
    angle = k * math.pi / 2 + np.where(on_corner, local / radius, 0.0)
    normals = np.stack([np.cos(angle), np.sin(angle)], axis=-1)
    along = np.stack([-normals[:, 1], normals[:, 0]], axis=-1)  # counter-clockwise direction of a side
    side_start = centres[(k - 1) % 4] + radius * normals
    points = np.where(
        on_corner[:, None],
        centres[k] + radius * normals,
        side_start + np.where(on_corner, 0.0, local)[:, None] * along,
    )
    points[:, 1] += centre_y
    return points, normals


def _wall_cross_section(params: LarynxParams) -> tuple[np.ndarray, np.ndarray]:
    """Outward distance ``d`` (mm) from the wall's inner edge and height ``z`` (mm), each shape (R,).

    Knots: the tucked inner edge, emergence through the superior fold surface, the ventricular-fold crest
    1 mm past the folds' lateral wall, a shallow dip, and the outer rim; joined by a monotone cubic (C1).
    """
    inset = params.ventricular_inset_mm
    d_knots = np.array([0.0, inset / 3, inset + 1.0, inset + 2.5, params.wall_reach_mm])
    if d_knots[3] >= d_knots[4]:
        d_knots[3] = 0.5 * (d_knots[2] + d_knots[4])
    h = params.ventricular_height_mm
    z_knots = np.array([-params.tuck_depth_mm, 0.0, h, 0.8 * h, params.wall_height_mm])
    count = max(_WALL_SAMPLES, math.ceil(params.wall_reach_mm / params.tissue_spacing_mm) + 1)
    d = np.linspace(0.0, params.wall_reach_mm, count)
    return d, PchipInterpolator(d_knots, z_knots)(d)


def _larynx_wall(params: LarynxParams) -> Mesh:
    """The tissue sheet around the glottis; a height field over the rounded ring outside its inner edge."""
    depth = params.profile.depth_mm
    inner_half_x = (
        min(params.anterior_half_gap_mm, params.posterior_half_gap_mm) + depth - params.ventricular_inset_mm
    )
    y_range = (params.commissure_inset_mm, params.length_mm - params.commissure_inset_mm)
    radius = min(2.0, inner_half_x, (y_range[1] - y_range[0]) / 2)
    edge, normal = _rounded_rectangle(inner_half_x, y_range, radius, params.tissue_spacing_mm)
    d, z = _wall_cross_section(params)
    # Rows: one per outward distance; columns: around the edge.
    xy = edge[None, :, :] + d[:, None, None] * normal[None, :, :]
    vertices = np.concatenate([xy, np.broadcast_to(z[:, None, None], xy.shape[:2] + (1,))], axis=-1)
    # Rows step outward (b ≈ normal), columns counter-clockwise (a): b × a points up (+z).
    faces = _grid_faces(len(d), len(edge), wrap_cols=True)
    vertices = vertices.reshape(-1, 3)
    return Mesh(
        name="larynx_wall", kind="tissue", vertices_mm=vertices, faces=faces, texcoords_mm=vertices[:, :2]
    )


def _trachea(params: LarynxParams) -> Mesh:
    """An elliptic tube below the folds, closed at the bottom, normals towards the lumen."""
    profile = params.profile
    bottom_of_folds = profile.landmarks().inferior_lateral.xz_mm[1]
    top = bottom_of_folds + 1.0  # starts inside the folds' lower corners: no seam to see through
    half_x = min(params.anterior_half_gap_mm, params.posterior_half_gap_mm) + profile.depth_mm
    half_y = params.length_mm / 2 + 1.0
    spacing = params.tissue_spacing_mm
    # Ramanujan's perimeter of the ellipse sets the number of samples around.
    h = ((half_x - half_y) / (half_x + half_y)) ** 2
    perimeter = math.pi * (half_x + half_y) * (1 + 3 * h / (10 + math.sqrt(4 - 3 * h)))
    n_around = max(16, math.ceil(perimeter / spacing))
    angle = 2 * math.pi * np.arange(n_around) / n_around
    ellipse = np.stack([half_x * np.cos(angle), params.length_mm / 2 + half_y * np.sin(angle)], axis=-1)
    n_rows = max(2, math.ceil(params.trachea_length_mm / (4 * spacing)) + 1)
    z = np.linspace(top, top - params.trachea_length_mm, n_rows)
    tube = np.concatenate(
        [
            np.broadcast_to(ellipse, (n_rows, n_around, 2)),
            np.broadcast_to(z[:, None, None], (n_rows, n_around, 1)),
        ],
        axis=-1,
    )
    # Rows step down (b = −z), columns counter-clockwise (a): a × b points inwards, so swap the winding.
    faces = _grid_faces(n_rows, n_around, wrap_cols=True)[:, [0, 2, 1]]
    centre_index = n_rows * n_around
    last = (n_rows - 1) * n_around
    k = np.arange(n_around)
    cap = np.stack([np.full(n_around, centre_index), last + k, last + (k + 1) % n_around], axis=-1)  # up
    vertices = np.concatenate([tube.reshape(-1, 3), [[0.0, params.length_mm / 2, z[-1]]]])
    return Mesh(name="trachea", kind="trachea", vertices_mm=vertices, faces=np.concatenate([faces, cap]))


# --- anatomical model ----------------------------------------------------------------------------------


def fold_thickness_scale(params: LarynxParams, y_mm: np.ndarray) -> np.ndarray:
    """Vertical scale of the folds' cross-section at A–P position ``y_mm``: 1 for the blocks; for the
    anatomical model ``f + (1 − f)·√sin(πy/L)`` (``f`` = ``end_thickness_fraction``), thinner at the ends."""
    y = np.asarray(y_mm, dtype=float)
    if params.model != "anatomical":
        return np.ones_like(y)
    f = params.end_thickness_fraction
    return f + (1.0 - f) * np.sqrt(np.sin(np.pi * np.clip(y / params.length_mm, 0.0, 1.0)))


def _smoothstep(t: np.ndarray) -> np.ndarray:
    t = np.clip(t, 0.0, 1.0)
    return t * t * (3.0 - 2.0 * t)


def _glottis_span_mm(params: LarynxParams) -> tuple[float, float]:
    """A–P range ``(y0, y1)`` of the anatomical model's seen glottis: the tissue covers the folds' ends."""
    inset = max(params.commissure_inset_mm, params.cover_ramp_mm)
    return inset, params.length_mm - inset


def anatomical_tissue_height_mm(params: LarynxParams, x_mm: np.ndarray, y_mm: np.ndarray) -> np.ndarray:
    """Height ``z`` (mm, larynx frame) of the anatomical model's tissue surface over ``(x, y)``.

    Built from smooth pieces (C1 everywhere):

    - under the seen part of the folds the surface lies ``tuck_depth_mm`` below their superior surface;
      the seen part is a spindle ``|x| − g(y) < visible_width · sin(π(y − y0)/(y1 − y0))^0.75`` between
      ``y0, y1`` (the ends covered); outside it the surface rises over ``cover_ramp_mm`` (smoothstep)
      onto the ventricular folds (``ventricular_height_mm``), which so overhang the folds' lateral part
      and close over their ends (the anterior commissure and the vocal processes);
    - the surrounding walls rise to ``wall_height_mm`` outside an ellipse ≈ 4 mm beyond the folds;
    - the epiglottis: a ridge (Gaussian across, σ 2.5 mm) along a circle of ``epiglottis_radius_mm`` whose
      most anterior point lies ``epiglottis_distance_mm`` in front of the commissure, its anterior half;
    - the arytenoids: Gaussian mounds (σ 2.6 mm) ``arytenoid_distance_mm`` behind the folds, and the
      aryepiglottic folds: ridges (σ 1.8 mm) from each arytenoid to the epiglottis's lateral ends.

    The features add to the walls as a soft maximum and vanish where the folds are seen.
    """
    x = np.asarray(x_mm, dtype=float)
    y = np.asarray(y_mm, dtype=float)
    length = params.length_mm
    y0, y1 = _glottis_span_mm(params)
    gap = params.half_gap_mm(np.clip(y, 0.0, length))
    lens = np.sin(np.pi * np.clip((y - y0) / (y1 - y0), 0.0, 1.0)) ** 0.75
    seen = params.visible_width_mm * lens
    ramp = params.cover_ramp_mm
    outside = np.maximum.reduce([(np.abs(x) - gap - seen) / ramp, (y0 - y) / ramp, (y - y1) / ramp])
    cover = _smoothstep(outside)
    tuck = params.tuck_depth_mm
    height = -tuck + (tuck + params.ventricular_height_mm) * cover

    depth = params.profile.depth_mm
    half_x, half_y = depth + 4.0, 0.5 * length + 4.0
    rho = np.hypot(x / half_x, (y - 0.5 * length) / half_y)
    walls = params.wall_height_mm * _smoothstep((rho - 1.0) / 1.5)

    features = []
    r_e = params.epiglottis_radius_mm
    centre_y = -params.epiglottis_distance_mm + r_e
    rim = np.hypot(x, y - centre_y) - r_e
    features.append(
        params.epiglottis_height_mm * np.exp(-0.5 * (rim / 2.5) ** 2) * _smoothstep((centre_y - y) / 4.0)
    )
    ary_x, ary_y = 0.5 * params.arytenoid_spacing_mm, length + params.arytenoid_distance_mm
    for side in (-1.0, 1.0):
        features.append(
            params.arytenoid_height_mm * np.exp(-0.5 * ((x - side * ary_x) ** 2 + (y - ary_y) ** 2) / 2.6**2)
        )
        # the aryepiglottic fold: distance to the segment arytenoid → lateral end of the epiglottis
        a = np.array([side * ary_x, ary_y])
        b = np.array([side * 0.92 * r_e, centre_y])
        ab = b - a
        t = np.clip(((x - a[0]) * ab[0] + (y - a[1]) * ab[1]) / float(ab @ ab), 0.0, 1.0)
        distance = np.hypot(x - a[0] - t * ab[0], y - a[1] - t * ab[1])
        features.append(params.aryepiglottic_height_mm * np.exp(-0.5 * (distance / 1.8) ** 2))
    feature = np.maximum.reduce(features) * cover
    # soft maximum of the walls and the features (smooth where they meet)
    k = 1.5
    raised = k * np.logaddexp(walls / k, feature / k) - k * math.log(2.0) * np.exp(
        -np.abs(walls - feature) / k
    )
    return height + np.maximum(raised, 0.0)


def _axis(
    low: float, high: float, levels: list[tuple[tuple[float, float], float]], coarse: float
) -> np.ndarray:
    """Samples over ``[low, high]``: spacing at most ``s`` inside each ``((a, b), s)`` band of ``levels``
    (finest first), at most ``coarse`` elsewhere.

    Each band is sampled on its own part of the axis only (where no finer band lies), so that the grids of
    different spacings do not interleave: no sliver rows a fraction of a step apart, and no more samples
    than the finest spacing asks for anywhere.
    """
    taken: list[tuple[float, float]] = []  # parts of the axis already sampled (by finer bands)
    points = []
    for (a, b), step in [*levels, ((low, high), coarse)]:
        a, b = max(a, low), min(b, high)
        if not b > a:
            continue
        free, start = [], a
        for c, d in sorted(taken):
            if d <= start or c >= b:
                continue
            if c > start:
                free.append((start, c))
            start = max(start, d)
        if start < b:
            free.append((start, b))
        for c, d in free:
            points.append(np.linspace(c, d, max(2, math.ceil((d - c) / step) + 1)))
        taken.append((a, b))
    values = np.unique(np.round(np.concatenate(points), 6))
    keep = np.concatenate([[True], np.diff(values) > 0.35 * min(step for _, step in levels)])
    return values[keep]


def _anatomical_tissue(params: LarynxParams) -> Mesh:
    """The anatomical model's tissue: a height field (:func:`anatomical_tissue_height_mm`) over a grid,
    finer near the glottis, with the glottal slit cut out (it is seen through into the trachea)."""
    depth, length, reach, s = (
        params.profile.depth_mm,
        params.length_mm,
        params.wall_reach_mm,
        params.tissue_spacing_mm,
    )
    half_x = depth + reach
    x = _axis(-half_x, half_x, [((-3.0, 3.0), 0.5 * s), ((-depth - 7.0, depth + 7.0), s)], 2.5 * s)
    # the slit needs the fine spacing along y too where it is narrow (near the ends)
    y = _axis(
        -reach,
        length + reach,
        [
            ((0.0, length), 0.5 * s),
            ((-params.epiglottis_distance_mm - 5.0, length + params.arytenoid_distance_mm + 5.0), s),
        ],
        2.5 * s,
    )
    yy, xx = np.meshgrid(y, x, indexing="ij")
    zz = anatomical_tissue_height_mm(params, xx, yy)
    vertices = np.stack([xx, yy, zz], axis=-1).reshape(-1, 3)
    # rows along +y (b), columns along +x (a): b × a = −z, so flip the winding to face up (+z)
    faces = _grid_faces(len(y), len(x), wrap_cols=False)[:, [0, 2, 1]]
    y0, y1 = _glottis_span_mm(params)
    vx, vy = vertices[:, 0], vertices[:, 1]
    # the slit: over the glottis where the tissue lies tucked under the seen folds (never where it rises
    # over them, so no cliff shows); wide enough at mid-length for the folds' lateral excursion
    margin = 0.3 + 2.5 * np.sin(np.pi * np.clip((vy - y0) / (y1 - y0), 0.0, 1.0))
    tucked = zz.reshape(-1) < -params.tuck_depth_mm + 0.02 * (
        params.tuck_depth_mm + params.ventricular_height_mm
    )
    in_slit = (
        (np.abs(vx) < params.half_gap_mm(np.clip(vy, 0.0, length)) + margin) & (vy > y0) & (vy < y1) & tucked
    )
    faces = faces[~in_slit[faces].all(axis=1)]
    used = np.unique(faces)
    remap = np.full(len(vertices), -1, np.int64)
    remap[used] = np.arange(len(used))
    vertices = vertices[used]
    return Mesh(
        name="larynx_wall",
        kind="tissue",
        vertices_mm=vertices,
        faces=remap[faces],
        texcoords_mm=vertices[:, :2],
        smooth_normals=True,
    )
