"""Crashes and unbounded work (issue 28): file names of any bytes never crash OpenCV (a segmentation fault, no
message), frames too large to work on and absurd sizes are refused at once (under a second and 100 MB), Ctrl-C
with worker processes prints the command's one line only, and a labels JSON nested too deep or a mesh whose
triangles index past its vertices is one line naming the file and the field."""

from __future__ import annotations

import json
import os
import re
import signal
import struct
import subprocess
import sys
import textwrap
import time
import tracemalloc
import zlib
from concurrent.futures import ProcessPoolExecutor
from multiprocessing import get_context
from pathlib import Path

import cv2
import h5py
import numpy as np
import pytest
from robust_helpers import make_sequence, one_line_error
from vocalgrid.datasets import FileFormatError
from vocalgrid.datasets.images import image_file_size, read_image_file, write_image_file
from vocalgrid.datasets.video import open_video
from vocalgrid.toolkit.geometry import FRAME_PIXELS_MAX, Plane, frame_size_problem, hle_rig

#: A folder name that is not UTF-8 (Latin-1 'frémes'): Python holds it as 'fr\udce9mes'.
ODD = b"fr\xe9mes"


def odd(base: Path, *parts: str) -> bytes:
    """``base/ODD/parts`` as bytes (for subprocess arguments and os calls)."""
    return os.path.join(os.fsencode(base), ODD, *(os.fsencode(p) for p in parts))


def run_command(*args: object, cwd: Path) -> subprocess.CompletedProcess:
    """``vocalgrid ARGS`` in a new process (a segmentation fault there is a return code, not a lost test run);
    stdout strict UTF-8, as under most locales, so printing an odd name must not fail either."""
    env = {**os.environ, "PYTHONIOENCODING": "utf-8"}
    argv = [
        os.fsencode(sys.executable),
        b"-m",
        b"vocalgrid.cli",
        *(a if isinstance(a, bytes) else os.fsencode(str(a)) for a in args),
    ]
    return subprocess.run(argv, cwd=cwd, env=env, capture_output=True, timeout=300)


def error_line(err: str, *needles: str) -> str:
    """:func:`one_line_error` of the last line, for commands that print what they do (and progress) first:
    no traceback, and one error line."""
    assert "Traceback" not in err and err.count(": error: ") == 1, err
    return one_line_error(err.replace("\x1b[A", "\n").splitlines()[-1], *needles)


def assert_no_crash(result: subprocess.CompletedProcess) -> str:
    """No signal: success, or one error line. Returns stderr."""
    err = result.stderr.decode("utf-8", "backslashreplace")
    assert result.returncode >= 0, f"killed by signal {-result.returncode}: {err}"
    if result.returncode != 0:
        error_line(err)
    return err


def labels_json(path: Path, n_frames: int = 2) -> Path:
    """An HLE-layout labels file: the dots of a plane 50 mm away, the midline through its middle."""
    rig = hle_rig()
    hits = rig.beam_hits(Plane(np.array([0.0, 0.0, 50.0]), np.array([0.05, -0.03, -1.0])))
    uv = np.where(hits.inside[:, None], hits.uv_px, np.nan).reshape(*rig.grid_shape, 2)
    frames = np.repeat(uv[None], n_frames, axis=0)
    midline = rig.camera.project(np.array([[0.0, -4.0, 50.0], [0.0, 4.0, 50.0]])).tolist()
    document = {"2DPoints": np.where(np.isnan(frames), None, frames).tolist(), "Offset": [0, 0],
                "GlottalMidline": [midline] * n_frames, "GlottalSegmentation": [[]] * n_frames}
    path.write_text(json.dumps(document))
    return path


# ------------------------------------------------------------------------- 1: file names that are not UTF-8


