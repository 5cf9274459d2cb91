"""The laser projection unit in Mitsuba: a grid of collimated Gaussian beams as a Python emitter plugin.

The emitter reproduces a :class:`~vocalgrid.toolkit.geometry.ParametricLaserProjector` (camera frame, mm;
see ``docs/conventions.md``)::

    origin          = origin_mm                                       (the LPU's virtual point source)
    direction(x, y) ∝ R_cam_from_lpu · [σ·tan(i_x·α), σ·tan(i_y·α), 1]
    i_x = x − X/2 ("hle") or x − (X−1)/2 ("symmetric"),  σ = −1 if mirrored else +1

Every beam is a **collimated Gaussian beam** along its line: at a point ``p`` a perpendicular distance
``r`` from the beam axis and a distance ``s`` along it, the irradiance on a plane perpendicular to the
beam is

    E(p) = P_n / (2π σ_b²) · exp(−r² / (2 σ_b²)),      σ_b² = σ_0² + (θ·s / 2)²

with ``P_n`` the beam's power, ``σ_0 = beam_fwhm_mm / (2·√(2 ln 2))`` (constant in mm: the dots keep
their physical size and shrink as 1/z in the image) and ``θ`` the optional half-angle divergence of the
1/e² radius (``beam_divergence_rad``; the 1/e² radius grows as ``√(w_0² + (θ s)²)``). ``P_n`` is the
integral of ``E`` over any plane perpendicular to the beam, so with ``θ > 0`` a widening beam keeps its
power.

How it renders
--------------
The emitter is a delta-position source at the LPU origin. For a shading point it finds the nearest beam
analytically (angles in the LPU frame → a continuous grid index; points outside the grid or behind the LPU
get nothing), and sums the Gaussian profiles of the ``2k × 2k`` beams around it (the ``k`` nearest on
either side per axis, ``neighbourhood = k``; ``k = 0``: the nearest beam only), so the cost does not
depend on the grid size. The integrator's shadow ray towards
the origin makes only the first surface hit of a beam lit; camera rays handle occlusion; ``bsdf.eval``
adds the cosine and the BRDF. Everything is Dr.Jit arithmetic, traced into the LLVM (or CUDA) kernel.

Updating between frames
-----------------------
Mitsuba re-traces the emitter's Python code on every render, so the emitter reads its state at trace
time from attributes: :meth:`LaserGridEmitter.set_beam_powers` (per-beam power jitter) and
:meth:`LaserGridEmitter.set_pose` (LPU origin and rotation) take effect on the next render, without
rebuilding the scene and without recompiling the kernel (the values are stored as evaluated, opaque
Dr.Jit arrays, i.e. kernel inputs, not constants). ``sampling_weight`` stays in ``mi.traverse(scene)``
(the emitter does not override ``traverse``), so a pass can switch it on and off cheaply; the other
attributes are deliberately not in ``mi.traverse``.

Light tracing (``ptracer``) is not supported: use ``direct`` (the laser pass, see
:func:`render_laser_image`) or ``path``.

Examples
--------
>>> import numpy as np

>>> from vocalgrid.simulator.camera import RayCamera
>>> from vocalgrid.simulator.runtime import import_mitsuba
>>> from vocalgrid.toolkit.geometry import hle_rig
>>> rig = hle_rig()
>>> mi = import_mitsuba()                                                        # doctest: +SKIP
>>> laser = build_laser_emitter(rig.projector, beam_fwhm_mm=0.36)                # doctest: +SKIP
>>> wall = {"type": "rectangle", "bsdf": {"type": "twosided", "bsdf": {"type": "diffuse"}},
...         "to_world": mi.ScalarTransform4f().translate([0, 0, 50]).scale(100)}  # doctest: +SKIP
>>> scene = mi.load_dict({"type": "scene", "laser": laser, "wall": wall})        # doctest: +SKIP
>>> rays = RayCamera(rig.camera, spp=4)                                          # doctest: +SKIP
>>> image = render_laser_image(scene, rays)             # (512, 256) float32     # doctest: +SKIP
>>> rng = np.random.default_rng(1)
>>> laser.set_beam_powers(rng.uniform(0.8, 1.2, size=324))  # next frame's jitter # doctest: +SKIP
"""

