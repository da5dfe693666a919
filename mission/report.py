"""Tables, results.json, report.md and figures for a set of runs.

``results.json`` holds only what is deterministic (no wall-clock timings, no
paths, no dates), so two runs of the same command give identical bytes::

    {"runs": [{"scenario", "controller", "path", "channel",
               "metrics": {"rms", "ss_error", "ss_abs_max", "energy", "control_tv",
                           "settling_time_s", "overshoot", "rotor_energy_j"}}]}

Non-finite metric values (a diverged run) are written as null.
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterable, Sequence
from pathlib import Path

from companion.control.flight import CONTROLLER_NAMES
from mission.inprocess import RunResult as Run
from mission.metrics import METRIC_NAMES
from mission.scenario import PAPER_SCENARIOS
from mission.trace import METRIC_CHANNELS


# The paper's Tables 1-4 as printed: (RMS, SS_error, Energy) for SMC and 3-ITSMC.
PAPER_TABLES: dict[str, dict[str, tuple[float, float, float]]] = {
    "paper-z-step": {"smc": (1.2076, -0.0019015, 140.11), "itsmc3": (1.2564, 0.00046393, 68.355)},
    "paper-z-sine": {"smc": (1.3191, -0.20739, 1930.5), "itsmc3": (1.1781, -0.19517, 2577.1)},
    "paper-roll-step": {"smc": (5.9586, -7.4732, 0.96626), "itsmc3": (0.1817, 0.0031783, 0.045075)},
    "paper-roll-sine": {"smc": (6.9772, -7.8607, 1.1314), "itsmc3": (0.12973, -0.033812, 0.10132)},
}
# What the paper's text claims 3-ITSMC achieves against SMC (reduction, %), per table.
PAPER_CLAIMS: dict[str, dict[str, float]] = {
    "paper-z-step": {"rms": 3.9, "energy": 51.2},
    "paper-z-sine": {"rms": 10.7, "energy": -33.5},
    "paper-roll-step": {"rms": 96.9, "energy": 95.3},
    "paper-roll-sine": {"rms": 98.1, "energy": 91.0},
}
TABLE_NUMBER = {name: i + 1 for i, name in enumerate(PAPER_SCENARIOS)}
UNITS = {"z": ("m", "N"), "roll": ("rad", "N m")}


def _clean(v: float | None) -> float | None:
    return v if v is None or math.isfinite(v) else None


def results_document(runs: Iterable[Run]) -> dict[str, list[dict[str, object]]]:
    """The results.json document, runs in a stable order."""
    order = {c: i for i, c in enumerate(CONTROLLER_NAMES)}
    rows = []
    for run in runs:
        for ch in METRIC_CHANNELS:
            m = run.metrics[ch].as_dict()
            rows.append({
                "scenario": run.scenario,
                "controller": run.controller,
                "path": run.path,
                "channel": ch,
                "metrics": {k: _clean(m[k]) for k in METRIC_NAMES},
            })
    rows.sort(key=lambda r: (str(r["scenario"]), r["path"], order.get(str(r["controller"]), 99), r["channel"]))
    return {"runs": rows}


def write_results(runs: Sequence[Run], out_dir: Path) -> Path:
    path = out_dir / "results.json"
    path.write_text(json.dumps(results_document(runs), indent=2, allow_nan=False) + "\n", encoding="utf-8")
    return path


def _fmt(v: float | None, digits: int = 5) -> str:
    if v is None or not math.isfinite(v):
        return "-"
    return f"{v:.{digits}g}"


def reduction_pct(ours: float | None, baseline: float | None) -> float | None:
    """How much lower ``ours`` is than ``baseline``, in % of the baseline."""
    if ours is None or baseline is None or baseline == 0.0 or not (math.isfinite(ours) and math.isfinite(baseline)):
        return None
    return 100.0 * (baseline - ours) / baseline


def scenario_table(scenario: str, path: str, runs: Sequence[Run], channel: str) -> list[list[str]]:
    """Rows (header first) of one scenario's table for ``path``."""
    xu, uu = UNITS[channel]
    header = ["Controller", f"RMS [{xu}]", f"SS_error [{xu}]", f"Energy [{uu}^2 s]", f"ss max|e| [{xu}]",
              f"TV [{uu}]", "settling [s]", "overshoot", "rotor [J]"]
    rows = [header]
    for run in sorted((r for r in runs if r.scenario == scenario and r.path == path),
                      key=lambda r: CONTROLLER_NAMES.index(r.controller)):
        m = run.metrics[channel]
        rows.append([run.controller, _fmt(m.rms), _fmt(m.ss_error), _fmt(m.energy), _fmt(m.ss_abs_max, 3),
                     _fmt(m.control_tv, 4), _fmt(m.settling_time_s, 3), _fmt(m.overshoot, 3), _fmt(m.rotor_energy_j, 4)])
    return rows


