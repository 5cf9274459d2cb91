"""vocalgrid: calibration, labelling, reconstruction and ground-truth simulation for laser-grid
structured-light laryngoscopy.

The public Python API, in the order of the chain (``docs/python.md`` walks through it)::

    import vocalgrid as vg

    rig = vg.load_rig("hle")                                   # or vg.load_rig(camera=..., laser=...)
    seq = vg.simulate("invivo-hle", frames=24)                 # a simulated video with its ground truth
    labels = vg.label_video(seq.frames, seq.rig)               # dots → beams → tracks → 3-D points
    recon = vg.reconstruct(labels, seq.rig, fps=seq.fps)       # BM5 fold surfaces + measurements
    recon.measurements.summary["left_ap50_vertical_amplitude_mm"]

Arrays go in and frozen dataclasses come out (their types are exported too: ``vg.Sequence``,
``vg.LabelledVideo``, ``vg.Measurements``, ...); only the functions whose names say so (``read_*``,
``write_*``, ``open_video``, ``*_file``) touch files. Everything is imported on first use, so
``import vocalgrid`` is quick and loads neither Mitsuba nor h5py; ``__init__.pyi`` gives editors and type
checkers every name's type. ``dir(vocalgrid)`` is ``__all__`` (and the dunders). Old names kept for one
release: ``read_image`` (→ ``read_grey_image``), ``score_labelling`` (→ ``score_labelling_frame``),
``labelling_scores`` (→ ``score_labelling_video``).

Layers (each imports only those to its right): ``vocalgrid.cli`` → ``vocalgrid.workflows`` (file-level
runners, reports) → ``vocalgrid.simulator`` (Mitsuba) → ``vocalgrid.datasets`` (file formats) →
``vocalgrid.toolkit`` (algorithms on arrays).
"""

from __future__ import annotations

import importlib
from importlib import metadata as _metadata
from typing import TYPE_CHECKING, Any

try:
    __version__ = _metadata.version("vocalgrid")
except _metadata.PackageNotFoundError:  # pragma: no cover - a source tree that was never installed
    __version__ = "0.0.0+unknown"

