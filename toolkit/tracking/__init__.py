"""Label propagation over a video and per-frame triangulation of the labelled dots; the whole labelling
pipeline of a video (:func:`label_video`)."""

from .pipeline import Anchor, LabelledVideo, LabelSink, StreamedLabels, label_video, label_video_stream
from .rays import RayTable
from .tracker import Tracks, track_labels, track_labels_streamed, triangulate_tracks

__all__ = [
    "Anchor",
    "RayTable",
    "Tracks",
    "track_labels",
    "triangulate_tracks",
    "LabelledVideo",
    "label_video",
    "track_labels_streamed",
    "label_video_stream",
    "LabelSink",
    "StreamedLabels",
]
