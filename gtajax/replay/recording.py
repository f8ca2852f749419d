"""The rerun recording stream a replay or a curves file is written through.

Chunks are cut by size only: rerun's default also flushes every 200 ms, so a replay written on a
busy machine came out in more, smaller chunks (1.49 MB instead of 0.62 for the same 500 steps,
under CI load).  A file is written, not streamed, so no latency bound is needed, and its size
does not depend on the load.
"""

from __future__ import annotations

import contextlib
import datetime
from typing import Iterator

import rerun as rr

from gtajax.atomic import atomic_path


def open_recording(out: str, app_id: str) -> rr.RecordingStream:
    """A recording stream saving to ``out`` (the file grows as it is written)."""
    batching = rr.ChunkBatcherConfig(flush_tick=datetime.timedelta(days=1), flush_num_bytes=1 << 21)
    rec = rr.RecordingStream(app_id, batcher_config=batching)
    rec.save(out)
    return rec


def close_recording(rec: rr.RecordingStream) -> None:
    rec.flush()
    rec.disconnect()


@contextlib.contextmanager
def recording(out: str, app_id: str) -> Iterator[rr.RecordingStream]:
    """A recording into ``out`` that appears whole at the end (:func:`gtajax.atomic.atomic_path`):
    written as a temporary file, closed, then renamed; nothing is left where the body fails."""
    with atomic_path(out) as tmp:
        rec = open_recording(tmp, app_id)
        try:
            yield rec
        finally:
            close_recording(rec)
