"""Tables, figures and ``report.md`` of a reproduction, rebuilt from its files alone.

Everything here reads ``OUT/runs/*/seed*/{summary.json,metrics.csv}`` (or a run of several
seeds, ``OUT/runs/*/seeds*-*``: each seed's part of it), ``OUT/eval/**.json`` and
``OUT/bare_updates.json`` (see :mod:`eahrl.experiments.reproduce`; paths in
:mod:`eahrl.experiments.protocol`), so the tables of a reproduction
can be regenerated, and they are the same whichever backend trained the agents.

Across seeds each cell is the mean of the per-seed values with a 95% percentile-bootstrap
interval over seeds (:func:`eahrl.evaluation.bootstrap_ci95`, fixed resampling seed); with 3
seeds that interval is coarse, which the tables say by giving the number of seeds. The
planner has one value per environment; its interval is the bootstrap over its missions.
"""

from __future__ import annotations

import csv
import io as _io
import json
import math
import os
import platform
import sys
from pathlib import Path

import numpy as np

from eahrl import io
from eahrl.experiments.protocol import (
    ABLATIONS,
    BEYOND_PAPER_ENVS,
    EXTENSIONS,
    LAYOUTS,
    TEST_SEED,
    bare_updates_path,
    base_algo,
    data_protocol,
    eval_dir,
    label,
    paper_point,
    protocol_algos,
    seed_run,
)
from eahrl.experiments.update_bound import (
    format_update_bound,
    unit_updates,
    update_bound,
    update_seconds,
)

# as many colours as rows (the four, the ablations, the governor row): a wrap-around gave the
# governor row the proposed method's red; gray is the planner's
PALETTE = ("tab:red", "tab:blue", "tab:green", "tab:orange", "tab:purple", "tab:brown",
           "tab:pink", "tab:olive", "tab:cyan", "darkgoldenrod")


def color(algo: str) -> str:
    """One color per algorithm and ablation, in the protocol's order; the planner gray."""
    names = protocol_algos() + tuple(EXTENSIONS)
    return PALETTE[names.index(algo) % len(PALETTE)] if algo in names else "tab:gray"


# Paper Table 5 (percent), by algorithm: {metric: {episodes: value}}.
PAPER_TABLE5 = {
    "eahrl": {"success_rate": {2000: 62.5, 5000: 83.1, 10000: 92.4},
              "collision_rate": {2000: 22.8, 5000: 11.7, 10000: 5.2}},
    "hac": {"success_rate": {2000: 56.8, 5000: 72.3, 10000: 84.7},
            "collision_rate": {2000: 27.1, 5000: 15.4, 10000: 8.1}},
    "sac": {"success_rate": {2000: 40.1, 5000: 54.2, 10000: 62.2},
            "collision_rate": {2000: 31.4, 5000: 19.2, 10000: 13.5}},
    "sac_her": {"success_rate": {2000: 52.4, 5000: 68.4, 10000: 79.3},
                "collision_rate": {2000: 24.2, 5000: 17.4, 10000: 9.3}},
}
# Paper Table 6: success and collision rate (percent) and average reward, per environment.
PAPER_ENVS = ("E1", "E2", "E3", "E4")  # the columns of each PAPER_TABLE6 row
PAPER_TABLE6 = {
    "success_rate": {"eahrl": (90.1, 95.3, 93.6, 89.4), "sac": (59.2, 64.1, 61.7, 55.4),
                     "hac": (81.1, 85.5, 82.2, 76.6), "sac_her": (75.4, 82.2, 79.7, 71.2)},
    "collision_rate": {"eahrl": (8.1, 3.5, 3.8, 6.4), "sac": (24.6, 16.4, 17.2, 22.1),
                       "hac": (9.4, 5.2, 5.8, 8.2), "sac_her": (12.3, 5.6, 5.8, 6.1)},
    "avg_reward": {"eahrl": (26.7, 28.43, 46.48, 62.32), "sac": (15.90, 18.21, 30.78, 38.51),
                   "hac": (24.33, 25.61, 41.50, 56.62), "sac_her": (21.37, 23.25, 39.15, 54.14)},
}


def paper_table6(metric: str, algo: str, env: str) -> float | None:
    """The paper's Table 6 value of ``algo`` on ``env`` (None: the paper has none)."""
    row = PAPER_TABLE6.get(metric, {}).get(algo)
    return None if row is None or env not in PAPER_ENVS else row[PAPER_ENVS.index(env)]


