"""``vocalgrid bench label-split-lattice``: frames whose lattice the glottis splits, through moved rigs."""

from vocalgrid.workflows.bench import STAGES, bench_label_split_lattice


def test_the_split_lattice_bench_counts_every_frame_and_labels_its_first_two_exactly():
    assert STAGES["label-split-lattice"] is bench_label_split_lattice
    figures = bench_label_split_lattice(repeats=1, frames=2)
    assert figures["frames"] == 2.0
    assert figures["exact"] + figures["refused"] + figures["wrong"] == 2.0
    assert figures["exact"] == 2.0 and figures["confidently_wrong"] == 0.0
    assert figures["labelled_share_of_visible_beams_median"] > 0.9


def test_the_tilted_bench_labels_the_split_lattice_on_folds_whose_depth_grows_across_the_glottis():
    import numpy as np

    from vocalgrid.toolkit.evaluation.synthetic_video import split_folds_frame
    from vocalgrid.toolkit.geometry import hle_rig
    from vocalgrid.workflows.bench import bench_label_split_tilted

    assert STAGES["label-split-tilted"] is bench_label_split_tilted
    figures = bench_label_split_tilted(repeats=1, frames=2)
    assert figures["frames"] == 2.0
    assert figures["exact"] + figures["refused"] + figures["wrong"] == 2.0
    # its frames: the same surface with the depth growing by ``slope`` mm per mm of camera x
    rig = hle_rig()
    _, uv_level, beams_level = split_folds_frame(rig, 50.0, 0.0, rng=0)
    _, uv_tilted, beams_tilted = split_folds_frame(rig, 50.0, 0.0, slope=0.4, rng=0)
    level = rig.triangulate(uv_level, beams_level).xyz_mm
    tilted = rig.triangulate(uv_tilted, beams_tilted).xyz_mm
    common, a, b = np.intersect1d(beams_level, beams_tilted, return_indices=True)
    assert len(common) > 100
    far = np.abs(tilted[b, 0]) > 3.0  # clear of the glottis, where the bulge changes fastest
    growth = (tilted[b, 2] - level[a, 2])[far] / tilted[b, 0][far]
    assert np.all(growth > 0.2) and abs(float(np.median(growth)) - 0.4) < 0.1
