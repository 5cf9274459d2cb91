"""The Mitsuba scene of one sequence: larynx meshes, materials, the endoscope light and the laser grid.

One :class:`LarynxScene` per sequence. Per frame the caller moves the meshes
(:meth:`LarynxScene.set_vertices`, one BVH rebuild; the deforming folds can sit in Mitsuba instances of their
own, so that their BVHs are built apart from the tissue's), then reads the ground truth from the same scene
state (:meth:`beam_truth`, :meth:`pixel_truth`) and renders the two passes (:meth:`render_tissue`,
:meth:`render_laser`). Rendering is linear, so the two passes add up exactly; they are kept apart so that
speckle and halo touch only the laser light.

World = the camera frame (OpenCV, mm); the camera and the LPU stay fixed, the larynx moves.
"""

from __future__ import annotations

import math
from collections.abc import Collection, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from vocalgrid.toolkit.geometry import Rig

from .anatomy import Mesh
from .camera import RayCamera
from .laser import build_laser_emitter, laser_integrator
from .runtime import import_drjit, import_mitsuba

__all__ = [
    "AppearanceParams",
    "APPEARANCE_PRESETS",
    "LaserParams",
    "LarynxScene",
    "BeamTruth",
    "PixelTruth",
    "MESH_LABELS",
]

#: Radiant intensity of ``light_intensity = 1``: the folds' median tissue radiance is then ≈ 0.35 at 65 mm.
_LIGHT_UNIT = 6.2e3

#: Label code of each mesh kind in ``gt/labels`` (see ``vocalgrid.datasets.LABEL_CODES``): the trachea is
#: only ever seen through the glottis, so it is labelled glottis.
MESH_LABELS = {"left_fold": 2, "right_fold": 3, "tissue": 4, "trachea": 1}


