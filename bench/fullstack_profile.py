"""Where the time of one full-stack lockstep run goes: every process, every stage.

Flies one scenario through ``mission run --path sitl`` (plant in lockstep, companion,
``mission analyze``, ``mission record``: one process each on loopback) with every
Python thread of every process under cProfile (wall clock: a thread's waits show as
the time of the call that waits, ``select``/``recvfrom``/``get``; a per-thread CPU
clock would cost a system call per function call and slow the run below real time). The profiling is switched on
by a ``sitecustomize``
module this script puts first on ``PYTHONPATH`` for the run only; nothing in the
stack knows about it. cProfile slows pure-Python code down (about 1.5-2x), so read
the figures as shares and ratios within one run, not as absolute costs.

Printed per process: its whole CPU time (user + system, every thread, Zenoh's own
included, from ``os.times``), that per control tick, the profiled Python time per
thread, the stages of the tick (the inclusive time of the functions that make each
stage, per tick) and the functions with the most time of their own. Ends with the
run's real-time factor (unprofiled, the same scenario, measured first), and the
CPU of the four processes per tick against the tick's 4 ms of simulated time, and
the flight's own real-time factor: the plant's simulated time in lockstep over the
wall time from its first step to its last one (the companion gone),
start-up and shut-down excluded (the runner's factor includes them).

    python bench/fullstack_profile.py [--scenario paper-z-step] [--controller itsmc3] [--top 12]
        [--profile px4|ideal]
"""

from __future__ import annotations

import argparse
import marshal
import os
import re
import subprocess
import sys
import tempfile
from pathlib import Path

SITECUSTOMIZE = r'''
import atexit, cProfile, importlib.abc, importlib.util, marshal, os, sys, threading, time
_dir = os.environ.get("FULLSTACK_PROFILE_DIR")
_profile = os.environ.get("FULLSTACK_PROFILE_MODE") == "profile"
# Each process's flying part starts at the first call of one function: CPU is counted from
# there (the imports, numba's warm-up and the Zenoh session's opening are not the tick's), and
# the main thread is profiled from there (profiled, the start-up would outlast the companion's
# HEARTBEAT wait). Profiled, every other Python thread is profiled from its start.
_START = {"sitl_plant.server": [("Plant", "run", "main"), ("Plant", "_anchor_realtime", "end"),
                                ("Plant", "_after_step", "step")],
          "companion.loop": [("_Flight", "run", "main")],
          "mission.analyze": [("TelemetryStream", "_work", "thread")]}
# The plant's CPU and simulated time are counted up to its first lockstep timeout (the
# companion has gone), or to its exit.
if _dir:
    _profiles = []
    _lock = threading.Lock()
    _cpu0 = []
    _end = []
    _self = []
    _wall0 = []
    _last_step = [None]

    def _cpu():
        t = os.times()
        return t.user + t.system

    def _start(name):
        p = cProfile.Profile()
        with _lock:
            _profiles.append((name, p))
        p.enable()
        return p

    if _profile:
        _orig = threading.Thread._bootstrap_inner

        def _bootstrap_inner(self):
            p = _start(self.name)
            try:
                _orig(self)
            finally:
                p.disable()

        threading.Thread._bootstrap_inner = _bootstrap_inner

    def _wrap(fn, kind):
        if kind == "step":  # the wall time of the newest step, for the flight's real-time factor
            def stepped(*a, **k):
                _last_step[0] = time.monotonic()
                return fn(*a, **k)
            return stepped

        def started(*a, **k):
            if kind == "end":
                if not _end:
                    _end.append((_cpu(), a[0].vehicle.t_s, _last_step[0]))
                return fn(*a, **k)
            if not _cpu0:
                _cpu0.append(_cpu())
                _wall0.append(time.monotonic())
                _self.append(a[0])
            if not (_profile and kind == "main"):
                return fn(*a, **k)
            p = _start("main")
            try:
                return fn(*a, **k)
            finally:
                p.disable()
        return started

    class _Hook(importlib.abc.MetaPathFinder):
        def find_spec(self, name, path, target=None):
            if name not in _START:
                return None
            sys.meta_path.remove(self)
            try:
                spec = importlib.util.find_spec(name)
            finally:
                sys.meta_path.insert(0, self)
            exec_module = spec.loader.exec_module

            def patched(module):
                exec_module(module)
                for cls, meth, kind in _START[name]:
                    c = getattr(module, cls)
                    setattr(c, meth, _wrap(getattr(c, meth), kind))

            spec.loader.exec_module = patched
            return spec

    sys.meta_path.insert(0, _Hook())

    def _dump():
        with open("/proc/self/cmdline", "rb") as f:
            argv = [a.decode() for a in f.read().split(b"\0") if a]
        vehicle = getattr(_self[0], "vehicle", None) if _self else None
        end, sim_s, wall1 = _end[0] if _end else (_cpu(), vehicle.t_s if vehicle is not None else None,
                                                 _last_step[0])
        out = {"argv": argv, "cpu_s": end - (_cpu0[0] if _cpu0 else 0.0), "sim_s": sim_s,
               "wall_s": wall1 - _wall0[0] if _wall0 and wall1 is not None else None, "threads": {}}
        with _lock:
            for name, p in _profiles:
                p.create_stats()
                out["threads"].setdefault(name, []).append(p.stats)
        with open(os.path.join(_dir, f"{os.getpid()}.prof"), "wb") as f:
            marshal.dump(out, f)

    atexit.register(_dump)
'''