def envs_span(envs) -> str:
    """How the text names a plan's test environments together: ``E1-E4``."""
    return envs[0] if len(envs) == 1 else f"{envs[0]}-{envs[-1]}"


TABLE5_METRICS = ("success_rate", "collision_rate")
TABLE6_METRICS = ("success_rate", "collision_rate", "depletion_rate", "avg_reward",
                  "energy_per_delivery_wh", "energy_vs_planner")
PERCENT = {"success_rate", "collision_rate", "depletion_rate"}
METRIC_LABELS = {"success_rate": "success (%)", "collision_rate": "collision (%)",
                 "depletion_rate": "depletion (%)", "avg_reward": "average reward",
                 "energy_per_delivery_wh": "energy per delivery (Wh)",
                 "energy_vs_planner": "energy / planner's"}


def _finite(values) -> list[float]:
    return [float(v) for v in values if v is not None and math.isfinite(float(v))]


def seed_stats(values) -> dict:
    """Mean and 95% bootstrap interval over seeds of the finite values (NaN when none)."""
    from eahrl.evaluation import bootstrap_ci95

    finite = _finite(values)
    if not finite:
        return {"mean": float("nan"), "ci_low": float("nan"), "ci_high": float("nan"),
                "n": 0}
    low, high = bootstrap_ci95(np.asarray(finite))
    return {"mean": float(np.mean(finite)), "ci_low": low, "ci_high": high, "n": len(finite)}


def _fmt(value: float, percent: bool) -> str:
    if value is None or not math.isfinite(value):
        return "n/a"
    return f"{100 * value:.1f}" if percent else f"{value:.3g}"


def _cell(stats: dict, percent: bool) -> str:
    if not stats["n"]:
        return "n/a"
    text = _fmt(stats["mean"], percent)
    if stats["ci_high"] != stats["ci_low"] or stats["n"] > 1:
        text += f" [{_fmt(stats['ci_low'], percent)}, {_fmt(stats['ci_high'], percent)}]"
    return text


def _csv_number(value) -> str:
    return "nan" if value is None or not math.isfinite(value) else f"{value:.6g}"


def _write_csv(path: Path, rows: list[dict]) -> None:
    buffer = _io.StringIO()
    writer = csv.DictWriter(buffer, fieldnames=list(rows[0]), lineterminator="\n")
    writer.writeheader()
    writer.writerows(rows)
    io.write_text(path, buffer.getvalue())


