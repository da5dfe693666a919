"""Full-stack soak: one long `mission run` (plant, companion, analyze, record) with faults on.

Writes a scenario that holds 5 m and tracks slow altitude and roll sines under the
paper's wind for ``--sim-minutes`` of simulated flight, with faults injected by the
plant (loss and duplication on the API link, a noisy and, once, a frozen position
estimate, a rotor at 90 % efficiency), and flies it through ``mission run --path
sitl`` (lockstep: as fast as the processes go). The freeze lasts 0.8 s, which the
companion holds at hover and flies on from; one beyond its 1 s stale timeout lands
the vehicle, a true end of the flight. Every second of wall time it samples
the RSS of each of the run's processes. At the end it reports:

- the run's exit status, simulated time and real-time factor;
- each process's RSS one simulated minute into the flight, its peak after that and
  its growth (target <= 10 %). Simulated time advances evenly with wall time in a
  lockstep run, so "one simulated minute in" is taken as the sample 1/N of the way
  through the plant's life for a flight of N minutes (of mission time flown);
- what the analysis accounted for: received and missing seq of the companion's step
  and event streams and of the plant's truth (target: 0 missing), refused samples,
  and the companion's replaced ticks.

    python bench/soak_fullstack.py [--sim-minutes 60] [--controller itsmc3]

``--sim-minutes 2`` is the short version.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

from soak import rss_kb

FAULTS = (
    "link=api,loss=0.05,dup=0.02,seed=11",
    "sensor=position,mode=noise,sigma_m=0.05,seed=13",
    "sensor=position,mode=frozen,start_s=600,duration_s=0.8",
    "rotor=2,efficiency=0.9,start_s=120",
)
ROLES = {"sitl_plant": "plant", "companion": "companion", "analyze": "analyze", "record": "record"}


def scenario(minutes: float) -> str:
    """The soak's scenario file: 8 s climb, then ``minutes`` minus that of tracking [TOML]."""
    faults = ", ".join(json.dumps(f) for f in FAULTS)
    return f"""name = "soak"
description = "Long full-stack flight with faults, for the soak benchmark."
primary_channel = "z"

[timing]
warmup_s = 8.0
duration_s = {minutes * 60.0 - 8.0}

[envelope]
max_duration_s = {minutes * 60.0 + 60.0}

[wind]
preset = "paper"

[reference]
z = [{{ kind = "step", at_s = 0.0, value = 5.0 }}, {{ kind = "sine", at_s = 8.0, amplitude = 0.5, frequency_hz = 0.02 }}]
roll = [{{ kind = "sine", at_s = 8.0, amplitude = 0.1, frequency_hz = 0.05 }}]

[faults]
plant = [{faults}]
"""


def children(pid: int) -> list[int]:
    """Every descendant of ``pid`` (Linux /proc)."""
    out, todo = [], [pid]
    while todo:
        p = todo.pop()
        kids = []
        try:
            for task in os.listdir(f"/proc/{p}/task"):  # children of every thread
                with open(f"/proc/{p}/task/{task}/children") as f:
                    kids += [int(x) for x in f.read().split()]
        except OSError:
            continue
        out += kids
        todo += kids
    return out