from __future__ import annotations

import math
import threading
from typing import Any

import numpy as np
from vocalgrid.toolkit.checks import check_int, check_number
from vocalgrid.toolkit.geometry import CENTRINGS, LaserProjector, ParametricLaserProjector

from .camera import RayCamera
from .runtime import import_drjit, import_mitsuba

__all__ = [
    "PLUGIN_NAME",
    "FWHM_PER_SIGMA",
    "DEFAULT_BEAM_FWHM_MM",
    "register_laser_plugin",
    "laser_emitter_dict",
    "build_laser_emitter",
    "is_laser_emitter",
    "laser_integrator",
    "render_laser_image",
]

#: Name under which the emitter plugin is registered with Mitsuba (``{"type": PLUGIN_NAME, ...}``).
PLUGIN_NAME = "vocalgrid_laser_grid"

#: FWHM of a Gaussian in units of its standard deviation, ``2·√(2 ln 2)`` ≈ 2.3548.
FWHM_PER_SIGMA = 2.0 * math.sqrt(2.0 * math.log(2.0))

#: Default beam width (full width at half maximum of the transverse irradiance, mm). With the HLE rig the
#: dots are then ≈ 4.4 px wide at z = 50 mm and ≈ 2.8 px at 80 mm.
DEFAULT_BEAM_FWHM_MM = 0.36

_CLASSES: dict[str, type] = {}
_REGISTERED: set[str] = set()
_LOCK = threading.Lock()


# ------------------------------------------------------------------------------------------ validation


def _require_parametric(projector: Any) -> ParametricLaserProjector:
    if isinstance(projector, ParametricLaserProjector):
        return projector
    if isinstance(projector, LaserProjector):
        raise ValueError(
            f"the laser emitter renders only a ParametricLaserProjector (one origin, a rotation and a beam "
            f"spacing), got a {type(projector).__name__}; free per-beam lines have no analytic nearest-beam "
            "lookup and are not implemented"
        )
    raise ValueError(f"projector must be a ParametricLaserProjector, got {type(projector).__name__}")


def _powers_array(beam_powers: Any, grid_shape: tuple[int, int]) -> np.ndarray:
    """Validate per-beam powers: (N,) in flat order ``n = x·Y + y`` or (X, Y); finite, ≥ 0."""
    n_beams = grid_shape[0] * grid_shape[1]
    try:
        powers = np.asarray(beam_powers, dtype=float)
    except (TypeError, ValueError) as error:
        raise ValueError(f"beam_powers must be an array of numbers, got {beam_powers!r}") from error
    if powers.ndim == 0:
        powers = np.full(n_beams, float(powers))
    if powers.shape not in ((n_beams,), tuple(grid_shape)):
        raise ValueError(
            f"beam_powers must have shape ({n_beams},) (flat order n = x·Y + y) or {tuple(grid_shape)}, "
            f"got {powers.shape}"
        )
    powers = powers.reshape(n_beams)
    bad = ~np.isfinite(powers) | (powers < 0)
    if bad.any():
        n = int(np.flatnonzero(bad)[0])
        raise ValueError(f"beam_powers must be finite and ≥ 0, got beam_powers[{n}] = {powers[n]!r}")
    return powers


def _pose_transform(mi: Any, origin_mm: np.ndarray, R_cam_from_lpu: np.ndarray) -> Any:
    """``to_world`` = the LPU pose: LPU frame → camera frame (= Mitsuba world), mm."""
    matrix = np.eye(4)
    matrix[:3, :3] = R_cam_from_lpu
    matrix[:3, 3] = origin_mm
    return mi.ScalarTransform4d(matrix.tolist())  # double precision: the pose survives the dict exactly


