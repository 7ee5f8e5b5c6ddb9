"""Where a benchmark finds the BOP LM-O slice it measures on: ``--lmo-dir`` (alias ``--lmo``), by default the
``SSD6D_LMO_DIR`` environment variable, as the tests read it; no path is assumed. Without the data, a benchmark
that needs it stops with status 2 (argparse's usage error) saying what to give; one that can do without it
says what it measures instead, and a folder that is given but is not an LM-O root is always an error.
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path

ENV = "SSD6D_LMO_DIR"


def add_lmo_dir_argument(parser: argparse.ArgumentParser, needs: tuple[str, ...], optional: str | None = None):
    """``--lmo-dir``: a BOP LM-O root holding ``needs`` (e.g. models_eval, test); ``optional``: what the
    benchmark does without one (None: it needs one)."""
    without = f"without one: {optional}" if optional else "needed"
    parser.add_argument("--lmo-dir", "--lmo", dest="lmo_dir", type=Path, default=os.environ.get(ENV) or None,
                        help=f"BOP LM-O root with {', '.join(f'{n}/' for n in needs)} (default: ${ENV}; {without})")


def checked_lmo_dir(parser: argparse.ArgumentParser, lmo_dir: Path | None, needs: tuple[str, ...],
                    optional: bool = False) -> Path | None:
    """``lmo_dir`` when it holds every folder of ``needs``; None when it is not given and ``optional``; else
    ``parser.error`` (exit status 2) naming the folder and what is missing."""
    if lmo_dir is None:
        if optional:
            return None
        parser.error(f"no LM-O data: give --lmo-dir /path/to/bop/lmo or set {ENV} (a BOP LM-O root with "
                     f"{', '.join(f'{n}/' for n in needs)}; the repository's tests use ../shared/data/lmo)")
    lmo_dir = Path(lmo_dir).expanduser()
    missing = [n for n in needs if not (lmo_dir / n).is_dir()]
    if missing:
        parser.error(f"LM-O data {lmo_dir} (--lmo-dir or ${ENV}) is not a BOP LM-O root: "
                     f"{', '.join(f'{n}/' for n in missing)} not found there")
    return lmo_dir