ROLES = (("sitl_plant", "plant"), ("companion", "companion"), ("analyze", "analyze"), ("record", "record"))

STAGES: dict[str, list[tuple[str, str, str]]] = {
    # stage: [(role, file suffix, function)], the inclusive time of each summed
    "plant": [
        ("physics (autopilot + vehicle)", "sitl_plant/autopilot.py", "advance"),
        ("wait + receive + decode + handle", "sitl_plant/server.py", "_wait_for_next_step"),
        ("  decode (DatagramDecoder)", "sitl_plant/mavlink_io.py", "decode"),
        ("  handle SET_ATTITUDE_TARGET", "sitl_plant/server.py", "_on_set_attitude_target"),
        ("streams: build + encode + send", "sitl_plant/server.py", "_after_step"),
        ("  estimator samples", "sitl_plant/server.py", "_publish_samples"),
        ("  encode (pack_scalars)", "sitl_plant/mavlink_io.py", "pack_scalars"),
        ("  encode (pack)", "sitl_plant/mavlink_io.py", "pack"),
        ("  sendto (flush)", "sitl_plant/server.py", "_flush_all"),
        ("  truth sample + hand-off", "sitl_plant/telemetry.py", "truth"),
        ("services", "sitl_plant/server.py", "_services"),
        ("truth JSON encode", "sitl_plant/telemetry.py", "_encode"),
        ("truth publisher thread", "sitl_plant/telemetry.py", "_drain"),
    ],
    "companion": [
        ("receive (link.recv: select + recvfrom)", "companion/link.py", "recv"),
        ("decode (MavlinkCodec.decode)", "companion/mavlink_io.py", "decode"),
        ("dispatch", "companion/session.py", "_dispatch"),
        ("  on_attitude (tick)", "companion/loop.py", "on_attitude"),
        ("    controller + actuation (FlightComputer.step)", "companion/tick.py", "step"),
        ("    encode SET_ATTITUDE_TARGET", "companion/mavlink_io.py", "set_attitude_target_rates"),
        ("    send_setpoint (sendto)", "companion/session.py", "send_setpoint"),
        ("    step sample (build)", "companion/tick.py", "step_sample"),
        ("    telemetry hand-off (sink.step)", "companion/telemetry.py", "step"),
        ("telemetry encode (JSON)", "companion/telemetry.py", "encode"),
        ("telemetry publisher thread", "companion/telemetry.py", "_drain"),
    ],
    "analyze": [
        ("hand-off (TelemetryStream._hand)", "mission/analyze.py", "_hand"),
        ("  intake (decode + validate + admit)", "mission/intake.py", "admit"),
        ("    JSON decode", "json/decoder.py", "decode"),
        ("  analysis (Analysis.feed)", "mission/analyze.py", "feed"),
    ],
    "record": [
        ("hand-off (TelemetryStream._hand)", "mission/analyze.py", "_hand"),
        ("  intake (decode + validate + admit)", "mission/intake.py", "admit"),
        ("    JSON decode", "json/decoder.py", "decode"),
        ("  MCAP write (McapRecorder.write)", "mission/record.py", "write"),
        ("  mcap add_message", "mcap/writer.py", "add_message"),
    ],
}

