"""The M5 vocal-fold profile (Scherer et al. 2001) as an exact chain of lines and circular arcs.

M5 is a 2-D coronal cross-section of one vocal fold; the simulator extrudes it along the
anterior–posterior axis, and the reconstruction builds its BM5 control net from it.

Profile frame
-------------
All points are ``xz_mm = (x, z)`` in mm in the coronal plane of **one** fold:

- ``x`` is the *lateral distance*: ``x = 0`` at the medial tip (the point of the fold closest to the
  glottal midline) and ``x > 0`` inside the fold body, increasing away from the midline (towards the
  thyroid cartilage). The same frame serves the left and the right fold; the simulator mirrors it.
- ``z`` is vertical: the superior (top) surface lies at ``z = 0``, ``z < 0`` is inferior (downwards,
  towards the trachea).

The contour is closed and runs **counter-clockwise** in a plot with x to the right and z up. Arclength
``s`` (mm) starts at the superior-lateral corner and passes, in order, through six segments:

================ ==== =======================================================================
segment          kind geometry
================ ==== =======================================================================
``superior``     line ``z = 0`` from ``(depth_mm, 0)`` medially to ``B``
``exit_arc``     arc  radius ``Rψ = R0 / (1 − sin(ψ/2))``, centre ``B − (0, Rψ)``
``medial``       line the medial surface, inclined by ``ψ/2`` to the vertical
``entrance_arc`` arc  radius ``T/2``, centre at depth ``z = −T``
``inferior``     line the inferior surface, falling laterally at ``inferior_slope_rad`` (40°)
``lateral``      line ``x = depth_mm``, closes the cross-section upwards to the start
================ ==== =======================================================================

Every join that involves an arc is tangent-continuous (C1); the two lateral corners are real corners.
The outward normal of the contour is its unit tangent rotated by −90°: ``n = (t_z, −t_x)``.

Construction (from the point formulas; ``s = sin(ψ/2)``, ``c = cos(ψ/2)``, ``r = T/2``; in a reference
frame where the exit circle's medial extreme lies at ``x = 0``): exit-arc centre ``A = (Rψ, −Rψ)``,
``B = (Rψ, 0)``, ``C = A + Rψ·(−c, −s)``; the medial line leaves ``C`` along ``(s, −c)``; the entrance-arc
centre ``H = (h, −T)`` is placed on the depth ``z = −T`` so that the medial line is tangent to both
circles, ``h = (s·T + r − Rψ·(1 + s − c)) / c``; ``D = H + r·(−c, −s)``; the entrance arc ends at
``E = H + r·(−sin β, −cos β)`` where its tangent has reached the inferior slope β (so the arc's depth
below ``H`` is ``r·sin(90° − β)``, i.e. ``(T/2)·sin 50°`` for β = 40°, in degrees). Finally the frame is
shifted so that the medial tip is at ``x = 0``: for ψ ≥ 0 the tip is the exit arc's point at angle π
(``(0, −Rψ)`` before the shift); for ψ < 0 it is the entrance arc's point at angle π.

Glottal angle sign: ψ > 0 is **convergent** (the medial surface moves laterally going down, so the
glottis narrows upwards, towards the exit), ψ < 0 is divergent. Scherer's 2001 geometry is ψ = −10°.

Notes
-----
Hájek's transcription of the M5 point ``D`` differs from the tangent point used here by
``Rψ·(1/cos(ψ/2) − 1)`` in x (≈0.002 mm at |ψ| = 10°); the tangent construction is the one that is
C1 at both ends of the medial surface.

References
----------
Scherer RC, Shinwari D, De Witt KJ, Zhang C, Kucinschi BR, Afjeh AA (2001), "Intraglottal pressure
profiles for a symmetric and oblique glottis with a divergence angle of 10 degrees", J. Acoust. Soc.
Am. 109(4):1616–1630.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field

import numpy as np

__all__ = [
    "ArcSegment",
    "Landmark",
    "LineSegment",
    "M5Landmarks",
    "M5Profile",
    "Segment",
]

#: Pieces of a sampled segment shorter than this (mm) are merged with their neighbour.
_MIN_PIECE_MM = 1e-6
#: Slack (mm) accepted at the ends of the arclength range in :meth:`M5Profile.point_at`.
_S_TOLERANCE_MM = 1e-9


def _frozen_point(xz: object) -> np.ndarray:
    point = np.array(xz, dtype=float).reshape(2)
    point.flags.writeable = False
    return point


@dataclass(frozen=True, eq=False)
class LineSegment:
    """A straight piece of the profile from ``start_xz_mm`` to ``end_xz_mm`` (profile frame, mm).

    Parameters
    ----------
    name : str
        Segment name (``"superior"``, ``"medial"``, ``"inferior"`` or ``"lateral"``).
    start_xz_mm, end_xz_mm : ndarray of shape (2,)
        End points in mm.
    """

    name: str
    start_xz_mm: np.ndarray
    end_xz_mm: np.ndarray

    def __post_init__(self) -> None:
        object.__setattr__(self, "start_xz_mm", _frozen_point(self.start_xz_mm))
        object.__setattr__(self, "end_xz_mm", _frozen_point(self.end_xz_mm))

    @property
    def length_mm(self) -> float:
        """Length of the segment in mm."""
        return float(np.linalg.norm(self.end_xz_mm - self.start_xz_mm))

    def point_at(self, u_mm: np.ndarray) -> np.ndarray:
        """Points at arclength ``u_mm`` (shape ``(...)``) from the start; returns shape ``(..., 2)``, mm."""
        fraction = np.asarray(u_mm, dtype=float)[..., None] / self.length_mm
        return self.start_xz_mm + fraction * (self.end_xz_mm - self.start_xz_mm)

    def tangent_at(self, u_mm: np.ndarray) -> np.ndarray:
        """Unit tangents (direction of increasing arclength) at ``u_mm``; shape ``(..., 2)``."""
        direction = (self.end_xz_mm - self.start_xz_mm) / self.length_mm
        return np.broadcast_to(direction, np.shape(u_mm) + (2,)).copy()


@dataclass(frozen=True, eq=False)
class ArcSegment:
    """A counter-clockwise circular arc of the profile.

    The arc runs from angle ``start_angle_rad`` through ``sweep_rad > 0`` (counter-clockwise, angles
    measured from +x towards +z) on the circle of ``radius_mm`` about ``centre_xz_mm``.

    Parameters
    ----------
    name : str
        ``"exit_arc"`` (radius Rψ) or ``"entrance_arc"`` (radius T/2).
    centre_xz_mm : ndarray of shape (2,)
        Circle centre, mm.
    radius_mm : float
        Circle radius, mm.
    start_angle_rad, sweep_rad : float
        Start angle and counter-clockwise sweep, rad.
    """

    name: str
    centre_xz_mm: np.ndarray
    radius_mm: float
    start_angle_rad: float
    sweep_rad: float

    def __post_init__(self) -> None:
        object.__setattr__(self, "centre_xz_mm", _frozen_point(self.centre_xz_mm))

    @property
    def length_mm(self) -> float:
        """Length of the arc in mm."""
        return self.radius_mm * self.sweep_rad

    @property
    def end_angle_rad(self) -> float:
        """Angle of the end point, rad."""
        return self.start_angle_rad + self.sweep_rad

    @property
    def start_xz_mm(self) -> np.ndarray:
        """First point of the arc, shape (2,), mm."""
        return self.point_at(0.0)

    @property
    def end_xz_mm(self) -> np.ndarray:
        """Last point of the arc, shape (2,), mm."""
        return self.point_at(self.length_mm)

    def point_at(self, u_mm: np.ndarray) -> np.ndarray:
        """Points at arclength ``u_mm`` (shape ``(...)``) from the start; returns shape ``(..., 2)``, mm."""
        angle = self.start_angle_rad + np.asarray(u_mm, dtype=float) / self.radius_mm
        return self.centre_xz_mm + self.radius_mm * np.stack([np.cos(angle), np.sin(angle)], axis=-1)

    def tangent_at(self, u_mm: np.ndarray) -> np.ndarray:
        """Unit tangents (direction of increasing arclength) at ``u_mm``; shape ``(..., 2)``."""
        angle = self.start_angle_rad + np.asarray(u_mm, dtype=float) / self.radius_mm
        return np.stack([-np.sin(angle), np.cos(angle)], axis=-1)


Segment = LineSegment | ArcSegment


@dataclass(frozen=True, eq=False)
class Landmark:
    """A named point of the profile: position ``xz_mm`` (shape (2,), mm) at arclength ``s_mm``."""

    name: str
    xz_mm: np.ndarray
    s_mm: float


@dataclass(frozen=True, eq=False)
class M5Landmarks:
    """The named points of an M5 profile, in contour order for ψ = 0.

    Attributes
    ----------
    superior_lateral : Landmark
        Corner of the superior surface and the lateral wall, ``(depth_mm, 0)``, ``s = 0``.
    superior_medial : Landmark
        Medial end of the flat superior surface (Scherer's B), where the exit arc starts; the superior
        margin of the medial surface.
    medial_tip : Landmark
        The most medial point, ``x = 0``: on the exit arc for ψ ≥ 0 (the point ``C`` itself for ψ = 0),
        on the entrance arc for ψ < 0.
    exit_tangent : Landmark
        Join of the exit arc and the straight medial surface (C).
    entrance_tangent : Landmark
        Join of the straight medial surface and the entrance arc (D), at depth ``T + (T/2)·sin(ψ/2)``;
        the inferior margin of the medial surface.
    inferior_medial : Landmark
        End of the entrance arc, start of the 40° inferior surface (E).
    inferior_lateral : Landmark
        Corner of the inferior surface and the lateral wall (F).
    """

    superior_lateral: Landmark
    superior_medial: Landmark
    medial_tip: Landmark
    exit_tangent: Landmark
    entrance_tangent: Landmark
    inferior_medial: Landmark
    inferior_lateral: Landmark

    def as_dict(self) -> dict[str, Landmark]:
        """The landmarks keyed by name, in attribute order."""
        return {name: getattr(self, name) for name in self.__dataclass_fields__}


@dataclass(frozen=True)
class M5Profile:
    """Scherer's M5 vocal-fold profile, closed into a finite cross-section (see the module docstring).

    Parameters
    ----------
    thickness_mm : float
        ``T``, vertical extent of the medial surface (mm). Scherer: 3.0.
    exit_radius_mm : float
        ``R0``, the exit (upper) radius at ψ = 0 (mm). Scherer: 0.987. The arc used has radius
        ``Rψ = R0 / (1 − sin(ψ/2))``.
    glottal_angle_rad : float
        ``ψ``, the glottal angle (rad); > 0 convergent, < 0 divergent. The medial surface is inclined by
        ``ψ/2`` to the vertical.
    depth_mm : float
        Lateral extent of the cross-section from the medial tip to the lateral wall (mm).
    inferior_slope_rad : float
        Angle of the inferior surface below the horizontal (rad); M5: 40°.

    Raises
    ------
    ValueError
        If a parameter is not finite or not positive, or the combination leaves a segment with no
        length (e.g. ψ so convergent that the exit arc swallows the medial surface); the message names
        the parameter.

    Examples
    --------
    >>> profile = M5Profile(glottal_angle_rad=np.deg2rad(-10.0))
    >>> xz_mm = profile.sample(max_chord_mm=0.05)            # (P, 2) closed polyline
    >>> tip = profile.landmarks().medial_tip.xz_mm           # x = 0
    """

    thickness_mm: float = 3.0
    exit_radius_mm: float = 0.987
    glottal_angle_rad: float = 0.0
    depth_mm: float = 9.0
    inferior_slope_rad: float = math.radians(40.0)
    _segments: tuple[Segment, ...] = field(init=False, repr=False, compare=False)
    _starts: np.ndarray = field(init=False, repr=False, compare=False)
    _tip_s_mm: float = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        for name in ("thickness_mm", "exit_radius_mm", "glottal_angle_rad", "depth_mm", "inferior_slope_rad"):
            value = getattr(self, name)
            if not isinstance(value, (int, float)) or isinstance(value, bool) or not math.isfinite(value):
                raise ValueError(f"M5Profile.{name} must be a finite number, got {value!r}")
        for name in ("thickness_mm", "exit_radius_mm", "depth_mm"):
            if getattr(self, name) <= 0:
                raise ValueError(f"M5Profile.{name} must be > 0, got {getattr(self, name)!r}")
        if not 0 < self.inferior_slope_rad < math.pi / 2:
            raise ValueError(
                f"M5Profile.inferior_slope_rad must be in (0, π/2), got {self.inferior_slope_rad!r}"
            )
        segments, tip_s_mm = _build_segments(self)
        object.__setattr__(self, "_segments", segments)
        starts = np.concatenate([[0.0], np.cumsum([seg.length_mm for seg in segments])])
        starts.flags.writeable = False
        object.__setattr__(self, "_starts", starts)
        object.__setattr__(self, "_tip_s_mm", tip_s_mm)

    # --- derived radii -------------------------------------------------------------------------------

    @property
    def exit_radius_psi_mm(self) -> float:
        """``Rψ = R0 / (1 − sin(ψ/2))``, the exit-arc radius actually used (mm)."""
        return self.exit_radius_mm / (1.0 - math.sin(self.glottal_angle_rad / 2))

    @property
    def entrance_radius_mm(self) -> float:
        """``R_L = T/2``, the entrance (lower) arc radius (mm)."""
        return self.thickness_mm / 2

    # --- exact piecewise description -----------------------------------------------------------------

    @property
    def segments(self) -> tuple[Segment, ...]:
        """The six segments in contour order (superior, exit_arc, medial, entrance_arc, inferior, lateral)."""
        return self._segments

    def segment(self, name: str) -> Segment:
        """The segment called ``name``; raises ``ValueError`` for an unknown name."""
        for seg in self.segments:
            if seg.name == name:
                return seg
        raise ValueError(f"name must be one of {[seg.name for seg in self.segments]}, got {name!r}")

    @property
    def segment_start_s_mm(self) -> np.ndarray:
        """Arclength (mm) at which each segment starts, shape (6,)."""
        return self._starts[:-1]

    @property
    def length_mm(self) -> float:
        """Perimeter of the closed profile (mm)."""
        return float(self._starts[-1])

    @property
    def area_mm2(self) -> float:
        """Exact area of the cross-section (mm²): the polygon of the joins plus the arcs' circular
        segments."""
        corners = np.array([seg.start_xz_mm for seg in self.segments])
        x, z = corners[:, 0], corners[:, 1]
        polygon = 0.5 * float(np.sum(x * np.roll(z, -1) - np.roll(x, -1) * z))
        bulges = sum(
            0.5 * seg.radius_mm**2 * (seg.sweep_rad - math.sin(seg.sweep_rad))
            for seg in self.segments
            if isinstance(seg, ArcSegment)
        )
        return polygon + bulges

    # --- arclength parametrisation -------------------------------------------------------------------

    def _locate(self, s_mm: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        s = np.asarray(s_mm, dtype=float)
        if (
            not np.all(np.isfinite(s))
            or np.any(s < -_S_TOLERANCE_MM)
            or np.any(s > self.length_mm + _S_TOLERANCE_MM)
        ):
            raise ValueError(f"s_mm must lie in [0, length_mm = {self.length_mm:.6g}] mm")
        index = np.clip(np.searchsorted(self._starts, s, side="right") - 1, 0, len(self.segments) - 1)
        return s, index

    def _evaluate(self, s_mm: np.ndarray, method: str) -> np.ndarray:
        s, index = self._locate(s_mm)
        out = np.empty(s.shape + (2,))
        for k, seg in enumerate(self.segments):
            mask = index == k
            out[mask] = getattr(seg, method)(s[mask] - self._starts[k])
        return out

    def point_at(self, s_mm: np.ndarray | float) -> np.ndarray:
        """Profile points at arclength ``s_mm``.

        Parameters
        ----------
        s_mm : float or ndarray of shape (...)
            Arclength from the superior-lateral corner, in ``[0, length_mm]`` (both ends give that corner).

        Returns
        -------
        ndarray of shape (..., 2)
            ``xz_mm`` in the profile frame.
        """
        return self._evaluate(s_mm, "point_at")

    def tangent_at(self, s_mm: np.ndarray | float) -> np.ndarray:
        """Unit tangents (direction of increasing ``s``) at ``s_mm``; shape ``(..., 2)``.

        At a join the tangent of the segment that starts there is returned.
        """
        return self._evaluate(s_mm, "tangent_at")

    def normal_at(self, s_mm: np.ndarray | float) -> np.ndarray:
        """Unit outward normals ``(t_z, −t_x)`` at ``s_mm``; shape ``(..., 2)``."""
        tangent = self.tangent_at(s_mm)
        return np.stack([tangent[..., 1], -tangent[..., 0]], axis=-1)

    def sample_s_mm(self, max_chord_mm: float = 0.05, *, line_chord_mm: float | None = None) -> np.ndarray:
        """Arclengths of a dense closed sampling of the contour.

        Every segment join and the medial tip are samples; between them the samples are equally spaced
        in arclength, at most ``max_chord_mm`` apart on arcs and ``line_chord_mm`` apart on straight lines
        (so chords are ≤ ``max_chord_mm`` on arcs).

        Parameters
        ----------
        max_chord_mm : float
            Largest arclength step on arcs (mm), > 0; also on lines when ``line_chord_mm`` is not given.
        line_chord_mm : float, optional
            Largest step on straight segments (mm), > 0. Lines need no dense sampling to be exact, only
            enough for a deformation to bend them smoothly.

        Returns
        -------
        ndarray of shape (P,)
            Increasing arclengths in ``[0, length_mm)``; the closing chord runs from the last sample back
            to ``s = 0``.
        """
        for name, value in (("max_chord_mm", max_chord_mm), ("line_chord_mm", line_chord_mm)):
            if value is None and name == "line_chord_mm":
                continue
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be a finite number > 0, got {value!r}")
        line_step = max_chord_mm if line_chord_mm is None else line_chord_mm
        breaks = np.sort(np.append(self._starts, self._tip_s_mm))
        keep = np.concatenate([[True], np.diff(breaks) > _MIN_PIECE_MM])
        breaks = breaks[keep]
        breaks[-1] = self.length_mm
        pieces = []
        for start, stop in itertools.pairwise(breaks):
            segment = self.segments[
                int(np.searchsorted(self._starts, 0.5 * (start + stop), side="right")) - 1
            ]
            step = max_chord_mm if isinstance(segment, ArcSegment) else line_step
            count = max(1, math.ceil((stop - start) / step - 1e-9))
            pieces.append(start + (stop - start) * np.arange(count) / count)
        return np.concatenate(pieces)

    def sample(self, max_chord_mm: float = 0.05) -> np.ndarray:
        """Dense closed polyline of the contour, shape ``(P, 2)`` (mm, profile frame).

        The points are :meth:`point_at` of :meth:`sample_s_mm`; the first point is not repeated at the end.
        """
        return self.point_at(self.sample_s_mm(max_chord_mm))

    # --- landmarks -----------------------------------------------------------------------------------

    def landmarks(self) -> M5Landmarks:
        """The named points of the profile (positions and arclengths); see :class:`M5Landmarks`."""
        starts = self._starts
        by_segment = {
            "superior_lateral": starts[0],
            "superior_medial": starts[1],
            "exit_tangent": starts[2],
            "entrance_tangent": starts[3],
            "inferior_medial": starts[4],
            "inferior_lateral": starts[5],
            "medial_tip": self._tip_s_mm,
        }
        points = {
            name: Landmark(name=name, xz_mm=_frozen_point(self.point_at(s)), s_mm=float(s))
            for name, s in by_segment.items()
        }
        return M5Landmarks(**points)


def _build_segments(profile: M5Profile) -> tuple[tuple[Segment, ...], float]:
    """Construct the six segments and the medial tip's arclength; raise ``ValueError`` on a degenerate
    shape."""
    thickness = profile.thickness_mm
    psi = profile.glottal_angle_rad
    beta = profile.inferior_slope_rad
    half = psi / 2
    if not -math.pi / 2 < half < math.pi / 2 - beta:
        raise ValueError(
            f"M5Profile.glottal_angle_rad must lie in (−π, π − 2·inferior_slope_rad) = "
            f"({-math.pi:.4f}, {math.pi - 2 * beta:.4f}) so both arcs have positive sweep, got {psi!r}"
        )
    s, c = math.sin(half), math.cos(half)
    r_exit = profile.exit_radius_mm / (1.0 - s)
    r_entrance = thickness / 2
    centre_x = (s * thickness + r_entrance - r_exit * (1.0 + s - c)) / c
    # Shift so that the medial tip is at x = 0 (reference frame: exit circle's medial extreme at x = 0).
    shift = 0.0 if psi >= 0 else -(centre_x - r_entrance)
    exit_centre = np.array([r_exit + shift, -r_exit])
    entrance_centre = np.array([centre_x + shift, -thickness])
    inward = np.array([-c, -s])  # outward normal of the medial surface (towards the midline)
    point_b = np.array([exit_centre[0], 0.0])
    point_c = exit_centre + r_exit * inward
    point_d = entrance_centre + r_entrance * inward
    point_e = entrance_centre + r_entrance * np.array([-math.sin(beta), -math.cos(beta)])
    if point_c[1] - point_d[1] <= 0:
        raise ValueError(
            f"M5Profile.glottal_angle_rad = {psi!r} (with exit_radius_mm = {profile.exit_radius_mm!r}, "
            f"thickness_mm = {thickness!r}) leaves no straight medial surface: the arcs overlap"
        )
    lateral = profile.depth_mm
    if lateral <= max(point_b[0], point_e[0]):
        raise ValueError(
            f"M5Profile.depth_mm must exceed the medial shape's extent {max(point_b[0], point_e[0]):.4g} mm, "
            f"got {lateral!r}"
        )
    point_f = point_e + (lateral - point_e[0]) * np.array([1.0, -math.tan(beta)])
    point_g = np.array([lateral, 0.0])
    segments: tuple[Segment, ...] = (
        LineSegment("superior", point_g, point_b),
        ArcSegment("exit_arc", exit_centre, r_exit, math.pi / 2, math.pi / 2 + half),
        LineSegment("medial", point_c, point_d),
        ArcSegment("entrance_arc", entrance_centre, r_entrance, math.pi + half, math.pi / 2 - beta - half),
        LineSegment("inferior", point_e, point_f),
        LineSegment("lateral", point_f, point_g),
    )
    superior_len = segments[0].length_mm
    if psi >= 0:
        tip_s = superior_len + r_exit * math.pi / 2  # exit arc at angle π
    else:
        before = superior_len + segments[1].length_mm + segments[2].length_mm
        tip_s = before + r_entrance * (-half)  # entrance arc at angle π
    return segments, tip_s
