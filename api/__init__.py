"""vocalgrid: calibration, labelling, reconstruction and ground-truth simulation for laser-grid
structured-light laryngoscopy. (Public API under construction.)"""

from importlib import metadata as _metadata

try:
    __version__ = _metadata.version("vocalgrid")
except _metadata.PackageNotFoundError:  # pragma: no cover - running from a source tree without install
    __version__ = "0.0.0+unknown"