DONE = re.compile(r"done in ([0-9.]+) s \(([0-9.]+)x real time\)")


def role_of(argv: list[str]) -> str | None:
    text = " ".join(argv)
    for needle, role in ROLES:
        if needle in text:
            return role
    return None


def merged(stats_list: list[dict]) -> dict:
    out: dict = {}
    for st in stats_list:
        for func, (cc, nc, tt, ct, callers) in st.items():
            if func in out:
                a = out[func]
                out[func] = (a[0] + cc, a[1] + nc, a[2] + tt, a[3] + ct, a[4])
            else:
                out[func] = (cc, nc, tt, ct, callers)
    return out


def inclusive(stats: dict, suffix: str, name: str) -> tuple[float, int]:
    """Inclusive time [s] and calls of every function ``name`` in a file ending with ``suffix``
    (recursion counted once: the outermost calls' time)."""
    ct = 0.0
    calls = 0
    for (path, _line, fn), (cc, _nc, _tt, c, _callers) in stats.items():
        if fn == name and path.endswith(suffix):
            ct += c
            calls += cc
    return ct, calls


def run_mission(scenario: str, controller: str, profile: str, out: Path, site: Path, mode: str,
                root: Path) -> tuple[str, float, dict[str, dict]]:
    """One ``mission run --path sitl`` with CPU accounting (``mode`` ``cpu``) or profiling (``profile``);
    its DONE line's text, the plant's simulated seconds in lockstep and the processes' records by role."""
    profdir = out / "prof"
    profdir.mkdir(parents=True)
    # MISSION_FORKSERVER=0: each process a new interpreter, which the sitecustomize hooks from its
    # start and names by its command line (forked ones would all carry the forkserver's).
    env = dict(os.environ, FULLSTACK_PROFILE_DIR=str(profdir), FULLSTACK_PROFILE_MODE=mode, MISSION_FORKSERVER="0",
               PYTHONPATH=os.pathsep.join([str(site), str(root), os.environ.get("PYTHONPATH", "")]))
    cmd = [sys.executable, "-m", "mission", "run", scenario, "--path", "sitl", "--profile", profile,
           "--controller", controller, "--out", str(out / "results"), "--jobs", "1"]
    done = subprocess.run(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, env=env)
    if done.returncode != 0:
        sys.exit(f"mission run failed ({done.returncode}):\n{done.stderr[-3000:]}")
    m = DONE.search(done.stderr)
    if m is None:
        sys.exit(f"mission run printed no 'done in' line:\n{done.stderr[-3000:]}")
    procs: dict[str, dict] = {}
    for f in profdir.glob("*.prof"):
        with open(f, "rb") as fh:
            d = marshal.load(fh)
        role = role_of(d["argv"])
        if role is not None:
            procs[role] = d
    plant = procs.get("plant")
    if plant is None or plant["sim_s"] is None:
        sys.exit("the plant left no record of its lockstep's end")
    return m.group(0), plant["sim_s"], procs


def short_scenario(path: Path, duration_s: float, tmp: Path) -> str:
    """A copy of the bundled scenario ``path`` with ``duration_s`` replaced; its file name."""
    text, n = re.subn(r"(?m)^duration_s = .*$", f"duration_s = {duration_s!r}", path.read_text(encoding="utf-8"))
    if n != 1:
        sys.exit(f"{path}: no single duration_s line to replace")
    out = tmp / path.name
    out.write_text(text, encoding="utf-8")
    return str(out)


