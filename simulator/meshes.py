"""The triangle meshes the simulator renders and moves: :class:`Mesh` (any surface) and :class:`FoldMesh`
(a vocal fold that knows where each vertex sits on the M5 profile).

Plain data (numpy arrays, larynx frame, mm; see :mod:`vocalgrid.simulator.anatomy` for the frame). The
built-in anatomy (:mod:`~vocalgrid.simulator.anatomy`) and user mesh files
(:mod:`~vocalgrid.simulator.usermesh`) both make them; neither module needs the other's internals.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from vocalgrid.toolkit.vocalfold import M5Profile

__all__ = ["MESH_KINDS", "FoldMesh", "Mesh", "MeshKind"]

MeshKind = Literal["left_fold", "right_fold", "tissue", "trachea"]
#: The accepted values of :attr:`Mesh.kind`.
MESH_KINDS: tuple[str, ...] = ("left_fold", "right_fold", "tissue", "trachea")


def _frozen(array: np.ndarray, dtype: type) -> np.ndarray:
    array = np.ascontiguousarray(array, dtype=dtype)
    array.flags.writeable = False
    return array



@dataclass(frozen=True, eq=False)
class Mesh:
    """A named triangle mesh in the larynx frame.

    Parameters
    ----------
    name : str
        Unique name in the scene (``"left_fold"``, ``"right_fold"``, ``"larynx_wall"``, ``"trachea"``).
    kind : {"left_fold", "right_fold", "tissue", "trachea"}
        What the mesh is, for materials and label codes.
    vertices_mm : ndarray of shape (V, 3)
        Vertex positions, larynx frame, mm (float64).
    faces : ndarray of shape (F, 3)
        Vertex indices (int32) of each triangle, counter-clockwise seen from the side the normal points to.
    """

    name: str
    kind: MeshKind
    vertices_mm: np.ndarray
    faces: np.ndarray
    #: Optional (V, 2) texture coordinates in mm (the rest position's larynx-frame x, y): the albedo and
    #: relief textures stick to the tissue through them. None = untextured.
    texcoords_mm: np.ndarray | None = field(default=None, kw_only=True)
    #: Shade with interpolated vertex normals (smooth surfaces) instead of face normals.
    smooth_normals: bool = field(default=False, kw_only=True)

    def __post_init__(self) -> None:
        if self.kind not in MESH_KINDS:
            raise ValueError(f"Mesh.kind must be one of {MESH_KINDS}, got {self.kind!r}")
        vertices = np.asarray(self.vertices_mm, dtype=float)
        if vertices.ndim != 2 or vertices.shape[1] != 3 or not np.all(np.isfinite(vertices)):
            raise ValueError(f"Mesh.vertices_mm must be a finite (V, 3) array, got shape {vertices.shape}")
        faces = np.asarray(self.faces)
        if faces.ndim != 2 or faces.shape[1] != 3 or not np.issubdtype(faces.dtype, np.integer):
            raise ValueError(f"Mesh.faces must be an integer (F, 3) array, got {faces.dtype} {faces.shape}")
        if faces.size and (faces.min() < 0 or faces.max() >= len(vertices)):
            raise ValueError(
                f"Mesh.faces must index the {len(vertices)} vertices, "
                f"got range [{faces.min()}, {faces.max()}]"
            )
        object.__setattr__(self, "vertices_mm", _frozen(vertices, np.float64))
        object.__setattr__(self, "faces", _frozen(faces, np.int32))
        if self.texcoords_mm is not None:
            uv = np.asarray(self.texcoords_mm, dtype=float)
            if uv.shape != (len(vertices), 2) or not np.all(np.isfinite(uv)):
                raise ValueError(
                    f"Mesh.texcoords_mm must be a finite ({len(vertices)}, 2) array, got shape {uv.shape}"
                )
            object.__setattr__(self, "texcoords_mm", _frozen(uv, np.float64))

    def face_normals(self, vertices_mm: np.ndarray | None = None) -> np.ndarray:
        """Unit face normals, shape (F, 3), of this mesh or of the same faces on ``vertices_mm`` (V, 3)."""
        v = self.vertices_mm if vertices_mm is None else np.asarray(vertices_mm, dtype=float)
        a, b, c = (v[self.faces[:, k]] for k in range(3))
        normal = np.cross(b - a, c - a)
        return normal / np.linalg.norm(normal, axis=1, keepdims=True)

    def face_areas_mm2(self, vertices_mm: np.ndarray | None = None) -> np.ndarray:
        """Triangle areas (mm²), shape (F,), of this mesh or of the same faces on ``vertices_mm``."""
        v = self.vertices_mm if vertices_mm is None else np.asarray(vertices_mm, dtype=float)
        a, b, c = (v[self.faces[:, k]] for k in range(3))
        return 0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1)


@dataclass(frozen=True, eq=False)
class FoldMesh(Mesh):
    """A vocal-fold mesh that knows where each vertex sits on the M5 profile, so motion can move it.

    Parameters
    ----------
    profile : M5Profile
        The cross-section that was extruded.
    profile_s_mm : ndarray of shape (V,)
        Profile arclength of each vertex (mm); NaN for the two cap centres.
    ap_y_mm : ndarray of shape (V,)
        A–P coordinate of each vertex (mm), ``0 … length_mm``.
    ring_shape : tuple of int
        ``(n_ap, n_profile)``: the first ``n_ap·n_profile`` vertices form rows of constant ``y``
        (``vertices_mm[:n_ap*n_profile].reshape(n_ap, n_profile, 3)``).
    length_mm : float
        A–P length of the fold (mm).
    """

    profile: M5Profile
    profile_s_mm: np.ndarray
    ap_y_mm: np.ndarray
    ring_shape: tuple[int, int]
    length_mm: float
    #: For folds without the extruded row structure (user meshes): the A–P row of each vertex (−1 = none)
    #: and the rows' A–P positions; ``ring_shape`` is then ``(n_rows, 0)``.
    row_index: np.ndarray | None = field(default=None, kw_only=True)
    row_y_mm: np.ndarray | None = field(default=None, kw_only=True)

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.kind not in ("left_fold", "right_fold"):
            raise ValueError(f"FoldMesh.kind must be 'left_fold' or 'right_fold', got {self.kind!r}")
        count = len(self.vertices_mm)
        for name in ("profile_s_mm", "ap_y_mm"):
            values = np.asarray(getattr(self, name), dtype=float)
            if values.shape != (count,):
                raise ValueError(f"FoldMesh.{name} must have shape ({count},), got {values.shape}")
            object.__setattr__(self, name, _frozen(values, np.float64))
        n_ap, n_profile = self.ring_shape
        if n_ap * n_profile > count:
            raise ValueError(f"FoldMesh.ring_shape {self.ring_shape} needs more than the {count} vertices")

    @property
    def side(self) -> int:
        """``+1`` for the left fold (at x > 0), ``−1`` for the right fold (x < 0)."""
        return 1 if self.kind == "left_fold" else -1

    @property
    def ring_count(self) -> int:
        """Number of vertices on the extruded surface (all but the cap centres)."""
        return self.ring_shape[0] * self.ring_shape[1]

    @property
    def ap_rows_mm(self) -> np.ndarray:
        """A–P coordinate of each row of the extruded surface, shape (n_ap,), mm."""
        if self.row_y_mm is not None:
            return np.asarray(self.row_y_mm)
        return self.ap_y_mm[: self.ring_count : self.ring_shape[1]]