#: Public name → (module, attribute) it is imported from on first use. ``__init__.pyi`` beside this file
#: states each one's type for editors and type checkers (a test keeps the two the same).
_LAZY: dict[str, tuple[str, str]] = {
    # rigs and geometry
    "Rig": ("vocalgrid.toolkit.geometry", "Rig"),
    "Camera": ("vocalgrid.toolkit.geometry", "Camera"),
    "Plane": ("vocalgrid.toolkit.geometry", "Plane"),
    "RIG_PRESETS": ("vocalgrid.toolkit.geometry", "RIG_PRESETS"),
    "write_rig": ("vocalgrid.datasets.rig_files", "write_rig_json"),
    # calibration
    "BoardSpec": ("vocalgrid.toolkit.calibration", "BoardSpec"),
    "LaserView": ("vocalgrid.toolkit.calibration", "LaserView"),
    "read_views": ("vocalgrid.workflows.calibrate", "read_views"),
    "calibrate_rig": ("vocalgrid.toolkit.calibration.rig", "calibrate_rig"),
    "read_grey_image": ("vocalgrid.datasets.images", "read_grey_image"),
    "CameraCalibration": ("vocalgrid.toolkit.calibration", "CameraCalibration"),
    "LaserCalibration": ("vocalgrid.toolkit.calibration", "LaserCalibration"),
    "RigCalibration": ("vocalgrid.toolkit.calibration.rig", "RigCalibration"),
    "CalibrationSimResult": ("vocalgrid.simulator.calibration", "CalibrationSimResult"),
    # labelling
    "detect_dots": ("vocalgrid.toolkit.detection", "detect_dots"),
    "Dots": ("vocalgrid.toolkit.detection", "Dots"),
    "segment_glottis": ("vocalgrid.toolkit.segmentation", "segment_glottis"),
    "GlottisSegmentation": ("vocalgrid.toolkit.segmentation", "GlottisSegmentation"),
    "Correspondence": ("vocalgrid.toolkit.labelling", "Correspondence"),
    "LabelledVideo": ("vocalgrid.toolkit.tracking", "LabelledVideo"),
    # reconstruction
    "FitOptions": ("vocalgrid.toolkit.reconstruction", "FitOptions"),
    "Reconstruction": ("vocalgrid.toolkit.reconstruction", "Reconstruction"),
    "SurfaceReconstruction": ("vocalgrid.toolkit.reconstruction", "SurfaceReconstruction"),
    "Measurements": ("vocalgrid.toolkit.reconstruction", "Measurements"),
    # files
    "open_video": ("vocalgrid.datasets.video", "open_video"),
    "Video": ("vocalgrid.datasets.video", "Video"),
    "read_sequence": ("vocalgrid.datasets.sequence", "read_sequence"),
    "Sequence": ("vocalgrid.datasets.sequence", "Sequence"),
    "read_labels": ("vocalgrid.datasets.labels", "read_labels"),
    "write_labels": ("vocalgrid.datasets.labels", "write_labels"),
    "Labels": ("vocalgrid.datasets.labels", "Labels"),
    "read_surfaces": ("vocalgrid.datasets.surfaces", "read_surfaces"),
    "SurfacesFile": ("vocalgrid.datasets.surfaces", "SurfacesFile"),
    "FileFormatError": ("vocalgrid.datasets", "FileFormatError"),
    # file-level runners (what the commands run)
    "label_file": ("vocalgrid.workflows.label", "label_file"),
    "LabelSummary": ("vocalgrid.workflows.label", "LabelSummary"),
    "reconstruct_file": ("vocalgrid.workflows.reconstruct", "reconstruct"),
    "ReconstructResult": ("vocalgrid.workflows.reconstruct", "ReconstructResult"),
    # scores against ground truth
    "score_labelling_frame": ("vocalgrid.toolkit.evaluation.labelling", "score_labelling_frame"),
    "score_labelling_video": ("vocalgrid.toolkit.evaluation.labelling", "score_labelling_video"),
    "LabellingScore": ("vocalgrid.toolkit.evaluation.labelling", "LabellingScore"),
    "score_segmentation": ("vocalgrid.toolkit.evaluation.segmentation", "score_segmentation"),
    "SegmentationScore": ("vocalgrid.toolkit.evaluation.segmentation", "SegmentationScore"),
}

#: Old names → the new ones, kept for one release (0.2 removes them): ``read_image`` (the grey reader; the
#: segmentation's reader of grey or colour images is another function,
#: ``vocalgrid.workflows.segment.read_segmentation_image``), ``score_labelling`` (one frame) and
#: ``labelling_scores`` (a video), whose names said neither.
_ALIASES: dict[str, str] = {
    "read_image": "read_grey_image",
    "score_labelling": "score_labelling_frame",
    "labelling_scores": "score_labelling_video",
}
_LAZY.update({old: _LAZY[new] for old, new in _ALIASES.items()})

#: The functions defined here (their signatures are in ``__init__.pyi`` too).
_FUNCTIONS = (
    "load_rig",
    "label_frame",
    "label_video",
    "simulate",
    "simulate_calibration",
    "calibrate_camera",
    "calibrate_lpu",
    "reconstruct",
    "measure",
    "review",
)

__all__ = sorted([*_LAZY, "__version__", *_FUNCTIONS])

if TYPE_CHECKING:  # pragma: no cover - for editors and type checkers only (``__init__.pyi`` says the rest)
    from vocalgrid.datasets.sequence import Sequence
    from vocalgrid.simulator.calibration import CalibrationSimResult
    from vocalgrid.toolkit.calibration import BoardSpec, CameraCalibration, LaserCalibration
    from vocalgrid.toolkit.geometry import Camera, Rig
    from vocalgrid.toolkit.labelling import Correspondence
    from vocalgrid.toolkit.reconstruction import (
        FitOptions,
        Measurements,
        Reconstruction,
        SurfaceReconstruction,
    )
    from vocalgrid.toolkit.tracking import LabelledVideo