ORDER = ("plant", "companion", "analyze", "record")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scenario", default="paper-z-step")
    ap.add_argument("--controller", default="itsmc3")
    ap.add_argument("--profile", default="px4", choices=("px4", "ideal"))
    ap.add_argument("--duration", type=float, default=3.0, help="the scenario's duration_s [s] (default 3)")
    ap.add_argument("--top", type=int, default=12, help="functions listed per process by own time")
    ap.add_argument("--no-profile", action="store_true", help="only the CPU-accounting run")
    args = ap.parse_args()
    root = Path(__file__).resolve().parents[1]
    with tempfile.TemporaryDirectory() as tmp:
        tmpd = Path(tmp)
        scenario = short_scenario(root / "mission" / "scenarios" / f"{args.scenario}.toml", args.duration, tmpd)
        site = tmpd / "site"
        site.mkdir()
        (site / "sitecustomize.py").write_text(SITECUSTOMIZE, encoding="utf-8")
        done, sim_s, cpu = run_mission(scenario, args.controller, args.profile, tmpd / "cpu", site, "cpu", root)
        prof: tuple[str, float, dict[str, dict]] | None = None
        if not args.no_profile:
            prof = run_mission(scenario, args.controller, args.profile, tmpd / "profile", site, "profile", root)
    ticks = sim_s / 0.004
    print(f"full-stack lockstep run: {args.scenario} ({args.duration:g} s), {args.controller}, {args.profile} profile")
    print(f"  unprofiled: {done}; CPU per 4 ms of simulated time ({ticks:.0f} of them, start-up excluded, "
          "all threads):")
    total = 0.0
    for role in ORDER:
        if role in cpu:
            total += cpu[role]["cpu_s"]
            print(f"    {role:10s} {1e6 * cpu[role]['cpu_s'] / ticks:6.0f} us")
        else:
            print(f"    {role:10s} (no record: it did not exit normally)")
    print(f"    {'all four':10s} {1e6 * total / ticks:6.0f} us  (2 cores give at most "
          f"{2 * 0.004 * ticks / max(total, 1e-9):.1f}x real time of it; 1 core {0.004 * ticks / max(total, 1e-9):.1f}x)")
    wall_s = cpu["plant"].get("wall_s") if "plant" in cpu else None
    if wall_s:
        print(f"  the flight in lockstep (the plant's first step to its last): {sim_s:.1f} s "
              f"simulated in {wall_s:.2f} s wall, {sim_s / wall_s:.1f}x real time (target >= 10x); "
              f"{1e6 * wall_s / ticks:.0f} us of wall per tick")
    if prof is None:
        return
    pdone, psim_s, procs = prof
    pticks = psim_s / 0.004
    print(f"\nprofiled (cProfile, wall clock per thread; figures per 4 ms tick of simulated time): {pdone}")
    for role in ORDER:
        d = procs.get(role)
        if d is None:
            print(f"\n[{role}] no profile (the process did not exit normally)")
            continue
        print(f"\n[{role}] process CPU {1e6 * d['cpu_s'] / pticks:.0f} us per tick (profiled)")
        every = merged([s for sts in d["threads"].values() for s in sts])
        print("  stages (inclusive, us per tick):")
        for label, suffix, fn in STAGES[role]:
            ct, calls = inclusive(every, suffix, fn)
            if calls:
                print(f"    {label:48s} {1e6 * ct / pticks:7.1f}   ({calls} calls)")
        print(f"  top {args.top} by own time (us per tick; waits show as select/poll/get/sleep):")
        rows = sorted(every.items(), key=lambda kv: -kv[1][2])[:args.top]
        for (path, line, fn), (_cc, _nc, tt, _ct, _c) in rows:
            where = f"{Path(path).parent.name}/{Path(path).name}:{line}" if line else ""
            print(f"    {1e6 * tt / pticks:7.1f}  {fn[:44]:44s} {where}")


if __name__ == "__main__":
    main()