def test_no_module_hands_opencv_a_file_name_but_through_the_helpers():
    """OpenCV's binding dies (a segmentation fault) on a name that is not UTF-8 text: images are read and
    written through vocalgrid.datasets.images, videos opened by an OpenCVName."""
    import vocalgrid

    root = Path(vocalgrid.__file__).parent
    by_name = re.compile(
        r"cv2\.(imread|imwrite|imreadmulti|haveImageReader|haveImageWriter)\(|cv2\.Video(Capture|Writer)\(str\("
    )
    offenders = [
        f"{path.relative_to(root)}:{n}"
        for folder in ("api", "cli", "datasets", "simulator", "toolkit", "workflows", "scripts")
        for path in sorted((root / folder).rglob("*.py"))
        if path.name != "images.py"
        for n, line in enumerate(path.read_text().splitlines(), 1)
        if by_name.search(line.split("#")[0])
    ]
    assert offenders == []


@pytest.fixture
def odd_inputs(tmp_path):
    """A folder named by non-UTF-8 bytes holding two PNG frames and a 3-frame FFV1 AVI; a sequence and a
    labels JSON beside it."""
    folder = odd(tmp_path)
    os.mkdir(folder)
    rng = np.random.default_rng(0)
    for name in ("a.png", "b.png"):
        with open(os.path.join(folder, name.encode()), "wb") as f:
            f.write(cv2.imencode(".png", rng.integers(0, 255, (64, 96), dtype=np.uint8))[1].tobytes())
    writer = cv2.VideoWriter(
        str(tmp_path / "v.avi"), cv2.VideoWriter_fourcc(*"FFV1"), 30.0, (256, 512), isColor=False
    )
    for _ in range(3):
        writer.write(rng.integers(0, 255, (512, 256), dtype=np.uint8))
    writer.release()
    os.rename(tmp_path / "v.avi", os.path.join(folder, b"v.avi"))
    make_sequence(tmp_path / "clip.h5", truth=True)
    labels_json(tmp_path / "l.json")
    return tmp_path


@pytest.mark.parametrize(
    "case",
    [
        "segment-in",
        "segment-out",
        "preview-out",
        "label-video",
        "export-avi",
        "export-png",
        "reconstruct-pictures",
    ],
)
def test_a_folder_named_by_bytes_that_are_not_utf8_works_or_is_one_line(odd_inputs, case):
    base = odd_inputs
    args, made = {
        "segment-in": (("segment", odd(base), "--out", "masks"), [base / "masks" / "a_seg.png"]),
        "segment-out": (("segment", "clip.h5", "--out", odd(base, "m")), [odd(base, "m", "00000_seg.png")]),
        "preview-out": (("dataset", "preview", "clip.h5", "--out", odd(base, "p.png")), [odd(base, "p.png")]),
        "label-video": (("label", odd(base, "v.avi"), "--rig", "hle", "--out", odd(base, "l.h5")), []),
        "export-avi": (
            ("export", "hle", "clip.h5", "--video", "avi", "--out", odd(base, "hle")),
            [odd(base, "hle", "clip.avi")],
        ),
        "export-png": (
            ("export", "hle", "clip.h5", "--out", odd(base, "hle")),
            [odd(base, "hle", "clip", "00001.png")],
        ),
        "reconstruct-pictures": (
            ("reconstruct", "l.json", "--rig", "hle", "--out", odd(base, "r"), "--render", "0"),
            [odd(base, "r", "render_00000.png")],
        ),
    }[case]
    result = run_command(*args, cwd=base)
    err = assert_no_crash(result)
    if case == "label-video":  # random frames: no dots to label, but read through an ASCII link
        assert result.returncode == 2 and "fewer than 4 laser dots" in err, err
        return
    assert result.returncode == 0, err
    for path in made:
        assert os.path.isfile(path), (path, os.listdir(odd(base)))


