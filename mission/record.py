"""``mission record``: every telemetry sample under ``uav/**`` into an MCAP file.

One MCAP channel per Zenoh key, topic ``/`` + key (``/uav/1/companion/step``),
message encoding ``json``, with a JSON Schema per channel (from
:mod:`mavwire.schema` and :mod:`mission.analyze`;
a key outside the documented ones gets an open ``{"type": "object"}`` schema), so
Foxglove and the ``mcap`` CLI show typed fields. The message bytes are the payload
exactly as received. ``log_time`` is the receive time (wall clock, ns since the
Unix epoch); ``publish_time`` the sample's ``t_boot_ms`` in ns (the simulated time
since the plant booted; the receive time if the sample has none); ``sequence`` its
``seq`` (mod 2^32). Channel metadata ``zenoh_key`` holds the key.

Nothing is dropped on the way: Zenoh queues the samples for the writing thread and
holds the link rather than drop when that queue is full. Events the recorder missed
before it started are fetched from the companion's event history and recorded
once. Every sample first passes :class:`mission.intake.Intake` (schema, finite ranges,
one publisher per key, seq rising per key): what it refuses is not recorded, and is
counted by reason (in the summary, the log and the file's ``refused`` metadata). With
``--until-mission-end`` the recording stops after the first ``mission_end`` seen
(and the step and truth samples it announces).
"""

from __future__ import annotations

import json
import logging
import sys
import threading
from collections import Counter
from pathlib import Path
from typing import Any, BinaryIO, TextIO

from mcap.writer import CompressionType, Writer

from mavwire import schema
from mission.analysis import MissionEndWatch, SeqTracker
from mission.analyze import Lifetime, TelemetryStream, ZenohOptions, open_waiting
from mission.intake import Intake

log = logging.getLogger(__name__)

OPEN_SCHEMA: dict[str, Any] = {"title": "uav.unknown", "type": "object"}

def schema_for(key: str) -> tuple[str, dict[str, Any]]:
    """(schema name, JSON Schema) of the values published on ``key``."""
    parsed = schema.parse_key(key)
    if parsed is None:
        return "uav.unknown", OPEN_SCHEMA
    topic = parsed[1]
    return topic.replace("/", "."), schema.TOPIC_SCHEMAS[topic]


class McapRecorder:
    """Writes received samples to an MCAP stream (one channel per key)."""

    def __init__(self, output: BinaryIO) -> None:
        self._writer = Writer(output, compression=CompressionType.ZSTD)
        self._writer.start(profile="", library="itsmc-sitl mission record")
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self._lock = threading.Lock()
        self.counts: Counter[str] = Counter()
        """Messages written per key."""
        self.intake = Intake("record")
        """What was refused (not recorded), by reason."""
        self.step_seqs: dict[str, SeqTracker] = {}
        """Step seq numbers per step key, for gap reports."""
        self.end = MissionEndWatch()

    def _channel(self, key: str) -> int:
        cid = self._channels.get(key)
        if cid is None:
            name, schema = schema_for(key)
            sid = self._schemas.get(name)
            if sid is None:
                sid = self._schemas[name] = self._writer.register_schema(
                    name=name, encoding="jsonschema", data=json.dumps(schema).encode())
            cid = self._channels[key] = self._writer.register_channel(
                topic="/" + key, message_encoding="json", schema_id=sid, metadata={"zenoh_key": key})
        return cid

    def write(self, key: str, payload: bytes, log_time_ns: int, source: str | None = None,
              history: bool = False) -> None:
        """Record one sample received at ``log_time_ns`` from publisher ``source`` if the intake admits it."""
        got = self.intake.admit(key, payload, source, history)
        if got is None:
            return
        obj, topic = got.value, got.topic
        seq = obj.get("seq")
        if topic == "companion/event":
            self.end.note_event(obj)
        elif topic == "companion/step" and seq is not None:
            self.step_seqs.setdefault(key, SeqTracker()).add(seq)
            self.end.note_step(seq)
        t_boot = obj.get("t_boot_ms")
        if topic == "plant/truth":
            self.end.note_truth(obj["t_boot_ms"])  # required by the truth schema
        publish = t_boot * 1_000_000 if t_boot is not None else log_time_ns
        with self._lock:
            self._writer.add_message(self._channel(key), log_time=log_time_ns, data=payload, publish_time=publish,
                                     sequence=(seq or 0) & 0xFFFFFFFF)
        self.counts[key] += 1

    def finish(self) -> None:
        """Write the refusal counts (metadata ``refused``) and the summary section; the stream then holds
        a complete MCAP file."""
        with self._lock:
            self._writer.add_metadata("refused", {k: str(v) for k, v in self.intake.counts().items()})
            self._writer.finish()

    def summary(self) -> str:
        refused = {k: v for k, v in self.intake.counts().items() if v}
        lines = [f"recorded {sum(self.counts.values())} messages on {len(self.counts)} channels; refused "
                 + (", ".join(f"{v} {k}" for k, v in refused.items()) if refused else "none")]
        for key in sorted(self.counts):
            text = f"  /{key}: {self.counts[key]}"
            if key in self.step_seqs:
                g = self.step_seqs[key].report(self.end.last_step_seq)
                text += f" (seq {g['first_seq']}..{g['last_seq']}, {g['missing']} missing"
                text += ", late start)" if g["late_start"] else ")"
            lines.append(text)
        return "\n".join(lines)


def run(out: Path, options: ZenohOptions, until_mission_end: bool = False, timeout_s: float | None = None,
        stdout: TextIO = sys.stdout) -> int:
    """``mission record``: record until a signal, the timeout or (optionally) the mission's end."""
    out.parent.mkdir(parents=True, exist_ok=True)
    with Lifetime(timeout_s) as lifetime, out.open("wb") as f:
        rec = McapRecorder(f)
        session = open_waiting(options.config(), lifetime)
        if session is None:
            reason = lifetime.ended()
        else:
            stream = TelemetryStream("record", session, rec.write, history="uav/*/companion/event")
            print(f"recording uav/** to {out}", file=stdout, flush=True)
            try:
                reason = lifetime.run(rec.end.done if until_mission_end else None)
            finally:
                stream.close()
        rec.finish()
    print(rec.summary(), file=stdout)
    print(f"wrote {out} (ended by {reason})", file=stdout, flush=True)
    return 0
