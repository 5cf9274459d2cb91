"""Embedded rigs, so every command can be tried without calibration files (``--rig hle``).

The ``hle`` figures are the public calibration of the HLE dataset (Henningson et al., "Real-Time 3D
Reconstruction of Human Vocal Folds via High-Speed Laser-Endoscopy", MICCAI 2022; dataset repository
``Henningson/HLEDataset``, files ``camera_calibration.json`` and ``laser_calibration.json``), typed in here
as numbers. The image size (256 wide × 512 high) is that of the HLE videos; the files do not store it.
"""

from __future__ import annotations

import numpy as np

from .camera import Camera
from .projector import ParametricLaserProjector
from .rig import Rig

__all__ = ["hle_camera", "hle_projector", "hle_rig", "RIG_PRESETS", "rig_preset"]

_HLE_INTRINSIC = (
    (613.3499938530526, 0.0, 160.32398652061948),
    (0.0, 614.0684642169308, 286.7398943601238),
    (0.0, 0.0, 1.0),
)
_HLE_DISTORTION = (-0.3920205084279854, 0.9215846275775117, -0.009462682322460073, -0.003444228917479286, 0.0)
_HLE_ROTATION = (
    (0.9763344428320264, 0.0803377387163797, 0.2007906956953314),
    (-0.0692992469357763, 0.9957031433372232, -0.06142364953751381),
    (-0.20486256396426059, 0.046055380644521096, 0.9777066184698134),
)
_HLE_TRANSLATION_MM = (-8.314211139008027, 4.3974514523539225, -7.471011472269958)
_HLE_ALPHA_RAD = 0.013108375945105851
_HLE_GRID = (18, 18)
_HLE_IMAGE_SIZE_PX = (256, 512)


def hle_camera() -> Camera:
    """The HLE high-speed camera (256 × 512 px, strong barrel distortion).

    Returns
    -------
    Camera
        ``opencv5`` camera with fx ≈ 613.3 px, fy ≈ 614.1 px, principal point ≈ (160.3, 286.7) px and an
        image of 256 × 512 px (width × height).
    """
    return Camera.from_matrix(
        np.array(_HLE_INTRINSIC), np.array(_HLE_DISTORTION), image_size_px=_HLE_IMAGE_SIZE_PX
    )


def hle_projector() -> ParametricLaserProjector:
    """The HLE 18×18 LPU in the HLE conventions (centring ``x − X/2``, mirrored grid).

    Returns
    -------
    ParametricLaserProjector
        18 × 18 beams spaced 0.01311 rad, origin ≈ (−8.31, 4.40, −7.47) mm in the camera frame,
        ``centring="hle"``, ``mirrored=True``.
    """
    return ParametricLaserProjector(
        grid_shape=_HLE_GRID,
        origin_mm=np.array(_HLE_TRANSLATION_MM),
        R_cam_from_lpu=np.array(_HLE_ROTATION),
        beam_spacing_rad=_HLE_ALPHA_RAD,
        centring="hle",
        mirrored=True,
    )


def hle_rig() -> Rig:
    """The HLE camera with its LPU.

    Returns
    -------
    Rig
        :func:`hle_camera` with :func:`hle_projector` (a new object on each call).
    """
    return Rig(camera=hle_camera(), projector=hle_projector())


#: Named rigs accepted wherever a rig is asked for.
RIG_PRESETS = {"hle": hle_rig}


def rig_preset(name: str) -> Rig:
    """Return the embedded rig called ``name`` (see :data:`RIG_PRESETS`).

    Parameters
    ----------
    name : str
        Key of :data:`RIG_PRESETS` (``"hle"``).

    Returns
    -------
    Rig
        A new rig built by the preset's function.

    Raises
    ------
    ValueError
        ``name`` is not a known preset; the message lists the known ones.
    """
    try:
        return RIG_PRESETS[name]()
    except KeyError:
        raise ValueError(
            f"unknown rig preset {name!r}; known presets: {', '.join(sorted(RIG_PRESETS))}"
        ) from None
