"""``vocalgrid bench label-split-lattice``: frames whose lattice the glottis splits, through moved rigs."""

from vocalgrid.workflows.bench import STAGES, bench_label_split_lattice


def test_the_split_lattice_bench_counts_every_frame_and_labels_its_first_two_exactly():
    assert STAGES["label-split-lattice"] is bench_label_split_lattice
    figures = bench_label_split_lattice(repeats=1, frames=2)
    assert figures["frames"] == 2.0
    assert figures["exact"] + figures["refused"] + figures["wrong"] == 2.0
    assert figures["exact"] == 2.0 and figures["confidently_wrong"] == 0.0
    assert figures["labelled_share_of_visible_beams_median"] > 0.9
