"""Demonstration scenarios as data (TOML), and the trial runner that reproduces Table 2.

File format (coordinates in the field frame of :mod:`robot.field`: metres, degrees
counter-clockwise from +x; a ``[lo, hi]`` pair is sampled uniformly per trial, a number is fixed)::

    name = "shoot-blue-smooth"
    truth = "ShootBlue"               # a module name (inference.modules.MODULE_NAMES), or "none"
    duration_s = 12.0                 # > 0, <= 120
    [performer]
    controller = "smooth:ShootBlue"   # "smooth:TASK" | "learned:TASK" | "waypoints" | "still" | "wander"
    speed_scale = 1.0                 # optional, default 1.0 (0 < k <= 3)
    start = { x = [0.8, 1.6], y = [-1.0, 1.0], heading_deg = [-180, 180] }
    waypoints = [[x, y, heading_deg], ...]   # required for "waypoints" (m, m, deg)
    speed = 0.5                       # m/s, "waypoints" (default 0.5) and "wander" (default 0.3) only
    [ball]                            # optional; default start = { x = 0.0, y = 0.0 }
    start = { x = 0.0, y = 0.0 }
    [observer]                        # optional; default { x = 1.5, y = 1.8, heading_deg = -120 }
    start = { x = 1.5, y = 1.8, heading_deg = -120 }
    [teammate1]                       # optional; default { x = -1.0, y = 1.4 }
    start = { x = -1.0, y = 1.4 }
    [teammate2]                       # optional; default { x = -1.0, y = -1.4 }
    start = { x = -1.0, y = -1.4 }
    [noise]                           # optional
    detection_px = 1.0                # std of Gaussian noise on detections (px), default 1.0
    drop_rate = 0.0                   # fraction of frames whose detections are lost, default 0

``truth = "none"``: the performer has no intention (controller ``still`` or ``wander``, and only
those have it); the trial succeeds when the intention at the end is unknown.

Phases (the performer changes its mind): ``[[performer.phases]]`` tables, run in order, each with
the performer's keys (``controller``, ``speed_scale``, ``speed``, ``waypoints``) plus
``duration_s`` (s, required) and ``truth``; ``start`` stays in ``[performer]``. The scenario's
truth is the last phase's (top-level ``truth`` may be omitted; if given it must agree, and it may
not be "none"); the last phase runs on to the end of the demonstration, whose ``duration_s``
defaults to the sum of the phases'. An earlier phase may be ``still``/``wander`` with truth "none".

Several performers: ``[[performers]]`` tables instead of ``[performer]``, each with its own
``truth``, controller keys (or phases) and ``start`` (no top-level truth then). Their start boxes
must keep two robot radii apart (so no draw can put them on top of each other).

Validation refuses, with a :class:`ScenarioError` naming the file and the dotted field: an
unknown key, a missing required field, a wrong type, a truth or controller task that is not a
module, a range with lo > hi, and an impossible pose: outside the field (the body must lie inside
the field lines), or overlapping the ball or another body for every sampled layout (checked by
drawing candidate layouts at load time; a fixed overlap is refused at once).
"""
from __future__ import annotations

import math
import random
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from robot.field import FieldSpec, Pose2D, WorldLayout

SCENARIO_DIR = Path(__file__).resolve().parents[2] / "scenarios"
#: The four rows of the paper's Table 2, in its order: (row label, file stem).
TABLE2_ROWS = (("ShootBlueGoal1", "shoot_blue_goal1"), ("ShootBlueGoal2", "shoot_blue_goal2"),
               ("ShootYellowGoal", "shoot_yellow_goal"), ("PassToTeammate1", "pass_to_teammate1"))
#: The paper's Table 2 success rates: row -> (proposed, state-transition baseline).
PAPER_TABLE2 = {"ShootBlueGoal1": (0.84, 0.24), "ShootBlueGoal2": (0.78, 0.11),
                "ShootYellowGoal": (0.86, 0.20), "PassToTeammate1": (0.76, 0.34)}
#: The truth of a performer with no intention: the right answer is "unknown" (None).
NO_INTENTION = "none"
#: Controllers without a task: they carry no intention.
AIMLESS_CONTROLLERS = ("still", "wander")
#: At most this many performers in one scene (the performer colour's blob count in perception).
MAX_PERFORMERS = 4


class ScenarioError(ValueError):
    """A scenario file is not acceptable; ``field`` is the dotted key at fault."""

    def __init__(self, source: str, field_: str, reason: str):
        self.source, self.field, self.reason = source, field_, reason
        super().__init__(f"{source}: {field_}: {reason}")


@dataclass(frozen=True)
class Range:
    """A number or a uniform [lo, hi] range."""

    lo: float
    hi: float

    def sample(self, rng: random.Random) -> float:
        return self.lo if self.lo == self.hi else rng.uniform(self.lo, self.hi)


@dataclass(frozen=True)
class Start:
    x: Range
    y: Range
    heading_deg: Range = Range(0.0, 0.0)


@dataclass(frozen=True)
class Phase:
    """One stretch of a performer's behaviour: ``controller`` (see the module docstring) for
    ``duration_s`` s (``math.inf``: to the end), pursuing ``truth`` (a module name or "none");
    ``speed`` m/s for "waypoints" and "wander"."""

    controller: str
    truth: str
    duration_s: float = math.inf
    speed_scale: float = 1.0
    speed: float = 0.5
    waypoints: tuple[tuple[float, float, float], ...] = ()

    @property
    def kind(self) -> str:
        return self.controller.split(":", 1)[0]

    @property
    def task(self) -> str | None:
        return self.controller.split(":", 1)[1] if ":" in self.controller else None


@dataclass(frozen=True)
class PerformerSpec:
    """One performer: where it starts and what it does, phase after phase (one phase when the
    file has none; ``phased`` tells which). ``truth``: the last phase's."""

    start: Start
    phases: tuple[Phase, ...]
    phased: bool = False

    @property
    def truth(self) -> str:
        return self.phases[-1].truth

    def phase_at(self, t: float) -> int:
        """Index of the phase running at ``t`` s from the start (the last one runs on)."""
        end = 0.0
        for i, ph in enumerate(self.phases[:-1]):
            end += ph.duration_s
            if t < end - 1e-9:
                return i
        return len(self.phases) - 1

    @property
    def last_phase_start_s(self) -> float:
        return float(sum(ph.duration_s for ph in self.phases[:-1]))


@dataclass
class SceneLayout:
    """A sampled start: ``world`` (the first performer's pose in ``world.performer``) and every
    performer's pose, in :attr:`Scenario.performers` order."""

    world: WorldLayout
    performers: tuple[Pose2D, ...]


