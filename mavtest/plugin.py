"""The pytest plugin (entry point ``pytest11: mavtest``): fixtures that start a plant on free
loopback ports and talk to it, and a tlog of each test's traffic in its failure report.

Fixtures:

- ``sitl_plant``: a started :class:`~mavtest.plant.PlantProcess`, in lockstep unless the
  marker says otherwise; ``@pytest.mark.sitl_plant(profile=, clock=, seed=, params=, wind=,
  faults=, tap=)`` chooses per test (``tap=True``: the API link goes through a
  :class:`~mavtest.tap.LinkTap` to a program of the test's, ``sitl_plant.tap.program_endpoint``).
- ``sitl_plant_factory``: ``start(*args, **choices)`` for tests that need several plants or
  decide at run time; the same choices, plus raw ``sitl-plant`` options in ``args``.
- ``mavlink``: a pymavlink ``mavutil`` connection on one more GCS link of ``sitl_plant``
  (``@pytest.mark.sitl_plant(mavlink="api")``: on its API link instead).
- ``mavsdk_system``: a MAVSDK ``System`` connected to ``sitl_plant``'s API link (the plant's
  clock then defaults to realtime); skipped when the mavsdk package is not installed.
- ``zenoh_telemetry``: a :class:`~mavtest.zenoh.ZenohCapture` a process can publish to.

Every plant's traffic on our links is written to ``<tmp_path>/plantN.tlog``; a failed test's
report gets a "mavtest" section naming those files and the end of each plant's log.
"""

from __future__ import annotations

import importlib.util
from collections.abc import Generator, Iterator, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import pytest

if TYPE_CHECKING:  # loaded by the fixtures, so that runs without them do not import pymavlink
    from pluggy import Result

    from mavtest.plant import PlantProcess
    from mission.forkserver import Forkserver

_PLANTS = pytest.StashKey[list]()

_CHOICES = {"profile", "clock", "seed", "params", "wind", "faults", "signing_key", "lockstep_timeout"}


def pytest_configure(config: pytest.Config) -> None:
    config.addinivalue_line(
        "markers", "sitl_plant(profile=, clock=, seed=, params=, wind=, faults=, tap=, mavlink=): the plant "
                   "the sitl_plant fixture starts for this test (mavtest)")


class PlantFactory:
    """Starts plants for one test (``__call__``) and stops and reaps them at its end."""

    def __init__(self, tmp_path: Path, plants: list, forkserver: Forkserver | None) -> None:
        self._tmp = tmp_path
        self._plants = plants
        self._forkserver = forkserver

    def __call__(self, *args: str, gcs: bool = True, api_port: int | None = None, gcs_port: int | None = None,
                 extra_ports: Sequence[int] = (), **choices: Any) -> PlantProcess:
        """A plant started and heard on every link of ours. ``choices``: those of
        :func:`mavtest.plant.plant_args` (``clock`` defaults to lockstep unless ``args`` name one);
        ``args``: further raw ``sitl-plant`` options."""
        unknown = set(choices) - _CHOICES
        if unknown:
            raise TypeError(f"sitl_plant: unknown choice(s) {', '.join(sorted(unknown))} "
                            f"(known: {', '.join(sorted(_CHOICES))})")
        if choices.get("clock") is None and not any(a == "--clock" or a.startswith("--clock=") for a in args):
            choices["clock"] = "lockstep"
        from mavtest.plant import PlantProcess, plant_args

        tlog = self._tmp / f"plant{len(self._plants)}.tlog"
        plant = PlantProcess(*plant_args(**choices), *args, gcs=gcs, api_port=api_port, gcs_port=gcs_port,
                             extra_ports=extra_ports, tlog=tlog, forkserver=self._forkserver)
        self._plants.append(plant)
        return plant.__enter__()

    def close(self) -> None:
        for plant in self._plants:
            plant.close()


@pytest.fixture(scope="session")
def _mavtest_forkserver() -> Forkserver | None:
    """The process that forks every plant of the session (:mod:`mission.forkserver`; the
    full-stack runs of the session fork from it too), None where it cannot or must not."""
    from mission import forkserver

    return forkserver.default() if forkserver.enabled() else None


@pytest.fixture
def sitl_plant_factory(request: pytest.FixtureRequest, tmp_path: Path,
                       _mavtest_forkserver: Forkserver | None) -> Iterator[PlantFactory]:
    """A factory of plants (see :class:`PlantFactory`), all stopped and reaped at the end of the test."""
    plants: list[PlantProcess] = []
    request.node.stash[_PLANTS] = plants
    factory = PlantFactory(tmp_path, plants, _mavtest_forkserver)
    yield factory
    factory.close()


