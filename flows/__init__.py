"""The pilotcore application: Prefect flows that sequence pilotcore functions, and the ``pilot`` CLI."""

from __future__ import annotations

import logging


class _ShortInputErrors(logging.Formatter):
    """Formats as ``inner`` does, minus the traceback of a :class:`PilotcoreError` (an input or output the
    user can fix, printed by the CLI as one line)."""

    def __init__(self, inner: logging.Formatter) -> None:
        super().__init__()
        self.inner = inner

    def format(self, record: logging.LogRecord) -> str:
        from pilotcore.errors import PilotcoreError

        if record.exc_info and isinstance(record.exc_info[1], PilotcoreError):
            record = logging.makeLogRecord({**record.__dict__, "exc_info": None, "exc_text": None})
        return self.inner.format(record)


def quiet_input_error_tracebacks() -> None:
    """Console handlers (Prefect's, on the root logger) stop printing tracebacks of input errors; the log
    records keep them, so the Prefect API and UI still show where the error was raised."""
    for handler in logging.getLogger().handlers:
        if not isinstance(handler.formatter, _ShortInputErrors):
            handler.setFormatter(_ShortInputErrors(handler.formatter or logging.Formatter()))