@dataclass(frozen=True)
class AppearanceParams:
    """Materials and the endoscope light (linear radiometric units; the sensor maps them to grey levels).

    Parameters
    ----------
    fold_reflectance, tissue_reflectance, trachea_reflectance : float
        Diffuse albedo (0–1) of the folds, the surrounding tissue and the trachea (dark, far away).
    fold_roughness, tissue_roughness : float
        GGX roughness α of the moist specular coating (0.01–1; small = wet, sharp highlights).
    specular_ior : float
        Index of refraction of the coating (mucus ≈ 1.38, silicone ≈ 1.41).
    light_intensity : float
        Radiant intensity of the endoscope light on its axis (per steradian).
    light_offset_mm : (float, float, float)
        Light position relative to the camera centre (the light guide sits beside the lens).
    light_cutoff_rad : float
        Half-angle of the light cone (beyond it no light).
    indirect_bounces : int
        Inter-reflections traced in the tissue pass (0 = direct light only, the fast default; 1 adds the
        glow of the folds on each other and into the glottis at ≈ 35 % more render time).
    specular_reflectance : float
        Strength of the moist coating's specular reflection (the roughplastic's specular reflectance, ≥ 0).
    mottling_contrast : float
        Albedo texture (:mod:`vocalgrid.simulator.texture`, seeded per sequence): log-std of the smooth
        mottling of the folds' and the tissue's albedo, ≥ 0 (0 = uniform albedo).
    vessel_contrast : float
        Albedo texture: how much darker (fraction, 0–1) blood vessels make the tissue; 0 = no vessels.
        The folds get half of it (few, fine vessels along the fold).
    vessels_per_cm2 : float
        Albedo texture: number of vessel trees per cm² of tissue (the folds get a quarter of it).
    relief_mm : float
        Height scale of the fine relief bump map that breaks the wet surface's reflection into small
        sharp highlights (0 = smooth surfaces).
    relief_grain_mm : float
        Grain of the relief (mm), > 0.
    """

    fold_reflectance: float = 0.55
    fold_roughness: float = 0.15
    tissue_reflectance: float = 0.5
    tissue_roughness: float = 0.25
    trachea_reflectance: float = 0.05
    specular_ior: float = 1.38
    light_intensity: float = 1.0
    light_offset_mm: tuple[float, float, float] = (2.5, 0.0, 0.0)
    light_cutoff_rad: float = math.radians(40.0)
    indirect_bounces: int = 0
    specular_reflectance: float = 1.0
    mottling_contrast: float = 0.0
    vessel_contrast: float = 0.0
    vessels_per_cm2: float = 6.0
    relief_mm: float = 0.0
    relief_grain_mm: float = 0.15

    @property
    def textured(self) -> bool:
        """Whether any surface texture (albedo or relief) is on."""
        return self.mottling_contrast > 0 or self.vessel_contrast > 0 or self.relief_mm > 0

    def __post_init__(self) -> None:
        for name in ("specular_reflectance", "mottling_contrast", "vessels_per_cm2", "relief_mm"):
            if not (math.isfinite(getattr(self, name)) and getattr(self, name) >= 0):
                raise ValueError(f"AppearanceParams.{name} must be ≥ 0, got {getattr(self, name)!r}")
        if not 0.0 <= self.vessel_contrast <= 1.0:
            raise ValueError(
                f"AppearanceParams.vessel_contrast must lie in [0, 1], got {self.vessel_contrast!r}"
            )
        if not (math.isfinite(self.relief_grain_mm) and self.relief_grain_mm > 0):
            raise ValueError(f"AppearanceParams.relief_grain_mm must be > 0, got {self.relief_grain_mm!r}")
        if not 0 <= self.indirect_bounces <= 8:
            raise ValueError(
                f"AppearanceParams.indirect_bounces must lie in 0..8, got {self.indirect_bounces!r}"
            )
        for name in ("fold_reflectance", "tissue_reflectance", "trachea_reflectance"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f"AppearanceParams.{name} must lie in [0, 1], got {getattr(self, name)!r}")
        for name in ("fold_roughness", "tissue_roughness"):
            if not 0.01 <= getattr(self, name) <= 1.0:
                raise ValueError(
                    f"AppearanceParams.{name} must lie in [0.01, 1], got {getattr(self, name)!r}"
                )
        if not 1.0 < self.specular_ior < 3.0:
            raise ValueError(f"AppearanceParams.specular_ior must lie in (1, 3), got {self.specular_ior!r}")
        if not (math.isfinite(self.light_intensity) and self.light_intensity >= 0):
            raise ValueError(f"AppearanceParams.light_intensity must be ≥ 0, got {self.light_intensity!r}")
        if not 0 < self.light_cutoff_rad < math.pi / 2:
            raise ValueError(
                f"AppearanceParams.light_cutoff_rad must lie in (0, 90°), got {self.light_cutoff_rad!r}"
            )


#: Named appearances: moist in-vivo tissue, and silicone folds in a dark test rig (glottis pitch black).
APPEARANCE_PRESETS: dict[str, AppearanceParams] = {
    "tissue": AppearanceParams(),
    "silicone": AppearanceParams(
        fold_reflectance=0.75,
        fold_roughness=0.35,
        tissue_reflectance=0.25,
        tissue_roughness=0.5,
        trachea_reflectance=0.0,
        specular_ior=1.41,
    ),
}


@dataclass(frozen=True)
class LaserParams:
    """The laser beams as rendered.

    Parameters
    ----------
    beam_fwhm_mm : float
        Full width at half maximum of each collimated beam (mm).
    power : float
        Mean radiant power per beam (linear units, relative to the endoscope light).
    power_jitter : float
        Relative standard deviation of the per-beam power (diffraction orders are not equally bright), ≥ 0.
    beam_divergence_rad : float
        Half-angle divergence of the beam radius (rad); 0 = collimated.
    """

    beam_fwhm_mm: float = 0.3
    power: float = 1.0
    power_jitter: float = 0.1
    beam_divergence_rad: float = 0.0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.beam_fwhm_mm) and self.beam_fwhm_mm > 0):
            raise ValueError(f"LaserParams.beam_fwhm_mm must be positive, got {self.beam_fwhm_mm!r}")
        for name in ("power", "power_jitter", "beam_divergence_rad"):
            if not (math.isfinite(getattr(self, name)) and getattr(self, name) >= 0):
                raise ValueError(f"LaserParams.{name} must be ≥ 0, got {getattr(self, name)!r}")

    def beam_powers(self, n_beams: int, rng: np.random.Generator) -> np.ndarray:
        """Per-beam powers (N,): log-normal around :attr:`power` with relative spread :attr:`power_jitter`."""
        if self.power_jitter == 0:
            return np.full(n_beams, self.power)
        sigma = math.sqrt(math.log1p(self.power_jitter**2))
        return self.power * np.exp(rng.normal(-0.5 * sigma**2, sigma, n_beams))


