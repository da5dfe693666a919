"""Tables, results.json, report.md and figures for a set of runs.

``results.json`` holds only what is deterministic (no wall-clock timings, no
paths, no dates), so two runs of the same command give identical bytes::

    {"runs": [{"scenario", "controller", "path", "plant_profile", "channel",
               "estimate_is_truth",
               "metrics_estimate": {"rms", "ss_error", "ss_abs_max", "energy", "control_tv",
                                    "settling_time_s", "overshoot", "rotor_energy_j"},
               "metrics_truth": {...the same names} or null,
               "ticks": {"samples", "replaced", "complete"}}]}

``path`` is ``sitl`` or ``ideal``; ``plant_profile`` the plant's realism profile
on the sitl path (``px4`` or ``ideal``), null on the ideal path.
``metrics_estimate`` are the metrics of what the vehicle believed (the state the
controller was given: on the sitl path with the px4 profile, the plant's
estimate), ``metrics_truth`` those of the vehicle's true state at the same steps
against the same reference (null if the truth was not received). On the ideal
path the controller reads the exact state: ``estimate_is_truth`` is true and the
two are equal. ``ticks``: the control steps in the measured window, how many
ticks of the mission had the controller's setpoint replaced by the safe command
(null: not reported), and whether every step of the window was received.
Non-finite metric values (a diverged run) are written as null.
"""

from __future__ import annotations

import json
import math
import multiprocessing
from collections.abc import Iterable, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from companion.control.flight import CONTROLLER_NAMES
from mission.inprocess import RunResult as Run
from mission.metrics import METRIC_NAMES, Metrics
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


def _metric_values(m: Metrics) -> dict[str, float | None]:
    d = m.as_dict()
    return {k: _clean(d[k]) for k in METRIC_NAMES}


def results_document(runs: Iterable[Run]) -> dict[str, list[dict[str, object]]]:
    """The results.json document, runs in a stable order."""
    order = {c: i for i, c in enumerate(CONTROLLER_NAMES)}
    rows: list[dict[str, Any]] = []
    for run in runs:
        for ch in METRIC_CHANNELS:
            truth = run.metrics_truth[ch] if run.metrics_truth is not None else None
            rows.append({
                "scenario": run.scenario,
                "controller": run.controller,
                "path": run.path,
                "plant_profile": run.profile,
                "channel": ch,
                "estimate_is_truth": run.estimate_is_truth,
                "metrics_estimate": _metric_values(run.metrics_estimate[ch]),
                "metrics_truth": _metric_values(truth) if truth is not None else None,
                "ticks": {"samples": run.ticks.samples, "replaced": run.ticks.replaced,
                          "complete": run.ticks.complete},
            })
    rows.sort(key=lambda r: (str(r["scenario"]), r["path"], str(r["plant_profile"] or ""),
                             order.get(str(r["controller"]), 99), r["channel"]))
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


Variant = tuple[str, str | None]
"""(path, plant profile): ``("sitl", "px4")``, ``("sitl", "ideal")``, ``("ideal", None)``."""
VARIANT_ORDER: tuple[Variant, ...] = (("sitl", "px4"), ("sitl", "ideal"), ("ideal", None))


def variant_of(run: Run) -> Variant:
    return (run.path, run.profile)


def variant_label(variant: Variant) -> str:
    """``sitl path, px4 profile``, ``sitl path, ideal profile``, ``ideal path``."""
    path, profile = variant
    return f"{path} path, {profile} profile" if profile else f"{path} path"


def _variant_key(variant: Variant) -> str:
    path, profile = variant
    return f"{path}/{profile}" if profile else path


def _in(runs: Sequence[Run], scenario: str, variant: Variant) -> list[Run]:
    return sorted((r for r in runs if r.scenario == scenario and variant_of(r) == variant),
                  key=lambda r: CONTROLLER_NAMES.index(r.controller))


