"""The chunk-by-chunk writers end one way (``vocalgrid.datasets.files.StagedWriter``): nothing half-written
ever appears under the final name, whichever way the writer is left."""

import numpy as np
import pytest

from vocalgrid.datasets.files import OutputPathError, StagedWriter
from vocalgrid.datasets.labels import LabelsWriter
from vocalgrid.datasets.sequence import SequenceWriter
from vocalgrid.toolkit.geometry import Camera, Rig, hle_rig


def small_rig():
    camera = Camera(fx_px=150.0, fy_px=150.0, cx_px=20.0, cy_px=15.0, width_px=40, height_px=30)
    return Rig(camera=camera, projector=hle_rig().projector)


def sequence_writer(path):
    return SequenceWriter(path, rig=small_rig(), n_frames=1, fps=4000.0)


def labels_writer(path):
    return LabelsWriter(path, rig=small_rig(), n_frames=1, method="ours")


def close_labels(writer):
    return writer.close(start_frame=0, roi_mask=np.ones((30, 40), bool), threshold=1.0, closed_frame=0)


def test_both_writers_share_one_ending():
    assert issubclass(SequenceWriter, StagedWriter) and issubclass(LabelsWriter, StagedWriter)
    for name in ("abort", "__enter__", "__exit__"):
        assert name not in vars(SequenceWriter) and name not in vars(LabelsWriter), name


@pytest.mark.parametrize("make", [sequence_writer, labels_writer])
def test_an_exception_in_the_block_leaves_nothing(tmp_path, make):
    with pytest.raises(RuntimeError, match="stop"), make(tmp_path / "out.h5"):
        raise RuntimeError("stop")
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("make", [sequence_writer, labels_writer])
def test_an_aborted_writer_writes_nothing_and_close_says_so(tmp_path, make):
    with make(tmp_path / "out.h5") as writer:
        writer.abort()
        writer.abort()  # idempotent
        assert writer.finished
    assert list(tmp_path.iterdir()) == []
    with pytest.raises(OutputPathError, match="aborted"):
        writer.close() if isinstance(writer, SequenceWriter) else close_labels(writer)


def test_a_sequence_writer_closes_on_a_clean_exit(tmp_path):
    with sequence_writer(tmp_path / "out.h5") as writer:
        writer.write_frame(0, np.zeros((30, 40), np.uint8))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out.h5"]
    assert writer.close() == tmp_path / "out.h5"  # again: the same path


def test_a_labels_writer_left_without_close_raises_and_leaves_nothing(tmp_path):
    with pytest.raises(ValueError, match="without close"), labels_writer(tmp_path / "out.h5"):
        pass  # close() needs the video-wide fields: there is nothing to write
    assert list(tmp_path.iterdir()) == []


def test_a_closed_labels_writer_is_in_place_and_close_is_idempotent(tmp_path):
    with labels_writer(tmp_path / "out.h5") as writer:
        path = close_labels(writer)
    assert path == tmp_path / "out.h5" and sorted(p.name for p in tmp_path.iterdir()) == ["out.h5"]
    assert close_labels(writer) == path
    writer.abort()  # after a commit: the file stays
    assert path.is_file()