def __getattr__(name: str) -> Any:
    try:
        module, attribute = _LAZY[name]
    except KeyError:
        raise AttributeError(f"module 'vocalgrid' has no attribute {name!r}") from None
    value = getattr(importlib.import_module(module), attribute)
    globals()[name] = value  # later look-ups skip __getattr__
    return value


def __dir__() -> list[str]:
    """The public names and the module's own dunders (``__version__``, ``__doc__``, ...): not the helpers."""
    dunders = {name for name in globals() if name.startswith("__") and name.endswith("__")}
    return sorted(set(__all__) | dunders)


def load_rig(
    rig: str | Any | None = None,
    *,
    camera: str | Any | None = None,
    laser: str | Any | None = None,
    image_size_px: tuple[int, int] | None = None,
) -> Rig:
    """A camera + LPU rig: a preset name (``"hle"``), our rig JSON, or a camera file plus a laser file
    (the HLE JSON pair, MATLAB ``cam`` / ``lsr`` structs).

    Parameters
    ----------
    rig : str, path or None
        A preset name (:data:`RIG_PRESETS`, e.g. ``"hle"``) or the path of a rig JSON (:func:`write_rig`).
        Leave it out when giving ``camera`` and ``laser``.
    camera, laser : path, optional
        A camera file and a laser (LPU) file, given together instead of ``rig``: the HLE JSON pair or MATLAB
        ``cam`` / ``lsr`` structs.
    image_size_px : (W, H), optional
        Image size (px) for camera files that store none (default 256 × 512).

    Returns
    -------
    Rig
        The camera (intrinsics, distortion, image size) and the LPU (beam grid) in the camera frame (mm).

    Raises
    ------
    ValueError
        For a name that is neither a preset nor a file.
    FileFormatError
        (a ``ValueError``) for a missing or malformed file, naming the file and the field.

    Examples
    --------
    >>> rig = vg.load_rig("hle")
    >>> rig.grid_shape, rig.camera.image_shape  # (X, Y) beams; (H, W) px
    ((18, 18), (512, 256))
    >>> vg.write_rig(rig, "rig.json")
    >>> round(vg.load_rig("rig.json").camera.fx_px, 3) == round(rig.camera.fx_px, 3)
    True
    """
    from vocalgrid.datasets.rig_files import load_rig as _load_rig

    return _load_rig(rig, camera=camera, laser=laser, image_size_px=image_size_px)


def _as_rig(rig: Rig | str | Any | None) -> Rig | None:
    """``rig`` as a :class:`Rig`: a preset name (``"hle"``) or a rig file path is loaded as :func:`load_rig`
    (and the commands' ``--rig``) loads it; anything else than a Rig, a str, a path or None is a TypeError."""
    from vocalgrid.workflows.label import as_rig

    return as_rig(rig)


def label_frame(uv_px: Any, rig: Rig | str | Any, **options: Any) -> Correspondence:
    """The beam of each laser dot of one frame: :func:`vocalgrid.toolkit.labelling.label_frame`.

    Parameters
    ----------
    uv_px : (M, 2) float array
        Dot centres of the frame (distorted image, px, column/row), e.g. :func:`detect_dots`' ``uv_px``.
    rig : Rig, preset name or rig file path
        The camera + LPU (a name or path is loaded as :func:`load_rig` loads it).
    **options
        Options of :func:`vocalgrid.toolkit.labelling.label_frame`: ``method`` (``"ours"``, ``"rhc"``,
        ``"ga"``, ``"ms"``), ``rng``, ``depth_range_mm``, ``frame``, ``anchor``, and the method's own.

    Returns
    -------
    Correspondence
        ``beam_index`` (M,) of each dot (flat ``x·Y + y``, -1 = unlabelled), its triangulated ``xyz_mm``
        (M, 3, camera frame, mm), ``residual_px`` and the global grid offset's ``offset_confidence``.

    Examples
    --------
    The dots where the beams hit a plane 50 mm in front of the camera get their own beams back:

    >>> from vocalgrid.toolkit.geometry import Plane
    >>> rig = vg.load_rig("hle")
    >>> hits = rig.beam_hits(Plane.at_depth(50.0))
    >>> beams = np.flatnonzero(hits.inside)
    >>> result = vg.label_frame(hits.uv_px[beams], rig)
    >>> bool(np.all(result.beam_index == beams)), result.xyz_mm.shape == (len(beams), 3)
    (True, True)
    """
    from vocalgrid.toolkit.labelling import label_frame as _label_frame

    return _label_frame(uv_px, _as_rig(rig), **options)


