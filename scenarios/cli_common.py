"""What every command module of the CLI shares."""
from __future__ import annotations

import sys


class UsageError(Exception):
    """Bad input from the user: printed as one line, exit code 2."""


def progress_bar(total: int, unit: str):
    """A tqdm bar on stderr, shown only on a terminal."""
    from tqdm import tqdm

    return tqdm(total=total, unit=unit, disable=not sys.stderr.isatty())


def seed_value(text: str) -> int:
    """An argparse type: a seed is a non-negative integer (numpy's seed sequences take no other)."""
    try:
        value = int(text)
    except ValueError:
        value = -1
    if value < 0:
        import argparse

        raise argparse.ArgumentTypeError(f"a seed is a non-negative integer, not {text!r}")
    return value


def count_value(text: str) -> int:
    """An argparse type for counts (picks, repeats): a positive integer."""
    try:
        value = int(text)
    except ValueError:
        value = 0
    if value < 1:
        import argparse

        raise argparse.ArgumentTypeError(f"a count is a positive integer, not {text!r}")
    return value
