"""The project's errors that carry a code.

Each one has a short machine-readable ``code`` (``bad_request``, ``timeout``, ``no_worker``,
…) that programs switch on and that goes into a ``cnlu.Error/1`` reply, and a ``message``
that says what happened for a person; ``str()`` of the error is the message.
"""
from __future__ import annotations


class CodedError(RuntimeError):
    """An error with a ``code`` next to its ``message``."""

    def __init__(self, code: str, message: str):
        super().__init__(message)
        self.code = code
        self.message = message

    def __reduce__(self):
        # rebuilt from (code, message) when pickled, e.g. across a process pool
        return type(self), (self.code, self.message)
