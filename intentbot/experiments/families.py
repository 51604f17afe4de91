"""Procedural families of demonstrations: for every module (and "none"), N random scenes.

A family is named by its truth (a module name, or "none"). Each demonstration is drawn from a
seed (:func:`generate`) as a scenario document with FIXED numbers (no ranges), so the TOML file
written for it (:func:`scenario_toml`) re-runs the same trial with ``intentbot bench scenario FILE
--trials 1 --seed SEED`` (its seed is in the file's header and in results.json). A scene:

- the ball anywhere in the open field; the teammates anywhere, apart from it and each other;
- the performer anywhere its task is feasible: a shot's ball-to-goal line and a pass's
  ball-to-receiver line clear of the other teammate, the place behind the ball (on that line)
  inside the field and clear, a go-to target some way off; a "none" performer at least 0.9 m from
  the ball, the goal mouths and the teammates (so a wanderer starts outside its clearance);
- the observer anywhere on the field apart from everything, facing the performer (within 15
  degrees) or, in every fifth demonstration of a family (:data:`OUT_OF_VIEW_FRACTION`, from a
  random offset), facing away so that the performer starts out of its 60-degree view (at least
  45 degrees off);
- the performer's manner, taking turns from a random offset (so a family's manners are balanced):
  learned (the observer's own policy), smooth, or a waypoint path of random curvature (a quadratic Bezier curve with a random bend): every module has all three.
  GoToYellow / GoToBlue: the path ends 0.6 m in front of the goal mouth, facing it; GoToBall: in
  front of the ball, facing it; shots and passes: the path curves onto the line behind the ball
  and then pushes straight along it, through the ball to the goal mouth or to 0.75 m short of
  the receiver (the ball rolls on); a ball task's performer starts 0.6-2 m from the ball, and a
  go-to-goal performer 1.5-3.5 m from its end point; a demonstration lasts 12 s (GoToBall), 15 s
  (GoToYellow, GoToBlue), 18 s (shot, pass) or 10 s ("none"). "none": the still or the wander
  controller (0.15-0.4 m/s);
- detection noise 0.5-3 px, frame drop rate 0-15 %.
"""
from __future__ import annotations

import math
import random
import zlib

from robot.field import FieldSpec

FAMILY_NONE = "none"
MANNERS = ("learned", "smooth", "waypoints")
AIMLESS_MANNERS = ("still", "wander")
OUT_OF_VIEW_FRACTION = 0.2
#: The observer's horizontal field of view (deg) the out-of-view placement keeps clear of.
HFOV_DEG = 60.0
DURATION_S = {"GoToBall": 12.0, "GoToYellow": 15.0, "GoToBlue": 15.0, "ShootYellow": 18.0, "ShootBlue": 18.0,
              "PassToTeammate1": 18.0, "PassToTeammate2": 18.0, FAMILY_NONE: 10.0}
#: A ball task's performer starts this far (m) from the ball centre.
BALL_DISTANCE_M = (0.6, 2.0)
_GOALS = {"GoToYellow": 1.0, "GoToBlue": -1.0, "ShootYellow": 1.0, "ShootBlue": -1.0}
_MATE = {"PassToTeammate1": "teammate1", "PassToTeammate2": "teammate2"}
#: Field-frame box (m) a generated robot or teammate centre stays in, and the ball's.
_BODY_X, _BODY_Y = 2.5, 1.55
_BALL_X, _BALL_Y = 1.8, 1.2
BEHIND_M = 0.45  # where a shot's or pass's path joins the push line, behind the ball centre (m)
GOAL_STOP_M = 0.6  # a go-to-goal path ends this far in front of the mouth (m)


def families(module_names: tuple[str, ...] | None = None) -> tuple[str, ...]:
    """The family names in order: the modules, then "none"."""
    if module_names is None:
        from inference.modules import MODULE_NAMES as module_names
    return tuple(module_names) + (FAMILY_NONE,)


def demo_seed(seed: int, family: str, i: int) -> int:
    """The trial seed of demonstration ``i`` of ``family`` in a run seeded ``seed``."""
    return zlib.crc32(f"families:{seed}:{family}:{i}".encode()) & 0x7FFFFFFF


def _seg_dist(c, a, b) -> float:
    ax, ay = a
    dx, dy = b[0] - ax, b[1] - ay
    L2 = dx * dx + dy * dy
    t = 0.0 if L2 < 1e-12 else max(0.0, min(1.0, ((c[0] - ax) * dx + (c[1] - ay) * dy) / L2))
    return math.hypot(c[0] - ax - t * dx, c[1] - ay - t * dy)


