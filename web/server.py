"""The review page's server: a Starlette app over one :class:`~vocalgrid.workflows.review.ReviewSession`.

Every route lives under ``/TOKEN/`` (a random token made per server; the page's own requests are relative,
so they carry it by themselves). What the app refuses, before any route runs:

- a request whose ``Host`` is not the loopback name it was served on (``127.0.0.1`` / ``localhost``: a web
  page that renames its own server to 127.0.0.1 — DNS rebinding — gets nothing);
- a path that does not start with the token (403), and a path with ``..`` or an encoded separator (400);
- a write (any method but GET / HEAD) whose ``Origin`` is another site, whose ``Sec-Fetch-Site`` says it was
  sent from another site, or whose body is not ``application/json`` (so no HTML form of another page can
  post to it: such a post needs a CORS preflight, which this server never grants).

It serves three static files by name (a fixed list: no file system path comes from a request), the frames
and labels through the session, and writes only into one folder (the labels input's, or ``save_dir``), under
a plain file name, never over the labels or video it was given. The page loads nothing from elsewhere (its
``Content-Security-Policy`` says so to the browser), so it works offline.
"""

from __future__ import annotations

import hmac
import json
import logging
import os
import secrets
import socket
import threading
import time
import webbrowser
from collections.abc import Callable
from pathlib import Path
from typing import Any

try:  # the optional extra: ``pip install 'vocalgrid[review]'``
    import uvicorn
    from starlette.applications import Starlette
    from starlette.concurrency import run_in_threadpool
    from starlette.requests import Request
    from starlette.responses import PlainTextResponse, RedirectResponse, Response
    from starlette.routing import Mount, Route
except ImportError as error:  # pragma: no cover - exercised by a test that blocks starlette
    raise ImportError(
        "the review page needs the web library of the optional extra: pip install 'vocalgrid[review]'"
    ) from error

from vocalgrid.datasets.files import dumps_json

__all__ = ["make_app", "serve", "ReviewServer", "LOOPBACK", "STATIC_DIR", "confine_output_name"]

log = logging.getLogger(__name__)

#: The only interface the server listens on.
LOOPBACK = "127.0.0.1"
#: Host names a request may give (with any port): the loopback address and its name.
_LOCAL_HOSTS = ("127.0.0.1", "localhost")
STATIC_DIR = Path(__file__).resolve().parent / "static"
#: The static files the page is made of, by the name the page asks for: nothing else is served from disk.
_STATIC = {
    "index.html": "text/html; charset=utf-8",
    "review.js": "text/javascript; charset=utf-8",
    "review.css": "text/css; charset=utf-8",
}
_SECURITY_HEADERS = {
    # Nothing from elsewhere: scripts, styles, images and requests come from this server only.
    "content-security-policy": (
        "default-src 'none'; script-src 'self'; style-src 'self'; img-src 'self' blob: data:; "
        "connect-src 'self'; form-action 'none'; frame-ancestors 'none'; base-uri 'none'"
    ),
    "x-content-type-options": "nosniff",
    "referrer-policy": "no-referrer",  # the token is in the URL: never send it on
    "x-frame-options": "DENY",
    "cross-origin-resource-policy": "same-origin",
}
#: Suffixes of what the page may write: the labels file (ours) and the HLE layout export.
SAVE_SUFFIXES = (".h5",)
EXPORT_SUFFIXES = (".json",)


def _json(data: Any, status: int = 200) -> Response:
    """Strict JSON (NaN → null), never cached."""
    try:  # plain Python values (the session's): the fast encoder
        text = json.dumps(data, allow_nan=False, separators=(",", ":"))
    except (TypeError, ValueError):  # numpy values or NaN: the datasets' one JSON rule
        text = dumps_json(data, indent=None)
    return Response(
        text, status_code=status, media_type="application/json", headers={"cache-control": "no-store"}
    )


def _error(message: str, status: int = 400) -> Response:
    return _json({"ok": False, "error": message}, status)