def test_image_and_video_helpers_round_trip_under_any_name(tmp_path):
    """The helpers by themselves, in a child process (a crash there must not take the test run with it)."""
    os.mkdir(odd(tmp_path))
    code = textwrap.dedent(f"""
        import os, cv2, numpy as np
        from vocalgrid.datasets.images import OpenCVName, read_image_file, write_image_file
        from vocalgrid.datasets.video import open_video
        folder = os.fsdecode({odd(tmp_path)!r})
        image = np.arange(37 * 53 * 3, dtype=np.uint8).reshape(37, 53, 3)
        for suffix in (".png", ".tif", ".bmp"):
            assert write_image_file(os.path.join(folder, "a" + suffix), image)
            assert np.array_equal(read_image_file(os.path.join(folder, "a" + suffix)), image)
        with OpenCVName(os.path.join(folder, "v.avi")) as name:
            assert name.isascii() or name.encode("utf-8")
            writer = cv2.VideoWriter(name, cv2.VideoWriter_fourcc(*"FFV1"), 30.0, (16, 8), isColor=False)
            for k in range(3):
                writer.write(np.full((8, 16), 40 * k, np.uint8))
            writer.release()
        video = open_video(os.path.join(folder, "v.avi"))
        assert video.frames.shape == (3, 8, 16) and video.frames[2, 0, 0] == 80
        assert len(open_video(os.path.join(folder, "v.avi"), lazy=True).frames) == 3
        print("ok")
    """)
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, timeout=120)
    assert result.returncode == 0 and result.stdout.strip() == b"ok", result.stderr.decode(errors="replace")
    assert sorted(os.listdir(odd(tmp_path))) == [
        b"a.bmp",
        b"a.png",
        b"a.tif",
        b"v.avi",
    ]  # no link left beside


# ------------------------------------------------------------------------- 2: frames too large to work on


def _png_chunk(kind: bytes, data: bytes) -> bytes:
    return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))


@pytest.fixture(scope="module")
def huge_png(tmp_path_factory) -> Path:
    """A real, complete 8-bit grey PNG of 16000 × 16000 black pixels: about 250 KB on disk, 256 MB decoded."""
    side = 16000
    packer = zlib.compressobj(9)
    row = bytes(side + 1)  # filter byte 0 and the pixels
    data = b"".join(packer.compress(row) for _ in range(side)) + packer.flush()
    path = tmp_path_factory.mktemp("huge") / "huge.png"
    path.write_bytes(
        b"\x89PNG\r\n\x1a\n"
        + _png_chunk(b"IHDR", struct.pack(">IIBBBBB", side, side, 8, 0, 0, 0, 0))
        + _png_chunk(b"IDAT", data)
        + _png_chunk(b"IEND", b"")
    )
    assert path.stat().st_size < 400_000
    return path


def bounded(call, *, seconds: float = 1.0, megabytes: float = 100.0):
    """Run ``call()``; assert it took under ``seconds`` and under ``megabytes`` of new Python/numpy memory.
    Returns what it raised (or returned)."""
    tracemalloc.start()
    start = time.perf_counter()
    try:
        outcome = call()
    except Exception as error:  # noqa: BLE001 - the caller checks what it is
        outcome = error
    elapsed = time.perf_counter() - start
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    assert elapsed < seconds, f"took {elapsed:.2f} s"
    assert peak < megabytes * 2**20, f"used {peak / 2**20:.0f} MB"
    return outcome


def test_the_huge_png_is_refused_from_its_header_before_decoding(huge_png):
    assert image_file_size(huge_png) == (16000, 16000)
    for read in (
        lambda: read_image_file(huge_png),
        lambda: open_video(huge_png),
        lambda: open_video(huge_png, lazy=True),
    ):
        error = bounded(read)
        assert isinstance(error, FileFormatError) and error.path == huge_png, error
        assert (
            "16000 × 16000 px" in str(error)
            and "4096 × 4096" in str(error)
            and "refused before decoding" in str(error)
        )
    import vocalgrid as vg

    assert isinstance(bounded(lambda: vg.read_image(huge_png)), ValueError)  # calibration views


