"""The review page in a real browser (issue 26): headless Chromium (Debian's package ``chromium``, driven by
Playwright) opens a recording whose grid index is one beam off, steps through it, shifts the index back,
deletes a dot and adds one by clicking, and saves. The saved file holds exactly those corrections (the same
ops applied through the session in Python give the same file), and scored against the simulator's truth the
index is right again (L1 0)."""

from __future__ import annotations

import shutil
import time

import numpy as np
import pytest

pytestmark = pytest.mark.browser

playwright_api = pytest.importorskip(
    "playwright.sync_api", reason="the browser tests need playwright (the dev extra)"
)
pytest.importorskip(
    "starlette", reason="the review page's extra is not installed: pip install 'vocalgrid[review]'"
)

from review_helpers import l1_against_truth  # noqa: E402
from vocalgrid.datasets.labels import read_labels  # noqa: E402
from vocalgrid.web.server import serve  # noqa: E402
from vocalgrid.workflows.review import ReviewSession, read_review_provenance  # noqa: E402

CHROMIUM_MISSING = (
    "headless Chromium not found: install Debian's package chromium (apt-get install chromium) "
    "to run the review page's browser tests"
)


def chromium_path() -> str | None:
    for name in ("chromium", "chromium-browser"):
        found = shutil.which(name)
        if found:
            return found
    return None


@pytest.fixture(scope="module")
def browser():
    executable = chromium_path()
    if executable is None:
        pytest.skip(CHROMIUM_MISSING)
    with playwright_api.sync_playwright() as driver:
        launched = driver.chromium.launch(executable_path=executable, headless=True)
        try:
            yield launched
        finally:
            launched.close()


@pytest.fixture
def page(browser):
    context = browser.new_context(viewport={"width": 1280, "height": 820}, device_scale_factor=1)
    opened = context.new_page()
    opened.set_default_timeout(15_000)
    opened.errors = []
    opened.elsewhere = []
    opened.on("pageerror", lambda error: opened.errors.append(str(error)))
    opened.on(
        "request",
        lambda request: (
            None
            if request.url.startswith(("http://127.0.0.1:", "data:", "blob:"))
            else opened.elsewhere.append(request.url)
        ),
    )
    yield opened
    context.close()


def wait_shown(page, frame: int) -> None:
    page.wait_for_selector(f"body[data-shown='{frame}'][data-state='ready']")


def wait_edits(page, count: int) -> None:
    page.wait_for_selector(f"body[data-edits='{count}'][data-state='ready']")


def click_image(page, u: float, v: float) -> None:
    x, y = page.evaluate("([u, v]) => vgReview.imageToClient(u, v)", [u, v])
    page.mouse.click(x, y)


def frame_pixels_spread(page) -> float:
    """The grey-level spread of the canvas's middle: a drawn frame is not flat."""
    return page.evaluate("""() => {
        const c = document.getElementById('frame-canvas');
        const d = c.getContext('2d').getImageData(c.width / 2 - 60, c.height / 2 - 60, 120, 120).data;
        let lo = 255, hi = 0;
        for (let k = 0; k < d.length; k += 4) { lo = Math.min(lo, d[k + 1]); hi = Math.max(hi, d[k + 1]); }
        return hi - lo;
    }""")


