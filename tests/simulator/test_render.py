"""render_frame and the one-kernel passes: the same numbers as the separate passes, the same frames and
truth as simulate_sequence writes; the Cornell-box bench and the alternating cost comparison run."""

import math

import numpy as np
import pytest

from sim_helpers import QUIET
from vocalgrid.datasets import read_sequence
from vocalgrid.simulator.costs import alternating_render_costs, cornell_box
from vocalgrid.simulator.generate import SequenceFrames, prepare_sequence, simulate_sequence
from vocalgrid.simulator.render import FRAME_STAGES, passes_share_rays, render_passes
from vocalgrid.simulator.spec import load_benchmark

pytestmark = pytest.mark.slow

#: A textured, bump-mapped, narrow-light look (as invivo-real): texture lookups and a cut-off spot light.
TEXTURED = """
[appearance]
mottling_contrast = 0.2
vessel_contrast = 0.2
relief_mm = 0.02
light_cutoff_deg = 24.0
"""


def _prepared(spec_path, frames=3):
    sequence = load_benchmark(spec_path, frames=frames).sequences[0]
    return sequence, prepare_sequence(sequence.spec, seed=sequence.seed)


@pytest.mark.parametrize("extra", ["", TEXTURED], ids=["plain", "textured"])
def test_one_kernel_passes_equal_the_separate_passes_bit_for_bit(tiny_spec_factory, extra):
    _, prepared = _prepared(tiny_spec_factory(frames=3, extra=extra))
    scene = prepared.scene
    assert passes_share_rays(scene)
    for f in range(3):
        scene.set_vertices(prepared.pose(f).vertices_mm)
        tissue, laser = render_passes(scene, seeds=(11, 12))
        assert (
            tissue.dtype == laser.dtype == np.float32
            and tissue.shape == laser.shape == scene.camera_rays.shape
        )
        assert laser.max() > 0 and tissue.max() > 0
        np.testing.assert_array_equal(
            tissue, scene.render_tissue(seed=3)
        )  # direct light only: no seed matters
        np.testing.assert_array_equal(laser, scene.render_laser(seed=4))


def test_indirect_bounces_render_the_passes_apart(tiny_spec_factory):
    _, prepared = _prepared(tiny_spec_factory(frames=1, extra="[appearance]\nindirect_bounces = 1\n"))
    scene = prepared.scene
    assert not passes_share_rays(scene)
    scene.set_vertices(prepared.pose(0).vertices_mm)
    tissue, laser = render_passes(scene, seeds=(5, 6))
    np.testing.assert_array_equal(tissue, scene.render_tissue(seed=5))
    np.testing.assert_array_equal(laser, scene.render_laser(seed=6))


def test_render_frame_gives_what_simulate_sequence_writes(tiny_spec_factory, tmp_path):
    sequence, prepared = _prepared(tiny_spec_factory(frames=3, extra=QUIET))
    path = tmp_path / "seq.h5"
    simulate_sequence(sequence.spec, seed=sequence.seed, out_path=path)
    written = read_sequence(path)
    with SequenceFrames(prepared) as frames:
        rendered = [frames.render_next() for _ in range(3)]
        with pytest.raises(ValueError, match="all 3 frames"):
            frames.render_next()
    for f, out in enumerate(rendered):
        assert set(out.seconds) == set(FRAME_STAGES) and all(v >= 0 for v in out.seconds.values())
        truth = out.truth
        np.testing.assert_array_equal(truth.beam_uv_px, written.gt["beam_uv_px"][f])
        np.testing.assert_array_equal(truth.beam_xyz_mm, written.gt["beam_xyz_mm"][f])
        np.testing.assert_array_equal(truth.beam_visible, written.gt["beam_visible"][f])
        np.testing.assert_array_equal(truth.depth_mm, written.gt["depth_mm"][f])
        np.testing.assert_array_equal(truth.labels, written.gt["labels"][f])
        np.testing.assert_array_equal(truth.surfaces_mm["left"], written.gt["surface/left/vertices"][f])
        # Two scene instances may shade a pixel an ulp apart with several Dr.Jit threads (a parallel sum
        # in Mitsuba: one thread renders them alike), which can move a grey level by one; the truth is exact.
        difference = np.abs(out.frame.astype(int) - written.frames[f].astype(int))
        assert difference.max() <= 1 and np.count_nonzero(difference) <= 1e-3 * difference.size
    assert math.isclose(rendered[0].exposure_scale, written.provenance["exposure_scale"], rel_tol=1e-12)


def test_cornell_box_reference_frame():
    image = cornell_box(96, 128, spp=2)(seed=1)
    assert image.shape == (128, 96) and image.dtype == np.float32 and 0 < image.mean() < 10
    # the film's splats are summed in parallel: the same seed agrees to float rounding, not bit for bit
    np.testing.assert_allclose(image, cornell_box(96, 128, spp=2)(seed=1), rtol=0, atol=1e-4)


def test_cornell_box_bench_on_a_tiny_sequence(tiny_spec_factory):
    from vocalgrid.workflows.bench import _against_cornell_box

    sequence = load_benchmark(tiny_spec_factory(frames=3)).sequences[0]
    figures = _against_cornell_box(sequence, 3)
    for key in (
        "full_gt_frame_ms",
        "cornell_box_frame_ms",
        "full_gt_frame_over_cornell_box",
        "depth_matched_cornell_box_frame_ms",
        "full_gt_frame_over_depth_matched_cornell_box",
    ):
        assert math.isfinite(figures[key]) and figures[key] > 0, key
    assert figures["cornell_box_max_depth"] == 8 and figures["depth_matched_cornell_box_max_depth"] == 2
    assert set(f"median_{stage}_ms" for stage in FRAME_STAGES) <= set(figures)


def test_alternating_costs_are_relative_to_the_first_spec(tiny_spec_factory):
    plain, textured = tiny_spec_factory(frames=3), tiny_spec_factory(frames=3, extra=TEXTURED)
    rows = alternating_render_costs([plain, textured], 3)
    assert [row["spec"] for row in rows] == [plain, textured]
    assert rows[0]["alternating_frames_per_s_relative_to_first"] == 1.0
    assert all(
        row["alternating_frames_per_s"] > 0 and row["alternating_frames_per_s_relative_to_first"] > 0
        for row in rows
    )