@pytest.mark.parametrize(
    "command",
    [("segment", "{png}", "--out", "{out}"), ("label", "{png}", "--rig", "hle", "--out", "{out}/l.h5")],
)
def test_segment_and_label_refuse_the_huge_png_in_one_line_at_once(huge_png, tmp_path, cli, command):
    args = [part.format(png=huge_png, out=tmp_path / "out") for part in command]
    assert (
        cli(*[part.format(png=tmp_path / "none.png", out=tmp_path / "out") for part in command])[0] == 2
    )  # imports done
    status, _out, err = bounded(lambda: cli(*args))
    assert status == 2
    error_line(err, str(huge_png), "16000 × 16000 px", f"{FRAME_PIXELS_MAX:,}")
    assert not (tmp_path / "out").exists() or not any((tmp_path / "out").iterdir())


def _bmp(width: int, height: int) -> bytes:
    return (
        b"BM"
        + struct.pack("<IHHI", 54, 0, 0, 54)
        + struct.pack("<IiiHHIIiiII", 40, width, height, 1, 8, 0, 0, 0, 0, 0, 0)
    )


def _tiff(width: int, height: int) -> bytes:
    entries = [(256, 4, 1, width), (257, 4, 1, height)]
    ifd = (
        struct.pack("<H", len(entries))
        + b"".join(struct.pack("<HHII", *e) for e in entries)
        + struct.pack("<I", 0)
    )
    return b"II*\x00" + struct.pack("<I", 8) + ifd


def _jpeg(width: int, height: int) -> bytes:
    app0 = b"\xff\xe0" + struct.pack(">H", 16) + b"JFIF\x00\x01\x01\x00\x00\x01\x00\x01\x00\x00"
    comment = b"\xff\xfe" + struct.pack(">H", 6) + b"hiya"
    sof = b"\xff\xc0" + struct.pack(">HBHHB", 11, 8, height, width, 1) + b"\x01\x11\x00"
    return b"\xff\xd8" + app0 + comment + sof + b"\xff\xd9"


@pytest.mark.parametrize("suffix, make", [(".bmp", _bmp), (".tif", _tiff), (".jpg", _jpeg)])
def test_other_formats_claiming_a_huge_frame_are_refused_from_the_header(tmp_path, suffix, make):
    path = tmp_path / f"claims{suffix}"
    path.write_bytes(make(20000, 9000))
    assert image_file_size(path) == (20000, 9000)
    error = bounded(lambda: read_image_file(path))
    assert isinstance(error, FileFormatError) and "20000 × 9000 px" in str(error), error


@pytest.mark.parametrize("suffix", [".png", ".jpg", ".tif", ".bmp"])
def test_the_header_sizes_of_real_files_are_their_sizes(tmp_path, suffix):
    image = np.random.default_rng(1).integers(0, 255, (37, 53), dtype=np.uint8)
    path = tmp_path / f"a{suffix}"
    assert write_image_file(path, image)
    assert image_file_size(path) == (53, 37)
    assert read_image_file(path, cv2.IMREAD_GRAYSCALE).shape == (37, 53)


def test_a_small_file_with_gigabytes_behind_its_header_is_not_read_whole(tmp_path):
    path = tmp_path / "padded.png"
    with open(path, "wb") as f:
        f.write(cv2.imencode(".png", np.zeros((8, 8), np.uint8))[1].tobytes())
        f.truncate(3 * 2**30)  # sparse: 3 GiB that the header does not need
    error = bounded(lambda: read_image_file(path), megabytes=100)
    assert isinstance(error, FileFormatError) and "more bytes than any 8 × 8 px image needs" in str(error)


def test_the_limit_is_one_rule():
    assert frame_size_problem(4096, 4096) is None and frame_size_problem(256, 512) is None
    assert "16384" in frame_size_problem(16385, 1) and "4096 × 4096" in frame_size_problem(4097, 4096)


