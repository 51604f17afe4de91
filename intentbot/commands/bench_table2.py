"""``intentbot bench table2`` and ``intentbot bench scenario``: the paper's Table 2, measured.

Both run demonstrations (:func:`intentbot.experiments.scenario.run_trial`) on both cores, each trial
watched by the observer through its camera, with the PROPOSED method ("value") and the section
4.3 BASELINE ("transition") on the same tracks, and write into ``--out``:

- ``results.json``: per scenario and method the successes, rate, Wilson 95 % interval, median
  time to the first correct inference (s, over the trials that ever named the truth; null if
  none did) and stability (mean over trials of the fraction of the second half naming the truth);
- ``table2.md``: the paper's table with our figures beside its own;
- ``<scenario>.png``: V_i(t) and g_i(t) of one trial (like Figs. 16, 18, 19 (b) and (c)).
"""
from __future__ import annotations

import json
import logging
import math
import statistics
import sys
from pathlib import Path

log = logging.getLogger(__name__)


def wilson(successes: int, n: int, z: float = 1.959964) -> tuple[float, float]:
    """The Wilson score interval (95 % by default) of a binomial rate."""
    if n <= 0:
        return (0.0, 1.0)
    p = successes / n
    d = 1 + z * z / n
    c = (p + z * z / (2 * n)) / d
    h = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / d
    return (max(0.0, c - h), min(1.0, c + h))


def summarise(name: str, truth: str, trials: list, phased: bool = False) -> dict:
    """The results.json entry of one scenario from its TrialResults: every performer of every
    trial counts once in ``successes`` and ``trials``; with ``phased`` the methods also get
    ``median_switch_latency_s`` (over the performers whose last phase's truth was ever named)."""
    perf = [p for t in trials for p in (t.performers or [t])]
    methods = {}
    for m in ("value", "transition"):
        rs = [p.methods[m] for p in perf]
        k = sum(r.success for r in rs)
        ttc = [r.time_to_correct_s for r in rs if r.time_to_correct_s is not None]
        tfm = [r.time_from_move_s for r in rs if r.time_from_move_s is not None]
        lo, hi = wilson(k, len(rs))
        methods[m] = {"successes": k, "rate": round(k / len(rs), 4) if rs else 0.0, "ci95": [round(lo, 4), round(hi, 4)],
                      "median_time_to_correct_s": round(statistics.median(ttc), 3) if ttc else None,
                      "median_time_from_move_s": round(statistics.median(tfm), 3) if tfm else None,
                      "stability": round(statistics.fmean(r.stability for r in rs), 4) if rs else 0.0}
        if phased:
            sl = [r.switch_latency_s for r in rs if r.switch_latency_s is not None]
            methods[m]["median_switch_latency_s"] = round(statistics.median(sl), 3) if sl else None
    done = sum(p.task_done for p in perf)
    return {"name": name, "truth": truth, "trials": len(perf), "methods": methods, "task_completed": done,
            "observer": observer_clearance(trials)}


def observer_clearance(trials: list) -> dict:
    """How near the watching observer came to the other bodies over ``trials`` (TrialResults):
    ``trials`` (those measured), ``contacts`` (trials in which it touched one: gap at or below
    :data:`intentbot.experiments.scenario.CONTACT_M`), ``contacts_observer_moving`` (those in
    which the observer was moving toward the body at a contact; in the others a body came to an
    observer that stood or moved away), ``min_gap_m`` (the smallest gap, m, surface to surface)
    and ``median_min_gap_m`` (the median of each trial's smallest gap)."""
    from intentbot.experiments.scenario import CONTACT_M

    gaps = [t.observer_gap_m for t in trials if t.observer_gap_m is not None]
    moving = sum(any(c["observer_moving_toward"] for c in getattr(t, "observer_touches", ())) for t in trials)
    return {"trials": len(gaps), "contacts": sum(g <= CONTACT_M for g in gaps), "contacts_observer_moving": moving,
            "min_gap_m": round(min(gaps), 4) if gaps else None,
            "median_min_gap_m": round(statistics.median(gaps), 4) if gaps else None}