def label_video(frames: Any, rig: Rig | str | Any, **options: Any) -> LabelledVideo:
    """Every laser dot of a video labelled with its beam, tracked and triangulated:
    :func:`vocalgrid.toolkit.tracking.label_video` (its options and errors).

    Parameters
    ----------
    frames : (F, H, W) uint8 array
        The video, ``frames[f, row, col]``.
    rig : Rig, preset name or rig file path
        The camera + LPU (a name or path is loaded as :func:`load_rig` loads it).
    **options
        Options of :func:`vocalgrid.toolkit.tracking.label_video`: ``method``, ``rng``, ``depth_range_mm``,
        ``spacing_px``, ``progress``, ``workers``, ``keyframe_every``, ``anchor``.

    Returns
    -------
    LabelledVideo
        ``tracks`` (each beam's dot ``uv_px`` (F, X, Y, 2) px and point ``xyz_mm`` (F, X, Y, 3), camera frame,
        mm; NaN where none), the glottis ``segmentation``, the ``dots`` of each frame and the confidence of
        the grid index.

    Examples
    --------
    A synthetic video (numpy-rendered dots on a vibrating plane, each dot's beam known):

    >>> from vocalgrid.toolkit.evaluation.synthetic_video import synthetic_laser_video
    >>> rig = vg.load_rig("hle")
    >>> video = synthetic_laser_video(rig, 6, rng=0)
    >>> labels = vg.label_video(video.frames, rig)
    >>> labels.tracks.xyz_mm.shape
    (6, 18, 18, 3)
    >>> vg.score_labelling_video(labels, video.beam_uv_px)["wrong_label_rate"]
    0.0
    """
    from vocalgrid.toolkit.tracking import label_video as _label_video

    return _label_video(frames, _as_rig(rig), **options)


def simulate(
    spec: str | Any = "invivo-hle",
    *,
    index: int = 0,
    frames: int | None = None,
    seed: int | None = None,
    out_path: str | Any | None = None,
    progress: Any = None,
) -> Sequence:
    """Render sequence ``index`` of a benchmark spec (a shipped name such as ``"invivo-hle"`` or a TOML path)
    with Mitsuba on the CPU and return it in memory: ``frames``, ``rig``, ``fps`` and the ground truth ``gt``.

    Parameters
    ----------
    spec : str or path
        A shipped benchmark spec (``"invivo-hle"``, ``"table1-silicone"``, ...) or a spec TOML file.
    index : int
        Which of the spec's sequences (its sweep and random draws) to render, from 0.
    frames : int, optional
        Frame count instead of the spec's (a short look).
    seed : int, optional
        Base seed instead of the spec's.
    out_path : path, optional
        Also keep the sequence file (``.h5``) here; otherwise it is written to a temporary folder and removed.
    progress : callable, optional
        ``progress(done, total)``, called per frame.

    Returns
    -------
    Sequence
        ``frames`` (F, H, W) uint8, ``fps`` (Hz), the ``rig`` and the ground truth ``gt`` (each beam's dot
        ``beam_uv_px`` (F, X, Y, 2) px, ``beam_xyz_mm``, label maps, fold surfaces, glottal area).

    Raises
    ------
    ValueError
        For an ``index`` outside the spec's sequences.
    RendererUnavailable
        When Mitsuba cannot run here (the message says what to install).

    Examples
    --------
    One frame of the in-vivo-like HLE spec (a few seconds on a CPU):

    >>> seq = vg.simulate("invivo-hle", frames=1)  # doctest: +SKIP
    >>> seq.frames.shape, seq.gt["beam_uv_px"].shape  # doctest: +SKIP
    ((1, 512, 256), (1, 18, 18, 2))

    The spec is read before anything is rendered, so a wrong ``index`` fails at once:

    >>> vg.simulate("invivo-hle", index=99)
    Traceback (most recent call last):
    ...
    ValueError: spec 'invivo-hle' has 4 sequences; index 99 is outside 0..3
    """
    import tempfile
    from pathlib import Path

    from vocalgrid.datasets.sequence import read_sequence
    from vocalgrid.simulator.generate import simulate_sequence
    from vocalgrid.simulator.spec import load_benchmark

    benchmark = load_benchmark(spec, frames=frames, seed=seed)
    if not 0 <= index < len(benchmark.sequences):
        raise ValueError(
            f"spec {benchmark.name!r} has {len(benchmark.sequences)} sequences; index {index} is outside "
            f"0..{len(benchmark.sequences) - 1}"
        )
    sequence = benchmark.sequences[index]
    if out_path is not None:
        simulate_sequence(
            sequence.spec, seed=sequence.seed, out_path=out_path, name=sequence.name, progress=progress
        )
        return read_sequence(out_path)
    with tempfile.TemporaryDirectory(prefix="vocalgrid-") as folder:
        path = Path(folder) / f"{sequence.name}.h5"
        simulate_sequence(
            sequence.spec, seed=sequence.seed, out_path=path, name=sequence.name, progress=progress
        )
        return read_sequence(path)


