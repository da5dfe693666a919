"""The CPU a loop thread runs on (Linux ``sched_setaffinity``), for the plant and the companion.

A lockstep pair, the plant's simulation loop and the companion's control loop, hands the
turn back and forth at every tick: neither computes while the other does. On two CPUs every
hand-over wakes the other CPU (an inter-processor interrupt; on a virtual machine an exit to
the host, tens of microseconds); on one CPU it is a switch between two threads of that CPU.
``--cpu N`` on both pins the two loop threads only: their telemetry and Zenoh threads stay
free to run on any CPU, where the subscribers run too.
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from contextlib import contextmanager


def allowed_cpus() -> list[int]:
    """The CPUs this process may run on (empty where affinity cannot be set: not Linux)."""
    get = getattr(os, "sched_getaffinity", None)
    return sorted(get(0)) if get is not None else []


def check_cpu(cpu: int) -> int:
    """``cpu`` if a thread of this process may be pinned to it; ValueError naming the CPUs it may use."""
    allowed = allowed_cpus()
    if not allowed:
        raise ValueError("--cpu needs Linux (sched_setaffinity)")
    if cpu not in allowed:
        raise ValueError(f"--cpu {cpu}: not one of this process's CPUs ({', '.join(map(str, allowed))})")
    return cpu


@contextmanager
def pinned(cpu: int | None) -> Iterator[None]:
    """Run the calling thread on CPU ``cpu`` only (threads it starts meanwhile inherit that)
    until the end of the block, then on the CPUs it had before; ``None``: leave it alone."""
    if cpu is None:
        yield
        return
    before = os.sched_getaffinity(0)
    os.sched_setaffinity(0, {cpu})  # Linux: 0 is the calling thread, not the whole process
    try:
        yield
    finally:
        os.sched_setaffinity(0, before)