def contacts_line(doc: dict, what: str = "trials") -> str:
    """One line of a results document (``doc["scenarios"]``, each with :func:`observer_clearance`'s
    ``observer``): in how many trials the watching observer touched another body."""
    ob = [s["observer"] for s in doc["scenarios"] if s.get("observer")]
    gaps = [o["min_gap_m"] for o in ob if o["min_gap_m"] is not None]
    moving = sum(o.get("contacts_observer_moving", 0) for o in ob)
    return (f"the observer touched another body in {sum(o['contacts'] for o in ob)} of "
            f"{sum(o['trials'] for o in ob)} {what}, moving toward it in {moving} (smallest gap "
            f"{min(gaps) if gaps else '-'} m, surface to surface)")


def scenario_truth(sc) -> str:
    """The truth label of a scenario in results.json: its truth, or the performers' joined by "+"."""
    return "+".join(p.truth for p in sc.performers)


_MODULES = None


def _trial_job(job):
    """Worker: one trial (the artifact is loaded once per process)."""
    global _MODULES
    from inference.artifact import load_artifact
    from intentbot.experiments.scenario import load_scenario, run_trial

    path, label, seed, camera, noise_scale, drop_rate, record, artifact = job
    if _MODULES is None:
        _MODULES = load_artifact(artifact or None)
    sc = load_scenario(path)
    res = run_trial(sc, seed, camera=camera, modules=_MODULES, record=record, noise_scale=noise_scale, drop_rate=drop_rate)
    return label, res


def run_jobs(jobs: list, workers: int = 2, progress: bool = True, desc: str = "trials"):
    """Run trial jobs (tuples for :func:`_trial_job`) on ``workers`` processes with a progress
    bar; yields (label, TrialResult) as they finish (any order)."""
    import multiprocessing as mp

    from tqdm import tqdm

    bar = tqdm(total=len(jobs), unit="trial", desc=desc, disable=not progress, file=sys.stderr)
    try:
        if workers <= 1:
            for j in jobs:
                yield _trial_job(j)
                bar.update(1)
        else:
            with mp.get_context("spawn").Pool(workers) as pool:
                for out in pool.imap_unordered(_trial_job, jobs):
                    yield out
                    bar.update(1)
    finally:
        bar.close()


def artifact_record(artifact: str = "") -> dict:
    """What results.json says about the learned modules the figures were measured with."""
    from inference.artifact import load_artifact

    art = load_artifact(artifact or None)
    return {"source": str(art.source), "created": art.meta.get("created"),
            "code_version": art.meta.get("code_version"), "seed": art.meta.get("seed")}


def run_experiment(rows: list[tuple[str, str]], trials: int, seed: int, out: Path, camera: str = "geometric",
                   noise_scale: float = 1.0, drop_rate: float | None = None, workers: int = 2, artifact: str = "",
                   progress: bool = True, bar: str = "trials") -> dict:
    """Run ``trials`` trials of every (label, scenario path) row; write and return results.
    ``bar``: the progress bar's label."""
    from intentbot.experiments.scenario import PAPER_TABLE2, load_scenario

    scenarios = {label: load_scenario(path) for label, path in rows}  # validate every file first
    jobs = [(str(path), label, seed + i, camera, noise_scale, drop_rate, i == 0, artifact)
            for label, path in rows for i in range(trials)]
    results: dict[str, list] = {label: [] for label, _ in rows}
    for label, r in run_jobs(jobs, workers, progress, bar):
        results[label].append(r)
    out.mkdir(parents=True, exist_ok=True)
    # the figures mean nothing without the modules they used
    doc = {"camera": camera, "noise_scale": noise_scale, "drop_rate": drop_rate, "seed": seed,
           "artifact": artifact_record(artifact), "scenarios": []}
    for label, _ in rows:
        rs = sorted(results[label], key=lambda r: r.seed)
        sc = scenarios[label]
        entry = summarise(label, scenario_truth(sc), rs, phased=any(p.phased for p in sc.performers))
        entry["source"] = scenarios[label].source
        doc["scenarios"].append(entry)
        recorded = next((r for r in rs if r.series is not None), None)
        if recorded is not None:
            try:
                plot_trial(recorded, out / f"{_slug(label)}.png", title=f"{label} (truth {scenario_truth(sc)}, seed {recorded.seed})")
            except Exception:  # a figure must never lose the numbers
                log.exception("could not draw %s", label)
    (out / "results.json").write_text(json.dumps(doc, indent=2))
    (out / "table2.md").write_text(table_markdown(doc, PAPER_TABLE2))
    return doc