def confine_output_name(name: Any, folder: Path, *, suffixes: tuple[str, ...], protected: list[Path],
                        overwrite: bool = False) -> Path:
    """The path a page's output name ``name`` stands for inside ``folder``, or ValueError.

    ``name`` must be a plain file name (no separator, no ``..``, no leading dot, no control characters)
    ending in one of ``suffixes``; the path it makes must lie directly in ``folder`` after symbolic links are
    resolved, must not be any of ``protected`` (the inputs: not even through another name of the same file),
    and must not exist unless ``overwrite``.
    """
    if not isinstance(name, str) or not name.strip():
        raise ValueError("give a file name to write")
    if name != name.strip() or len(name) > 200:
        raise ValueError(f"not a plain file name: {name!r}")
    if any(sep in name for sep in ("/", "\\", os.sep, os.altsep or "/")) or name in (".", ".."):
        raise ValueError(f"a plain file name without folders, please: {name!r}")
    if name.startswith(".") or any(ord(c) < 32 or ord(c) == 127 for c in name) or ":" in name:
        raise ValueError(f"not a plain file name: {name!r}")
    if not name.lower().endswith(suffixes):
        raise ValueError(f"the file name must end in {' or '.join(suffixes)}: {name!r}")
    folder = folder.resolve()
    target = (folder / name).resolve()
    if target.parent != folder:  # a symbolic link that leads elsewhere
        raise ValueError(f"{name!r} leads outside {folder}")
    for path in protected:
        if path is None:
            continue
        path = Path(path)
        if target == path.resolve() or (target.exists() and path.exists() and os.path.samefile(target, path)):
            raise ValueError(
                f"{name!r} is an input of this review ({path}): choose another name, the input is never "
                "overwritten"
            )
    if target.exists() and not overwrite:
        raise ValueError(f"{target} exists: choose another name (or allow overwriting it)")
    if target.exists() and not target.is_file():
        raise ValueError(f"{target} exists and is not a file")
    return target


def _inputs(session: Any) -> list[Path]:
    """The files a session reads (never written over)."""
    if hasattr(session, "labels_path"):
        paths = (session.labels_path, getattr(session, "video_path", None))
    else:
        info = session.info()
        paths = (info.get("labels_path"), info.get("video_path"))
    return [Path(p) for p in paths if p]


def output_folder(session: Any, save_dir: os.PathLike[str] | str | None = None) -> Path:
    """Where the page writes: ``save_dir``, else the folder of the session's labels file (resolved)."""
    if save_dir is not None:
        folder = Path(save_dir)
        if not folder.is_dir():
            raise ValueError(f"the save folder {folder} is not a folder")
        return folder.resolve()
    inputs = _inputs(session)
    return (inputs[0].parent if inputs else Path.cwd()).resolve()


