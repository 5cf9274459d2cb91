"""Sequence HDF5 files: round trip, atomic writes, validation and clear errors on damaged files."""

import h5py
import numpy as np
import pytest

from vocalgrid.datasets import FileFormatError
from vocalgrid.datasets.sequence import (
    LABEL_CODES,
    FrameTruth,
    Sequence,
    SequenceFile,
    SequenceWriter,
    read_sequence,
    validate_sequence,
    write_sequence,
)
from vocalgrid.toolkit.geometry import Camera, Plane, Rig, hle_rig


def small_rig():
    hle = hle_rig()
    camera = Camera(fx_px=150.0, fy_px=150.0, cx_px=20.0, cy_px=15.0, width_px=40, height_px=30)
    return Rig(camera=camera, projector=hle.projector)


def small_sequence(n_frames=3, seed=0):
    rig = small_rig()
    rng = np.random.default_rng(seed)
    (nx, ny), (h, w) = rig.grid_shape, rig.camera.image_shape
    hits = rig.beam_hits(Plane.at_depth(60.0))
    visible = np.broadcast_to(hits.inside.reshape(nx, ny), (n_frames, nx, ny)).copy()
    uv = np.where(visible[..., None], hits.uv_px.reshape(nx, ny, 2), np.nan)
    xyz = np.broadcast_to(hits.xyz_mm.reshape(nx, ny, 3), (n_frames, nx, ny, 3)).copy()
    faces = np.array([[0, 1, 2], [1, 3, 2]], np.int32)
    gt = {
        "beam_uv_px": uv,
        "beam_xyz_mm": xyz,
        "beam_visible": visible,
        "beam_label": np.where(visible, 2, 0).astype(np.uint8),
        "depth_mm": rng.uniform(40, 80, (n_frames, h, w)).astype(np.float32),
        "labels": rng.integers(0, 5, (n_frames, h, w)).astype(np.uint8),
        "glottal_area_px": rng.uniform(0, 100, n_frames),
        "glottal_area_mm2": rng.uniform(0, 10, n_frames),
        "surface/left/vertices": rng.normal(size=(n_frames, 4, 3)).astype(np.float32),
        "surface/left/faces": faces,
    }
    frames = rng.integers(0, 256, (n_frames, h, w)).astype(np.uint8)
    return Sequence(
        frames=frames, fps=4000.0, rig=rig, gt=gt, provenance={"seed": seed}, spec={"name": "tiny"}
    )


def test_round_trip(tmp_path):
    original = small_sequence()
    path = write_sequence(tmp_path / "seq.h5", original)
    back = read_sequence(path)
    np.testing.assert_array_equal(back.frames, original.frames)
    assert back.fps == 4000.0 and back.spec == {"name": "tiny"} and back.provenance == {"seed": 0}
    assert set(back.gt) == set(original.gt)
    for name, value in original.gt.items():
        np.testing.assert_array_equal(back.gt[name], value, err_msg=name)
    np.testing.assert_allclose(back.rig.beams()[1], original.rig.beams()[1], atol=0)
    assert validate_sequence(path) == []
    with h5py.File(path) as f:
        assert f["frames"].chunks == (1, 30, 40) and f["frames"].compression == "gzip"
        assert dict(f["gt/labels"].attrs) == LABEL_CODES


def test_lazy_access(tmp_path):
    path = write_sequence(tmp_path / "seq.h5", small_sequence(5))
    with SequenceFile(path) as seq:
        assert seq.n_frames == 5 and seq.has_truth and seq.surface_names() == ["left"]
        assert seq.frame(3).shape == (30, 40) and seq.frames(1, 3).shape == (2, 30, 40)
        assert seq.truth("beam_uv_px", 2).shape == (18, 18, 2)
        with pytest.raises(FileFormatError, match="gt/nothing"):
            seq.truth("nothing")


