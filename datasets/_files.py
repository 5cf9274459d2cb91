"""The old name of :mod:`vocalgrid.datasets.files` (kept for one release): this module *is* that one, so
``vocalgrid.datasets._files.X`` and ``vocalgrid.datasets.files.X`` are the same object, monkeypatches
included."""

import sys

from . import files

sys.modules[__name__] = files
