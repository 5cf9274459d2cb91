"""The reconstruction runner's inputs (labels files, calibration beside them) and its pictures."""

import json

import numpy as np
import pytest
from vocalgrid.datasets import FileFormatError
from vocalgrid.toolkit.geometry import hle_rig
from vocalgrid.workflows.reconstruct import load_inputs


def test_reconstruction_inputs_from_an_hle_labels_file(tmp_path):
    """An HLE JSON as the source: dots in our beam indexing (Offset added), midline and glottis from it."""
    from vocalgrid.toolkit.geometry import ParametricLaserProjector, Rig

    hle = hle_rig()
    rig = Rig(
        camera=hle.camera,
        projector=ParametricLaserProjector(
            grid_shape=(5, 6),
            origin_mm=hle.projector.origin_mm,
            R_cam_from_lpu=hle.projector.R_cam_from_lpu,
            beam_spacing_rad=0.02,
        ),
    )
    points = np.full((2, 3, 4, 2), np.nan)
    points[0, 1, 2] = [10.0, 20.0]
    document = {
        "2DPoints": np.where(np.isnan(points), None, points).tolist(),
        "Offset": [2, 1],
        "GlottalMidline": [[[100, 200], [101, 300]]] * 2,
        "GlottalSegmentation": [[[100, 200], [104, 250], [101, 300]]] * 2,
    }
    path = tmp_path / "labels.json"
    path.write_text(json.dumps(document))
    inputs = load_inputs(path, labels=None, rig=rig)
    uv = inputs["beam_uv_px"]
    assert uv.shape == (2, 5, 6, 2)
    np.testing.assert_array_equal(uv[0, 3, 3], [10.0, 20.0])
    assert np.isfinite(uv).sum() == 2
    assert inputs["midline_uv_px"].shape == (2, 2, 2) and inputs["glottis_mask"].shape == (2, 512, 256)
    assert inputs["glottis_mask"][0].any()
    with pytest.raises(ValueError, match="calibration"):
        load_inputs(path, labels=None, rig=None)
    path.write_text(json.dumps({"Offset": [0, 0]}))
    with pytest.raises(FileFormatError, match="2DPoints"):
        load_inputs(path, labels=None, rig=rig)


@pytest.mark.slow
def test_pictures_are_non_empty_images_of_the_right_size(tmp_path, reconstruction):
    import cv2
    from PIL import Image
    from vocalgrid.workflows.surface_pictures import RENDER_SIZE_PX, write_pictures

    rec, _, measurements = reconstruction
    written = write_pictures(
        tmp_path, rec, measurements, render_frames=[2, 4], fps=4000.0, max_cycle_frames=3
    )
    names = sorted(p.name for p in written)
    assert names == ["cycle.gif", "measurements.png", "render_00002.png"]  # frame 4 is not fitted
    image = cv2.imread(str(tmp_path / "render_00002.png"))
    assert image.shape == (RENDER_SIZE_PX[1], RENDER_SIZE_PX[0], 3)
    assert image.std() > 5  # not a blank picture
    gif = Image.open(tmp_path / "cycle.gif")
    assert gif.size == RENDER_SIZE_PX and gif.n_frames == 3
    plot = cv2.imread(str(tmp_path / "measurements.png"))
    assert plot.shape == (900, 900, 3) and plot.std() > 5
