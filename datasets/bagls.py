"""Export frames and glottis masks in the file layout of BAGLS (Gómez et al., "BAGLS, a multihospital
Benchmark for Automatic Glottis Segmentation", Sci. Data 7, 186, 2020), so glottis segmenters can be
trained on simulated data.

Per frame ``N`` (a running index over all exported frames): ``N.png`` the frame (8-bit grey), ``N_seg.png``
the glottis mask (0 background, 255 glottis) and ``N.meta`` a JSON object describing the frame. BAGLS'
own metadata names the recording (camera, light source, subject); ours names the simulated sequence,
its frame, seed and rig, and marks the data as synthetic.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from .files import OutputPathError, atomic_path, check_output_folder, write_json
from .images import write_image_file
from .sequence import LABEL_CODES, SequenceFile

__all__ = ["export_bagls"]


def export_bagls(
    sequence_paths: list[os.PathLike[str] | str],
    out_dir: os.PathLike[str] | str,
    *,
    every: int = 1,
    start_index: int = 0,
    overwrite: bool = False,
) -> int:
    """Write every ``every``-th frame of the sequences as ``N.png``, ``N_seg.png``, ``N.meta``.

    Returns the number of frames written; ``N`` starts at ``start_index`` (to append to an existing export).
    Files of those names already in ``out_dir`` (an earlier export) are refused before anything is written
    (:class:`OutputPathError`, saying how many and which) unless ``overwrite``.

    Each frame gives ``N.png`` (the grey frame, uint8), ``N_seg.png`` (glottis mask: 255 glottis, 0
    elsewhere, H × W) and ``N.meta`` (JSON: image height and width in px, frame rate in Hz, video ID = the
    sequence's file stem, frame index, glottal area in px, seed, grid shape).

    Parameters
    ----------
    sequence_paths : list of str or os.PathLike
        Sequence ``.h5`` files with ground truth, exported in this order.
    out_dir : str or os.PathLike
        The export folder; created if missing.
    every : int
        Keyword-only: frame step (≥ 1): frames 0, ``every``, 2·``every``, ... of each sequence.
    start_index : int
        Keyword-only: number ``N`` of the first file written.
    overwrite : bool
        Keyword-only: replace files of the same names instead of refusing them.

    Returns
    -------
    int
        The number of frames written.

    Raises
    ------
    ValueError
        ``every`` < 1, or a sequence holds no ground truth (files of earlier sequences stay written).
    OutputPathError
        ``out_dir`` is not a writable folder, or files of the names to write exist and not ``overwrite``.
    """
    if every < 1:
        raise ValueError(f"every must be at least 1, got {every}")
    out = check_output_folder(out_dir)  # an existing file there is refused and left as it is
    if not overwrite:
        total = 0
        for sequence_path in sequence_paths:
            with SequenceFile(sequence_path) as seq:
                total += len(range(0, seq.n_frames, every))
        names = [
            f"{n}{end}"
            for n in range(start_index, start_index + total)
            for end in (".png", "_seg.png", ".meta")
        ]
        there = [name for name in names if (out / name).exists() or (out / name).is_symlink()]
        if there:
            raise OutputPathError(
                out,
                f"holds {len(there)} of the {len(names)} files this export writes (e.g. {there[0]}, an "
                "earlier export's?): rerun with --overwrite to replace them, --start N to number the new "
                "files after them, or choose another --out (nothing was written)",
            )
    index = start_index
    for sequence_path in sequence_paths:
        with SequenceFile(sequence_path) as seq:
            if not seq.has_truth:
                raise ValueError(
                    f"{sequence_path}: holds no ground-truth labels, so there is no glottis mask to export"
                )
            height, width = seq.rig.camera.image_shape
            for f in range(0, seq.n_frames, every):
                frame = seq.frame(f)
                mask = np.where(seq.truth("labels", f) == LABEL_CODES["glottis"], 255, 0).astype(np.uint8)
                atomic_path(out / f"{index}.png", lambda tmp, image=frame: _imwrite(tmp, image))
                atomic_path(out / f"{index}_seg.png", lambda tmp, image=mask: _imwrite(tmp, image))
                meta = {
                    "Image height": height,
                    "Image width": width,
                    "Frame rate": seq.fps,
                    "Video ID": Path(sequence_path).stem,
                    "Frame index": f,
                    "Glottal area px": float(np.count_nonzero(mask)),
                    "Source": "vocalgrid simulator (synthetic)",
                    "Seed": seq.provenance.get("seed"),
                    "Grid": list(seq.rig.grid_shape),
                }
                write_json(out / f"{index}.meta", meta, indent=1)
                index += 1
    return index - start_index


def _imwrite(path: Path, image: np.ndarray) -> None:
    if not write_image_file(path, image):
        raise ValueError(f"OpenCV could not write {path}")