def simulate_calibration(
    out_dir: str | Any, *, preset: str = "calib-hle", progress: Any = None, **overrides: Any
) -> CalibrationSimResult:
    """Render a calibration recording with known truth into ``out_dir`` with Mitsuba: ``camera/cam-NNN.png``
    (board views for the intrinsics), ``views/view-NNN_board.png`` + ``_laser.png`` (laser views) and
    ``rig-truth.json``.

    The ``calib-hle`` board is a ChArUco board of 8 × 12 squares of 3 mm with 2.25 mm ``DICT_4X4_50``
    markers.

    Parameters
    ----------
    out_dir : path
        Folder to write into (created).
    preset : str
        The calibration preset (``"calib-hle"``).
    progress : callable, optional
        ``progress(done, total)`` per rendered image.
    **overrides
        Fields of :class:`~vocalgrid.simulator.calibration.CalibrationSimSpec` that replace the preset's,
        e.g. ``camera_views=12, laser_views=8, spp=1``.

    Returns
    -------
    CalibrationSimResult
        The paths written: ``camera_images``, ``laser_views``, ``truth_rig`` (``rig-truth.json``, read it
        with :func:`load_rig`) and ``truth``.

    Examples
    --------
    One board view for the intrinsics and no laser view, at one sample per pixel:

    >>> result = vg.simulate_calibration("calib", camera_views=1, laser_views=0, spp=1)
    >>> [path.name for path in result.camera_images]
    ['cam-000.png']
    >>> vg.read_grey_image(result.camera_images[0]).shape
    (512, 256)
    >>> vg.load_rig(result.truth_rig).grid_shape
    (18, 18)
    """
    import dataclasses

    from vocalgrid.simulator.calibration import calibration_preset
    from vocalgrid.simulator.calibration import simulate_calibration as _simulate

    spec = dataclasses.replace(calibration_preset(preset), **overrides)
    return _simulate(spec, out_dir, progress=progress)