@dataclass(frozen=True)
class Scenario:
    """A validated demonstration (see the module docstring). ``truth``: the (first) performer's;
    ``performers``: one :class:`PerformerSpec` per performer (the first is ``[performer]``)."""

    name: str
    truth: str
    duration_s: float
    performers: tuple[PerformerSpec, ...]
    ball: Start = Start(Range(0.0, 0.0), Range(0.0, 0.0))
    observer: Start = Start(Range(1.5, 1.5), Range(1.8, 1.8), Range(-120.0, -120.0))
    teammate1: Start = Start(Range(-1.0, -1.0), Range(1.4, 1.4))
    teammate2: Start = Start(Range(-1.0, -1.0), Range(-1.4, -1.4))
    detection_px: float = 1.0
    drop_rate: float = 0.0
    source: str = field(default="<dict>", compare=False)

    # The first performer's first phase, for single-performer code.
    @property
    def performer(self) -> Start:
        return self.performers[0].start

    @property
    def controller(self) -> str:
        return self.performers[0].phases[0].controller

    @property
    def controller_kind(self) -> str:
        return self.performers[0].phases[0].kind

    @property
    def task(self) -> str | None:
        return self.performers[0].phases[0].task

    @property
    def speed_scale(self) -> float:
        return self.performers[0].phases[0].speed_scale

    @property
    def waypoints(self) -> tuple[tuple[float, float, float], ...]:
        return self.performers[0].phases[0].waypoints

    @property
    def speed(self) -> float:
        return self.performers[0].phases[0].speed

    def sample_layout(self, rng: random.Random, field_spec: FieldSpec | None = None, tries: int = 200) -> WorldLayout:
        """The world layout drawn from the ranges with no overlaps (the first performer in it)."""
        return self.sample_scene(rng, field_spec, tries).world

    def sample_scene(self, rng: random.Random, field_spec: FieldSpec | None = None, tries: int = 200) -> SceneLayout:
        """A layout drawn from the ranges with no overlaps (rejection sampling)."""
        f = field_spec or FieldSpec()
        for _ in range(tries):
            lay = self._draw(rng)
            if _layout_problem(lay, f) is None:
                return lay
        problem = _layout_problem(self._draw(rng), f)
        raise ScenarioError(self.source, problem[0] if problem else "performer.start", "no valid layout: " + (problem[1] if problem else "?"))

    def _draw(self, rng: random.Random) -> SceneLayout:
        def pose(s: Start) -> Pose2D:
            return Pose2D(s.x.sample(rng), s.y.sample(rng), math.radians(s.heading_deg.sample(rng)))

        first, o = pose(self.performers[0].start), self.observer
        world = WorldLayout(
            performer=first,
            observer=Pose2D(o.x.sample(rng), o.y.sample(rng), math.radians(o.heading_deg.sample(rng))),
            ball=(self.ball.x.sample(rng), self.ball.y.sample(rng)),
            teammate1=(self.teammate1.x.sample(rng), self.teammate1.y.sample(rng)),
            teammate2=(self.teammate2.x.sample(rng), self.teammate2.y.sample(rng)))
        return SceneLayout(world, (first,) + tuple(pose(p.start) for p in self.performers[1:]))


def performer_key(i: int, n: int) -> str:
    """The dotted key of performer ``i`` of ``n`` in a scenario file."""
    return "performer" if n == 1 else f"performers[{i}]"


def _layout_problem(scene: SceneLayout, f: FieldSpec) -> tuple[str, str] | None:
    """(field, reason) of the first impossible pose in a layout, or None."""
    lay, n = scene.world, len(scene.performers)
    bodies = [(f"{performer_key(0, n)}.start", lay.performer.x, lay.performer.y, f.robot_radius),
              ("observer.start", lay.observer.x, lay.observer.y, f.robot_radius),
              ("ball.start", lay.ball[0], lay.ball[1], f.ball_radius),
              ("teammate1.start", lay.teammate1[0], lay.teammate1[1], f.teammate_radius),
              ("teammate2.start", lay.teammate2[0], lay.teammate2[1], f.teammate_radius)]
    bodies += [(f"performers[{i}].start", p.x, p.y, f.robot_radius) for i, p in enumerate(scene.performers) if i > 0]
    for name, x, y, r in bodies:
        if abs(x) > f.length / 2 - r or abs(y) > f.width / 2 - r:
            return name, f"({x:.2f}, {y:.2f}) m is outside the field (|x| <= {f.length / 2 - r:.2f}, |y| <= {f.width / 2 - r:.2f})"
    for i, (a, ax, ay, ar) in enumerate(bodies):
        for b, bx, by, br in bodies[i + 1:]:
            if math.hypot(ax - bx, ay - by) < ar + br + 0.02:
                return a, f"overlaps {b.rsplit('.', 1)[0]} ({math.hypot(ax - bx, ay - by):.2f} m apart, need {ar + br + 0.02:.2f})"
    return None


def _box_gap(a: Start, b: Start) -> float:
    """The least distance (m) between two start boxes (x range by y range)."""
    dx = max(0.0, a.x.lo - b.x.hi, b.x.lo - a.x.hi)
    dy = max(0.0, a.y.lo - b.y.hi, b.y.lo - a.y.hi)
    return math.hypot(dx, dy)


_TOP = {"name", "truth", "duration_s", "performer", "performers", "ball", "observer", "teammate1", "teammate2", "noise"}
_BEHAVIOUR = {"controller", "speed_scale", "waypoints", "speed"}
_PERFORMER = _BEHAVIOUR | {"start", "phases", "truth"}
_PHASE = _BEHAVIOUR | {"duration_s", "truth"}


def _num(v: Any, src: str, key: str) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise ScenarioError(src, key, f"expected a finite number, got {v!r}")
    return float(v)


def _range(v: Any, src: str, key: str) -> Range:
    if isinstance(v, list):
        if len(v) != 2:
            raise ScenarioError(src, key, f"expected a number or [lo, hi], got {v!r}")
        lo, hi = _num(v[0], src, key), _num(v[1], src, key)
        if lo > hi:
            raise ScenarioError(src, key, f"range [lo, hi] needs lo <= hi, got {v!r}")
        return Range(lo, hi)
    x = _num(v, src, key)
    return Range(x, x)


