"""Named points where a long run can be held, so that a test kills it at an exact place instead of after a sleep.

Off unless ``PILOTCORE_HOLD_AT=<point>:<n>`` is set: the first time :func:`point` is reached with that name and a
count of at least ``n`` (after the work of that count is saved), it writes ``PILOTCORE_HOLD_FILE`` atomically (a
JSON object: point, n, pid) and then waits forever, so nothing more is saved; the test reads the file and kills
the process. The points: ``sweep-chunk`` (chunks saved), ``bc-epoch`` (epochs checkpointed), ``cdagger-iteration``
(an iteration's data partition written, its model not yet), ``td3-step`` (environment steps checkpointed).
"""

from __future__ import annotations

import json
import os
import threading
from pathlib import Path

AT, FILE = "PILOTCORE_HOLD_AT", "PILOTCORE_HOLD_FILE"


def point(name: str, n: int) -> None:
    """Hold here if this is the point and count ``PILOTCORE_HOLD_AT`` names; otherwise return at once."""
    wanted, _, count = os.environ.get(AT, "").rpartition(":")
    if wanted != name or not count.isdigit() or n < int(count) or FILE not in os.environ:
        return
    marker = Path(os.environ[FILE])
    tmp = marker.with_name(f".tmp-{marker.name}")
    tmp.write_text(json.dumps({"point": name, "n": n, "pid": os.getpid()}))
    tmp.replace(marker)
    threading.Event().wait()
