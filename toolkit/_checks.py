"""The old name of :mod:`vocalgrid.toolkit.checks`, kept for one release (the toolkit's own modules import
``checks``): this module *is* that one, so ``vocalgrid.toolkit._checks.X`` and
``vocalgrid.toolkit.checks.X`` are the same object."""

import sys

from . import checks

sys.modules[__name__] = checks
