"""Frame chunks decoded and encoded beside h5py (datasets/_chunks.py): equal to h5py's reads and writes,
h5py's path for every other layout and for chunks stored any other way, h5py's errors on damaged data."""

import threading
import zlib

import h5py
import numpy as np
import pytest

from vocalgrid.datasets import FileFormatError, _chunks
from vocalgrid.datasets import labels as labels_module
from vocalgrid.datasets import sequence as sequence_module
from vocalgrid.datasets.labels import LabelsWriter, read_labels
from vocalgrid.datasets.sequence import SequenceFile, SequenceWriter, validate_sequence
from vocalgrid.toolkit.geometry import Camera, Rig, hle_rig

H, W = 30, 40


def small_rig():
    camera = Camera(fx_px=150.0, fy_px=150.0, cx_px=20.0, cy_px=15.0, width_px=W, height_px=H)
    return Rig(camera=camera, projector=hle_rig().projector)


def some_frames(n, seed=0):
    """Frames with structure (compressible) and noise (not quite)."""
    rng = np.random.default_rng(seed)
    ramp = (np.arange(H)[:, None] * 3 + np.arange(W)[None, :] * 2).astype(np.uint8)
    return np.stack([(ramp + i + rng.integers(0, 8, (H, W))).astype(np.uint8) for i in range(n)])


def write_file(path, frames):
    with SequenceWriter(path, rig=small_rig(), n_frames=len(frames), fps=4000.0) as writer:
        for i, frame in enumerate(frames):
            writer.write_frame(i, frame)
    return path


def replace_frames(path, n, *, written=None, data=None, **options):
    """Put a ``frames`` dataset made with ``options`` into the sequence file ``path`` (only the frames
    ``written`` are written, from ``data``)."""
    with h5py.File(path, "a") as f:
        del f["frames"]
        ds = f.create_dataset("frames", (n, H, W), np.uint8, **options)
        ds.attrs["fps"] = 4000.0
        for i in written if written is not None else range(n):
            ds[i] = data[i]


def h5py_read(path, index):
    with h5py.File(path, "r") as f:
        return f["frames"][index]


def count_calls(monkeypatch, module, name, key):
    """``{key: n}``: how often ``module.name`` is called from now on (it still runs)."""
    counted = {key: 0}
    real = getattr(module, name)

    def counting(*args, **kwargs):
        counted[key] += 1
        return real(*args, **kwargs)

    monkeypatch.setattr(module, name, counting)
    return counted


@pytest.fixture
def calls(monkeypatch):
    """How often SequenceFile took the chunk path."""
    return count_calls(monkeypatch, sequence_module, "read_frame_chunks", "read")


def test_frames_equal_h5py_reads(tmp_path, calls):
    frames = some_frames(23)
    path = write_file(tmp_path / "seq.h5", frames)
    with SequenceFile(path) as seq:
        assert seq._read_frame_chunks(slice(0, 1)) is not None  # the writer's layout qualifies
        for start, stop in [(0, None), (0, 23), (5, 17), (22, 23), (-4, None), (3, 100), (0, 1)]:
            got = seq.frames(start, stop)
            assert got.dtype == np.uint8 and got.flags.c_contiguous
            np.testing.assert_array_equal(got, h5py_read(path, slice(start, stop)))
        for index in (0, 7, 22, -1, np.int64(3)):
            np.testing.assert_array_equal(seq.frame(index), h5py_read(path, index))
        np.testing.assert_array_equal(seq.frames(), frames)
        assert seq.frames(10, 4).shape == (0, H, W)  # empty: h5py's path
        with pytest.raises(IndexError):  # out of range: h5py's error, as before
            seq.frame(23)
    assert calls["read"] > 10


def test_frames_read_on_several_threads_at_once(tmp_path):
    frames = some_frames(40, seed=1)
    path = write_file(tmp_path / "seq.h5", frames)
    results, errors = {}, []
    with SequenceFile(path) as seq:

        def read(a):
            try:
                for _ in range(5):
                    results[a] = seq.frames(a, a + 10)
            except Exception as error:  # pragma: no cover - the failure is reported below
                errors.append(error)

        threads = [threading.Thread(target=read, args=(a,)) for a in (0, 10, 20, 30)]
        for thread in threads:
            thread.start()
        for thread in threads:
            thread.join()
    assert not errors
    for a, got in results.items():
        np.testing.assert_array_equal(got, frames[a:a + 10])