# ------------------------------------------------------------------------- 3: absurd sizes in the API

FRAME = np.random.default_rng(2).integers(0, 255, (512, 256), dtype=np.uint8)
#: A frame over the limit that takes no memory (every pixel is the same one).
HUGE_FRAME = np.broadcast_to(np.uint8(0), (16000, 16000))


def _api_cases():
    import vocalgrid as vg
    from vocalgrid.toolkit.detection import (
        detect_dots_video,
        dot_snr_map,
        estimate_dot_spacing_px,
        follow_dots,
    )
    from vocalgrid.toolkit.detection.dots import FollowedDots
    from vocalgrid.toolkit.segmentation import segment_glottis
    from vocalgrid.toolkit.segmentation.frame import segment_glottis_frame
    from vocalgrid.toolkit.segmentation.video import segment_glottis_video

    one = FollowedDots(
        uv_px=np.array([[20.0, 30.0]]),
        noise=np.ones(1),
        seen=np.ones(1, bool),
        peak=np.ones(1),
        score=np.ones(1),
        floor=0.0,
    )
    return {
        "spacing 1e6": (lambda: vg.detect_dots(FRAME, spacing_px=1e6), "spacing_px", "3 … 512 px"),
        "spacing 1e5": (lambda: vg.detect_dots(FRAME, spacing_px=1e5), "spacing_px", "3 … 512 px"),
        "spacing inf": (lambda: vg.detect_dots(FRAME, spacing_px=float("inf")), "spacing_px", "3 … 512 px"),
        "centroid iterations": (
            lambda: vg.detect_dots(FRAME, spacing_px=10.0, centroid_iterations=10**9),
            "centroid_iterations",
            "1 … 100",
        ),
        "huge frame": (
            lambda: vg.detect_dots(HUGE_FRAME, spacing_px=10.0),
            "16000 × 16000 px",
            "4096 × 4096",
        ),
        "huge frame, spacing estimated": (
            lambda: estimate_dot_spacing_px(HUGE_FRAME),
            "16000 × 16000 px",
            "4096 × 4096",
        ),
        "search range": (
            lambda: estimate_dot_spacing_px(FRAME, spacing_range_px=(4.0, 1e6)),
            "spacing_range_px[1]",
            "3 … 512 px",
        ),
        "snr map": (lambda: dot_snr_map(FRAME, 1e6), "spacing_px", "3 … 512 px"),
        "follow": (lambda: follow_dots(FRAME, one, spacing_px=1e6), "spacing_px", "3 … 512 px"),
        "follow iterations": (
            lambda: follow_dots(FRAME, one, spacing_px=10.0, iterations=10**9),
            "iterations",
            "1 … 100",
        ),
        "video": (lambda: detect_dots_video(FRAME[None], spacing_px=1e6), "spacing_px", "3 … 512 px"),
        "segment laser spacing": (
            lambda: segment_glottis(FRAME[None].repeat(2, 0), mode="laser", spacing_px=1e6),
            "spacing_px",
            "1024 px",
        ),
        "segment huge": (lambda: segment_glottis(HUGE_FRAME[None]), "16000 × 16000 px", "4096 × 4096"),
        "label huge": (
            lambda: vg.label_video(HUGE_FRAME[None], hle_rig()),
            "16000 × 16000 px",
            "4096 × 4096",
        ),
        "segment frame closing": (
            lambda: segment_glottis_frame(FRAME, closing_px=1e6),
            "closing_px",
            "3 … 1024 px",
        ),
        "segment frame huge": (lambda: segment_glottis_frame(HUGE_FRAME), "16000 × 16000 px", "4096 × 4096"),
        "segment video margin": (
            lambda: segment_glottis_video(FRAME[None].repeat(3, 0), margin_px=1e9),
            "margin_px",
            "0 … 1024 px",
        ),
    }


