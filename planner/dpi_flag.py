"""`--dpi`'s parser, shared by the GCS's and the lab's figure-writing commands."""

from __future__ import annotations

import argparse


def parse_dpi(text: str) -> int:
    """A whole number of dots per inch, 10 to 2400 (argparse type)."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"--dpi {text!r}: expected a whole number") from None
    if not 10 <= value <= 2400:
        raise argparse.ArgumentTypeError(f"--dpi {value}: expected 10 to 2400")
    return value
