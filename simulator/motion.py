"""Kinematic vocal-fold motion (Titze-style, extended to 3-D) that moves the dense fold meshes of
:mod:`vocalgrid.simulator.anatomy`.

The moved dense surface is the simulator's ground truth (not a B-spline: the reconstruction's BM5 model
must not be the truth it is scored against).

Model
-----
Each fold vertex sits at profile arclength ``s`` and A–P position ``y`` (larynx frame, see
:mod:`vocalgrid.simulator.anatomy`). Its wave coordinate ``w`` is the arclength along the profile from
the inferior margin ``D`` (``entrance_tangent``) up the medial surface to the superior margin ``B``
(``superior_medial``, at ``w = w_B``) and on laterally over the superior surface; ``w < 0`` below ``D``.
With ``θ(t)`` the fold's vibration phase and ``a(t)`` its amplitude factor (shimmer × onset ramp):

- lateral displacement (away from the midline)
  ``ξ = ξm · a(t) · W(w) · sin(πy/L) · sin(θ(t) − φ(w))``,
- vertical displacement (up)
  ``ζ = ζm · a(t) · W(w) · sin(πy/L) · sin(θ(t) − φ(w) − φv)``,

with the mucosal-wave phase ``φ(w) = Δφ · w / w_B`` (``Δφ`` = ``mucosal_phase_lag_rad``: the superior
margin lags the inferior one by exactly ``Δφ``; equivalent wave speed ``c = 2π·F0·w_B/Δφ``) and a weight
``W`` that is 1 on the medial surface (``0 ≤ w ≤ w_B``) and falls to 0 with a raised cosine over
``superior_taper_mm`` laterally across the superior surface and over ``inferior_taper_mm`` below ``D``.
The orbits are ellipses; the vertical motion lags the lateral one by ``φv`` (``vertical_phase_lag_rad``).

The lateral distance of a vertex from the midline, ``g(y) + x_p + ξ``, is clamped at
``contact_margin_mm`` (≥ 0): no fold crosses the plane ``x = 0``; the clamped vertices are reported as
in contact.

Phase and amplitude per fold: ``θ(t) = 2π·n(t) − phase_lag_rad`` where ``n(t)`` counts cycles. Without
jitter, ``n(t) = F0·t``. With jitter, cycle ``k`` lasts ``(1 + j·ε_k)/F0`` and ``n`` is linear within a
cycle; with shimmer, the amplitude factor at the start of cycle ``k`` is ``1 + σ·η_k``, linear in ``n``
between cycle starts. ``ε_k``, ``η_k`` are standard normal (clipped to ±3), drawn once from the
``np.random.Generator`` passed in and shared by both folds (the folds stay synchronous when their F0 are
equal). The onset ramp is a raised cosine from 0 to 1 over ``onset_s``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from vocalgrid.toolkit.checks import check_number

from .anatomy import FoldMesh, Larynx

__all__ = ["FoldDisplacement", "FoldDrive", "FoldMotion", "FoldState", "KinematicModel", "MotionParams"]

#: Normal draws for jitter and shimmer are clipped to this many standard deviations.
_CLIP_SIGMA = 3.0
#: Frames processed at once by the glottal-width helpers (bounds their memory).
_CHUNK_FRAMES = 64


@dataclass(frozen=True)
class FoldMotion:
    """Vibration parameters of one fold.

    Parameters
    ----------
    f0_hz : float
        Fundamental frequency (Hz), > 0; typically 100–130 (male) or 190–230 (female).
    lateral_amplitude_mm : float
        ``ξm``, peak lateral displacement of the medial surface at mid-length (mm), ≥ 0.
    vertical_amplitude_mm : float
        ``ζm``, peak vertical displacement (mm), ≥ 0; typically 0.5–1.5 (≥ the lateral one in vivo).
    phase_lag_rad : float
        Delay of this fold's vibration (rad); a difference between the folds is a left–right phase asymmetry.
    """

    f0_hz: float = 120.0
    lateral_amplitude_mm: float = 1.0
    vertical_amplitude_mm: float = 0.7
    phase_lag_rad: float = 0.0

    def __post_init__(self) -> None:
        check_number("FoldMotion.f0_hz", self.f0_hz, low=0.0, low_open=True)
        check_number("FoldMotion.lateral_amplitude_mm", self.lateral_amplitude_mm, low=0.0)
        check_number("FoldMotion.vertical_amplitude_mm", self.vertical_amplitude_mm, low=0.0)
        check_number("FoldMotion.phase_lag_rad", self.phase_lag_rad)


@dataclass(frozen=True)
class MotionParams:
    """Parameters of the kinematic model (Hz, mm, rad, s); defaults from the domain digest (male voice).

    Parameters
    ----------
    left, right : FoldMotion
        Per-fold F0, amplitudes and phase (asymmetry = different values).
    mucosal_phase_lag_rad : float
        ``Δφ``, lag of the superior margin behind the inferior margin (rad), in [0, 2π]; default 72°
        (Titze's ``Qp = 0.2``; with F0 = 120 Hz and T = 3 mm a wave speed of ≈1.8 m/s).
    vertical_phase_lag_rad : float
        ``φv``, lag of the vertical behind the lateral displacement (rad); default 75°.
    superior_taper_mm, inferior_taper_mm : float
        Arclength (mm, > 0) over which the motion fades out laterally across the superior surface and
        downwards below the inferior margin.
    jitter_fraction : float
        Relative standard deviation of the cycle period, in [0, 0.2] (healthy voices ≈ 0.005).
    shimmer_fraction : float
        Relative standard deviation of the cycle amplitude, in [0, 0.3] (healthy voices ≈ 0.03).
    onset_s : float
        Duration of the raised-cosine onset ramp (s), ≥ 0; 0 = full amplitude from t = 0.
    contact_margin_mm : float
        Closest a fold may come to the midline (mm), ≥ 0.
    fps : float
        Camera frame rate (Hz) for :meth:`frame_times_s`; F0 must stay below fps / 2.
    """

    left: FoldMotion = field(default_factory=FoldMotion)
    right: FoldMotion = field(default_factory=FoldMotion)
    mucosal_phase_lag_rad: float = 0.4 * math.pi
    vertical_phase_lag_rad: float = math.radians(75.0)
    superior_taper_mm: float = 3.0
    inferior_taper_mm: float = 3.0
    jitter_fraction: float = 0.0
    shimmer_fraction: float = 0.0
    onset_s: float = 0.0
    contact_margin_mm: float = 0.0
    fps: float = 4000.0

    def __post_init__(self) -> None:
        for name in ("left", "right"):
            if not isinstance(getattr(self, name), FoldMotion):
                raise ValueError(
                    f"MotionParams.{name} must be a FoldMotion, got {type(getattr(self, name)).__name__}"
                )
        check_number(
            "MotionParams.mucosal_phase_lag_rad", self.mucosal_phase_lag_rad, low=0.0, high=2 * math.pi
        )
        check_number("MotionParams.vertical_phase_lag_rad", self.vertical_phase_lag_rad)
        check_number("MotionParams.superior_taper_mm", self.superior_taper_mm, low=0.0, low_open=True)
        check_number("MotionParams.inferior_taper_mm", self.inferior_taper_mm, low=0.0, low_open=True)
        check_number("MotionParams.jitter_fraction", self.jitter_fraction, low=0.0, high=0.2)
        check_number("MotionParams.shimmer_fraction", self.shimmer_fraction, low=0.0, high=0.3)
        check_number("MotionParams.onset_s", self.onset_s, low=0.0)
        check_number("MotionParams.contact_margin_mm", self.contact_margin_mm, low=0.0)
        check_number("MotionParams.fps", self.fps, low=0.0, low_open=True)
        for name in ("left", "right"):
            if getattr(self, name).f0_hz >= self.fps / 2:
                raise ValueError(
                    f"MotionParams.{name}.f0_hz = {getattr(self, name).f0_hz!r} Hz must be below fps / 2 = "
                    f"{self.fps / 2:g} Hz"
                )

    @classmethod
    def symmetric(cls, fold: FoldMotion | None = None, **options: float) -> MotionParams:
        """Both folds with the same :class:`FoldMotion` (default one if omitted); other fields by keyword."""
        fold = FoldMotion() if fold is None else fold
        return cls(left=fold, right=fold, **options)

    @property
    def needs_rng(self) -> bool:
        """Whether the motion needs random draws (jitter or shimmer > 0)."""
        return self.jitter_fraction > 0 or self.shimmer_fraction > 0

    def frame_times_s(self, n_frames: int) -> np.ndarray:
        """Capture times ``k / fps`` (s) of frames ``k = 0 … n_frames − 1``, shape (n_frames,)."""
        if not isinstance(n_frames, (int, np.integer)) or n_frames < 0:
            raise ValueError(f"n_frames must be an integer ≥ 0, got {n_frames!r}")
        return np.arange(n_frames) / self.fps

    def fold(self, kind: str) -> FoldMotion:
        """The :class:`FoldMotion` of ``kind`` (``"left_fold"`` or ``"right_fold"``)."""
        if kind not in ("left_fold", "right_fold"):
            raise ValueError(f"kind must be 'left_fold' or 'right_fold', got {kind!r}")
        return self.left if kind == "left_fold" else self.right


@dataclass(frozen=True, eq=False)
class FoldDrive:
    """The realised phase and amplitude of one fold over time (jitter and shimmer drawn once).

    Parameters
    ----------
    motion : FoldMotion
        The fold's parameters.
    onset_s : float
        Onset-ramp duration (s).
    cycle_start_s : ndarray of shape (K + 1,) or None
        Start time of cycles ``0 … K`` (s), ``cycle_start_s[0] = 0``; ``None`` = exactly periodic at F0
        for all ``t ≥ 0``.
    cycle_amplitude : ndarray of shape (K + 1,) or None
        Amplitude factor at each cycle start; ``None`` = 1 throughout.
    """

    motion: FoldMotion
    onset_s: float
    cycle_start_s: np.ndarray | None = None
    cycle_amplitude: np.ndarray | None = None

    @property
    def duration_s(self) -> float:
        """Last time (s) the drive is defined for (infinite without jitter and shimmer)."""
        return math.inf if self.cycle_start_s is None else float(self.cycle_start_s[-1])

    def _times(self, t_s: np.ndarray | float) -> np.ndarray:
        t = np.asarray(t_s, dtype=float)
        if not np.all(np.isfinite(t)) or np.any(t < 0) or np.any(t > self.duration_s):
            raise ValueError(f"t_s must lie in [0, {self.duration_s:g}] s (the realised duration)")
        return t

    def cycles(self, t_s: np.ndarray | float) -> np.ndarray:
        """Continuous cycle count ``n(t)`` (dimensionless), same shape as ``t_s`` (s)."""
        t = self._times(t_s)
        if self.cycle_start_s is None:
            return self.motion.f0_hz * t
        return np.interp(t, self.cycle_start_s, np.arange(len(self.cycle_start_s), dtype=float))

    def phase_rad(self, t_s: np.ndarray | float) -> np.ndarray:
        """Vibration phase ``θ(t) = 2π·n(t) − phase_lag_rad`` (rad), same shape as ``t_s``."""
        return 2 * math.pi * self.cycles(t_s) - self.motion.phase_lag_rad

    def amplitude_factor(self, t_s: np.ndarray | float) -> np.ndarray:
        """Shimmer × onset ramp (dimensionless, ≥ 0), same shape as ``t_s``."""
        t = self._times(t_s)
        factor = np.ones_like(t)
        if self.cycle_amplitude is not None:
            n = self.cycles(t)
            factor = np.interp(n, np.arange(len(self.cycle_amplitude), dtype=float), self.cycle_amplitude)
        if self.onset_s > 0:
            ramp = 0.5 * (1 - np.cos(math.pi * np.clip(t / self.onset_s, 0.0, 1.0)))
            factor = factor * ramp
        return factor


def _realise_drives(params: MotionParams, duration_s: float | None, rng: np.random.Generator | None):
    """Draw the jitter/shimmer sequences (shared by both folds) and build the two :class:`FoldDrive`."""
    if not params.needs_rng:
        return tuple(FoldDrive(params.fold(kind), params.onset_s) for kind in ("left_fold", "right_fold"))
    if not isinstance(rng, np.random.Generator):
        raise ValueError(
            "rng must be a numpy.random.Generator when jitter_fraction or shimmer_fraction > 0, "
            f"got {type(rng).__name__}"
        )
    if duration_s is None or not (math.isfinite(duration_s) and duration_s > 0):
        raise ValueError(
            f"duration_s must be a finite number > 0 when jitter or shimmer is on, got {duration_s!r}"
        )
    fastest = max(params.left.f0_hz, params.right.f0_hz)
    shortest = 1 - _CLIP_SIGMA * params.jitter_fraction  # ≥ 0.4 by validation
    n_cycles = math.ceil(duration_s * fastest / shortest) + 2
    period_noise = np.clip(rng.standard_normal(n_cycles), -_CLIP_SIGMA, _CLIP_SIGMA)
    amplitude_noise = np.clip(rng.standard_normal(n_cycles + 1), -_CLIP_SIGMA, _CLIP_SIGMA)
    drives = []
    for kind in ("left_fold", "right_fold"):
        motion = params.fold(kind)
        periods = (1 + params.jitter_fraction * period_noise) / motion.f0_hz
        starts = np.concatenate([[0.0], np.cumsum(periods)])
        amplitude = np.maximum(0.0, 1 + params.shimmer_fraction * amplitude_noise)
        for array in (starts, amplitude):
            array.flags.writeable = False
        drives.append(FoldDrive(motion, params.onset_s, starts, amplitude))
    return tuple(drives)


@dataclass(frozen=True, eq=False)
class FoldDisplacement:
    """Unclamped displacement of each fold vertex (mm); shapes (V,) for a scalar time, (T, V) for T times.

    ``lateral_mm`` is away from the midline (ξ), ``vertical_mm`` upwards (ζ).
    """

    lateral_mm: np.ndarray
    vertical_mm: np.ndarray


@dataclass(frozen=True, eq=False)
class FoldState:
    """A fold at one or more instants.

    Attributes
    ----------
    vertices_mm : ndarray of shape (V, 3) or (T, V, 3)
        Moved vertices, larynx frame, mm (same order and faces as the rest :class:`FoldMesh`).
    contact : ndarray of shape (V,) or (T, V), bool
        Vertices clamped at the midline (``contact_margin_mm`` from ``x = 0``).
    """

    vertices_mm: np.ndarray
    contact: np.ndarray


class KinematicModel:
    """The kinematic motion of both folds, with jitter and shimmer realised once.

    Parameters
    ----------
    params : MotionParams, optional
        Model parameters (defaults when omitted).
    duration_s : float, optional
        Span ``[0, duration_s]`` to realise jitter and shimmer for; required when either is on, ignored
        otherwise (the motion is then defined for all ``t ≥ 0``).
    rng : numpy.random.Generator, optional
        Source of the jitter and shimmer draws; required when either is on. Same generator state →
        same motion.

    Examples
    --------
    >>> from vocalgrid.simulator.anatomy import build_larynx
    >>> larynx = build_larynx()
    >>> model = KinematicModel(MotionParams())
    >>> t_s = model.params.frame_times_s(40)
    >>> state = model.deform(larynx.left_fold, t_s)     # vertices_mm (40, V, 3), contact (40, V)
    >>> area_mm2 = model.glottal_area_mm2(larynx, t_s)  # (40,)
    """

    def __init__(
        self,
        params: MotionParams | None = None,
        *,
        duration_s: float | None = None,
        rng: np.random.Generator | None = None,
    ) -> None:
        self.params = MotionParams() if params is None else params
        if not isinstance(self.params, MotionParams):
            raise ValueError(f"params must be a MotionParams, got {type(self.params).__name__}")
        self._drives = dict(zip(("left_fold", "right_fold"), _realise_drives(self.params, duration_s, rng)))

    def drive(self, kind: str) -> FoldDrive:
        """The realised :class:`FoldDrive` of ``kind`` (``"left_fold"`` or ``"right_fold"``)."""
        self.params.fold(kind)  # validates kind
        return self._drives[kind]

    # --- per-vertex geometry of the wave ---------------------------------------------------------------

    def wave_weight_and_phase(self, fold: FoldMesh) -> tuple[np.ndarray, np.ndarray]:
        """Per-vertex amplitude weight ``W(w)·sin(πy/L)`` (in [0, 1]) and mucosal phase ``φ(w)`` (rad).

        Parameters
        ----------
        fold : FoldMesh
            The rest fold.

        Returns
        -------
        weight, phase_rad : ndarray of shape (V,)
            Zero weight (and phase) for the cap centres.
        """
        marks = fold.profile.landmarks()
        s = fold.profile_s_mm
        on_profile = np.isfinite(s)
        w = np.where(on_profile, marks.entrance_tangent.s_mm - np.where(on_profile, s, 0.0), 0.0)
        w_superior = marks.entrance_tangent.s_mm - marks.superior_medial.s_mm
        above = np.clip((w - w_superior) / self.params.superior_taper_mm, 0.0, 1.0)
        below = np.clip(-w / self.params.inferior_taper_mm, 0.0, 1.0)
        taper = 0.5 * (1 + np.cos(math.pi * np.maximum(above, below)))
        envelope = np.sin(math.pi * np.clip(fold.ap_y_mm / fold.length_mm, 0.0, 1.0))
        weight = np.where(on_profile, taper * envelope, 0.0)
        phase = np.where(on_profile, self.params.mucosal_phase_lag_rad * w / w_superior, 0.0)
        return weight, phase

    # --- motion --------------------------------------------------------------------------------------

    def displacement_mm(self, fold: FoldMesh, t_s: np.ndarray | float) -> FoldDisplacement:
        """Unclamped lateral (ξ) and vertical (ζ) displacement of every vertex of ``fold`` at ``t_s``.

        Parameters
        ----------
        fold : FoldMesh
            The rest fold (left or right; its ``kind`` selects the drive).
        t_s : float or ndarray of shape (T,)
            Times (s), ≥ 0 and within the realised duration.

        Returns
        -------
        FoldDisplacement
            Arrays of shape (V,) for a scalar ``t_s``, (T, V) otherwise (mm).
        """
        times = self._check_times(t_s)
        lateral = self._component_mm(fold, times, "lateral")
        vertical = self._component_mm(fold, times, "vertical")
        if times.ndim == 0:
            lateral, vertical = lateral[0], vertical[0]
        return FoldDisplacement(lateral_mm=lateral, vertical_mm=vertical)

    @staticmethod
    def _check_times(t_s: np.ndarray | float) -> np.ndarray:
        times = np.asarray(t_s, dtype=float)
        if times.ndim > 1:
            raise ValueError(f"t_s must be a scalar or a 1-D array, got shape {times.shape}")
        return times

    def _component_mm(self, fold: FoldMesh, times: np.ndarray, which: str) -> np.ndarray:
        """One displacement component, shape (T, V):
        ``amplitude · a(t) · weight · sin(θ(t) − φ − offset)``."""
        drive = self.drive(fold.kind)
        weight, phase = self.wave_weight_and_phase(fold)
        if which == "vertical":
            phase = phase + self.params.vertical_phase_lag_rad
            peak_mm = drive.motion.vertical_amplitude_mm
        else:
            peak_mm = drive.motion.lateral_amplitude_mm
        theta = np.atleast_1d(drive.phase_rad(times))[:, None]
        scale = peak_mm * np.atleast_1d(drive.amplitude_factor(times))[:, None]
        # sin(θ − φ) = sin θ cos φ − cos θ sin φ: outer products over (time, vertex).
        return scale * (np.sin(theta) * (weight * np.cos(phase)) - np.cos(theta) * (weight * np.sin(phase)))

    def deform(self, fold: FoldMesh, t_s: np.ndarray | float) -> FoldState:
        """Move the rest ``fold`` to time(s) ``t_s`` with midline contact clamping.

        Parameters
        ----------
        fold : FoldMesh
            The rest fold.
        t_s : float or ndarray of shape (T,)
            Times (s).

        Returns
        -------
        FoldState
            ``vertices_mm`` (V, 3) or (T, V, 3) in the larynx frame and the ``contact`` mask (V,) or (T, V).
        """
        shift = self.displacement_mm(fold, t_s)
        lateral, contact = self._clamp(fold.side * fold.vertices_mm[:, 0] + shift.lateral_mm)
        vertices = np.broadcast_to(fold.vertices_mm, lateral.shape + (3,)).copy()
        vertices[..., 0] = fold.side * lateral
        vertices[..., 2] += shift.vertical_mm
        return FoldState(vertices_mm=vertices, contact=contact)

    def _clamp(self, distance_mm: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Distances from the midline clamped at the contact margin, and the mask of clamped ones."""
        margin = self.params.contact_margin_mm
        return np.maximum(distance_mm, margin), distance_mm < margin

    # --- glottis -------------------------------------------------------------------------------------

    def glottal_width_mm(self, larynx: Larynx, t_s: np.ndarray | float) -> np.ndarray:
        """Glottal width seen from above at each A–P row of the folds (mm).

        The width at row ``y`` is the sum over both folds of the smallest clamped distance from the
        midline of any profile point in that row, i.e. the gap an orthographic view along −z sees.

        Parameters
        ----------
        larynx : Larynx
            The rest larynx (both folds must share their rows, as :func:`build_larynx` makes them).
        t_s : float or ndarray of shape (T,)
            Times (s).

        Returns
        -------
        ndarray of shape (n_ap,) or (T, n_ap)
            Width in mm at the rows ``larynx.left_fold.ap_rows_mm``; ≥ 2·``contact_margin_mm``.
        """
        times = self._check_times(t_s)
        flat = np.atleast_1d(times)
        left, right = larynx.left_fold, larynx.right_fold
        if left.ring_shape != right.ring_shape or not np.array_equal(left.ap_rows_mm, right.ap_rows_mm):
            raise ValueError("larynx folds must share their A–P rows")
        width = np.zeros((len(flat), left.ring_shape[0]))
        for start in range(0, len(flat), _CHUNK_FRAMES):
            chunk = flat[start : start + _CHUNK_FRAMES]
            for fold in (left, right):
                if fold.row_index is not None:  # an unstructured (user) fold: the nearest point per row
                    rows = np.asarray(fold.row_index)
                    on_row = rows >= 0
                    shift = self._component_mm(fold, chunk, "lateral")[:, on_row]
                    distance, _ = self._clamp(fold.side * fold.vertices_mm[on_row, 0] + shift)
                    per_row = np.full((len(chunk), fold.ring_shape[0]), np.inf)
                    np.minimum.at(per_row, (slice(None), rows[on_row]), distance)
                    width[start : start + len(chunk)] += np.where(np.isfinite(per_row), per_row, 0.0)
                    continue
                shift = self._component_mm(fold, chunk, "lateral")[:, : fold.ring_count]
                distance, _ = self._clamp(fold.side * fold.vertices_mm[: fold.ring_count, 0] + shift)
                width[start : start + len(chunk)] += distance.reshape(len(chunk), *fold.ring_shape).min(
                    axis=2
                )
        return width[0] if times.ndim == 0 else width

    def glottal_area_mm2(self, larynx: Larynx, t_s: np.ndarray | float) -> np.ndarray:
        """Glottal area seen from above (mm²): the trapezoidal integral of :meth:`glottal_width_mm` over y.

        Returns
        -------
        float ndarray of shape () or (T,)
        """
        width = self.glottal_width_mm(larynx, t_s)
        y = larynx.left_fold.ap_rows_mm
        return np.sum(0.5 * (width[..., 1:] + width[..., :-1]) * np.diff(y), axis=-1)