def _slug(s: str) -> str:
    return "".join(c if c.isalnum() else "_" for c in s).strip("_").lower()


def table_markdown(doc: dict, paper: dict) -> str:
    """Table 2 like the paper's, with our figures (rate, Wilson 95 %) beside the paper's."""
    lines = [f"# Table 2: intention inference success (camera: {doc['camera']}, noise x{doc['noise_scale']}, "
             f"drop rate {doc['drop_rate'] if doc['drop_rate'] is not None else 'as in the scenario'})", "",
             "| Demonstration | trials | Proposed (ours) | Proposed (paper) | State trans. prob. (ours) | State trans. prob. (paper) "
             "| median time to correct, ours (s) | from the performer's first move (s) | stability, ours |",
             "|---|---|---|---|---|---|---|---|---|"]
    for s in doc["scenarios"]:
        v, t = s["methods"]["value"], s["methods"]["transition"]
        pv, pt = paper.get(s["name"], (None, None))
        fmt = lambda m: f"{100 * m['rate']:.0f} % [{100 * m['ci95'][0]:.0f}, {100 * m['ci95'][1]:.0f}]"
        pc = lambda x: f"{100 * x:.0f} %" if x is not None else "-"
        ttc, tfm = v["median_time_to_correct_s"], v.get("median_time_from_move_s")
        lines.append(f"| {s['name']} | {s['trials']} | {fmt(v)} | {pc(pv)} | {fmt(t)} | {pc(pt)} | "
                     f"{ttc if ttc is not None else '-'} | {tfm if tfm is not None else '-'} | {v['stability']:.2f} |")
    lines += ["", "Proposed = estimated state value (this repository's `inference.intention`); state trans. prob. = "
              "coordinate transformation + tracing state-transition probabilities (`inference.baseline`). "
              "A trial succeeds when the intention inferred at the end of the demonstration is the truth."]
    return "\n".join(lines) + "\n"


