"""Which rig a file is labelled with: a rig named by the user (a Rig, a preset name, a rig file), the rig
stored with the video, or the HLE calibration pair found beside it. Shared by ``label`` and ``rig fit``."""

from __future__ import annotations

import os
from pathlib import Path

from vocalgrid.toolkit.geometry import Rig

__all__ = ["as_rig", "resolve_rig"]


def as_rig(rig: Rig | os.PathLike[str] | str | None) -> Rig | None:
    """``rig`` as a :class:`Rig`: a Rig as it is, a preset name (``"hle"``) or a rig file path loaded as the
    commands' ``--rig`` loads it (:func:`vocalgrid.datasets.load_rig`), None as None.

    Raises
    ------
    TypeError
        For anything else.
    """
    if rig is None or isinstance(rig, Rig):
        return rig
    if isinstance(rig, (str, os.PathLike)):
        from vocalgrid.datasets import load_rig

        return load_rig(rig)
    raise TypeError(
        f"rig must be a Rig, a preset name (e.g. 'hle') or the path of a rig file, got {type(rig).__name__}"
    )


def resolve_rig(input_path: Path, video_rig: Rig | None, image_shape: tuple[int, int], rig: Rig | None = None,
                rig_source: str | None = None) -> tuple[Rig, str]:
    """The rig to label with: the given one, else the one stored with the video, else the HLE calibration
    pair found beside the video (its folder or the two above).

    Raises ``ValueError`` when the given rig's grid differs from the stored one, and
    :class:`~vocalgrid.datasets.hle_dataset.RigNotFoundError` when there is no rig at all.
    """
    if rig is not None:
        if video_rig is not None and video_rig.grid_shape != rig.grid_shape:
            raise ValueError(
                f"rig/grid mismatch: {input_path} was recorded with a "
                f"{video_rig.grid_shape[0]}x{video_rig.grid_shape[1]} grid but the given rig has "
                f"{rig.grid_shape[0]}x{rig.grid_shape[1]}"
            )
        return rig, rig_source or "given"
    if video_rig is not None:
        return video_rig, f"stored in {input_path}"
    from vocalgrid.datasets.hle_dataset import rig_beside

    return rig_beside(input_path, image_shape)
