"""The ``deepc-traffic`` command under its first name: :mod:`toolbox.studies.cli` re-exported."""
from __future__ import annotations

import sys

from .studies.cli import main

__all__ = ["main"]

if __name__ == "__main__":
    sys.exit(main())
