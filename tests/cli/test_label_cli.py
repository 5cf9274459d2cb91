"""``vocalgrid label``: the three video kinds in, both output kinds out, clear errors for bad input."""

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from vocalgrid.cli.main import main
from vocalgrid.datasets import SequenceWriter, write_rig_json
from vocalgrid.datasets.labels import read_labels
from vocalgrid.toolkit.evaluation.synthetic_video import synthetic_laser_video
from vocalgrid.datasets.video import read_video
from vocalgrid.toolkit.geometry import ParametricLaserProjector, Rig, hle_rig

N_FRAMES = 12


@pytest.fixture(scope="module")
def clip(tmp_path_factory):
    rig = hle_rig()
    video = synthetic_laser_video(rig, N_FRAMES, rng=7)
    folder = tmp_path_factory.mktemp("videos")
    sequence = folder / "clip.h5"
    with SequenceWriter(sequence, rig=rig, n_frames=N_FRAMES, fps=video.fps) as writer:
        for f, frame in enumerate(video.frames):
            writer.write_frame(f, frame)
    avi = folder / "clip.avi"
    writer = cv2.VideoWriter(str(avi), cv2.VideoWriter_fourcc(*"FFV1"), 30.0, (256, 512), isColor=False)
    for frame in video.frames:
        writer.write(frame)
    writer.release()
    png = folder / "png"
    png.mkdir()
    for f, frame in enumerate(video.frames):
        cv2.imwrite(str(png / f"{f:05d}.png"), frame)
    rig_path = folder / "rig.json"
    write_rig_json(rig, rig_path)
    return {
        "rig": rig,
        "video": video,
        "h5": sequence,
        "avi": avi,
        "png": png,
        "rig_path": rig_path,
        "folder": folder,
    }


def test_reads_all_three_video_kinds(clip):
    for kind in ("h5", "avi", "png"):
        frames = read_video(clip[kind])
        assert frames.shape == (N_FRAMES, 512, 256) and frames.dtype == np.uint8
        assert np.array_equal(frames, clip["video"].frames), kind  # all three are lossless


@pytest.mark.parametrize("kind, out", [("h5", "labels.h5"), ("avi", "labels.json"), ("png", "labels.h5")])
def test_labels_every_kind_into_both_layouts(clip, tmp_path, capsys, kind, out):
    rig_options = [] if kind == "h5" else ["--rig", str(clip["rig_path"])]
    path = tmp_path / out
    assert main(["label", str(clip[kind]), *rig_options, "--out", str(path)]) == 0
    printed = capsys.readouterr().out
    assert "dots labelled per frame" in printed and "mean reprojection error" in printed
    truth = clip["video"].beam_uv_px
    if out.endswith(".json"):
        document = json.loads(path.read_text())
        assert set(document) >= {"2DPoints", "3DPoints", "GlottalSegmentation", "GlottalMidline", "Offset"}
        assert document["Offset"] == [0, 0]
        uv = np.array(document["2DPoints"], dtype=float)
        assert np.array(document["3DPoints"], dtype=float).shape == (N_FRAMES, 324, 3)
    else:
        labels = read_labels(path)
        uv = labels.tracks.uv_px
        assert labels.segmentation.masks.shape == (N_FRAMES, 512, 256)
        assert labels.rig.grid_shape == (18, 18)
    assert uv.shape == (N_FRAMES, 18, 18, 2)
    labelled = np.isfinite(uv[..., 0])
    visible = np.isfinite(truth[..., 0])
    assert labelled.sum() >= 0.9 * visible.sum()
    assert np.nanmax(np.linalg.norm(uv - truth, axis=-1)[labelled]) < 1.0  # every label is the right beam


