"""Draw the labels ``vocalgrid``'s labeller gives one real frame, to look at them before trusting numbers.

    python scripts/draw_real_labels.py tests/data/hle/CF_gray_inpainted.png --rig hle --out cf-labels.png
    python scripts/draw_real_labels.py FRAME.png --rig hle --out crop.png --scale 5 --crop 140 190 256 280

Each detected dot gets a circle: coloured by its grid index (neighbouring beams get clearly different
colours), a grey cross when unlabelled; the dots of every ``--text-every``-th column and row carry their index
``x,y``. The frame is contrast-equalised (CLAHE) and upscaled ``--scale`` times (pixel centres kept: a dot at
``(u, v)`` is drawn at ``((u + 0.5)·s − 0.5, (v + 0.5)·s − 0.5)``). The label-free lattice measures
(:func:`vocalgrid.toolkit.evaluation.lattice.score_lattice`) are printed. An ambiguous frame (no labels)
is drawn with its detections only.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import cv2
import numpy as np


def draw(image: np.ndarray, uv_px: np.ndarray, beam_xy: np.ndarray, *, scale: int = 3, text_every: int = 1,
         crop: tuple[int, int, int, int] | None = None) -> np.ndarray:
    """The upscaled picture (BGR) of ``image`` with dots ``uv_px`` (M, 2) and their ``beam_xy`` (M, 2; -1 =
    none) (:func:`vocalgrid.toolkit.visualization.overlays.draw_labelled_dots`, a colour per grid index)."""
    from vocalgrid.toolkit.visualization.overlays import draw_labelled_dots

    big = cv2.cvtColor(
        draw_labelled_dots(image, uv_px, beam_xy, scale=scale, text_every=text_every, colour_by="index"),
        cv2.COLOR_RGB2BGR,
    )
    if crop is not None:
        u0, v0, u1, v1 = crop
        big = big[v0 * scale : v1 * scale, u0 * scale : u1 * scale]
    return big


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("frame", type=Path, help="one grey (or colour) frame")
    parser.add_argument("--rig", default="hle", help="rig JSON or preset (default hle)")
    parser.add_argument("--out", type=Path, required=True, help="output picture (.png / .jpg)")
    parser.add_argument("--scale", type=int, default=3)
    parser.add_argument(
        "--text-every",
        type=int,
        default=1,
        help="write the index of the dots of every n-th grid column and row",
    )
    parser.add_argument(
        "--crop", type=int, nargs=4, metavar=("U0", "V0", "U1", "V1"), help="frame pixels to keep"
    )
    args = parser.parse_args(argv)

    from vocalgrid.datasets import load_rig
    from vocalgrid.datasets.images import read_image_file, write_image_file
    from vocalgrid.toolkit.evaluation.lattice import score_lattice
    from vocalgrid.toolkit.tracking import label_video

    image = read_image_file(args.frame, cv2.IMREAD_GRAYSCALE)
    if image is None:
        print(f"cannot read {args.frame}", file=sys.stderr)
        return 2
    rig = load_rig(args.rig)
    try:
        result = label_video(image[None], rig)
    except ValueError as error:
        from vocalgrid.toolkit.detection import detect_dots, estimate_dot_spacing_px

        print(f"not labelled: {error}", file=sys.stderr)
        dots = detect_dots(image, spacing_px=estimate_dot_spacing_px(image, rig=rig)).uv_px
        picture = draw(image, dots, np.full((len(dots), 2), -1), scale=args.scale, crop=args.crop)
    else:
        dots = result.dots[result.tracks.start_frame].uv_px
        beam = result.start_beam_index
        xy = np.where(beam[:, None] >= 0, np.stack(np.divmod(beam, rig.grid_shape[1]), axis=1), -1)
        score = score_lattice(dots, xy, result.start_xyz_mm[:, 2])
        print(
            f"{args.frame.name}: {len(dots)} detected, {score.n_labelled} labelled, consistency "
            f"{score.consistency:.3f}, smoothness {score.smoothness:.3f}, median depth "
            f"{score.median_depth_mm:.1f} mm, offset confidence {result.offset_confidence:.2f}"
        )
        picture = draw(image, dots, xy, scale=args.scale, text_every=args.text_every, crop=args.crop)
    write_image_file(args.out, picture)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