def test_step_shift_delete_add_save_in_the_browser(page, recording, tmp_path):
    truth = recording["truth_uv_px"]
    wrong_l1, _ = l1_against_truth(read_labels(recording["wrong"]).tracks.uv_px, truth)
    assert wrong_l1 == pytest.approx(1.0)  # the file under review is one beam off everywhere
    with (
        ReviewSession.open(recording["wrong"], recording["video"]) as session,
        serve(session, save_dir=tmp_path) as server,
    ):
        started = time.perf_counter()
        page.goto(server.url)
        wait_shown(page, 0)
        opened_s = time.perf_counter() - started
        assert page.inner_text("#frame-count") == str(session.n_frames)
        assert frame_pixels_spread(page) > 40 and len(page.evaluate("vgReview.state.overlay.dots")) > 100

        page.focus("#frame-canvas")
        for frame in (1, 2):  # step
            page.keyboard.press("ArrowRight")
            wait_shown(page, frame)
        assert page.evaluate("vgReview.state.overlay.frame") == 2 and page.input_value("#frame-number") == "2"
        steps_ms = float(page.get_attribute("body", "data-latency-ms"))

        page.click("#shift-x-minus")  # the index back by one column, every frame at once
        wait_edits(page, 1)
        assert "shift (-1, 0)" in page.inner_text("#consequence")
        page.keyboard.press("Control+z")
        wait_edits(page, 0)
        page.keyboard.press("Control+Shift+z")
        wait_edits(page, 1)

        page.check("input[name='tool'][value='delete']")
        page.evaluate("vgReview.goTo(3)")
        wait_shown(page, 3)
        dots = page.evaluate("vgReview.state.overlay.dots")
        doomed = min(dots, key=lambda d: abs(d["x"] - 9) + abs(d["y"] - 9))  # a dot in the grid's middle
        click_image(page, doomed["u"] + 0.6, doomed["v"] - 0.4)
        wait_edits(page, 2)
        assert (doomed["x"], doomed["y"]) not in {
            (d["x"], d["y"]) for d in page.evaluate("vgReview.state.overlay.dots")
        }

        page.evaluate(
            "vgReview.goTo(5)"
        )  # delete a dot, then add it again by clicking 1.5 px beside its centre
        wait_shown(page, 5)
        missed = [d for d in page.evaluate("vgReview.state.overlay.dots") if (d["x"], d["y"]) == (8, 7)][0]
        click_image(page, missed["u"], missed["v"])
        wait_edits(page, 3)
        page.check("input[name='tool'][value='add']")
        click_image(page, missed["u"] + 1.2, missed["v"] - 0.9)
        page.wait_for_selector("#beam-form:not([hidden])")
        assert (page.input_value("#beam-x"), page.input_value("#beam-y")) == (
            "8",
            "7",
        )  # the beam whose segment passes there
        page.click("#beam-ok")
        wait_edits(page, 4)
        added = [d for d in page.evaluate("vgReview.state.overlay.dots") if (d["x"], d["y"]) == (8, 7)][0]
        assert (
            added["edited"] and np.hypot(added["u"] - missed["u"], added["v"] - missed["v"]) < 0.3
        )  # snapped

        page.fill("#save-name", "reviewed.h5")
        page.click("#save")
        page.wait_for_selector("body[data-saved='reviewed.h5']")
        page.fill("#save-name", "../escaped.h5")
        page.click("#save")
        page.wait_for_selector("#status.error")
        assert "plain file name" in page.inner_text("#status")
        page.screenshot(path=str(tmp_path / "review-page.png"))
        assert not page.errors and not page.elsewhere, (page.errors, page.elsewhere)

    saved = tmp_path / "reviewed.h5"
    assert not (tmp_path.parent / "escaped.h5").exists()
    with ReviewSession.open(
        recording["wrong"], recording["video"]
    ) as expected:  # the same corrections in Python
        expected.apply({"op": "shift", "dx": -1, "dy": 0})
        expected.apply({"op": "delete", "frame": 3, "x": doomed["x"], "y": doomed["y"]})
        expected.apply({"op": "delete", "frame": 5, "x": 8, "y": 7})
        expected.apply(
            {"op": "add", "frame": 5, "u": missed["u"] + 1.2, "v": missed["v"] - 0.9, "x": 8, "y": 7}
        )
        reference = expected.save(tmp_path / "expected.h5")
    got, want = read_labels(saved), read_labels(reference)
    for name in ("uv_px", "xyz_mm", "valid"):
        assert np.array_equal(getattr(got.tracks, name), getattr(want.tracks, name), equal_nan=True), name
    assert not got.tracks.valid[3, doomed["x"], doomed["y"]] and got.tracks.valid[5, 8, 7]
    record = read_review_provenance(saved)
    assert [op["op"] for op in record["edits"]] == ["shift", "delete", "delete", "add"]
    assert record["index_shift"] == [-1, 0] and record["labels"] == str(recording["wrong"])
    l1, matched = l1_against_truth(got.tracks.uv_px, truth)
    assert l1 == 0.0 and matched > 100 * len(truth)  # the shift that was undone: the index is right again
    assert opened_s < 10 and steps_ms < 50, (opened_s, steps_ms)