# ------------------------------------------------------------------------------------------ the plugin


def _emitter_class(mi: Any, dr: Any) -> type:
    """The emitter class for the current variant (each variant has its own ``mi.Emitter`` base class)."""
    variant = mi.variant()
    with _LOCK:
        cls = _CLASSES.get(variant)
        if cls is None:
            cls = _define_emitter_class(mi, dr)
            _CLASSES[variant] = cls
    return cls


def _define_emitter_class(mi: Any, dr: Any) -> type:
    class LaserGridEmitter(mi.Emitter):
        """Collimated Gaussian laser beams of a parametric LPU (the Mitsuba plugin ``vocalgrid_laser_grid``).

        Build it with :func:`build_laser_emitter` (or ``mi.load_dict(laser_emitter_dict(...))``). Plugin
        properties: ``grid_x``, ``grid_y`` (int), ``beam_spacing_rad`` (float, rad), ``centring``
        (``"hle"`` | ``"symmetric"``), ``mirrored`` (bool), ``to_world`` (the LPU pose: LPU frame →
        camera frame, mm, rigid), ``beam_fwhm_mm`` (float, mm), ``beam_divergence_rad`` (float, rad,
        half angle of the 1/e² radius), ``power`` (float, every beam's power), ``neighbourhood`` (int,
        beams summed in a ``2k × 2k`` block around the point) and the usual ``sampling_weight``.
        """

        def __init__(self, props: Any) -> None:
            mi.Emitter.__init__(self, props)
            self.m_flags = mi.EmitterFlags.DeltaPosition
            grid = (
                check_int("grid_x", props.get("grid_x", 0), low=1),
                check_int("grid_y", props.get("grid_y", 0), low=1),
            )
            to_world = np.array(props.get("to_world", mi.ScalarTransform4f()).matrix, dtype=float)
            if np.max(np.abs(to_world[3] - (0.0, 0.0, 0.0, 1.0))) > 1e-9:
                raise ValueError(f"to_world must be an affine rigid transform, got {to_world.tolist()!r}")
            projector = ParametricLaserProjector(
                grid_shape=grid,
                origin_mm=to_world[:3, 3],
                R_cam_from_lpu=to_world[:3, :3],
                beam_spacing_rad=check_number("beam_spacing_rad", props.get("beam_spacing_rad", 0.0)),
                centring=str(props.get("centring", "hle")),
                mirrored=bool(props.get("mirrored", True)),
            )
            fwhm = check_number(
                "beam_fwhm_mm", props.get("beam_fwhm_mm", DEFAULT_BEAM_FWHM_MM), low=0.0, low_open=True
            )
            divergence = check_number("beam_divergence_rad", props.get("beam_divergence_rad", 0.0), low=0.0)
            neighbourhood = check_int("neighbourhood", props.get("neighbourhood", 1), low=0)
            power = check_number("power", props.get("power", 1.0), low=0.0)
            self._grid_shape = grid
            self._neighbourhood = neighbourhood
            self._beam_fwhm_mm = fwhm
            self._beam_divergence_rad = divergence
            self._sigma_mm = dr.opaque(mi.Float, fwhm / FWHM_PER_SIGMA)
            self._half_divergence = dr.opaque(mi.Float, 0.5 * divergence)  # σ grows by θ·s/2
            self._powers_np = np.full(grid[0] * grid[1], power)
            self._powers = self._device_powers(self._powers_np)
            self._install_projector(projector)

        # ---------------------------------------------------------------- state, updated between frames

        def _device_powers(self, powers: np.ndarray) -> Any:
            array = mi.Float(np.ascontiguousarray(powers, dtype=np.float32))
            dr.make_opaque(array)
            return array

        def _install_projector(self, projector: ParametricLaserProjector) -> None:
            self._projector = projector
            origin = projector.origin_mm
            R = projector.R_cam_from_lpu
            self._origin = dr.opaque(mi.Point3f, [float(v) for v in origin])
            # The LPU axes in the camera frame (the columns of R_cam_from_lpu): q_lpu = Rᵀ·(p − origin).
            self._axes = tuple(dr.opaque(mi.Vector3f, [float(v) for v in R[:, k]]) for k in range(3))
            self._alpha = dr.opaque(mi.Float, projector.beam_spacing_rad)
            offset = CENTRINGS[projector.centring]
            # Centring and mirroring change the kernel's structure (constants), not per frame.
            self._centre_index = (float(offset(self._grid_shape[0])), float(offset(self._grid_shape[1])))
            self._mirror_sign = -1.0 if projector.mirrored else 1.0

        @property
        def projector(self) -> ParametricLaserProjector:
            """The beam geometry rendered now (camera frame, mm), e.g. for ground truth."""
            return self._projector

        @property
        def grid_shape(self) -> tuple[int, int]:
            """``(X, Y)`` of the beam grid."""
            return self._grid_shape

        @property
        def beam_fwhm_mm(self) -> float:
            """FWHM of each beam's transverse irradiance at the LPU origin (mm)."""
            return self._beam_fwhm_mm

        @property
        def beam_sigma_mm(self) -> float:
            """Standard deviation of the transverse irradiance at the origin, ``fwhm / 2.3548`` (mm)."""
            return self._beam_fwhm_mm / FWHM_PER_SIGMA

        @property
        def beam_divergence_rad(self) -> float:
            """Half-angle divergence of the beams' 1/e² radius (rad); 0 = perfectly collimated."""
            return self._beam_divergence_rad

        @property
        def neighbourhood(self) -> int:
            """``k``: the ``2k × 2k`` beams around a point are summed (``k = 0``: the nearest beam only)."""
            return self._neighbourhood

        @property
        def beam_powers(self) -> np.ndarray:
            """(N,) float copy of the per-beam powers, flat order ``n = x·Y + y``."""
            return self._powers_np.copy()

        def set_beam_powers(self, beam_powers: Any) -> None:
            """Set every beam's power (takes effect on the next render; no rebuild, no recompilation).

            Parameters
            ----------
            beam_powers : float, (N,) or (X, Y) array
                Radiant power per beam (linear, arbitrary units; the image scales with it), flat order
                ``n = x·Y + y``; finite and ≥ 0. 0 switches a beam off. Draw jitter with an
                ``np.random.Generator`` in the caller.
            """
            powers = _powers_array(beam_powers, self._grid_shape)
            self._powers_np = powers
            self._powers = self._device_powers(powers)

        def set_pose(self, *, origin_mm: Any = None, R_cam_from_lpu: Any = None) -> None:
            """Move the LPU (takes effect on the next render; no rebuild, no recompilation).

            Parameters
            ----------
            origin_mm : (3,) array, optional
                New beam origin, camera frame (mm); unchanged when omitted.
            R_cam_from_lpu : (3, 3) array, optional
                New rotation LPU frame → camera frame (det +1); unchanged when omitted.
            """
            current = self._projector
            self._install_projector(
                ParametricLaserProjector(
                    grid_shape=current.grid_shape,
                    origin_mm=current.origin_mm if origin_mm is None else origin_mm,
                    R_cam_from_lpu=current.R_cam_from_lpu if R_cam_from_lpu is None else R_cam_from_lpu,
                    beam_spacing_rad=current.beam_spacing_rad,
                    centring=current.centring,
                    mirrored=current.mirrored,
                )
            )

        def set_projector(self, projector: ParametricLaserProjector) -> None:
            """Replace the whole beam geometry by ``projector`` (same grid shape; powers are kept).

            Changing ``centring`` or ``mirrored`` recompiles the kernel once; pose and spacing do not.
            """
            projector = _require_parametric(projector)
            if tuple(projector.grid_shape) != self._grid_shape:
                raise ValueError(
                    f"projector.grid_shape {projector.grid_shape} differs from the emitter's "
                    f"{self._grid_shape}; build a new emitter for another grid"
                )
            self._install_projector(projector)

        # ---------------------------------------------------------------- Mitsuba interface (traced)

        def _irradiance(self, p: Any, active: Any) -> tuple[Any, Any, Any]:
            """Beam irradiance at points ``p`` (perpendicular to the beams), the offset ``p − origin``, and
            its length. Dr.Jit operations only: this is traced into the kernel."""
            v = p - self._origin
            ex, ey, ez = self._axes
            qx, qy, qz = dr.dot(v, ex), dr.dot(v, ey), dr.dot(v, ez)  # LPU frame
            sign = self._mirror_sign
            alpha = self._alpha
            cx, cy = self._centre_index
            n_x, n_y = self._grid_shape
            front = active & (qz > 0.0)
            # tan(i·α) = σ·q/q_z  ⇒  index = atan2(σ·q, q_z)/α + centre (continuous)
            index_x = dr.atan2(sign * qx, qz) / alpha + cx
            index_y = dr.atan2(sign * qy, qz) / alpha + cy
            sigma0_sq = dr.square(self._sigma_mm)
            use_divergence = self._beam_divergence_rad > 0.0
            irradiance = mi.Float(0.0)
            k = self._neighbourhood
            if k == 0:  # the nearest beam only
                base_x, base_y, offsets = dr.round(index_x), dr.round(index_y), range(1)
            else:  # the k nearest beams on either side, per axis: a 2k × 2k block
                base_x, base_y, offsets = dr.floor(index_x), dr.floor(index_y), range(1 - k, k + 1)
            for dx in offsets:
                for dy in offsets:
                    gx = base_x + dx
                    gy = base_y + dy
                    valid = front & (gx >= 0.0) & (gx <= n_x - 1.0) & (gy >= 0.0) & (gy <= n_y - 1.0)
                    tx = sign * dr.tan((gx - cx) * alpha)
                    ty = sign * dr.tan((gy - cy) * alpha)
                    inv_len = dr.rsqrt(tx * tx + ty * ty + 1.0)
                    ux, uy, uz = tx * inv_len, ty * inv_len, inv_len  # unit beam direction, LPU frame
                    # r = |q × u| (no cancellation, unlike |q|² − (q·u)²).
                    r_sq = (
                        dr.square(qy * uz - qz * uy)
                        + dr.square(qz * ux - qx * uz)
                        + dr.square(qx * uy - qy * ux)
                    )
                    if use_divergence:
                        along = qx * ux + qy * uy + qz * uz
                        sigma_sq = sigma0_sq + dr.square(self._half_divergence * along)
                    else:
                        sigma_sq = sigma0_sq
                    index = mi.UInt32(dr.select(valid, gx, 0.0)) * n_y + mi.UInt32(dr.select(valid, gy, 0.0))
                    power = dr.gather(mi.Float, self._powers, index, valid)
                    profile = dr.exp(-0.5 * r_sq / sigma_sq) / (2.0 * math.pi * sigma_sq)
                    irradiance += dr.select(valid, power * profile, 0.0)
            return irradiance, v, dr.norm(v)

        def sample_direction(self, it: Any, sample: Any, active: Any = True) -> tuple[Any, Any]:
            irradiance, v, dist = self._irradiance(it.p, active)
            ds = dr.zeros(mi.DirectionSample3f)
            ds.p = it.p - v  # the origin, at the width of the query
            ds.n = mi.Normal3f(0.0)
            ds.uv = mi.Point2f(0.0)
            ds.time = it.time
            ds.pdf = mi.Float(1.0)
            ds.delta = mi.Bool(True)
            ds.emitter = mi.EmitterPtr(self)
            ds.dist = dist
            ds.d = -v / dist
            weight = dr.select(active & (dist > 0.0), irradiance, 0.0)
            return ds, mi.Spectrum(weight)

        def pdf_direction(self, it: Any, ds: Any, active: Any = True) -> Any:
            return mi.Float(0.0)

        def eval(self, si: Any, active: Any = True) -> Any:
            return mi.Spectrum(0.0)

        def sample_position(self, time: Any, sample: Any, active: Any = True) -> tuple[Any, Any]:
            ps = dr.zeros(mi.PositionSample3f)
            ps.p = mi.Point3f(self._origin)
            ps.n = mi.Normal3f(0.0)
            ps.uv = mi.Point2f(0.0)
            ps.time = time
            ps.pdf = mi.Float(1.0)
            ps.delta = mi.Bool(True)
            return ps, mi.Float(1.0)

        def sample_ray(self, time: Any, sample1: Any, sample2: Any, sample3: Any, active: Any = True) -> Any:
            raise NotImplementedError(
                f"{PLUGIN_NAME}: light tracing (sample_ray, e.g. the 'ptracer' integrator) is not supported; "
                "render the laser with 'direct' or 'path'"
            )

        def bbox(self) -> Any:
            return mi.ScalarBoundingBox3f(mi.ScalarPoint3f([float(v) for v in self._projector.origin_mm]))

        def to_string(self) -> str:
            p = self._projector
            return (
                f"LaserGridEmitter[grid_shape={p.grid_shape}, origin_mm={p.origin_mm.tolist()}, "
                f"beam_spacing_rad={p.beam_spacing_rad}, centring={p.centring!r}, mirrored={p.mirrored}, "
                f"beam_fwhm_mm={self._beam_fwhm_mm}, beam_divergence_rad={self._beam_divergence_rad}, "
                f"neighbourhood={self._neighbourhood}]"
            )

    LaserGridEmitter.__module__ = __name__
    LaserGridEmitter.__qualname__ = "LaserGridEmitter"
    return LaserGridEmitter


