"""The shared front of bmlicap's commands: bad input is one line on stderr and exit 2."""
from __future__ import annotations

import argparse
import sys
from typing import Callable


def run_command(parser: argparse.ArgumentParser, run: Callable, argv=None) -> int:
    """Parse ``argv`` and call ``run(args)``; a ValueError (bad data, config, checkpoint or
    option, DatasetFormatError included) becomes ``error: ...`` on stderr and exit code 2."""
    args = parser.parse_args(argv)
    try:
        run(args)
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    return 0
