"""``vocalgrid review`` and ``vg.review`` (issue 26): the command serves, prints its address and stops on
Ctrl-C; the Python entry does not block; a labels file that does not fit the video is one clear error; without
the optional extra, ``import vocalgrid`` and ``vocalgrid --help`` still work and ``vocalgrid review`` says
what to install."""

from __future__ import annotations

import json
import signal
import socket
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import numpy as np
import pytest
from vocalgrid.cli.main import main
from vocalgrid.datasets import Sequence, write_sequence
from vocalgrid.toolkit.geometry import hle_rig

ROOT = Path(__file__).resolve().parents[2]
HAS_EXTRA = all(__import__("importlib").util.find_spec(name) for name in ("starlette", "uvicorn"))
needs_extra = pytest.mark.skipif(
    not HAS_EXTRA, reason="the review extra is not installed: pip install 'vocalgrid[review]'"
)

BLOCK_EXTRA = "import sys\nfor name in ('starlette', 'uvicorn'):\n    sys.modules[name] = None\n"


def get_json(url: str):
    with urllib.request.urlopen(url, timeout=10) as response:
        return json.loads(response.read())


def test_without_the_extra_vocalgrid_imports_and_review_says_what_to_install(recording):
    code = BLOCK_EXTRA + f"""
import vocalgrid as vg
from vocalgrid.cli.main import main, build_parser
assert "review" in build_parser().format_help()
status = main(["review", {str(recording['labels'])!r}, "--no-browser"])
try:
    vg.review({str(recording['labels'])!r})
except ImportError as error:
    print("python:", error)
else:
    raise SystemExit("vg.review ran without the extra")
sys.exit(status)
"""
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert result.returncode == 2, result.stderr + result.stdout
    lines = [line for line in result.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and "Traceback" not in result.stderr, result.stderr
    assert lines[0].startswith("vocalgrid review: error:") and "pip install 'vocalgrid[review]'" in lines[0]
    assert "pip install 'vocalgrid[review]'" in result.stdout  # vg.review's ImportError says it too
    helped = subprocess.run(
        [
            sys.executable,
            "-c",
            BLOCK_EXTRA + "from vocalgrid.cli.main import main\nmain(['review', '--help'])",
        ],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert helped.returncode == 0 and "--no-browser" in helped.stdout and "127.0.0.1" in helped.stdout


@needs_extra
def test_the_command_serves_until_ctrl_c(recording):
    process = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "vocalgrid.cli.main",
            "review",
            str(recording["labels"]),
            "--video",
            str(recording["video"]),
            "--no-browser",
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        cwd=ROOT,
    )
    try:
        url = process.stdout.readline().strip()
        assert url.startswith("http://127.0.0.1:") and url.endswith("/"), (
            url,
            process.stderr.read() if process.poll() is not None else "",
        )
        info = get_json(url + "api/info")
        assert (
            info["n_frames"] == len(recording["truth_uv_px"])
            and Path(info["labels_path"]) == recording["labels"]
        )
        with pytest.raises(urllib.error.HTTPError) as refused:
            urllib.request.urlopen(
                url.rsplit("/", 2)[0] + "/api/info", timeout=10
            )  # the same server, no token
        assert refused.value.code == 403
        process.send_signal(signal.SIGINT)
        status = process.wait(timeout=20)
        err = process.stderr.read()
    finally:
        if process.poll() is None:
            process.kill()
            process.wait()
    assert status == 0, err
    assert "127.0.0.1 only" in err and "stopped" in err and "Traceback" not in err


@needs_extra
def test_labels_that_do_not_fit_the_video_are_one_clear_error(recording, tmp_path, capsys):
    rig = hle_rig()
    other = write_sequence(
        tmp_path / "other.h5", Sequence(frames=np.zeros((3, 512, 256), np.uint8), fps=4000.0, rig=rig, gt={})
    )
    status = main(["review", str(recording["labels"]), "--video", str(other), "--no-browser"])
    err = capsys.readouterr().err
    lines = [line for line in err.splitlines() if line.strip()]
    assert status == 2 and len(lines) == 1 and lines[0].startswith("vocalgrid review: error:"), err
    assert "does not belong" in lines[0] and "other.h5" in lines[0]
    status = main(
        ["review", str(recording["labels"]), "--save-dir", str(tmp_path / "missing"), "--no-browser"]
    )
    assert status == 2 and "--save-dir" in capsys.readouterr().err
    status = main(["review", str(tmp_path / "nothing.h5"), "--no-browser"])
    assert status == 2 and "nothing.h5" in capsys.readouterr().err


@needs_extra
def test_python_review_does_not_block_and_closes(recording):
    import vocalgrid as vg

    started = time.perf_counter()
    with vg.review(recording["labels"], recording["video"]) as page:
        assert time.perf_counter() - started < 10
        assert page.url.startswith("http://127.0.0.1:") and page.running
        assert get_json(page.url + "api/info")["grid"] == [18, 18]
        assert page.url in page._repr_html_()
        port, session = page.port, page.session
    assert not page.running
    with pytest.raises(OSError):
        socket.create_connection(("127.0.0.1", port), timeout=2).close()
    with pytest.raises(ValueError, match="closed"):  # the session it opened is closed with it
        session.dots(0)
    page.close()  # twice is fine


@needs_extra
def test_vg_review_stays_the_function_once_the_page_package_is_imported(recording):
    """The page's package is ``vocalgrid.web``, so importing it (as the command does) leaves ``vg.review``
    alone."""
    import importlib

    import vocalgrid as vg

    importlib.import_module("vocalgrid.web.server")
    assert callable(vg.review) and vg.review.__module__ == "vocalgrid"
    with vg.review(recording["labels"], recording["video"]) as page:
        assert get_json(page.url + "api/info")["n_frames"] == len(recording["truth_uv_px"])