def register_laser_plugin() -> str:
    """Register the emitter plugin with Mitsuba for the current variant (once per process and variant).

    Idempotent and thread-safe; :func:`laser_emitter_dict` and :func:`build_laser_emitter` call it.
    Mitsuba's plugin registry is process-wide, so this module remembers (privately) which variants it has
    registered; nothing happens at import time.

    Returns
    -------
    str
        The plugin name, :data:`PLUGIN_NAME`.
    """
    mi = import_mitsuba()
    dr = import_drjit()
    cls = _emitter_class(mi, dr)
    variant = mi.variant()
    with _LOCK:
        if variant not in _REGISTERED:
            mi.register_emitter(PLUGIN_NAME, lambda props: cls(props))
            _REGISTERED.add(variant)
    return PLUGIN_NAME


def is_laser_emitter(obj: Any) -> bool:
    """Whether ``obj`` is a laser-grid emitter of this module (any variant)."""
    return any(isinstance(obj, cls) for cls in list(_CLASSES.values()))


# ------------------------------------------------------------------------------------------ building


def laser_emitter_dict(
    projector: ParametricLaserProjector,
    *,
    beam_fwhm_mm: float = DEFAULT_BEAM_FWHM_MM,
    beam_divergence_rad: float = 0.0,
    power: float = 1.0,
    neighbourhood: int = 1,
    sampling_weight: float = 1.0,
) -> dict[str, Any]:
    """A ``mi.load_dict`` entry for the laser-grid emitter of ``projector`` (registers the plugin).

    Every beam gets the same ``power``; per-beam powers cannot travel through a plugin dict, so set them on
    the loaded object with ``set_beam_powers`` (or use :func:`build_laser_emitter`).

    Parameters
    ----------
    projector : ParametricLaserProjector
        The LPU (camera frame, mm). A :class:`~vocalgrid.toolkit.geometry.BeamLineLaserProjector` is
        refused with a ``ValueError`` (no analytic nearest-beam lookup for free beam lines).
    beam_fwhm_mm : float
        Full width at half maximum of each beam's transverse irradiance profile (mm, > 0); constant
        along the beam unless ``beam_divergence_rad > 0``. ``σ = beam_fwhm_mm / 2.3548``; the 1/e²
        diameter is ``1.699 · beam_fwhm_mm``.
    beam_divergence_rad : float
        Half-angle divergence of the 1/e² beam radius (rad, ≥ 0): ``w(s) = √(w_0² + (θ s)²)`` at a
        distance ``s`` (mm) from the LPU origin. 0 = perfectly collimated.
    power : float
        Radiant power of every beam (linear, arbitrary units; ≥ 0).
    neighbourhood : int
        ``k ≥ 0``: sum the ``2k × 2k`` beams around the point (the ``k`` nearest on either side per axis).
        0 evaluates the nearest beam only (its Gaussian is cut at the midlines between beams); 1 (default,
        the 2 × 2 nearest) is exact to ≈ 1e-5 of the peak while the beams are narrower than about half
        their spacing (the next beam is then ≥ 1 spacing ≥ 5 σ away).
    sampling_weight : float
        Mitsuba's emitter sampling weight (0 = off in passes that sample emitters).

    Returns
    -------
    dict
        ``{"type": "vocalgrid_laser_grid", "grid_x", "grid_y", "beam_spacing_rad", "centring", "mirrored",
        "to_world", "beam_fwhm_mm", "beam_divergence_rad", "power", "neighbourhood", "sampling_weight"}``.
    """
    projector = _require_parametric(projector)
    mi = import_mitsuba()
    name = register_laser_plugin()
    return {
        "type": name,
        "grid_x": int(projector.grid_shape[0]),
        "grid_y": int(projector.grid_shape[1]),
        "beam_spacing_rad": float(projector.beam_spacing_rad),
        "centring": str(projector.centring),
        "mirrored": bool(projector.mirrored),
        "to_world": _pose_transform(mi, projector.origin_mm, projector.R_cam_from_lpu),
        "beam_fwhm_mm": check_number("beam_fwhm_mm", beam_fwhm_mm, low=0.0, low_open=True),
        "beam_divergence_rad": check_number("beam_divergence_rad", beam_divergence_rad, low=0.0),
        "power": check_number("power", power, low=0.0),
        "neighbourhood": check_int("neighbourhood", neighbourhood, low=0),
        "sampling_weight": check_number("sampling_weight", sampling_weight, low=0.0),
    }