def format_text_table(rows: list[list[str]]) -> str:
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    lines = ["  ".join(c.ljust(w) for c, w in zip(row, widths)) for row in rows]
    lines.insert(1, "  ".join("-" * w for w in widths))
    return "\n".join(lines)


def format_markdown_table(rows: list[list[str]]) -> str:
    def row(cells: list[str]) -> str:
        return "| " + " | ".join(c.replace("|", "\\|") for c in cells) + " |"

    return "\n".join([row(rows[0]), "|" + "|".join("---" for _ in rows[0]) + "|"] + [row(r) for r in rows[1:]])


# What the project promises of the corrected 3-ITSMC, per path: steady-state max |e| in the step
# scenarios, control total variation against conventional SMC, energy in the roll scenarios.
SS_TARGETS = {"ideal": {"paper-z-step": 1e-4, "paper-roll-step": 1e-4},
              "sitl": {"paper-z-step": 4.6e-4, "paper-roll-step": 1e-3}}
TV_RATIO_TARGET = 0.05
ENERGY_SCENARIOS = ("paper-roll-step", "paper-roll-sine")


def checks_table(runs: Sequence[Run], primary: dict[str, str]) -> list[list[str]]:
    """Rows (header first) of the headline checks of ``itsmc3`` that the runs allow."""
    rows = [["check", "path", "value", "target", "result"]]
    for path in ("sitl", "ideal"):
        for scenario, target in SS_TARGETS[path].items():
            r = _find(runs, scenario, path, "itsmc3")
            if r:
                ch = primary.get(scenario, "z")
                v = r.metrics[ch].ss_abs_max
                rows.append([f"steady-state max |e|, {scenario}", path, f"{v:.3g} {UNITS[ch][0]}",
                             f"<= {target:g}", "met" if v <= target else "NOT met"])
        for scenario in _scenarios(runs):
            ours, smc = _find(runs, scenario, path, "itsmc3"), _find(runs, scenario, path, "smc")
            if ours and smc:
                ch = primary.get(scenario, "z")
                ratio = ours.metrics[ch].control_tv / smc.metrics[ch].control_tv
                rows.append([f"control TV / SMC's, {scenario}", path, f"{100.0 * ratio:.2f} %",
                             f"<= {100.0 * TV_RATIO_TARGET:g} %", "met" if ratio <= TV_RATIO_TARGET else "NOT met"])
                if scenario in ENERGY_SCENARIOS:
                    e, es = ours.metrics[ch].energy, smc.metrics[ch].energy
                    rows.append([f"control energy / SMC's, {scenario}", path, f"{e / es:.3g}", "< 1",
                                 "met" if e < es else "NOT met"])
    return rows


def console_tables(runs: Sequence[Run], primary: dict[str, str]) -> str:
    """Every scenario's table for every path, in the paper's format plus our columns."""
    out = []
    for scenario in _scenarios(runs):
        ch = primary.get(scenario, "z")
        for path in _paths(runs, scenario):
            n = TABLE_NUMBER.get(scenario)
            title = f"Table {n}. " if n else ""
            out.append(f"{title}{scenario}: {ch} channel, {path} path")
            out.append(format_text_table(scenario_table(scenario, path, runs, ch)))
            out.append("")
    return "\n".join(out)


def _scenarios(runs: Sequence[Run]) -> list[str]:
    names = {r.scenario for r in runs}
    known = [s for s in PAPER_SCENARIOS if s in names]
    return known + sorted(names - set(known))


def _paths(runs: Sequence[Run], scenario: str) -> list[str]:
    order = ["sitl", "ideal"]
    have = {r.path for r in runs if r.scenario == scenario}
    return [p for p in order if p in have] + sorted(have - set(order))


def _find(runs: Sequence[Run], scenario: str, path: str, controller: str) -> Run | None:
    return next((r for r in runs if r.scenario == scenario and r.path == path and r.controller == controller), None)