def _md_table(header: list[str], rows: list[list[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join(" --- " for _ in header) + "|"]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(lines) + "\n"


# --- reading a reproduction ------------------------------------------------------------------


def load_runs(out: Path, plan) -> dict:
    """{algo: {seed: {"summary": dict, "metrics": [rows]}}} of the finished runs."""

    runs = {}
    for algo in plan.algos:
        for seed in plan.seeds:
            directory, _ = seed_run(out, algo, seed)
            summary_path = directory / "summary.json"
            if not summary_path.exists():
                raise ValueError(f"{directory}: no summary.json (the run did not finish)")
            with (directory / "metrics.csv").open() as f:
                rows = [r for r in csv.DictReader(f) if r.get("seed") in (None, str(seed))]
            summary = json.loads(summary_path.read_text())
            # a run of several seeds: this seed's part, as a run of it alone writes it
            summary = dict(summary, seeds=[seed],
                           per_seed={str(seed): summary["per_seed"][str(seed)]})
            runs.setdefault(algo, {})[seed] = {"summary": summary, "metrics": rows}
    return runs


def load_evals(out: Path, plan) -> dict:
    """{algo: {seed or None: {env: result}}}, the planner under seed None."""

    evals = {}
    for algo, seeds in [(a, plan.seeds) for a in plan.algos] + [("planner", (None,))]:
        for seed in seeds:
            for env in plan.eval_envs:
                path = eval_dir(out, algo, seed) / f"{env}.json"
                if not path.exists() and env in BEYOND_PAPER_ENVS:
                    continue  # evaluations older than the preset have none: its table says so
                if not path.exists():
                    raise ValueError(f"{path}: missing (the evaluation did not finish)")
                evals.setdefault(algo, {}).setdefault(seed, {})[env] = json.loads(
                    path.read_text())
    return evals


# --- Table 5 ---------------------------------------------------------------------------------


def evaluation_points(summary: dict) -> dict[int, dict]:
    """{episodes: metrics} of one seed: the evaluations during training and the final one."""
    (per_seed,) = summary["per_seed"].values()
    points = {e["at_episodes"]: e["metrics"] for e in per_seed["evaluations"]}
    points[summary["episodes"]] = per_seed["final"]
    return points


def algo_points(plan, algo: str) -> list[int]:
    """The episode counts at which ``algo`` was evaluated (its budget may differ per algo)."""
    settings = plan.budget.settings(algo)
    return list(settings["eval_at"]) + [settings["episodes"]]


def table5(out: Path, plan, runs: dict) -> dict:

    rows, md_rows = [], []
    default = list(plan.budget.eval_at) + [plan.budget.episodes]
    for metric in TABLE5_METRICS:
        for k, _ in enumerate(default):
            paper_at = None
            md = []
            for algo in plan.algos:
                points = algo_points(plan, algo)
                point = points[min(k, len(points) - 1)]
                paper_at = paper_point(point, points[-1])
                values = [evaluation_points(runs[algo][s]["summary"]).get(point, {}).get(metric)
                          for s in plan.seeds]
                st = seed_stats(values)
                paper = PAPER_TABLE5.get(algo, {}).get(metric, {}).get(paper_at)
                rows.append({"metric": metric, "episodes": point, "paper_episodes": paper_at,
                             "algo": algo, "mean": _csv_number(st["mean"]),
                             "ci95_low": _csv_number(st["ci_low"]),
                             "ci95_high": _csv_number(st["ci_high"]), "n_seeds": st["n"],
                             "paper": "n/a" if paper is None else f"{paper:g}"})
                at = "" if point == default[k] else f" (at {point})"
                md += [_cell(st, True) + at, "n/a" if paper is None else f"{paper:g}"]
            md_rows.append([f"{METRIC_LABELS[metric]} after {default[k]} episodes",
                            str(paper_at), *md])
    header = ["metric (train scenario)", "paper's column"]
    for algo in plan.algos:
        header += [f"{label(algo)} (ours)", "paper"]
    _write_csv(out / "table5.csv", rows)
    text = (f"# Table 5: success and collision rate during training\n\n"
            f"{plan.budget.train_eval_missions} seeded missions of the `train` scenario per "
            f"evaluation; mean over {len(plan.seeds)} seeds with a 95% bootstrap interval over "
            f"seeds, in percent. The paper's column is the one at the same fraction of its "
            f"10,000-episode run; an algorithm trained for another number of episodes says "
            f"where it was evaluated.\n\n" + _md_table(header, md_rows))
    io.write_text(out / "table5.md", text)
    return {"csv": rows, "md": text}


# --- Table 6 ---------------------------------------------------------------------------------


def _per_seed_values(evals: dict, algo: str, env: str, metric: str, planner_energy: float):
    values = []
    for result in evals[algo].values():
        r = result[env]
        if metric == "energy_vs_planner":
            e = r.get("energy_per_delivery_wh")
            values.append(e / planner_energy if e is not None and planner_energy else None)
        else:
            values.append(r.get(metric))
    return values


def table6(out: Path, plan, evals: dict) -> dict:

    algos = list(plan.algos) + ["planner"]
    rows, md_rows = [], []
    for metric in TABLE6_METRICS:
        for env in plan.test_envs:
            planner = evals["planner"][None][env]
            planner_energy = planner.get("energy_per_delivery_wh")
            md = [METRIC_LABELS[metric], env]
            for algo in algos:
                if algo == "planner":
                    value = 1.0 if metric == "energy_vs_planner" else planner.get(metric)
                    ci = planner.get("ci95", {}).get(metric, [value, value])
                    st = {"mean": value if value is not None else float("nan"),
                          "ci_low": ci[0], "ci_high": ci[1], "n": 0 if value is None else 1}
                else:
                    st = seed_stats(_per_seed_values(evals, algo, env, metric, planner_energy))
                paper = paper_table6(metric, algo, env)
                rows.append({"metric": metric, "env": env, "algo": algo,
                             "mean": _csv_number(st["mean"]),
                             "ci95_low": _csv_number(st["ci_low"]),
                             "ci95_high": _csv_number(st["ci_high"]), "n_seeds": st["n"],
                             "paper": "n/a" if paper is None else f"{paper:g}"})
                md += [_cell(st, metric in PERCENT)]
                if algo != "planner":
                    md += ["n/a" if paper is None else f"{paper:g}"]
            md_rows.append(md)
    header = ["metric", "env"]
    for algo in algos:
        header += [f"{label(algo)} (ours)"] + (["paper"] if algo != "planner" else [])
    _write_csv(out / "table6.csv", rows)
    missions = plan.budget.test_missions
    text = (f"# Table 6: the test environments\n\n"
            f"{missions} seeded missions per environment (seeds {0}..{missions - 1}, the same "
            f"for every agent and the planner); agents: mean over {len(plan.seeds)} seeds with "
            f"a 95% bootstrap interval over seeds; planner: its value with the bootstrap "
            f"interval over missions. Rates in percent. `n/a`: the paper gives no such number, "
            f"or the agent delivered nothing (no energy per delivery). The paper reports no "
            f"depletion or energy columns, and its average reward uses its own reward scale.\n\n"
            + _md_table(header, md_rows))
    io.write_text(out / "table6.md", text)
    return {"csv": rows, "md": text}


# --- the ablations ---------------------------------------------------------------------------

ABLATION_METRICS = ("success_rate", "collision_rate", "depletion_rate", "energy_vs_planner")


def ablation_table(out: Path, plan, evals: dict) -> str | None:
    """What each part of the proposed method buys: per ablation row, success,
    collisions, depletions and energy against the planner on each test environment of the plan
    (mean over seeds), their mean over them, and that mean's difference from the full
    method's. None when the plan has no ablation rows or no full ``eahrl`` row to compare them
    with."""
    rows_in = [a for a in plan.algos if a in ABLATIONS]
    if not rows_in or "eahrl" not in plan.algos:
        return None
    envs, span = plan.test_envs, envs_span(plan.test_envs)
    csv_rows, sections = [], []
    for metric in ABLATION_METRICS:
        means = {}
        for algo in ["eahrl", *rows_in]:
            means[algo] = []
            for env in envs:
                planner_energy = evals["planner"][None][env].get("energy_per_delivery_wh")
                st = seed_stats(_per_seed_values(evals, algo, env, metric, planner_energy))
                means[algo].append(st["mean"])
                csv_rows.append({"metric": metric, "env": env, "algo": algo,
                                 "mean": _csv_number(st["mean"]),
                                 "ci95_low": _csv_number(st["ci_low"]),
                                 "ci95_high": _csv_number(st["ci_high"]), "n_seeds": st["n"]})
        full = float(np.mean(means["eahrl"]))
        md_rows = []
        for algo, values in means.items():
            mean = float(np.mean(values))
            delta = "" if algo == "eahrl" else (
                "n/a" if not math.isfinite(mean - full) else
                f"{'+' if mean >= full else '-'}{_fmt(abs(mean - full), metric in PERCENT)}")
            md_rows.append([label(algo), *(_fmt(v, metric in PERCENT) for v in values),
                            _fmt(mean, metric in PERCENT), delta])
        sections.append(f"### {METRIC_LABELS[metric]}\n\n" + _md_table(
            ["row", *envs, f"mean {span}", "against the full method"], md_rows))
    _write_csv(out / "ablations.csv", csv_rows)
    changes = "\n".join(f"- {label(a)}: `{' '.join('--set ' + s for s in ABLATIONS[a].sets)}`"
                        for a in rows_in)
    text = (f"# Ablations: what each part of the proposed method buys\n\n"
            f"Each row is the proposed method (`eahrl`, trained as in Table 5) with one change, "
            f"evaluated on {plan.budget.test_missions} seeded missions of each of {span}; mean "
            f"over {len(plan.seeds)} seeds (per-seed intervals are in ablations.csv). Rates in "
            f"percent; energy over the planner's on the same missions. The last column is the "
            f"row's mean over {span} minus the full method's.\n\n{changes}\n\n"
            + "\n".join(sections))
    io.write_text(out / "ablations.md", text)
    return text


# --- missions that need a recharge ----------------------------------------------------------

RECHARGE_METRICS = ("success_rate", "collision_rate", "depletion_rate", "recharge_count",
                    "energy_vs_planner")


def beyond_paper_table(plan, evals: dict) -> str:
    """The ``recharge`` and ``family`` columns: success, crashes, depletions, recharges per
    mission and energy against the planner, per algorithm (mean over seeds), planner last."""
    header = ["env", "algorithm", "success %", "collisions %", "depletions %",
              "recharges / mission", "energy / planner's"]
    rows, missing = [], []
    for env in BEYOND_PAPER_ENVS:
        planner = evals["planner"][None].get(env)
        flown = all(env in result for algo in plan.algos for result in evals[algo].values())
        if planner is None or not flown:
            missing.append(env)
            continue
        planner_energy = planner.get("energy_per_delivery_wh")
        for algo in list(plan.algos) + ["planner"]:
            cells = [env, label(algo)]
            for metric in RECHARGE_METRICS:
                if algo == "planner":
                    value = 1.0 if metric == "energy_vs_planner" else planner.get(metric)
                    st = {"mean": value, "ci_low": value, "ci_high": value, "n": 1}
                else:
                    values = [v for v in _per_seed_values(evals, algo, env, metric,
                                                          planner_energy)
                              if v is not None]
                    st = seed_stats(values)
                cells.append(_cell(st, metric in PERCENT))
            rows.append(cells)
    note = "".join(f"\n`{env}`: not evaluated, these evaluations predate it; a fresh "
                   f"`eahrl reproduce` run flies it.\n" for env in missing)
    return (_md_table(header, rows) if rows else "") + note


# --- why the missions ended ------------------------------------------------------------------


def end_cause_shares(plan, evals: dict) -> tuple[dict, list[str]]:
    """({env: {algo: {cause: mean share over seeds, "_seeds": n, "_obstacle_speed": m/s}
    or None}}, notes): the planner last; evaluations without end causes (written before
    they were recorded) are left out, each named in a note."""
    from eahrl.evaluation import END_CAUSES

    shares, notes = {}, []
    for env in plan.test_envs:
        shares[env] = {}
        for algo in list(plan.algos) + ["planner"]:
            kept = []
            for seed, result in evals[algo].items():
                r = result[env]
                if isinstance(r.get("end_causes"), dict):
                    kept.append(r)
                else:
                    where = algo if seed is None else f"{algo}/seed{seed}"
                    notes.append(f"eval/{where}/{env}.json has no end causes (written before "
                                 f"they were recorded): left out")
            if not kept:
                shares[env][algo] = None
                continue
            cell = {c: float(np.mean([r["end_causes"].get(c) or 0.0 for r in kept]))
                    for c in END_CAUSES}
            speeds = _finite(r.get("end_speed_mps", {}).get("obstacle") for r in kept)
            cell.update(_seeds=len(kept),
                        _obstacle_speed=float(np.mean(speeds)) if speeds else float("nan"))
            shares[env][algo] = cell
    return shares, notes


def end_cause_table(shares: dict, notes: list[str]) -> str:
    """The Markdown table of :func:`end_cause_shares` (percent of missions)."""
    from eahrl.evaluation import END_CAUSES

    rows = []
    for env, by_algo in shares.items():
        for algo, cell in by_algo.items():
            if cell is None:
                rows.append([env, label(algo)] + ["n/a"] * (len(END_CAUSES) + 2))
                continue
            rows.append([env, label(algo)] + [_fmt(cell[c], True) for c in END_CAUSES]
                        + [_fmt(cell["_obstacle_speed"], False), str(cell["_seeds"])])
    header = ["env", "algorithm"] + [f"{c} (%)" for c in END_CAUSES] + [
        "obstacle impact speed (m/s)", "evaluations"]
    text = ("Why each test mission ended (exactly one cause per mission: success, obstacle "
            "hit, area left, battery depleted, step limit reached; collision = obstacle + "
            "boundary), in percent of missions, mean over the seeds' evaluations (the planner: "
            "its one evaluation); the impact speed is the mean speed flown on the step that "
            "hit an obstacle (`n/a`: none did). Missions per leg and per cause are in each "
            "`eval/**/<env>.json` (`failures_by_leg`, `missions`).\n\n"
            + _md_table(header, rows))
    if notes:
        text += "\n" + "\n".join(f"Note: {n}." for n in notes) + "\n"
    return text


def failure_causes_figure(out: Path, shares: dict) -> str:
    """``failure_causes.png``: per test environment a stacked bar of the end causes per
    algorithm and the planner (mean over seeds)."""
    from eahrl.viz.failure_causes import failure_causes_figure as figure

    labels = {algo: label(algo) for by_algo in shares.values() for algo in by_algo}
    fig = figure(shares, labels=labels,
                 title="why the test missions ended (mean over seeds; n/a: not recorded)")
    return _save(fig, out / "failure_causes.png")


# --- figures ---------------------------------------------------------------------------------


def _curve(rows: list[dict], column: str) -> tuple[np.ndarray, np.ndarray]:
    x, y = [], []
    for r in rows:
        value = r.get(column)
        if value in (None, "", "nan") or int(float(r["charts/episodes_in_chunk"] or 0)) == 0:
            continue
        x.append(float(r["episodes"]))
        y.append(float(value))
    return np.asarray(x), np.asarray(y)


def _band(ax, plan, runs: dict, column: str) -> None:
    """Mean over seeds (on a common episode grid) with a min-max band."""
    for algo in plan.algos:
        curves = [_curve(runs[algo][s]["metrics"], column) for s in plan.seeds]
        curves = [c for c in curves if len(c[0])]
        if not curves:
            continue
        grid = np.linspace(0, max(c[0].max() for c in curves), 100)
        ys = np.stack([np.interp(grid, x, y) for x, y in curves])
        shade = color(algo)
        ax.plot(grid, ys.mean(0), color=shade, label=label(algo))
        ax.fill_between(grid, ys.min(0), ys.max(0), color=shade, alpha=0.2)
    ax.set_xlabel("training episodes")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)


def _save(fig, path: Path) -> str:
    from eahrl.viz.mission_plot import save_figure

    save_figure(fig, path)
    return path.name


def training_figures(out: Path, plan, runs: dict) -> list[str]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    written = []
    for name, column, ylabel in (
            ("fig5_reward.png", "charts/episodic_return", "average episode reward"),
            ("fig6_success.png", "charts/success_rate", "success rate (training episodes)")):
        fig, ax = plt.subplots(figsize=(7, 4.2))
        _band(ax, plan, runs, column)
        ax.set_ylabel(ylabel)
        ax.set_title(f"{ylabel} over training, band: min-max over {len(plan.seeds)} seeds",
                     fontsize=10)
        written.append(_save(fig, out / name))
    # Energy per delivery is measured on the evaluation missions (metrics.csv has no energy),
    # so Fig. 7 has one point per evaluation.
    fig, ax = plt.subplots(figsize=(7, 4.2))
    for algo in plan.algos:
        points = algo_points(plan, algo)
        stats = [seed_stats([evaluation_points(runs[algo][s]["summary"]).get(p, {})
                             .get("energy_per_delivery_wh") for s in plan.seeds])
                 for p in points]
        mean = np.array([s["mean"] for s in stats])
        ax.errorbar(points, mean, yerr=[mean - [s["ci_low"] for s in stats],
                                        np.array([s["ci_high"] for s in stats]) - mean],
                    marker="o", capsize=3, color=color(algo), label=label(algo))
    ax.set_xlabel("training episodes")
    ax.set_ylabel("energy per delivery (Wh), train scenario")
    ax.set_title("energy efficiency over training (evaluation missions; missing: no delivery)",
                 fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    written.append(_save(fig, out / "fig7_energy.png"))
    return written


def energy_figure(out: Path, plan, evals: dict) -> str:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(8.4, 4.2), layout="constrained")
    width = 0.8 / len(plan.algos)
    for k, algo in enumerate(plan.algos):
        means, lows, highs = [], [], []
        for env in plan.test_envs:
            planner = evals["planner"][None][env].get("energy_per_delivery_wh")
            st = seed_stats(_per_seed_values(evals, algo, env, "energy_vs_planner", planner))
            means.append(st["mean"])
            lows.append(st["mean"] - st["ci_low"])
            highs.append(st["ci_high"] - st["mean"])
        x = np.arange(len(plan.test_envs)) + (k - (len(plan.algos) - 1) / 2) * width
        ax.bar(x, np.nan_to_num(means), width, yerr=[np.nan_to_num(lows), np.nan_to_num(highs)],
               color=color(algo), label=label(algo), capsize=2)
        for xi, m in zip(x, means, strict=True):
            if not math.isfinite(m):
                ax.text(xi, 0.02, "n/a", ha="center", fontsize=7, rotation=90)
    ax.axhline(1.0, color="k", lw=1, ls="--", label="planner")
    ax.axhline(1.25, color="k", lw=0.8, ls=":", label="1.25 × planner")
    ax.set_xticks(np.arange(len(plan.test_envs)), plan.test_envs)
    ax.set_ylabel("energy per delivery / planner's")
    ax.set_title("energy of each algorithm relative to the planner", fontsize=10)
    # outside the axes, on the right: a legend inside would hide some of the bars
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1), frameon=False)
    ax.grid(alpha=0.3, axis="y")
    return _save(fig, out / "energy_vs_planner.png")


