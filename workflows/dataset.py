"""Dataset chores on files: validate many sequence files at once, and picture frames of a sequence."""

from __future__ import annotations

import os
from collections.abc import Iterable, Sequence
from pathlib import Path

import numpy as np
from vocalgrid.datasets import SequenceFile, validate_sequence
from vocalgrid.toolkit.visualization import draw_dots_overlay

from .pictures import check_picture_path, write_png

__all__ = ["preview_sequence", "validate_paths"]


def validate_paths(paths: Iterable[os.PathLike[str] | str]) -> list[tuple[Path, list[str]]]:
    """Every sequence file among ``paths`` (folders: their ``*.h5``) with its problems (empty list = valid).

    A folder without sequence files and a path that is not a file are reported as problems of their own.
    Hidden files in a folder (names starting with ``.``, such as temporaries of older versions) are not
    sequence files and are skipped. One broken file never stops the others from being checked.
    """
    results: list[tuple[Path, list[str]]] = []
    for path in map(Path, paths):
        if path.is_dir():
            found = sorted(f for f in path.glob("*.h5") if not f.name.startswith(".") and f.is_file())
            if not found:
                results.append((path, [f"{path}: no sequence files in this folder"]))
            results.extend((f, _problems(f)) for f in found)
        elif path.is_file() or path.suffix == ".h5":
            results.append((path, _problems(path)))
        else:
            results.append((path, [f"{path}: not a sequence file"]))
    return results


def _problems(path: Path) -> list[str]:
    """``validate_sequence``, with anything it did not foresee reported as a problem of this one file."""
    try:
        return validate_sequence(path)
    except (OSError, RuntimeError, KeyError, TypeError, ValueError, AttributeError) as error:
        return [f"{path}: cannot be validated ({type(error).__name__}: {error})"]


def preview_sequence(
    sequence: os.PathLike[str] | str, frames: Sequence[int], out: os.PathLike[str] | str, *, scale: int = 2
) -> Path:
    """A picture of ``frames`` side by side, each plain and (for simulated sequences) with its true dots over
    the true label map; written to ``out`` (the suffix picks PNG or JPEG)."""
    import cv2

    if not 1 <= scale <= 8:
        raise ValueError(f"scale must lie in 1..8, got {scale}")
    check_picture_path(out)  # before any reading or drawing
    tiles = []
    with SequenceFile(sequence) as seq:
        for f in frames:
            if not 0 <= f < seq.n_frames:
                raise ValueError(f"frame {f} is outside 0..{seq.n_frames - 1} of {sequence}")
            frame = seq.frame(f)
            plain = cv2.resize(
                np.repeat(frame[..., None], 3, -1), None, fx=scale, fy=scale, interpolation=cv2.INTER_NEAREST
            )
            if seq.has_truth:
                overlay = draw_dots_overlay(
                    frame,
                    seq.truth("beam_uv_px", f),
                    grid_shape=seq.rig.grid_shape,
                    labels=seq.truth("labels", f),
                    scale=scale,
                )
                tiles.append(np.hstack([plain, overlay]))
            else:
                tiles.append(plain)
    return write_png(out, np.hstack(tiles) if len(tiles) > 1 else tiles[0])