class _Guard:
    """ASGI middleware: the token, the Host, the path and the writes' origin checked before any route."""

    def __init__(self, app: Callable, token: str) -> None:
        self.app = app
        self.prefix = f"/{token}".encode()

    async def __call__(self, scope, receive, send) -> None:
        if scope["type"] != "http":  # lifespan (off) and websockets (none) are not served
            return await self.app(scope, receive, send)
        refusal = self.refusal(scope)
        if refusal is not None:
            response = PlainTextResponse(refusal[1], status_code=refusal[0], headers=_SECURITY_HEADERS)
            return await response(scope, receive, send)

        async def send_with_headers(message):
            if message["type"] == "http.response.start":
                headers = [
                    (k, v)
                    for k, v in message.get("headers", [])
                    if k.decode().lower() not in _SECURITY_HEADERS
                ]
                headers += [(k.encode(), v.encode()) for k, v in _SECURITY_HEADERS.items()]
                message = {**message, "headers": headers}
            await send(message)

        return await self.app(scope, receive, send_with_headers)

    def refusal(self, scope) -> tuple[int, str] | None:
        headers = {k.decode("latin-1").lower(): v.decode("latin-1") for k, v in scope.get("headers", [])}
        host = headers.get("host", "")
        if _host_name(host).lower() not in _LOCAL_HOSTS:
            return 400, "this server answers only requests for 127.0.0.1 or localhost"
        raw = scope.get("raw_path") or scope["path"].encode()
        raw = raw.split(b"?", 1)[0]
        if not _token_matches(raw, self.prefix):
            return 403, "open the address that vocalgrid review printed (with its token)"
        lowered = raw.lower()
        if b"/../" in lowered + b"/" or b"/./" in lowered + b"/" or b"%2f" in lowered or b"%5c" in lowered \
                or b"%2e" in lowered or b"\\" in lowered or b"%00" in lowered:
            return 400, "no such path"
        if scope["method"] not in ("GET", "HEAD"):
            own = f"http://{host}"
            origin = headers.get("origin")
            if origin is not None and origin != own:
                return 403, "writes are accepted only from the review page itself"
            if headers.get("sec-fetch-site", "same-origin") not in ("same-origin", "none"):
                return 403, "writes are accepted only from the review page itself"
            if headers.get("content-type", "").split(";")[0].strip().lower() != "application/json":
                return 415, "writes take a JSON body (content-type: application/json)"
        return None


def _host_name(host: str) -> str:
    """The name of a ``Host`` header without its port (``[::1]:80`` → ``[::1]``)."""
    if host.startswith("["):
        return host.split("]", 1)[0] + "]"
    return host.rsplit(":", 1)[0] if ":" in host else host


def _token_matches(raw_path: bytes, prefix: bytes) -> bool:
    head = raw_path[: len(prefix)]
    rest = raw_path[len(prefix):]
    return hmac.compare_digest(head, prefix) and (rest == b"" or rest.startswith(b"/"))