FIRST_MISSION_FIGURE = 8  # the paper's Fig. 8 is E1's mission, Fig. 11 E4's


def mission_figures(out: Path, plan, log) -> list[str]:
    """Figs. 8-11 (8 onwards, one per test environment of the plan): one mission (seed
    TEST_SEED) of each test environment flown by the proposed agent of the first seed. Kept
    when present: flying needs a compilation."""
    from eahrl.agents.loading import load_run_policy
    from eahrl.viz.flight import fly_and_draw

    algo = plan.algos[0]  # the proposed method, first in the registry
    written, policy = [], None
    for number, env in enumerate(plan.test_envs, start=FIRST_MISSION_FIGURE):
        name = f"fig{number}_mission_{env}.png"
        path, meta = out / name, out / f"fig{number}_mission_{env}.json"
        if not (path.exists() and meta.exists()):
            if policy is None:
                policy, _ = load_run_policy(*seed_run(out, algo, plan.seeds[0]))
            result = fly_and_draw(env, TEST_SEED, algo, path, policy=policy)
            io.write_json(meta, io.json_safe(result))
            log(f"  {name}: {result['outcome']}")
        written.append(name)
    return written


# --- report ----------------------------------------------------------------------------------


def versions() -> dict:
    from importlib.metadata import PackageNotFoundError, version

    out = {"python": sys.version.split()[0]}
    for name in ("eahrl", "jax", "jaxlib", "flax", "optax", "orbax-checkpoint", "numpy",
                 "scipy", "matplotlib", "ray"):
        try:
            out[name] = version(name)
        except PackageNotFoundError:
            continue
    return out