def scenario_table(scenario: str, variant: Variant, runs: Sequence[Run], channel: str,
                   which: str = "estimate") -> list[list[str]]:
    """Rows (header first) of one scenario's table for ``variant``; ``which``: the metrics of the
    ``estimate`` (with the run's steps and replaced ticks) or of the ``truth``. A run without truth
    metrics has a row of dashes in the truth table."""
    xu, uu = UNITS[channel]
    header = ["Controller", f"RMS [{xu}]", f"SS_error [{xu}]", f"Energy [{uu}^2 s]", f"ss max|e| [{xu}]",
              f"TV [{uu}]", "settling [s]", "overshoot", "rotor [J]"]
    if which == "estimate":
        header += ["steps", "replaced"]
    rows = [header]
    for run in _in(runs, scenario, variant):
        src = run.metrics_estimate if which == "estimate" else run.metrics_truth
        if src is None:
            rows.append([run.controller] + ["-"] * (len(header) - 1))
            continue
        m = src[channel]
        row = [run.controller, _fmt(m.rms), _fmt(m.ss_error), _fmt(m.energy), _fmt(m.ss_abs_max, 3),
               _fmt(m.control_tv, 4), _fmt(m.settling_time_s, 3), _fmt(m.overshoot, 3), _fmt(m.rotor_energy_j, 4)]
        if which == "estimate":
            t = run.ticks
            row += [f"{t.samples}{'' if t.complete else ' (incomplete)'}",
                    "-" if t.replaced is None else str(t.replaced)]
        rows.append(row)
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


# What the project promises of the corrected 3-ITSMC, per path and plant profile: steady-state max |e|
# of the estimate in the step scenarios, control total variation against conventional SMC, energy in
# the roll scenarios, and (sitl) no replaced tick.
SS_TARGETS: dict[str, dict[str, float]] = {
    "ideal": {"paper-z-step": 1e-4, "paper-roll-step": 1e-4},
    "sitl/ideal": {"paper-z-step": 4.6e-4, "paper-roll-step": 1e-3},
    "sitl/px4": {"paper-z-step": 0.03, "paper-roll-step": 0.004},
}
TV_RATIO_TARGET = 0.05
ENERGY_SCENARIOS = ("paper-roll-step", "paper-roll-sine")


def checks_table(runs: Sequence[Run], primary: dict[str, str]) -> list[list[str]]:
    """Rows (header first) of the headline checks of ``itsmc3`` that the runs allow (on the estimate)."""
    rows = [["check", "path", "value", "target", "result"]]
    for variant in _all_variants(runs):
        label = variant_label(variant)
        for scenario, target in SS_TARGETS.get(_variant_key(variant), {}).items():
            r = _find(runs, scenario, variant, "itsmc3")
            if r:
                ch = primary.get(scenario, "z")
                v = r.metrics_estimate[ch].ss_abs_max
                rows.append([f"steady-state max |e| of the estimate, {scenario}", label, f"{v:.3g} {UNITS[ch][0]}",
                             f"<= {target:g}", "met" if v <= target else "NOT met"])
        for scenario in _scenarios(runs):
            ours, smc = _find(runs, scenario, variant, "itsmc3"), _find(runs, scenario, variant, "smc")
            ch = primary.get(scenario, "z")
            if ours and variant[0] == "sitl" and ours.ticks.replaced is not None:
                n = ours.ticks.replaced
                rows.append([f"replaced ticks, {scenario}", label, str(n), "0", "met" if n == 0 else "NOT met"])
            if ours and smc:
                ratio = ours.metrics_estimate[ch].control_tv / smc.metrics_estimate[ch].control_tv
                rows.append([f"control TV / SMC's, {scenario}", label, f"{100.0 * ratio:.2f} %",
                             f"<= {100.0 * TV_RATIO_TARGET:g} %", "met" if ratio <= TV_RATIO_TARGET else "NOT met"])
                if scenario in ENERGY_SCENARIOS:
                    e, es = ours.metrics_estimate[ch].energy, smc.metrics_estimate[ch].energy
                    rows.append([f"control energy / SMC's, {scenario}", label, f"{e / es:.3g}", "< 1",
                                 "met" if e < es else "NOT met"])
    return rows


