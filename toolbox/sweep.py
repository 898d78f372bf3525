"""Sweeps on Dask under their first name: :mod:`toolbox.studies.sweep` re-exported."""
from __future__ import annotations

from .studies.sweep import *  # noqa: F401,F403
from .studies.sweep import __all__  # noqa: F401
