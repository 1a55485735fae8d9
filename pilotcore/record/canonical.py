"""Byte-reproducible Rerun files: the same logging calls give the same ``.rrd`` bytes in every process.

Left to itself rerun-sdk 0.41 writes a different file on every run of the same logging: chunk and row ids are
TUIDs (wall-clock nanoseconds and a random counter), the store-info message carries a fresh random row id, and the
footer's chunk index lists its schema columns in the order of a per-process hash map (and its offsets and checksum
follow the compressed sizes the ids change). So a DVC-tracked recording changed on every re-run while the data it
records did not. :func:`canonicalize` rewrites a file read back with ``rerun.chunk``: row ids ranked in logging
order (which decides "latest wins" for static data) and re-issued from a fixed time and a salt of the application
and recording ids, chunk ids likewise, the store-info id fixed, the footer's schema columns sorted and its
checksum (xxHash32, Rerun's seed) recomputed. Recordings are logged with no wall-clock properties or
``log_time`` timeline and one flush at the end (:func:`stream`), so chunk boundaries do not depend on timing.

The byte-level steps follow the 0.41 file layout (``rerun-sdk`` is pinned); a layout they do not recognise is
refused in one line rather than written wrong.
"""

from __future__ import annotations

import hashlib
import struct
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa

from pilotcore.errors import PilotcoreError

FIXED_TIME_NS = 1_704_067_200 * 10**9
"""The time half of every id (2024-01-01T00:00:00Z): the ids order the rows, they do not date them."""
FOOTER_SEED = 7_850_921
"""The seed of the xxHash32 checksum Rerun writes after the footer."""
_NEVER = 1 << 62


def stream(application_id: str, recording_id: str) -> Any:
    """A recording stream whose file depends on the logging calls only: no start-time property, no ``log_time``
    timeline, and a batcher that flushes only on ``flush()``."""
    import rerun as rr

    rec = rr.RecordingStream(application_id, recording_id=recording_id, send_properties=False,
                             batcher_config=rr.ChunkBatcherConfig(flush_tick=1e6, flush_num_bytes=_NEVER,
                                                                  flush_num_rows=_NEVER))
    rec.set_log_time_enabled(False)
    return rec


def canonicalize(source: Path, target: Path) -> None:
    """Rewrite the recording in ``source`` (its first recording; blueprints are not kept) as ``target`` with
    deterministic ids and footer."""
    from rerun.chunk import LazyChunkStream, RrdReader

    reader = RrdReader(str(source))
    entries = reader.recordings()
    if not entries:
        raise PilotcoreError(f"{source}: no recording to write")
    application, recording = str(entries[0].application_id), str(entries[0].recording_id)
    salt = int.from_bytes(hashlib.sha256(f"{application}\0{recording}".encode()).digest()[:4], "big") << 32
    batches = [b for b in (_without_wall_clock(c.to_record_batch(), c.entity_path)
                           for c in reader.stream(store=entries[0])) if b is not None]
    chunks = _renumbered(batches, salt)
    raw = target.with_name(f".tmp-raw-{target.name}")
    try:
        LazyChunkStream.from_iter(chunks).write_rrd(str(raw), application_id=application, recording_id=recording)
        target.write_bytes(_fixed_store_info_and_footer(raw.read_bytes(), salt, source))
    finally:
        raw.unlink(missing_ok=True)


def _without_wall_clock(batch: pa.RecordBatch, entity: str) -> pa.RecordBatch | None:
    """The chunk minus its wall-clock columns (a start time, ``log_time``); None when nothing else is left."""
    if batch.num_rows == 0:
        return None
    if "RecordingInfo:start_time" in batch.schema.names:
        batch = batch.drop_columns(["RecordingInfo:start_time"])
    if "log_time" in batch.schema.names:
        indexes = [f.name for f in batch.schema if (f.metadata or {}).get(b"rerun:kind") == b"index"]
        if indexes == ["log_time"]:
            raise PilotcoreError(f"recording entity {entity}: logged on the wall clock only; log it on a timeline")
        batch = batch.drop_columns(["log_time"])
    return batch if batch.num_columns > 1 else None


def _renumbered(batches: list[pa.RecordBatch], salt: int) -> list[Any]:
    """Chunks with row ids ranked over the whole recording (logging order kept) and chunk ids in the order of
    each chunk's first row, all from :data:`FIXED_TIME_NS` and ``salt``."""
    from rerun.chunk import Chunk

    ids = [np.frombuffer(b.column(0).buffers()[1], ">u8", 2 * b.num_rows, 16 * b.column(0).offset).reshape(-1, 2)
           for b in batches]
    every = np.concatenate(ids) if ids else np.zeros((0, 2), ">u8")
    order = np.lexsort((every[:, 1], every[:, 0]))
    rank = np.empty(len(order), np.uint64)
    rank[order] = np.arange(len(order), dtype=np.uint64)
    bounds = np.cumsum([0] + [b.num_rows for b in batches])
    ranks = [rank[bounds[i] : bounds[i + 1]] for i in range(len(batches))]
    chunks = []
    for k, i in enumerate(np.argsort([r.min() for r in ranks], kind="stable")):
        batch, n = batches[i], batches[i].num_rows
        tuid = np.empty((n, 2), ">u8")
        tuid[:, 0] = FIXED_TIME_NS
        tuid[:, 1] = np.uint64(salt) | (ranks[i] + np.uint64(1 + len(batches)))
        row_ids = pa.FixedSizeBinaryArray.from_buffers(pa.binary(16), n, [None, pa.py_buffer(tuid.tobytes())])
        metadata = {**batch.schema.metadata, b"rerun:id": b"chunk_%016X%016x" % (FIXED_TIME_NS, salt | k)}
        renamed = pa.RecordBatch.from_arrays([row_ids, *batch.columns[1:]], schema=batch.schema.with_metadata(metadata))
        chunks += Chunk.from_record_batch(renamed)
    return chunks


