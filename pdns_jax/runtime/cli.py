"""The commands' argument parser: a bad argument is one ``error: ...`` line, exit code 2."""

from __future__ import annotations

import argparse

__all__ = ["ArgumentParser"]

EXIT_BAD_ARGUMENTS = 2  # the README's exit code for bad input


class ArgumentParser(argparse.ArgumentParser):
    """``argparse.ArgumentParser`` whose errors (an unknown option, a missing one, a bad value)
    print one line ``error: ...`` on stderr, as every other failure of the commands does, and
    exit with code 2; the usage stays on ``--help``."""

    def error(self, message):
        self.exit(EXIT_BAD_ARGUMENTS, f"error: {message} (see {self.prog} --help)\n")