def build_laser_emitter(
    projector: ParametricLaserProjector,
    *,
    beam_fwhm_mm: float = DEFAULT_BEAM_FWHM_MM,
    beam_powers: Any = 1.0,
    beam_divergence_rad: float = 0.0,
    neighbourhood: int = 1,
    sampling_weight: float = 1.0,
) -> Any:
    """The laser-grid emitter of ``projector`` as a Mitsuba object, ready to put into a scene dict.

    Use it as a value in the scene dict (``{"type": "scene", "laser": emitter, ...}``); the key becomes
    its id, so ``mi.traverse(scene)`` lists ``"laser.sampling_weight"``. Keep the returned object to
    update it between frames (:meth:`set_beam_powers`, :meth:`set_pose`); ``scene.emitters()`` returns the
    same object.

    Parameters
    ----------
    projector : ParametricLaserProjector
        The LPU (camera frame, mm).
    beam_fwhm_mm : float
        FWHM of the transverse irradiance profile (mm); see :func:`laser_emitter_dict`.
    beam_powers : float, (N,) or (X, Y) array
        Power per beam, flat order ``n = x·Y + y`` (linear, arbitrary units, ≥ 0); a scalar for all.
    beam_divergence_rad : float
        Half-angle divergence of the 1/e² radius (rad); 0 = collimated.
    neighbourhood : int
        Beams summed around the point, a ``2k × 2k`` block; see :func:`laser_emitter_dict`.
    sampling_weight : float
        Mitsuba's emitter sampling weight.

    Returns
    -------
    LaserGridEmitter
        A ``mi.Emitter`` subclass instance (for the current variant).

    Raises
    ------
    ValueError
        For a non-parametric projector or bad options (the message names the parameter).
    """
    projector = _require_parametric(projector)
    powers = _powers_array(beam_powers, projector.grid_shape)
    mi = import_mitsuba()
    emitter = mi.load_dict(
        laser_emitter_dict(
            projector,
            beam_fwhm_mm=beam_fwhm_mm,
            beam_divergence_rad=beam_divergence_rad,
            neighbourhood=neighbourhood,
            sampling_weight=sampling_weight,
        )
    )
    emitter.set_beam_powers(powers)
    return emitter


