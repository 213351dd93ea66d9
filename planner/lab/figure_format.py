"""How the lab's figures are written: `--format png|pdf|svg` and `--dpi N` on every command
that writes figures (no matplotlib here, so parsing the flags stays fast)."""

from __future__ import annotations

import argparse
from dataclasses import dataclass
from pathlib import Path

from planner.dpi_flag import parse_dpi

DPI = 130
FIGURE_KINDS = ("png", "pdf", "svg")


@dataclass(frozen=True)
class FigureFormat:
    """The file kind and the resolution (PDF and SVG are vector: dpi then sizes only the
    images inside them, such as heat maps)."""

    kind: str = "png"
    dpi: int = DPI

    def __post_init__(self) -> None:
        if self.kind not in FIGURE_KINDS:
            raise ValueError(f"figure format {self.kind!r}: expected one of "
                             f"{', '.join(FIGURE_KINDS)}")
        if self.dpi <= 0:
            raise ValueError(f"figure dpi {self.dpi}: expected a number above 0")

    def path(self, path: str | Path) -> Path:
        """`path` with this kind's suffix."""
        return Path(path).with_suffix(f".{self.kind}")


def add_figure_flags(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--format", dest="figure_format", choices=FIGURE_KINDS, default="png",
                        help="the figures' file format (default png)")
    parser.add_argument("--dpi", type=parse_dpi, default=DPI, metavar="N",
                        help=f"the figures' resolution in dots per inch (default {DPI})")


def figure_format_of(args: argparse.Namespace) -> FigureFormat:
    return FigureFormat(args.figure_format, args.dpi)
