"""The folds in Mitsuba instances of their own (``LarynxScene(instanced=...)``, as prepare_sequence builds
them) give the same ground truth and labels as one flat scene, on a tiny anatomical frame with the glottis
open (folds, glottis, wall and trachea in view)."""

import numpy as np
import pytest

import vocalgrid.simulator.generate as generate
from sim_helpers import QUIET
from vocalgrid.simulator.render import render_frame
from vocalgrid.simulator.scene import LarynxScene
from vocalgrid.simulator.spec import load_benchmark

ANATOMICAL = QUIET + """
[larynx]
model = "anatomical"
length_mm = 13.0
wall_reach_mm = 18.0
"""


def _open_frame(spec, seed):
    prepared = generate.prepare_sequence(spec, seed=seed)
    return prepared, render_frame(prepared.scene, prepared.pose(2), prepared.options, rng=prepared.noise_rng)


def test_instanced_folds_give_the_flat_scenes_truth(tiny_spec_factory, monkeypatch):
    sequence = load_benchmark(tiny_spec_factory(frames=3, extra=ANATOMICAL)).sequences[0]
    instanced, with_groups = _open_frame(sequence.spec, sequence.seed)
    assert instanced.scene._instanced == {"left_fold", "right_fold"}

    def flat_scene(*args, instanced=(), **kwargs):
        return LarynxScene(*args, **kwargs)

    monkeypatch.setattr(generate, "LarynxScene", flat_scene)
    flat, without = _open_frame(sequence.spec, sequence.seed)
    assert not flat.scene._instanced
    a, b = with_groups.truth, without.truth
    assert set(np.unique(a.labels)) == {1, 2, 3, 4} and set(np.unique(a.beam_label)) >= {1, 2, 3, 4}
    assert set(np.unique(a.beam_label[a.beam_visible])) == {2, 3, 4}  # beams on both folds and the wall
    np.testing.assert_array_equal(a.beam_visible, b.beam_visible)
    np.testing.assert_array_equal(a.beam_label, b.beam_label)
    np.testing.assert_array_equal(a.labels, b.labels)
    np.testing.assert_array_equal(a.beam_uv_px, b.beam_uv_px)
    np.testing.assert_array_equal(a.beam_xyz_mm, b.beam_xyz_mm)
    np.testing.assert_array_equal(a.depth_mm, b.depth_mm)
    # the image too (measured equal; a pixel may shade an ulp apart with several Dr.Jit threads)
    assert np.abs(with_groups.frame.astype(int) - without.frame.astype(int)).max() <= 1
    assert with_groups.exposure_scale == pytest.approx(without.exposure_scale, rel=1e-3)
