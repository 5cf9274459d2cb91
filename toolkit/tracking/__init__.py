"""Label propagation over a video and per-frame triangulation of the labelled dots; the whole labelling
pipeline of a video (:func:`label_video`)."""

from .pipeline import LabelledVideo, label_video
from .rays import RayTable
from .tracker import Tracks, track_labels, triangulate_tracks

__all__ = ["RayTable", "Tracks", "track_labels", "triangulate_tracks", "LabelledVideo", "label_video"]