def machine() -> dict:
    import jax

    return {"platform": platform.platform(), "processor": platform.processor() or
            platform.machine(), "cpu_count": os.cpu_count(),
            "jax_devices": [str(d) for d in jax.devices()],
            "load_average": list(os.getloadavg()) if hasattr(os, "getloadavg") else None}


def _unit_walls(out: Path, plan) -> dict:

    walls = {}
    for algo in plan.algos:
        for seed in plan.seeds:
            directory, _ = seed_run(out, algo, seed)
            timing = directory / "timing.json"
            if timing.exists():  # a run of several seeds once
                walls[f"{algo}/{directory.name}"] = json.loads(timing.read_text())["wall_s"]
    return walls


def update_bound_text(out: Path, plan, runs: dict, wall_s: float, all_trained: bool,
                      cores: int) -> str:
    """The reproduction's update-bound limit (:mod:`eahrl.experiments.update_bound`): every
    run's updates (its steps after the warm-up, at its algorithm's rates) at the bare rates of
    ``OUT/bare_updates.json``, over ``cores``, and this invocation's wall time against it."""
    path = bare_updates_path(out)
    if not path.is_file():
        return ("Update-bound limit: not measured (budget "
                f"`{plan.budget_name}` times no bare updates).")
    bare = json.loads(path.read_text())
    protocol = {r["algo"]: r for r in data_protocol(plan.budget, plan.algos)}
    total = 0.0
    for algo in plan.algos:
        row = protocol[algo]
        for seed in plan.seeds:
            steps = runs[algo][seed]["summary"]["per_seed"][str(seed)]["steps"]
            updates = unit_updates(steps, row["warmup_env_steps"], row["updates_per_env_step"])
            seconds = update_seconds(updates, bare["rates"].get(base_algo(algo)))
            if seconds is None:
                return f"Update-bound limit: {path.name} holds no rates of {base_algo(algo)}."
            total += seconds
    figures = update_bound(total, cores, wall_s)
    load = bare.get("load_average_start_end")
    text = (format_update_bound(figures, cores, "wall time of this invocation", "measured")
            + f" (bare rates: {bare['updates']} updates per level on "
              f"{bare['cpu_threads']} core(s) of the {bare['backend']} backend"
            + (f", load {load[0]:.2f} -> {load[1]:.2f}" if load else "") + ").")
    if not all_trained:
        text += (" Some trainings were kept from an earlier invocation: this wall time "
                 "holds only part of the work, so the ratio is not the reproduction's.")
    return text[0].upper() + text[1:]


