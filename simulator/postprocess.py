"""Post-processing of the two rendered passes into the 8-bit frame a high-speed endoscopic camera records.

The renderer produces two linear float images per frame (``img[row, col]``, shape ``(H, W)``, in the
renderer's radiance units): the **tissue** pass (endoscope light only) and the **laser** pass (laser dots
only). Rendering is linear, so the frame is built from their sum after the laser-only effects:

1. laser appearance (:class:`LaserLookParams`, laser image only)

   - **speckle** (:func:`apply_speckle`): the coherent light reflected at the surface is multiplied by a
     speckle field ``S`` (mean 1, contrast ``C``). Speckle forms at the sensor, so the field is fixed to
     the pixel grid and never moves with the dots; :class:`SpeckleBank` supplies a fresh-looking field
     per frame (precomputed fields, random circular shifts and flips);
   - **sub-surface halo** (:func:`apply_halo`): a fraction ``h`` of each dot's power re-emerges as a
     smooth Gaussian glow of standard deviation ``halo_radius_px`` around it. The halo light has a large
     path-length spread, so it is left without speckle::

         laser_look = (1 - h) · laser · (1 + C·(S - 1))  +  h · GaussianBlur(laser, halo_radius_px)

     Both operations conserve the dot's power on average and are symmetric, so the **intensity centroid
     of an isolated dot is unchanged** (the ground-truth dot positions stay comparable with the rendered
     centroids).

2. optics (:class:`FieldOfView`): the endoscope's circular image field with a soft edge and an optional
   radial vignetting (:func:`field_of_view_weight`); outside the circle the sensor sees no light.
3. sensor (:class:`SensorParams`): radiance → mean photo-electrons (:func:`expose`, optional blooming of
   the charge above full well, :func:`apply_blooming`), Poisson–Gaussian noise and the conversion to
   digital numbers (:func:`sensor_noise`), rounding and clipping to the bit depth (:func:`quantize`).

:func:`compose_frame` runs the whole chain. Every random number comes from the ``np.random.Generator``
passed in, so the same inputs and the same generator state give identical bytes.

Conventions: pixels ``uv_px = (u, v) = (column, row)``, (0, 0) is the centre of the top-left pixel;
images are ``img[row, col]``. The noise model in digital numbers (DN) is the photon-transfer relation

    var(DN) = K · (mean(DN) − black_level_dn) + (K · read_noise_e)²,    K = gain_dn_per_e,

(plus 1/12 DN² from the rounding) for pixels below saturation.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import cv2
import numpy as np
from vocalgrid.toolkit.checks import as_generator, check_int, check_number

__all__ = [
    "FieldOfView",
    "SensorParams",
    "LaserLookParams",
    "SpeckleBank",
    "speckle_field",
    "apply_speckle",
    "apply_halo",
    "soften_tissue",
    "field_of_view_weight",
    "field_of_view_mask",
    "apply_field_of_view",
    "inside_field_of_view",
    "expose",
    "apply_blooming",
    "sensor_noise",
    "quantize",
    "apply_dot_streaks",
    "compose_frame",
]

#: ``|2 J1(x) / x|² = 1/2`` at this ``x``: the half-maximum of the intensity autocovariance of speckle
#: from a uniform circular pupil. With pupil radius ``ρ`` (cycles/px) the autocovariance is
#: ``|2 J1(2πρr) / (2πρr)|²``, so its full width at half maximum is ``2 · x / (2πρ)``.
_AIRY_SQUARED_HALF_X = 1.6163399
#: Finest representable speckle: the pupil radius must stay below the Nyquist frequency (0.5 cycles/px).
_MIN_GRAIN_PX = 1.05


# --------------------------------------------------------------------------------------------------
# validation helpers
# --------------------------------------------------------------------------------------------------


def _check_shape(shape: object, name: str = "shape") -> tuple[int, int]:
    """``(H, W)`` as two positive ints, or ``ValueError``."""
    try:
        height, width = (int(s) for s in shape)  # type: ignore[union-attr]
    except (TypeError, ValueError) as error:
        raise ValueError(f"{name} must be (H, W), got {shape!r}") from error
    if height < 1 or width < 1 or (height, width) != tuple(shape):  # type: ignore[arg-type]
        raise ValueError(f"{name} must be two positive integers (H, W), got {shape!r}")
    return height, width


def _as_image(image: object, name: str) -> np.ndarray:
    """A 2-D float32 array (no copy when it already is one), or ``ValueError``."""
    array = np.asarray(image, dtype=np.float32)
    if array.ndim != 2 or array.size == 0:
        raise ValueError(f"{name} must be a non-empty 2-D image img[row, col], got shape {array.shape}")
    return array


# --------------------------------------------------------------------------------------------------
# parameters
# --------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class FieldOfView:
    """The endoscope's circular image field on the sensor (pixels), with a soft edge and vignetting.

    The relative optical transmission (:func:`field_of_view_weight`) at radius ``r`` (px) from the centre is
    a raised-cosine edge centred on ``R`` — 1 for ``r ≤ R − w/2``, exactly ½ at ``r = R``, 0 for
    ``r ≥ R + w/2`` (``w`` = ``edge_width_px``) — times the vignetting ``1 − vignetting · (r / R)²``.
    A pixel or dot is *inside* (:func:`field_of_view_mask`, :func:`inside_field_of_view`) when ``r ≤ R``.

    Parameters
    ----------
    centre_uv_px : tuple of float or None
        Circle centre ``(u, v) = (column, row)`` (px; (0, 0) = centre of the top-left pixel).
        ``None`` = the image centre ``((W − 1)/2, (H − 1)/2)``.
    radius_px : float or None
        Circle radius ``R`` (px), > 0. ``None`` = ``radius_fraction · max(H, W)``.
    radius_fraction : float
        Radius as a fraction of the larger image side, used when ``radius_px`` is None; > 0. The default
        0.52 gives R ≈ 266 px on the 256 × 512 camera: the circle is cut by the left and right image
        borders and leaves black corners, as in in-vivo HLE videos.
    edge_width_px : float
        Width ``w`` (px, ≥ 0) of the soft edge; 0 = a hard edge.
    vignetting : float
        Relative light loss at the circle edge, in [0, 1): radial ``1 − vignetting · (r/R)²`` falloff.
    blank_outside : bool
        If True, pixels that receive no light (``r ≥ R + w/2``) read exactly 0 in the final frame (as an
        endoscopy video processor blanks them); otherwise they show the sensor's dark signal (black level
        and read noise).
    """

    centre_uv_px: tuple[float, float] | None = None
    radius_px: float | None = None
    radius_fraction: float = 0.52
    edge_width_px: float = 6.0
    vignetting: float = 0.25
    blank_outside: bool = True

    def __post_init__(self) -> None:
        owner = "FieldOfView"
        if self.centre_uv_px is not None:
            try:
                centre = tuple(float(c) for c in self.centre_uv_px)
            except (TypeError, ValueError) as error:
                raise ValueError(
                    f"{owner}.centre_uv_px must be (u, v) in px, got {self.centre_uv_px!r}"
                ) from error
            if len(centre) != 2 or not all(math.isfinite(c) for c in centre):
                raise ValueError(
                    f"{owner}.centre_uv_px must be two finite numbers (u, v), got {self.centre_uv_px!r}"
                )
            object.__setattr__(self, "centre_uv_px", centre)
        if self.radius_px is not None:
            check_number(f"{owner}.radius_px", self.radius_px, low=0.0, low_open=True)
        check_number(f"{owner}.radius_fraction", self.radius_fraction, low=0.0, low_open=True)
        check_number(f"{owner}.edge_width_px", self.edge_width_px, low=0.0)
        check_number(f"{owner}.vignetting", self.vignetting, low=0.0)
        if self.vignetting >= 1.0:
            raise ValueError(f"{owner}.vignetting must be < 1, got {self.vignetting!r}")
        if not isinstance(self.blank_outside, (bool, np.bool_)):
            raise ValueError(f"{owner}.blank_outside must be a bool, got {self.blank_outside!r}")

    def resolve(self, shape: tuple[int, int]) -> tuple[float, float, float]:
        """``(u_centre_px, v_centre_px, radius_px)`` of the circle for an image of ``shape = (H, W)``."""
        height, width = _check_shape(shape)
        if self.centre_uv_px is None:
            u0, v0 = (width - 1) / 2.0, (height - 1) / 2.0
        else:
            u0, v0 = self.centre_uv_px
        radius = self.radius_px if self.radius_px is not None else self.radius_fraction * max(height, width)
        return float(u0), float(v0), float(radius)


@dataclass(frozen=True)
class SensorParams:
    """A linear high-speed camera sensor behind the endoscope optics (EMVA-1288-style model).

    ``mean electrons = exposure_e_per_unit · radiance · transmission`` (transmission from
    ``field_of_view``); photo-electrons are Poisson distributed, the well holds at most ``full_well_e``,
    read noise is Gaussian, and ``DN = black_level_dn + gain_dn_per_e · electrons``, rounded and clipped
    to ``[0, 2**bit_depth − 1]``.

    The defaults (:meth:`in_vivo`) imitate an in-vivo HLE camera at 4000 fps: a linear value of ≈1.0 in
    the renderer's units reaches full scale (5000 e⁻ → 252 DN), so a renderer should scale the tissue
    pass to ≲ 0.6 and let laser-dot peaks reach ≳ 1 (saturated-ish); noise is ≈ 1 DN in the dark and
    ≈ 2.5 DN at mid-grey.

    Parameters
    ----------
    exposure_e_per_unit : float
        Mean photo-electrons per unit of linear radiance in the rendered images (e⁻), > 0: exposure
        time × aperture × quantum efficiency in one number.
    gain_dn_per_e : float
        Conversion gain ``K`` (DN per electron), > 0.
    full_well_e : float
        Saturation charge (e⁻), > 0; charge above it is lost (or spread, see ``blooming_radius_px``).
    read_noise_e : float
        Standard deviation of the read noise (e⁻ rms), ≥ 0.
    black_level_dn : float
        Dark offset added to every pixel (DN), ≥ 0.
    shot_noise : bool
        Draw photo-electron shot noise (Poisson). False = only read noise.
    poisson_exact_below_e : float
        Pixels whose mean is below this (e⁻) get exact Poisson draws; brighter pixels get the normal
        approximation with the same mean and variance, which is indistinguishable after read noise and
        about 4× faster. ``math.inf`` = exact Poisson everywhere, 0 = the approximation everywhere; ≥ 0.
        Unlit pixels (mean 0) cost nothing; a frame that is dim (< 30 e⁻) almost everywhere takes ≈ 9 ms
        instead of ≈ 2.4 ms with the default.
    bit_depth : int
        Bits per pixel of the output, 1 to 16 (8 → ``uint8``, more → ``uint16``).
    blooming_radius_px : float
        If > 0, charge above the full well spills into the neighbours with a Gaussian of this standard
        deviation (px) before the well is clipped; 0 = no blooming (anti-blooming sensor).
    field_of_view : FieldOfView or None
        The endoscope's circular image field and vignetting; None = the whole sensor is lit uniformly.
    auto_exposure_target : float or None
        Automatic exposure, as endoscopy cameras have: the simulator scales both render passes of a
        sequence by one factor so that the median tissue-pass radiance of the vocal folds in the first frame
        equals this (linear units, > 0), then keeps it locked. None = use the rendered radiance as it is.
    defocus_sigma_px : float
        Slight defocus of the endoscope optics: a Gaussian blur of this standard deviation (px, ≥ 0) of the
        whole image before it reaches the sensor (0 = sharp).
    exposure_fraction : float
        Exposure time as a fraction of the frame period, in [0, 1]: the laser dots are smeared along
        their image motion during the exposure (:func:`apply_dot_streaks`; the simulator takes the motion
        from the true dot positions of the previous frame). 0 = no motion blur.
    veiling_glare : float
        Veiling glare of the endoscope optics, in [0, 1): a fraction ``g`` of the light reaching the sensor
        is spread by a wide Gaussian of σ = ``veiling_glare_px`` — ``(1 − g) · image + g · blur(image)``,
        power-conserving — so that dark parts (an open glottis) are never black. 0 = none.
    veiling_glare_px : float
        Standard deviation (px) of the glare, > 0.
    """

    exposure_e_per_unit: float = 5000.0
    gain_dn_per_e: float = 0.05
    full_well_e: float = 6000.0
    read_noise_e: float = 20.0
    black_level_dn: float = 2.0
    shot_noise: bool = True
    poisson_exact_below_e: float = 30.0
    bit_depth: int = 8
    blooming_radius_px: float = 0.0
    field_of_view: FieldOfView | None = FieldOfView()
    auto_exposure_target: float | None = 0.3
    defocus_sigma_px: float = 0.0
    exposure_fraction: float = 0.0
    veiling_glare: float = 0.0
    veiling_glare_px: float = 25.0

    def __post_init__(self) -> None:
        owner = "SensorParams"
        check_number(f"{owner}.veiling_glare", self.veiling_glare, low=0.0, high=0.99)
        check_number(f"{owner}.veiling_glare_px", self.veiling_glare_px, low=0.0, low_open=True, high=1e3)
        check_number(f"{owner}.defocus_sigma_px", self.defocus_sigma_px, low=0.0, high=50.0)
        check_number(f"{owner}.exposure_fraction", self.exposure_fraction, low=0.0, high=1.0)
        if self.auto_exposure_target is not None:
            check_number(f"{owner}.auto_exposure_target", self.auto_exposure_target, low=0.0, low_open=True)
        check_number(f"{owner}.exposure_e_per_unit", self.exposure_e_per_unit, low=0.0, low_open=True)
        check_number(f"{owner}.gain_dn_per_e", self.gain_dn_per_e, low=0.0, low_open=True)
        check_number(f"{owner}.full_well_e", self.full_well_e, low=0.0, low_open=True)
        check_number(f"{owner}.read_noise_e", self.read_noise_e, low=0.0)
        check_number(f"{owner}.black_level_dn", self.black_level_dn, low=0.0)
        if not isinstance(self.shot_noise, (bool, np.bool_)):
            raise ValueError(f"{owner}.shot_noise must be a bool, got {self.shot_noise!r}")
        check_number(f"{owner}.poisson_exact_below_e", self.poisson_exact_below_e, low=0.0, allow_inf=True)
        check_int(f"{owner}.bit_depth", self.bit_depth, low=1, high=16)
        if self.black_level_dn > self.max_dn:
            raise ValueError(
                f"{owner}.black_level_dn must be ≤ {self.max_dn} (bit_depth), got {self.black_level_dn!r}"
            )
        check_number(f"{owner}.blooming_radius_px", self.blooming_radius_px, low=0.0)
        if self.field_of_view is not None and not isinstance(self.field_of_view, FieldOfView):
            raise ValueError(
                f"{owner}.field_of_view must be a FieldOfView or None, got {self.field_of_view!r}"
            )

    @property
    def max_dn(self) -> int:
        """Largest digital number, ``2**bit_depth − 1`` (255 for 8 bits)."""
        return (1 << int(self.bit_depth)) - 1

    @property
    def read_noise_dn(self) -> float:
        """Read noise in DN rms (``gain_dn_per_e · read_noise_e``)."""
        return float(self.gain_dn_per_e * self.read_noise_e)

    @classmethod
    def in_vivo(cls) -> SensorParams:
        """In-vivo HLE look (the defaults): dim, noisy 4000-fps frames, black outside a circular field."""
        return cls()

    @classmethod
    def silicone(cls) -> SensorParams:
        """Bench recording of a silicone model: brighter light, so lower gain and less visible noise."""
        return cls(exposure_e_per_unit=12000.0, gain_dn_per_e=0.02, full_well_e=14000.0, read_noise_e=15.0,
                   black_level_dn=2.0, field_of_view=FieldOfView(vignetting=0.15))  # fmt: skip


@dataclass(frozen=True)
class LaserLookParams:
    """Appearance of the laser dots: speckle and the sub-surface-scattering halo (laser image only).

    Parameters
    ----------
    speckle_contrast : float
        Speckle contrast ``C`` = std / mean of the speckle multiplier, in [0, 1] (1 = fully developed
        speckle, 0 = none).
    speckle_grain_px : float
        Speckle grain size (px): the full width at half maximum of the speckle's intensity
        autocovariance; ≥ 1.05 (finer speckle cannot be represented on the pixel grid).
    halo_strength : float
        Fraction ``h`` of each dot's power that re-emerges as the smooth sub-surface halo, in [0, 1].
    halo_radius_px : float
        Standard deviation of the Gaussian halo (px), > 0.
    laser_gain : float
        Multiplier on the laser pass relative to the tissue pass (≥ 0), e.g. to randomise laser power.
    tissue_softening : float
        Sub-surface-like softness of the tissue pass (endoscope light): a fraction ``s`` in [0, 1] of it
        re-emerges as a Gaussian glow of standard deviation ``tissue_softening_px`` —
        ``tissue ← (1 − s) · tissue + s · GaussianBlur(tissue)``, the same power-conserving symmetric
        operation as the laser halo (:func:`apply_halo`), but (given the frame's glottis,
        :func:`soften_tissue`) never across the glottis's rim: light diffusing under wet mucosa smooths its
        shading and softens fold edges, and does not jump the air gap. 0 = none (the default).
    tissue_softening_px : float
        Standard deviation (px) of that glow, > 0.
    tissue_highlight_level : float
        Tissue radiance (after the exposure scaling: the sensor's linear units, ≈ 1 = full scale) above
        which light counts as specular reflection at the surface: that excess is kept sharp, only the
        rest is softened. ``inf`` = soften everything.

    Examples
    --------
    >>> LaserLookParams.silicone().halo_radius_px
    4.0
    """

    speckle_contrast: float = 0.7
    speckle_grain_px: float = 1.2
    halo_strength: float = 0.3
    halo_radius_px: float = 2.5
    laser_gain: float = 1.0
    tissue_softening: float = 0.0
    tissue_softening_px: float = 3.0
    tissue_highlight_level: float = math.inf

    def __post_init__(self) -> None:
        owner = "LaserLookParams"
        check_number(f"{owner}.tissue_softening", self.tissue_softening, low=0.0, high=1.0)
        check_number(
            f"{owner}.tissue_softening_px", self.tissue_softening_px, low=0.0, low_open=True, high=1e3
        )
        if not (isinstance(self.tissue_highlight_level, (int, float)) and self.tissue_highlight_level > 0):
            raise ValueError(
                f"{owner}.tissue_highlight_level must be > 0 (inf: none), got {self.tissue_highlight_level!r}"
            )
        check_number(f"{owner}.speckle_contrast", self.speckle_contrast, low=0.0, high=1.0)
        check_number(f"{owner}.speckle_grain_px", self.speckle_grain_px, low=_MIN_GRAIN_PX, high=1e4)
        check_number(f"{owner}.halo_strength", self.halo_strength, low=0.0, high=1.0)
        check_number(f"{owner}.halo_radius_px", self.halo_radius_px, low=0.0, low_open=True, high=1e4)
        check_number(f"{owner}.laser_gain", self.laser_gain, low=0.0)

    @classmethod
    def in_vivo(cls) -> LaserLookParams:
        """Wet mucosa in vivo (the defaults): grainy dots with a moderate glow."""
        return cls()

    @classmethod
    def silicone(cls) -> LaserLookParams:
        """Translucent silicone vocal-fold model: stronger, wider sub-surface halo, strong speckle."""
        return cls(speckle_contrast=0.8, speckle_grain_px=1.2, halo_strength=0.45, halo_radius_px=4.0)


# --------------------------------------------------------------------------------------------------
# speckle
# --------------------------------------------------------------------------------------------------


def speckle_field(shape: tuple[int, int], *, grain_px: float, rng: np.random.Generator | int) -> np.ndarray:
    """One fully developed speckle intensity field ``|IFFT(pupil · exp(iφ))|²``, normalised to mean 1.

    The pupil is a uniform disc of radius ``ρ = 1.6163 / (π · grain_px)`` cycles/px, so the intensity
    autocovariance is ``|2 J1(2πρr) / (2πρr)|²`` with a full width at half maximum of ``grain_px``.
    The field is periodic (a circular shift or a flip of it is again a valid speckle field).

    Parameters
    ----------
    shape : tuple of int
        ``(H, W)`` in px.
    grain_px : float
        Grain size (px, ≥ 1.05), see :class:`LaserLookParams`.
    rng : numpy.random.Generator or int
        Source of the random phases.

    Returns
    -------
    numpy.ndarray
        ``(H, W)`` float32, ≥ 0, mean 1 (contrast ≈ 1, exponentially distributed).
    """
    height, width = _check_shape(shape)
    check_number("speckle_field.grain_px", grain_px, low=_MIN_GRAIN_PX, high=1e4)
    rng = as_generator(rng, allow_none=False)
    rho = _AIRY_SQUARED_HALF_X / (math.pi * grain_px)
    fy = np.fft.fftfreq(height)[:, None]
    fx = np.fft.fftfreq(width)[None, :]
    pupil = (fx * fx + fy * fy) <= rho * rho
    phase = rng.random((height, width))
    spectrum = np.where(pupil, np.exp(2j * np.pi * phase), 0.0)
    field = np.fft.ifft2(spectrum)
    intensity = field.real**2 + field.imag**2
    mean = intensity.mean()
    if not mean > 0:  # only for a pupil without samples (tiny images with huge grain)
        raise ValueError(f"grain_px={grain_px!r} is too large for an image of shape {shape!r}")
    return (intensity / mean).astype(np.float32)


class SpeckleBank:
    """Precomputed speckle fields for one image shape and grain size; a random-looking field per frame.

    Building the fields (FFTs, ≈8 ms each for 512 × 256 on 2 cores) happens once; :meth:`sample` then
    picks a field at random, flips it at random and shifts it circularly by a random offset (≈0.05 ms).
    The field is tied to the sensor's pixel grid: it never follows the laser dots.

    Parameters
    ----------
    shape : tuple of int
        ``(H, W)`` of the frames (px).
    grain_px : float
        Speckle grain size (px), see :class:`LaserLookParams`.
    rng : numpy.random.Generator or int
        Source of the fields' random phases (the bank is reproducible from it).
    n_fields : int
        Number of independent fields (≥ 1); 8 by default (4 MB for 512 × 256).

    Examples
    --------
    >>> bank = SpeckleBank((512, 256), grain_px=1.2, rng=np.random.default_rng(1))
    >>> bank.sample(np.random.default_rng(2)).shape
    (512, 256)
    """

    def __init__(self, shape: tuple[int, int], *, grain_px: float = 1.2, rng: np.random.Generator | int,
                 n_fields: int = 8) -> None:  # fmt: skip
        self._shape = _check_shape(shape)
        check_number("SpeckleBank.grain_px", grain_px, low=_MIN_GRAIN_PX, high=1e4)
        check_int("SpeckleBank.n_fields", n_fields, low=1)
        self._grain_px = float(grain_px)
        rng = as_generator(rng, allow_none=False)
        fields_ = np.stack([speckle_field(self._shape, grain_px=grain_px, rng=rng) for _ in range(n_fields)])
        fields_.setflags(write=False)
        self._fields = fields_

    @property
    def shape(self) -> tuple[int, int]:
        """``(H, W)`` of the fields (px)."""
        return self._shape

    @property
    def grain_px(self) -> float:
        """Grain size (px) the fields were built for."""
        return self._grain_px

    @property
    def n_fields(self) -> int:
        """Number of precomputed fields."""
        return int(self._fields.shape[0])

    @property
    def fields(self) -> np.ndarray:
        """The precomputed fields, ``(n_fields, H, W)`` float32, read-only, each of mean 1."""
        return self._fields

    def sample(self, rng: np.random.Generator | int) -> np.ndarray:
        """A speckle field for one frame: a random field, random flips and a random circular shift.

        Parameters
        ----------
        rng : numpy.random.Generator or int
            Source of the choice (4 integers are drawn).

        Returns
        -------
        numpy.ndarray
            ``(H, W)`` float32, mean 1 (a new array).
        """
        rng = as_generator(rng, allow_none=False)
        height, width = self._shape
        index, flips, shift_rows, shift_cols = rng.integers(0, [self.n_fields, 4, height, width])
        field = self._fields[index]
        if flips & 1:
            field = field[::-1, :]
        if flips & 2:
            field = field[:, ::-1]
        return np.roll(field, (int(shift_rows), int(shift_cols)), axis=(0, 1))

    def __repr__(self) -> str:
        return f"SpeckleBank(shape={self._shape}, grain_px={self._grain_px:g}, n_fields={self.n_fields})"


def apply_speckle(laser: np.ndarray, speckle: np.ndarray, *, contrast: float) -> np.ndarray:
    """Multiply the laser image by a speckle field at the requested contrast.

    ``out = laser · (1 + contrast · (speckle − 1))``: for a speckle field of mean 1 and contrast 1 the
    multiplier has mean 1 and std/mean = ``contrast``, is ≥ 0, and keeps the field's grain.

    Parameters
    ----------
    laser : numpy.ndarray
        ``(H, W)`` linear laser image (renderer units).
    speckle : numpy.ndarray
        ``(H, W)`` speckle field of mean 1 (:func:`speckle_field`, :meth:`SpeckleBank.sample`).
    contrast : float
        Speckle contrast in [0, 1].

    Returns
    -------
    numpy.ndarray
        ``(H, W)`` float32.
    """
    laser = _as_image(laser, "laser")
    speckle = _as_image(speckle, "speckle")
    if speckle.shape != laser.shape:
        raise ValueError(f"speckle has shape {speckle.shape}, the laser image {laser.shape}")
    check_number("apply_speckle.contrast", contrast, low=0.0, high=1.0)
    c = np.float32(contrast)
    multiplier = speckle * c
    multiplier += np.float32(1.0) - c
    multiplier *= laser
    return multiplier


def soften_tissue(tissue: np.ndarray, *, strength: float, radius_px: float, glottis: np.ndarray | None = None,
                  highlight_level: float = math.inf) -> np.ndarray:  # fmt: skip
    """Sub-surface-like softness of the tissue pass: ``(1 − s) · tissue + s · blur(tissue)``.

    ``blur`` is a Gaussian of σ = ``radius_px``; with a ``glottis`` mask (H, W) bool it is a normalised
    convolution within each side of the glottis's rim (tissue light stays on the tissue, the glottis's on
    the glottis), otherwise :func:`apply_halo`'s plain blur. Radiance above ``highlight_level`` (specular
    highlights: reflected at the surface, not scattered beneath it) is left out of the softening and
    added back sharp. Power is kept (up to the image border). (H, W) float32.
    """
    tissue = _as_image(tissue, "tissue")
    check_number("soften_tissue.strength", strength, low=0.0, high=1.0)
    check_number("soften_tissue.radius_px", radius_px, low=0.0, low_open=True, high=1e4)
    if not highlight_level > 0:
        raise ValueError(f"soften_tissue.highlight_level must be > 0, got {highlight_level!r}")
    if math.isfinite(highlight_level):
        level = np.float32(highlight_level)
        excess = np.maximum(tissue - level, 0.0)
        return (
            soften_tissue(tissue - excess, strength=strength, radius_px=radius_px, glottis=glottis) + excess
        )
    if glottis is None or not np.any(glottis):
        return apply_halo(tissue, strength=strength, radius_px=radius_px)
    glottis = np.asarray(glottis, dtype=bool)
    if glottis.shape != tissue.shape:
        raise ValueError(f"glottis has shape {glottis.shape}, the tissue image {tissue.shape}")
    def blur(image: np.ndarray) -> np.ndarray:
        return _smooth_blur(image, radius_px, border=cv2.BORDER_REPLICATE)

    # three blurs for both sides: the blur is linear and keeps a constant (replicated border), so the
    # outside's weighted sum and weight are the whole image's less the glottis's
    weight = glottis.astype(np.float32)
    num_in, den_in, num_all = blur(tissue * weight), blur(weight), blur(tissue)
    blurred = np.where(
        glottis, num_in / np.maximum(den_in, 1e-6), (num_all - num_in) / np.maximum(1.0 - den_in, 1e-6)
    )
    return (1.0 - strength) * tissue + strength * blurred


def apply_halo(
    laser: np.ndarray, *, strength: float, radius_px: float, direct: np.ndarray | None = None
) -> np.ndarray:
    """Sub-surface scattering glow: move a fraction of each dot's power into a Gaussian halo around it.

    ``out = (1 − strength) · direct + strength · GaussianBlur(laser, σ = radius_px)``, where ``direct``
    (default ``laser``) is the image of the unscattered light, e.g. the speckled laser image. The blur is
    symmetric and normalised, so the halo keeps each isolated dot's power and intensity centroid; light
    blurred past the image border is lost (zero padding). Halos of σ ≥ 6 px (the veiling glare) are blurred
    on a coarser grid (:func:`_smooth_blur`); narrower ones (the dots' own) exactly.

    Parameters
    ----------
    laser : numpy.ndarray
        ``(H, W)`` linear laser image (renderer units), the source of the halo.
    strength : float
        Fraction of the power in the halo, in [0, 1].
    radius_px : float
        Standard deviation of the halo (px), > 0.
    direct : numpy.ndarray, optional
        ``(H, W)`` image carrying the unscattered part; defaults to ``laser``.

    Returns
    -------
    numpy.ndarray
        ``(H, W)`` float32.
    """
    laser = _as_image(laser, "laser")
    check_number("apply_halo.strength", strength, low=0.0, high=1.0)
    check_number("apply_halo.radius_px", radius_px, low=0.0, low_open=True, high=1e4)
    direct = laser if direct is None else _as_image(direct, "direct")
    if direct.shape != laser.shape:
        raise ValueError(f"direct has shape {direct.shape}, the laser image {laser.shape}")
    halo = _smooth_blur(laser, radius_px, border=cv2.BORDER_CONSTANT)
    halo *= np.float32(strength)
    halo += direct * np.float32(1.0 - strength)
    return halo


#: Smallest σ (px) that :func:`_smooth_blur` blurs on a coarser grid, and the grid's block size (px) by σ.
_SMOOTH_BLUR_BLOCKS = ((16.0, 4), (6.0, 2))


def _smooth_blur(image: np.ndarray, sigma_px: float, *, border: int) -> np.ndarray:
    """Gaussian blur of standard deviation ``sigma_px`` (``border``: ``cv2.BORDER_CONSTANT``, zeros, or
    ``cv2.BORDER_REPLICATE``), made cheap for wide kernels, whose result is smooth on the scale of σ.

    From σ = 6 px on (4 × 4 blocks from σ = 16 px), the image, padded by two blocks all round as the border
    mode pads it, is averaged over 2 × 2 blocks, blurred there and interpolated back (bilinear), with the
    blur narrowed by the variance the averaging and the interpolation add, ``(b² − 1) / 4`` px² for blocks
    of ``b`` px. This is linear, keeps the power and keeps a constant image constant (as the full-resolution
    blur). It is not shift-invariant: each pixel's light is blurred about its block's centre, up to
    ``(b − 1) / 2`` px away, so a lone bright pixel's blur is off by up to about ``(b − 1) / (2σ)`` of its
    peak (7 % at σ = 6 px); on images of many sources the offsets average out: within about 1e-3 of the
    peak for the rendered glare (7.6e-4), 6e-3 for a grid of dots, 1.2e-2 for white noise
    (``tests/simulator/test_postprocess.py``). Narrower kernels are blurred at full resolution.
    (H, W) float32.
    """
    sigma_px = float(sigma_px)
    b = next((size for low, size in _SMOOTH_BLUR_BLOCKS if sigma_px >= low), 1)
    if b == 1:
        return cv2.GaussianBlur(image, (0, 0), sigmaX=sigma_px, sigmaY=sigma_px, borderType=border)
    h, w = image.shape
    # padded as the border mode pads, on the coarse grid too: the border is interpolated, not clamped
    m = 2 * b
    hp, wp = -(-(h + 2 * m) // b) * b, -(-(w + 2 * m) // b) * b
    padded = cv2.copyMakeBorder(image, m, hp - h - m, m, wp - w - m, border, value=0.0)
    small = cv2.resize(padded, (wp // b, hp // b), interpolation=cv2.INTER_AREA)
    sigma_small = math.sqrt(sigma_px**2 - (b * b - 1) / 4.0) / b
    small = cv2.GaussianBlur(small, (0, 0), sigmaX=sigma_small, sigmaY=sigma_small, borderType=border)
    return np.ascontiguousarray(cv2.resize(small, (wp, hp), interpolation=cv2.INTER_LINEAR)[m:m + h, m:m + w])


# --------------------------------------------------------------------------------------------------
# field of view
# --------------------------------------------------------------------------------------------------


def _radius_grid_sq(shape: tuple[int, int], fov: FieldOfView) -> tuple[np.ndarray, float]:
    """Squared distance (px², float64) of every pixel centre from the circle centre, and the radius."""
    height, width = shape
    u0, v0, radius = fov.resolve(shape)
    du = np.arange(width, dtype=np.float64) - u0
    dv = np.arange(height, dtype=np.float64) - v0
    return dv[:, None] ** 2 + du[None, :] ** 2, radius


@functools.lru_cache(maxsize=16)
def _cached_optics(shape: tuple[int, int], fov: FieldOfView) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(transmission float32, inside bool, unlit bool), read-only, for one shape and field of view."""
    r_sq, radius = _radius_grid_sq(shape, fov)
    r = np.sqrt(r_sq)
    half = 0.5 * fov.edge_width_px
    if half > 0:
        x = np.clip((r - radius) / (2.0 * half), -0.5, 0.5)  # −½ … ½ across the edge
        weight = 0.5 * (1.0 - np.sin(np.pi * x))
    else:
        weight = (r_sq <= radius * radius).astype(np.float64)
    if fov.vignetting > 0:
        weight = weight * np.clip(1.0 - fov.vignetting * r_sq / (radius * radius), 0.0, None)
    inside = r_sq <= radius * radius
    unlit = r >= radius + half if half > 0 else ~inside
    arrays = (weight.astype(np.float32), inside, unlit)
    for array in arrays:
        array.setflags(write=False)
    return arrays


def field_of_view_weight(shape: tuple[int, int], fov: FieldOfView) -> np.ndarray:
    """Relative optical transmission of every pixel: soft circular edge × vignetting, in [0, 1].

    Parameters
    ----------
    shape : tuple of int
        ``(H, W)`` of the image (px).
    fov : FieldOfView
        The circle (see :class:`FieldOfView` for the edge profile).

    Returns
    -------
    numpy.ndarray
        ``(H, W)`` float32; exactly 0 where ``r ≥ R + edge_width_px / 2``.
    """
    return _cached_optics(_check_shape(shape), _check_fov(fov))[0].copy()


def field_of_view_mask(shape: tuple[int, int], fov: FieldOfView) -> np.ndarray:
    """Pixels whose centre lies inside the endoscope's circle (``r ≤ R``).

    The ground truth uses the same circle for dot visibility (:func:`inside_field_of_view`).

    Parameters
    ----------
    shape : tuple of int
        ``(H, W)`` of the image (px).
    fov : FieldOfView
        The circle.

    Returns
    -------
    numpy.ndarray
        ``(H, W)`` bool, True inside.
    """
    return _cached_optics(_check_shape(shape), _check_fov(fov))[1].copy()


def apply_field_of_view(image: np.ndarray, fov: FieldOfView) -> np.ndarray:
    """Multiply an image by the optical transmission (:func:`field_of_view_weight`).

    Parameters
    ----------
    image : numpy.ndarray
        ``(H, W)`` linear image.
    fov : FieldOfView
        The circle.

    Returns
    -------
    numpy.ndarray
        ``(H, W)`` float32, 0 outside the lit circle.
    """
    image = _as_image(image, "image")
    return image * _cached_optics(image.shape, _check_fov(fov))[0]


def inside_field_of_view(uv_px: np.ndarray, fov: FieldOfView | None, shape: tuple[int, int]) -> np.ndarray:
    """Whether image positions lie inside the endoscope's circle (``r ≤ R``, as :func:`field_of_view_mask`).

    Only the circle is tested, not the image borders. Evaluated at pixel centres it equals
    :func:`field_of_view_mask` exactly.

    Parameters
    ----------
    uv_px : array_like
        ``(..., 2)`` positions ``(u, v) = (column, row)`` in px; NaN rows are outside.
    fov : FieldOfView or None
        The circle; None = everything (finite) is inside.
    shape : tuple of int
        ``(H, W)`` of the image (resolves the default centre and radius).

    Returns
    -------
    numpy.ndarray
        ``(...)`` bool.

    Examples
    --------
    >>> fov = FieldOfView(radius_px=100.0)
    >>> inside_field_of_view([[127.5, 255.5], [0.0, 0.0]], fov, (512, 256)).tolist()
    [True, False]
    """
    uv = np.asarray(uv_px, dtype=np.float64)
    if uv.ndim < 1 or uv.shape[-1] != 2:
        raise ValueError(f"uv_px must have shape (..., 2), got {uv.shape}")
    shape = _check_shape(shape)
    finite = np.isfinite(uv).all(axis=-1)
    if fov is None:
        return finite
    u0, v0, radius = _check_fov(fov).resolve(shape)
    with np.errstate(invalid="ignore"):
        r_sq = (uv[..., 1] - v0) ** 2 + (uv[..., 0] - u0) ** 2
        return finite & (r_sq <= radius * radius)


def _check_fov(fov: object) -> FieldOfView:
    if not isinstance(fov, FieldOfView):
        raise ValueError(f"fov must be a FieldOfView, got {fov!r}")
    return fov


# --------------------------------------------------------------------------------------------------
# sensor
# --------------------------------------------------------------------------------------------------


def expose(radiance: np.ndarray, *, sensor: SensorParams) -> np.ndarray:
    """Mean photo-electrons per pixel: ``exposure_e_per_unit · max(radiance, 0) · transmission``.

    Transmission is the field of view's (:func:`field_of_view_weight`), 1 without one. Blooming and the
    full well are applied later (:func:`apply_blooming`, :func:`sensor_noise`).

    Parameters
    ----------
    radiance : numpy.ndarray
        ``(H, W)`` linear image (renderer units), e.g. tissue + laser.
    sensor : SensorParams
        Exposure and field of view.

    Returns
    -------
    numpy.ndarray
        ``(H, W)`` float32 mean electrons (e⁻), ≥ 0.
    """
    radiance = _as_image(radiance, "radiance")
    electrons = np.maximum(radiance, np.float32(0.0))
    electrons *= np.float32(sensor.exposure_e_per_unit)
    if sensor.field_of_view is not None:
        electrons *= _cached_optics(radiance.shape, sensor.field_of_view)[0]
    return electrons


def apply_blooming(electrons: np.ndarray, *, full_well_e: float, radius_px: float) -> np.ndarray:
    """Spread the charge above the full well into the neighbouring pixels (Gaussian, charge-conserving).

    ``out = min(e, full_well_e) + GaussianBlur(max(e − full_well_e, 0), σ = radius_px)``; the result may
    still exceed the full well near large overflows (clipped later by :func:`sensor_noise`). Symmetric,
    so an isolated dot's centroid is kept.

    Parameters
    ----------
    electrons : numpy.ndarray
        ``(H, W)`` mean electrons (e⁻).
    full_well_e : float
        Saturation charge (e⁻), > 0.
    radius_px : float
        Standard deviation of the spill (px); 0 returns a copy unchanged.

    Returns
    -------
    numpy.ndarray
        ``(H, W)`` float32 electrons.
    """
    electrons = _as_image(electrons, "electrons")
    check_number("apply_blooming.full_well_e", full_well_e, low=0.0, low_open=True)
    check_number("apply_blooming.radius_px", radius_px, low=0.0, high=1e4)
    well = np.float32(full_well_e)
    if radius_px == 0 or not (electrons > well).any():
        return electrons.copy()
    excess = np.maximum(electrons - well, np.float32(0.0))
    spill = cv2.GaussianBlur(excess, (0, 0), sigmaX=float(radius_px), sigmaY=float(radius_px),
                             borderType=cv2.BORDER_CONSTANT)  # fmt: skip
    spill += np.minimum(electrons, well)
    return spill


def sensor_noise(
    electrons: np.ndarray, *, sensor: SensorParams, rng: np.random.Generator | int
) -> np.ndarray:
    """Poisson–Gaussian sensor noise and conversion to digital numbers (before rounding and clipping).

    Electrons ``n ~ Poisson(mean)`` (exact below ``sensor.poisson_exact_below_e``, the normal
    approximation with equal mean and variance above) plus Gaussian read noise, clipped at the full well
    (a saturated pixel reads a constant); ``DN = black_level_dn + gain_dn_per_e · n``. Below saturation

        var(DN) = gain_dn_per_e · (mean(DN) − black_level_dn) + read_noise_dn².

    Parameters
    ----------
    electrons : numpy.ndarray
        ``(H, W)`` mean photo-electrons (e⁻), ≥ 0 (:func:`expose`).
    sensor : SensorParams
        Gain, full well, read noise, black level, shot-noise switch.
    rng : numpy.random.Generator or int
        Source of the noise: one standard-normal draw per pixel, plus Poisson draws for the dim pixels.

    Returns
    -------
    numpy.ndarray
        ``(H, W)`` float32 DN, not yet rounded or clipped to the bit depth (:func:`quantize`).
    """
    mean = _as_image(electrons, "electrons")
    rng = as_generator(rng, allow_none=False)
    read_sq = np.float32(sensor.read_noise_e**2)
    noisy = rng.standard_normal(mean.shape, dtype=np.float32)
    if sensor.shot_noise:
        exact = (mean > 0) & (mean < np.float32(sensor.poisson_exact_below_e))
        any_exact = bool(exact.any())
        variance = mean + read_sq  # normal approximation: shot and read noise in one draw
        if any_exact:
            variance[exact] = read_sq
        noisy *= np.sqrt(variance, out=variance)
        noisy += mean
        if any_exact:
            dim = mean[exact]
            noisy[exact] += rng.poisson(dim).astype(np.float32) - dim
    else:
        noisy *= np.float32(sensor.read_noise_e)
        noisy += mean
    np.minimum(noisy, np.float32(sensor.full_well_e), out=noisy)
    noisy *= np.float32(sensor.gain_dn_per_e)
    noisy += np.float32(sensor.black_level_dn)
    return noisy


def quantize(dn: np.ndarray, *, bit_depth: int = 8) -> np.ndarray:
    """Round to the nearest integer (halves to even) and clip to ``[0, 2**bit_depth − 1]``.

    Parameters
    ----------
    dn : numpy.ndarray
        ``(H, W)`` digital numbers (float).
    bit_depth : int
        1 to 16.

    Returns
    -------
    numpy.ndarray
        ``(H, W)`` ``uint8`` for ``bit_depth ≤ 8``, else ``uint16``; saturated pixels read
        ``2**bit_depth − 1``.
    """
    check_int("quantize.bit_depth", bit_depth, low=1, high=16)
    dn = _as_image(dn, "dn")
    top = np.float32((1 << int(bit_depth)) - 1)
    values = np.clip(dn, np.float32(0.0), top)
    np.rint(values, out=values)
    if np.isnan(values.sum()):  # NaN survives clip and rint
        raise ValueError("dn holds NaN")
    return values.astype(np.uint8 if bit_depth <= 8 else np.uint16)


# --------------------------------------------------------------------------------------------------
# motion blur of the dots
# --------------------------------------------------------------------------------------------------


def _line_kernel(delta_px: np.ndarray) -> np.ndarray:
    """Normalised, point-symmetric kernel of a straight streak from ``−delta/2`` to ``+delta/2`` (px)."""
    length = float(np.hypot(*delta_px))
    half = int(math.ceil(0.5 * length)) + 1
    size = 2 * half + 1
    kernel = np.zeros((size, size), np.float32)
    count = max(3, int(math.ceil(2.0 * length)) + 1)
    for t in np.linspace(-0.5, 0.5, count):
        u, v = half + t * delta_px[0], half + t * delta_px[1]
        c0, r0 = int(math.floor(u)), int(math.floor(v))
        fu, fv = u - c0, v - r0
        kernel[r0, c0] += (1 - fu) * (1 - fv)
        kernel[r0, c0 + 1] += fu * (1 - fv)
        kernel[r0 + 1, c0] += (1 - fu) * fv
        kernel[r0 + 1, c0 + 1] += fu * fv
    kernel = 0.5 * (kernel + kernel[::-1, ::-1])  # exactly point-symmetric: the streak keeps the centroid
    return kernel / kernel.sum()


def apply_dot_streaks(laser: np.ndarray, uv_px: np.ndarray, delta_px: np.ndarray, *, min_px: float = 0.25,
                      max_px: float = 4.0, radius_px: int = 5) -> np.ndarray:  # fmt: skip
    """Smear each laser dot along its image motion during the exposure (a point-symmetric streak).

    The laser image is split among the dots (each pixel goes to the nearest dot centre, a Voronoi
    partition); the part of dot ``k`` within ``radius_px`` (+ its streak) of its centre is convolved with
    a straight line from ``−delta/2`` to ``+delta/2`` around it. Linear, power-conserving and symmetric,
    so each dot keeps its intensity centroid; dots moving less than ``min_px`` or more than ``max_px``
    (a beam jumping to another surface) are left as they are.

    Parameters
    ----------
    laser : (H, W) array
        Linear laser image.
    uv_px : (M, 2) array
        Dot centres (u, v); NaN rows are ignored.
    delta_px : (M, 2) array
        Each dot's image motion during the exposure (px).
    """
    laser = _as_image(laser, "laser")
    uv = np.asarray(uv_px, dtype=float).reshape(-1, 2)
    delta = np.asarray(delta_px, dtype=float).reshape(-1, 2)
    if uv.shape != delta.shape:
        raise ValueError(f"uv_px {uv.shape} and delta_px {delta.shape} must have the same shape")
    out = laser.copy()
    height, width = laser.shape
    finite = np.all(np.isfinite(uv), axis=1) & np.all(np.isfinite(delta), axis=1)
    cols = np.rint(np.where(finite, uv[:, 0], -1)).astype(int)
    rows = np.rint(np.where(finite, uv[:, 1], -1)).astype(int)
    inside = finite & (cols >= 0) & (cols < width) & (rows >= 0) & (rows < height)
    length = np.hypot(delta[:, 0], delta[:, 1])
    moving = inside & (length >= min_px) & (length <= max_px)
    if not moving.any():
        return out
    # Voronoi partition: label every pixel with the nearest dot centre (cv2 labels zero pixels in scan order)
    seeds = np.ones((height, width), np.uint8)
    seeds[rows[inside], cols[inside]] = 0
    _, labels = cv2.distanceTransformWithLabels(seeds, cv2.DIST_L2, 5, labelType=cv2.DIST_LABEL_PIXEL)
    order = np.flatnonzero(seeds.ravel() == 0)  # scan order of the seed pixels → label 1, 2, ...
    owner_of_pixel = np.full(height * width, -1, np.int64)
    flat = rows * width + cols
    owner_of_pixel[flat[inside]] = np.flatnonzero(inside)  # (duplicates: the last dot on a pixel wins)
    label_owner = owner_of_pixel[order]
    for k in np.flatnonzero(moving):
        reach = radius_px + int(math.ceil(0.5 * length[k])) + 1
        r0, r1 = max(0, rows[k] - reach), min(height, rows[k] + reach + 1)
        c0, c1 = max(0, cols[k] - reach), min(width, cols[k] + reach + 1)
        mine = label_owner[labels[r0:r1, c0:c1] - 1] == k
        patch = np.where(mine, laser[r0:r1, c0:c1], np.float32(0.0))
        smeared = cv2.filter2D(patch, -1, _line_kernel(delta[k]), borderType=cv2.BORDER_CONSTANT)
        out[r0:r1, c0:c1] += smeared - patch
    return out


# --------------------------------------------------------------------------------------------------
# the whole chain
# --------------------------------------------------------------------------------------------------


def compose_frame(
    tissue: np.ndarray,
    laser: np.ndarray,
    *,
    sensor: SensorParams,
    look: LaserLookParams,
    rng: np.random.Generator | int,
    speckle_bank: SpeckleBank | None = None,
    dot_motion: tuple[np.ndarray, np.ndarray] | None = None,
    glottis: np.ndarray | None = None,
) -> np.ndarray:
    """Turn the rendered tissue and laser passes into the recorded camera frame.

    ``laser_look = apply_halo(laser_gain · laser, direct=apply_speckle(...))``, then
    ``radiance = glare(soften(tissue) + laser_look)`` (``soften``: :attr:`LaserLookParams.tissue_softening`,
    ``glare``: :attr:`SensorParams.veiling_glare`) → :func:`expose` → :func:`apply_blooming` (if enabled) →
    :func:`sensor_noise` → :func:`quantize`, and pixels outside the lit circle are blanked to 0 if
    ``sensor.field_of_view.blank_outside``.

    Parameters
    ----------
    tissue : numpy.ndarray
        ``(H, W)`` linear tissue pass (renderer units).
    laser : numpy.ndarray
        ``(H, W)`` linear laser-only pass, same units and shape.
    sensor : SensorParams
        Sensor and field of view.
    look : LaserLookParams
        Speckle and halo of the laser dots.
    rng : numpy.random.Generator or int
        Source of all randomness of this frame (speckle choice, noise). Same inputs, same bank and same
        generator state → identical bytes.
    speckle_bank : SpeckleBank, optional
        Precomputed fields of this shape and ``look.speckle_grain_px``; without one a new field is made
        from ``rng`` (≈7 ms more per frame).
    dot_motion : (uv_px, delta_px), optional
        The dots' centres and image motion per frame period, (M, 2) each; with
        ``sensor.exposure_fraction > 0`` the laser dots are smeared by ``exposure_fraction · delta``
        (:func:`apply_dot_streaks`) before speckle and halo. ``sensor.defocus_sigma_px > 0`` blurs the
        whole image after them.
    glottis : (H, W) bool array, optional
        Where the glottis is seen (the frame's labels): the tissue softening does not cross its rim.

    Returns
    -------
    numpy.ndarray
        ``(H, W)`` ``uint8`` frame (``uint16`` if ``sensor.bit_depth > 8``).

    Examples
    --------
    >>> rng = np.random.default_rng(0)
    >>> tissue = np.full((512, 256), 0.3, dtype=np.float32)
    >>> laser = np.zeros((512, 256), dtype=np.float32)
    >>> frame = compose_frame(tissue, laser, sensor=SensorParams(), look=LaserLookParams(), rng=rng)
    >>> frame.dtype, frame.shape
    (dtype('uint8'), (512, 256))
    """
    tissue = _as_image(tissue, "tissue")
    laser = _as_image(laser, "laser")
    if tissue.shape != laser.shape:
        raise ValueError(f"tissue has shape {tissue.shape} but laser has shape {laser.shape}")
    if not isinstance(sensor, SensorParams):
        raise ValueError(f"sensor must be a SensorParams, got {sensor!r}")
    if not isinstance(look, LaserLookParams):
        raise ValueError(f"look must be a LaserLookParams, got {look!r}")
    rng = as_generator(rng, allow_none=False)
    if not (np.isfinite(tissue.sum()) and np.isfinite(laser.sum())):
        raise ValueError("tissue and laser must be finite (found NaN or inf)")

    if look.laser_gain != 1.0:
        laser = laser * np.float32(look.laser_gain)
    if dot_motion is not None and sensor.exposure_fraction > 0:
        uv, delta = dot_motion
        laser = apply_dot_streaks(laser, uv, sensor.exposure_fraction * np.asarray(delta, dtype=float))
    direct = laser
    if look.speckle_contrast > 0:
        if speckle_bank is None:
            speckle = speckle_field(laser.shape, grain_px=look.speckle_grain_px, rng=rng)
        else:
            if not isinstance(speckle_bank, SpeckleBank):
                raise ValueError(f"speckle_bank must be a SpeckleBank or None, got {speckle_bank!r}")
            if speckle_bank.shape != laser.shape:
                raise ValueError(f"speckle_bank.shape is {speckle_bank.shape}, the images are {laser.shape}")
            if not math.isclose(speckle_bank.grain_px, look.speckle_grain_px, rel_tol=1e-9):
                raise ValueError(f"speckle_bank.grain_px is {speckle_bank.grain_px:g} but "
                                 f"look.speckle_grain_px is {look.speckle_grain_px:g}")  # fmt: skip
            speckle = speckle_bank.sample(rng)
        direct = apply_speckle(laser, speckle, contrast=look.speckle_contrast)
    if look.halo_strength > 0:
        laser_look = apply_halo(
            laser, strength=look.halo_strength, radius_px=look.halo_radius_px, direct=direct
        )
    else:
        laser_look = direct if direct is not laser else laser.copy()
    if look.tissue_softening > 0:
        tissue = soften_tissue(
            tissue,
            strength=look.tissue_softening,
            radius_px=look.tissue_softening_px,
            glottis=glottis,
            highlight_level=look.tissue_highlight_level,
        )
    laser_look += tissue
    if sensor.veiling_glare > 0:
        laser_look = apply_halo(laser_look, strength=sensor.veiling_glare, radius_px=sensor.veiling_glare_px)
    if sensor.defocus_sigma_px > 0:
        laser_look = cv2.GaussianBlur(
            laser_look, (0, 0), sigmaX=float(sensor.defocus_sigma_px), borderType=cv2.BORDER_REPLICATE
        )

    electrons = expose(laser_look, sensor=sensor)
    if sensor.blooming_radius_px > 0:
        electrons = apply_blooming(
            electrons, full_well_e=sensor.full_well_e, radius_px=sensor.blooming_radius_px
        )
    frame = quantize(sensor_noise(electrons, sensor=sensor, rng=rng), bit_depth=sensor.bit_depth)
    fov = sensor.field_of_view
    if fov is not None and fov.blank_outside:
        frame[_cached_optics(frame.shape, fov)[2]] = 0
    return frame
