"""A recorded feed played back through the service at its own timestamps: the advice it would have given.

The recording is a file or a folder of GTFS-realtime ``FeedMessage``s: a ``.ndjson`` file of
their JSON mappings one a line (what ``serve`` records with its data folder), a ``.json`` file of
one, or a protobuf file of one; a folder's ``.pb``, ``.json`` and ``.ndjson`` files by name. The
service runs on the feed's clock: before each message every whole second since the previous one
is ticked (the advice of buses not reported then, as the live service gives it each second),
then the message is folded in. Every advice given goes to ``advice.ndjson``, one a line, in the
order given; a message the service refuses is counted and the playback goes on.
"""

from __future__ import annotations

import json
import math
from collections import Counter
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from google.protobuf import json_format
from google.protobuf.message import DecodeError
from google.transit import gtfs_realtime_pb2 as rt

from safestop.errors import FieldError
from safestop.serve.engine import AdvisoryService
from safestop.serve.feed import FeedDecodeError

__all__ = ["first_timestamp", "play", "recorded_messages"]

_SUFFIXES = (".pb", ".json", ".ndjson", ".bin")


def recorded_messages(path: Path, max_bytes: int) -> Iterator[tuple[bytes, str]]:
    """Each recorded message as (body, content type), in the recording's order."""
    if path.is_dir():
        files = sorted(p for p in path.iterdir() if p.is_file() and p.suffix.lower() in _SUFFIXES)
        if not files:
            raise FieldError("feed", f": the folder {path} holds no .pb, .json or .ndjson message")
    elif path.is_file():
        files = [path]
    else:
        raise FieldError("feed", f": no such file or folder {path}")
    for f in files:
        if f.suffix.lower() == ".ndjson":
            with open(f, "rb") as lines:
                for line in lines:
                    if line.strip():
                        yield line, "application/json"
        elif f.stat().st_size <= max_bytes:
            yield f.read_bytes(), "application/json" if f.suffix.lower() == ".json" else "application/x-protobuf"
        else:
            yield b"\0" * (max_bytes + 1), "application/x-protobuf"  # refused as too_large, counted


def _header_timestamp(body: bytes, content_type: str) -> float | None:
    msg = rt.FeedMessage()
    try:
        if "json" in content_type:
            json_format.Parse(body.decode("utf-8"), msg, ignore_unknown_fields=True)
        else:
            msg.ParseFromString(body)
    except (DecodeError, json_format.ParseError, UnicodeDecodeError, ValueError, RecursionError):
        return None
    ts = float(msg.header.timestamp) if msg.header.HasField("timestamp") else None
    return ts if ts is not None and math.isfinite(ts) and 0 < ts < 1e11 else None


def first_timestamp(path: Path, max_bytes: int) -> float:
    """The first usable header timestamp of a recording (scenario second 0 when no epoch is given)."""
    for body, ctype in recorded_messages(path, max_bytes):
        ts = _header_timestamp(body, ctype)
        if ts is not None:
            return ts
    raise FieldError("feed", f": {path} holds no message with a header timestamp")


def play(service: AdvisoryService, path: Path, out: Path, max_bytes: int) -> dict[str, Any]:
    """Play the recording at ``path`` through ``service`` (on the feed's clock); advice to ``out`` (ndjson)."""
    if not service.feed_clock:
        raise ValueError("a recorded feed plays on the feed's clock")
    if next(iter(recorded_messages(path, max_bytes)), None) is None:  # checked before anything is written
        raise FieldError("feed", f": {path} holds no message")
    messages = given = 0
    refused: Counter[str] = Counter()
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(f".{out.name}.tmp")
    with open(tmp, "w", encoding="utf-8") as sink:

        def write(advice: list[dict[str, Any]]) -> None:
            nonlocal given
            for a in advice:
                sink.write(json.dumps(a, separators=(",", ":")) + "\n")
            given += len(advice)

        for body, ctype in recorded_messages(path, max_bytes):
            messages += 1
            ts = _header_timestamp(body, ctype)
            if ts is not None and ts > service.now():
                write(service.advance_feed_clock(ts))
            try:
                result = service.ingest_body(body, ctype, max_bytes)
            except FeedDecodeError as exc:
                refused[exc.code] += 1
                continue
            write(result.advice)
            write(result.ticked)
    tmp.replace(out)
    return {"messages": messages, "messages_refused": dict(refused), "reports_accepted": service.accepted,
            "reports_rejected": dict(service.rejected), "advice_given": given,
            "vehicles": sorted(service.vehicles)}