def _unit(x: float, y: float) -> tuple[float, float]:
    n = math.hypot(x, y)
    return (x / n, y / n) if n > 1e-9 else (1.0, 0.0)


def _bezier(p0, c, p1, n: int) -> list[tuple[float, float]]:
    """n points of the quadratic Bezier curve p0-c-p1 after p0 (the last is p1)."""
    out = []
    for k in range(1, n + 1):
        s = k / n
        out.append(((1 - s) ** 2 * p0[0] + 2 * (1 - s) * s * c[0] + s * s * p1[0],
                    (1 - s) ** 2 * p0[1] + 2 * (1 - s) * s * c[1] + s * s * p1[1]))
    return out


def _inside(p, mx: float = 2.6, my: float = 1.6) -> bool:
    return abs(p[0]) <= mx and abs(p[1]) <= my


def target_of(family: str, f: FieldSpec, mates: dict) -> tuple[float, float] | None:
    """Where the family's task goes (field m): a goal mouth centre, a receiver, or None."""
    if family in _GOALS:
        return (_GOALS[family] * f.length / 2.0, 0.0)
    if family in _MATE:
        return mates[_MATE[family]]
    return None


def _feasible(family: str, f: FieldSpec, ball, mates: dict, perf) -> bool:
    """Whether the family's task can be done from this scene (see the module docstring)."""
    obstacles = list(mates.values())
    if family == FAMILY_NONE:
        from intentbot.experiments.performers import goal_mouth_distance

        return all(math.hypot(perf[0] - o[0], perf[1] - o[1]) >= 0.9 for o in obstacles + [ball]) \
            and goal_mouth_distance(f, *perf) >= 0.9
    to_ball = math.hypot(perf[0] - ball[0], perf[1] - ball[1])
    if family == "GoToBall":
        return 0.8 <= to_ball <= BALL_DISTANCE_M[1]
    if family in ("GoToYellow", "GoToBlue"):
        end = (_GOALS[family] * (f.length / 2.0 - GOAL_STOP_M), 0.0)
        return 1.5 <= math.hypot(perf[0] - end[0], perf[1] - end[1]) <= 3.5 and \
            all(math.hypot(end[0] - o[0], end[1] - o[1]) >= 0.6 for o in obstacles + [ball])
    target = target_of(family, f, mates)
    ux, uy = _unit(target[0] - ball[0], target[1] - ball[1])
    behind = (ball[0] - BEHIND_M * ux, ball[1] - BEHIND_M * uy)
    if not _inside(behind, 2.55, 1.55) or not BALL_DISTANCE_M[0] <= to_ball <= BALL_DISTANCE_M[1]:
        return False
    length = math.hypot(target[0] - ball[0], target[1] - ball[1])
    if family in _MATE:
        if not 1.0 <= length <= 2.6:
            return False
        others = [m for n, m in mates.items() if n != _MATE[family]]
    else:
        if length < 1.0:
            return False
        others = obstacles
    if any(_seg_dist(o, ball, target) < 0.45 for o in others):
        return False
    return all(math.hypot(behind[0] - o[0], behind[1] - o[1]) >= 0.5 for o in obstacles)


def waypoint_path(family: str, f: FieldSpec, ball, mates: dict, perf, rng: random.Random):
    """A waypoint path [(x, y, heading_deg), ...] for ``family`` from ``perf`` (x, y), with a
    random bend; None when the drawn curve leaves the field or runs through something."""
    bend = rng.uniform(-0.45, 0.45)
    obstacles = list(mates.values())
    if family in ("GoToYellow", "GoToBlue"):
        end = (_GOALS[family] * (f.length / 2.0 - GOAL_STOP_M), 0.0)
        final_heading = 0.0 if _GOALS[family] > 0 else 180.0
        approach = None
    elif family == "GoToBall":
        dx, dy = _unit(ball[0] - perf[0], ball[1] - perf[1])
        end, final_heading, approach = (ball[0] - 0.33 * dx, ball[1] - 0.33 * dy), math.degrees(math.atan2(dy, dx)), None
    else:
        target = target_of(family, f, mates)
        ux, uy = _unit(target[0] - ball[0], target[1] - ball[1])
        end = (ball[0] - BEHIND_M * ux, ball[1] - BEHIND_M * uy)
        final_heading, approach = math.degrees(math.atan2(uy, ux)), (ux, uy, target)
    L = math.hypot(end[0] - perf[0], end[1] - perf[1])
    nx, ny = _unit(-(end[1] - perf[1]), end[0] - perf[0])
    if approach is not None:  # arrive along the push line: the control point is behind the joint
        ux, uy, _ = approach
        c = (end[0] - 0.5 * L * ux + bend * L * nx, end[1] - 0.5 * L * uy + bend * L * ny)
    else:
        c = ((perf[0] + end[0]) / 2 + bend * L * nx, (perf[1] + end[1]) / 2 + bend * L * ny)
    pts = _bezier(perf, c, end, max(2, min(6, int(L / 0.35))))
    for q in pts:
        if not _inside(q):
            return None
        if approach is not None or family != "GoToBall":
            if math.hypot(q[0] - ball[0], q[1] - ball[1]) < 0.4:
                return None
        if any(math.hypot(q[0] - o[0], q[1] - o[1]) < 0.45 for o in obstacles):
            return None
    path, prev = [], perf
    for q in pts[:-1]:
        path.append((q[0], q[1], math.degrees(math.atan2(q[1] - prev[1], q[0] - prev[0]))))
        prev = q
    path.append((end[0], end[1], final_heading))
    if approach is not None:
        ux, uy, target = approach
        if family in _MATE:
            d = math.hypot(target[0] - ball[0], target[1] - ball[1])
            stop = (ball[0] + (d - 0.75) * ux, ball[1] + (d - 0.75) * uy)
        else:
            gx = target[0] - (0.22 if target[0] > 0 else -0.22)  # the robot stops in the mouth, on the field
            k = (gx - ball[0]) / ux if abs(ux) > 1e-6 else 0.0
            stop = (ball[0] + k * ux, ball[1] + k * uy)
        if not _inside(stop, 2.79, 1.75):
            return None
        path += [(ball[0] - 0.2 * ux, ball[1] - 0.2 * uy, final_heading), (stop[0], stop[1], final_heading)]
    return [tuple(round(v, 3) for v in w) for w in path]