def test_bad_input_gets_a_clear_error(clip, tmp_path, capsys):
    broken = tmp_path / "broken.avi"
    broken.write_bytes(b"not a video at all")
    assert main(["label", str(broken), "--rig", "hle", "--out", str(tmp_path / "a.json")]) == 2
    assert "broken.avi" in capsys.readouterr().err
    empty = tmp_path / "empty"
    empty.mkdir()
    for f in range(3):
        cv2.imwrite(str(empty / f"{f}.png"), np.zeros((512, 256), np.uint8))
    assert main(["label", str(empty), "--rig", "hle", "--out", str(tmp_path / "b.json")]) == 2
    assert "empty frames" in capsys.readouterr().err
    # a rig whose grid differs from the one the sequence was recorded with
    hle = hle_rig()
    projector = hle.projector
    other = Rig(camera=hle.camera, projector=ParametricLaserProjector(
        grid_shape=(31, 31), origin_mm=projector.origin_mm, R_cam_from_lpu=projector.R_cam_from_lpu,
        beam_spacing_rad=projector.beam_spacing_rad / 2, centring="symmetric", mirrored=projector.mirrored))
    other_path = tmp_path / "other.json"
    write_rig_json(other, other_path)
    assert main(["label", str(clip["h5"]), "--rig", str(other_path), "--out", str(tmp_path / "c.json")]) == 2
    assert "rig/grid mismatch" in capsys.readouterr().err
    # a camera of another size than the frames
    from vocalgrid.toolkit.geometry import Camera

    cam = hle.camera
    small = Rig(
        camera=Camera(
            fx_px=cam.fx_px,
            fy_px=cam.fy_px,
            cx_px=cam.cx_px - 10,
            cy_px=cam.cy_px - 10,
            width_px=200,
            height_px=400,
            distortion=cam.distortion,
        ),
        projector=hle.projector,
    )
    small_path = tmp_path / "small.json"
    write_rig_json(small, small_path)
    assert main(["label", str(clip["png"]), "--rig", str(small_path), "--out", str(tmp_path / "d.json")]) == 2
    assert "mismatch" in capsys.readouterr().err
    assert (
        main(["label", str(tmp_path / "missing.avi"), "--rig", "hle", "--out", str(tmp_path / "e.json")]) == 2
    )
    assert "missing.avi" in capsys.readouterr().err
    assert main(["label", str(clip["h5"]), "--out", str(tmp_path / "f.txt")]) == 2