def plot_trial(result, path: Path, title: str = "") -> Path:
    """V_i(t) and g_i(t) of one recorded trial, and both methods' answers (matplotlib Agg)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    s = result.series
    t = s["t"]
    fig, axes = plt.subplots(3, 1, figsize=(8, 8), sharex=True, gridspec_kw={"height_ratios": [3, 3, 1.3]})
    for name, vs in s["V"].items():
        axes[0].plot(t, [float("nan") if v is None else v for v in vs], label=name, lw=1.5 if name == result.truth else 1.0)
    axes[0].set_ylabel("state value V_i")
    axes[0].legend(fontsize=7, ncol=2, loc="upper left")
    for name, gs in s["g"].items():
        axes[1].plot(t, [float("nan") if g is None else g for g in gs], label=name, lw=2.0 if name == result.truth else 1.0)
    axes[1].set_ylabel("reliability g_i")
    axes[1].set_ylim(-0.05, 1.05)
    names = list(s["V"])
    for k, (m, mark) in enumerate((("value", "o"), ("transition", "x"))):
        ys = [names.index(a) if a in names else -1 for a in s["intention"][m]]
        axes[2].scatter(t, ys, s=4, marker=mark, label=m)
    axes[2].set_yticks(range(-1, len(names)), ["unknown"] + names, fontsize=6)
    axes[2].set_xlabel("time (s)")
    axes[2].legend(fontsize=7, loc="lower right")
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


def _common(p) -> None:
    p.add_argument("--trials", type=int, default=50, help="trials per scenario (default 50)")
    p.add_argument("--seed", type=int, default=0, help="seed of the first trial; trial i uses seed + i")
    p.add_argument("--out", type=Path, default=Path("out/table2"), help="output folder (results.json, table2.md, PNGs)")
    p.add_argument("--camera", choices=("rendered", "geometric"), default="rendered",
                   help="the observer's camera: rendered PyBullet pixels + colour detection, or the geometric path")
    p.add_argument("--noise-scale", type=float, default=1.0, help="multiply every scenario's detection noise (px)")
    p.add_argument("--drop-rate", type=float, default=None, help="fraction of frames whose detections are dropped (overrides the scenarios')")
    p.add_argument("--workers", type=int, default=2, help="processes (default 2: both cores)")
    p.add_argument("--artifact", default="", help="learned modules (.npz); default the shipped one")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def _check(args) -> None:
    from intentbot.experiments.scenario import ScenarioError

    if args.trials < 1:
        raise ScenarioError("<args>", "--trials", "expected at least 1")
    if args.noise_scale < 0 or not math.isfinite(args.noise_scale):
        raise ScenarioError("<args>", "--noise-scale", "expected a finite number >= 0")
    if args.drop_rate is not None and not 0.0 <= args.drop_rate < 1.0:
        raise ScenarioError("<args>", "--drop-rate", "expected 0 <= R < 1")


def _print(doc: dict) -> None:
    print(f"{'scenario':<22} {'trials':>6} {'value':>7} {'ci95':>13} {'t_correct':>9} {'t_move':>6} {'stab':>5} {'transition':>10} {'ci95':>13}")
    for s in doc["scenarios"]:
        v, t = s["methods"]["value"], s["methods"]["transition"]
        ttc, tfm = v["median_time_to_correct_s"], v.get("median_time_from_move_s")
        print(f"{s['name']:<22} {s['trials']:>6} {100 * v['rate']:>6.0f}% [{100 * v['ci95'][0]:>3.0f}, {100 * v['ci95'][1]:>3.0f}] "
              f"{(f'{ttc:.2f}' if ttc is not None else '-'):>9} {(f'{tfm:.2f}' if tfm is not None else '-'):>6} "
              f"{v['stability']:>5.2f} {100 * t['rate']:>9.0f}% "
              f"[{100 * t['ci95'][0]:>3.0f}, {100 * t['ci95'][1]:>3.0f}]")
    print(contacts_line(doc))


def _run_table2(args) -> int:
    from intentbot.experiments.scenario import SCENARIO_DIR, TABLE2_ROWS

    _check(args)
    rows = [(label, str(SCENARIO_DIR / f"{stem}.toml")) for label, stem in TABLE2_ROWS]
    doc = run_experiment(rows, args.trials, args.seed, args.out, args.camera, args.noise_scale, args.drop_rate,
                         args.workers, args.artifact, not args.no_progress, bar="table2")
    _print(doc)
    print(f"wrote {args.out / 'results.json'}, {args.out / 'table2.md'}")
    return 0


def _run_scenarios(args) -> int:
    from intentbot.experiments.scenario import load_scenario

    _check(args)
    rows = [(load_scenario(f).name, str(f)) for f in args.files]
    doc = run_experiment(rows, args.trials, args.seed, args.out, args.camera, args.noise_scale, args.drop_rate,
                         args.workers, args.artifact, not args.no_progress, bar="scenario")
    _print(doc)
    print(f"wrote {args.out / 'results.json'}, {args.out / 'table2.md'}")
    return 0


def register(sub) -> None:
    p = sub.add_parser("table2", help="the paper's Table 2: both methods on the four shipped demonstrations",
                       description="Run the four Table 2 demonstrations (scenarios/*.toml) N times each, infer the "
                                   "performer's intention with the proposed value method and the state-transition "
                                   "baseline on the same tracks, and write results.json, table2.md and V/g plots.")
    _common(p)
    p.set_defaults(func=_run_table2)
    p = sub.add_parser("scenario", help="both inference methods on scenario files",
                       description="Run the given scenario files N times each with both inference methods; "
                                   "writes results.json, table2.md and V/g plots into --out.")
    p.add_argument("files", nargs="+", type=Path, help="scenario TOML files (format: intentbot/experiments/scenario.py)")
    _common(p)
    p.set_defaults(func=_run_scenarios)
