"""Pictures of a reconstruction: off-screen renders of the fold surfaces (PNG per frame, GIF of a cycle) with
pyvista, and plots of the measurements with matplotlib (Agg).

With a per-vertex confidence the renders say what is measured: full colour where the camera sees the surface
within one dot spacing of a triangulated dot, paler where it is seen but farther from every dot (carried by
the glottal contour, the outline and the shape model), palest where the camera does not see it at all.

If VTK cannot render off-screen (no OpenGL context on a headless machine), the renders fall back to
matplotlib's 3-D axes and a warning is logged; the files and their sizes are the same.
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
from vocalgrid.datasets.files import atomic_path
from vocalgrid.toolkit.reconstruction import Measurements, SurfaceReconstruction

from .pictures import write_gif, write_png

__all__ = [
    "FADE_LEVELS",
    "RENDER_SIZE_PX",
    "fade_strength",
    "plot_measurements",
    "render_surfaces",
    "vertex_colours",
    "write_pictures",
]

logger = logging.getLogger(__name__)

#: (width, height) of the surface renders, px.
RENDER_SIZE_PX = (640, 480)
_COLOURS = {"left": (0.85, 0.45, 0.40), "right": (0.40, 0.55, 0.85)}
#: What the fold colour is faded towards, and how much colour is kept: measured, seen only, not seen.
_FADE_TO = np.array([0.93, 0.93, 0.93])
FADE_LEVELS = {"measured": 1.0, "seen": 0.5, "unseen": 0.15}


def vertex_colours(name: str, n_vertices: int, strength: np.ndarray | None = None) -> np.ndarray:
    """(V, 3) RGB in [0, 1]: the fold's colour, faded towards light grey where ``strength`` (V,) is below
    1."""
    base = np.asarray(_COLOURS.get(name, (0.7, 0.7, 0.7)), dtype=float)
    keep = np.ones(n_vertices) if strength is None else np.clip(np.asarray(strength, dtype=float), 0.0, 1.0)
    return keep[:, None] * base + (1.0 - keep[:, None]) * _FADE_TO


def fade_strength(confidence, name: str, f: int) -> np.ndarray:
    """Per-vertex colour strength of fold ``name`` in frame ``f`` from a :class:`VertexConfidence` (see
    ``FADE_LEVELS``)."""
    seen = confidence.seen[name][f]
    measured = confidence.measured(name)[f]
    return np.where(
        measured, FADE_LEVELS["measured"], np.where(seen, FADE_LEVELS["seen"], FADE_LEVELS["unseen"])
    )


def _render_pyvista(meshes: list[tuple], size: tuple[int, int]) -> np.ndarray:
    import pyvista as pv

    pv.OFF_SCREEN = True
    plotter = pv.Plotter(off_screen=True, window_size=list(size))
    try:
        plotter.set_background("white")
        centre = []
        for name, vertices, faces, *strength in meshes:
            cells = np.hstack([np.full((len(faces), 1), 3), faces]).astype(np.int64).ravel()
            mesh = pv.PolyData(vertices.astype(float), cells)
            colours = vertex_colours(name, len(vertices), strength[0] if strength else None)
            mesh.point_data["colour"] = (255 * colours).astype(np.uint8)
            plotter.add_mesh(mesh, scalars="colour", rgb=True, smooth_shading=True, specular=0.3)
            centre.append(vertices.mean(axis=0))
        focus = np.mean(centre, axis=0)
        # The camera's own view: from the camera centre (origin) towards the folds, image "up" = −y.
        plotter.camera.position = (0.0, 0.0, 0.0)
        plotter.camera.focal_point = tuple(focus)
        plotter.camera.up = (0.0, -1.0, 0.0)
        plotter.reset_camera_clipping_range()
        plotter.camera.zoom(1.3)
        image = plotter.screenshot(return_img=True)
    finally:
        plotter.close()
    return np.asarray(image)[..., :3]


def _render_matplotlib(meshes: list[tuple], size: tuple[int, int]) -> np.ndarray:
    import matplotlib

    matplotlib.use("Agg", force=False)
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    dpi = 100
    figure = Figure(figsize=(size[0] / dpi, size[1] / dpi), dpi=dpi)
    canvas = FigureCanvasAgg(figure)
    axes = figure.add_subplot(projection="3d")
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    for name, vertices, faces, *strength in meshes:
        shown = vertices * np.array([1.0, -1.0, -1.0])
        colours = vertex_colours(name, len(vertices), strength[0] if strength else None)[faces].mean(axis=1)
        axes.add_collection3d(Poly3DCollection(shown[faces], facecolors=colours, linewidths=0))
        axes.auto_scale_xyz(shown[:, 0], shown[:, 1], shown[:, 2])
    axes.set_xlabel("x (mm)")
    axes.set_ylabel("−y (mm)")
    axes.set_zlabel("−z (mm)")
    canvas.draw()
    return np.asarray(canvas.buffer_rgba())[..., :3].copy()


def render_surfaces(meshes: list[tuple], *, size: tuple[int, int] = RENDER_SIZE_PX) -> np.ndarray:
    """Render fold meshes ``[(name, vertices_mm (V, 3) camera frame, faces (T, 3)[, strength (V,)])]`` as seen
    by the camera.

    ``strength`` (optional, 0–1 per vertex) fades the fold's colour towards light grey
    (see :func:`fade_strength`).

    Returns
    -------
    ndarray of uint8, shape (H, W, 3)
        ``(size[1], size[0], 3)``.
    """
    try:
        image = _render_pyvista(meshes, size)
    except Exception as error:  # VTK without an off-screen OpenGL context
        logger.warning("pyvista could not render off-screen (%s); using matplotlib 3-D instead", error)
        image = _render_matplotlib(meshes, size)
    if image.shape[:2] != (size[1], size[0]):
        import cv2

        image = cv2.resize(image, size, interpolation=cv2.INTER_AREA)
    return image.astype(np.uint8)


class _FrameVertices:
    """``view[f]``: fold ``name``'s vertices (V, 3) of frame ``f``, camera frame, from its control net."""

    def __init__(self, reconstruction: SurfaceReconstruction, name: str) -> None:
        self._rec, self._name = reconstruction, name

    def __getitem__(self, f: int) -> np.ndarray:
        return self._rec.vertices_mm(self._name, int(f), int(f) + 1)[0]


