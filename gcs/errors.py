"""The two ways a `gcs` command ends badly, each one line for the operator."""

from __future__ import annotations


class UserError(Exception):
    """Bad input from the user (a flag, a file, a URL): exit 2."""


class RunFailed(RuntimeError):
    """The run could not do what it was asked: exit 1; the report says the rest."""


class Interrupted(KeyboardInterrupt):
    """The operator or the system asked the run to stop (SIGINT, SIGTERM, SIGHUP)."""

    def __init__(self, how: str) -> None:
        super().__init__(how)
        self.how = how