def role(pid: int) -> str | None:
    """Which of the run's processes ``pid`` is, from its command line (None: not one of them)."""
    try:
        with open(f"/proc/{pid}/cmdline", "rb") as f:
            argv = f.read().split(b"\0")
    except OSError:
        return None
    words = [a.decode(errors="replace") for a in argv[:4]]
    for key, name in ROLES.items():
        if key in words:
            return name
    return None


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sim-minutes", type=float, default=60.0)
    ap.add_argument("--controller", default="itsmc3")
    ap.add_argument("--keep", type=Path, metavar="DIR", help="keep the run's folder (logs, telemetry) in DIR")
    args = ap.parse_args()
    if args.sim_minutes < 1.0:
        ap.error("--sim-minutes must be at least 1 (memory is judged from the first simulated minute on)")
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "soak.toml"
        path.write_text(scenario(args.sim_minutes), encoding="utf-8")
        out = Path(tmp) / "out"
        wall0 = time.monotonic()
        run = subprocess.Popen([sys.executable, "-m", "mission", "run", str(path), "--path", "sitl",
                                "--controller", args.controller, "--out", str(out), "--jobs", "1"],
                               stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        samples: dict[str, list[tuple[float, int]]] = {}
        lines: list[str] = []
        reader = threading.Thread(target=lambda: lines.extend(run.stdout), daemon=True)
        reader.start()
        while run.poll() is None:
            now = time.monotonic() - wall0
            for pid in children(run.pid):
                name = role(pid)
                if name is not None:
                    kb = rss_kb(pid)
                    if kb:
                        samples.setdefault(name, []).append((now, kb))
            try:
                run.wait(timeout=1.0)
            except subprocess.TimeoutExpired:
                pass
        wall = time.monotonic() - wall0
        reader.join(timeout=10.0)
        metrics_path = next(out.glob("runs/*/metrics.json"), None)
        metrics = json.loads(metrics_path.read_text()) if metrics_path else None
        if args.keep is not None:
            shutil.copytree(out, args.keep, dirs_exist_ok=True)
    runs = metrics["runs"] if metrics else []
    sim_s = runs[0]["t_mission_s"] if runs and runs[0].get("t_mission_s") is not None else float("nan")
    ok = run.returncode == 0
    print(f"soak (full stack, {args.controller}): {sim_s:.0f} s of mission time flown (of {args.sim_minutes * 60.0:.0f}) "
          f"in {wall:.0f} s wall "
          f"({sim_s / max(wall, 1e-9):.1f}x); mission run exit {run.returncode}")
    print(f"  faults: {'; '.join(FAULTS)}")
    plant = samples.get("plant", [])
    if len(plant) < 3:
        print("  too few plant samples to judge memory")
        ok = False
    else:
        t0, t1 = plant[0][0], plant[-1][0]
        flown_s = sim_s if sim_s == sim_s and sim_s > 60.0 else args.sim_minutes * 60.0  # NaN: no metrics
        base_t = t0 + (t1 - t0) * 60.0 / flown_s
        print("  process     RSS at 1 sim-min [kB]  peak after [kB]  end [kB]  growth (target <= 10 %)")
        for name in ("plant", "companion", "analyze", "record"):
            after = [kb for t, kb in samples.get(name, []) if t >= base_t]
            if len(after) < 2:
                print(f"  {name:10s}  not sampled after the first simulated minute")
                ok = False
                continue
            growth = (max(after) - after[0]) / after[0] * 100.0
            ok = ok and growth <= 10.0
            print(f"  {name:10s}  {after[0]:21d}  {max(after):15d}  {after[-1]:8d}  {growth:+.1f} %")
    if metrics is None:
        print("  no metrics.json: the analysis did not finish")
        ok = False
    else:
        for stream, g in metrics["gaps"].items():
            print(f"  {stream:6s} received {g['received']}, seq {g['first_seq']}..{g['last_seq']} "
                  f"(expected to {g['expected_last_seq']}), missing {g['missing']}, duplicates {g['duplicates']}")
            ok = ok and g["missing"] == 0 and g["received"] > 0
        refused = {k: v for k, v in metrics["refused"].items() if v}
        print(f"  refused samples: {refused or 'none'}; replaced ticks reported "
              f"{[r['replaced_ticks']['reported'] for r in metrics['runs']]}")
    if not ok:
        said = [line.rstrip() for line in lines if line.startswith("mission:")]
        print("  mission run said:", *(said or [line.rstrip() for line in lines[-15:]]), sep="\n    ")
    print("soak:", "PASS" if ok else "FAIL")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
