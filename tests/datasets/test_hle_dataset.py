"""HLE dataset reader and converter on small generated datasets in the HLE layout (both 2DPoints layouts,
(y, x) files, non-zero Offsets) and clear errors on corrupt files."""

import json
import shutil
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))
from hle_synth import write_hle_dataset
from vocalgrid.datasets import FileFormatError, SequenceFile, validate_sequence, write_hle_pair
from vocalgrid.datasets.hle_dataset import (
    convert_hle,
    find_hle_calibration,
    open_hle_dataset,
    read_hle_subject,
    read_manual_group,
    read_hle_rig,
    read_manual_labels,
)
from vocalgrid.toolkit.evaluation.synthetic_video import synthetic_laser_video
from vocalgrid.toolkit.geometry import hle_rig as preset_hle_rig
from vocalgrid.toolkit.segmentation.outline import rasterise_polygon

N_FRAMES = 5
SUBJECTS = {
    "AA": {"frames": N_FRAMES},
    "BB": {"frames": N_FRAMES, "offset": (2, -1), "flat": True},
    "CC": {"frames": N_FRAMES, "offset": (-3, 4)},
    "DD": {"frames": N_FRAMES, "point_order": "yx"},
}


@pytest.fixture(scope="module")
def hle(tmp_path_factory):
    root = tmp_path_factory.mktemp("hle")
    truths = write_hle_dataset(root, SUBJECTS)
    return root, truths


def reachable(shape, offset):
    """Beams that a stored X × Y grid shifted by ``offset`` can hold."""
    nx, ny = shape
    bx, by = np.arange(nx), np.arange(ny)
    return ((bx - offset[0] >= 0) & (bx - offset[0] < nx))[:, None] & (
        (by - offset[1] >= 0) & (by - offset[1] < ny)
    )[None, :]


def test_discovers_subjects_and_the_shared_calibration(hle):
    root, _ = hle
    (root / "notes").mkdir(exist_ok=True)  # a folder without XX.avi + XX.json is not a subject
    dataset = open_hle_dataset(root)
    assert dataset.names() == ["AA", "BB", "CC", "DD"]
    assert dataset.camera_path == root / "camera_calibration.json"
    assert dataset.subject("BB").video_path == root / "BB" / "BB.avi"
    with pytest.raises(ValueError, match="'ZZ' is not in"):
        dataset.subject("ZZ")
    assert [s.name for s in dataset.select(["DD", "AA"])] == ["DD", "AA"]


@pytest.mark.parametrize("name", ["AA", "BB", "CC"])
def test_manual_labels_round_trip_in_our_beam_indexing(hle, name):
    root, truths = hle
    recording = read_hle_subject(open_hle_dataset(root), name)
    truth = truths[name]
    rig = preset_hle_rig()
    assert recording.frames.shape == (N_FRAMES, 512, 256)
    assert recording.rig.grid_shape == rig.grid_shape
    assert np.allclose(recording.rig.camera.K, rig.camera.K)
    labels = recording.labels
    offset = SUBJECTS[name].get("offset", (0, 0))
    assert labels.offset == offset
    expected = np.isfinite(truth[..., 0]) & reachable(rig.grid_shape, offset)[None]
    assert np.array_equal(labels.beam_visible, expected)
    assert expected.sum() > 0.5 * np.isfinite(truth[..., 0]).sum()
    assert np.array_equal(labels.beam_uv_px[expected], truth[expected])  # exact: JSON keeps float64
    # 3DPoints follow the same offset: each lies on its (true) beam at the dot's pixel
    xyz = labels.beam_xyz_mm
    assert np.array_equal(np.isfinite(xyz[..., 0]), expected)
    reprojected = rig.camera.project(xyz[expected])
    assert np.max(np.abs(reprojected - truth[expected])) < 1e-6


def test_glottis_polygons_rasterise_to_the_true_masks(hle):
    root, _ = hle
    recording = read_hle_subject(open_hle_dataset(root), "AA")
    video = synthetic_laser_video(preset_hle_rig(), N_FRAMES, rng=0)  # the same video the fixture wrote
    assert np.array_equal(recording.frames, video.frames)
    assert np.array_equal(recording.labels.glottis_masks, video.glottis)
    assert recording.labels.glottal_area_px[0] == 0 and recording.labels.glottal_area_px[-1] > 100
    closed = recording.labels.glottal_midline_px[0]
    assert np.all(np.isnan(closed))
    assert np.all(np.isfinite(recording.labels.glottal_midline_px[-1]))


