"""Command-line helpers shared by every ``plumefleet`` command."""

from __future__ import annotations

import argparse
import math
import re
import signal
import sys
from collections.abc import Callable
from typing import NoReturn

__all__ = [
    "EXIT_USAGE",
    "INTERRUPT_SIGNALS",
    "OneLineArgumentParser",
    "bounded_int",
    "fail",
    "finite_float",
    "positive_float",
    "run_command",
    "speedup",
    "vec3",
]

EXIT_USAGE = 2
"""Exit code for bad arguments or bad input files (DESIGN.md "Command line")."""
INTERRUPT_SIGNALS = (signal.SIGINT, signal.SIGTERM)
"""Ctrl-C and a polite kill: both end a run (the mission writes its summary first)."""


class OneLineArgumentParser(argparse.ArgumentParser):
    """An ArgumentParser whose errors are one line on stderr and exit code 2, and which
    takes ``--target -5,0,-10`` (a vector starting with a minus sign) as a value."""

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self._negative_number_matcher = re.compile(r"^-[0-9.][0-9.,eE+-]*$")

    def error(self, message: str) -> NoReturn:
        sys.stderr.write(f"{self.prog}: error: {message}\n")
        raise SystemExit(EXIT_USAGE)


def finite_float(text: str) -> float:
    """A finite number (NaN and infinity are refused)."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"{text!r} is not a finite number")
    return value


def positive_float(text: str) -> float:
    """A finite number > 0."""
    value = finite_float(text)
    if value <= 0.0:
        raise argparse.ArgumentTypeError(f"{text!r} must be positive")
    return value


def speedup(text: str) -> float:
    """``--speedup``: a finite number > 0, or ``max`` (``math.inf``: as fast as the slowest
    process allows, which only a lockstep clock can do)."""
    return math.inf if text == "max" else positive_float(text)


def vec3(text: str) -> tuple[float, float, float]:
    """``N,E,D``: three finite numbers separated by commas."""
    parts = text.split(",")
    if len(parts) != 3:
        raise argparse.ArgumentTypeError(f"{text!r} is not N,E,D (three numbers with commas)")
    return tuple(finite_float(p) for p in parts)  # type: ignore[return-value]


def bounded_int(low: int, high: int) -> Callable[[str], int]:
    """An argparse type: a whole number in [low, high]."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not a whole number") from None
        if not low <= value <= high:
            raise argparse.ArgumentTypeError(f"{value} is outside {low}..{high}")
        return value

    return parse


def fail(command: str, message: object) -> int:
    """Report a user's error as one line on stderr; returns the exit code (2)."""
    print(f"plumefleet {command}: error: {message}", file=sys.stderr)
    return EXIT_USAGE


def run_command(args: argparse.Namespace) -> int:
    """Run the parsed sub-command (``args.func``); its exit code. Ctrl-C outside a mission
    (which writes its summary first) is one line and exit 1."""
    try:
        return int(args.func(args))
    except KeyboardInterrupt:
        print(f"plumefleet {args.command}: interrupted", file=sys.stderr)
        return 1