def test_a_failed_write_leaves_nothing(tmp_path):
    path = tmp_path / "seq.h5"
    with pytest.raises(RuntimeError):
        with SequenceWriter(path, rig=small_rig(), n_frames=2, fps=4000.0) as writer:
            writer.write_frame(0, np.zeros((30, 40), np.uint8))
            raise RuntimeError("killed")
    assert list(tmp_path.iterdir()) == []
    with pytest.raises(ValueError, match="never written"):
        with SequenceWriter(path, rig=small_rig(), n_frames=2, fps=4000.0) as writer:
            writer.write_frame(0, np.zeros((30, 40), np.uint8))
    assert list(tmp_path.iterdir()) == []


def test_writer_checks_shapes(tmp_path):
    with SequenceWriter(
        tmp_path / "a.h5", rig=small_rig(), n_frames=1, fps=4000.0, with_truth=True
    ) as writer:
        with pytest.raises(ValueError, match="uint8"):
            writer.write_frame(0, np.zeros((30, 41), np.uint8))
        with pytest.raises(ValueError, match="FrameTruth"):
            writer.write_frame(0, np.zeros((30, 40), np.uint8))
        bad = FrameTruth(
            beam_uv_px=np.zeros((18, 17, 2)),
            beam_xyz_mm=np.zeros((18, 18, 3)),
            beam_visible=np.zeros((18, 18), bool),
            depth_mm=np.zeros((30, 40)),
            labels=np.zeros((30, 40), np.uint8),
        )
        with pytest.raises(ValueError, match="beam_uv_px"):
            writer.write_frame(0, np.zeros((30, 40), np.uint8), bad)
        writer.abort()


