"""The ways a `gcs` command ends badly, each one line for the operator, and their exit codes."""

from __future__ import annotations

import os
import sys
from collections.abc import Callable

EXIT_OK = 0
EXIT_RUN_FAILED = 1
EXIT_USER_ERROR = 2


class UserError(Exception):
    """Bad input from the user (a flag, a file, a URL): exit 2."""


class RunFailed(RuntimeError):
    """The run could not do what it was asked: exit 1; the report says the rest."""


class Interrupted(KeyboardInterrupt):
    """The operator or the system asked the run to stop (SIGINT, SIGTERM, SIGHUP)."""

    def __init__(self, how: str) -> None:
        super().__init__(how)
        self.how = how


def exit_code_of(run: Callable[[], object], *, interrupted: str, prog: str = "gcs plan") -> int:
    """Run `run`; its exit code (what it returns if an int, else 0), or its failure as one
    line on stderr: 2 for the user's error, 1 for a failed run (a KeyboardInterrupt reaching
    here: `interrupted`), never a traceback (GCS_DEBUG=1 shows one)."""
    try:
        code = run()
    except UserError as exc:
        print(f"{prog}: {exc}", file=sys.stderr)
        return EXIT_USER_ERROR
    except RunFailed as exc:
        print(f"{prog}: run failed: {exc}", file=sys.stderr)
        return EXIT_RUN_FAILED
    except KeyboardInterrupt:
        print(f"{prog}: {interrupted}", file=sys.stderr)
        return EXIT_RUN_FAILED
    except Exception as exc:
        if os.environ.get("GCS_DEBUG"):
            raise
        print(f"{prog}: failed: {type(exc).__name__}: {exc}", file=sys.stderr)
        return EXIT_RUN_FAILED
    return code if isinstance(code, int) else EXIT_OK