def make_app(session: Any, token: str, *, save_dir: os.PathLike[str] | str | None = None,
             static_dir: os.PathLike[str] | str | None = None) -> Callable:
    """The review app (an ASGI app: the Starlette routes behind the guard that checks host, token, path and
    origin) over ``session`` (a :class:`~vocalgrid.workflows.review.ReviewSession`, which is safe to call from
    the server's worker threads), answering under ``/TOKEN/`` only.

    Outputs are written into ``save_dir`` (default: the folder of the session's labels file), under a plain
    file name, never over the session's inputs.
    """
    if not isinstance(token, str) or len(token) < 16 or not token.replace("-", "").replace("_", "").isalnum():
        raise ValueError("token must be a URL-safe random string of at least 16 characters")
    static = Path(static_dir) if static_dir is not None else STATIC_DIR
    inputs = _inputs(session)
    folder = output_folder(session, save_dir)

    async def call(function: Callable, *args: Any) -> Any:
        return await run_in_threadpool(
            function, *args
        )  # (the session is thread-safe: it holds a lock of its own)

    async def answer(function: Callable, *args: Any) -> Response:
        try:
            return _json(await call(function, *args))
        except (ValueError, KeyError, TypeError, IndexError) as error:
            return _error(str(error))

    def frame_index(request: Request) -> int | Response:
        try:
            index = int(request.path_params["index"])
        except (KeyError, ValueError):
            return _error("frame must be a whole number", 404)
        if not 0 <= index < session.n_frames:
            return _error(f"no frame {index}: the recording has frames 0 … {session.n_frames - 1}", 404)
        return index

    async def body(request: Request) -> dict | Response:
        try:
            data = await request.json()
        except ValueError:
            return _error("the body is not JSON")
        if not isinstance(data, dict):
            return _error("the body must be a JSON object")
        return data

    async def page(request: Request) -> Response:
        return await static_file(request, "index.html")

    async def static_file(request: Request, name: str | None = None) -> Response:
        name = name or request.path_params["name"]
        media = _STATIC.get(name)
        if media is None:
            return PlainTextResponse("no such file", status_code=404)
        content = await run_in_threadpool((static / name).read_bytes)
        return Response(content, media_type=media, headers={"cache-control": "no-cache"})

    async def info(request: Request) -> Response:
        data = await call(session.info)
        return _json({**data, "save_dir": str(folder)})

    async def timeline(request: Request) -> Response:
        return await answer(session.timeline)

    async def frame_png(request: Request) -> Response:
        index = frame_index(request)
        if isinstance(index, Response):
            return index
        png = await call(session.frame_png, index)
        return Response(png, media_type="image/png", headers={"cache-control": "private, max-age=3600"})

    async def overlay(request: Request) -> Response:
        index = frame_index(request)
        if isinstance(index, Response):
            return index

        def both(i: int) -> dict:
            return {"frame": i, "dots": session.dots(i), "glottis": session.glottis(i)}

        return await answer(both, index)

    async def epipolar(request: Request) -> Response:
        frame = request.query_params.get("frame")
        if frame is None:
            return await answer(session.epipolar)
        request.path_params["index"] = frame
        index = frame_index(request)
        if isinstance(index, Response):
            return index
        return await answer(session.epipolar, index)

    async def consequence(request: Request) -> Response:
        try:
            dx = int(request.query_params.get("dx", "0"))
            dy = int(request.query_params.get("dy", "0"))
        except ValueError:
            return _error("dx and dy must be whole numbers of beams")
        return await answer(session.consequence, dx, dy)

    async def apply(request: Request) -> Response:
        op = await body(request)
        if isinstance(op, Response):
            return op
        return await answer(session.apply, op)

    async def undo(request: Request) -> Response:
        return await answer(session.undo)

    async def redo(request: Request) -> Response:
        return await answer(session.redo)

    def writer(method: str, suffixes: tuple[str, ...]):
        async def write(request: Request) -> Response:
            data = await body(request)
            if isinstance(data, Response):
                return data

            def confined_write():
                target = confine_output_name(data.get("name"), folder, suffixes=suffixes, protected=inputs,
                                             overwrite=bool(data.get("overwrite", False)))
                return getattr(session, method)(target)

            try:
                written = await call(confined_write)
            except (ValueError, TypeError) as error:
                return _error(str(error))
            except OSError as error:
                return _error(f"could not write: {error.strerror or error}", 500)
            return _json({"ok": True, "path": str(written), "name": Path(written).name})

        return write

    routes = [
        Route("/", page),
        Route("/static/{name}", static_file),
        Route("/api/info", info),
        Route("/api/timeline", timeline),
        Route("/api/frame/{index}.png", frame_png),
        Route("/api/frame/{index}/overlay", overlay),
        Route("/api/epipolar", epipolar),
        Route("/api/consequence", consequence),
        Route("/api/apply", apply, methods=["POST"]),
        Route("/api/undo", undo, methods=["POST"]),
        Route("/api/redo", redo, methods=["POST"]),
        Route("/api/save", writer("save", SAVE_SUFFIXES), methods=["POST"]),
        Route("/api/export-hle", writer("export_hle", EXPORT_SUFFIXES), methods=["POST"]),
    ]

    async def to_slash(request: Request) -> Response:
        return RedirectResponse(f"/{token}/", status_code=307)

    app = Starlette(routes=[Route(f"/{token}", to_slash), Mount(f"/{token}", routes=routes)])
    app.state.session = session
    app.state.save_dir = folder
    return _Guard(app, token)


