"""Draw the labels ``vocalgrid``'s labeller gives one real frame, to look at them before trusting numbers.

    python scripts/draw_real_labels.py tests/data/hle/CF_gray_inpainted.png --rig hle --out cf-labels.png
    python scripts/draw_real_labels.py FRAME.png --rig hle --out crop.png --scale 5 --crop 140 190 256 280

Each detected dot gets a circle: coloured by its grid index (neighbouring beams get clearly different
colours), grey when unlabelled; every ``--text-every``-th labelled dot carries its index ``x,y``. The
frame is contrast-equalised (CLAHE) and upscaled ``--scale`` times (pixel centres kept: a dot at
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


def colour_of(x: int, y: int) -> tuple[int, int, int]:
    """A BGR colour per grid index; one step in x or y moves the hue far."""
    hue = int((x * 47 + y * 97) % 180)
    b, g, r = cv2.cvtColor(np.uint8([[[hue, 230, 255]]]), cv2.COLOR_HSV2BGR)[0, 0]
    return int(b), int(g), int(r)


def draw(image: np.ndarray, uv_px: np.ndarray, beam_xy: np.ndarray, *, scale: int = 3, text_every: int = 1,
         crop: tuple[int, int, int, int] | None = None) -> np.ndarray:
    """The upscaled picture (BGR) of ``image`` with dots ``uv_px`` (M, 2) and their ``beam_xy`` (M, 2; -1 = none)."""
    equalised = cv2.createCLAHE(clipLimit=2.0, tileGridSize=(8, 8)).apply(image)
    big = cv2.cvtColor(cv2.resize(equalised, None, fx=scale, fy=scale, interpolation=cv2.INTER_CUBIC), cv2.COLOR_GRAY2BGR)
    labelled = np.flatnonzero(np.all(beam_xy >= 0, axis=1))
    text = set(labelled[::max(text_every, 1)].tolist())
    for i, (u, v) in enumerate(uv_px):
        centre = (int(round((u + 0.5) * scale - 0.5)), int(round((v + 0.5) * scale - 0.5)))
        if beam_xy[i, 0] < 0:
            cv2.circle(big, centre, scale + 1, (140, 140, 140), 1, cv2.LINE_AA)
            continue
        colour = colour_of(int(beam_xy[i, 0]), int(beam_xy[i, 1]))
        cv2.circle(big, centre, scale + 2, colour, 2, cv2.LINE_AA)
        if i in text:
            cv2.putText(big, f"{beam_xy[i, 0]},{beam_xy[i, 1]}", (centre[0] + scale + 1, centre[1] - scale - 1),
                        cv2.FONT_HERSHEY_PLAIN, 0.25 * scale, colour, 1, cv2.LINE_AA)
    if crop is not None:
        u0, v0, u1, v1 = crop
        big = big[v0 * scale : v1 * scale, u0 * scale : u1 * scale]
    return big


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("frame", type=Path, help="one grey (or colour) frame")
    parser.add_argument("--rig", default="hle", help="rig JSON or preset (default hle)")
    parser.add_argument("--out", type=Path, required=True, help="output picture (.png / .jpg)")
    parser.add_argument("--scale", type=int, default=3)
    parser.add_argument("--text-every", type=int, default=1, help="write the index of every n-th labelled dot")
    parser.add_argument("--crop", type=int, nargs=4, metavar=("U0", "V0", "U1", "V1"), help="frame pixels to keep")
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
        print(f"{args.frame.name}: {len(dots)} detected, {score.n_labelled} labelled, consistency {score.consistency:.3f}, "
              f"smoothness {score.smoothness:.3f}, median depth {score.median_depth_mm:.1f} mm, "
              f"offset confidence {result.offset_confidence:.2f}")
        picture = draw(image, dots, xy, scale=args.scale, text_every=args.text_every, crop=args.crop)
    write_image_file(args.out, picture)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
