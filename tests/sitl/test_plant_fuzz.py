"""Property-based: any CRC-valid frame of any common-dialect message, and any in-range
parameter, fed to a Plant's handlers never raises and leaves the vehicle state finite.

The Plant is driven in-process (its decoder, handlers, services and senders called
directly; its sockets are opened but nothing travels over them)."""

from __future__ import annotations

import math
import struct

import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from mavwire.codec import Encoder, mavlink
from mavwire.link import Endpoint
from sitl_plant.parameters import INT32, SPECS
from sitl_plant.server import Plant, PlantConfig

_INT = {f"{u}int{b}_t": ((0, (1 << b) - 1) if u else (-(1 << (b - 1)), (1 << (b - 1)) - 1))
        for u in ("", "u") for b in (8, 16, 32, 64)}
MESSAGES = sorted((c for c in mavlink.mavlink_map.values()), key=lambda c: c.id)
SETTINGS = settings(max_examples=400, deadline=None, suppress_health_check=[HealthCheck.too_slow])
ANY_PORT = Endpoint("udpin", "udpin:127.0.0.1:0", "127.0.0.1", 0)
"""A loopback link on a port the system picks."""


def _field(ftype: str, length: int) -> st.SearchStrategy:
    if ftype == "char":
        return st.binary(max_size=max(length, 1))
    if ftype in _INT:
        lo, hi = _INT[ftype]
        one = st.integers(lo, hi)
    else:
        one = st.floats(width=32) if ftype == "float" else st.floats()
    return st.lists(one, min_size=length, max_size=length) if length > 1 else one


@st.composite
def frames(draw: st.DrawFn) -> bytes:
    cls = draw(st.sampled_from(MESSAGES))
    lengths = dict(zip(cls.ordered_fieldnames, cls.array_lengths))
    values = [draw(_field(t, lengths.get(n, 0))) for n, t in zip(cls.fieldnames, cls.fieldtypes)]
    # Target fields aimed at the plant half of the time, so handlers are reached.
    for i, n in enumerate(cls.fieldnames):
        if n in ("target_system", "target_component") and draw(st.booleans()):
            values[i] = 1
    try:
        msg = cls(*values)
        return Encoder(draw(st.integers(1, 255)), draw(st.integers(0, 255)), saturate=True).pack(msg)
    except Exception:  # noqa: BLE001 - a combination pymavlink itself cannot pack
        assume(False)
        raise


_plant: Plant | None = None


def plant() -> Plant:
    """One plant for the whole run (state accumulates: later frames meet what earlier ones did),
    flying OFFBOARD so that commands and setpoints act."""
    global _plant
    if _plant is None:
        _plant = Plant(PlantConfig(endpoints=[ANY_PORT, ANY_PORT],
                                   clock="speedup", speedup=1e6))
        p = _plant
        enc = Encoder(255, 190)
        for m in (mavlink.MAVLink_set_attitude_target_message(0, 1, 1, 128, [1, 0, 0, 0], 0, 0, 0, 0.6),
                  mavlink.MAVLink_command_long_message(1, 1, 176, 0, 1, 6, 0, 0, 0, 0, 0),
                  mavlink.MAVLink_command_long_message(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)):
            deliver(p, enc.pack(m))
        assert p.ap.armed
    return _plant


def deliver(p: Plant, frame: bytes, link: int = 0) -> None:
    lk = p.links[link]
    for m in lk.decoder.decode(frame):
        handler = p._handlers.get(m.get_type())
        if handler is not None:
            handler(p, lk, m)  # not through _handle's safety net: any exception fails the test


def step(p: Plant, n: int) -> None:
    for _ in range(n):
        p.ap.advance(1)
        p._services()
        p._after_step()


def finite_state(p: Plant) -> bool:
    return all(math.isfinite(v) for v in p.vehicle.x)


@pytest.fixture(scope="module", autouse=True)
def _close():
    yield
    if _plant is not None:
        _plant.close()


@SETTINGS
@given(frame=frames(), link=st.integers(0, 1))
def test_any_frame_of_any_message(frame: bytes, link: int) -> None:
    p = plant()
    deliver(p, frame, link)
    step(p, 3)
    assert finite_state(p)


def _in_range_value(spec) -> st.SearchStrategy:
    lo = spec.lo if math.isfinite(spec.lo) else -1e6
    hi = spec.hi if math.isfinite(spec.hi) else 1e6
    if spec.kind == INT32:
        return st.integers(int(math.ceil(lo)), int(math.floor(hi))).map(
            lambda i: struct.unpack("<f", struct.pack("<i", i))[0])
    return st.floats(lo, hi)  # carried as float32: a value rounded past a bound is refused, as it should be


@st.composite
def param_sets(draw: st.DrawFn) -> bytes:
    spec = draw(st.sampled_from(SPECS))
    value = draw(_in_range_value(spec))
    return Encoder(255, 190).pack(mavlink.MAVLink_param_set_message(1, 1, spec.name.encode(), value, spec.kind))


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(frame=param_sets())
def test_any_in_range_parameter(frame: bytes) -> None:
    p = plant()
    deliver(p, frame)
    step(p, 50)
    assert finite_state(p)