@pytest.fixture
def sitl_plant(request: pytest.FixtureRequest, sitl_plant_factory: PlantFactory) -> Iterator[PlantProcess]:
    """A plant with the choices of the test's ``sitl_plant`` marker (lockstep, px4 profile by default)."""
    from mavtest.link import free_udp_port
    from mavtest.tap import LinkTap

    marker = request.node.get_closest_marker("sitl_plant")
    choices = dict(marker.kwargs) if marker is not None else {}
    if marker is not None and marker.args:
        raise TypeError("the sitl_plant marker takes keyword choices only, e.g. sitl_plant(profile='ideal')")
    tap = LinkTap() if choices.pop("tap", False) else None
    on = choices.pop("mavlink", "gcs")
    if on not in ("gcs", "api"):
        raise ValueError(f"sitl_plant marker: mavlink must be 'gcs' or 'api', got {on!r}")
    kwargs: dict[str, Any] = {}
    conn = None
    if "mavlink" in request.fixturenames:
        conn = _mavutil_connection()
        port = conn.port.getsockname()[1]
        kwargs = {"api_port": port} if on == "api" else {"extra_ports": [port]}
        if on == "api":
            choices.setdefault("clock", "realtime")  # nobody of ours answers the lockstep ticks
    if "mavsdk_system" in request.fixturenames:
        if importlib.util.find_spec("mavsdk") is None:
            pytest.skip("mavsdk_system: the mavsdk package is not installed (pip install mavsdk)")
        if "api_port" in kwargs:
            raise ValueError("sitl_plant marker: mavlink='api' and mavsdk_system both want the API link")
        kwargs["api_port"] = free_udp_port()
        choices.setdefault("clock", "realtime")
    if tap is not None:
        if "api_port" in kwargs:
            raise ValueError("sitl_plant marker: tap=True takes the API link, which mavlink/mavsdk_system want too")
        kwargs["api_port"] = tap.port
    try:
        plant = sitl_plant_factory(**kwargs, **choices)
    except BaseException:
        if tap is not None:
            tap.close()
        if conn is not None:
            conn.close()
        raise
    plant.tap = tap
    plant.mavlink_connection = conn
    if tap is not None:
        tap.tlog = plant.tlog
    if conn is not None:
        assert plant.tlog is not None  # the factory gives every plant a tlog
        conn.setup_logfile(str(plant.tlog.path.with_suffix(".mavlink.tlog")))
    yield plant
    if tap is not None:
        tap.close()
    if conn is not None:
        conn.close()


def _mavutil_connection() -> Any:
    from pymavlink import mavutil

    return mavutil.mavlink_connection("udpin:127.0.0.1:0", source_system=255, source_component=191, dialect="common")


@pytest.fixture
def mavlink(sitl_plant: PlantProcess) -> Any:
    """A pymavlink ``mavutil`` connection to ``sitl_plant`` (a GCS link unless the marker says
    ``mavlink="api"``), its HEARTBEAT already received."""
    conn = sitl_plant.mavlink_connection
    if conn.wait_heartbeat(timeout=30) is None:
        raise AssertionError("mavlink: no HEARTBEAT from the plant within 30 s")
    return conn


@pytest.fixture
def mavsdk_system(sitl_plant: PlantProcess) -> Iterator[Any]:
    """A MAVSDK ``System`` (the synchronous API of mavsdk 4.x) discovered on ``sitl_plant``'s API link."""
    from mavsdk import ComponentType, Configuration, Mavsdk

    sdk = Mavsdk(Configuration.create_with_component_type(ComponentType.COMPANION_COMPUTER))
    try:
        sdk.add_any_connection(f"udpin://127.0.0.1:{sitl_plant.api_port}")
        system = sdk.first_autopilot(timeout_s=30.0)
        if system is None:
            raise AssertionError("mavsdk_system: MAVSDK discovered no autopilot within 30 s")
        yield system
    finally:
        sdk.destroy()


@pytest.fixture
def zenoh_telemetry() -> Iterator[Any]:
    """A Zenoh subscriber on a free loopback port recording every sample published to it."""
    from mavtest.zenoh import ZenohCapture

    with ZenohCapture() as capture:
        yield capture


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item: pytest.Item, call: pytest.CallInfo) -> Generator[None, Result[pytest.TestReport], None]:
    outcome = yield
    report = outcome.get_result()
    plants = item.stash.get(_PLANTS, None)
    if not plants or not report.failed:
        return
    lines = []
    for i, plant in enumerate(plants):
        if plant.tlog is not None:
            lines.append(f"plant {i}: tlog {plant.tlog.path} ({plant.tlog.frames} frames)")
        log = plant.log()
        if log:
            lines.append(f"plant {i}: end of its log:\n{log[-1500:]}")
    report.sections.append(("mavtest", "\n".join(lines)))

