"""Dense vocal-fold surfaces from triangulated laser dots: the BM5 model, its fit and measurements.

- :mod:`~vocalgrid.toolkit.reconstruction.bm5` — the M5 profile as a cubic tensor-product B-spline surface.
- :mod:`~vocalgrid.toolkit.reconstruction.alignment` — the vocal-fold frame (glottal plane and midline).
- :mod:`~vocalgrid.toolkit.reconstruction.fitting` — control-point fits of both folds over a sequence.
- :mod:`~vocalgrid.toolkit.reconstruction.outline` — the folds' visible region in the video.
- :mod:`~vocalgrid.toolkit.reconstruction.confidence` — per vertex: distance to the nearest dot, seen or not.
- :mod:`~vocalgrid.toolkit.reconstruction.measurements` — displacements, amplitudes, phases, glottal area.
- :mod:`~vocalgrid.toolkit.reconstruction.pipeline` — labelled dots → points → surfaces → measurements.
"""

from .alignment import FoldFrames, align_sequence, midlines_from_masks
from .bm5 import BM5Model, grid_faces
from .confidence import StreamedConfidence, VertexConfidence, vertex_confidence
from .fitting import (
    SIDES,
    FitOptions,
    FoldFit,
    SurfaceReconstruction,
    build_template,
    fit_fold,
    fit_sequence,
    glottal_edges,
)
from .measurements import (
    Measurements,
    PointsOfInterest,
    default_points_of_interest,
    fold_measurements,
    fundamental,
    glottal_area_mm2,
    measure,
)
from .outline import fold_regions
from .pipeline import Reconstruction, reconstruct_labels, triangulate_labels

__all__ = [
    "SIDES",
    "BM5Model",
    "FitOptions",
    "FoldFit",
    "FoldFrames",
    "Measurements",
    "PointsOfInterest",
    "Reconstruction",
    "SurfaceReconstruction",
    "VertexConfidence",
    "align_sequence",
    "build_template",
    "default_points_of_interest",
    "fit_fold",
    "fit_sequence",
    "fold_regions",
    "fold_measurements",
    "fundamental",
    "glottal_area_mm2",
    "glottal_edges",
    "grid_faces",
    "measure",
    "midlines_from_masks",
    "reconstruct_labels",
    "triangulate_labels",
    "vertex_confidence",
    "StreamedConfidence",
]

