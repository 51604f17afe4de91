"""``intentbot bench defend``: a defender that moves before the ball does, against one that only
reacts to the ball.

Rows: a shot at each goal and a pass to each teammate (``scenarios/defend/*.toml``); the
performer (smooth controller, unaware of the defender) pushes the ball to its target: for a shot
it walks round the ball first, a pass runs across the field and its performer comes from behind
the ball. The defender starts behind the ball and to the side of its path; on a pass row it first
faces the receiver and turns to find the performer. Rows ``PassToTeammate1-round`` and
``PassToTeammate2-round`` (only when named in ``--rows``) lay the passes out as the shots are:
their performer's walk round the ball passes a shot's approach point. Every trial runs the whole stack
(:mod:`intentbot.experiments.defend`: the daemon on the embedded simulation, camera ->
perception -> zenoh -> inference -> role -> base -> CAN -> simulated ODrive nodes -> PyBullet), in
real time, trials spread over ``--workers`` processes. Strategies, on the same trials (the same
seeds, so the same starts):

- ``intention``: the defender role fed by the live inferred intention;
- ``reactive``: acts only on the ball's observed motion (extrapolates its velocity, intercepts);
- ``oracle``: told the true intention at t = 0 (an upper bound), or ``--oracle-after`` s after
  the start (how late the truth may come and still be acted on in time: the lead the defender's
  motion needs on a row);
- ``still``: stays where it starts.

A block = the ball touches the defender before it reaches its target (goal or teammate).
``median_start_s`` = median over trials of the time from the performer's start until the
defender first moves (body speed above 0.05 m/s; null when it never moved). ``collisions``:
trials in which the defender touched the performer or a teammate; ``collisions_by_body``: trials
with a touch of each body; ``collisions_defender_moving``: trials with a touch during which the
defender was moving toward the body it touched (the others are bodies that came to it: the
performer does not know the defender is there).

``--rows`` and ``--strategies`` run a subset (the same seeds, so the same starts). ``--record DIR``
keeps each trial's MCAP recording (``DIR/<row file>-<strategy>-<seed>.mcap``: everything the
daemon published, the role's decisions with their targets and twists among it), so a touch or a
miss can be read where it happened rather than re-run (a real-time trial is not the same twice).

Writes into ``--out``: ``results.json`` (rows x strategies: blocks, rate, Wilson 95 % interval,
median start, collisions; ``touches``: every touch of every trial; ``outcomes``: one record per
trial (seed, blocked, reached, start_s, collisions: a trial to re-run); per row the medians of
``reveal_s``, when the performer's own motion tells the row apart, and ``ball_moves_s``, see
:mod:`intentbot.experiments.defend`), ``defend.md`` (the table)
and ``<row>.png`` (the trajectories of the performer, the ball and each strategy's defender in the
first trial).
"""
from __future__ import annotations

import argparse
import json
import logging
import statistics
import sys
from pathlib import Path

log = logging.getLogger(__name__)

STRATEGY_ORDER = ("intention", "reactive", "oracle", "still")
#: Bodies a touch is counted for (the ball's touch is the block).
TOUCH_BODIES = ("performer", "teammate1", "teammate2")


def recording_name(stem: str, strategy: str, seed: int) -> str:
    """The file name of one trial's recording in ``--record DIR``."""
    return f"{stem}-{strategy}-{seed}.mcap"


def _job(job):
    """Worker: one trial of one strategy."""
    from intentbot.experiments.defend import run_defend_trial
    from intentbot.experiments.scenario import load_scenario

    path, row, strategy, seed, camera, oracle_after_s, record = job
    logging.getLogger().setLevel(logging.ERROR)  # the driver's per-trial chatter would drown the bar
    return run_defend_trial(load_scenario(path), row, strategy, seed, camera=camera, oracle_after_s=oracle_after_s,
                            record=record)