def _frame_meshes(
    reconstruction: SurfaceReconstruction, vertices: dict[str, np.ndarray], f: int, confidence=None
):
    if confidence is None:
        return [(name, vertices[name][f], reconstruction.folds[name].model.faces) for name in vertices]
    return [
        (name, vertices[name][f], reconstruction.folds[name].model.faces, fade_strength(confidence, name, f))
        for name in vertices
    ]


def plot_measurements(path: Path, measurements: Measurements, *, fps: float, fitted: np.ndarray) -> Path:
    """Plot vertical and lateral displacements (mid point of interest), velocity and glottal area over
    time."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    series = measurements.series
    t_ms = 1e3 * np.arange(len(fitted)) / fps
    pois = sorted({k.split("_")[1] for k in series if k.startswith("left_ap")})
    mid = pois[len(pois) // 2] if pois else None
    figure = Figure(figsize=(9, 9), dpi=100)
    FigureCanvasAgg(figure)
    rows = [
        ("vertical_displacement_mm", "vertical displacement (mm)"),
        ("lateral_displacement_mm", "lateral displacement (mm)"),
        ("vertical_velocity_mm_per_s", "superior-surface velocity (mm/s)"),
    ]
    for i, (quantity, label) in enumerate(rows):
        axes = figure.add_subplot(len(rows) + 1, 1, i + 1)
        for fold, colour in (("left", "tab:red"), ("right", "tab:blue")):
            key = f"{fold}_{mid}_{quantity}"
            if key in series:
                axes.plot(t_ms, series[key], color=colour, label=f"{fold} ({mid})")
        axes.set_ylabel(label)
        axes.grid(alpha=0.3)
        axes.legend(loc="upper right", fontsize=8)
    axes = figure.add_subplot(len(rows) + 1, 1, len(rows) + 1)
    axes.plot(t_ms, series["glottal_area_mm2"], color="black")
    axes.set_ylabel("glottal area (mm²)")
    axes.set_xlabel("time (ms)")
    axes.grid(alpha=0.3)
    for ax in figure.axes:
        for f in np.flatnonzero(~np.asarray(fitted, bool)):
            ax.axvspan(t_ms[f] - 0.5e3 / fps, t_ms[f] + 0.5e3 / fps, color="0.85", lw=0)
    figure.tight_layout()
    atomic_path(path, lambda tmp: figure.savefig(tmp, format="png"))
    return path


def write_pictures(
    out_dir: Path,
    reconstruction: SurfaceReconstruction,
    measurements: Measurements,
    *,
    render_frames: list[int],
    fps: float,
    size: tuple[int, int] = RENDER_SIZE_PX,
    max_cycle_frames: int = 48,
    confidence=None,
) -> list[Path]:
    """``render_NNNNN.png`` per frame in ``render_frames`` (fitted ones), ``cycle.gif`` and
    ``measurements.png``.

    With ``confidence`` (a :class:`vocalgrid.toolkit.reconstruction.VertexConfidence`) the renders are
    faded where the surface is extrapolated (see the module docstring)."""

    out_dir = Path(out_dir)
    written: list[Path] = []
    vertices = {
        name: _FrameVertices(reconstruction, name) for name in reconstruction.folds
    }  # evaluated per rendered frame
    for f in render_frames:
        if not (0 <= f < reconstruction.n_frames):
            raise ValueError(f"render frame {f} is outside the video's 0 … {reconstruction.n_frames - 1}")
        if not reconstruction.fitted[f]:
            logger.warning("frame %d is not fitted; no render", f)
            continue
        path = out_dir / f"render_{f:05d}.png"
        write_png(path, render_surfaces(_frame_meshes(reconstruction, vertices, f, confidence), size=size))
        written.append(path)
    fitted = np.flatnonzero(reconstruction.fitted)
    if len(fitted):
        f0 = measurements.summary.get("f0_hz", float("nan"))
        period = int(round(fps / f0)) if np.isfinite(f0) and f0 > 0 else max_cycle_frames
        count = max(2, min(period, max_cycle_frames, len(fitted)))
        chosen = fitted[:count]
        # rendered one at a time as the GIF is encoded: never the whole cycle's pictures at once
        images = (
            render_surfaces(_frame_meshes(reconstruction, vertices, int(f), confidence), size=size)
            for f in chosen
        )
        written.append(write_gif(out_dir / "cycle.gif", images, duration_ms=40))
    written.append(
        plot_measurements(out_dir / "measurements.png", measurements, fps=fps, fitted=reconstruction.fitted)
    )
    return written
