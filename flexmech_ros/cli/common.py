"""Helpers shared by the ``flexmech`` subcommands."""

import json

EXIT_BAD_INPUT = 2


class CliError(Exception):
    """A user error to report as one line (exit code 2)."""


class RunFailed(Exception):
    """A run that completed but failed its checks (plant fault, lost messages): exit code 1."""


def parse_elements(text):
    """``"1,2,2"`` -> ``[1, 2, 2]``."""
    if text is None:
        return None
    try:
        values = [int(v) for v in str(text).split(",") if v.strip()]
    except ValueError:
        raise CliError(f"--elements must be comma-separated integers like 1,2,2, got {text!r}") from None
    if not values or any(v < 1 for v in values):
        raise CliError(f"--elements must be integers >= 1, got {text!r}")
    return values


def print_json(obj):
    """Print ``obj`` as one line of JSON."""
    print(json.dumps(obj))