def _tables_of(scenario: str, variant: Variant, runs: Sequence[Run], ch: str) -> list[tuple[str, list[list[str]]]]:
    """(caption, rows) of a scenario's tables for one variant: on the sitl path the estimate and the
    truth, on the ideal path one table (the estimate is the truth)."""
    label = variant_label(variant)
    if variant[0] == "ideal":
        return [(f"{label} (the controller reads the exact state: estimate = truth)",
                 scenario_table(scenario, variant, runs, ch))]
    out = [(f"{label}, estimate (what the vehicle believed: the state the companion was sent)",
            scenario_table(scenario, variant, runs, ch))]
    if any(r.metrics_truth is not None for r in _in(runs, scenario, variant)):
        out.append((f"{label}, truth (the plant's true state at the same steps)",
                    scenario_table(scenario, variant, runs, ch, which="truth")))
    return out


def console_tables(runs: Sequence[Run], primary: dict[str, str]) -> str:
    """Every scenario's tables for every path and profile, in the paper's format plus our columns."""
    out = []
    for scenario in _scenarios(runs):
        ch = primary.get(scenario, "z")
        n = TABLE_NUMBER.get(scenario)
        title = f"Table {n}. " if n else ""
        for variant in _variants(runs, scenario):
            for caption, rows in _tables_of(scenario, variant, runs, ch):
                out.append(f"{title}{scenario}: {ch} channel, {caption}")
                out.append(format_text_table(rows))
                out.append("")
    return "\n".join(out)


def _scenarios(runs: Sequence[Run]) -> list[str]:
    names = {r.scenario for r in runs}
    known = [s for s in PAPER_SCENARIOS if s in names]
    return known + sorted(names - set(known))


def _order(have: set[Variant]) -> list[Variant]:
    return [v for v in VARIANT_ORDER if v in have] + sorted(have - set(VARIANT_ORDER), key=_variant_key)


def _variants(runs: Sequence[Run], scenario: str) -> list[Variant]:
    return _order({variant_of(r) for r in runs if r.scenario == scenario})


def _all_variants(runs: Sequence[Run]) -> list[Variant]:
    return _order({variant_of(r) for r in runs})


def _find(runs: Sequence[Run], scenario: str, variant: Variant, controller: str) -> Run | None:
    return next((r for r in runs if r.scenario == scenario and variant_of(r) == variant
                 and r.controller == controller), None)