@dataclass(frozen=True)
class BeamTruth:
    """Per-beam ground truth of one frame (flat beam order): first hit, its label, if the camera sees it."""

    xyz_mm: np.ndarray  # (N, 3), NaN on a miss
    label: np.ndarray  # (N,) uint8 label code of the surface hit (0 on a miss)
    unoccluded: np.ndarray  # (N,) bool: hit and nothing between the hit and the camera


@dataclass(frozen=True)
class PixelTruth:
    """Per-pixel ground truth at pixel centres: z-depth (NaN on background) and label codes."""

    depth_mm: np.ndarray  # (H, W) float32
    labels: np.ndarray  # (H, W) uint8


@dataclass(frozen=True)
class _KindTexture:
    frame: Any  # texture.TextureFrame
    albedo: np.ndarray | None
    relief: np.ndarray | None
    relief_scale: float


def _build_textures(
    meshes: Any, appearance: AppearanceParams, rng: np.random.Generator | None
) -> dict[str, _KindTexture]:
    """One albedo (and relief) texture for the folds (shared by both) and one for the tissue."""
    from .texture import TextureFrame, albedo_texture, relief_texture

    if rng is None:
        raise ValueError("a textured appearance needs a texture_rng (the sequence's texture stream)")
    out: dict[str, _KindTexture] = {}
    for group, kinds, size in (("folds", ("left_fold", "right_fold"), 512), ("tissue", ("tissue",), 1024)):
        coords = [m.texcoords_mm for m in meshes if m.kind in kinds and m.texcoords_mm is not None]
        if not coords:
            continue
        xy = np.concatenate(coords)
        low, high = xy.min(axis=0), xy.max(axis=0)
        frame = TextureFrame(
            centre_mm=tuple(0.5 * (low + high)),
            half_extent_mm=float(0.5 * (high - low).max()) + 0.5,
            size_px=size,
        )
        fold = group == "folds"
        albedo = None
        if appearance.mottling_contrast > 0 or appearance.vessel_contrast > 0:
            albedo = albedo_texture(
                rng, frame, base=appearance.fold_reflectance if fold else appearance.tissue_reflectance,
                mottling_contrast=appearance.mottling_contrast * (0.6 if fold else 1.0),
                vessel_contrast=appearance.vessel_contrast * (0.5 if fold else 1.0),
                vessels_per_cm2=appearance.vessels_per_cm2 * (0.25 if fold else 1.0), along_y=fold,
            )  # fmt: skip
        relief = (
            relief_texture(rng, frame, grain_mm=appearance.relief_grain_mm)
            if appearance.relief_mm > 0
            else None
        )
        # the bump map's heights are in texture units: 1 unit of uv spans 2·half_extent mm
        scale = appearance.relief_mm / (2.0 * frame.half_extent_mm)
        for kind in kinds:
            out[kind] = _KindTexture(frame=frame, albedo=albedo, relief=relief, relief_scale=scale)
    return out