def test_truncated_and_corrupt_files_give_clear_errors(tmp_path):
    path = write_sequence(tmp_path / "seq.h5", small_sequence())
    data = path.read_bytes()
    truncated = tmp_path / "truncated.h5"
    truncated.write_bytes(data[: len(data) // 2])
    problems = validate_sequence(truncated)
    assert problems and "truncated.h5" in problems[0]
    with pytest.raises(FileFormatError, match="truncated.h5"):
        read_sequence(truncated)
    garbage = tmp_path / "garbage.h5"
    garbage.write_bytes(b"not hdf5 at all" * 10)
    with pytest.raises(FileFormatError, match="not a readable HDF5 file"):
        SequenceFile(garbage)
    with pytest.raises(FileFormatError, match="no such file"):
        SequenceFile(tmp_path / "absent.h5")


@pytest.mark.parametrize(
    "damage, field",
    [
        (lambda f: f.attrs.__setitem__("format", "something"), "format"),
        (lambda f: f.attrs.__setitem__("format_version", "2.1.0"), "format_version"),
        (lambda f: f["frames"].attrs.__setitem__("fps", -1.0), "frames.attrs.fps"),
        (lambda f: f["rig"].attrs.__setitem__("json", "{not json"), "rig"),
        (lambda f: f.__delitem__("gt/labels"), "gt/labels"),
        (lambda f: f.__delitem__("frames"), "frames"),
    ],
)
def test_damaged_headers_name_the_field(tmp_path, damage, field):
    path = write_sequence(tmp_path / "seq.h5", small_sequence())
    with h5py.File(path, "a") as f:
        damage(f)
    with pytest.raises(FileFormatError) as info:
        SequenceFile(path)
    assert info.value.field == field


def test_validate_reports_nan_rule_violations(tmp_path):
    sequence = small_sequence()
    visible = sequence.gt["beam_visible"]
    first_visible = tuple(np.argwhere(visible[0])[0])
    sequence.gt["beam_uv_px"][(0, *first_visible)] = np.nan  # visible but no pixel
    hidden = tuple(np.argwhere(~visible[1])[0])
    sequence.gt["beam_uv_px"][(1, *hidden)] = (3.0, 4.0)  # hidden but has a pixel
    sequence.gt["labels"][2, 0, 0] = 77
    path = write_sequence(tmp_path / "bad.h5", sequence)
    problems = "\n".join(validate_sequence(path))
    assert "visible beams have no pixel" in problems
    assert "not visible have a pixel" in problems
    assert "unknown codes [77]" in problems


# ------------------------------------------------------------------ moved rigs (format 1.2: gt/rig)


def moved_sequence():
    from vocalgrid.toolkit.geometry import RigPerturbation

    sequence = small_sequence()
    change = RigPerturbation(
        roll_rad=0.05,
        tilt_rad=-0.02,
        tilt_axis_rad=0.4,
        principal_offset_px=(6.0, -4.0),
        baseline_change_mm=0.6,
    )
    sequence.rig_perturbation = change
    sequence.true_rig = change.apply(sequence.rig)
    return sequence


def test_a_moved_rig_file_keeps_the_published_rig_the_true_rig_and_the_perturbation(tmp_path):
    original = moved_sequence()
    path = write_sequence(tmp_path / "moved.h5", original)
    with h5py.File(path) as f:
        assert (
            f.attrs["format_version"] == "1.2.0"
            and "json" in f["gt/rig"].attrs
            and "perturbation" in f["gt/rig"].attrs
        )
    assert validate_sequence(path) == []
    back = read_sequence(path)
    assert back.rig_perturbation == original.rig_perturbation
    np.testing.assert_array_equal(
        back.rig.beams()[0], original.rig.beams()[0]
    )  # the user-facing rig: the published one
    assert back.rig.camera == original.rig.camera
    assert (
        back.true_rig.camera == original.true_rig.camera
        and back.true_rig.camera.cx_px == original.rig.camera.cx_px + 6.0
    )
    for mine, theirs in zip(back.true_rig.beams(), original.true_rig.beams()):
        np.testing.assert_array_equal(mine, theirs)
    again = write_sequence(tmp_path / "again.h5", back)  # and through an in-memory round trip
    assert read_sequence(again).rig_perturbation == original.rig_perturbation


def test_files_without_a_true_rig_read_as_before(tmp_path):
    path = write_sequence(tmp_path / "plain.h5", small_sequence())
    with h5py.File(path, "a") as f:
        f.attrs["format_version"] = "1.1.0"  # what the previous version wrote
    with SequenceFile(path) as seq:
        assert seq.true_rig is None and seq.rig_perturbation is None
    assert validate_sequence(path) == []


def test_validate_finds_a_true_rig_that_its_perturbation_does_not_explain(tmp_path):
    sequence = moved_sequence()
    sequence.true_rig = sequence.rig  # e.g. the two rigs swapped or the truth never moved
    path = write_sequence(tmp_path / "wrong.h5", sequence)
    assert any("gt/rig: the true rig is not the rig moved" in p for p in validate_sequence(path))


def test_a_damaged_true_rig_names_the_field(tmp_path):
    path = write_sequence(tmp_path / "moved.h5", moved_sequence())
    with h5py.File(path, "a") as f:
        f["gt/rig"].attrs["perturbation"] = '{"yaw_rad": 1}'
    with pytest.raises(FileFormatError) as info:
        SequenceFile(path)
    assert info.value.field == "gt/rig.attrs.perturbation"
    with h5py.File(path, "a") as f:
        del f["gt/rig"].attrs["json"]
    with pytest.raises(FileFormatError, match="true rig's JSON"):
        SequenceFile(path)


def test_a_true_rig_needs_truth_and_the_same_grid(tmp_path):
    from vocalgrid.toolkit.geometry import RigPerturbation

    with pytest.raises(ValueError, match="with_truth"):
        SequenceWriter(
            tmp_path / "a.h5",
            rig=small_rig(),
            n_frames=1,
            fps=4000.0,
            rig_perturbation=RigPerturbation(roll_rad=0.1),
        )
    other = Rig(
        camera=Camera(fx_px=150.0, fy_px=150.0, cx_px=20.0, cy_px=15.0, width_px=41, height_px=30),
        projector=small_rig().projector,
    )
    with pytest.raises(ValueError, match="must equal"):
        SequenceWriter(
            tmp_path / "b.h5", rig=small_rig(), n_frames=1, fps=4000.0, with_truth=True, true_rig=other
        )
    assert not list(tmp_path.iterdir()) or all(p.name.startswith(".") for p in tmp_path.iterdir())