def markdown_report(runs: Sequence[Run], primary: dict[str, str], figures: dict[tuple[str, str], str]) -> str:
    """report.md: per scenario, the paper's printed values beside ours and the claimed ratios."""
    lines = [
        "# The paper's experiments, re-measured",
        "",
        "Controllers: `itsmc3` is the corrected, non-singular 3-ITSMC; `itsmc3-paper` the law as",
        "printed in eqs (36)-(39); `smc` conventional SMC (15)-(21) with sign(); `smc-bl` SMC with a",
        "boundary layer; `pid` a PX4-style cascaded PID. The `ideal` path applies the controller's",
        "U1..U4 directly to the rigid body (the paper's own idealisation), and the controller reads",
        "the exact state; the `sitl` path flies through MAVLink, the emulated autopilot, its mixer",
        "and the rotors. On the sitl path the plant's `px4` profile streams the state as PX4 does",
        "(ATTITUDE at about 211 Hz with gaps when 250 Hz is asked, LOCAL_POSITION_NED at the",
        "estimator's cadence) and reports an estimate, not the truth; its `ideal` profile streams",
        "exactly at the asked rate with the truth as the estimate. Every sitl result comes twice:",
        "the metrics of the *estimate* (what the vehicle believed, the state the companion flew on)",
        "and of the *truth* (the plant's true state at the same steps, against the same reference).",
        "",
        "Energy is the integral of u^2 dt over the measured window (how the paper's \"Energy (J)\"",
        "reads; the unit is N^2 s for thrust and N^2 m^2 s for torque, not joules); TV is the",
        "total variation of u, the chattering index; rotor [J] is the mechanical energy the",
        "rotors delivered. SS_error is the signed mean error over the last 20 % of the window.",
        "Every integral goes by the sample times. steps: the control steps in the measured window;",
        "replaced: ticks of the mission on which the companion sent its safe command instead of the",
        "controller's (- where it did not say).",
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
        for variant in _variants(runs, scenario):
            for caption, rows in _tables_of(scenario, variant, runs, ch):
                lines.append(f"Ours, {caption}:")
                lines.append("")
                lines.append(format_markdown_table(rows))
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
            for variant in _variants(runs, scenario):
                for ctrl in ("itsmc3", "itsmc3-paper"):
                    ours, smc = _find(runs, scenario, variant, ctrl), _find(runs, scenario, variant, "smc")
                    if not (ours and smc):
                        continue
                    sources = [("estimate", ours.metrics_estimate, smc.metrics_estimate)]
                    if variant[0] == "sitl" and ours.metrics_truth is not None and smc.metrics_truth is not None:
                        sources.append(("truth", ours.metrics_truth, smc.metrics_truth))
                    for what, mo, ms in sources:
                        r = reduction_pct(mo[ch].rms, ms[ch].rms)
                        e = reduction_pct(mo[ch].energy, ms[ch].energy)
                        tag = "" if variant[0] == "ideal" else f" ({what})"
                        lines.append(f"| ours, `{ctrl}`, {variant_label(variant)}{tag} | {_fmt(r, 3)} | {_fmt(e, 3)} |")
            lines.append("")
        for variant in _variants(runs, scenario):
            fig = figures.get((scenario, variant[0]))
            if fig:
                lines.append(f"![{scenario}, {variant_label(variant)}]({fig})")
                lines.append("")
    return "\n".join(lines)


def write_figures(runs: Sequence[Run], primary: dict[str, str], out_dir: Path,
                  workers: int = 1) -> dict[tuple[str, str], str]:
    """One PNG per scenario and path like the paper's Figures 1-4: (a) tracking, (b) control effort.

    The tracking is that of the estimate (the state the controller was given); on the
    ideal path it is the exact state. ``workers`` (>= 1): figures drawn at once, each in a
    process of its own (matplotlib draws in one thread: 8 figures take about 3 s one after
    the other)."""
    plots: list[_Figure] = []
    for scenario in _scenarios(runs):
        seen: set[str] = set()
        for variant in _variants(runs, scenario):
            if variant[0] in seen:  # one figure per path (a second profile of it: tables only)
                continue
            seen.add(variant[0])
            plots.append(_Figure(scenario, variant, primary.get(scenario, "z"), _in(runs, scenario, variant), out_dir))
    if workers > 1 and len(plots) > 1:
        with ProcessPoolExecutor(max_workers=min(workers, len(plots)),
                                 mp_context=multiprocessing.get_context("fork")) as pool:
            names = list(pool.map(_draw, plots))
    else:
        names = [_draw(p) for p in plots]
    return {(p.scenario, p.variant[0]): name for p, name in zip(plots, names)}


@dataclass(frozen=True)
class _Figure:
    """What one figure of :func:`write_figures` shows, and where it goes."""

    scenario: str
    variant: Variant
    channel: str
    runs: Sequence[Run]
    out_dir: Path


def _draw(f: _Figure) -> str:
    """Draw and save one figure; its file name."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ch, path, sel = f.channel, f.variant[0], f.runs
    xu, uu = UNITS[ch]
    k = 0 if ch == "z" else 1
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
    what = "exact state" if path == "ideal" else "estimate"
    ax1.set_ylabel(f"{ch} [{xu}] ({what})")
    ax1.set_title(f"(a) {f.scenario}: tracking, {what} ({variant_label(f.variant)}, paper's wind)")
    ax1.legend(loc="best", fontsize=8)
    ax1.grid(alpha=0.3)
    ax2.set_ylabel(f"U{k + 1} [{uu}]")
    ax2.set_xlabel("time in the measured window [s]")
    ax2.set_title("(b) control effort")
    ax2.grid(alpha=0.3)
    fig.tight_layout()
    name = f"fig-{f.scenario}-{path}.png"
    fig.savefig(f.out_dir / name, dpi=110)
    plt.close(fig)
    return name
