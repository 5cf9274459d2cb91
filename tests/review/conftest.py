"""Fixtures of the review page's tests: a small synthetic recording, labelled by ``vocalgrid label``'s runner,
and a copy of its labels with the grid index one beam off (what a wrong global offset looks like)."""

from __future__ import annotations

import pytest
from review_helpers import make_recording


@pytest.fixture(scope="session")
def recording(tmp_path_factory):
    """``{"folder", "video", "labels", "wrong", "truth_uv_px"}``:
    see :func:`review_helpers.make_recording`."""
    return make_recording(tmp_path_factory.mktemp("review"))