def summarise_row(name: str, truth: str, outcomes: list) -> dict:
    """The results.json entry of one row from its TrialOutcomes (every strategy)."""
    from intentbot.commands.bench_table2 import wilson

    strategies = {}
    n = 0
    for strat in STRATEGY_ORDER:
        rs = [o for o in outcomes if o.strategy == strat]
        if not rs:
            continue
        n = max(n, len(rs))
        k = sum(o.blocked for o in rs)
        lo, hi = wilson(k, len(rs))
        starts = [o.start_s for o in rs if o.start_s is not None]
        strategies[strat] = {"blocks": k, "rate": round(k / len(rs), 4), "ci95": [round(lo, 4), round(hi, 4)],
                             "median_start_s": round(statistics.median(starts), 3) if starts else None,
                             "collisions": sum(o.collisions > 0 for o in rs),
                             "collisions_by_body": {b: sum(any(t["body"] == b for t in o.touches) for o in rs)
                                                    for b in TOUCH_BODIES},
                             "collisions_defender_moving": sum(any(t["defender_moving_toward"] for t in o.touches)
                                                               for o in rs),
                             "touches": [{"seed": o.seed, **t} for o in rs for t in o.touches],
                             "outcomes": [{"seed": o.seed, "blocked": o.blocked, "reached": o.reached,
                                           "start_s": None if o.start_s is None else round(o.start_s, 3),
                                           "collisions": o.collisions}
                                          for o in sorted(rs, key=lambda o: o.seed)]}
    def median(key: str):
        v = [getattr(o, key) for o in outcomes if getattr(o, key) is not None]
        return round(statistics.median(v), 3) if v else None

    return {"name": name, "truth": truth, "trials": n, "median_reveal_s": median("reveal_s"),
            "median_ball_moves_s": median("ball_moves_s"), "strategies": strategies}


def table_markdown(doc: dict, meta: dict) -> str:
    """The defend table: per row and strategy block rate [95 %], median start, collisions."""
    told = meta.get("oracle_after_s", 0.0)
    lines = [f"# Defender: blocks before the ball reaches its target (camera {meta['camera']}, seed {meta['seed']}"
             + (f"; the oracle told the truth {told:g} s after the start" if told else "") + ")", "",
             "| row | trials | reveal / ball moves | " + " | ".join(STRATEGY_ORDER)
             + " | intention >= 2x reactive | intention >= 80 % of oracle |",
             "|---|---|---|" + "---|" * len(STRATEGY_ORDER) + "---|---|"]
    for r in doc["rows"]:
        cells = []
        for s in STRATEGY_ORDER:
            m = r["strategies"].get(s)
            if m is None:
                cells.append("-")
                continue
            start = "-" if m["median_start_s"] is None else f"{m['median_start_s']:.2f} s"
            cells.append(f"{100 * m['rate']:.0f} % [{100 * m['ci95'][0]:.0f}, {100 * m['ci95'][1]:.0f}], "
                         f"start {start}, coll. {m['collisions']} ({m['collisions_defender_moving']} moving)")
        st = r["strategies"]
        two = ok80 = "-"
        if "intention" in st and "reactive" in st:
            two = "yes" if st["intention"]["rate"] >= 2 * st["reactive"]["rate"] and st["intention"]["rate"] > 0 else "no"
        if "intention" in st and "oracle" in st:
            ok80 = "yes" if st["intention"]["rate"] >= 0.8 * st["oracle"]["rate"] else "no"
        def sec(v):
            return "-" if v is None else f"{v:.2f} s"

        lines.append(f"| {r['name']} | {r['trials']} | {sec(r.get('median_reveal_s'))} / {sec(r.get('median_ball_moves_s'))} | "
                     + " | ".join(cells) + f" | {two} | {ok80} |")
    lines += ["", "Reveal: median time at which the performer's push first points the ball at the row's target, "
              "apart from every other target (ground truth; `intentbot.experiments.defend.reveal_times`); ball moves: "
              "median time the ball first moves.",
              "", "Cells: block rate [Wilson 95 %], median time from the performer's start until the defender "
              "moves, trials with a collision (defender touching the performer or a teammate; in brackets those in which "
              "the defender was moving toward the body it touched). A block: the ball "
              "touches the defender before it reaches the goal or the teammate. The whole stack runs in every trial "
              "(camera, perception, zenoh, inference, daemon, CAN, simulated ODrive nodes, PyBullet), in real time."]
    return "\n".join(lines) + "\n"


