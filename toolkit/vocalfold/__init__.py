"""Vocal-fold shape models shared by the simulator and the reconstruction (pure numpy).

- :mod:`~vocalgrid.toolkit.vocalfold.m5` — Scherer's M5 coronal profile: exact lines and arcs,
  arclength parametrisation, dense sampling and named landmarks.
"""

from .m5 import ArcSegment, Landmark, LineSegment, M5Landmarks, M5Profile, Segment

__all__ = ["ArcSegment", "Landmark", "LineSegment", "M5Landmarks", "M5Profile", "Segment"]