def test_one_core_decodes_inline(tmp_path, monkeypatch):
    frames = some_frames(9, seed=2)
    path = write_file(tmp_path / "seq.h5", frames)
    monkeypatch.setattr(_chunks, "chunk_pool", lambda: (None, 1))
    with SequenceFile(path) as seq:
        np.testing.assert_array_equal(seq.frames(), frames)


def test_unwritten_chunks_read_as_the_fill_value(tmp_path, calls):
    frames = some_frames(12, seed=3)
    path = write_file(tmp_path / "seq.h5", frames)
    written = [0, 3, 4, 11]
    replace_frames(
        path, 12, written=written, data=frames, chunks=(1, H, W), compression="gzip", compression_opts=1
    )
    with SequenceFile(path) as seq:
        got = seq.frames()
    np.testing.assert_array_equal(got, h5py_read(path, slice(None)))
    expected = np.zeros_like(frames)
    expected[written] = frames[written]
    np.testing.assert_array_equal(got, expected)
    assert calls["read"] == 1
    # a fill value other than 0 comes from h5py too
    replace_frames(path, 12, written=written, data=frames, chunks=(1, H, W), compression="gzip", fillvalue=7)
    with SequenceFile(path) as seq:
        got = seq.frames(1, 6)  # frames 1, 2 and 5 never written
    assert np.all(got[[0, 1, 4]] == 7)
    np.testing.assert_array_equal(got, h5py_read(path, slice(1, 6)))


