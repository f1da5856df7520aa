"""One exception base for the project's own errors."""

from __future__ import annotations

from common.reasons import Reason


class TeleopError(Exception):
    """Base of every error this project raises on purpose."""


class KeyFileError(TeleopError, ValueError):
    """A control-key file that cannot be read or holds no valid key (one line, exit 2)."""


class MessageError(TeleopError, ValueError):
    """A received payload is not a valid message of the current schema; `reason` says which defect."""

    def __init__(self, text: str, reason: Reason = Reason.MALFORMED) -> None:
        super().__init__(text)
        self.reason = reason