def test_hover_scrub_play_anchor_glottis_and_epipolar_segments(page, recording, tmp_path):
    with (
        ReviewSession.open(recording["labels"], recording["video"]) as session,
        serve(session, save_dir=tmp_path) as server,
    ):
        n = session.n_frames
        frame = int(np.argmax([sum(len(p) for p in session.glottis(i)) for i in range(n)]))
        before = session.glottis(frame)
        assert before, "the recording has an open glottis"
        page.goto(server.url)
        wait_shown(page, 0)

        dot = session.dots(0)[50]  # hover: the dot's beam, depth, confidence and track
        x, y = page.evaluate("([u, v]) => vgReview.imageToClient(u, v)", [dot["u"], dot["v"]])
        page.mouse.move(x, y)
        tip = page.inner_text("#tooltip")
        assert (
            f"beam ({dot['x']}, {dot['y']})" in tip
            and f"depth {dot['depth_mm']:.2f} mm" in tip
            and f"track {dot['track']}" in tip
        )

        box = page.locator("#timeline").bounding_box()  # scrub: a click three quarters along the timeline
        page.mouse.click(box["x"] + 0.75 * box["width"], box["y"] + box["height"] / 2)
        wait_shown(page, int(0.75 * n))
        page.evaluate("vgReview.goTo(0)")
        wait_shown(page, 0)
        page.click("#play")  # play runs on by itself
        page.wait_for_function("() => Number(document.body.dataset.shown) >= 3")
        page.click("#play")
        assert page.inner_text("#play") == "play"

        page.evaluate("vgReview.goTo(0)")
        wait_shown(page, 0)
        page.check("input[name='tool'][value='anchor']")  # anchor: this dot is the beam one column on
        click_image(page, dot["u"], dot["v"])
        page.wait_for_selector("#beam-form:not([hidden])")
        assert (page.input_value("#beam-x"), page.input_value("#beam-y")) == (str(dot["x"]), str(dot["y"]))
        page.fill("#beam-x", str(dot["x"] - 1))
        page.click("#beam-ok")
        wait_edits(page, 1)
        assert session.index_shift == (-1, 0) and session.info()["index_confidence"] == 1.0
        page.click("#undo")
        wait_edits(page, 0)
        assert session.index_shift == (0, 0)
        page.evaluate(f"vgReview.goTo({frame})")
        wait_shown(page, frame)
        page.check("#show-epipolar")
        page.wait_for_function("() => vgReview.state.epipolar && vgReview.state.epipolar.length > 100")
        page.check("input[name='tool'][value='glottis']")
        u, v = before[0][0]
        x0, y0 = page.evaluate("([u, v]) => vgReview.imageToClient(u, v)", [u, v])
        x1, y1 = page.evaluate("([u, v]) => vgReview.imageToClient(u, v)", [u + 4, v + 2])
        page.keyboard.down("Shift")  # Shift-drag: the whole outline moves
        page.mouse.move(x0, y0)
        page.mouse.down()
        page.mouse.move((x0 + x1) / 2, (y0 + y1) / 2)
        page.mouse.move(x1, y1)
        page.mouse.up()
        page.keyboard.up("Shift")
        wait_edits(page, 1)
        after = session.glottis(frame)
        centre = lambda polygons: np.mean(np.concatenate([np.asarray(p) for p in polygons]),
                                          axis=0)  # noqa: E731
        assert np.allclose(centre(after) - centre(before), [4, 2], atol=1.0)
        assert session.timeline()["edited"][frame] and not page.errors


@pytest.mark.slow
def test_a_16000_frame_recording_opens_and_steps_fast(page, recording, tmp_path):
    """The page over a recording of 16,000 frames: open to the first frame drawn within the budget (3 s on an
    idle 2-core machine; the bound here leaves room for a busy one), a step to the next frame within 50 ms,
    a jump across the recording and the timeline of all frames."""
    from review_helpers import make_long_recording

    labels, video = make_long_recording(tmp_path, recording["labels"], 16_000)
    page.goto("about:blank")
    started = time.perf_counter()
    with ReviewSession.open(labels, video) as session, serve(session, save_dir=tmp_path) as server:
        page.goto(server.url)
        wait_shown(page, 0)
        opened_s = time.perf_counter() - started
        assert page.evaluate("vgReview.state.timeline.coverage.length") == 16_000
        steps = []
        page.focus("#frame-canvas")
        for frame in range(1, 8):
            page.wait_for_timeout(80)  # (a person's pace: the frames ahead are loading meanwhile)
            page.keyboard.press("ArrowRight")
            wait_shown(page, frame)
            steps.append(float(page.get_attribute("body", "data-latency-ms")))
        page.evaluate("vgReview.goTo(15999)")
        wait_shown(page, 15999)
        assert (
            page.evaluate("vgReview.state.overlay.frame") == 15999
            and len(page.evaluate("vgReview.state.overlay.dots")) > 100
        )
        assert not page.errors
    print(f"16,000 frames: opened in {opened_s:.2f} s, steps {steps} ms")
    assert opened_s < 8.0, opened_s
    assert float(np.median(steps)) < 50.0, steps
