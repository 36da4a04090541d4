"""``dvstear repair``: the readable part of a damaged or truncated recording, written clean.

Every message the reader accepts (:func:`dvstear.recording.mcap_scan._raw`: complete chunks whose CRC
holds, messages that decode) is copied as it was stored into a new recording that is closed
properly; every damaged span becomes a gap on ``/dvstear/gaps`` of every stream (reason
``damaged``), and the metadata says where it came from and what was lost. The input is only read.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

from dvstear.recording.mcap_scan import MAGIC, _mcap_file, _raw
from dvstear.recording.reader import read_recording
from dvstear.recording.topics import PSMS, topic_table
from dvstear.recording.writer import RecordingError, RecordingWriter

__all__ = ["repair_recording"]


def repair_recording(src: str | os.PathLike[str], dst: str | os.PathLike[str]) -> dict[str, Any]:
    """Copy what can be read of ``src`` into the new recording ``dst``; returns what was kept and lost."""
    rec = read_recording(src, warn=False)  # the decoded view: metadata, gaps, damage (and its refusals)
    f = _mcap_file(Path(src))
    data = f.read_bytes()
    if not data.startswith(MAGIC):
        raise RecordingError(f"{f}: not an MCAP file")
    raw = _raw(data)
    psms = tuple(p for p in PSMS if f"/{p}/task_cp" in raw.types)
    rigs = sorted({t.split("/")[1] for t in raw.types if t.endswith("/image_raw/compressed")})
    table = topic_table(psms, rigs[0] if rigs else None)
    unknown = sorted(t for t in raw.types if t not in table)
    if unknown:
        raise RecordingError(f"{f}: topics a dvstear recording does not have: {', '.join(unknown)}")
    metadata = dict(rec.metadata)
    metadata["repaired_from"] = {
        "path": str(f),
        "damaged": rec.damaged,
        "truncated": rec.truncated,
    }
    out = Path(dst)
    writer = RecordingWriter(out, psms, metadata, video_rig=rigs[0] if rigs else None)
    kept = 0
    try:
        merged = sorted(
            (t, topic, cdr)
            for topic, msgs in raw.messages.items()
            if topic != "/dvstear/metadata"
            for t, cdr in msgs
            if topic not in raw.bad_msgs or t not in set(raw.bad_msgs[topic])
        )
        for t, topic, cdr in merged:
            writer.write_raw(topic, t, cdr)
            kept += 1
        for g in rec.gaps:
            if str(g.get("reason", "")).startswith("damaged"):
                writer.write_json("/dvstear/gaps", max(int(g["end_ns"]), 1), {**g, "detected_ns": None})
    finally:
        writer.close()
    return {
        "output": str(out),
        "messages": kept,
        "streams": len([t for t in raw.types if not t.startswith("/dvstear/")]),
        "damaged": rec.damaged,
        "truncated": rec.truncated,
    }
