"""The simulator's commands on hostile input (issue 15): spec rig names that are always presets, the spec /
calibration-spec naming rule, absurd sizes, bad output folders, an unreachable Dask scheduler, resuming that
checks what it resumes, stale temporaries, damaged manual labels. Every failure is one line with its exit
status, and nothing that was there before is lost."""

from __future__ import annotations

import os
import socket
import time
from pathlib import Path

import h5py
import numpy as np
import pytest
from robust_helpers import damage_global_heap, make_sequence, one_line_error
from vocalgrid.datasets import FileFormatError, Sequence, SequenceFile, _files, write_rig_json, write_sequence
from vocalgrid.datasets.hle_dataset import MANUAL_GROUP, read_manual_group
from vocalgrid.datasets.sequence import MAX_FRAMES
from vocalgrid.datasets.specs import find_spec
from vocalgrid.simulator.calibration import CalibrationSimSpec, load_calibration_spec
from vocalgrid.simulator.generate import sequence_fingerprint, simulate_benchmark
from vocalgrid.simulator.spec import RigParams, VideoParams, load_benchmark, load_spec_rig, spec_rig_argument
from vocalgrid.toolkit.geometry import Camera, Rig, hle_rig


@pytest.fixture
def here(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    return tmp_path


def snapshot(folder: Path) -> dict[str, tuple[int, bytes]]:
    """Every file under ``folder`` with its mtime and bytes (to assert that nothing changed)."""
    return {
        str(p.relative_to(folder)): (p.stat().st_mtime_ns, p.read_bytes())
        for p in sorted(folder.rglob("*"))
        if p.is_file()
    }


def tiny_rig(path: Path, *, width: int = 128, height: int = 96) -> Path:
    """The HLE rig with its camera cropped to ``width`` × ``height`` around the grid (fast renders)."""
    hle = hle_rig()
    cam = hle.camera
    camera = Camera(fx_px=cam.fx_px, fy_px=cam.fy_px, cx_px=cam.cx_px - 130, cy_px=cam.cy_px - 200,
                    width_px=width, height_px=height, distortion=cam.distortion)  # fmt: skip
    write_rig_json(Rig(camera=camera, projector=hle.projector), path)
    return path


def tiny_spec(
    path: Path, rig: Path | str, *, frames: int = 1, spp: int = 1, extra: str = "", name: str = "tiny"
) -> Path:
    path.write_text(f"""
format = "vocalgrid.benchmark"
format_version = "1.0.0"
name = "{name}"
seed = 5

[video]
frames = {frames}
spp = {spp}

[rig]
preset = "{rig}"

[camera]
distance_mm = 50.0

[sensor.field_of_view]
radius_fraction = 2.0
{extra}
""")
    return path


def fake_result(path: Path, sequence, *, fingerprint: bool = True) -> Path:
    """A sequence file standing for ``sequence``'s finished result, without rendering (with or without the
    fingerprint a real run stores)."""
    rig = sequence.spec.rig.build()
    height, width = rig.camera.image_shape
    record = {"sequence": sequence.name}
    if fingerprint:
        record["fingerprint"] = sequence_fingerprint(sequence.spec, seed=sequence.seed, rig=rig)
    frames = np.zeros((sequence.spec.video.frames, height, width), np.uint8)
    write_sequence(path, Sequence(frames=frames, fps=sequence.spec.video.fps, rig=rig, provenance=record))
    return path


# ------------------------------------------------------------------- 1: a spec's bare rig name is a preset


@pytest.mark.parametrize("kind", ["file", "folder"])
def test_spec_rig_names_are_presets_whatever_lies_here(here, kind):
    (here / "hle").mkdir() if kind == "folder" else (here / "hle").write_text("{}")
    assert spec_rig_argument("hle") == "preset:hle"
    assert spec_rig_argument("preset:hle") == "preset:hle"
    assert spec_rig_argument("rigs/a.json") == "rigs/a.json"
    assert RigParams().build().grid_shape == hle_rig().grid_shape
    assert load_spec_rig(CalibrationSimSpec().rig).grid_shape == hle_rig().grid_shape
    with pytest.raises(ValueError, match=r"unknown rig preset 'myrig'.*\./myrig"):
        spec_rig_argument("myrig")


def test_simulate_invivo_hle_after_export_hle_out_hle(here, cli):
    """The reported case: a folder `hle` here (from `export hle --out hle`) must not stop `simulate
    invivo-hle`."""
    (here / "hle").mkdir()
    (here / "hle" / "keep.txt").write_text("exported")
    sequence = load_benchmark("invivo-hle", frames=1).sequences[0]
    out = here / "sim"
    out.mkdir()
    fake_result(out / f"{sequence.name}.h5", sequence)  # finished already: the run checks the rig, then skips
    before = snapshot(here)
    status, out_text, err = cli("simulate", "invivo-hle", "--frames", 1, "--only", 0, "--out", out)
    assert status == 0, err
    assert "skipped 1 that existed" in out_text and "error" not in err
    assert snapshot(here) == before


def test_calibrate_simulate_with_a_folder_named_like_the_rig_preset(here, cli):
    (here / "hle").mkdir()
    status, out, err = cli(
        "calibrate", "simulate", "calib-hle", "--out", "calib", "--laser-views", 0, "--camera-views", 0
    )
    assert status == 0, err
    assert "grid 18x18" in out
    assert (here / "calib" / "rig-truth.json").is_file() and list((here / "hle").iterdir()) == []


# ------------------------------------------------------------------------------ 2: which spec a name means


def test_the_spec_rule(here):
    shipped = find_spec("invivo-hle")
    assert shipped.name == "invivo-hle.toml" and shipped.is_file()
    assert find_spec("spec:invivo-hle") == shipped
    with pytest.raises(
        ValueError, match=r"unknown benchmark spec 'nope' in 'spec:nope'; shipped specs: .*invivo-hle"
    ):
        find_spec("spec:nope")
    with pytest.raises(ValueError, match=r"unknown benchmark spec 'nope'; shipped specs: .*table1-silicone"):
        find_spec("nope")
    with pytest.raises(FileFormatError, match="no such file"):
        find_spec("missing.toml")
    with pytest.raises(FileFormatError, match="no such file"):
        find_spec("./invivo-hle")
    (here / "specs.toml").mkdir()
    with pytest.raises(FileFormatError, match="is a folder"):
        find_spec("specs.toml")
    mine = tiny_spec(
        here / "mine", "preset:hle"
    )  # a bare name that is no shipped spec: a file without a suffix
    assert find_spec("mine") == Path("mine") and load_benchmark("mine").name == "tiny"
    assert find_spec(mine) == mine


@pytest.mark.parametrize("kind", ["file", "folder"])
def test_a_bare_shipped_spec_name_that_is_also_here_is_ambiguous(here, cli, kind):
    (here / "invivo-hle").mkdir() if kind == "folder" else (here / "invivo-hle").write_text("mine")
    before = snapshot(here)
    with pytest.raises(
        ValueError, match=rf"both a shipped spec and a {kind} here; write spec:invivo-hle .* \./invivo-hle"
    ):
        find_spec("invivo-hle")
    status, out, err = cli("simulate", "invivo-hle", "--out", "sim")
    assert status == 2 and out == ""
    one_line_error(err, "'invivo-hle' is both a shipped spec and a", "spec:invivo-hle", "./invivo-hle")
    status, out, err = cli("simulate", "spec:invivo-hle", "--list")
    assert status == 0 and "invivo-hle-000" in out
    status, out, err = cli("simulate", "./invivo-hle", "--list")
    assert status == 2
    one_line_error(err, "invivo-hle", "is a folder" if kind == "folder" else "not TOML")
    assert not (here / "sim").exists() and snapshot(here) == before


def test_calibration_specs_follow_the_same_rule(here, cli):
    assert load_calibration_spec("preset:calib-hle-small").name == "calib-hle-small"
    with pytest.raises(ValueError, match="unknown calibration preset 'nope'"):
        load_calibration_spec("preset:nope")
    with pytest.raises(FileFormatError, match="no such file"):
        load_calibration_spec("calib.toml")
    (here / "views.toml").mkdir()
    with pytest.raises(FileFormatError, match="is a folder"):
        load_calibration_spec("views.toml")
    (here / "calib-hle").write_text("laser_views = 3\n")
    with pytest.raises(
        ValueError, match=r"both a calibration preset and a file here; write preset:calib-hle .* \./calib-hle"
    ):
        load_calibration_spec("calib-hle")
    assert load_calibration_spec("./calib-hle").laser_views == 3
    assert load_calibration_spec("preset:calib-hle").laser_views == 20
    before = snapshot(here)
    status, _, err = cli("calibrate", "simulate", "calib-hle", "--out", "calib")
    assert status == 2
    one_line_error(err, "preset:calib-hle", "./calib-hle")
    status, _, err = cli("calibrate", "simulate", "preset:nope", "--out", "calib")
    assert status == 2
    one_line_error(err, "unknown calibration preset 'nope'", "calib-hle-small")
    assert snapshot(here) == before and not (here / "calib").exists()


# -------------------------------------------------------------------------------------- 3: absurd sizes


def test_absurd_frame_counts_and_spp_are_refused_up_front(here, cli):
    with pytest.raises(ValueError, match="outside the sane range 1 … 1000000"):
        VideoParams(frames=MAX_FRAMES + 1)
    with pytest.raises(ValueError, match="spp = 5000 is outside the sane range 1 … 1024"):
        VideoParams(spp=5000)
    status, out, err = cli("simulate", "invivo-hle", "--frames", 100_000_000, "--out", "sim")
    assert status == 2 and out == ""
    one_line_error(err, "--frames 100000000", "1 … 1000000")
    status, out, err = cli("simulate", "invivo-hle", "--frames", 0, "--out", "sim")
    assert status == 2
    spec = tiny_spec(here / "huge.toml", "preset:hle", frames=100_000_000)
    status, out, err = cli("simulate", spec, "--out", "sim")
    assert status == 2
    one_line_error(err, "huge.toml", "video", "1 … 1000000")
    status, out, err = cli(
        "simulate", tiny_spec(here / "spp.toml", "preset:hle", spp=100_000), "--out", "sim"
    )
    assert status == 2
    one_line_error(err, "spp.toml", "spp = 100000")
    status, out, err = cli("simulate", "invivo-hle", "--workers", 100_000, "--out", "sim")
    assert status == 2
    one_line_error(err, "--workers 100000")
    assert not (here / "sim").exists()


def test_absurd_image_sizes_are_refused_before_anything_is_written(here, cli):
    big = tiny_rig(here / "big.json", width=16000, height=12000)  # a camera the rig format allows, no render
    status, out, err = cli("simulate", tiny_spec(here / "big.toml", big), "--out", "sim")
    assert status == 2
    one_line_error(err, "width 16000 px", "8 … 4096")
    wide = tiny_rig(here / "wide.json", width=4000, height=4000)  # each side sane, the whole video not
    status, out, err = cli("simulate", tiny_spec(here / "wide.toml", wide, frames=900_000), "--out", "sim")
    assert status == 2
    one_line_error(err, "900000 frames of 4000 × 4000 px", "fewer frames")
    assert not any((here / "sim").iterdir())
    status, out, err = cli(
        "calibrate", "simulate", "calib-hle", "--out", "calib", "--laser-views", 100_000_000
    )
    assert status == 2
    one_line_error(err, "laser_views = 100000000", "0 … 10000")


# ---------------------------------------------------------------------------- 4: output folders up front


@pytest.mark.parametrize(
    "command", [["simulate", "invivo-hle", "--frames", "1"], ["calibrate", "simulate", "calib-hle"]]
)
def test_out_that_is_a_file_or_under_a_file_is_refused_and_left_alone(here, cli, command):
    (here / "taken").write_text("precious")
    status, out, err = cli(*command, "--out", "taken")
    assert status == 2 and out == ""
    one_line_error(err, "taken", "is a file, not a folder")
    status, out, err = cli(*command, "--out", "taken/sim")
    assert status == 2
    one_line_error(err, "taken is a file", "under a file")
    assert (here / "taken").read_text() == "precious"


@pytest.mark.parametrize(
    "command", [["simulate", "invivo-hle", "--frames", "1"], ["calibrate", "simulate", "calib-hle"]]
)
def test_out_that_is_a_read_only_folder_is_refused(here, cli, monkeypatch, command):
    locked = here / "locked"
    locked.mkdir()
    (locked / "old.h5").write_text("kept")
    locked.chmod(0o555)
    if os.geteuid() == 0:  # root may write anyway: make the writability check say what it says for others
        real_access = os.access
        monkeypatch.setattr(
            _files.os, "access", lambda p, mode: False if Path(p) == locked else real_access(p, mode)
        )
    try:
        status, out, err = cli(*command, "--out", locked)
        assert status == 2 and out == ""
        one_line_error(err, "locked", "not writable")
    finally:
        locked.chmod(0o755)
    assert [p.name for p in locked.iterdir()] == ["old.h5"] and (locked / "old.h5").read_text() == "kept"


# -------------------------------------------------------------------------------- 5: unreachable scheduler


def _closed_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


def test_an_unreachable_scheduler_is_one_line_naming_it_quickly(here, cli):
    pytest.importorskip("distributed")
    rig = tiny_rig(here / "rig.json")
    spec = tiny_spec(here / "tiny.toml", rig)
    address = f"tcp://127.0.0.1:{_closed_port()}"
    start = time.perf_counter()
    status, _, err = cli("simulate", spec, "--out", "sim", "--scheduler", address, "--scheduler-timeout", 1)
    assert time.perf_counter() - start < 15
    assert status == 1
    one_line_error(
        err,
        f"cannot reach the Dask scheduler at {address} within 1 s",
        "dask scheduler",
        "--scheduler-timeout",
    )
    assert list((here / "sim").iterdir()) == []
    status, _, err = cli("simulate", spec, "--out", "sim", "--scheduler", "localhost")
    assert status == 2
    one_line_error(err, "'localhost' is not a Dask address", "tcp://host:8786")
    status, _, err = cli("simulate", spec, "--out", "sim", "--scheduler", address, "--scheduler-timeout", -3)
    assert status == 2
    one_line_error(err, "--scheduler-timeout -3")


# ----------------------------------------------------------------------- 6: resuming checks what it resumes


@pytest.fixture(scope="module")
def rendered(tmp_path_factory):
    """One tiny real run (1 frame, 128 × 96, 1 spp) into a folder: the spec, the folder and the file."""
    from vocalgrid.cli.main import main

    root = tmp_path_factory.mktemp("resume")
    spec = tiny_spec(root / "tiny.toml", tiny_rig(root / "rig.json"))
    out = root / "sim"
    assert main(["simulate", str(spec), "--out", str(out)]) == 0
    return spec, out, out / "tiny-000.h5"


def test_a_rendered_file_records_its_fingerprint(rendered):
    spec, _, path = rendered
    sequence = load_benchmark(spec).sequences[0]
    with SequenceFile(path) as seq:
        stored = seq.provenance["fingerprint"]
    assert stored == sequence_fingerprint(sequence.spec, seed=sequence.seed)
    assert stored["frames"] == 1 and stored["sequence_format_version"] == "1.2.0"


def test_the_same_run_again_skips(rendered, cli):
    spec, out, _ = rendered
    before = snapshot(out)
    status, text, _ = cli("simulate", spec, "--out", out)
    assert status == 0 and "skipped 1 that existed" in text
    assert snapshot(out) == before


@pytest.mark.parametrize("change, needle", [(["--frames", "2"], "frames 1 → 2"), (["--seed", "6"], "seed")])
def test_other_frames_or_seed_are_refused_naming_file_and_difference(rendered, cli, change, needle):
    spec, out, path = rendered
    before = snapshot(out)
    status, _, err = cli("simulate", spec, "--out", out, *change)
    assert status == 2
    one_line_error(err, str(path), "made with other settings", needle, "--overwrite", "nothing was rendered")
    assert snapshot(out) == before


def test_an_edited_spec_is_refused(rendered, cli, tmp_path):
    spec, out, path = rendered
    edited = tmp_path / "tiny.toml"
    edited.write_text(spec.read_text().replace("distance_mm = 50.0", "distance_mm = 51.0"))
    before = snapshot(out)
    status, _, err = cli("simulate", edited, "--out", out)
    assert status == 2
    one_line_error(err, str(path), "spec (edited", "--overwrite")
    assert snapshot(out) == before


def test_overwrite_redoes_a_file_made_with_other_settings(rendered, cli, tmp_path):
    spec, out, _ = rendered
    copy = tmp_path / "sim"
    copy.mkdir()
    for file in out.iterdir():
        (copy / file.name).write_bytes(file.read_bytes())
    status, _, err = cli("simulate", spec, "--out", copy, "--frames", 2, "--overwrite")
    assert status == 0, err
    with SequenceFile(copy / "tiny-000.h5") as seq:
        assert seq.n_frames == 2 and seq.provenance["fingerprint"]["frames"] == 2
    assert [p.name for p in copy.iterdir()] == ["tiny-000.h5"]  # no temporary left behind


def test_files_without_a_fingerprint_or_damaged_are_refused_then_overwritten(here, cli):
    spec = tiny_spec(here / "tiny.toml", tiny_rig(here / "rig.json"))
    benchmark = load_benchmark(spec)
    out = here / "sim"
    out.mkdir()
    old = fake_result(
        out / "tiny-000.h5", benchmark.sequences[0], fingerprint=False
    )  # an older vocalgrid's file
    before = snapshot(out)
    status, _, err = cli("simulate", spec, "--out", out)
    assert status == 2
    one_line_error(err, str(old), "without a resume fingerprint", "--overwrite")
    damage_global_heap(old)
    before = snapshot(out)
    status, _, err = cli("simulate", spec, "--out", out)
    assert status == 2
    one_line_error(err, str(old), "cannot be checked", "damaged", "--overwrite")
    assert snapshot(out) == before
    results = simulate_benchmark(benchmark, out, overwrite=True)
    assert [r.skipped for r in results] == [False]
    with SequenceFile(old) as seq:
        assert "fingerprint" in seq.provenance


# ------------------------------------------------------------------------------ 7: stale temporaries


def test_a_run_removes_what_killed_runs_left_and_keeps_live_writers(here):
    spec = tiny_spec(here / "tiny.toml", tiny_rig(here / "rig.json"))
    benchmark = load_benchmark(spec)
    out = here / "sim"
    out.mkdir()
    fake_result(out / "tiny-000.h5", benchmark.sequences[0])  # finished: nothing is rendered
    long_ago = time.time() - 3 * 86400
    legacy = out / ".tiny-000.h5.1234.part"
    legacy.write_bytes(b"half")
    os.utime(legacy, (long_ago, long_ago))
    stale = out / f".vocalgrid-tmp-{socket.gethostname()}-1-dead"
    stale.mkdir()
    (stale / "tiny-000.h5").write_bytes(b"half")
    for entry in (stale / "tiny-000.h5", stale):
        os.utime(entry, (long_ago, long_ago))
    live = out / f".vocalgrid-tmp-host-{os.getpid()}-live"  # a running writer's (fresh) staging folder
    live.mkdir()
    (live / "other.h5").write_bytes(b"in progress")
    results = simulate_benchmark(benchmark, out)
    assert [r.skipped for r in results] == [True]
    assert not legacy.exists() and not stale.exists()
    assert (live / "other.h5").read_bytes() == b"in progress"


# ----------------------------------------------------------------------------- 8: damaged manual labels


def _with_manual(path: Path) -> Path:
    make_sequence(path)
    rig = hle_rig()
    (height, width), (nx, ny) = rig.camera.image_shape, rig.grid_shape
    with h5py.File(path, "a") as f:
        group = f.create_group(MANUAL_GROUP)
        group.attrs["offset"] = np.zeros(2, np.int64)
        options = {"compression": "gzip", "compression_opts": 1}
        group.create_dataset("beam_uv_px", data=np.full((2, nx, ny, 2), np.nan), **options)
        labels = np.zeros((2, height, width), np.uint8)
        labels[:, 200:300, 120:130] = 1
        group.create_dataset("labels", data=labels, chunks=(1, height, width), **options)
        group.create_dataset("glottal_midline_px", data=np.zeros((2, 2, 2)))
    return path


def test_damaged_manual_labels_are_one_file_format_error(tmp_path):
    path = _with_manual(tmp_path / "manual.h5")
    assert read_manual_group(path).glottis_masks.shape[0] == 2
    with h5py.File(path, "r") as f:
        chunk = f[f"{MANUAL_GROUP}/labels"].id.get_chunk_info(0)
    data = bytearray(path.read_bytes())
    data[chunk.byte_offset:chunk.byte_offset + chunk.size] = bytes(chunk.size)  # the compressed labels: zeros
    path.write_bytes(bytes(data))
    with pytest.raises(FileFormatError, match="damaged or truncated") as caught:
        read_manual_group(path)
    assert caught.value.path == path and caught.value.field == MANUAL_GROUP
    odd = _with_manual(tmp_path / "odd.h5")
    with h5py.File(odd, "a") as f:
        f[MANUAL_GROUP].attrs["offset"] = "left"
    with pytest.raises(FileFormatError, match="manual.attrs.offset.*two integers"):
        read_manual_group(odd)