def _fixed_store_info_and_footer(data: bytes, salt: int, source: Path) -> bytes:
    """The file with its store-info row id fixed and its footer's schema columns sorted (checksum renewed)."""
    out = bytearray(data)
    kind = struct.unpack_from("<Q", out, 12)[0]
    offset, length, _ = struct.unpack_from("<QQI", out, len(out) - 32)
    if (kind != 1 or out[28:31] != b"\x0a\x12\x09" or out[39] != 0x11 or out[-12:-4] != b"RRF2FOOT"
            or struct.unpack_from("<QQ", out, offset - 16) != (0, length)):
        raise PilotcoreError(f"{source}: not the Rerun 0.41 file layout this writer knows; recording not written")
    struct.pack_into("<Q", out, 31, FIXED_TIME_NS)
    struct.pack_into("<Q", out, 40, salt | 0xFFFFFFFF)
    footer = _encode([(f, w, _sorted_manifest(v) if f == 1 else v)
                      for f, w, v in _decode(bytes(out[offset : offset + length]))])
    tail = struct.pack("<QQI", offset, len(footer), xxh32(footer, FOOTER_SEED)) + bytes(out[-12:])
    return bytes(out[: offset - 16]) + struct.pack("<QQ", 0, len(footer)) + footer + tail


def _sorted_manifest(manifest: bytes) -> bytes:
    out = []
    for field, wire, value in _decode(manifest):
        if field == 2:  # the chunk index's schema: an Arrow IPC stream
            schema = pa.ipc.open_stream(_decode(value)[0][2]).schema
            fields = sorted((f.with_metadata(dict(sorted((f.metadata or {}).items()))) for f in schema),
                            key=lambda f: (f.name, str(f.type), sorted((f.metadata or {}).items())))
            sink = pa.BufferOutputStream()
            pa.ipc.new_stream(sink, pa.schema(fields)).close()
            value = _encode([(1, 2, sink.getvalue().to_pybytes())])
        out.append((field, wire, value))
    return _encode(out)


def _varint(value: int) -> bytes:
    out = bytearray()
    while True:
        out.append((value & 0x7F) | (0x80 if value > 0x7F else 0))
        value >>= 7
        if not value:
            return bytes(out)


def _decode(data: bytes) -> list[tuple[int, int, Any]]:
    """Protocol-buffer fields (number, wire type, value) of one message, values left encoded."""
    i, out = 0, []

    def varint() -> int:
        nonlocal i
        value = shift = 0
        while True:
            byte = data[i]
            i += 1
            value |= (byte & 0x7F) << shift
            shift += 7
            if byte < 0x80:
                return value

    while i < len(data):
        key = varint()
        field, wire = key >> 3, key & 7
        value: Any
        if wire == 0:
            value = varint()
        elif wire in (1, 5):
            size = 8 if wire == 1 else 4
            value, i = data[i : i + size], i + size
        elif wire == 2:
            size = varint()
            value, i = data[i : i + size], i + size
        else:
            raise PilotcoreError(f"recording footer: unexpected protocol-buffer wire type {wire}")
        out.append((field, wire, value))
    return out


def _encode(fields: list[tuple[int, int, Any]]) -> bytes:
    out = bytearray()
    for field, wire, value in fields:
        out += _varint(field << 3 | wire)
        out += _varint(value) if wire == 0 else (_varint(len(value)) + value if wire == 2 else value)
    return bytes(out)


def xxh32(data: bytes, seed: int) -> int:
    """xxHash32 (Yann Collet's specification, github.com/Cyan4973/xxHash/blob/dev/doc/xxhash_spec.md)."""
    p1, p2, p3, p4, p5, mask = 2654435761, 2246822519, 3266489917, 668265263, 374761393, 0xFFFFFFFF

    def rotl(x: int, r: int) -> int:
        return ((x << r) | (x >> (32 - r))) & mask

    n, i = len(data), 0
    if n >= 16:
        acc = [(seed + p1 + p2) & mask, (seed + p2) & mask, seed & mask, (seed - p1) & mask]
        words = struct.unpack_from(f"<{(n // 16) * 4}I", data)
        for j in range(0, len(words), 4):
            for k in range(4):
                acc[k] = (rotl((acc[k] + words[j + k] * p2) & mask, 13) * p1) & mask
        i = (n // 16) * 16
        h = (rotl(acc[0], 1) + rotl(acc[1], 7) + rotl(acc[2], 12) + rotl(acc[3], 18)) & mask
    else:
        h = (seed + p5) & mask
    h = (h + n) & mask
    while i + 4 <= n:
        h = (rotl((h + struct.unpack_from("<I", data, i)[0] * p3) & mask, 17) * p4) & mask
        i += 4
    while i < n:
        h = (rotl((h + data[i] * p5) & mask, 11) * p1) & mask
        i += 1
    h ^= h >> 15
    h = (h * p2) & mask
    h ^= h >> 13
    h = (h * p3) & mask
    return h ^ (h >> 16)
