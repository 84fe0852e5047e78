"""The ``python -m <method>.training`` entry point that ``torchrun`` launches: the same
flags as ``recon train <method>``, errors as one line and exit code 2."""

from __future__ import annotations

import sys
from typing import Callable, Sequence

__all__ = ["main_of"]


def main_of(config_cls: type, train: Callable, prog: str, argv: Sequence[str] | None = None) -> int:
    """Parse ``argv`` into ``config_cls`` (its fields as flags), run ``train(config)``."""
    import argparse

    from recon.cliargs import add_dataclass_arguments, dataclass_from_args
    from recon.errors import ReconError

    parser = argparse.ArgumentParser(prog=prog, description=config_cls.__doc__)
    add_dataclass_arguments(parser, config_cls)
    try:
        train(dataclass_from_args(config_cls, parser.parse_args(argv)))
    except ReconError as e:
        print(f"{prog}: error: {e}", file=sys.stderr)
        return 2
    return 0