def calibrate_camera(images: Any, board: BoardSpec, **options: Any) -> CameraCalibration:
    """Camera intrinsics and distortion from grey board images.

    Parameters
    ----------
    images : sequence of (H, W) uint8 arrays
        Board views, all of the same size (e.g. read with :func:`read_grey_image`).
    board : BoardSpec
        The calibration board (ChArUco or checkerboard; squares and their size in mm).
    **options
        Options of :func:`vocalgrid.toolkit.calibration.calibrate_camera_from_images`: ``names``,
        ``progress``, ``complete_corners``, ``workers``, ``model`` (``"opencv5"``, ``"opencv8"``,
        ``"fisheye"``, ``"auto"``), ``min_views``, ...

    Returns
    -------
    CameraCalibration
        ``camera`` (:class:`Camera`: focal lengths and principal point in px, distortion), the RMS
        reprojection error ``rms_px`` and per view ``view_rms_px``, ``n_corners`` per view, and the
        standard deviations of the intrinsics.

    Raises
    ------
    CalibrationError
        When too few views show the board (the message names the views).

    Examples
    --------
    Four checkerboard views through a known wide-angle camera, rendered with OpenCV:

    >>> from vocalgrid.toolkit.evaluation.synthetic_boards import (
    ...     ENDOSCOPE_BOARD, wide_angle_checkerboard_views)
    >>> views = wide_angle_checkerboard_views(4, image_size_px=(400, 300), rng=1)
    >>> result = vg.calibrate_camera(views.images, ENDOSCOPE_BOARD, workers=1)
    >>> result.n_corners.tolist()  # the 10 x 7 inner corners in every view
    [70, 70, 70, 70]
    >>> bool(abs(result.camera.fx_px - views.camera.fx_px) < 0.02 * views.camera.fx_px)
    True
    """
    from vocalgrid.toolkit.calibration import calibrate_camera_from_images

    return calibrate_camera_from_images(list(images), board, **options)


def calibrate_lpu(
    views: Any, camera: Camera, board: BoardSpec, grid: tuple[int, int], **options: Any
) -> LaserCalibration:
    """The camera–LPU geometry from board views with the laser grid on.

    Parameters
    ----------
    views : sequence of LaserView
        Board image + laser image of each pose (:func:`read_views` reads a folder of them); at least 3.
    camera : Camera
        The calibrated camera (e.g. :func:`calibrate_camera`'s ``camera``).
    board : BoardSpec
        The calibration board.
    grid : (X, Y)
        Beams of the LPU per axis.
    **options
        Options of :func:`vocalgrid.toolkit.calibration.calibrate_lpu`: ``axes``, ``hint``, ``nominal``,
        ``centring``, ``min_views``, ``progress``, ``complete_corners``.

    Returns
    -------
    LaserCalibration
        ``rig`` (the camera with the fitted parametric LPU), ``rig_beam_lines`` (a free line per beam), the
        per-view observations and the grid index found.

    Raises
    ------
    CalibrationError
        Too few views, or a view whose laser grid is not found (the message names the view).

    Examples
    --------
    Three rendered laser views of the ``calib-hle`` board, calibrated with the true camera:

    >>> from vocalgrid.toolkit.calibration import BoardSpec
    >>> sim = vg.simulate_calibration("calib", camera_views=0, laser_views=3, spp=1)
    >>> views = vg.read_views("calib/views")
    >>> board = BoardSpec(kind="charuco", squares=(8, 12), square_mm=3.0, marker_mm=2.25)
    >>> camera = vg.load_rig(sim.truth_rig).camera
    >>> lpu = vg.calibrate_lpu(views, camera, board, (18, 18))
    >>> lpu.rig.grid_shape
    (18, 18)
    """
    from vocalgrid.toolkit.calibration import calibrate_lpu as _calibrate_lpu

    return _calibrate_lpu(list(views), camera, board, tuple(grid), **options)