@pytest.mark.parametrize("case", list(_api_cases()))
def test_absurd_sizes_in_the_api_are_refused_at_once_naming_the_parameter_and_its_range(case):
    call, name, sane = _api_cases()[case]
    error = bounded(call)
    assert isinstance(error, ValueError), error
    assert name in str(error) and sane in str(error), str(error)


def test_the_ranges_hold_their_ends():
    import vocalgrid as vg
    from vocalgrid.toolkit.detection import DOT_SPACING_RANGE_PX

    rows, cols = np.mgrid[0:64, 0:64]
    frame = 255 * np.exp(-((cols - 20.3) ** 2 + (rows - 30.6) ** 2) / (2 * 1.5**2))
    assert np.allclose(
        vg.detect_dots(frame, spacing_px=10.0, centroid_iterations=100).uv_px, [[20.3, 30.6]], atol=0.01
    )
    assert len(vg.detect_dots(frame, spacing_px=DOT_SPACING_RANGE_PX[1])) <= 1
    with pytest.raises(ValueError, match="spacing_px = 512.5 is outside the sane range 3 … 512 px"):
        vg.detect_dots(frame, spacing_px=512.5)
    with pytest.raises(ValueError, match="centroid_iterations"):
        vg.detect_dots(frame, spacing_px=10.0, centroid_iterations=101)


# ------------------------------------------------------------------------- 4: Ctrl-C with worker processes


def test_rendering_workers_ignore_ctrl_c_and_are_started_with_it_held_back():
    from vocalgrid.simulator.runtime import ignore_interrupts, interrupts_held

    with ProcessPoolExecutor(
        max_workers=1, mp_context=get_context("spawn"), initializer=ignore_interrupts
    ) as pool:
        with interrupts_held():
            assert signal.SIGINT in signal.pthread_sigmask(signal.SIG_BLOCK, ())
            handler = pool.submit(signal.getsignal, signal.SIGINT)
        blocked = pool.submit(signal.pthread_sigmask, signal.SIG_BLOCK, ()).result(timeout=60)
        assert handler.result(timeout=60) == signal.SIG_IGN  # a Ctrl-C is the parent's alone
        assert signal.SIGINT not in blocked  # ignored, not left pending
    assert signal.SIGINT not in signal.pthread_sigmask(signal.SIG_BLOCK, ())  # released in the parent
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler


_POOL_SCRIPT = """
import signal, sys, time
from concurrent.futures import ProcessPoolExecutor
from multiprocessing import get_context
from vocalgrid.simulator.runtime import ignore_interrupts, interrupts_held, stop_workers

if __name__ == "__main__":
    try:
        with ProcessPoolExecutor(max_workers=2, mp_context=get_context("spawn"),
                                 initializer=ignore_interrupts) as pool:
            try:
                with interrupts_held():
                    futures = [pool.submit(time.sleep, 60) for _ in range(2)]
                while len(pool._processes or {}) < 2 or not all(p.pid for p in pool._processes.values()):
                    time.sleep(0.05)
                print("ready", flush=True)
                for future in futures:
                    future.result()
            except KeyboardInterrupt:
                stop_workers(pool)
                raise
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        sys.exit(130)
"""


