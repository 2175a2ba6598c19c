"""One exception root for everything zenform refuses, so callers catch one thing."""

from __future__ import annotations


class ZenformError(Exception):
    """A user-facing failure: its message is one line that names what was wrong."""

    exit_code = 1


class BadInput(ZenformError):
    """The user gave something unusable (a file, an argument, an endpoint): exit code 2."""

    exit_code = 2


class ProtocolError(ZenformError):
    """Bytes from the bus that are not a valid message; `field` names the culprit."""

    def __init__(self, message_type: str, field: str, problem: str) -> None:
        self.message_type = message_type
        self.field = field
        self.problem = problem
        super().__init__(f"{message_type}.{field}: {problem}" if field else f"{message_type}: {problem}")