def test_rasterise_polygon_is_pixel_centre_exact():
    square = np.array([[2.0, 3.0], [5.0, 3.0], [5.0, 6.0], [2.0, 6.0]])  # (x, y) corners on pixel centres
    mask = rasterise_polygon(square, (10, 8))
    expected = np.zeros((10, 8), bool)
    expected[3:7, 2:6] = True
    assert np.array_equal(mask, expected)
    assert not rasterise_polygon(np.zeros((0, 2)), (10, 8)).any()


def test_yx_files_need_the_swap_option(hle):
    root, truths = hle
    dataset = open_hle_dataset(root)
    with pytest.raises(
        FileFormatError, match=r"DD\.json: field '2DPoints': .*outside the 256 × 512 image.*'yx'"
    ):
        read_hle_subject(dataset, "DD")
    labels = read_hle_subject(dataset, "DD", point_order="yx").labels
    visible = np.isfinite(truths["DD"][..., 0])
    assert np.array_equal(labels.beam_visible, visible)
    assert np.array_equal(labels.beam_uv_px[visible], truths["DD"][visible])


def test_converter_writes_valid_sequences_with_manual_labels(hle, tmp_path):
    root, _ = hle
    dataset = open_hle_dataset(root)
    seen = []
    written = convert_hle(
        dataset,
        tmp_path,
        subjects=["BB", "AA"],
        progress=lambda done, total, name: seen.append((done, total, name)),
    )
    assert written == [tmp_path / "BB.h5", tmp_path / "AA.h5"]
    assert seen == [(1, 2, "BB"), (2, 2, "AA")]
    for path in written:
        assert validate_sequence(path) == []
        recording = read_hle_subject(dataset, path.stem)
        with SequenceFile(path) as seq:
            assert not seq.has_truth  # manual labels are not simulator ground truth
            assert seq.fps == 4000.0
            assert np.array_equal(seq.frames(), recording.frames)
            assert seq.rig.grid_shape == recording.rig.grid_shape
        stored = read_manual_group(path)
        assert stored.offset == recording.labels.offset
        assert np.array_equal(stored.beam_uv_px, recording.labels.beam_uv_px, equal_nan=True)
        assert np.array_equal(stored.beam_xyz_mm, recording.labels.beam_xyz_mm, equal_nan=True)
        assert np.array_equal(stored.glottis_masks, recording.labels.glottis_masks)
        assert np.array_equal(stored.glottal_midline_px, recording.labels.glottal_midline_px, equal_nan=True)
    with pytest.raises(FileFormatError, match="'manual': missing"):
        from vocalgrid.datasets import Sequence, write_sequence

        plain = write_sequence(
            tmp_path / "plain.h5", Sequence(frames=recording.frames[:1], fps=4000.0, rig=recording.rig)
        )
        read_manual_group(plain)


def test_calibration_is_found_beside_or_above_a_video(hle, tmp_path):
    root, _ = hle
    found = find_hle_calibration(root / "AA" / "AA.avi")
    assert found == (
        (root / "camera_calibration.json").resolve(),
        (root / "laser_calibration.json").resolve(),
    )
    assert find_hle_calibration(tmp_path / "video.avi") is None
    # a camera file that states an image size must agree with the frames
    write_hle_pair(preset_hle_rig(), tmp_path / "cam.json", tmp_path / "laser.json")
    assert read_hle_rig(tmp_path / "cam.json", tmp_path / "laser.json", (512, 256)).camera.image_shape == (
        512,
        256,
    )
    with pytest.raises(FileFormatError, match="'ImageSize'.*differs"):
        read_hle_rig(tmp_path / "cam.json", tmp_path / "laser.json", (480, 240))


# ------------------------------------------------------------------------------------------ corrupt files


@pytest.fixture()
def subject_file(hle, tmp_path):
    """A writable copy of subject AA's JSON and a function to rewrite one key."""
    root, _ = hle
    path = tmp_path / "AA.json"
    shutil.copy(root / "AA" / "AA.json", path)
    document = json.loads(path.read_text())

    def rewrite(**changes):
        changed = {k: v for k, v in document.items()}
        for key, value in changes.items():
            if value is None:
                changed.pop(key)
            else:
                changed[key] = value
        path.write_text(json.dumps(changed))
        return path

    return path, document, rewrite