def test_ctrl_c_to_the_whole_group_ends_the_workers_quietly_and_at_once(tmp_path):
    script = tmp_path / "pool.py"
    script.write_text(_POOL_SCRIPT)
    process = subprocess.Popen(
        [sys.executable, str(script)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, start_new_session=True
    )
    try:
        assert process.stdout.readline().strip() == b"ready"
        time.sleep(0.5)  # the workers are in their jobs
        start = time.perf_counter()
        os.killpg(process.pid, signal.SIGINT)  # as a terminal does
        _out, err = process.communicate(timeout=30)
    finally:
        if process.poll() is None:
            os.killpg(process.pid, signal.SIGKILL)
    assert process.returncode == 130 and err.decode() == "interrupted\n", err.decode()
    assert time.perf_counter() - start < 10  # not after the workers' 60 s jobs


@pytest.mark.slow
def test_ctrl_c_on_simulate_with_two_workers_prints_one_line(tmp_path):
    """The command itself (Mitsuba rendering: slow), interrupted while its workers render."""
    process = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "vocalgrid.cli",
            "simulate",
            "invivo-hle",
            "--frames",
            "400",
            "--workers",
            "2",
            "--only",
            "0",
            "1",
            "--out",
            str(tmp_path / "sim"),
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        start_new_session=True,
    )
    try:
        time.sleep(6.0)
        os.killpg(process.pid, signal.SIGINT)
        _out, err = process.communicate(timeout=120)
    finally:
        if process.poll() is None:
            os.killpg(process.pid, signal.SIGKILL)
    assert process.returncode == 130, err.decode()
    assert (
        err.decode().strip().splitlines()[-1] == "vocalgrid: interrupted" and "Traceback" not in err.decode()
    ), err.decode()
    assert not list((tmp_path / "sim").glob("*.h5"))


# ------------------------------------------------------------------------- 5: deep JSON, meshes out of range


def test_a_labels_json_nested_too_deep_is_one_line_naming_the_file_and_field(tmp_path, cli):
    path = tmp_path / "deep.json"
    depth = 100_000
    path.write_text(
        '{"Offset": [0, 0], "2DPoints": '
        + "[" * depth
        + "]" * depth
        + ', "GlottalMidline": [], "GlottalSegmentation": []}'
    )
    status, _out, err = cli("reconstruct", path, "--rig", "hle", "--out", tmp_path / "r")
    assert status == 2
    error_line(err, str(path), "field '2DPoints'", "nested deeper")
    assert not (tmp_path / "r" / "surfaces.h5").exists()


@pytest.fixture
def scored_pair(tmp_path, cli):
    """A reconstruction (from a labels JSON) and a two-frame sequence with true fold meshes to score it
    against."""
    status, _out, err = cli(
        "reconstruct",
        labels_json(tmp_path / "l.json"),
        "--rig",
        "hle",
        "--out",
        tmp_path / "r",
        "--no-pictures",
    )
    assert status == 0, err
    sequence = make_sequence(tmp_path / "truth.h5", truth=True)
    with h5py.File(sequence, "a") as f:
        for side in ("left", "right"):
            f[f"gt/surface/{side}/vertices"] = np.zeros((2, 4, 3), np.float32)
            f[f"gt/surface/{side}/faces"] = np.array([[0, 1, 2], [1, 2, 3]], np.int32)
    return tmp_path / "r", sequence


@pytest.mark.parametrize("faces", [[[0, 1, 2], [1, 2, 99]], [[0, 1, -1]]])
def test_evaluate_reconstruction_with_truth_faces_out_of_range_is_one_line(scored_pair, cli, faces):
    pred, sequence = scored_pair
    with h5py.File(sequence, "a") as f:
        del f["gt/surface/right/faces"]
        f["gt/surface/right/faces"] = np.array(faces, np.int32)
    status, _out, err = cli("evaluate", "reconstruction", "--pred", pred, "--gt", sequence)
    assert status == 2
    one_line_error(err, str(sequence), "field 'gt/surface/right/faces'", "4 (indices 0 … 3)")


def test_evaluate_reconstruction_with_predicted_faces_out_of_range_is_one_line(scored_pair, cli):
    pred, sequence = scored_pair
    with h5py.File(pred / "surfaces.h5", "a") as f:
        faces = np.asarray(f["left/faces"])
        faces[0, 0] = 10**6
        f["left/faces"][...] = faces
    status, _out, err = cli("evaluate", "reconstruction", "--pred", pred, "--gt", sequence)
    assert status == 2
    one_line_error(err, str(pred / "surfaces.h5"), "field 'left/faces'", "1000000")
