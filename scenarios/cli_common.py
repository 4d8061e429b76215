"""What every command module of the CLI shares."""
from __future__ import annotations

import sys


class UsageError(Exception):
    """Bad input from the user: printed as one line, exit code 2."""


def progress_bar(total: int, unit: str):
    """A tqdm bar on stderr, shown only on a terminal."""
    from tqdm import tqdm

    return tqdm(total=total, unit=unit, disable=not sys.stderr.isatty())