def reconstruct(
    labels: LabelledVideo | Any,
    rig: Rig | None = None,
    *,
    fps: float,
    options: FitOptions | None = None,
    rig_as_given: bool = False,
    midline_uv_px: Any = None,
    glottis_mask: Any = None,
) -> Reconstruction:
    """BM5 surfaces of both folds in every frame, and their measurements, from labelled dots.

    The dots are triangulated with the rig the labels were made with: ``rig`` turned by the LPU correction
    the labeller fitted (``labels.lpu_correction_rad``) for :func:`label_video`'s result, the file's own rig
    (the correction included; ``rig`` may be left out, and a warning is issued where it is not ``rig``) for
    :func:`read_labels`'s.

    Parameters
    ----------
    labels : LabelledVideo, Labels or (F, X, Y, 2) float array
        What :func:`label_video` returned (its glottis segmentation guides the fit), labels read from a file
        (:func:`read_labels`), or each beam's dot per frame (px, NaN = none).
    rig : Rig, preset name or rig file path, optional
        The rig the labels were made with; needed for :func:`label_video`'s result and for an array.
    fps : float
        Frame rate (Hz).
    options : FitOptions, optional
        Settings of the surface fit.
    rig_as_given : bool
        Triangulate with ``rig`` as it is (for a file's labels without ``rig``: the file's rig with the
        correction undone).
    midline_uv_px : (F, 2, 2) float array, optional
        For an array of dots: the glottal midline's two end points per frame (px). An array needs this or
        ``glottis_mask``; the labeller's own segmentation is used otherwise.
    glottis_mask : (F, H, W) bool array, optional
        For an array of dots: the glottis pixels per frame (the midline comes from them when
        ``midline_uv_px`` is not given).

    Returns
    -------
    Reconstruction
        ``surfaces`` (both folds' BM5 fits per frame, vocal-fold frame, mm), ``measurements``
        (:class:`Measurements`), the triangulated ``beam_xyz_mm`` (F, X, Y, 3, camera frame, mm; NaN where
        no dot) and the fit's ``confidence``.

    Examples
    --------
    >>> from vocalgrid.toolkit.evaluation.synthetic_video import synthetic_laser_video
    >>> rig = vg.load_rig("hle")
    >>> video = synthetic_laser_video(rig, 6, rng=0)
    >>> recon = vg.reconstruct(vg.label_video(video.frames, rig), rig, fps=video.fps)
    >>> recon.beam_xyz_mm.shape, sorted(recon.surfaces.folds), recon.surfaces.n_frames
    ((6, 18, 18, 3), ['left', 'right'], 6)
    >>> bool(0.0 < recon.measurements.summary["left_ap50_vertical_amplitude_mm"] < 2.0)
    True
    """
    from vocalgrid.toolkit.reconstruction import reconstruct_labels

    rig = _as_rig(rig)
    tracks = getattr(labels, "tracks", None)
    if tracks is None:
        if rig is None:
            raise ValueError("labels given as an array of dots need the rig they were made with")
        if midline_uv_px is None and glottis_mask is None:
            raise ValueError(
                "labels given as an array of dots need the glottal midline (midline_uv_px) or the "
                "glottis masks (glottis_mask): the fit places the folds on either side of it"
            )
        return reconstruct_labels(
            labels, rig, fps=fps, midline_uv_px=midline_uv_px, glottis_mask=glottis_mask, options=options
        )
    rig = _labels_rig(labels, rig, rig_as_given)
    segmentation = labels.segmentation
    return reconstruct_labels(tracks.uv_px, rig, fps=fps, midline_uv_px=segmentation.midline_px,
                              glottis_mask=segmentation.masks, options=options)


def _labels_rig(labels: Any, rig: Rig | None, rig_as_given: bool) -> Rig:
    """The rig to triangulate ``labels`` with (see :func:`reconstruct`)."""
    import warnings

    from vocalgrid.toolkit.labelling import corrected_rig

    correction = tuple(float(v) for v in getattr(labels, "lpu_correction_rad", (0.0, 0.0, 0.0)))
    own = getattr(labels, "rig", None)  # a labels file's: the rig the points were triangulated with
    if own is None and rig is None:
        raise ValueError(
            "labels without a rig of their own (label_video's result) need the rig they were made with"
        )
    if rig_as_given:
        return rig if rig is not None else corrected_rig(own, tuple(-v for v in correction))
    if own is None:
        return corrected_rig(rig, correction)
    if rig is not None:
        from vocalgrid.workflows.reconstruct import same_rig

        if not same_rig(rig, corrected_rig(own, tuple(-v for v in correction))):
            warnings.warn(
                "the labels were made with another rig than the one given: reconstructing with the labels' "
                "rig (rig_as_given=True: with the given one)",
                UserWarning,
                stacklevel=3,
            )
    return own