@pytest.mark.parametrize(
    "options",
    [
        {"chunks": (1, H, W), "compression": "gzip", "shuffle": True},
        {"chunks": (1, H, W), "compression": "gzip", "fletcher32": True},
        {"chunks": (1, H, W), "compression": "lzf"},
        {"chunks": (1, H, W)},  # chunked, no filter
        {"chunks": (2, H, W), "compression": "gzip"},
        {"chunks": (1, H // 2, W), "compression": "gzip"},
        {"chunks": (1, H, W), "compression": "gzip", "scaleoffset": 0},
        {},  # contiguous
    ],
    ids=[
        "shuffle",
        "fletcher32",
        "lzf",
        "no-filter",
        "two-frame-chunks",
        "half-frame-chunks",
        "scaleoffset",
        "contiguous",
    ],
)
def test_other_layouts_take_the_h5py_path(tmp_path, calls, options):
    frames = some_frames(7, seed=4)
    path = write_file(tmp_path / "seq.h5", frames)
    replace_frames(path, 7, data=frames, **options)
    with h5py.File(path, "r") as f:
        assert _chunks.frame_chunk_shape(f["frames"]) is None
    with SequenceFile(path) as seq:
        np.testing.assert_array_equal(seq.frames(), frames)
        np.testing.assert_array_equal(seq.frames(2, 5), frames[2:5])
        np.testing.assert_array_equal(seq.frame(6), frames[6])
    assert calls["read"] == 0


def test_frame_chunk_shape_wants_uint8_frames(tmp_path):
    with h5py.File(tmp_path / "x.h5", "w") as f:
        ok = f.create_dataset("ok", (3, H, W), np.uint8, chunks=(1, H, W), compression="gzip")
        assert _chunks.frame_chunk_shape(ok) == (H, W)
        for name, shape, dtype in (
            ("u16", (3, H, W), np.uint16),
            ("i8", (3, H, W), np.int8),
            ("2d", (3, H), np.uint8),
        ):
            ds = f.create_dataset(name, shape, dtype, chunks=(1, *shape[1:]), compression="gzip")
            assert _chunks.frame_chunk_shape(ds) is None
        assert _chunks.frame_chunk_shape(f) is None  # not a dataset at all


def test_a_chunk_stored_without_its_filter_is_read_by_h5py(tmp_path):
    frames = some_frames(5, seed=5)
    path = write_file(tmp_path / "seq.h5", frames)
    raw = np.full((H, W), 42, np.uint8)
    with h5py.File(path, "a") as f:  # deflate skipped on chunk 2 (filter mask bit 0): stored as it is
        f["frames"].id.write_direct_chunk((2, 0, 0), raw.tobytes(), filter_mask=1)
    expected = frames.copy()
    expected[2] = raw
    with SequenceFile(path) as seq:
        np.testing.assert_array_equal(seq.frames(), expected)
    np.testing.assert_array_equal(h5py_read(path, slice(None)), expected)


def test_damaged_chunk_gives_the_same_clear_error_as_h5py(tmp_path, monkeypatch):
    frames = some_frames(6, seed=6)
    path = write_file(tmp_path / "seq.h5", frames)
    with h5py.File(path, "r") as f:
        info = f["frames"].id.get_chunk_info_by_coord((3, 0, 0))
    data = bytearray(path.read_bytes())
    data[info.byte_offset : info.byte_offset + info.size] = b"\x00garbage!" * (info.size // 9) + b"\x00" * (
        info.size % 9
    )
    path.write_bytes(bytes(data))
    with SequenceFile(path) as seq:
        np.testing.assert_array_equal(seq.frames(0, 3), frames[:3])  # the frames before it still read
        with pytest.raises(FileFormatError, match="damaged or truncated") as fast:
            seq.frames()
        with pytest.raises(FileFormatError, match="damaged or truncated"):
            seq.frame(3)
    assert fast.value.field == "frames"
    monkeypatch.setattr(sequence_module, "frame_chunk_shape", lambda ds: None)  # h5py alone, as before
    with SequenceFile(path) as seq, pytest.raises(FileFormatError) as plain:
        seq.frames()
    assert str(fast.value) == str(plain.value)
    problems = validate_sequence(path)
    assert problems and "damaged or truncated" in problems[0]


class FakeDataset:
    """Chunks as given; h5py's read of a frame records the frame and returns its number."""

    class _Id:
        def __init__(self, chunks):
            self.chunks = chunks

        def read_direct_chunk(self, offsets):
            chunk = self.chunks[offsets[0]]
            if isinstance(chunk, Exception):
                raise chunk
            return chunk

    def __init__(self, chunks):
        self.id = self._Id(chunks)
        self.h5py_reads = []

    def __getitem__(self, index):
        self.h5py_reads.append(index)
        return np.full((2, 3), index, np.uint8)


@pytest.mark.parametrize("pool", [True, False], ids=["pool", "inline"])
def test_chunks_that_are_not_plain_deflated_frames_go_to_h5py(monkeypatch, pool):
    if not pool:
        monkeypatch.setattr(_chunks, "chunk_pool", lambda: (None, 1))
    good = np.arange(6, dtype=np.uint8).reshape(2, 3) + 100
    chunks = {
        10: (0, zlib.compress(good.tobytes())),
        11: RuntimeError("chunk storage is not allocated"),
        12: (1, good.tobytes()),  # a skipped filter
        13: (0, b"not deflate"),
        14: (0, zlib.compress(b"short")),  # inflates to the wrong size
        15: (0, zlib.compress(good.tobytes(), 9)),
    }
    ds = FakeDataset(chunks)
    out = _chunks.read_frame_chunks(ds, 10, 16, (2, 3))
    assert sorted(ds.h5py_reads) == [11, 12, 13, 14]
    np.testing.assert_array_equal(out[[0, 5]], [good, good])
    for k in (1, 2, 3, 4):
        assert np.all(out[k] == 10 + k)


# ------------------------------------------------------------------------------------------ labels


def write_masks(path, masks, spans):
    rig = small_rig()
    n = len(masks)
    with LabelsWriter(path, rig=rig, n_frames=n, method="ours", fps=4000.0) as writer:
        for a, b in spans:
            writer.segmentation(
                a, masks[a:b], masks[a:b].sum(axis=(1, 2)).astype(float), np.full((b - a, 2, 2), np.nan)
            )
        writer.close(start_frame=0, roi_mask=np.ones((H, W), bool), threshold=0.5, closed_frame=0)
    return path


def test_labels_written_as_chunks_read_back_with_h5py_and_read_labels(tmp_path, monkeypatch):
    counted = count_calls(monkeypatch, labels_module, "write_frame_chunks", "write")
    rng = np.random.default_rng(7)
    masks = rng.random((21, H, W)) < 0.3
    masks[4] = False
    masks[5] = True
    path = write_masks(
        tmp_path / "labels.h5", masks, [(16, 21), (0, 7), (7, 8), (8, 16)]
    )  # any order, any sizes
    assert counted["write"] == 4
    with h5py.File(path, "r") as f:
        stored = f["labels"][:]
        assert f["labels"].compression == "gzip" and f["labels"].chunks == (1, H, W)
    np.testing.assert_array_equal(stored, masks.astype(np.uint8))
    labels = read_labels(path)
    np.testing.assert_array_equal(labels.segmentation.masks, masks)
    np.testing.assert_array_equal(labels.segmentation.area_px, masks.sum(axis=(1, 2)))
    # the same file content as h5py's own writing
    monkeypatch.setattr(labels_module, "frame_chunk_shape", lambda ds: None)
    plain = write_masks(tmp_path / "plain.h5", masks, [(0, 21)])
    assert counted["write"] == 4
    with h5py.File(plain, "r") as f:
        np.testing.assert_array_equal(f["labels"][:], stored)


def test_labels_on_one_core_and_frame_by_frame(tmp_path, monkeypatch):
    monkeypatch.setattr(_chunks, "chunk_pool", lambda: (None, 1))
    masks = np.random.default_rng(8).random((5, H, W)) < 0.5
    path = write_masks(tmp_path / "labels.h5", masks, [(i, i + 1) for i in range(5)])
    np.testing.assert_array_equal(read_labels(path).segmentation.masks, masks)


def test_labels_writer_refuses_what_it_refused_before(tmp_path):
    with LabelsWriter(tmp_path / "labels.h5", rig=small_rig(), n_frames=4, method="ours") as writer:
        with pytest.raises((TypeError, ValueError)):  # wrong frame size: h5py's error
            writer.segmentation(0, np.zeros((2, H, W + 1), bool), np.zeros(2), np.zeros((2, 2, 2)))
        with pytest.raises((TypeError, ValueError)):  # past the end
            writer.segmentation(3, np.zeros((2, H, W), bool), np.zeros(2), np.zeros((2, 2, 2)))
        writer.abort()


def _tracks(rng, n_frames, grid):
    from vocalgrid.toolkit.tracking import Tracks

    uv = rng.random((n_frames, *grid, 2)) * 200
    hidden = rng.random((n_frames, *grid)) < 0.3
    uv[hidden] = np.nan
    xyz = rng.random((n_frames, *grid, 3)) * 60
    xyz[hidden] = np.nan
    return Tracks(
        uv_px=uv,
        xyz_mm=xyz,
        valid=~hidden,
        residual_px=rng.random((n_frames, *grid)),
        gap_mm=rng.random((n_frames, *grid)),
        start_frame=0,
    )


def _block(tracks, a, b):
    from vocalgrid.toolkit.tracking import Tracks

    return Tracks(
        uv_px=tracks.uv_px[a:b],
        xyz_mm=tracks.xyz_mm[a:b],
        valid=tracks.valid[a:b],
        residual_px=tracks.residual_px[a:b],
        gap_mm=tracks.gap_mm[a:b],
        start_frame=0,
    )


@pytest.mark.parametrize("n_frames", [150, 40])
def test_tracks_gathered_into_whole_chunks_read_back_as_written(tmp_path, n_frames):
    rig = hle_rig()
    rng = np.random.default_rng(9)
    truth = _tracks(rng, n_frames, rig.grid_shape)
    # forward from a middle frame, then backward, in blocks that do not align with the 64-frame chunks;
    # frames 0–2 are never given (fill values), frames 70–79 are given twice (the second time after their
    # chunk was stored, when there is one)
    start = min(77, n_frames // 2)
    spans = [(a, min(a + 32, n_frames)) for a in range(start, n_frames, 32)]
    spans += [(max(a - 32, 3), a) for a in range(start, 3, -32)]
    with LabelsWriter(tmp_path / "labels.h5", rig=rig, n_frames=n_frames, method="ours") as writer:
        for a, b in spans:
            writer.tracks(a, _block(truth, a, b))
        changed = _tracks(rng, n_frames, rig.grid_shape)
        again = (min(70, n_frames - 10), min(80, n_frames))
        writer.tracks(again[0], _block(changed, *again))
        writer.close(
            start_frame=start,
            roi_mask=np.ones(rig.camera.image_shape, bool),
            threshold=1.0,
            closed_frame=start,
        )
    expected = {
        name: getattr(truth, name).copy() for name in ("uv_px", "xyz_mm", "valid", "residual_px", "gap_mm")
    }
    for name, array in expected.items():
        array[again[0] : again[1]] = getattr(changed, name)[again[0] : again[1]]
        array[:3] = False if name == "valid" else np.nan
    stored = read_labels(tmp_path / "labels.h5").tracks
    for name, array in expected.items():
        np.testing.assert_array_equal(getattr(stored, name), array, err_msg=name)
    with h5py.File(tmp_path / "labels.h5", "r") as f:
        assert f["beam_uv_px"].compression == "gzip" and f["beam_uv_px"].chunks[0] == min(64, n_frames)