def _start(t: Any, src: str, key: str, heading: bool, default: Start | None) -> Start:
    if t is None:
        if default is None:
            raise ScenarioError(src, key, "missing (a table {x = ..., y = ...%s})" % (", heading_deg = ..." if heading else ""))
        return default
    if not isinstance(t, dict):
        raise ScenarioError(src, key, f"expected a table, got {type(t).__name__}")
    allowed = {"x", "y", "heading_deg"} if heading else {"x", "y"}
    for k in t:
        if k not in allowed:
            raise ScenarioError(src, f"{key}.{k}", f"unknown key (expected one of: {', '.join(sorted(allowed))})")
    for k in ("x", "y"):
        if k not in t:
            raise ScenarioError(src, f"{key}.{k}", "missing")
    h = _range(t.get("heading_deg", 0.0), src, f"{key}.heading_deg")
    return Start(_range(t["x"], src, f"{key}.x"), _range(t["y"], src, f"{key}.y"), h)


def _table(t: Any, src: str, key: str, allowed: set) -> dict:
    if not isinstance(t, dict):
        raise ScenarioError(src, key, f"expected a table, got {type(t).__name__}")
    for k in t:
        if k not in allowed:
            raise ScenarioError(src, f"{key}.{k}", f"unknown key (expected one of: {', '.join(sorted(allowed))})")
    return t


def _section(data: dict, name: str, src: str, allowed: set) -> dict:
    return _table(data.get(name, {}), src, name, allowed)


def _truth(v: Any, src: str, key: str, module_names) -> str:
    if v != NO_INTENTION and v not in module_names:
        raise ScenarioError(src, key, f"unknown module {v!r} (expected one of: {', '.join(module_names)}, or 'none')")
    return v


def _behaviour(t: dict, src: str, key: str, module_names, truth: str, duration: float) -> Phase:
    """The controller keys of ``t`` (a [performer] or phase table) as a Phase pursuing ``truth``."""
    if "controller" not in t:
        raise ScenarioError(src, f"{key}.controller", "missing")
    ctrl = t["controller"]
    if not isinstance(ctrl, str):
        raise ScenarioError(src, f"{key}.controller", f"expected a string, got {ctrl!r}")
    kind, _, task = ctrl.partition(":")
    if kind in ("smooth", "learned"):
        if task not in module_names:
            raise ScenarioError(src, f"{key}.controller", f"unknown module {task!r} in {ctrl!r} (expected one of: {', '.join(module_names)})")
    elif ctrl not in ("waypoints",) + AIMLESS_CONTROLLERS:
        raise ScenarioError(src, f"{key}.controller", f"expected 'smooth:TASK', 'learned:TASK', 'waypoints', 'still' or 'wander', got {ctrl!r}")
    if (truth == NO_INTENTION) != (ctrl in AIMLESS_CONTROLLERS):
        raise ScenarioError(src, f"{key}.controller", f"{ctrl!r} does not fit truth {truth!r} (truth 'none' goes with "
                            "'still' or 'wander', and only with those)")
    speed_scale = _num(t.get("speed_scale", 1.0), src, f"{key}.speed_scale")
    if not 0.0 < speed_scale <= 3.0:
        raise ScenarioError(src, f"{key}.speed_scale", f"expected 0 < speed_scale <= 3, got {speed_scale}")
    waypoints: list[tuple[float, float, float]] = []
    speed = 0.5
    if ctrl == "waypoints":
        wps = t.get("waypoints")
        if wps is None:
            raise ScenarioError(src, f"{key}.waypoints", "missing (required for controller = 'waypoints')")
        if not isinstance(wps, list) or not wps:
            raise ScenarioError(src, f"{key}.waypoints", "expected a non-empty array of [x, y, heading_deg]")
        f = FieldSpec()
        for i, w in enumerate(wps):
            wkey = f"{key}.waypoints[{i}]"
            if not isinstance(w, list) or len(w) != 3:
                raise ScenarioError(src, wkey, f"expected [x, y, heading_deg], got {w!r}")
            wp = tuple(_num(c, src, wkey) for c in w)
            if abs(wp[0]) > f.length / 2 - f.robot_radius or abs(wp[1]) > f.width / 2 - f.robot_radius:
                raise ScenarioError(src, wkey, f"({wp[0]}, {wp[1]}) m is outside the field")
            waypoints.append(wp)
        speed = _num(t.get("speed", 0.5), src, f"{key}.speed")
        if not 0.0 < speed <= 2.0:
            raise ScenarioError(src, f"{key}.speed", f"expected 0 < speed <= 2 m/s, got {speed}")
    elif ctrl == "wander":
        speed = _num(t.get("speed", 0.3), src, f"{key}.speed")
        if not 0.0 < speed <= 1.0:
            raise ScenarioError(src, f"{key}.speed", f"expected 0 < speed <= 1 m/s, got {speed}")
        if "waypoints" in t:
            raise ScenarioError(src, f"{key}.waypoints", "only for controller = 'waypoints'")
    else:
        for k in ("waypoints", "speed"):
            if k in t:
                raise ScenarioError(src, f"{key}.{k}", "only for controller = 'waypoints'" + (" or 'wander'" if k == "speed" else ""))
    return Phase(ctrl, truth, duration, speed_scale, speed, tuple(waypoints))


def _performer(t: Any, src: str, key: str, module_names, top_truth: Any, top_has_truth: bool) -> PerformerSpec:
    """One [performer] or [[performers]] table. ``top_truth``: the file's truth (single performer)."""
    t = _table(t, src, key, _PERFORMER)
    start = _start(t.get("start"), src, f"{key}.start", True, None)
    own_truth = "truth" in t
    if key == "performer" and own_truth:
        raise ScenarioError(src, f"{key}.truth", "the truth of [performer] is the top-level truth (or its last phase's)")
    if "phases" not in t:
        if own_truth:
            truth = _truth(t["truth"], src, f"{key}.truth", module_names)
        elif top_has_truth:
            truth = _truth(top_truth, src, "truth", module_names)
        else:
            raise ScenarioError(src, "truth" if key == "performer" else f"{key}.truth", "missing")
        return PerformerSpec(start, (_behaviour(t, src, key, module_names, truth, math.inf),))
    for k in _BEHAVIOUR:
        if k in t:
            raise ScenarioError(src, f"{key}.{k}", "goes into each of the phases when there are phases")
    phases_raw = t["phases"]
    if not isinstance(phases_raw, list) or not phases_raw:
        raise ScenarioError(src, f"{key}.phases", "expected a non-empty array of tables ([[performer.phases]])")
    if top_has_truth and top_truth == NO_INTENTION:
        raise ScenarioError(src, "truth", "'none' cannot be combined with phases (the truth is the last phase's)")
    phases = []
    for i, ph in enumerate(phases_raw):
        pkey = f"{key}.phases[{i}]"
        ph = _table(ph, src, pkey, _PHASE)
        for k in ("duration_s", "truth"):
            if k not in ph:
                raise ScenarioError(src, f"{pkey}.{k}", "missing")
        d = _num(ph["duration_s"], src, f"{pkey}.duration_s")
        if not 0.0 < d <= 120.0:
            raise ScenarioError(src, f"{pkey}.duration_s", f"expected 0 < duration_s <= 120, got {d}")
        truth = _truth(ph["truth"], src, f"{pkey}.truth", module_names)
        if i == len(phases_raw) - 1 and truth == NO_INTENTION:
            raise ScenarioError(src, f"{pkey}.truth", "the last phase's truth is the scenario's: 'none' cannot be combined with phases")
        phases.append(_behaviour(ph, src, pkey, module_names, truth, d))
    spec = PerformerSpec(start, tuple(phases), phased=True)
    if top_has_truth and key == "performer" and top_truth != spec.truth:
        raise ScenarioError(src, "truth", f"{top_truth!r} is not the last phase's truth {spec.truth!r}")
    if own_truth and t["truth"] != spec.truth:
        raise ScenarioError(src, f"{key}.truth", f"{t['truth']!r} is not the last phase's truth {spec.truth!r}")
    return spec


