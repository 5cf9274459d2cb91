"""The image lattice (``toolkit.labelling.lattice.build_lattice``): relative grid coordinates from dots
alone."""

import numpy as np

from vocalgrid.toolkit.labelling.lattice import build_lattice

STEP_X, STEP_Y = np.array([-9.6, 0.8]), np.array([-0.7, -9.5])


def _grid(nx: int, ny: int, origin=(200.0, 400.0)) -> tuple[np.ndarray, np.ndarray]:
    gx, gy = np.meshgrid(np.arange(nx), np.arange(ny), indexing="ij")
    xy = np.stack([gx.ravel(), gy.ravel()], axis=1)
    return np.asarray(origin) + xy[:, :1] * STEP_X + xy[:, 1:] * STEP_Y, xy


def test_a_regular_lattice_is_one_patch_with_its_own_coordinates():
    uv, xy = _grid(10, 8)
    jitter = np.random.default_rng(0).normal(scale=0.3, size=uv.shape)
    patches = build_lattice(uv + jitter, STEP_X, STEP_Y)
    assert patches.n_patches == 1 and np.all(patches.patch == 0)
    # coordinates are the grid's up to one offset
    offset = xy - patches.coords
    assert np.all(offset == offset[0])


def test_a_patch_never_spans_more_than_the_grid():
    uv, _ = _grid(22, 20)  # a lattice larger than an 18 x 18 grid (dots of two depths linked, say)
    whole = build_lattice(uv, STEP_X, STEP_Y)
    assert whole.n_patches == 1
    capped = build_lattice(uv, STEP_X, STEP_Y, max_extent=(18, 18))
    for p in range(capped.n_patches):
        coords = capped.coords[capped.members(p)]
        assert np.all(coords.max(axis=0) - coords.min(axis=0) <= 17)
    assert capped.n_patches >= 2


def test_a_depth_step_across_the_epipolar_lines_cuts_the_patch():
    uv, xy = _grid(10, 8)
    along = np.tile(np.array([np.cos(np.radians(-30)), np.sin(np.radians(-30))]), (len(uv), 1))
    across = np.array([-along[0, 1], along[0, 0]])
    moved = uv.copy()
    moved[xy[:, 0] >= 5] += 0.5 * 9.5 * across  # half a spacing across the lines: no depth change does that
    patches = build_lattice(moved, STEP_X, STEP_Y, along=along)
    assert patches.n_patches == 2
    assert len({patches.patch[i] for i in np.flatnonzero(xy[:, 0] < 5)}) == 1
