"""The `planner` command (kept at this path for installs and `python -m planner.cli`).

The command line itself lives in the lab: planner.lab.cli.
"""

from __future__ import annotations

import sys

from planner.lab.cli import main

__all__ = ["main"]

if __name__ == "__main__":
    sys.exit(main())