def scenario_from_dict(data: dict, source: str = "<dict>", module_names: tuple[str, ...] | None = None) -> Scenario:
    """Validate a parsed scenario document (see the module docstring)."""
    if module_names is None:
        from inference.modules import MODULE_NAMES as module_names
    src = source
    if not isinstance(data, dict):
        raise ScenarioError(src, "<file>", "expected a TOML table")
    for k in data:
        if k not in _TOP:
            raise ScenarioError(src, k, f"unknown key (expected one of: {', '.join(sorted(_TOP))})")
    if "name" not in data:
        raise ScenarioError(src, "name", "missing")
    name = data["name"]
    if not isinstance(name, str) or not name:
        raise ScenarioError(src, "name", f"expected a non-empty string, got {name!r}")
    if "performer" in data and "performers" in data:
        raise ScenarioError(src, "performers", "give either [performer] or [[performers]], not both")
    if "performers" in data:
        if "truth" in data:
            raise ScenarioError(src, "truth", "with [[performers]] each performer has its own truth")
        raw = data["performers"]
        if not isinstance(raw, list) or not raw:
            raise ScenarioError(src, "performers", "expected a non-empty array of tables ([[performers]])")
        if len(raw) > MAX_PERFORMERS:
            raise ScenarioError(src, "performers", f"at most {MAX_PERFORMERS} performers, got {len(raw)}")
        performers = tuple(_performer(t, src, performer_key(i, len(raw)), module_names, None, False)
                           for i, t in enumerate(raw))
        two_radii = 2.0 * FieldSpec().robot_radius
        for i in range(len(performers)):
            for j in range(i):
                gap = _box_gap(performers[i].start, performers[j].start)
                if gap < two_radii:
                    raise ScenarioError(src, f"{performer_key(i, len(raw))}.start",
                                        f"overlaps {performer_key(j, len(raw))}.start (the boxes come {gap:.2f} m close, "
                                        f"need {two_radii:.2f} m: two robot radii)")
    elif "performer" in data:
        performers = (_performer(data["performer"], src, "performer", module_names, data.get("truth"), "truth" in data),)
    else:
        raise ScenarioError(src, "performer", "missing")
    phased = any(p.phased for p in performers)
    if "duration_s" in data:
        duration = _num(data["duration_s"], src, "duration_s")
        if not 0.0 < duration <= 120.0:
            raise ScenarioError(src, "duration_s", f"expected 0 < duration_s <= 120, got {duration}")
    elif phased:
        duration = max(p.last_phase_start_s + p.phases[-1].duration_s for p in performers)
        if duration > 120.0:
            raise ScenarioError(src, "duration_s", f"the phases add up to {duration} s (at most 120)")
    else:
        raise ScenarioError(src, "duration_s", "missing")
    for i, p in enumerate(performers):
        if p.phased and p.last_phase_start_s >= duration:
            raise ScenarioError(src, "duration_s", f"{duration} s ends before the last phase of "
                                f"{performer_key(i, len(performers))} starts ({p.last_phase_start_s} s)")
    kw: dict[str, Any] = {}
    defaults = Scenario("", "", 1.0, performers)
    for sect, heading in (("ball", False), ("observer", True), ("teammate1", False), ("teammate2", False)):
        t = _section(data, sect, src, {"start"})
        kw[sect] = _start(t.get("start"), src, f"{sect}.start", heading, getattr(defaults, sect))
    noise = _section(data, "noise", src, {"detection_px", "drop_rate"})
    det = _num(noise.get("detection_px", 1.0), src, "noise.detection_px")
    if not 0.0 <= det <= 50.0:
        raise ScenarioError(src, "noise.detection_px", f"expected 0 <= detection_px <= 50, got {det}")
    drop = _num(noise.get("drop_rate", 0.0), src, "noise.drop_rate")
    if not 0.0 <= drop < 1.0:
        raise ScenarioError(src, "noise.drop_rate", f"expected 0 <= drop_rate < 1, got {drop}")
    sc = Scenario(name, performers[0].truth, duration, performers, detection_px=det, drop_rate=drop, source=src, **kw)
    sc.sample_scene(random.Random(0))  # refuses impossible poses, naming the field
    return sc


