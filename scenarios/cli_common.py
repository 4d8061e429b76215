"""What every command module of the CLI shares."""
from __future__ import annotations

import argparse
import sys


class UsageError(Exception):
    """Bad input from the user: printed as one line, exit code 2."""


def progress_bar(total: int, unit: str):
    """A tqdm bar on stderr, shown only on a terminal."""
    from tqdm import tqdm

    return tqdm(total=total, unit=unit, disable=not sys.stderr.isatty())


def int_at_least(minimum: int, rule: str):
    """An argparse type: an integer of at least ``minimum``; ``rule`` words the refusal."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            value = minimum - 1
        if value < minimum:
            raise argparse.ArgumentTypeError(f"{rule}, not {text!r}")
        return value

    return parse


seed_value = int_at_least(0, "a seed is a non-negative integer")
"""Seeds: numpy's seed sequences take no negative ones."""
count_value = int_at_least(1, "a count is a positive integer")
"""Counts of picks, repeats, epochs, passes."""