def _draw_point(rng: random.Random, mx: float, my: float) -> tuple[float, float]:
    return (round(rng.uniform(-mx, mx), 3), round(rng.uniform(-my, my), 3))


def generate(family: str, i: int, seed: int, field_spec: FieldSpec | None = None, tries: int = 2000) -> tuple[dict, dict]:
    """Demonstration ``i`` of ``family`` in a run seeded ``seed``: (scenario document, facts
    about it: ``seed`` (its trial seed), ``manner``, ``out_of_view``, ``start_distance_m`` (the
    performer's start to the goal mouth's centre for a go-to-goal, else to the ball, m)).
    Deterministic."""
    f = field_spec or FieldSpec()
    rng = random.Random(f"families:{seed}:{family}:{i}:scene")
    # Manners take turns and every fifth starts out of view (balanced), from a per-family offset.
    offsets = random.Random(f"families:{seed}:{family}:offsets")
    manners = AIMLESS_MANNERS if family == FAMILY_NONE else MANNERS
    manner = manners[(i + offsets.randrange(len(manners))) % len(manners)]
    period = round(1.0 / OUT_OF_VIEW_FRACTION)
    out_of_view = (i + offsets.randrange(period)) % period == 0
    detection_px = round(rng.uniform(0.5, 3.0), 3)
    drop_rate = round(rng.uniform(0.0, 0.15), 4)
    for _ in range(tries):
        ball = _draw_point(rng, _BALL_X, _BALL_Y)
        t1, t2 = _draw_point(rng, _BODY_X, _BODY_Y), _draw_point(rng, _BODY_X, _BODY_Y)
        if min(math.hypot(t[0] - ball[0], t[1] - ball[1]) for t in (t1, t2)) < 0.7 or math.hypot(t1[0] - t2[0], t1[1] - t2[1]) < 0.8:
            continue
        mates = {"teammate1": t1, "teammate2": t2}
        perf = _draw_point(rng, _BODY_X, _BODY_Y)
        if any(math.hypot(perf[0] - m[0], perf[1] - m[1]) < 0.5 for m in (t1, t2)) or \
                math.hypot(perf[0] - ball[0], perf[1] - ball[1]) < 0.45:
            continue
        if not _feasible(family, f, ball, mates, perf):
            continue
        perf_heading = round(rng.uniform(-180.0, 180.0), 2)
        behaviour: dict = {}
        if manner == "waypoints":
            path = waypoint_path(family, f, ball, mates, perf, rng)
            if path is None:
                continue
            behaviour = {"controller": "waypoints", "speed": round(rng.uniform(0.35, 0.5), 3),
                         "waypoints": [list(w) for w in path]}
        elif manner == "smooth":
            behaviour = {"controller": f"smooth:{family}", "speed_scale": round(rng.uniform(0.8, 1.2), 3)}
        elif manner == "learned":
            behaviour = {"controller": f"learned:{family}"}
        elif manner == "still":
            behaviour = {"controller": "still"}
        else:
            behaviour = {"controller": "wander", "speed": round(rng.uniform(0.15, 0.4), 3)}
        obs = _draw_point(rng, 2.6, 1.6)
        if any(math.hypot(obs[0] - o[0], obs[1] - o[1]) < 0.6 for o in (t1, t2, ball, perf)):
            continue
        if not out_of_view and math.hypot(obs[0] - perf[0], obs[1] - perf[1]) < 0.9:
            continue
        bearing = math.degrees(math.atan2(perf[1] - obs[1], perf[0] - obs[0]))
        if out_of_view:
            off = rng.choice((-1.0, 1.0)) * rng.uniform(HFOV_DEG / 2.0 + 15.0, 180.0)
        else:
            off = rng.uniform(-15.0, 15.0)
        obs_heading = round((bearing + off + 180.0) % 360.0 - 180.0, 2)
        doc = {"name": f"{family}_{i:03d}", "truth": family, "duration_s": DURATION_S[family],
               "performer": {**behaviour, "start": {"x": perf[0], "y": perf[1], "heading_deg": perf_heading}},
               "ball": {"start": {"x": ball[0], "y": ball[1]}},
               "observer": {"start": {"x": obs[0], "y": obs[1], "heading_deg": obs_heading}},
               "teammate1": {"start": {"x": t1[0], "y": t1[1]}},
               "teammate2": {"start": {"x": t2[0], "y": t2[1]}},
               "noise": {"detection_px": detection_px, "drop_rate": drop_rate}}
        # How far the performer starts from where its task first takes it (m): the goal mouth's
        # centre for a go-to-goal, else the ball (a "none" performer's nearest thing to go for).
        first = target_of(family, f, mates) if family in ("GoToYellow", "GoToBlue") else ball
        return doc, {"seed": demo_seed(seed, family, i), "manner": manner, "out_of_view": out_of_view,
                     "start_distance_m": round(math.hypot(first[0] - perf[0], first[1] - perf[1]), 3)}
    raise RuntimeError(f"no feasible scene for {family} #{i} in {tries} draws")


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return repr(float(v)) if isinstance(v, float) else str(v)
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{ " + ", ".join(f"{k} = {_toml_value(x)}" for k, x in v.items()) + " }"
    raise TypeError(f"cannot write {type(v).__name__} to TOML")