def measure(surfaces: Reconstruction | SurfaceReconstruction, *, fps: float) -> Measurements:
    """Displacements, amplitudes, phases, velocities and glottal area of fitted surfaces, at 25 / 50 / 75 %
    of the A–P range.

    Parameters
    ----------
    surfaces : Reconstruction or SurfaceReconstruction
        What :func:`reconstruct` returned, or its ``surfaces``.
    fps : float
        Frame rate (Hz), for the velocities, phases and the fundamental frequency.

    Returns
    -------
    Measurements
        ``series``: one (F,) array per ``<fold>_<poi>_<quantity>`` (e.g. ``left_ap50_vertical_mm``, mm, and
        ``..._velocity_mm_per_s``) and ``glottal_area_mm2``; ``summary``: amplitudes (mm), peak velocities
        (mm/s), ``f0_hz`` and phases (rad).

    Examples
    --------
    >>> from vocalgrid.toolkit.evaluation.synthetic_video import synthetic_laser_video
    >>> rig = vg.load_rig("hle")
    >>> video = synthetic_laser_video(rig, 6, rng=0)
    >>> recon = vg.reconstruct(vg.label_video(video.frames, rig), rig, fps=video.fps)
    >>> measurements = vg.measure(recon.surfaces, fps=video.fps)
    >>> measurements.series["left_ap50_vertical_mm"].shape
    (6,)
    >>> key = "left_ap50_vertical_amplitude_mm"
    >>> bool(np.isclose(measurements.summary[key], recon.measurements.summary[key]))
    True
    """
    from vocalgrid.toolkit.reconstruction import SIDES, default_points_of_interest
    from vocalgrid.toolkit.reconstruction import measure as _measure

    fits = getattr(surfaces, "surfaces", surfaces)
    return _measure({n: fits.vertices_vf_mm(n) for n in SIDES}, default_points_of_interest(fits), fps)


def review(
    labels: str | Any,
    frames: str | Any | None = None,
    *,
    rig: Rig | str | Any | None = None,
    port: int = 0,
    save_dir: str | Any | None = None,
    open_browser: bool = False,
) -> Any:
    """Serve the review page (as ``vocalgrid review``) over a labels file and its video, without blocking:
    from a notebook or a script, while you go on working.

    The page is served on 127.0.0.1 at a tokened address, in a background thread. Needs the optional extra
    ``pip install 'vocalgrid[review]'`` (ImportError otherwise).

    Parameters
    ----------
    labels : path or ReviewSession
        A labels file (``.h5``, :func:`label_file` or :func:`write_labels`) or an open
        :class:`~vocalgrid.workflows.review.ReviewSession`.
    frames : path, optional
        The video the labels were made from (default: the one the labels file records).
    rig : Rig, preset name or rig file path, optional
        Triangulate with another rig than the file's.
    port : int
        Port on 127.0.0.1 (0: any free one).
    save_dir : path, optional
        Where the page saves corrected labels (default: the labels file's folder).
    open_browser : bool
        Also open the page in the default web browser.

    Returns
    -------
    ReviewServer
        The running server: ``.url`` (open it, or ``open_browser=True``), ``.session``, ``.close()``; also a
        context manager that closes it.

    Examples
    --------
    >>> from vocalgrid.datasets import write_sequence
    >>> from vocalgrid.toolkit.evaluation.synthetic_video import synthetic_laser_video
    >>> rig = vg.load_rig("hle")
    >>> video = synthetic_laser_video(rig, 4, rng=0)
    >>> _ = write_sequence("video.h5", vg.Sequence(frames=video.frames, fps=video.fps, rig=rig))
    >>> _ = vg.label_file("video.h5", "labels.h5", workers=1)
    >>> with vg.review("labels.h5", "video.h5") as page:
    ...     print(page.url.startswith("http://127.0.0.1:"))
    True
    """
    from vocalgrid.web import open_review

    return open_review(labels, frames, rig=rig, port=port, save_dir=save_dir, open_browser=open_browser)