def markdown_report(runs: Sequence[Run], primary: dict[str, str], figures: dict[tuple[str, str], str]) -> str:
    """report.md: per scenario, the paper's printed values beside ours and the claimed ratios."""
    lines = [
        "# The paper's experiments, re-measured",
        "",
        "Controllers: `itsmc3` is the corrected, non-singular 3-ITSMC; `itsmc3-paper` the law as",
        "printed in eqs (36)-(39); `smc` conventional SMC (15)-(21) with sign(); `smc-bl` SMC with a",
        "boundary layer; `pid` a PX4-style cascaded PID. The `ideal` path applies the controller's",
        "U1..U4 directly to the rigid body (the paper's own idealisation); the `sitl` path flies",
        "through MAVLink, the emulated autopilot, its mixer and the rotors.",
        "",
        "Energy is the integral of u^2 dt over the measured window (how the paper's \"Energy (J)\"",
        "reads; the unit is N^2 s for thrust and N^2 m^2 s for torque, not joules); TV is the",
        "total variation of u, the chattering index; rotor [J] is the mechanical energy the",
        "rotors delivered. SS_error is the signed mean error over the last 20 % of the window.",
        "",
    ]
    checks = checks_table(runs, primary)
    if len(checks) > 1:
        lines += ["## Headline checks of the corrected 3-ITSMC (`itsmc3`)", "", format_markdown_table(checks), ""]
    for scenario in _scenarios(runs):
        ch = primary.get(scenario, "z")
        n = TABLE_NUMBER.get(scenario)
        lines.append(f"## {f'Table {n}: ' if n else ''}{scenario} ({ch})")
        lines.append("")
        paper = PAPER_TABLES.get(scenario)
        if paper:
            lines.append("The paper's printed values:")
            lines.append("")
            lines.append("| Controller | RMS | SS_error | Energy (J) |")
            lines.append("|---|---|---|---|")
            for name, label in (("smc", "SMC"), ("itsmc3", "3-ITSMC")):
                rms, ss, en = paper[name]
                lines.append(f"| {label} | {rms:g} | {ss:g} | {en:g} |")
            lines.append("")
        for path in _paths(runs, scenario):
            lines.append(f"Ours, {path} path:")
            lines.append("")
            lines.append(format_markdown_table(scenario_table(scenario, path, runs, ch)))
            lines.append("")
        claims = PAPER_CLAIMS.get(scenario)
        if claims:
            lines.append("Reduction of 3-ITSMC against conventional SMC, in % (negative: 3-ITSMC is higher):")
            lines.append("")
            lines.append("| | RMS | Energy |")
            lines.append("|---|---|---|")
            p_rms = reduction_pct(paper["itsmc3"][0], paper["smc"][0]) if paper else None
            p_en = reduction_pct(paper["itsmc3"][2], paper["smc"][2]) if paper else None
            lines.append(f"| paper's text claims | {claims['rms']:g} | {claims['energy']:g} |")
            lines.append(f"| paper's table gives | {_fmt(p_rms, 3)} | {_fmt(p_en, 3)} |")
            for path in _paths(runs, scenario):
                for ctrl in ("itsmc3", "itsmc3-paper"):
                    ours, smc = _find(runs, scenario, path, ctrl), _find(runs, scenario, path, "smc")
                    if ours and smc:
                        r = reduction_pct(ours.metrics[ch].rms, smc.metrics[ch].rms)
                        e = reduction_pct(ours.metrics[ch].energy, smc.metrics[ch].energy)
                        lines.append(f"| ours, `{ctrl}`, {path} | {_fmt(r, 3)} | {_fmt(e, 3)} |")
            lines.append("")
        for path in _paths(runs, scenario):
            fig = figures.get((scenario, path))
            if fig:
                lines.append(f"![{scenario}, {path} path]({fig})")
                lines.append("")
    return "\n".join(lines)


def write_figures(runs: Sequence[Run], primary: dict[str, str], out_dir: Path) -> dict[tuple[str, str], str]:
    """One PNG per scenario and path like the paper's Figures 1-4: (a) tracking, (b) control effort."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figures: dict[tuple[str, str], str] = {}
    for scenario in _scenarios(runs):
        ch = primary.get(scenario, "z")
        xu, uu = UNITS[ch]
        k = 0 if ch == "z" else 1
        for path in _paths(runs, scenario):
            sel = sorted((r for r in runs if r.scenario == scenario and r.path == path),
                         key=lambda r: CONTROLLER_NAMES.index(r.controller))
            if not sel:
                continue
            fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(8, 6.5), sharex=True)
            first = sel[0]
            i0, i1 = first.trace.window(first.warmup_s, float("inf"))
            t0 = first.warmup_s
            ax1.plot([t - t0 for t in first.trace.t[i0:i1]], first.trace.r[ch][i0:i1], "k--", lw=1.2, label="reference")
            for run in sel:
                j0, j1 = run.trace.window(run.warmup_s, float("inf"))
                tt = [t - run.warmup_s for t in run.trace.t[j0:j1]]
                ax1.plot(tt, run.trace.x[ch][j0:j1], lw=1.0, label=run.controller)
                ax2.plot(tt, [u[k] for u in run.trace.u[j0:j1]], lw=0.8, label=run.controller)
            ax1.set_ylabel(f"{ch} [{xu}]")
            ax1.set_title(f"(a) {scenario}: tracking ({path} path, paper's wind)")
            ax1.legend(loc="best", fontsize=8)
            ax1.grid(alpha=0.3)
            ax2.set_ylabel(f"U{k + 1} [{uu}]")
            ax2.set_xlabel("time in the measured window [s]")
            ax2.set_title("(b) control effort")
            ax2.grid(alpha=0.3)
            fig.tight_layout()
            name = f"fig-{scenario}-{path}.png"
            fig.savefig(out_dir / name, dpi=110)
            plt.close(fig)
            figures[(scenario, path)] = name
    return figures