def scenario_toml(doc: dict, header: str = "") -> str:
    """A generated scenario document as TOML text (the format of scenarios/README.md):
    top-level keys first, then one table per section; ``header`` becomes comment lines."""
    lines = [f"# {h}" if h else "#" for h in header.splitlines()]
    for k, v in doc.items():
        if not isinstance(v, dict):
            lines.append(f"{k} = {_toml_value(v)}")
    for k, v in doc.items():
        if isinstance(v, dict):
            lines += ["", f"[{k}]"] + [f"{kk} = {_toml_value(vv)}" for kk, vv in v.items()]
    return "\n".join(lines) + "\n"


# ---------------------------------------------------------------------------------------------
# Scoring over families
# ---------------------------------------------------------------------------------------------

UNKNOWN = "unknown"


def answer_label(answer: str | None) -> str:
    """A confusion-matrix column: the inferred module, or "unknown"."""
    return UNKNOWN if answer is None else answer


def confusion(pairs) -> dict[str, dict[str, int]]:
    """{truth: {inferred_or_unknown: count}} from (truth, answer) pairs."""
    out: dict[str, dict[str, int]] = {}
    for truth, answer in pairs:
        row = out.setdefault(truth, {})
        lab = answer_label(answer)
        row[lab] = row.get(lab, 0) + 1
    return out


def brier(rows) -> float | None:
    """Multi-class Brier score: the mean over (truth, probabilities) rows of the squared
    distance between the probabilities (classes: modules and "none") and the truth's one-hot."""
    scores = []
    for truth, probs in rows:
        scores.append(sum((p - (1.0 if c == truth else 0.0)) ** 2 for c, p in probs.items()))
    return sum(scores) / len(scores) if scores else None


def reliability(rows, bins: int = 10) -> list[dict]:
    """Top-label reliability: the rows binned by the top probability; per bin its count, mean
    confidence and the fraction whose top class was the truth."""
    acc = [[0, 0.0, 0] for _ in range(bins)]
    for truth, probs in rows:
        top = max(probs, key=lambda c: probs[c])
        conf = probs[top]
        b = min(bins - 1, int(conf * bins))
        acc[b][0] += 1
        acc[b][1] += conf
        acc[b][2] += top == truth
    return [{"lo": k / bins, "hi": (k + 1) / bins, "count": n,
             "confidence": round(c / n, 4) if n else None, "accuracy": round(h / n, 4) if n else None}
            for k, (n, c, h) in enumerate(acc)]