def plot_row(row: str, outcomes: list, path: Path) -> Path:
    """Trajectories (field frame) of one trial per strategy: performer, ball, defender."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from robot.field import FieldSpec

    f = FieldSpec()
    fig, ax = plt.subplots(figsize=(8, 5.6))
    ax.add_patch(plt.Rectangle((-f.length / 2, -f.width / 2), f.length, f.width, fill=False, lw=1, color="grey"))
    for x, c in ((f.blue_goal_x, "tab:blue"), (f.yellow_goal_x, "gold")):
        ax.plot([x, x], [-f.goal_width / 2, f.goal_width / 2], lw=5, color=c)
    colors = {"intention": "tab:red", "reactive": "tab:purple", "oracle": "tab:orange", "still": "black"}
    drawn_ball = False
    for o in sorted(outcomes, key=lambda o: STRATEGY_ORDER.index(o.strategy)):
        tr = o.traj
        if not tr.get("t"):
            continue
        if not drawn_ball:  # the performer and ball of the intention trial (the others differ after contact)
            px, py = zip(*tr["performer"])
            bx, by = zip(*tr["ball"])
            ax.plot(px, py, color="green", lw=1.5, label="performer")
            ax.plot(bx, by, color="darkorange", lw=2, ls="--", label=f"ball ({o.strategy} trial)")
            drawn_ball = True
        dx, dy = zip(*tr["defender"])
        verdict = "block" if o.blocked else ("reached" if o.reached else "time up")
        ax.plot(dx, dy, color=colors[o.strategy], lw=1.5, label=f"defender: {o.strategy} ({verdict})")
        ax.plot(dx[0], dy[0], "o", color=colors[o.strategy])
    ax.set_aspect("equal")
    ax.set_xlim(-f.length / 2 - 0.4, f.length / 2 + 0.4)
    ax.set_ylim(-f.width / 2 - 0.2, f.width / 2 + 0.2)
    ax.set_xlabel("x (m, field frame)")
    ax.set_ylabel("y (m)")
    seed = outcomes[0].seed if outcomes else "-"
    ax.set_title(f"{row}: seed {seed}")
    ax.legend(fontsize=7, loc="upper right")
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


def run_experiment(trials: int, seed: int, out: Path, camera: str = "geometric", workers: int = 2,
                   rows: tuple | None = None, strategies: tuple = STRATEGY_ORDER, progress: bool = True,
                   oracle_after_s: float = 0.0, record: Path | None = None) -> dict:
    """Run ``trials`` trials of every row and strategy; write and return results.json's document
    (``oracle_after_s``: when the oracle is told the truth, s after the performer's start;
    ``record``: a folder for one MCAP recording per trial, :func:`recording_name`)."""
    import multiprocessing as mp

    from tqdm import tqdm

    from intentbot.experiments.defend import DEFEND_DIR, ROWS, check_oracle_after
    from intentbot.experiments.scenario import load_scenario

    rows = rows or ROWS
    unknown = sorted(set(strategies) - set(STRATEGY_ORDER))
    if unknown or not strategies:
        raise ValueError(f"unknown strategies {unknown} (expected some of {', '.join(STRATEGY_ORDER)})")
    scenarios = {name: load_scenario(DEFEND_DIR / f"{stem}.toml") for name, stem in rows}  # validate first
    check_oracle_after(oracle_after_s)  # before any worker starts
    if record is not None:
        Path(record).mkdir(parents=True, exist_ok=True)
    jobs = [(str(DEFEND_DIR / f"{stem}.toml"), name, strat, seed + i, camera, oracle_after_s,
             None if record is None else str(Path(record) / recording_name(stem, strat, seed + i)))
            for i in range(trials) for name, stem in rows for strat in strategies]
    results: dict[str, list] = {name: [] for name, _ in rows}
    bar = tqdm(total=len(jobs), unit="trial", desc="defend", disable=not progress, file=sys.stderr)
    try:
        if workers <= 1:
            for j in jobs:
                o = _job(j)
                results[o.row].append(o)
                bar.update(1)
        else:
            with mp.get_context("spawn").Pool(workers, maxtasksperchild=8) as pool:
                for o in pool.imap_unordered(_job, jobs):
                    results[o.row].append(o)
                    bar.update(1)
    finally:
        bar.close()
    out.mkdir(parents=True, exist_ok=True)
    doc = {"oracle_after_s": oracle_after_s, "rows": []}
    for name, stem in rows:
        outs = sorted(results[name], key=lambda o: (o.seed, o.strategy))
        doc["rows"].append(summarise_row(name, scenarios[name].truth, outs))
        first = [o for o in outs if o.seed == seed]
        try:
            plot_row(name, first, out / f"{stem}.png")
        except Exception:  # a figure must never lose the numbers
            log.exception("could not draw %s", name)
    (out / "results.json").write_text(json.dumps(doc, indent=2))
    meta = {"camera": camera, "seed": seed, "oracle_after_s": oracle_after_s}
    (out / "defend.md").write_text(table_markdown(doc, meta))
    return doc


def _names(option: str, text: str, allowed: tuple) -> tuple:
    """A comma-separated list of names, each one of ``allowed`` (in the order of ``allowed``)."""
    names = [n.strip() for n in text.split(",") if n.strip()]
    bad = [n for n in names if n not in allowed]
    if bad or not names:
        raise SystemExit(f"intentbot bench defend: {option}: expected a comma-separated list of "
                         f"{', '.join(allowed)}; got {text!r}")
    return tuple(n for n in allowed if n in names)


def cmd_defend(args) -> int:
    from intentbot.experiments.defend import ALL_ROWS, ROWS, check_oracle_after

    if args.trials < 1:
        raise SystemExit("intentbot bench defend: --trials must be >= 1")
    if args.workers < 1:
        raise SystemExit("intentbot bench defend: --workers must be >= 1")
    try:
        check_oracle_after(args.oracle_after)
    except ValueError:
        raise SystemExit(f"intentbot bench defend: --oracle-after must be a number of seconds >= 0, "
                         f"got {args.oracle_after!r}") from None
    names = _names("--rows", args.rows, tuple(n for n, _ in ALL_ROWS)) if args.rows else None
    rows = tuple(r for r in ALL_ROWS if r[0] in names) if names else None
    strategies = _names("--strategies", args.strategies, STRATEGY_ORDER) if args.strategies else STRATEGY_ORDER
    doc = run_experiment(args.trials, args.seed, Path(args.out), camera=args.camera, workers=args.workers,
                         rows=rows, strategies=strategies, progress=not args.no_progress,
                         oracle_after_s=args.oracle_after, record=Path(args.record) if args.record else None)
    print((Path(args.out) / "defend.md").read_text())
    return 0 if doc["rows"] else 1


def register(subparsers) -> None:
    from intentbot.experiments.defend import ALL_ROWS, ROWS

    p = subparsers.add_parser("defend", help="a defender acting on the inferred intention against a reactive one",
                              description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--trials", type=int, default=10, help="trials per row and strategy (default 10)")
    p.add_argument("--seed", type=int, default=0, help="seed of the first trial; trial i uses seed + i (default 0)")
    p.add_argument("--camera", choices=("rendered", "geometric"), default="geometric",
                   help="the defender's camera: rendered pixels or the geometric fast path (default)")
    p.add_argument("--workers", type=int, default=2, help="worker processes (default 2)")
    p.add_argument("--rows", default=None, metavar="ROW,...",
                   help="only these rows, comma-separated: " + ", ".join(n for n, _ in ALL_ROWS)
                   + " (default: " + ", ".join(n for n, _ in ROWS) + ")")
    p.add_argument("--strategies", default=None, metavar="STRATEGY,...",
                   help="only these strategies, comma-separated: " + ", ".join(STRATEGY_ORDER) + " (default all)")
    p.add_argument("--oracle-after", type=float, default=0.0, metavar="S",
                   help="tell the oracle the truth S s after the performer's start instead of at 0 (default 0)")
    p.add_argument("--out", default="out/defend", help="output folder (default out/defend)")
    p.add_argument("--record", default=None, metavar="DIR",
                   help="record each trial's daemon to DIR/<row file>-<strategy>-<seed>.mcap (tracks, intentions, "
                        "decisions, base state: to read a trial where something happened; default none)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_defend)