class LarynxScene:
    """A Mitsuba scene of the larynx meshes seen by the rig's camera, lit by an endoscope light and the LPU.

    Parameters
    ----------
    rig : Rig
        Camera and (parametric) LPU.
    meshes : sequence of Mesh
        The larynx meshes (:func:`~vocalgrid.simulator.anatomy.build_larynx`), vertices already in the
        camera frame (mm).
    appearance : AppearanceParams
    laser : LaserParams
    beam_powers : (N,) array
        Power of each beam (see :meth:`LaserParams.beam_powers`).
    spp : int
        Samples per pixel of both passes.
    texture_rng : numpy.random.Generator, optional
        The sequence's texture stream (needed when the appearance is textured).
    instanced : collection of str
        Meshes, by name, that get a BVH of their own (each in a Mitsuba shape group placed by an instance of
        the mesh's name, at the identity): the deforming folds. Embree then builds their BVHs apart from the
        one over the tissue they are tucked into, which per frame costs less than one BVH over both where they
        interleave (20–30 % less for the anatomical larynx, at a few per cent more tracing); the hits, labels
        and ground truth are the same.
    """

    def __init__(
        self,
        rig: Rig,
        meshes: list[Mesh] | tuple[Mesh, ...],
        *,
        appearance: AppearanceParams,
        laser: LaserParams,
        beam_powers: np.ndarray,
        spp: int = 4,
        texture_rng: np.random.Generator | None = None,
        instanced: Collection[str] = (),
    ) -> None:
        mi = import_mitsuba()
        self.rig = rig
        self.mesh_names = [m.name for m in meshes]
        self._instanced = frozenset(instanced)
        unknown = sorted(self._instanced - set(self.mesh_names))
        if unknown:
            raise ValueError(f"instanced names no mesh of the scene: {unknown} (meshes: {self.mesh_names})")
        # current vertices (camera frame) and faces of the trachea, whose outer side must be told apart
        tracheas = [m for m in meshes if m.kind == "trachea"]
        if len(tracheas) > 1:
            raise ValueError(f"LarynxScene takes at most one trachea mesh, got {len(tracheas)}")
        self._trachea = {m.name: (np.asarray(m.vertices_mm, float), np.asarray(m.faces)) for m in tracheas}
        textures = _build_textures(meshes, appearance, texture_rng) if appearance.textured else {}
        shapes: dict[str, Any] = {}
        for mesh in meshes:
            shape = self._mitsuba_mesh(mi, mesh, appearance, textures.get(mesh.kind))
            if (
                mesh.name in self._instanced
            ):  # its own shape group (and BVH), placed by an instance of its name
                shapes[f"{mesh.name}__group"] = {"type": "shapegroup", mesh.name: shape}
                shapes[mesh.name] = {
                    "type": "instance",
                    "shapegroup": {"type": "ref", "id": f"{mesh.name}__group"},
                }
            else:
                shapes[mesh.name] = shape
        light_origin = np.asarray(appearance.light_offset_mm, dtype=float)
        scene_dict: dict[str, Any] = {
            "type": "scene",
            **shapes,
            "endoscope_light": {
                "type": "spot",
                "intensity": {"type": "uniform", "value": float(appearance.light_intensity) * _LIGHT_UNIT},
                "cutoff_angle": math.degrees(appearance.light_cutoff_rad),
                "beam_width": 0.7 * math.degrees(appearance.light_cutoff_rad),
                "to_world": mi.ScalarTransform4f().look_at(
                    origin=light_origin.tolist(),
                    target=(light_origin + [0.0, 0.0, 1.0]).tolist(),
                    up=[0.0, -1.0, 0.0],
                ),
            },
            "laser": build_laser_emitter(
                rig.projector,
                beam_fwhm_mm=laser.beam_fwhm_mm,
                beam_powers=beam_powers,
                beam_divergence_rad=laser.beam_divergence_rad,
            ),
        }
        self.scene = mi.load_dict(scene_dict)
        self.params = mi.traverse(self.scene)
        self._labels_by_id = self._label_table(mi, meshes)
        self.camera_rays = RayCamera(rig.camera, spp=spp)
        self.pixel_rays = RayCamera(rig.camera, spp=1)
        self.indirect_bounces = int(
            appearance.indirect_bounces
        )  # 0: both passes in one kernel (render.render_passes)
        self._tissue_integrator = mi.load_dict({"type": "path", "max_depth": 2 + appearance.indirect_bounces})
        self._laser_integrator = laser_integrator()
        origins, directions = rig.beams()
        self._beam_origins = origins
        self._beam_directions = directions

    # ------------------------------------------------------------------ construction

    @staticmethod
    def _mitsuba_mesh(
        mi: Any, mesh: Mesh, appearance: AppearanceParams, texture: _KindTexture | None = None
    ) -> Any:
        textured = texture is not None and mesh.texcoords_mm is not None

        def albedo(value: float) -> dict[str, Any]:
            if textured and texture.albedo is not None:
                return {
                    "type": "bitmap",
                    "bitmap": mi.Bitmap(texture.albedo[..., None]),
                    "raw": True,
                    "filter_type": "bilinear",
                    "wrap_mode": "clamp",
                }
            return {"type": "uniform", "value": value}

        if mesh.kind in ("left_fold", "right_fold", "tissue"):
            fold = mesh.kind != "tissue"
            bsdf: dict[str, Any] = {
                "type": "roughplastic",
                "diffuse_reflectance": albedo(
                    appearance.fold_reflectance if fold else appearance.tissue_reflectance
                ),
                "alpha": appearance.fold_roughness if fold else appearance.tissue_roughness,
                "int_ior": appearance.specular_ior,
            }
            if appearance.specular_reflectance != 1.0:
                bsdf["specular_reflectance"] = {"type": "uniform", "value": appearance.specular_reflectance}
            if textured and texture.relief is not None:
                bsdf = {
                    "type": "bumpmap",
                    "bsdf": bsdf,
                    "scale": texture.relief_scale,
                    "arbitrary": {
                        "type": "bitmap",
                        "bitmap": mi.Bitmap(texture.relief[..., None]),
                        "raw": True,
                        "wrap_mode": "clamp",
                    },
                }
        else:
            bsdf = {
                "type": "diffuse",
                "reflectance": {"type": "uniform", "value": appearance.trachea_reflectance},
            }
        props = mi.Properties()
        props["bsdf"] = mi.load_dict(bsdf)
        shape = mi.Mesh(
            mesh.name,
            len(mesh.vertices_mm),
            len(mesh.faces),
            props=props,
            has_vertex_normals=bool(mesh.smooth_normals),
            has_vertex_texcoords=textured,
        )
        params = mi.traverse(shape)
        params["vertex_positions"] = mi.Float(
            np.ascontiguousarray(mesh.vertices_mm, dtype=np.float32).ravel()
        )
        params["faces"] = mi.UInt32(np.ascontiguousarray(mesh.faces, dtype=np.uint32).ravel())
        if textured:
            uv = texture.frame.uv(mesh.texcoords_mm)
            params["vertex_texcoords"] = mi.Float(np.ascontiguousarray(uv, dtype=np.float32).ravel())
        params.update()
        return shape

    def _label_table(self, mi: Any, meshes: list[Mesh] | tuple[Mesh, ...]) -> np.ndarray:
        """Map Mitsuba's process-wide shape registry ids to our label codes (0 = no shape)."""
        dr = import_drjit()
        kinds = {m.name: m.kind for m in meshes}
        ids, codes = [], []
        for shape in self.scene.shapes():
            ids.append(int(dr.reinterpret_array(mi.UInt32, mi.ShapePtr(shape))[0]))
            codes.append(MESH_LABELS[kinds[shape.id()]])
        table = np.zeros(max(ids) + 1, dtype=np.uint8)
        table[ids] = codes
        return table

    # ------------------------------------------------------------------ per frame

    def set_vertices(self, vertices_mm: Mapping[str, np.ndarray]) -> None:
        """Move meshes (camera frame, mm) by name; one BVH rebuild for all of them."""
        mi = import_mitsuba()
        for name, vertices in vertices_mm.items():
            key = (
                f"{name}__group.{name}.vertex_positions"
                if name in self._instanced
                else f"{name}.vertex_positions"
            )
            self.params[key] = mi.Float(np.ascontiguousarray(vertices, dtype=np.float32).ravel())
            if name in self._trachea:
                self._trachea[name] = (np.asarray(vertices, float), self._trachea[name][1])
        self.params.update()

    def _intersect(
        self, origins: np.ndarray | None, directions: np.ndarray, ray: Any = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """Distance along each ray to the first hit (inf on a miss) and the hit's label code.

        Give numpy ``origins`` and unit ``directions`` (M, 3), or a ready Mitsuba ``ray`` with its numpy
        ``directions``.
        """
        mi = import_mitsuba()
        dr = import_drjit()
        if ray is None:
            o = np.ascontiguousarray(origins, dtype=np.float32)
            d = np.ascontiguousarray(directions, dtype=np.float32)
            ray = mi.Ray3f(
                mi.Point3f(*(mi.Float(o[:, k]) for k in range(3))),
                mi.Vector3f(*(mi.Float(d[:, k]) for k in range(3))),
            )
        si = self.scene.ray_intersect_preliminary(ray)  # distance and shape only: no shading frame needed
        hit = si.is_valid()
        # a hit on an instanced mesh names its instance (and no shape); the instance has the mesh's name
        shape_ids = dr.reinterpret_array(mi.UInt32, si.shape) | dr.reinterpret_array(mi.UInt32, si.instance)
        dr.eval(
            hit, si.t, shape_ids, si.prim_index
        )  # one trace for all four (read one by one, each would trace again)
        valid = np.asarray(hit, dtype=bool)
        t = np.where(valid, np.asarray(si.t, dtype=np.float64), np.inf)
        ids = np.asarray(shape_ids, dtype=np.int64)
        labels = np.where(valid, self._labels_by_id[np.clip(ids, 0, len(self._labels_by_id) - 1)], 0).astype(
            np.uint8
        )
        trachea = labels == MESH_LABELS["trachea"]
        if trachea.any() and self._trachea:
            # The trachea counts as glottis only seen from inside (through the glottis); its outer side, seen
            # past the larynx wall at oblique views, is other tissue. Its normals face the lumen.
            prims = np.asarray(si.prim_index, dtype=np.int64)[trachea]
            vertices, faces = next(iter(self._trachea.values()))
            corners = vertices[faces[prims]]
            normals = np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])
            outside = np.einsum("ij,ij->i", normals, np.asarray(directions, float)[trachea]) > 0
            labels[np.flatnonzero(trachea)[outside]] = MESH_LABELS["tissue"]
        return t, labels

    def beam_truth(self) -> BeamTruth:
        """First surface hit of every beam and whether the camera sees it (same scene state as the render).

        The hit is placed on the exact (float64) beam line at the distance Mitsuba reports; it is seen when
        a ray from the camera centre reaches it without hitting anything closer (within 1e-3 of its range).
        """
        mi = import_mitsuba()
        distance, label = self._intersect(self._beam_origins, self._beam_directions)
        hit = np.isfinite(distance)
        xyz = self._beam_origins + np.where(hit, distance, np.nan)[:, None] * self._beam_directions
        unoccluded = np.zeros(len(xyz), dtype=bool)
        if hit.any():
            points = xyz[hit]
            ranges = np.linalg.norm(points, axis=-1)
            towards = (points / ranges[:, None]).astype(np.float32)
            zeros = mi.Float(np.zeros(len(points), dtype=np.float32))
            ray = mi.Ray3f(
                mi.Point3f(zeros, zeros, zeros),
                mi.Vector3f(*(mi.Float(np.ascontiguousarray(towards[:, k])) for k in range(3))),
                mi.Float((ranges * (1.0 - 1e-3)).astype(np.float32)),
                0.0,
                [],
            )
            unoccluded[hit] = ~np.asarray(self.scene.ray_test(ray), dtype=bool)
        return BeamTruth(xyz_mm=xyz, label=label, unoccluded=unoccluded)

    def pixel_truth(self) -> PixelTruth:
        """z-depth and label code at every pixel centre (exact distorted camera rays)."""
        rays = self.pixel_rays
        directions = rays.directions_cam.reshape(-1, 3)
        distance, labels = self._intersect(None, directions, ray=rays.mitsuba_rays()[0])
        distance[~rays.valid.ravel()] = np.inf
        labels[~rays.valid.ravel()] = 0
        depth = np.where(np.isfinite(distance), distance * directions[:, 2], np.nan)
        shape = rays.shape
        return PixelTruth(depth_mm=depth.reshape(shape).astype(np.float32), labels=labels.reshape(shape))

    def _only(self, emitter: str) -> None:
        for name in ("endoscope_light", "laser"):
            self.params[f"{name}.sampling_weight"] = 1.0 if name == emitter else 0.0
        self.params.update()

    def render_tissue(self, *, seed: int) -> np.ndarray:
        """The tissue pass: endoscope light only, path tracing, (H, W) float32 radiance."""
        self._only("endoscope_light")
        return self.camera_rays.render(self.scene, self._tissue_integrator, seed=seed)

    def render_laser(self, *, seed: int) -> np.ndarray:
        """The laser pass: laser grid only, direct lighting, (H, W) float32 radiance."""
        self._only("laser")
        return self.camera_rays.render(self.scene, self._laser_integrator, seed=seed)
