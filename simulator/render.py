"""Render one frame with its complete ground truth: ``render_frame(scene, pose, options) -> RenderedFrame``.

A frame is made from the sequence's :class:`~vocalgrid.simulator.scene.LarynxScene` (built once) and the
frame's :class:`FramePose` (where the meshes are, the true fold surfaces, the previous frame's dots for
motion blur), with the sequence's :class:`RenderOptions` (sensor, look, speckle bank, locked exposure):

1. **geometry** — move the meshes (one BVH rebuild for the whole scene, the folds' apart);
2. **ground truth** — the beams' first hits and whether the camera sees them, and the per-pixel z-depth
   and labels, from the same scene state as the image;
3. **render** — the tissue pass (endoscope light) and the laser pass (laser grid), kept apart so that
   speckle and halo touch only the laser light; with direct light only both come from one kernel that
   traces and shades each camera sample once (:func:`render_passes`, bit-identical to separate passes);
4. **post** — exposure, motion blur of the dots, speckle, halo, field of view, sensor noise, 8 bits.

:func:`~vocalgrid.simulator.generate.simulate_sequence` calls it once per frame and writes the result;
``vocalgrid bench simulate`` times it.
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np

from vocalgrid.datasets import FrameTruth

from .postprocess import (
    LaserLookParams,
    SensorParams,
    SpeckleBank,
    compose_frame,
    field_of_view_mask,
    inside_field_of_view,
)
from .runtime import import_drjit, import_mitsuba
from .scene import LarynxScene

__all__ = [
    "FRAME_STAGES",
    "FramePose",
    "RenderOptions",
    "RenderedFrame",
    "render_frame",
    "render_passes",
    "passes_share_rays",
    "auto_exposure",
]

#: Timed stages of :func:`render_frame`, in order (``RenderedFrame.seconds`` has one entry each).
FRAME_STAGES = ("geometry", "ground_truth", "render", "post")


@dataclass(frozen=True)
class FramePose:
    """Where everything is in one frame (camera frame, mm).

    Parameters
    ----------
    vertices_mm : mapping of str to (V, 3) array
        New vertices of the scene's meshes, by mesh name; meshes not named stay where they are.
    surfaces_mm : mapping of str to (V, 3) float32 array
        The true fold surfaces stored as ground truth (``"left"``, ``"right"``), on the dense truth mesh.
    glottal_area_mm2 : float
        True glottal area of the frame (mm²), stored as ground truth.
    render_seeds : (int, int)
        Sampler seeds of the tissue and the laser pass (``0 ≤ seed < 2**32``); direct light needs no
        random numbers, so they matter only with indirect bounces.
    previous_beam_uv_px : (N, 2) or (X, Y, 2) array, optional
        The true dots of the previous frame (NaN where not seen), for the dots' motion blur; ``None`` for
        the first frame.
    """

    vertices_mm: Mapping[str, np.ndarray]
    surfaces_mm: Mapping[str, np.ndarray] = field(default_factory=dict)
    glottal_area_mm2: float = float("nan")
    render_seeds: tuple[int, int] = (0, 0)
    previous_beam_uv_px: np.ndarray | None = None


@dataclass(frozen=True)
class RenderOptions:
    """How a sequence's frames are turned into recorded frames (the same for every frame).

    Parameters
    ----------
    sensor : SensorParams
        Sensor, noise and field of view (already moved with the rig's crop offset, if any).
    look : LaserLookParams
        Speckle and halo of the dots.
    speckle_bank : SpeckleBank, optional
        Precomputed speckle fields of the image's shape (without one, each frame makes its own).
    exposure_scale : float, optional
        The locked exposure factor; ``None`` meters it on this frame (:func:`auto_exposure`), as the first
        frame of a sequence does.
    """

    sensor: SensorParams
    look: LaserLookParams
    speckle_bank: SpeckleBank | None = None
    exposure_scale: float | None = None
    _fov_pixels: dict[tuple[int, int], np.ndarray] = field(
        default_factory=dict, init=False, repr=False, compare=False
    )

    def field_of_view_pixels(self, shape: tuple[int, int]) -> np.ndarray:
        """(H, W) bool: the pixels inside the sensor's circular field of view (all without one)."""
        shape = (int(shape[0]), int(shape[1]))
        if shape not in self._fov_pixels:
            fov = self.sensor.field_of_view
            self._fov_pixels[shape] = (
                field_of_view_mask(shape, fov) if fov is not None else np.ones(shape, bool)
            )
        return self._fov_pixels[shape]


@dataclass(frozen=True)
class RenderedFrame:
    """One rendered frame: the recorded image, its ground truth, the exposure it used, seconds per stage.

    ``frame`` is (H, W) ``uint8`` (``uint16`` above 8 bits); ``seconds`` has one entry per
    :data:`FRAME_STAGES`.
    """

    frame: np.ndarray
    truth: FrameTruth
    exposure_scale: float
    seconds: dict[str, float]


def auto_exposure(tissue: np.ndarray, labels: np.ndarray, target: float | None) -> float:
    """The locked exposure factor: the folds' median tissue radiance → ``target`` (1 if off or unmetered)."""
    if target is None:
        return 1.0
    metered = tissue[(labels == 2) | (labels == 3)]
    if metered.size < 100:  # folds barely in view: meter all lit tissue instead
        metered = tissue[labels > 0]
    level = float(np.median(metered)) if metered.size else 0.0
    return target / level if level > 0 else 1.0


def passes_share_rays(scene: LarynxScene) -> bool:
    """Whether :func:`render_passes` renders both passes of ``scene`` in one kernel: direct light only
    (``appearance.indirect_bounces == 0``), the two lights of a :class:`LarynxScene` and no emitting
    surface."""
    if int(getattr(scene, "indirect_bounces", -1)) != 0:
        return False
    names = sorted(emitter.id() for emitter in scene.scene.emitters())
    return names == ["endoscope_light", "laser"] and all(
        shape.emitter() is None for shape in scene.scene.shapes()
    )


def render_passes(scene: LarynxScene, *, seeds: tuple[int, int] = (0, 0)) -> tuple[np.ndarray, np.ndarray]:
    """The tissue pass (endoscope light) and the laser pass (laser grid) of ``scene`` as it stands.

    With direct light only (:func:`passes_share_rays`) both passes come from one kernel: each camera
    sample is traced and shaded once, and the two lights are sampled at that hit, each with its own
    shadow ray. This gives the same numbers as the two separate passes
    (:meth:`~vocalgrid.simulator.scene.LarynxScene.render_tissue`, a ``path`` pass of depth 2, and
    :meth:`~vocalgrid.simulator.scene.LarynxScene.render_laser`, ``direct`` with one emitter sample) bit
    for bit, because both lights are delta lights: the path pass's BSDF-sampled ray, which can only find
    emitting surfaces (the scene has none), the emitter choice and the random numbers change nothing
    there, and are left out. With indirect bounces the passes are rendered separately.

    Parameters
    ----------
    scene : LarynxScene
    seeds : (int, int)
        Sampler seeds of the tissue and the laser pass (used only when they are rendered apart).

    Returns
    -------
    (tissue, laser) : two (H, W) float32 arrays
        Mean radiance per pixel (linear units).
    """
    if not passes_share_rays(scene):
        return scene.render_tissue(seed=int(seeds[0])), scene.render_laser(seed=int(seeds[1]))
    return _direct_passes(scene)


def _direct_passes(scene: LarynxScene) -> tuple[np.ndarray, np.ndarray]:
    mi = import_mitsuba()
    dr = import_drjit()
    emitters = {emitter.id(): emitter for emitter in scene.scene.emitters()}
    rays = scene.camera_rays
    ray, active = rays.mitsuba_rays()
    si = scene.scene.ray_intersect(ray, ray_flags=mi.RayFlags.All, coherent=True, active=active)
    bsdf = si.bsdf(ray)
    shaded = active & si.is_valid() & mi.has_flag(bsdf.flags(), mi.BSDFFlags.Smooth)
    context = mi.BSDFContext()
    sample = mi.Point2f(0.5, 0.5)  # delta lights: the sample is not used
    means = []
    for name in ("endoscope_light", "laser"):
        direction, weight = emitters[name].sample_direction(si, sample, shaded)
        # no shadow ray where the light is zero anyway (off the dots: most of the laser pass): exact
        lit = shaded & (direction.pdf != 0.0) & dr.any(weight != 0.0)
        lit &= ~scene.scene.ray_test(si.spawn_ray_to(direction.p), lit)
        value, _ = bsdf.eval_pdf(context, si, si.to_local(direction.d), lit)
        radiance = dr.select(lit, value * weight, 0.0)
        means.append(dr.block_sum(radiance, rays.spp) * (1.0 / rays.spp))
    dr.eval(*means)  # one kernel for both
    tissue, laser = (np.asarray(mean, dtype=np.float32).reshape(rays.shape) for mean in means)
    return tissue, laser


def render_frame(
    scene: LarynxScene, pose: FramePose, options: RenderOptions, *, rng: np.random.Generator
) -> RenderedFrame:
    """Render one frame of ``scene`` in ``pose`` and read its ground truth from the same scene state.

    Parameters
    ----------
    scene : LarynxScene
        The sequence's scene; its meshes are moved to ``pose`` (and stay there).
    pose : FramePose
        The frame's geometry, seeds and the previous frame's dots.
    options : RenderOptions
        Sensor, look, speckle bank and the locked exposure (``None``: meter it on this frame).
    rng : numpy.random.Generator
        The sequence's noise stream (speckle choice, sensor noise); advanced by this frame.

    Returns
    -------
    RenderedFrame
        The frame, its :class:`~vocalgrid.datasets.FrameTruth` (beams in grid order ``(X, Y)``, NaN uv
        where a dot is not seen; depth NaN and labels 0 outside the field of view), the exposure factor
        used and the seconds per stage.
    """
    seconds = dict.fromkeys(FRAME_STAGES, 0.0)
    camera = scene.rig.camera
    shape = camera.image_shape
    fov = options.sensor.field_of_view
    fov_pixels = options.field_of_view_pixels(shape)
    nx, ny = scene.rig.grid_shape

    tick = time.perf_counter()
    scene.set_vertices(pose.vertices_mm)
    tock = time.perf_counter()
    seconds["geometry"] = tock - tick

    beams = scene.beam_truth()
    pixels = scene.pixel_truth()
    uv = camera.project(beams.xyz_mm)
    visible = beams.unoccluded & camera.contains(uv) & inside_field_of_view(uv, fov, shape)
    uv[~visible] = np.nan
    labels = np.where(fov_pixels, pixels.labels, 0).astype(np.uint8)
    depth = np.where(fov_pixels, pixels.depth_mm, np.nan).astype(np.float32)
    tick = time.perf_counter()
    seconds["ground_truth"] = tick - tock

    tissue, laser = render_passes(scene, seeds=pose.render_seeds)
    tock = time.perf_counter()
    seconds["render"] = tock - tick

    exposure = options.exposure_scale
    if exposure is None:
        exposure = auto_exposure(tissue, labels, options.sensor.auto_exposure_target)
    tissue *= exposure
    laser *= exposure
    dot_motion = None
    if options.sensor.exposure_fraction > 0 and pose.previous_beam_uv_px is not None:
        previous = np.asarray(pose.previous_beam_uv_px, dtype=float).reshape(-1, 2)
        dot_motion = (uv, uv - previous)  # NaN where a dot is not seen in both frames: left sharp
    frame = compose_frame(
        tissue,
        laser,
        sensor=options.sensor,
        look=options.look,
        rng=rng,
        speckle_bank=options.speckle_bank,
        dot_motion=dot_motion,
        glottis=labels == 1,
    )
    truth = FrameTruth(
        beam_uv_px=uv.reshape(nx, ny, 2),
        beam_xyz_mm=beams.xyz_mm.reshape(nx, ny, 3),
        beam_visible=visible.reshape(nx, ny),
        beam_label=beams.label.reshape(nx, ny),
        depth_mm=depth,
        labels=labels,
        surfaces_mm=dict(pose.surfaces_mm),
        glottal_area_px=float(np.count_nonzero(labels == 1)),
        glottal_area_mm2=float(pose.glottal_area_mm2),
    )
    seconds["post"] = time.perf_counter() - tock
    return RenderedFrame(frame=frame, truth=truth, exposure_scale=float(exposure), seconds=seconds)