def read(path, **options):
    return read_manual_labels(path, grid_shape=(18, 18), image_shape=(512, 256), n_frames=N_FRAMES, **options)


def test_bad_json_and_missing_keys(subject_file):
    path, _, rewrite = subject_file
    path.write_text('{"2DPoints": [[[1, 2]]')
    with pytest.raises(FileFormatError, match=r"AA\.json: not valid JSON"):
        read(path)
    path.write_text("[1, 2]")
    with pytest.raises(FileFormatError, match="top level must be a JSON object"):
        read(path)
    for key in ("2DPoints", "Offset", "GlottalSegmentation", "GlottalMidline"):
        with pytest.raises(FileFormatError, match=f"field '{key}': missing"):
            read(rewrite(**{key: None}))
    read(rewrite(**{"3DPoints": None}))  # optional
    with pytest.raises(FileFormatError, match="no such file"):
        read(path.with_name("missing.json"))


def test_wrong_shapes_are_named(subject_file):
    _, document, rewrite = subject_file
    points = np.array(document["2DPoints"], dtype=float)
    cases = {
        "2DPoints": [
            (points[..., :1].tolist(), "must be F × X × Y × 2"),
            (points.reshape(N_FRAMES, -1, 2)[:, :300].tolist(), "N = 300 does not match the 18 × 18 grid"),
            ([[[1.0, 2.0], [3.0]]], "ragged or non-numeric"),
        ],
        "Offset": [([1.5, 0], "two integers"), ([1, 2, 3], "two integers"), ("up", "two integers")],
        "GlottalMidline": [(np.zeros((N_FRAMES, 2, 3)).tolist(), r"F × 2 × 2 = \(5, 2, 2\)")],
        "GlottalSegmentation": [
            (document["GlottalSegmentation"][:-1], r"one polygon per frame \(5 frames\), got 4"),
            ([[[1.0, 2.0, 3.0]]] * N_FRAMES, r"GlottalSegmentation\[0\]': must be a V × 2 polygon"),
        ],
        "3DPoints": [(np.zeros((N_FRAMES, 324, 2)).tolist(), r"F × N × 3 = \(5, 324, 3\)")],
    }
    for key, variants in cases.items():
        for value, message in variants:
            with pytest.raises(FileFormatError, match=message) as error:
                read(rewrite(**{key: value}))
            assert error.value.field.startswith(key) and error.value.path.name == "AA.json"


def test_frame_count_must_match_the_video(hle, tmp_path):
    root, _ = hle
    copy = tmp_path / "hle"
    shutil.copytree(root, copy)
    labels = copy / "AA" / "AA.json"
    document = json.loads(labels.read_text())
    document["2DPoints"] = document["2DPoints"][:-1]
    labels.write_text(json.dumps(document))
    with pytest.raises(
        FileFormatError,
        match=rf"AA\.json: field '2DPoints': has {N_FRAMES - 1} frames but the video has {N_FRAMES}",
    ):
        read_hle_subject(open_hle_dataset(copy), "AA")
    with pytest.raises(FileFormatError, match="2DPoints"):
        convert_hle(open_hle_dataset(copy), tmp_path / "out", subjects=["AA"])
    assert not (tmp_path / "out" / "AA.h5").exists()


def test_offsets_that_leave_the_grid(subject_file):
    _, _, rewrite = subject_file
    with pytest.raises(
        FileFormatError,
        match=r"field 'Offset': \d+ labelled dots map outside the 18 × 18 grid with Offset \[5, 0\]",
    ):
        read(rewrite(Offset=[5, 0]))
    labels = read(rewrite(Offset=[5, 0]), out_of_grid="drop")
    assert not labels.beam_visible[:, :5].any() and labels.beam_visible[:, 5:].any()


def test_missing_dataset_parts(hle, tmp_path):
    root, _ = hle
    with pytest.raises(FileFormatError, match="no such folder"):
        open_hle_dataset(tmp_path / "nowhere")
    with pytest.raises(FileFormatError, match="holds no HLE subject"):
        open_hle_dataset(tmp_path)
    copy = tmp_path / "hle"
    shutil.copytree(root / "AA", copy / "AA")
    with pytest.raises(FileFormatError, match=r"camera_calibration\.json: no such calibration file"):
        open_hle_dataset(copy)
    dataset = open_hle_dataset(
        copy, camera=root / "camera_calibration.json", laser=root / "laser_calibration.json"
    )
    assert dataset.names() == ["AA"]
