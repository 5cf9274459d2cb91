"""User meshes in place of the built-in anatomy: a larynx (tissue) mesh and/or a vocal-fold mesh read with
trimesh (OBJ, PLY, STL, GLB/GLTF, OFF, ...), validated, and turned into the simulator's meshes with the
same ground-truth layers as the built-in ones. This module knows only the mesh types
(:mod:`vocalgrid.simulator.meshes`); :func:`vocalgrid.simulator.anatomy.build_larynx` calls it for the
files a ``LarynxParams`` names.

Both files are in the **larynx frame** (see :mod:`vocalgrid.simulator.anatomy`: +x the patient's left,
+y posterior, +z superior; the glottal midline is ``x = 0``, the folds' superior surface at ``z ≈ 0``,
the anterior commissure at ``y ≈ 0``), in the given units (``LarynxParams.mesh_units``; scaled to mm on
reading).

- **Tissue mesh** (``LarynxParams.tissue_mesh``): any triangle surface (need not be closed) of 5–300 mm
  extent; it is labelled *other tissue*. Its faces must face the camera above (+z): the winding is
  flipped when the area-weighted mean normal points down. The built-in trachea stays below the glottis
  (what is seen through it is labelled glottis), so leave the glottis open in the mesh.
- **Fold mesh** (``LarynxParams.fold_mesh``): the **left** fold at rest, a closed (watertight) surface
  of 3–40 mm extent lying at ``x ≥ −0.5 mm``, its A–P extent from ``y ≈ 0`` to its length; the right fold
  is its mirror image. Inverted meshes (negative volume) are turned outward. Each vertex is driven by the
  kinematic model like the M5 point of ``LarynxParams.profile`` nearest to it in its cross-section, and
  the glottal area is measured on A–P rows of ``ap_spacing_mm``.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from vocalgrid.toolkit.vocalfold import M5Profile

from .meshes import FoldMesh, Mesh

__all__ = ["UserMeshError", "load_user_mesh", "user_fold_pair", "user_tissue"]

_UNIT_TO_MM = {"mm": 1.0, "cm": 10.0, "m": 1000.0}


class UserMeshError(ValueError):
    """A user mesh file that cannot be used (unreadable, wrong size, not closed where it must be, ...)."""


def load_user_mesh(path: str | Path, *, units: str = "mm", watertight: bool = False,
                   extent_mm: tuple[float, float] = (5.0, 300.0)) -> tuple[np.ndarray, np.ndarray]:
    """Read and check a mesh file with trimesh: ``(vertices_mm (V, 3) float64, faces (F, 3) int32)``.

    A file holding a scene of several meshes is merged into one. Raises :class:`UserMeshError` when the
    file is missing or unreadable, holds no triangles, has non-finite vertices, its bounding-box diagonal
    (after the unit scaling) lies outside ``extent_mm``, or ``watertight`` is asked and it is not closed.
    """
    import trimesh

    path = Path(path)
    if not path.is_file():
        raise UserMeshError(f"{path}: no such mesh file")
    if units not in _UNIT_TO_MM:
        raise UserMeshError(f"mesh units must be one of {sorted(_UNIT_TO_MM)}, got {units!r}")
    try:
        loaded = trimesh.load(str(path), force="mesh", process=True)
    except Exception as error:  # trimesh raises many kinds for bad files
        raise UserMeshError(f"{path}: trimesh cannot read it ({error})") from None
    if not isinstance(loaded, trimesh.Trimesh) or len(loaded.faces) == 0:
        raise UserMeshError(f"{path}: holds no triangle mesh")
    mesh = loaded
    mesh.remove_unreferenced_vertices()
    vertices = np.asarray(mesh.vertices, dtype=np.float64) * _UNIT_TO_MM[units]
    if not np.all(np.isfinite(vertices)):
        raise UserMeshError(f"{path}: has non-finite vertex coordinates")
    diagonal = float(np.linalg.norm(vertices.max(axis=0) - vertices.min(axis=0)))
    if not extent_mm[0] <= diagonal <= extent_mm[1]:
        raise UserMeshError(
            f"{path}: its size (bounding-box diagonal {diagonal:.4g} mm with units {units!r}) lies outside "
            f"{extent_mm[0]:g}–{extent_mm[1]:g} mm; are the units right?"
        )
    if watertight and not mesh.is_watertight:
        raise UserMeshError(f"{path}: must be a closed (watertight) surface, and is not")
    faces = np.asarray(mesh.faces, dtype=np.int64)
    if watertight and mesh.volume < 0:
        faces = faces[:, [0, 2, 1]]
    return vertices, faces.astype(np.int32)


def user_tissue(path: str | Path, *, units: str = "mm") -> Mesh:
    """The tissue mesh in the file ``path`` (in ``units``), facing up (+z), labelled other tissue."""
    vertices, faces = load_user_mesh(path, units=units, extent_mm=(5.0, 300.0))
    a, b, c = (vertices[faces[:, k]] for k in range(3))
    if np.cross(b - a, c - a)[:, 2].sum() < 0:
        faces = faces[:, [0, 2, 1]]
    return Mesh(
        name="larynx_wall",
        kind="tissue",
        vertices_mm=vertices,
        faces=faces,
        texcoords_mm=vertices[:, :2],
        smooth_normals=True,
    )


def user_fold_pair(
    path: str | Path,
    *,
    profile: M5Profile,
    units: str = "mm",
    anterior_half_gap_mm: float = 0.0,
    posterior_half_gap_mm: float = 0.0,
    ap_spacing_mm: float = 0.25,
) -> tuple[FoldMesh, FoldMesh]:
    """The left fold in the file ``path`` and its mirror image, with the kinematic model's coordinates.

    Parameters
    ----------
    path : str or Path
        The left fold at rest, a closed surface (see the module docstring).
    profile : M5Profile
        The cross-section whose points drive the vertices (each vertex moves like the nearest one).
    units : {"mm", "cm", "m"}
        Units of the file.
    anterior_half_gap_mm, posterior_half_gap_mm : float
        Prephonatory half-gap at the anterior and posterior end (linear in between), as in ``LarynxParams``.
    ap_spacing_mm : float
        A–P spacing of the rows on which the glottal area is measured, > 0.
    """
    vertices, faces = load_user_mesh(path, units=units, watertight=True, extent_mm=(3.0, 40.0))
    if vertices[:, 0].min() < -0.5:
        raise UserMeshError(f"{path}: the left fold must lie at x ≥ 0 (the patient's left of the midline); "
                            f"it reaches x = {vertices[:, 0].min():.3g} mm")  # fmt: skip
    y_low, y_high = float(vertices[:, 1].min()), float(vertices[:, 1].max())
    if y_low < -0.5 or y_high - y_low < 2.0:
        raise UserMeshError(f"{path}: its A–P extent must run from y ≈ 0 to its length (≥ 2 mm); got "
                            f"{y_low:.3g} … {y_high:.3g} mm")  # fmt: skip
    length = y_high
    # each vertex moves like the nearest M5 point of its cross-section (the medial tip at the half-gap)
    s_samples = profile.sample_s_mm(0.05)
    xz_samples = profile.point_at(s_samples)
    y = np.clip(vertices[:, 1], 0.0, length)
    half_gap = anterior_half_gap_mm + (posterior_half_gap_mm - anterior_half_gap_mm) * (
        y / length
    )  # as LarynxParams.half_gap_mm
    local = np.stack([vertices[:, 0] - half_gap, vertices[:, 2]], axis=-1)
    nearest = np.argmin(((local[:, None, :] - xz_samples[None, :, :]) ** 2).sum(axis=-1), axis=1)
    s_mm = s_samples[nearest]
    if not (math.isfinite(ap_spacing_mm) and ap_spacing_mm > 0):
        raise ValueError(f"ap_spacing_mm must be > 0, got {ap_spacing_mm!r}")
    n_rows = max(2, math.ceil(length / ap_spacing_mm) + 1)
    row_y = np.linspace(0.0, length, n_rows)
    row = np.clip(np.rint(y / length * (n_rows - 1)).astype(np.int64), 0, n_rows - 1)
    folds = []
    for side in (1, -1):
        v = vertices * np.array([side, 1.0, 1.0])
        folds.append(
            FoldMesh(
                name="left_fold" if side > 0 else "right_fold",
                kind="left_fold" if side > 0 else "right_fold",
                vertices_mm=v,
                faces=faces if side > 0 else faces[:, [0, 2, 1]],
                profile=profile,
                profile_s_mm=s_mm,
                ap_y_mm=y,
                ring_shape=(n_rows, 0),
                length_mm=length,
                texcoords_mm=v[:, :2],
                row_index=row,
                row_y_mm=row_y,
            )  # fmt: skip
        )
    return folds[0], folds[1]