def test_depth_range_is_checked_and_used(clip, tmp_path, capsys):
    for bad in ("60,30", "abc", "0,50"):
        with pytest.raises(SystemExit) as stop:
            main(["label", str(clip["h5"]), "--out", str(tmp_path / "x.h5"), "--depth-range", bad])
        assert stop.value.code == 2
        assert "NEAR" in capsys.readouterr().err
    out = tmp_path / "ranged.h5"
    assert main(["label", str(clip["h5"]), "--out", str(out), "--depth-range", "20,150", "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert 20.0 <= summary["median_depth_mm"] <= 150.0 and summary["lpu_correction_deg"] == 0.0


def test_a_frame_with_an_uncertain_index_is_labelled_with_a_warning_or_refused_on_request(tmp_path, capsys):
    # no x end of the grid in view (as the real frame DD): the x offsets trade against LPU turns and give the
    # same 3-D points; labelled by default with the uncertainty said and stored, refused when a confidence
    # above the shape's is asked for
    from vocalgrid.toolkit.evaluation.synthetic_video import faint_frame_without_x_end
    from vocalgrid.toolkit.geometry import hle_rig

    image, _, _ = faint_frame_without_x_end(hle_rig(), tuple(np.radians([-1.9, 0.0, -0.1])), 44.0, rng=6)
    frame = tmp_path / "no-x-end.png"
    cv2.imwrite(str(frame), image)
    out = tmp_path / "dd.h5"
    assert main(["label", str(frame), "--rig", "hle", "--out", str(out)]) == 0
    err = capsys.readouterr().err
    assert (
        "warning: index uncertain" in err
        and "the grid index is uncertain but the shape is not" in err
        and "same 3-D points" in err
    )
    assert (
        "offsets weighed" in err and "median depth" in err and "--anchor" in err
    )  # what each candidate would mean
    labels = read_labels(out)
    assert 0.0 <= labels.offset_confidence < 0.5 <= labels.shape_confidence <= 1.0 and np.isfinite(
        labels.offset_margin
    )
    assert 0.0 <= labels.index_confidence < 0.9  # calibrated: stored beside the raw one
    assert np.linalg.norm(labels.lpu_correction_rad) > 0  # the turned rig is stored with its turn
    assert labels.tracks.valid[labels.tracks.start_frame].sum() > 0
    out.unlink()
    stricter = f"{0.5 * (1.0 + labels.shape_confidence):.4f}"
    assert main(["label", str(frame), "--rig", "hle", "--out", str(out), "--min-confidence", stricter]) == 2
    err = capsys.readouterr().err
    assert "ambiguous grid offset" in err and "--min-confidence 0" in err and not out.exists()
    for bad in ("1.5", "-0.1", "x"):
        with pytest.raises(SystemExit):
            main(["label", str(frame), "--rig", "hle", "--out", str(out), "--min-confidence", bad])


def test_an_impossible_depth_range_is_a_clear_error_not_a_runaway(tmp_path, capsys):
    frame = Path(__file__).resolve().parents[1] / "data" / "hle" / "CF_gray_inpainted.png"
    out = tmp_path / "cf.h5"
    # at 1-2 mm the rig's dots would be kilometres of pixels apart: refused before any spectrum is taken
    # (it used to size an FFT for that spacing: 14 GB and minutes)
    assert main(["label", str(frame), "--rig", "hle", "--out", str(out), "--depth-range", "1,2"]) == 2
    assert "too far for a 256x512 frame" in capsys.readouterr().err
    # the range is a constraint: no label is triangulated outside it
    assert main(["label", str(frame), "--rig", "hle", "--out", str(out), "--depth-range", "200,9000"]) == 2
    assert "at the given working depths 200–9000 mm" in capsys.readouterr().err
    assert not out.exists()
    assert main(["label", str(frame), "--rig", "hle", "--out", str(out), "--depth-range", "40,100"]) == 0
    depth = read_labels(out).tracks.xyz_mm[..., 2]
    assert np.all((depth[np.isfinite(depth)] >= 40.0) & (depth[np.isfinite(depth)] <= 100.0))


def test_keyframe_interval_option(tmp_path, capsys):
    frame = Path(__file__).resolve().parents[1] / "data" / "hle" / "CF_gray_inpainted.png"
    out = tmp_path / "cf.h5"
    assert main(["label", str(frame), "--rig", "hle", "--out", str(out), "--keyframe-every", "1"]) == 0
    assert read_labels(out).tracks.valid.sum() > 0
    for bad in ("0", "-3", "2.5"):
        with pytest.raises(SystemExit):
            main(["label", str(frame), "--rig", "hle", "--out", str(out), "--keyframe-every", bad])


def test_an_anchor_fixes_the_index_of_a_rolled_rig(tmp_path, capsys):
    # the LPU rolled by 6° in its mount: labelled right without help; the user's anchor fixes the index where
    # they know better (here one column further), and a pixel between dots or a baseline method is refused
    from vocalgrid.toolkit.evaluation.synthetic_video import faint_dot_frame
    from vocalgrid.toolkit.geometry import Plane, moved_rig

    rig = hle_rig()
    ny = rig.grid_shape[1]
    moved = moved_rig(
        rig, roll_rad=np.radians(6.0), tilt_rad=np.radians(0.5), principal_offset_px=(10.0, -5.0)
    )
    hits = moved.beam_hits(Plane.at_depth(55.0))
    frame = tmp_path / "rolled.png"
    cv2.imwrite(str(frame), faint_dot_frame(hits.uv_px[hits.inside], rng=3))
    u, v = hits.uv_px[9 * ny + 8]
    out = tmp_path / "labels.h5"
    for beam, expected in (("9,8", (9, 8)), ("10,8", (10, 8))):
        assert (
            main(
                [
                    "label",
                    str(frame),
                    "--rig",
                    "hle",
                    "--out",
                    str(out),
                    "--anchor",
                    f"{u + 1:.1f},{v:.1f}:{beam}",
                ]
            )
            == 0
        )
        captured = capsys.readouterr()
        assert "grid index fixed by --anchor" in captured.out
        labels = read_labels(out)
        start = labels.tracks.start_frame
        assert labels.tracks.valid[start].sum() > 150 and labels.offset_confidence == 1.0
        assert np.linalg.norm(labels.tracks.uv_px[start][expected] - (u, v)) < 1.0
    out.unlink()
    for anchor, needle in (
        (f"{u + 4.7:.1f},{v:.1f}:9,8", "no dot lies near"),
        ("5:10,10:9,8", "frame 5 is not in the video"),
    ):
        assert main(["label", str(frame), "--rig", "hle", "--out", str(out), "--anchor", anchor]) == 2
        assert needle in capsys.readouterr().err and not out.exists()
    assert (
        main(
            [
                "label",
                str(frame),
                "--rig",
                "hle",
                "--out",
                str(out),
                "--anchor",
                "10,10:9,8",
                "--method",
                "ms",
            ]
        )
        == 2
    )
    assert "--anchor works with --method ours" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["label", str(frame), "--rig", "hle", "--out", str(out), "--anchor", "10,10"])