class ReviewServer:
    """A review page being served in a background thread: ``.url`` to open, ``.close()`` to stop (also as a
    context manager). ``.wait()`` blocks until it stops (Ctrl-C in a terminal)."""

    def __init__(self, session: Any, *, port: int = 0, save_dir: os.PathLike[str] | str | None = None,
                 token: str | None = None) -> None:
        self.session = session
        #: Close the session with the server (set where the server's opener opened the session for it).
        self.owns_session = False
        self.token = token or secrets.token_urlsafe(24)
        self.save_dir = output_folder(session, save_dir)  # (checked before the port is taken)
        self._socket = _bind_loopback(port)
        self.port = int(self._socket.getsockname()[1])
        self.url = f"http://{LOOPBACK}:{self.port}/{self.token}/"
        app = make_app(session, self.token, save_dir=self.save_dir)
        config = uvicorn.Config(app, log_level="warning", access_log=False, lifespan="off", ws="none",
                                timeout_graceful_shutdown=2)
        self._server = uvicorn.Server(config)
        self._failure: BaseException | None = None
        self._thread = threading.Thread(target=self._run, name=f"vocalgrid-review-{self.port}", daemon=True)
        self._thread.start()
        deadline = time.monotonic() + 10.0
        while not self._server.started:
            if not self._thread.is_alive() or time.monotonic() > deadline:
                self.close()
                raise RuntimeError(
                    f"the review server did not start{': ' + str(self._failure) if self._failure else ''}"
                )
            time.sleep(0.01)
        # What the page asks first, computed while the browser starts (the first call builds the session's
        # tables).
        threading.Thread(target=self._warm_up, name=f"vocalgrid-review-warm-{self.port}", daemon=True).start()

    def _warm_up(self) -> None:
        try:
            self.session.info()
        except Exception:  # pragma: no cover - the page's own request reports it
            log.debug("warming the review session up failed", exc_info=True)

    def _run(self) -> None:
        try:
            self._server.run(sockets=[self._socket])
        except BaseException as error:  # pragma: no cover - reported by __init__
            self._failure = error

    @property
    def running(self) -> bool:
        return self._thread.is_alive()

    def open_browser(self) -> bool:
        """Open the page in the default browser; False where none could be started."""
        try:
            return webbrowser.open(self.url)
        except webbrowser.Error:
            return False

    def wait(self, timeout: float | None = None) -> None:
        """Block until the server stops (or ``timeout`` seconds pass); Ctrl-C reaches the caller."""
        end = None if timeout is None else time.monotonic() + timeout
        while self._thread.is_alive() and (end is None or time.monotonic() < end):
            self._thread.join(0.2)

    def close(self) -> None:
        """Stop serving (idempotent)."""
        self._server.should_exit = True
        if self._thread.is_alive() and self._thread is not threading.current_thread():
            self._thread.join(5.0)
        try:
            self._socket.close()
        except OSError:  # pragma: no cover
            pass
        if self.owns_session and hasattr(self.session, "close"):
            self.session.close()

    def __enter__(self) -> ReviewServer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __repr__(self) -> str:
        return f"ReviewServer(url={self.url!r}, running={self.running})"

    def _repr_html_(self) -> str:  # a link in a notebook
        return (
            f'<a href="{self.url}" target="_blank" rel="noopener noreferrer">vocalgrid review: {self.url}</a>'
        )


def _bind_loopback(port: int) -> socket.socket:
    """A listening TCP socket on 127.0.0.1 only (``port`` 0: a free one)."""
    if not isinstance(port, int) or not 0 <= port <= 65535:
        raise ValueError(f"port must be 0 … 65535, got {port!r}")
    sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    try:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        sock.bind((LOOPBACK, port))
        sock.listen(64)
    except OSError as error:
        sock.close()
        if port and error.errno in (98, 48, 10048):  # EADDRINUSE (Linux, macOS, Windows)
            raise ValueError(
                f"port {port} on {LOOPBACK} is in use: choose another with --port, or 0 for any free one"
            ) from None
        raise
    sock.set_inheritable(False)
    return sock


def serve(session: Any, *, port: int = 0, save_dir: os.PathLike[str] | str | None = None,
          open_browser: bool = False) -> ReviewServer:
    """Serve the review page over ``session`` on 127.0.0.1 in a background thread; returns the running
    :class:`ReviewServer` (``.url``, ``.close()``, a context manager)."""
    server = ReviewServer(session, port=port, save_dir=save_dir)
    if open_browser:
        server.open_browser()
    return server
