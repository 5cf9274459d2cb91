"""The review server (issue 26): its routes over a real ReviewSession, and each of its safety rules — loopback
only, the token on every request, no path outside the files it was given, no cross-origin writes, outputs
confined to one folder and never over the input, nothing loaded from elsewhere."""

from __future__ import annotations

import hashlib
import http.client
import json
import re
import socket

import numpy as np
import pytest

pytest.importorskip(
    "starlette", reason="the review page's extra is not installed: pip install 'vocalgrid[review]'"
)
try:  # Starlette's TestClient takes httpx2 (the dev extra), or the older httpx
    import httpx2  # noqa: F401
except ImportError:
    pytest.importorskip("httpx", reason="Starlette's TestClient needs httpx2 (the dev extra)")

from starlette.testclient import TestClient  # noqa: E402
from vocalgrid.datasets.labels import read_labels  # noqa: E402
from vocalgrid.web.server import STATIC_DIR, confine_output_name, make_app, serve  # noqa: E402
from vocalgrid.workflows.review import ReviewSession, read_review_provenance  # noqa: E402

TOKEN = "t0ken-for-the-tests_0123456789"
BASE = "http://127.0.0.1:8765"


def digest(path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


@pytest.fixture
def session(recording):
    with ReviewSession.open(recording["labels"], recording["video"]) as opened:
        yield opened


@pytest.fixture
def client(session, tmp_path):
    save = tmp_path / "out"
    save.mkdir()
    app = make_app(session, TOKEN, save_dir=save)
    with TestClient(app, base_url=BASE) as test_client:
        test_client.save_dir = save
        yield test_client


def post(client, path, body, **headers):
    return client.post(f"/{TOKEN}/api/{path}", content=json.dumps(body),
                       headers={"content-type": "application/json", "origin": BASE, **headers})


# ------------------------------------------------------------------------------------------------ the routes


def test_the_page_and_its_data_are_served_under_the_token(client, session):
    page = client.get(f"/{TOKEN}/")
    assert page.status_code == 200 and page.headers["content-type"].startswith("text/html")
    assert 'src="static/review.js"' in page.text and "<canvas" in page.text
    policy = page.headers["content-security-policy"]
    assert "default-src 'none'" in policy and "script-src 'self'" in policy and "connect-src 'self'" in policy
    assert (
        page.headers["referrer-policy"] == "no-referrer"
        and page.headers["x-content-type-options"] == "nosniff"
    )
    assert client.get(f"/{TOKEN}", follow_redirects=False).headers["location"] == f"/{TOKEN}/"
    for name, kind in (("review.js", "javascript"), ("review.css", "css")):
        answer = client.get(f"/{TOKEN}/static/{name}")
        assert answer.status_code == 200 and kind in answer.headers["content-type"], name
    info = client.get(f"/{TOKEN}/api/info").json()
    assert (
        info["n_frames"] == session.n_frames and info["grid"] == [18, 18] and info["image_size"] == [256, 512]
    )
    assert info["save_dir"] == str(client.save_dir.resolve())
    timeline = client.get(f"/{TOKEN}/api/timeline").json()
    assert len(timeline["coverage"]) == session.n_frames and max(timeline["coverage"]) == 1.0
    png = client.get(f"/{TOKEN}/api/frame/3.png")
    assert (
        png.status_code == 200
        and png.headers["content-type"] == "image/png"
        and png.content == session.frame_png(3)
    )
    overlay = client.get(f"/{TOKEN}/api/frame/3/overlay").json()
    assert overlay["frame"] == 3 and overlay["dots"] == json.loads(json.dumps(session.dots(3)))
    assert len(overlay["dots"]) > 100 and overlay["glottis"] == session.glottis(3)
    segments = client.get(f"/{TOKEN}/api/epipolar").json()
    assert len(segments) > 100 and {"x", "y", "uv0", "uv1"} <= set(segments[0])
    consequence = client.get(f"/{TOKEN}/api/consequence?dx=1&dy=0").json()
    assert consequence["dx"] == 1 and consequence == session.consequence(1, 0)
    assert consequence["dots"] < info["consequence"]["dots"]  # the last column falls off the grid


def test_frames_outside_the_recording_and_bad_requests_are_refused(client, session):
    n = session.n_frames
    for path in (
        f"frame/{n}.png",
        "frame/-1.png",
        "frame/x.png",
        f"frame/{n}/overlay",
        "epipolar?frame=99999",
    ):
        assert client.get(f"/{TOKEN}/api/{path}").status_code == 404, path
    assert client.get(f"/{TOKEN}/api/consequence?dx=one").status_code == 400
    answer = post(client, "apply", {"op": "teleport"})
    assert answer.status_code == 400 and "unknown correction" in answer.json()["error"]
    answer = client.post(
        f"/{TOKEN}/api/apply",
        content="{not json",
        headers={"content-type": "application/json", "origin": BASE},
    )
    assert answer.status_code == 400
    assert post(client, "apply", [1, 2]).status_code == 400
    assert client.get(f"/{TOKEN}/api/apply").status_code == 405  # writes are POSTs
    assert session.info()["edits"] == 0


def test_corrections_undo_redo_and_save_go_through_the_session(client, session, recording):
    before = digest(recording["labels"])
    answer = post(client, "apply", {"op": "shift", "dx": 1, "dy": 0})
    assert answer.status_code == 200 and answer.json()["info"]["index_shift"] == [1, 0]
    assert post(client, "undo", {}).json()["info"]["index_shift"] == [0, 0]
    assert post(client, "redo", {}).json()["info"]["index_shift"] == [1, 0]
    saved = post(client, "save", {"name": "shifted.h5"})
    assert saved.status_code == 200, saved.text
    path = client.save_dir / "shifted.h5"
    assert saved.json()["path"] == str(path.resolve()) and read_review_provenance(path)["index_shift"] == [
        1,
        0,
    ]
    assert read_labels(path).tracks.uv_px.shape == (session.n_frames, 18, 18, 2)
    exported = post(client, "export-hle", {"name": "shifted.json"})
    assert exported.status_code == 200, exported.text
    assert np.asarray(json.loads((client.save_dir / "shifted.json").read_text())["2DPoints"]).shape[1:] == (
        18,
        18,
        2,
    )
    assert digest(recording["labels"]) == before  # the input is never written


# ------------------------------------------------------------------------------------------------ safety


def test_every_request_needs_the_token(client):
    wrong = TOKEN[:-1] + ("x" if TOKEN[-1] != "x" else "y")
    for path in (
        "/",
        "/static/review.js",
        "/api/info",
        "/api/frame/0.png",
        f"/{wrong}/",
        f"/{wrong}/api/info",
        f"/{TOKEN}x/api/info",
        f"/{TOKEN[:8]}/api/info",
        f"/api/{TOKEN}/info",
    ):
        answer = client.get(path)
        assert answer.status_code == 403, path
        assert "token" in answer.text and TOKEN not in answer.text
    assert (
        post(client, "apply", {"op": "shift", "dx": 1, "dy": 0}).status_code == 200
    )  # (the same request, with it)
    forged = client.post(f"/{wrong}/api/apply", content=json.dumps({"op": "shift", "dx": 1, "dy": 0}),
                         headers={"content-type": "application/json", "origin": BASE})
    assert forged.status_code == 403


@pytest.mark.parametrize(
    "host",
    [
        "evil.example",
        "evil.example:8765",
        "127.0.0.1.evil.example",
        "localhost.evil.example:80",
        "192.168.1.20:8765",
        "[::1]:8765",
        "",
    ],
)
def test_requests_for_another_host_are_refused(client, host):
    """DNS rebinding: a page of another site whose name now points to 127.0.0.1 sends its own Host."""
    answer = client.get(f"/{TOKEN}/api/info", headers={"host": host})
    assert answer.status_code == 400 and "127.0.0.1" in answer.text


def test_localhost_by_name_is_served(client):
    assert client.get(f"/{TOKEN}/api/info", headers={"host": "localhost:8765"}).status_code == 200


@pytest.mark.parametrize(
    "origin, site",
    [
        ("http://evil.example", None),
        ("null", None),
        ("http://127.0.0.1:9999", None),
        ("http://localhost:8765", None),
        (None, "cross-site"),
        (None, "same-site"),
    ],
)
def test_writes_from_another_origin_are_refused(client, session, origin, site):
    headers = {"content-type": "application/json"}
    if origin is not None:
        headers["origin"] = origin
    if site is not None:
        headers["sec-fetch-site"] = site
    for path, body in (
        ("apply", {"op": "shift", "dx": 1, "dy": 0}),
        ("undo", {}),
        ("save", {"name": "x.h5"}),
    ):
        answer = client.post(f"/{TOKEN}/api/{path}", content=json.dumps(body), headers=headers)
        assert answer.status_code == 403, (path, answer.text)
    assert session.info()["edits"] == 0 and not (client.save_dir / "x.h5").exists()


def test_a_form_post_cannot_write(client, session):
    """An HTML form of another page can send text/plain or form data without a preflight: refused."""
    for kind in ("text/plain", "application/x-www-form-urlencoded", "multipart/form-data; boundary=x"):
        answer = client.post(
            f"/{TOKEN}/api/apply", content='{"op": "shift", "dx": 1, "dy": 0}', headers={"content-type": kind}
        )
        assert answer.status_code == 415, kind
    assert session.info()["edits"] == 0


@pytest.mark.parametrize(
    "name",
    [
        "../escaped.h5",
        "..",
        "sub/x.h5",
        "/tmp/abs.h5",
        "..\\x.h5",
        ".hidden.h5",
        "x.txt",
        "x.json",
        "",
        " x.h5",
        "a\x00.h5",
        "a\nb.h5",
        "C:x.h5",
        None,
        7,
        ["x.h5"],
    ],
)
def test_the_output_name_is_a_plain_file_name_in_the_save_folder(client, tmp_path, name):
    answer = post(client, "save", {"name": name})
    assert answer.status_code == 400, (name, answer.text)
    assert sorted(p.name for p in client.save_dir.iterdir()) == []
    assert not (tmp_path / "escaped.h5").exists() and not (client.save_dir.parent / "x.h5").exists()


def test_the_inputs_are_never_overwritten(session, recording, tmp_path):
    """Saving into the labels' own folder (the default): the labels file and the video are refused, even with
    overwrite and through a hard link or a symbolic link."""
    folder = recording["folder"]
    before = digest(recording["labels"])
    app = make_app(session, TOKEN)
    (folder / "link-to-labels.h5").unlink(missing_ok=True)
    (folder / "link-to-labels.h5").symlink_to(recording["labels"])
    (folder / "outside.h5").unlink(missing_ok=True)
    (folder / "outside.h5").symlink_to(tmp_path / "elsewhere.h5")
    try:
        with TestClient(app, base_url=BASE) as client:
            assert client.get(f"/{TOKEN}/api/info").json()["save_dir"] == str(folder.resolve())
            for name in ("labels.h5", "clip.h5", "link-to-labels.h5", "outside.h5"):
                for overwrite in (False, True):
                    answer = post(client, "save", {"name": name, "overwrite": overwrite})
                    assert answer.status_code == 400, (name, overwrite)
            assert post(client, "export-hle", {"name": "labels.json"}).status_code == 200
            again = post(client, "export-hle", {"name": "labels.json"})
            assert again.status_code == 400 and "exists" in again.json()["error"]
            assert post(client, "export-hle", {"name": "labels.json", "overwrite": True}).status_code == 200
    finally:
        for name in ("link-to-labels.h5", "outside.h5", "labels.json"):
            (folder / name).unlink(missing_ok=True)
    assert digest(recording["labels"]) == before and not (tmp_path / "elsewhere.h5").exists()


def test_confine_output_name_directly(tmp_path):
    (tmp_path / "in.h5").write_bytes(b"x")
    assert (
        confine_output_name("new.h5", tmp_path, suffixes=(".h5",), protected=[tmp_path / "in.h5"])
        == (tmp_path / "new.h5").resolve()
    )
    with pytest.raises(ValueError, match="input"):
        confine_output_name(
            "in.h5", tmp_path, suffixes=(".h5",), protected=[tmp_path / "in.h5"], overwrite=True
        )
    (tmp_path / "folder.h5").mkdir()
    with pytest.raises(ValueError, match="not a file"):
        confine_output_name("folder.h5", tmp_path, suffixes=(".h5",), protected=[], overwrite=True)


def test_nothing_is_loaded_from_elsewhere():
    """The page works offline: no address of another site in its files."""
    for name in ("index.html", "review.js", "review.css"):
        text = (STATIC_DIR / name).read_text()
        assert not re.search(r"(https?:)?//[a-z0-9.-]+\.[a-z]{2,}", text, re.IGNORECASE), name
        assert "@import" not in text and "cdn" not in text.lower(), name


# -------------------------------------------------------------------------------------------- the real server


def raw_get(port: int, path: str, host: str | None = None) -> tuple[int, bytes]:
    """A GET with the path sent exactly as given (no client normalises ``..`` away)."""
    connection = http.client.HTTPConnection("127.0.0.1", port, timeout=10)
    try:
        connection.putrequest("GET", path, skip_host=True, skip_accept_encoding=True)
        connection.putheader("Host", host or f"127.0.0.1:{port}")
        connection.endheaders()
        response = connection.getresponse()
        return response.status, response.read()
    finally:
        connection.close()


def non_loopback_address() -> str | None:
    """An address of this machine on another interface than loopback, if it has one."""
    probe = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        probe.connect(("10.255.255.255", 1))  # no packet is sent: this only picks the outgoing interface
        address = probe.getsockname()[0]
    except OSError:
        return None
    finally:
        probe.close()
    return None if address.startswith("127.") or address == "0.0.0.0" else address


def test_the_server_listens_on_loopback_only_and_refuses_paths_outside(session):
    with serve(session) as server:
        port = server.port
        assert server.url == f"http://127.0.0.1:{port}/{server.token}/" and len(server.token) >= 30
        assert server._socket.getsockname()[0] == "127.0.0.1"
        status, page = raw_get(port, f"/{server.token}/")
        assert status == 200 and b"<canvas" in page
        secret = server.token
        for path in (
            f"/{secret}/static/../../pyproject.toml",
            f"/{secret}/static/../server.py",
            f"/{secret}/../{secret}/api/info",
            f"/{secret}/static/..%2f..%2fpyproject.toml",
            f"/{secret}/static/%2e%2e/%2e%2e/pyproject.toml",
            f"/{secret}/static/..%5c..%5cpyproject.toml",
            f"/{secret}/static/server.py",
            f"/{secret}/static/__init__.py",
            f"/{secret}/static/",
            f"/{secret}/api/frame/..%2f0.png",
            f"/{secret}/static/review.js%00.py",
            "/../pyproject.toml",
            f"/{secret}/static//etc/passwd",
        ):
            status, body = raw_get(port, path)
            assert status in (400, 403, 404), (path, status)
            assert b"[project]" not in body and b"import" not in body, path
        status, _ = raw_get(port, f"/{secret}/api/info", host="evil.example")
        assert status == 400
        other = non_loopback_address()
        if other is not None:  # nothing answers on the machine's other interfaces
            with pytest.raises(OSError):
                socket.create_connection((other, port), timeout=2).close()
    with pytest.raises(OSError):  # closed: the port no longer answers
        socket.create_connection(("127.0.0.1", port), timeout=2).close()


def test_a_busy_port_is_a_clear_error(session):
    with serve(session) as first:
        with pytest.raises(ValueError, match=f"port {first.port} .* in use"):
            serve(session, port=first.port)
