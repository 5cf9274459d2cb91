"""Types of ``import vocalgrid`` for editors and type checkers: the package imports its names on first use
(``_LAZY`` in ``__init__.py``), so without this stub they would see none of them.

Every public name is here: the lazily imported ones as re-exports of where they live, the functions defined in
``__init__.py`` with their signatures. ``tests/test_public_api.py`` checks the stub against ``__all__`` and
``_LAZY``.
"""

import os
from collections.abc import Callable, Iterable
from typing import Any

import numpy as np

from vocalgrid.datasets import FileFormatError as FileFormatError
from vocalgrid.datasets.images import read_grey_image as read_grey_image
from vocalgrid.datasets.images import read_grey_image as read_image  # old name, kept for one release
from vocalgrid.datasets.labels import Labels as Labels
from vocalgrid.datasets.labels import read_labels as read_labels
from vocalgrid.datasets.labels import write_labels as write_labels
from vocalgrid.datasets.rig_files import write_rig_json as write_rig
from vocalgrid.datasets.sequence import Sequence as Sequence
from vocalgrid.datasets.sequence import read_sequence as read_sequence
from vocalgrid.datasets.surfaces import SurfacesFile as SurfacesFile
from vocalgrid.datasets.surfaces import read_surfaces as read_surfaces
from vocalgrid.datasets.video import Video as Video
from vocalgrid.datasets.video import open_video as open_video
from vocalgrid.simulator.calibration import CalibrationSimResult as CalibrationSimResult
from vocalgrid.toolkit.calibration import BoardSpec as BoardSpec
from vocalgrid.toolkit.calibration import CameraCalibration as CameraCalibration
from vocalgrid.toolkit.calibration import LaserCalibration as LaserCalibration
from vocalgrid.toolkit.calibration import LaserView as LaserView
from vocalgrid.toolkit.calibration.rig import RigCalibration as RigCalibration
from vocalgrid.toolkit.calibration.rig import calibrate_rig as calibrate_rig
from vocalgrid.toolkit.detection import Dots as Dots
from vocalgrid.toolkit.detection import detect_dots as detect_dots
from vocalgrid.toolkit.evaluation.labelling import LabellingScore as LabellingScore
from vocalgrid.toolkit.evaluation.labelling import score_labelling_frame as score_labelling
from vocalgrid.toolkit.evaluation.labelling import score_labelling_frame as score_labelling_frame
from vocalgrid.toolkit.evaluation.labelling import score_labelling_video as labelling_scores
from vocalgrid.toolkit.evaluation.labelling import score_labelling_video as score_labelling_video
from vocalgrid.toolkit.evaluation.segmentation import SegmentationScore as SegmentationScore
from vocalgrid.toolkit.evaluation.segmentation import score_segmentation as score_segmentation
from vocalgrid.toolkit.geometry import RIG_PRESETS as RIG_PRESETS
from vocalgrid.toolkit.geometry import Camera as Camera
from vocalgrid.toolkit.geometry import Plane as Plane
from vocalgrid.toolkit.geometry import Rig as Rig
from vocalgrid.toolkit.labelling import Correspondence as Correspondence
from vocalgrid.toolkit.reconstruction import FitOptions as FitOptions
from vocalgrid.toolkit.reconstruction import Measurements as Measurements
from vocalgrid.toolkit.reconstruction import Reconstruction as Reconstruction
from vocalgrid.toolkit.reconstruction import SurfaceReconstruction as SurfaceReconstruction
from vocalgrid.toolkit.segmentation import GlottisSegmentation as GlottisSegmentation
from vocalgrid.toolkit.segmentation import segment_glottis as segment_glottis
from vocalgrid.toolkit.tracking import LabelledVideo as LabelledVideo
from vocalgrid.workflows.calibrate import read_views as read_views
from vocalgrid.workflows.label import LabelSummary as LabelSummary
from vocalgrid.workflows.label import label_file as label_file
from vocalgrid.workflows.reconstruct import ReconstructResult as ReconstructResult
from vocalgrid.workflows.reconstruct import reconstruct as reconstruct_file

__version__: str

__all__ = [
    "BoardSpec", "CalibrationSimResult", "Camera", "CameraCalibration", "Correspondence", "Dots",
    "FileFormatError", "FitOptions", "GlottisSegmentation", "LabelSummary", "LabelledVideo", "LabellingScore",
    "Labels", "LaserCalibration", "LaserView", "Measurements", "Plane", "RIG_PRESETS", "ReconstructResult",
    "Reconstruction", "Rig", "RigCalibration", "SegmentationScore", "Sequence", "SurfaceReconstruction",
    "SurfacesFile", "Video", "__version__", "calibrate_camera", "calibrate_lpu", "calibrate_rig",
    "detect_dots", "label_file", "label_frame", "label_video", "labelling_scores", "load_rig", "measure",
    "open_video", "read_grey_image", "read_image", "read_labels", "read_sequence", "read_surfaces",
    "read_views", "reconstruct", "reconstruct_file", "review", "score_labelling", "score_labelling_frame",
    "score_labelling_video", "score_segmentation", "segment_glottis", "simulate", "simulate_calibration",
    "write_labels", "write_rig",
]

_Path = str | os.PathLike[str]

def load_rig(
    rig: _Path | None = None,
    *,
    camera: _Path | None = None,
    laser: _Path | None = None,
    image_size_px: tuple[int, int] | None = None,
) -> Rig: ...
def label_frame(uv_px: np.ndarray, rig: Rig | str | _Path, **options: Any) -> Correspondence: ...
def label_video(frames: np.ndarray, rig: Rig | str | _Path, **options: Any) -> LabelledVideo: ...
def simulate(
    spec: str | _Path = "invivo-hle",
    *,
    index: int = 0,
    frames: int | None = None,
    seed: int | None = None,
    out_path: _Path | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> Sequence: ...
def simulate_calibration(
    out_dir: _Path, *, preset: str = "calib-hle", progress: Callable[[int, int], None] | None = None,
    **overrides: Any
) -> CalibrationSimResult: ...
def calibrate_camera(images: Iterable[np.ndarray], board: BoardSpec, **options: Any) -> CameraCalibration: ...
def calibrate_lpu(
    views: Iterable[LaserView], camera: Camera, board: BoardSpec, grid: tuple[int, int], **options: Any
) -> LaserCalibration: ...
def reconstruct(
    labels: LabelledVideo | Labels | np.ndarray,
    rig: Rig | str | _Path | None = None,
    *,
    fps: float,
    options: FitOptions | None = None,
    rig_as_given: bool = False,
    midline_uv_px: np.ndarray | None = None,
    glottis_mask: np.ndarray | None = None,
) -> Reconstruction: ...
def measure(surfaces: Reconstruction | SurfaceReconstruction, *, fps: float) -> Measurements: ...
def review(
    labels: _Path | Any,
    frames: _Path | None = None,
    *,
    rig: Rig | str | _Path | None = None,
    port: int = 0,
    save_dir: _Path | None = None,
    open_browser: bool = False,
) -> Any: ...