def load_scenario(path: str | Path, module_names: tuple[str, ...] | None = None) -> Scenario:
    """Read and validate one scenario file."""
    path = Path(path)
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise ScenarioError(str(path), "<file>", f"cannot read: {exc.strerror or exc}") from None
    try:
        data = tomllib.loads(raw.decode("utf-8"))
    except (UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
        raise ScenarioError(str(path), "<file>", f"not valid TOML: {exc}") from None
    return scenario_from_dict(data, str(path), module_names)


def table2_scenarios() -> list[tuple[str, Scenario]]:
    """The shipped Table 2 rows: (row label, scenario)."""
    return [(label, load_scenario(SCENARIO_DIR / f"{stem}.toml")) for label, stem in TABLE2_ROWS]


# --------------------------------------------------------------------------------------------
# The trial runner
# --------------------------------------------------------------------------------------------

import logging  # noqa: E402

log = logging.getLogger(__name__)

FRAME_RATE_HZ = 30.0
#: A pass is complete when the ball centre comes this close to the teammate's centre (m).
PASS_REACH_M = 0.45
#: The demonstration ends this long after its task was achieved (s).
AFTER_SUCCESS_S = 0.0


def waypoint_twist(pose: Pose2D, target: tuple[float, float, float], speed: float,
                   max_turn: float = 1.5) -> tuple["object", float]:
    """Robot-frame twist driving ``pose`` straight toward waypoint ``target`` (x m, y m, heading
    deg) at ``speed`` m/s while turning toward the waypoint's heading (rad/s, proportional).
    Returns (Twist, distance to the waypoint in m)."""
    from robot.kinematics import Twist

    dx, dy = target[0] - pose.x, target[1] - pose.y
    dist = math.hypot(dx, dy)
    v = min(speed, 2.0 * dist)  # slow down on arrival
    c, s = math.cos(pose.heading), math.sin(pose.heading)
    vx, vy = (c * dx + s * dy) / max(dist, 1e-9) * v, (-s * dx + c * dy) / max(dist, 1e-9) * v
    err = math.atan2(math.sin(math.radians(target[2]) - pose.heading), math.cos(math.radians(target[2]) - pose.heading))
    return Twist(vx, vy, max(-max_turn, min(max_turn, 2.5 * err))), dist


class WaypointController:
    """A performer the observer never learned: it drives through the given waypoints (field
    frame, privileged pose), at ``speed`` m/s, then stops."""

    def __init__(self, waypoints, speed: float, reach_m: float = 0.04):
        self.waypoints, self.speed, self.reach_m = list(waypoints), speed, reach_m
        self.i = 0

    def command(self, pose: Pose2D):
        from robot.kinematics import Twist

        while self.i < len(self.waypoints):
            last = self.i == len(self.waypoints) - 1
            tw, dist = waypoint_twist(pose, self.waypoints[self.i], self.speed)
            if dist > (0.03 if last else self.reach_m):
                return tw
            self.i += 1
        return Twist()


def observer_twist(frame, intr, deadband_rad: float = math.radians(10.0), gain: float = 2.5,
                   max_turn: float = 1.2):
    """The observer keeps the performer in view (section 4.1): it turns toward the performer's
    track when it drifts more than ``deadband_rad`` off the image centre (so the rest of the scene
    stays in view too); it stays still when it sees no performer. A robot-frame Twist (rad/s)."""
    from inference.view import azimuth_of_column
    from robot.kinematics import Twist

    perf = [t for t in frame.of("performer") if t.status.value in ("confirmed", "coasting")]
    if not perf:
        return Twist()
    t = min(perf, key=lambda t: t.since_seen_s)
    az = azimuth_of_column(t.u, intr)
    if abs(az) <= deadband_rad:
        return Twist()
    err = az - math.copysign(deadband_rad, az)
    return Twist(0.0, 0.0, max(-max_turn, min(max_turn, gain * err)))


def make_observer_controller(intr, mount):
    """THE observer's controller in every trial, the one place to swap it: a callable
    ``(engine, tracks, estimates, dt) -> Twist`` (robot frame; ``engine`` the proposed
    :class:`inference.intention.IntentionEngine`, ``tracks`` the observer's TrackFrame of this
    frame, ``estimates`` the engine's IntentionEstimates of it, ``dt`` s to the next frame), called
    once per frame after inference; the runner keeps its last twist as ``observer_cmd`` and gives
    it to the engine as its odometry. Now: :class:`inference.watching.WatchController` (keep the
    performer and the leading candidates' objects in view, look for a lost performer where the
    memory has it, sweep, keep clear of bodies)."""
    from inference.watching import WatchController
    from robot.kinematics import Twist

    watcher = WatchController(2.0 * math.atan2(intr.width / 2.0, intr.fx))

    def control(engine, tracks, estimates, dt):
        t = watcher.step(engine, estimates, dt)
        return Twist(t.vx, t.vy, t.wz)

    return control


@dataclass
class MethodResult:
    """How one method did for one performer in one trial: ``final`` intention at the end (None =
    unknown), ``success`` (``final`` is the truth; for truth "none": unknown), ``time_to_correct_s``
    (first frame naming the truth, s from the start; None if never), ``stability`` (fraction of
    the second half's frames naming the truth), ``switch_latency_s`` (phases only: s from the
    start of the last phase to the first frame naming its truth; None if never or no phases),
    ``probabilities`` (at the end, over the modules and "none": :func:`intention_probabilities`)."""

    final: str | None
    success: bool
    time_to_correct_s: float | None
    stability: float
    switch_latency_s: float | None = None
    probabilities: dict | None = None
    probabilities_published: bool = False  # the inference published them (else derived from g)
    #: s from the performer's first move (its true position MOVE_M from its start) to the first
    #: frame naming the truth; None if never named or it never moved. Before it moves, no
    #: method that presumes nothing can know more than "unknown".
    time_from_move_s: float | None = None


@dataclass
class PerformerResult:
    """One performer of a trial: its robot name, truth, per-method result, and whether its last
    phase's task was achieved (a shot or pass: it then stands and its answers stop counting; a
    go-to task: it arrived, by the module's own reward event, and the demonstration goes on;
    at the ball it stands from then on)."""

    robot: str
    truth: str
    methods: dict[str, MethodResult]
    task_done: bool
    #: Share of the frames while the task was under way (a go-to task: until the performer arrived;
    #: after that it stands, which shows nothing of where it went) in which the proposed method
    #: had (seen or remembered) every object of the truth's module with the performer in view:
    #: 0 = the observer never saw the performer pursue it with what it needs. None for truth
    #: "none".
    evidence_share: float | None = None


@dataclass
class TrialResult:
    """One trial. ``truth``, ``methods`` and ``task_done`` are the first performer's; every
    performer's are in ``performers``."""

    scenario: str
    truth: str
    seed: int
    duration_s: float
    task_done: bool
    methods: dict[str, MethodResult]
    series: dict | None = None  # t, V, g per method, intention per method (when recorded)
    dropped: dict = field(default_factory=dict)
    performers: list[PerformerResult] = field(default_factory=list)
    #: The smallest gap (m) between the observer's body and any other body (every robot, each
    #: teammate, the ball) over the trial, surface to surface, from the simulator's ground truth
    #: (scoring only: :func:`body_gap`); at or below :data:`CONTACT_M` the observer touched it.
    observer_gap_m: float | None = None
    #: The body of that smallest gap ("performer", "teammate1", "ball", ...).
    observer_gap_to: str | None = None
    #: Every contact of the observer with another body (:class:`ContactLog`'s records).
    observer_touches: list = field(default_factory=list)


#: A gap (m, surface to surface) at or below this is a contact: the bodies touch (the physics
#: keeps rigid bodies from overlapping, so touching bodies read a few mm apart at most).
CONTACT_M = 0.01
#: A body moving faster than this (m/s) toward another is moving toward it (scoring only).
MOVING_M_S = 0.05


def body_gaps(state, robot: str = "observer") -> list[tuple[float, str, tuple[float, float]]]:
    """Every other body of ``state`` (a :class:`sim_backend.state.WorldState`: every other robot,
    each teammate, the ball) as (surface-to-surface gap to ``robot``'s body in m, its name, its
    centre in the field frame); empty without ``robot``. Ground truth, for scoring only."""
    me = state.robots.get(robot)
    if me is None:
        return []
    f = state.field
    others = [(name, (p.x, p.y), f.robot_radius) for name, p in state.robots.items() if name != robot]
    others += [(name, xy, f.teammate_radius) for name, xy in state.teammates.items()]
    others.append(("ball", state.ball, f.ball_radius))
    return [(math.hypot(xy[0] - me.x, xy[1] - me.y) - r - f.robot_radius, name, xy) for name, xy, r in others]


def body_gap(state, robot: str = "observer") -> tuple[float, str] | None:
    """The smallest gap of :func:`body_gaps` (m) and which body; None when there is no other
    body."""
    gaps = [(g, name) for g, name, _ in body_gaps(state, robot)]
    return min(gaps) if gaps else None


def speed_toward(before: tuple[float, float], now: tuple[float, float], dt: float, xy: tuple[float, float]) -> float:
    """The speed (m/s) toward the point ``xy`` of a body that moved from ``before`` to ``now`` in
    ``dt`` s (any common floor frame, m): its displacement along the line from ``now`` to
    ``xy``; 0 when ``dt`` or that line is too short to tell. Scoring only."""
    d = math.hypot(xy[0] - now[0], xy[1] - now[1])
    if dt <= 1e-6 or d <= 1e-9:
        return 0.0
    return ((now[0] - before[0]) * (xy[0] - now[0]) + (now[1] - before[1]) * (xy[1] - now[1])) / (d * dt)


class ContactLog:
    """The observer's contacts over a trial (scoring only): each time a body's gap first falls to
    :data:`CONTACT_M`, a record of the ``body``, ``t_s``, the observer's ground speed toward it
    (``observer_toward_m_s``, from its true positions over the last ``window_s``) and
    ``observer_moving_toward`` (that speed above :data:`MOVING_M_S`: False means the body came to
    an observer that stood or moved away, e.g. a performer, which does not know it is there)."""

    def __init__(self, window_s: float = 0.2):
        from collections import deque

        self.window_s = float(window_s)
        self.touches: list[dict] = []
        self._history = deque()  # (t, x, y) of the observer
        self._touching: set[str] = set()

    def update(self, state, t: float, robot: str = "observer") -> None:
        me = state.robots.get(robot)
        if me is None:
            return
        h = self._history
        h.append((t, me.x, me.y))
        while len(h) > 2 and t - h[1][0] >= self.window_s:
            h.popleft()
        for gap, name, xy in body_gaps(state, robot):
            touching = gap <= CONTACT_M
            if touching and name not in self._touching:
                t0, x0, y0 = h[0]
                toward = speed_toward((x0, y0), (me.x, me.y), t - t0, xy)
                self.touches.append({"body": name, "t_s": round(t, 3), "observer_toward_m_s": round(toward, 3),
                                     "observer_moving_toward": toward > MOVING_M_S})
            (self._touching.add if touching else self._touching.discard)(name)


def expected_answer(truth: str) -> str | None:
    """The answer that is right for ``truth``: the module, or None (unknown) for "none"."""
    return None if truth == NO_INTENTION else truth


def _score(times: list[float], answers: list[str | None], truth: str) -> MethodResult:
    if not times:
        return MethodResult(None, truth == NO_INTENTION, None, 0.0)
    want = expected_answer(truth)
    first = next((t for t, a in zip(times, answers) if a == want), None)
    half = times[-1] / 2.0
    second = [a for t, a in zip(times, answers) if t >= half]
    stab = sum(a == want for a in second) / len(second) if second else 0.0
    return MethodResult(answers[-1], answers[-1] == want, first, stab)


def switch_latency(times: list[float], answers: list[str | None], truth: str, phase_start_s: float) -> float | None:
    """Seconds from ``phase_start_s`` (the start of the last phase) to the first frame at or after
    it whose answer names ``truth``; None if no such frame."""
    want = expected_answer(truth)
    return next((t - phase_start_s for t, a in zip(times, answers) if t >= phase_start_s - 1e-9 and a == want), None)


def intention_probabilities(estimate, names) -> dict[str, float]:
    """P(intention) at one frame over ``names`` (the modules) and "none", from one estimate (None:
    nothing seen, so all on "none"). If the estimate publishes ``probabilities`` (module -> p),
    those, with "none" the rest up to 1. Otherwise derived from the reliabilities g: weight g_i
    for each module and 1 - max g for "none", normalised (all g at 0: certainly unknown; a module
    at g = 1: nothing on "none")."""
    if estimate is None:
        return {**{n: 0.0 for n in names}, NO_INTENTION: 1.0}
    probs = getattr(estimate, "probabilities", None)
    if isinstance(probs, dict) and probs:
        p = {n: max(0.0, float(probs.get(n, 0.0) or 0.0)) for n in names}
        total = sum(p.values())
        if total > 1.0:
            p = {n: v / total for n, v in p.items()}
            total = 1.0
        p[NO_INTENTION] = 1.0 - total
        return p
    g = {n: max(0.0, min(1.0, float(estimate.g.get(n, 0.0) or 0.0))) for n in names}
    w = dict(g)
    w[NO_INTENTION] = 1.0 - max(g.values(), default=0.0)
    total = sum(w.values())
    return {n: v / total for n, v in w.items()} if total > 0 else {**{n: 0.0 for n in names}, NO_INTENTION: 1.0}


def performer_robot_names(n: int) -> tuple[str, ...]:
    """World robot names of ``n`` performers: "performer", then "performer2", "performer3", ..."""
    return ("performer",) + tuple(f"performer{i + 1}" for i in range(1, n))


def _in_colours(frame, colours: dict[str, str]):
    """A geometric camera frame with every robot's detection named by the colour it wears."""
    import dataclasses

    if all(colours.get(d.name, d.name) == d.name for d in frame.detections):
        return frame
    return dataclasses.replace(frame, detections=tuple(
        dataclasses.replace(d, name=colours.get(d.name, d.name)) for d in frame.detections))


class TrackMatcher:
    """Which performer each performer-coloured track is, for SCORING only: from the simulator's
    ground truth (where each performer really appears in the observer's image). Each frame the
    usable tracks are matched one-to-one, nearest first (within ``max_px``), to the performers in
    view; a track keeps its last match while its performer is out of view."""

    def __init__(self, robots: tuple[str, ...], max_px: float = 60.0):
        self.robots, self.max_px = robots, max_px
        self.owner: dict[int, str] = {}

    def update(self, tracks, truth_frame) -> None:
        seen = {d.name: d for d in truth_frame.detections if d.name in self.robots}
        perf = [t for t in tracks.of("performer") if t.status.value in ("confirmed", "coasting", "tentative")]
        pairs = sorted((math.hypot(t.u - d.u, t.bottom - d.bottom), t.track_id, name)
                       for t in perf for name, d in seen.items())
        used_t, used_r = set(), set()
        for dist, tid, name in pairs:
            if dist > self.max_px or tid in used_t or name in used_r:
                continue
            self.owner[tid] = name
            used_t.add(tid), used_r.add(name)

    def estimate_of(self, robot: str, estimates):
        """The estimate of ``robot``: of the tracks matched to it, the oldest (the longest-lived)."""
        return _main_estimate([e for e in estimates if self.owner.get(e.track_id) == robot])


def run_trial(scenario: Scenario, seed: int, *, camera: str = "geometric", modules=None, record: bool = False,
              noise_scale: float = 1.0, drop_rate: float | None = None, config=None, probe=None) -> TrialResult:
    """One demonstration of ``scenario`` watched by the observer; both methods on the same tracks.

    Each performer's controller (phase after phase) drives the World by twist (fast); the
    observer watches at 30 Hz through its rendered camera (``camera="rendered"``) or the
    geometric path (``"geometric"``), with the scenario's detection noise (x ``noise_scale``) and
    frame drops (``drop_rate`` overrides the scenario's), through perception (detector + tracker)
    into the proposed engine and the baseline (each gives one estimate per performer-coloured
    track), and moves by :func:`make_observer_controller`. With several performers the tracks are
    matched to them by :class:`TrackMatcher` for scoring. A performer whose last phase's task is
    achieved stands from then on and its answers stop counting; the trial ends when every
    performer is done, or at ``duration_s``. The same ``seed`` gives the same trial.

    ``probe``: an optional diagnostic callable ``probe(state, tracks, engine, baseline)`` called
    every frame after both methods stepped (``state``: the world's TRUE state at the frame). It
    may only read; the methods never see anything from it (benchmarks/bench_estimation.py uses it
    to compare the estimated views with the performer's true view)."""
    import numpy as np

    from inference.artifact import load_artifact
    from inference.baseline import TransitionBaseline
    from inference.intention import IntentionEngine
    from intentbot.experiments.performers import make_performer_controller
    from perception.pipeline import Perception, robot_size_of
    from robot.config import load_config
    from robot.kinematics import Twist
    from sim_backend.geometric_camera import measure
    from sim_backend.world import World

    if camera not in ("geometric", "rendered"):
        raise ValueError(f"camera must be 'geometric' or 'rendered', got {camera!r}")
    modules = modules if modules is not None else load_artifact()
    cfg = config or load_config()
    intr, mount = cfg.intrinsics(), cfg.mount()
    rng = random.Random(seed)
    scene = scenario.sample_scene(rng)
    layout = scene.world
    np_rng = np.random.default_rng(seed)
    drops = scenario.drop_rate if drop_rate is None else drop_rate
    perception = Perception(cfg.perception.colors, intr, noise_px=scenario.detection_px * noise_scale,
                            drop_rate=drops, rng=np_rng, robot_size=robot_size_of(cfg))
    engine = IntentionEngine(modules, beta=cfg.inference.beta, mount=mount, intr=intr,
                             memory_s=cfg.inference.memory_s, landmark_memory_s=cfg.inference.landmark_memory_s,
                             stall_s=cfg.inference.stall_s,
                             heading_mode=cfg.inference.heading)
    baseline = TransitionBaseline(modules, mount=mount, intr=intr)
    observe = make_observer_controller(intr, mount)

    specs = scenario.performers
    robots = performer_robot_names(len(specs))
    colours = {r: "performer" for r in robots[1:]}
    world = World(layout=layout, robots=("performer", "observer") + robots[1:], robot_colors=colours)
    for r, pose in zip(robots[1:], scene.performers[1:]):
        world.set_robot_pose(r, pose)
    matcher = TrackMatcher(robots) if len(specs) > 1 else None

    def controller(k: int, ph: int):
        return make_performer_controller(specs[k].phases[ph], modules, mount, intr, random.Random(f"{seed}:{robots[k]}:{ph}"))

    phase = [0] * len(specs)
    ctrls = [controller(k, 0) for k in range(len(specs))]
    observer_cmd = None  # the observer's own twist since the last frame: its odometry (None before the first)
    done_at: list[float | None] = [None] * len(specs)
    moved_at: list[float | None] = [None] * len(specs)  # the first move (ground truth, scoring only)
    # Frames while the task is under way (before a go-to's arrival), and of those the frames in
    # which the value method had the truth module's objects: after a go-to's arrival the
    # performer stands, which shows nothing of where it was going.
    task_frames = [0] * len(specs)
    had_objects = [0] * len(specs)
    start_xy = [None] * len(specs)
    reached = [False] * len(specs)  # a go-to task's arrival (the demonstration goes on)
    # A performer that reached the BALL stands from then on: driving on, it would push the ball
    # along (the learned GoToBall does), which is a dribble, another behaviour. One that reached
    # a goal drives on as its controller will: that moves nothing but itself, at its goal.
    arrivals = [_is_arrival(modules, spec.truth) for spec in specs]
    stands = [arrivals[k] and modules.spec(spec.truth).reward.get("event") == "ball_reached"
              for k, spec in enumerate(specs)]
    cam = None
    if camera == "rendered":
        from sim_backend.sim_camera import RenderedCamera

        cam = RenderedCamera(world, "observer", intr, mount)
    steps_per_frame = max(1, round(1.0 / (FRAME_RATE_HZ * world.time_step)))
    n_frames = int(round(scenario.duration_s * FRAME_RATE_HZ))
    methods = ("value", "transition")
    times: list[list[float]] = [[] for _ in specs]
    answers = [{m: [] for m in methods} for _ in specs]
    last_est = [{m: None for m in methods} for _ in specs]
    series = {"t": [], "V": {n: [] for n in modules.names}, "g": {n: [] for n in modules.names},
              "intention": {"value": [], "transition": []}} if record else None
    closest: tuple[float, str] | None = None  # the observer's smallest gap to a body (scoring only)
    contacts = ContactLog()
    try:
        for i in range(n_frames):
            state = world.snapshot()
            t = world.time
            gap = body_gap(state)
            if gap is not None and (closest is None or gap < closest):
                closest = gap
            contacts.update(state, t)
            for k in range(len(specs)):
                pose = state.robots[robots[k]]
                if start_xy[k] is None:
                    start_xy[k] = (pose.x, pose.y)
                elif moved_at[k] is None and math.hypot(pose.x - start_xy[k][0], pose.y - start_xy[k][1]) >= MOVE_M:
                    moved_at[k] = t
            # The performers act.
            for k, spec in enumerate(specs):
                if done_at[k] is not None or (reached[k] and stands[k]):
                    world.set_robot_twist(robots[k], Twist())
                    continue
                ph = spec.phase_at(t)
                if ph != phase[k]:
                    phase[k], ctrls[k] = ph, controller(k, ph)
                world.set_robot_twist(robots[k], ctrls[k].command(state, robots[k], i))
            # The observer sees.
            truth_frame = measure(state, "observer", mount, intr, stamp=t, seq=i)
            frame = cam.capture() if cam is not None else _in_colours(truth_frame, colours)
            _, tracks = perception.process(frame)
            ests = {"value": engine.step(tracks, observer_cmd), "transition": baseline.step(tracks)}
            if probe is not None:
                probe(state, tracks, engine, baseline)
            if matcher is not None:
                matcher.update(tracks, truth_frame)
            for k in range(len(specs)):
                if done_at[k] is not None:
                    continue
                times[k].append(t)
                for m in methods:
                    e = _main_estimate(ests[m]) if matcher is None else matcher.estimate_of(robots[k], ests[m])
                    e = believed_estimate(e, last_est[k][m], t, engine.forget_after_s)
                    last_est[k][m] = e
                    answers[k][m].append(e.intention if e else None)
                    if m == "value" and not reached[k]:
                        task_frames[k] += 1
                        if e is not None and e.track_id in engine.robots and specs[k].truth in engine.objects:
                            had_objects[k] += engine.objects[specs[k].truth] <= engine.robots[e.track_id].estimator.last_observed
            if series is not None and done_at[0] is None:
                value = last_est[0]["value"]
                series["t"].append(t)
                for n in modules.names:
                    series["V"][n].append(value.values[n] if value else None)
                    series["g"][n].append(value.g[n] if value else None)
                series["intention"]["value"].append(answers[0]["value"][-1])
                series["intention"]["transition"].append(answers[0]["transition"][-1])
            observer_cmd = observe(engine, tracks, ests["value"], 1.0 / FRAME_RATE_HZ)
            world.set_robot_twist("observer", observer_cmd)
            world.step(steps_per_frame)
            for k, spec in enumerate(specs):
                if done_at[k] is None and spec.phase_at(t) == len(spec.phases) - 1:
                    if _task_done(world, spec.truth, layout):
                        done_at[k] = world.time
                    elif not reached[k] and arrivals[k]:
                        reached[k] = _arrived(modules, spec.truth, world, robots[k])
            if all(d is not None and world.time >= d + AFTER_SUCCESS_S for d in done_at):
                break
    finally:
        if cam is not None:
            cam.close()
        world.close()
    results = []
    for k, spec in enumerate(specs):
        per = {}
        for m in methods:
            r = _score(times[k], answers[k][m], spec.truth)
            if spec.phased:
                r.switch_latency_s = switch_latency(times[k], answers[k][m], spec.truth, spec.last_phase_start_s)
            r.probabilities = intention_probabilities(last_est[k][m], modules.names)
            if r.time_to_correct_s is not None and moved_at[k] is not None:
                r.time_from_move_s = max(0.0, r.time_to_correct_s - moved_at[k])
            published = getattr(last_est[k][m], "probabilities", None)
            r.probabilities_published = isinstance(published, dict) and bool(published)
            per[m] = r
        share = (round(had_objects[k] / task_frames[k], 4) if task_frames[k] else 0.0) if spec.truth in engine.objects else None
        results.append(PerformerResult(robots[k], spec.truth, per, done_at[k] is not None or reached[k], share))
    dropped = {"value": dict(engine.dropped), "transition": dict(baseline.dropped)}
    all_times = [x for ts in times for x in ts]
    return TrialResult(scenario.name, scenario.truth, seed, max(all_times) if all_times else 0.0, results[0].task_done,
                       results[0].methods, series, dropped, results,
                       round(closest[0], 4) if closest else None, closest[1] if closest else None,
                       contacts.touches)


def believed_estimate(now, last, t: float, hold_s: float):
    """What the observer believes of a performer at ``t`` (s): its estimate of this frame
    ``now``, or, while the performer is out of view (None this frame: it turned away, or the
    performer is behind something), the ``last`` one while it is at most ``hold_s`` old (the
    engine remembers a performer that long). None when there is neither."""
    if now is not None:
        return now
    return last if last is not None and t - last.stamp <= hold_s else None


def _main_estimate(ests):
    """The estimate of THE performer when perception briefly splits it into several tracks:
    the one with the oldest track id (the longest-lived)."""
    return min(ests, key=lambda e: e.track_id) if ests else None


#: How far (m) a performer's true position must get from its start to count as its first move.
MOVE_M = 0.05

def _is_arrival(modules, truth: str) -> bool:
    """Whether ``truth``'s task is achieved by the performer arriving somewhere (its module's
    reward event is one of :data:`inference.intention.SELF_ARRIVALS`, the engine's one
    definition): counted as done, but the demonstration goes on."""
    from inference.intention import SELF_ARRIVALS

    return truth in modules.names and modules.spec(truth).reward.get("event") in SELF_ARRIVALS


def _arrived(modules, truth: str, world, robot: str) -> bool:
    """Whether ``robot`` achieved the go-to task ``truth`` now, by the module's own reward event."""
    from intentbot.experiments.learning_env import task_outcome

    return task_outcome(modules.spec(truth), world.snapshot(), robot) == "success"


def _task_done(world, truth: str, layout: WorldLayout) -> bool:
    """Whether the performer achieved ``truth``'s task (ends the demonstration)."""
    if truth in ("ShootBlue", "ShootYellow"):
        return world.ball_in_goal() == ("blue_goal" if truth == "ShootBlue" else "yellow_goal")
    if truth.startswith("PassToTeammate"):
        mate = layout.teammate1 if truth.endswith("1") else layout.teammate2
        bx, by = world.ball_position()
        return math.hypot(bx - mate[0], by - mate[1]) < PASS_REACH_M
    return False
