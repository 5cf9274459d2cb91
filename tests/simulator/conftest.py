"""Tiny simulation fixtures: a 96 × 128 crop of the HLE camera (true focal length, distortion and dot
spacing) so renders take well under a second per frame."""

import pytest
from sim_helpers import cropped_hle_rig

from vocalgrid.datasets import write_rig_json

TINY_SPEC = """
format = "vocalgrid.benchmark"
format_version = "1.0.0"
name = "tiny"
seed = 5

[video]
frames = {frames}
spp = 4

[rig]
preset = "{rig}"

[camera]
distance_mm = 50.0

[motion.left]
f0_hz = 400.0
[motion.right]
f0_hz = 400.0

[laser]
power = 1.2
beam_fwhm_mm = 0.3

[sensor.field_of_view]
radius_fraction = 2.0
{extra}
"""


@pytest.fixture(scope="session")
def tiny_rig_path(tmp_path_factory):
    path = tmp_path_factory.mktemp("rig") / "hle-crop.json"
    write_rig_json(cropped_hle_rig(), path)
    return path


@pytest.fixture(scope="session")
def tiny_spec_factory(tmp_path_factory, tiny_rig_path):
    folder = tmp_path_factory.mktemp("specs")

    def make(frames: int = 3, extra: str = "", name: str = "tiny") -> str:
        path = folder / f"{name}-{frames}-{abs(hash(extra))}.toml"
        path.write_text(
            TINY_SPEC.format(frames=frames, rig=tiny_rig_path, extra=extra).replace(
                'name = "tiny"', f'name = "{name}"'
            )
        )
        return str(path)

    return make