# ------------------------------------------------------------------------------------------ rendering


def laser_integrator() -> Any:
    """The laser pass's integrator: ``direct`` with one emitter sample and no BSDF sample.

    The laser is a delta light, so BSDF sampling can never reach it; skipping it halves the rays and
    makes the laser image noise-free (deterministic up to the pixel sample positions).
    """
    mi = import_mitsuba()
    return mi.load_dict({"type": "direct", "emitter_samples": 1, "bsdf_samples": 0})


def render_laser_image(
    scene: Any,
    rays: RayCamera,
    *,
    seed: int = 0,
    integrator: Any = None,
    params: Any = None,
) -> np.ndarray:
    """Render the laser-only image of ``scene``: only its laser-grid emitters active, ``direct`` lighting.

    Every laser-grid emitter's ``sampling_weight`` is set to 1 and every other emitter's to 0 for the
    render, then all are restored (≈ 1 ms, no BVH rebuild). Emission seen directly by camera rays (area
    lights, environment maps) is not switched off; a laser pass scene normally has none.

    Parameters
    ----------
    scene : mitsuba.Scene
        Built in the OpenCV camera frame (mm), containing at least one laser-grid emitter.
    rays : RayCamera
        The camera rays (distortion, window, spp).
    seed : int
        Sampler seed (the default integrator uses no random numbers, so the image does not depend on it).
    integrator : mitsuba.SamplingIntegrator, optional
        Default :func:`laser_integrator`. A ``path`` integrator adds laser inter-reflections.
    params : mitsuba.SceneParameters, optional
        ``mi.traverse(scene)``, if the caller keeps one (saves traversing the scene on every call).

    Returns
    -------
    (h, w) float32 array
        Mean radiance per pixel of the window, ``img[row, col]`` (linear, arbitrary units).

    Raises
    ------
    ValueError
        If the scene has no laser-grid emitter.
    """
    mi = import_mitsuba()
    if params is None:
        params = mi.traverse(scene)
    weights: dict[str, float] = {}
    found_laser = False
    for key in params.keys():
        if not key.endswith(".sampling_weight"):
            continue
        node = params.properties[key][2]
        is_laser = is_laser_emitter(node)
        found_laser |= is_laser
        weights[key] = 1.0 if is_laser else 0.0
    if not found_laser:
        raise ValueError("scene has no laser-grid emitter (build one with build_laser_emitter)")
    previous = {key: float(params[key]) for key in weights}
    changed = [key for key, value in weights.items() if previous[key] != value]
    for key in changed:
        params[key] = weights[key]
    if changed:
        params.update()
    try:
        return rays.render(scene, integrator if integrator is not None else laser_integrator(), seed=seed)
    finally:
        for key in changed:
            params[key] = previous[key]
        if changed:
            params.update()
