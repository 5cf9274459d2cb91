"""The demo (``vocalgrid demo``): the whole chain on the embedded default, with an HTML report.

1. the HLE rig (embedded preset) is summarised and written in both calibration layouts;
2. a realistic in-vivo video (the ``invivo-real`` spec) is simulated with it (Mitsuba, CPU) with complete
   ground truth, and shown beside a real HLE frame;
3. our labeller labels the dots (glottis segmentation, detection, correspondence on the most-closed
   frame, tracking) and triangulates them;
4. the BM5 fold surfaces are reconstructed and measured;
5. every step is scored against the simulator's truth, and ``report.html`` shows pictures, scores and
   timings.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
from vocalgrid.datasets import load_rig, read_sequence, write_hle_pair, write_rig_json
from vocalgrid.datasets.images import real_sample_frame
from vocalgrid.datasets.files import check_output_folder, refuse_links_out_of
from vocalgrid.toolkit.visualization import draw_dots_overlay, draw_grid_overlay

from .chain import CHAIN_STAGES, ChainResult, run_chain
from .pictures import write_gif, write_png
from .reconstruct import OUTPUT_FOLDERS
from .report import Heading, Paragraph, Picture, Table, write_html_report

__all__ = ["DEMO_SPEC", "DemoResult", "run_demo"]

#: The benchmark spec whose first video the demo simulates: the realistic in-vivo one (issue 25).
DEMO_SPEC = "invivo-real"


def _overlay(
    frame: np.ndarray, uv_px: np.ndarray, glottis: np.ndarray, grid_shape: tuple[int, int], *, scale: int = 2
) -> np.ndarray:
    """The frame with the labelled dots (coloured by grid index) and the segmented glottis outlined."""
    image = draw_dots_overlay(frame, uv_px, grid_shape=grid_shape, scale=scale)
    contours, _ = cv2.findContours(glottis.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    scale = image.shape[0] // frame.shape[0]
    cv2.drawContours(image, [c * scale + scale // 2 for c in contours], -1, (80, 160, 255), 1, cv2.LINE_AA)
    return image


@dataclass(frozen=True)
class DemoResult:
    """What :func:`run_demo` wrote and measured: ``rows`` are (stage, result, seconds) of the summary
    table."""

    report: Path
    rows: list[tuple[str, str, float | str]]
    seconds: dict[str, float]
    chain: ChainResult


def run_demo(
    out: os.PathLike[str] | str,
    *,
    frames: int = 100,
    progress: Callable[[str, int, int], None] | None = None,
) -> DemoResult:
    """Simulate ``frames`` frames of :data:`DEMO_SPEC` with the HLE rig, label, reconstruct and score them;
    write ``out/report.html``.

    ``progress(stage, done, total)`` reports the simulation (stage ``"simulate"``, per frame) and the chain
    (stage ``"chain: <step>"``, per step).
    """
    from vocalgrid.simulator.generate import simulate_sequence
    from vocalgrid.simulator.spec import load_benchmark

    if frames < 20:
        raise ValueError(
            f"the demo needs at least 20 frames (a vibration cycle at 180 Hz is 22 frames), got {frames}"
        )
    out = check_output_folder(out)
    refuse_links_out_of(
        out, ("reconstruction",) + tuple(f"reconstruction/{name}" for name in OUTPUT_FOLDERS)
    )  # never through a link out of --out
    seconds: dict[str, float] = {}

    def report(stage: str, done: int, total: int) -> None:
        if progress is not None:
            progress(stage, done, total)

    rig = load_rig("preset:hle")
    write_rig_json(rig, out / "rig.json")
    write_hle_pair(rig, out / "camera_calibration.json", out / "laser_calibration.json")
    write_png(out / "grid_overlay.png", draw_grid_overlay(rig, depths_mm=(50.0, 80.0)))

    sequence = load_benchmark(f"spec:{DEMO_SPEC}", frames=frames).sequences[0]
    video_path = out / f"{sequence.name}.h5"
    tick = time.perf_counter()
    simulated = simulate_sequence(sequence.spec, seed=sequence.seed, out_path=video_path, name=sequence.name,
                                  progress=lambda done, total: report("simulate", done, total))
    seconds["simulate"] = time.perf_counter() - tick

    steps = list(CHAIN_STAGES)
    chain = run_chain(
        video_path, out, progress=lambda step: report(f"chain: {step}", steps.index(step), len(steps))
    )
    report("chain: done", len(steps), len(steps))
    seconds.update({k: v for k, v in chain.seconds.items() if "/" not in k})

    data = read_sequence(video_path)
    tracks, segmentation = chain.labelled.tracks, chain.labelled.segmentation
    area = data.gt["glottal_area_mm2"]
    closed, opened = tracks.start_frame, int(np.argmax(area))
    pictures = {
        "beside_real": out / "simulated_beside_real.png",
        "labelled": out / "labelled_frames.png",
        "truth": out / "simulated_frames.png",
        "animation": out / "labelled_cycle.gif",
    }
    real = real_sample_frame()
    gap = np.full((data.frames.shape[1], 8), 255, np.uint8)
    side = (
        np.hstack([data.frames[opened], gap, real])
        if real.shape == data.frames.shape[1:]
        else data.frames[opened]
    )
    write_png(
        pictures["beside_real"], np.repeat(np.repeat(np.stack([side] * 3, axis=-1), 2, axis=0), 2, axis=1)
    )
    write_png(
        pictures["labelled"],
        np.hstack(
            [
                _overlay(data.frames[f], tracks.uv_px[f], segmentation.masks[f], rig.grid_shape)
                for f in (closed, opened)
            ]
        ),
    )
    write_png(
        pictures["truth"],
        np.hstack(
            [
                draw_dots_overlay(
                    data.frames[f],
                    data.gt["beam_uv_px"][f],
                    grid_shape=rig.grid_shape,
                    labels=data.gt["labels"][f],
                )
                for f in (closed, opened)
            ]
        ),
    )
    cycle = range(max(closed - 12, 0), min(closed + 12, data.n_frames), 2)  # about one cycle around closure
    write_gif(
        pictures["animation"],
        [
            _overlay(data.frames[f], tracks.uv_px[f], segmentation.masks[f], rig.grid_shape, scale=1)
            for f in cycle
        ],
        duration_ms=120,
    )

    scores = chain.scores
    lab, det, seg = scores["labelling"], scores["detection"], scores["segmentation"]
    surface = scores["reconstruction"]["surface"]["both"]
    measurement_errors = scores["reconstruction"]["measurements"].get("abs_error", {})
    recon_dir = chain.paths["reconstruction"]
    summary_rows = [
        [
            "simulate",
            f"{frames} frames, {simulated.frames_per_s:.1f} frames/s after set-up",
            seconds["simulate"],
        ],
        [
            "label (segment, detect, correspond, track, triangulate)",
            f"L1 {lab['l1_mean']:.3f}, coverage {100 * lab['coverage']:.1f} %, wrong labels "
            f"{100 * lab['wrong_label_rate']:.2f} %",
            seconds["label"],
        ],
        [
            "  dot detection",
            f"P / R / F1 at 2 px {det['2px']['precision']:.3f} / {det['2px']['recall']:.3f} / "
            f"{det['2px']['f1']:.3f}, error {det['2px']['mean_error_px']:.2f} px",
            "",
        ],
        ["  glottis segmentation", f"IoU {seg['iou']:.3f}, Dice {seg['dice']:.3f}", ""],
        [
            "  triangulation",
            f"{scores['triangulation']['triangulated_per_frame']:.0f} points/frame, reprojection "
            f"{scores['triangulation']['mean_residual_px']:.2f} px",
            "",
        ],
        [
            "reconstruct (BM5 fit, measurements, pictures)",
            f"surface error mean {surface['mean_mm']:.3f} mm, P95 {surface['p95_mm']:.3f} mm; fit "
            f"{chain.seconds['reconstruct/fit']:.2f} s",
            seconds["reconstruct"],
        ],
        ["score surfaces", "point-to-surface both ways against the true meshes", seconds["score surfaces"]],
    ]
    blocks = [
        Paragraph(
            f"Sequence {sequence.name} of the realistic in-vivo spec {DEMO_SPEC}: the HLE rig (18 × 18 "
            f"beams), {frames} frames at 4000 fps, seed {sequence.seed}; labels by our labeller ('ours'), "
            "surfaces by the BM5 fit. Every number below is measured against the simulator's ground truth."
        ),
        Picture(
            pictures["beside_real"],
            f"left: simulated frame {opened} (the most open); right: a real in-vivo frame of the HLE "
            "dataset (CF, its manual labels inpainted; MIT), the kind of recording the simulator imitates",
        ),
        Table(["stage", "result", "seconds"], summary_rows, caption="summary"),
        Heading("The simulated video and its ground truth"),
        Picture(
            pictures["truth"],
            f"frames {closed} (most closed) and {opened} (most open): the true dot positions over the true "
            "label map",
        ),
        Picture(
            out / "grid_overlay.png",
            "the rig: each beam's epipolar segment over 40–90 mm, dots at 50 mm (filled) and 80 mm (rings)",
            width_px=256,
        ),
        Heading("Labelling"),
        Picture(
            pictures["labelled"],
            f"our labels (colour = grid index) and segmented glottis (blue outline) in frames {closed} and "
            f"{opened}",
        ),
        Picture(pictures["animation"], "a vibration cycle with our labels"),
        Table(
            ["score", "value"],
            [
                ["L1 grid error, all frames", lab["l1_mean"]],
                ["coverage of visible dots", lab["coverage"]],
                ["dots with a wrong beam", lab["wrong_label_rate"]],
                ["labelled frame", int(lab["labelled_frame"])],
                ["labelled frame: L1 over 20 ROIs", lab["labelled_frame_l1_roi"]],
                [
                    "detection precision / recall / F1 at 1 px",
                    f"{det['1px']['precision']:.3f} / {det['1px']['recall']:.3f} / {det['1px']['f1']:.3f}",
                ],
                [
                    "detection precision / recall / F1 at 2 px",
                    f"{det['2px']['precision']:.3f} / {det['2px']['recall']:.3f} / {det['2px']['f1']:.3f}",
                ],
                ["glottis IoU / Dice", f"{seg['iou']:.3f} / {seg['dice']:.3f}"],
            ],
        ),
        Heading("Reconstruction"),
        *[
            Picture(p, f"fitted surfaces, frame {p.stem.split('_')[-1].lstrip('0') or '0'}", width_px=420)
            for p in sorted(recon_dir.glob("render_*.png"))
        ],
        *[
            Picture(p, "a vibration cycle of the fitted surfaces", width_px=420)
            for p in recon_dir.glob("cycle.gif")
        ],
        *[Picture(p, "measurements over time") for p in recon_dir.glob("measurements.png")],
        Table(
            ["surface error (mm)", "mean", "median", "P95", "Hausdorff", "Chamfer"],
            [
                [
                    "both folds",
                    surface["mean_mm"],
                    surface["median_mm"],
                    surface["p95_mm"],
                    surface["hausdorff_mm"],
                    surface["chamfer_mm"],
                ]
            ],
            caption=scores["reconstruction"]["region"],
        ),
        Table(["measurement", "absolute error"], [[k, v] for k, v in sorted(measurement_errors.items())]),
        Heading("Timings"),
        Table(
            ["stage", "seconds"],
            [[k, v] for k, v in {**seconds, **{k: v for k, v in chain.seconds.items() if "/" in k}}.items()],
        ),
        Paragraph(
            f"Reproduce: vocalgrid demo --out DIR; or step by step: vocalgrid simulate {DEMO_SPEC} --frames "
            "N --only 0, vocalgrid label SEQ.h5 --out labels.h5, vocalgrid reconstruct SEQ.h5 --labels "
            "labels.h5 --out recon, vocalgrid evaluate reconstruction --pred recon --gt SEQ.h5."
        ),
    ]
    html = write_html_report(
        out / "report.html", "vocalgrid demo: simulate → label → reconstruct → evaluate", blocks
    )
    return DemoResult(report=html, rows=[tuple(r) for r in summary_rows], seconds=seconds, chain=chain)
