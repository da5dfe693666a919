"""A Zenoh subscriber that records what a process publishes, for tests.

:class:`ZenohCapture` opens a peer session listening on a free 127.0.0.1 TCP port
(multicast scouting off), subscribes to ``key_expr`` and keeps every sample. Point the
publisher at :attr:`ZenohCapture.endpoint` (e.g. ``companion --zenoh-connect ENDPOINT``).
"""

from __future__ import annotations

import json
import socket
import threading
import time
from typing import Any

import zenoh


def _free_tcp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class ZenohCapture:
    """Every sample on ``key_expr`` (default: all keys) as (key, payload bytes), in arrival order."""

    def __init__(self, key_expr: str = "**") -> None:
        self.endpoint = f"tcp/127.0.0.1:{_free_tcp_port()}"
        """The endpoint publishers connect to."""
        conf = zenoh.Config()
        conf.insert_json5("mode", '"peer"')
        conf.insert_json5("scouting/multicast/enabled", "false")
        conf.insert_json5("listen/endpoints", json.dumps([self.endpoint]))
        self._lock = threading.Lock()
        self._cond = threading.Condition(self._lock)
        self.samples: list[tuple[str, bytes]] = []
        self._session = zenoh.open(conf)
        self._sub = self._session.declare_subscriber(key_expr, self._on_sample)

    def _on_sample(self, sample: Any) -> None:
        with self._cond:
            self.samples.append((str(sample.key_expr), sample.payload.to_bytes()))
            self._cond.notify_all()

    def keys(self) -> set[str]:
        """The keys heard so far."""
        with self._lock:
            return {k for k, _ in self.samples}

    def json(self, suffix: str = "") -> list[Any]:
        """The payloads of the keys ending in ``suffix``, decoded as JSON, in arrival order."""
        with self._lock:
            picked = [p for k, p in self.samples if k.endswith(suffix)]
        return [json.loads(p) for p in picked]

    def wait(self, suffix: str = "", count: int = 1, timeout_s: float = 30.0) -> list[bytes]:
        """At least ``count`` payloads on keys ending in ``suffix`` (AssertionError after ``timeout_s``
        wall seconds, naming the keys heard)."""
        end = time.monotonic() + timeout_s
        with self._cond:
            while True:
                got = [p for k, p in self.samples if k.endswith(suffix)]
                if len(got) >= count:
                    return got
                left = end - time.monotonic()
                if left <= 0:
                    raise AssertionError(f"{len(got)} of {count} samples on *{suffix} within {timeout_s} s; "
                                         f"keys heard: {sorted({k for k, _ in self.samples})}")
                self._cond.wait(left)

    def close(self) -> None:
        self._sub.undeclare()
        self._session.close()

    def __enter__(self) -> ZenohCapture:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