def data_protocol_table(budget, algos) -> str:
    """The data every algorithm trains on (:func:`eahrl.experiments.protocol.data_protocol`)."""
    rows = []
    for r in data_protocol(budget, algos):
        updates = ", ".join(f"{level} {rate:.4g}" for level, rate in
                            r["updates_per_env_step"].items())
        rows.append([label(r["algo"]), f"{r['episodes']:,}", str(r["n_envs"]), updates,
                     f"{r['warmup_env_steps']:,}"])
    return _md_table(["algorithm", "episodes", "environments per seed",
                      "updates per environment step", "random warm-up (environment steps)"],
                     rows)


def write_all(out: Path, plan, units: list[dict], command: str | None, backend: str,
              jobs: int, wall_s: float, log, device: str | None = None) -> list[str]:
    from dataclasses import asdict

    runs, evals = load_runs(out, plan), load_evals(out, plan)
    t5, t6 = table5(out, plan, runs), table6(out, plan, evals)
    shares, end_notes = end_cause_shares(plan, evals)
    for note in end_notes:
        log(f"  {note}")
    figures = training_figures(out, plan, runs) + [energy_figure(out, plan, evals),
                                                   failure_causes_figure(out, shares)]
    missions = mission_figures(out, plan, log)
    ablations = ablation_table(out, plan, evals)
    walls = _unit_walls(out, plan)
    done = {u["status"] for u in units}
    trainings = [u for u in units if u["unit"].startswith("train ")]
    all_trained = bool(trainings) and all(u["status"] == "trained" for u in trainings)
    from eahrl.rl.cpu_threads import available_cores

    # separate processes share the machine's cores; one program runs on one device
    cores = 1 if plan.layout == "one_program" else len(available_cores())
    bound = update_bound_text(out, plan, runs, wall_s, all_trained, cores)
    budget = asdict(plan.budget)
    budget_rows = [[k, str(v)] for k, v in budget.items()]
    command = command or (f"eahrl reproduce --budget {plan.budget_name} --out {out} "
                          f"--seeds {len(plan.seeds)}")
    lines = [
        "# Reproduction report", "",
        f"Command: `{command}`", "",
        f"Budget `{plan.budget_name}`; algorithms: {', '.join(plan.algos)}; seeds: "
        f"{', '.join(map(str, plan.seeds))}; test environments: {', '.join(plan.test_envs)}; "
        f"backend `{backend}`, {jobs} job(s).", "",
        f"Layout: {LAYOUTS[plan.layout]}"
        + (f" (JAX backend `{device}`)." if device else "."), "",
        f"Wall time of this invocation: {wall_s:.0f} s (units this time: "
        f"{', '.join(sorted(done))}). Training wall time per run, as recorded by the last "
        f"process that ran it (s): "
        + ", ".join(f"{k} {v:.0f}" for k, v in walls.items()) + ".", "",
        bound, "",
        "Each run is an ordinary `eahrl train` run directory; the first one is, e.g.:", "",
        "    " + " ".join(plan.train_command(plan.algos[0], plan.seeds[0], out)), "",
        "## Budget", "", _md_table(["setting", "value"], budget_rows),
        "## Data protocol", "", data_protocol_table(plan.budget, plan.algos),
        "## Table 5 (training)", "", t5["md"].split("\n", 2)[2],
        "## Table 6 (test environments)", "", t6["md"].split("\n", 2)[2],
        "## Beyond the paper's tests: recharges, the family of missions, wind", "",
        f"{plan.budget.test_missions} seeded missions of the `recharge` preset (5 x 75 g, "
        f"half charge), of the `family` of missions (10-64 obstacles of 5-8 m, 1-8 "
        f"survivors of 25-75 g, 40-100 % charge, `eahrl evaluate --family family`), and of "
        f"E3's missions in wind (`windy`: 4-8 m/s with 1.5 m/s gusts; `gale`: 8-12 m/s with "
        f"2 m/s gusts, 16 Wh); none is in the paper.", "",
        beyond_paper_table(plan, evals),
    ] + ([] if ablations is None else ["## Ablations", "", ablations.split("\n", 2)[2]]) + [
        "## Why the missions ended (test environments)", "",
        end_cause_table(shares, end_notes),
        "## Figures", "",
        "- Fig. 5, average reward over training: ![](fig5_reward.png)",
        "- Fig. 6, success rate over training: ![](fig6_success.png)",
        "- Fig. 7, energy per delivery over training: ![](fig7_energy.png)",
        "- Energy relative to the planner: ![](energy_vs_planner.png)",
        "- Why the test missions ended, per environment and algorithm: "
        "![](failure_causes.png)",
    ] + [f"- Fig. {number}, a mission of {env} flown by the proposed agent (seed "
         f"{plan.seeds[0]}): ![]({m})" for number, (env, m) in enumerate(
             zip(plan.test_envs, missions, strict=True), start=FIRST_MISSION_FIGURE)] + [
        "", "## Software and machine", "",
        _md_table(["package", "version"], [[k, v] for k, v in versions().items()]),
        _md_table(["machine", "value"], [[k, str(v)] for k, v in machine().items()]),
    ]
    io.write_text(out / "report.md", "\n".join(lines) + "\n")
    return ["table5.md", "table5.csv", "table6.md", "table6.csv", *figures, *missions,
            *([] if ablations is None else ["ablations.md", "ablations.csv"]), "report.md"]
