"""The per-robot intention inference engine (the proposed method, paper sections 2.4 and 3.1).

Each frame of the observer's own tracks goes through, for every observed performer (one
performer-coloured track id each):

0. the observer's memory (:mod:`inference.memory`): every object it sees now is put in its own
   frame, everything it saw before is moved by its own motion (the ``ego_motion`` given to
   :meth:`IntentionEngine.step`), ages and grows uncertain; what it remembers well enough counts
   as observed;
1. :class:`inference.estimation.PerformerViewEstimator`: the performer's estimated
   :class:`~inference.view.SelfView` (Figs. 14, 15; every assumption in ``docs/method.md``). A
   round performer's heading cannot be seen, so by default (``heading_mode="module"``) each
   module is read under its OWN hypothesis: the heading that shows the module its objects
   (:meth:`~inference.estimation.PerformerViewEstimator.view_for`), whatever the performer's
   travel; ``"travel"``: one view for all, the performer facing the way it travels (unknown
   until it moves: no evidence before);
2. every module's value state of that view (:func:`inference.modules.value_state`, the same
   function the modules learned with), debounced: a new value state is accepted only after it
   was seen in ``debounce_frames`` consecutive frames. That is the hysteresis at bin edges: an
   estimate that flickers across an edge would otherwise make V go up and down and g random-walk;
3. V, by default (``value_mode="interp"``) interpolated from the module's value table at the
   CONTINUOUS estimated state (:mod:`inference.value_interp`: V then moves every frame the
   state moves, not only at bin crossings), falling back to the accepted value state's V; and
   its reliability g (:mod:`inference.reliability`), updated once per ``evidence_period_s``
   (0.3 s, 1.5 of the modules' 0.2 s decision periods) on the mean V of the period against the
   previous period's, with a dead-band of ``dv_band`` (2 %) of the module's V range: a smaller
   change is section 2.4's "unchanged" (with every module read under its own heading, below,
   a wanderer's drift moves V by a percent or so a period; on the tuning families, geometric
   seeds 1-2, 20 a family: 0.5 % names 181 of 320 right and 28 of the 40 "none" unknown, 1.5 %
   189 and 32, 2 % 185 and 35, 2.5 % 186 and 34). The longer period averages more frames of estimation
   jitter, so a finer dead-band still rejects it and a slow true rise counts sooner (measured,
   geometric Table 2, seeds 12-31: 0.2 s / 1 % gave 65/90/100/100 %, median first correct
   3.07/1.87/2.27/0.47 s; 0.3 s / 0.5 % 80/100/100/100 %, 2.62/0.92/1.45/0.67 s; a 0.1 s
   period or a larger beta lost trials). The dead-band is a Schmitt trigger (``hysteresis``,
   :class:`inference.reliability.ReliabilityTracker`): a period's mean V is compared with the
   mean of the last period that COUNTED, so a slow approach whose every step is inside the band
   still adds up to rises, and a performer dithering between two actions (the learned ShootBlue
   orbiting its ball) no longer walks g up for a module whose V jumps up in one step and falls in
   two small ones (measured, geometric seeds 0-39 with the landmark low-pass: ShootBlueGoal1
   median first correct 2.47 -> 2.17 s plain and 2.50 -> 2.17 s with noise x2 and 10 % drops;
   successes 310 of 320 over the four rows and both conditions, 311 without). A module whose
   objects the observer did not see during a whole period gets no evidence (g unchanged). A
   STALL costs g: while neither a module nor a part of its task (a module whose objects are
   among its own: ``related``) raised its mean V over the last ``stall_s`` (2 s) of periods with
   evidence above its mean over the ``stall_s`` before (no net progress), and the performer has
   not arrived where the module's task is achieved (:meth:`IntentionEngine._arrived`: a go-to
   module's accepted value state is one of its arrival states, :func:`arrival_states`, read
   from its learned transition counts, the performer having come there; the arrival lasts while
   it stays, and for GoToBall while the ball lies where it did; a shot or pass is achieved by the
   ball, never by where the performer stands), it loses ``stall_beta`` (0.1) a period
   (:class:`inference.reliability.ReliabilityTracker`): a performer pursuing a task makes
   progress until it arrives, so a shot's g no longer keeps the rises the approach to
   the ball gave it when the performer only went to the ball (docs/method.md has the figures).
   While arrived, a go-to module's period reads its task's reward (the achieved state's value:
   one more rise), and after ``ARRIVAL_NAME_S`` standing there, rises having led there, it is
   named. ``value_mode="discrete"`` is the frame-by-frame rule on the debounced value state;
4. the candidates and the intention (:mod:`inference.selector`), with a band of equal support
   ``g_band`` (0.5): inside it the module that explains more state variables wins, then the
   larger g, then the larger rise of V over the last ``rise_window`` frames (0.1 s); named only
   from g >= ``name_level`` (:data:`NAME_LEVEL`), with a probability per module
   (:func:`inference.selector.intention_probabilities`).

Every performer-coloured track is its own observed robot (its own estimator, reliabilities and
answer); the memory of the objects is shared. A performer lost and found again under a new
track where the memory puts it keeps its reliabilities.

Bad input never raises out of :meth:`IntentionEngine.step`: an object that is not a TrackFrame, a
frame with a non-finite or backward stamp, a track with non-finite or impossible numbers, are
dropped and counted in :attr:`IntentionEngine.dropped` (reason -> count) and logged once per reason.
"""
from __future__ import annotations

import logging
import math
from math import isfinite
from collections import Counter, deque
from dataclasses import dataclass, field

from inference.estimation import (_EDGE_PX, CUT_WIDTH, HEADING_MODES, SEEN_OBJECTS, SLIVER_WIDTH,
                                  PerformerViewEstimator, _best, hidden_body_point, hidden_side, observer_point,
                                  wrap)
from inference.memory import ZERO, ObjectMemory, compose, displacement, inverse, move_point
from inference.reliability import EQUAL_EPS, ReliabilityTracker
from inference.selector import intention_probabilities, select_intention
from robot.camera_model import CameraMount, Intrinsics
from robot.field import BALL, FieldSpec, PERFORMER
from robot.observation import Track, TrackFrame, TrackStatus, Visibility

log = logging.getLogger(__name__)

_USABLE = (TrackStatus.CONFIRMED, TrackStatus.COASTING)


def debounce_state(current: int | None, pending: tuple[int | None, int], observed: int,
                   frames: int) -> tuple[int | None, tuple[int | None, int]]:
    """Hysteresis on a quantised state: a new state replaces ``current`` only after it was
    ``observed`` in ``frames`` consecutive calls. ``pending`` = (candidate state, times seen).
    Returns the new (current, pending). Pure; shared by the value method and the baseline."""
    if current is None:
        return observed, pending
    if observed == current:
        return current, (None, 0)
    cand, k = pending
    k = k + 1 if cand == observed else 1
    if k >= frames:
        return observed, (None, 0)
    return current, (observed, k)


@dataclass(frozen=True)
class IntentionEstimate:
    """What the observer believes one performer intends at ``stamp`` (s).

    ``track_id``: the performer's track; ``values``: V per module (None before anything was
    estimated); ``g``: reliability per module in [0, 1]; ``states``: accepted value state per
    module; ``candidates``: modules whose V has been going up, best first; ``intention``: the
    inferred module or None ("unknown"); ``method``: "value" (this engine) or "transition";
    ``probabilities``: the probability that each module is the performer's intention
    (:func:`inference.selector.intention_probabilities`; the rest, 1 - sum, is "none of them");
    empty when the method gives none."""

    track_id: int
    stamp: float
    values: dict[str, float | None]
    g: dict[str, float]
    candidates: tuple[str, ...]
    intention: str | None
    states: dict[str, int] = field(default_factory=dict)
    method: str = "value"
    probabilities: dict[str, float] = field(default_factory=dict)


def track_is_sane(t: object, width: int, height: int) -> bool:
    """A track the engine may use: finite numbers, a positive size, a centroid not absurdly far
    outside the image (coasting tracks may drift a little past the border)."""
    if not isinstance(t, Track):
        return False
    u, v, bottom, w, h, age = t.u, t.v, t.bottom, t.width, t.height, t.since_seen_s
    if (u.__class__ is float and v.__class__ is float and bottom.__class__ is float and w.__class__ is float
            and h.__class__ is float and age.__class__ is float):
        # The common case, all floats: only finiteness is left to check.
        if not (isfinite(u) and isfinite(v) and isfinite(bottom) and isfinite(w) and isfinite(h) and isfinite(age)):
            return False
    else:
        try:
            for x in (u, v, bottom, w, h, age):
                if not isinstance(x, (int, float)) or not isfinite(x):
                    return False
        except (TypeError, OverflowError):  # an int too large for a float
            return False
    if w <= 0 or h <= 0 or w > 4 * width or h > 4 * height:
        return False
    return -width <= u <= 2 * width and -height <= bottom <= 2 * height


#: A value state from which the module's task was achieved in at least this share of its learned
#: transitions (and seen at least ARRIVAL_MIN_VISITS times) is one where the performer has arrived.
ARRIVAL_SHARE = 0.05
ARRIVAL_MIN_VISITS = 20
#: Reward events achieved by where the performer itself stands (the go-to modules).
SELF_ARRIVALS = ("ball_reached", "at_goal")
#: The reward events whose arrival ends the progress of the module reaching it once the
#: performer has come to rest there (:meth:`IntentionEngine._at_rest`; the ``ended`` of
#: :meth:`inference.reliability.ReliabilityTracker.update`): at the ball, what a shot or a pass
#: does next is the performer's own (it pushes the ball), so one that stands at its ball makes
#: no more progress on them, and they stall. A performer walking round its ball to push it
#: passes through GoToBall's arrival states without coming to rest: its shot keeps GoToBall's
#: last rise as progress meanwhile. At a goal, a performer that brought its ball there has done
#: its part of a shot (the rest is the ball's), and the go-to-goal's last rise keeps counting.
#: Measured on the tuning families (geometric, seeds 1 + 2, 20 a family), with the ball's late
#: evidence (``replay_ball``) in each: 275 of 320 right when no arrival ends its progress, 277
#: when every one does at once (the go-to-goal families up 4, shots that never scored and whose
#: performer stood at the goal down 7), 281 with the ball's at once, 279 with the ball's at
#: rest (kept: at once, the defender's shot at yellow blocked 23-24 of 30 instead of 26; 274
#: before either).
ARRIVAL_ENDS_PROGRESS = ("ball_reached",)
#: A performer at the ball's arrival states that has moved the ball this far (m) from where it
#: lay when the performer arrived is no longer standing at an achieved "go to the ball": it
#: dribbles, which is another task.
ARRIVAL_BALL_MOVED_M = 0.3
#: An arrival lasts while the performer stays within this distance (m, odometry frame) of where
#: it arrived, though its estimated state leaves the arrival states: at a few metres the
#: estimate of a robot standing still moves across a bin edge and back (a camera row is
#: 0.1-0.2 m of range at 3-4 m), the robot did not.
ARRIVAL_STAY_M = 0.2
#: An arrival begins only where the performer came: it stands at least ARRIVAL_CAME_M (m,
#: odometry frame) from the oldest point of its remembered path (``memory_s`` back, or where it
#: was first seen). A robot standing near a goal whose estimate jitters into the arrival bin
#: and out has come nowhere; one found at its goal late (the goal seen only then) came.
ARRIVAL_CAME_M = 0.3
#: An arrival names its go-to module (g raised to the name level, when rises of its V led
#: there) once the performer has stood arrived this long (s): a robot passing through a go-to's
#: arrival states on its way elsewhere has not stopped where the task is achieved.
ARRIVAL_NAME_S = 1.0


def arrival_states(modules, name: str, share: float = ARRIVAL_SHARE, min_visits: int = ARRIVAL_MIN_VISITS) -> frozenset:
    """The value states of module ``name`` from which its task is achieved (its reward event) in
    at least ``share`` of the learned on-policy transitions: there the performer has arrived, and
    V standing still is not a stall. Empty when the artifact has no transition counts."""
    counts = getattr(modules, "value_counts", None)
    if counts is None:
        return frozenset()
    c = counts(name)
    n = c.shape[0]
    out = set()
    for s in range(n):
        total = float(c[s].sum())
        if total >= min_visits and float(c[s, n]) / total >= share:
            out.add(s)
    return frozenset(out)


@dataclass
class _Arrival:
    """An arrival under way: where the performer arrived and where the ball lay then (None:
    not known yet, or not a module of the ball), odometry frame, m; when it began (s); whether
    it has named its module yet."""

    at: tuple[float, float]
    since: float
    ball: tuple[float, float] | None = None
    named: bool = False


class _Robot:
    """Everything the engine keeps for one observed performer."""

    def __init__(self, engine: "IntentionEngine"):
        self.estimator = PerformerViewEstimator(engine.mount, engine.intr, engine.field,
                                                heading_mode=engine.heading_mode)
        self.reliability = ReliabilityTracker(engine.names, engine.beta, eps=engine.eps, hysteresis=engine.hysteresis,
                                              stall_after=engine.stall_after, stall_beta=engine.stall_beta,
                                              related=engine.related)
        self.v_now: dict[str, float | None] = {n: None for n in engine.names}
        self.acc: dict[str, list] = {n: [0.0, 0] for n in engine.names}  # V sum, frames with evidence
        self.next_tick: float | None = None
        self.state: dict[str, int | None] = {n: None for n in engine.names}
        self.pending: dict[str, tuple[int | None, int]] = {n: (None, 0) for n in engine.names}
        self.history: dict[str, deque] = {n: deque(maxlen=engine.rise_window + 1) for n in engine.names}
        #: Where the performer was (odometry frame, m) each frame, with the ball if known:
        #: (stamp, performer, ball or None); kept ``memory_s``. What a late evidence replays.
        self.trail: deque = deque()
        #: Stamp of each module's last frame with evidence (None: never).
        self.last_evidence: dict[str, float | None] = {n: None for n in engine.names}
        self.replayed = 0  # periods weighed late (diagnostics)
        #: The ball (odometry frame, m) as it counts for this performer while another one owns
        #: it (see IntentionEngine._points_for); None while it is not held.
        self.ball_held: tuple[float, float] | None = None
        #: The ball (odometry frame, m) in this frame, when known (None: not).
        self.ball_now: tuple[float, float] | None = None
        #: (stamp s, point odometry frame m) of the first frame in which the ball was known for
        #: this performer (None: not yet): where a late evidence puts the ball before then.
        self.ball_first: tuple[float, tuple[float, float]] | None = None
        #: The performer (odometry frame, m) as last estimated (None: not yet).
        self.perf_now: tuple[float, float] | None = None
        #: Each module's arrival under way (None: not arrived).
        self.arrival_from: dict[str, _Arrival | None] = {n: None for n in engine.names}
        self.last_seen = -math.inf
        self.last: IntentionEstimate | None = None
        #: Where the performer was (odometry frame, m) over the last ``BALL_MOTION_S`` s while
        #: the observer watches several performers: (stamp, point). How it moves, for the ball's
        #: hand-over (IntentionEngine._update_ball_owner).
        self.path: deque = deque()


#: How fast (m/s) the position uncertainty of an unseen object grows in the observer's memory:
#: goals and teammates stand still (only the observer's odometry drifts); a ball or a robot may
#: move at up to about half a metre a second.
MEMORY_GROWTH = {"yellow_goal": 0.02, "blue_goal": 0.02, "teammate1": 0.02, "teammate2": 0.02, "ball": 0.5}

#: The objects that stand still (the goals, the performer's teammates): remembered for
#: ``landmark_memory_s`` (default ``LANDMARK_MEMORY_S``, never less than ``memory_s``), while
#: their uncertainty stays within ``max_sigma_m`` (at 0.02 m/s, about 20 s). A goal forgotten
#: after 10 s turned the other goal's mouth across the performer's line of sight instead of the
#: field (IntentionEngine's estimator, ``_mouth``): a GoToYellow performer standing at its goal
#: fell out of its arrival states and lost g while nothing moved.
LANDMARKS = ("yellow_goal", "blue_goal", "teammate1", "teammate2")
LANDMARK_MEMORY_S = 30.0


#: The g a candidate needs before it is named (see :func:`inference.selector.select_intention`):
#: three more rises than falls. A performer with no intention (wandering at 0.3 m/s) walks some g
#: up by one or two steps by chance. Measured, geometric, seeds 0-19 (the tuning set), final
#: answers right at 0.1 / 0.2 / 0.3 / 0.4: Table 2 rows 18-19-20-20 / 18-18-20-20 / 18-18-20-20 /
#: 15-14-20-20 of 20, the wanderer unknown 1 / 7 / 12 / 17 of 20. With the stall (below), on the
#: procedural families (geometric, seeds 1-2, 40 a family): 0.2 names 166 of 320 right and the
#: wanderer of wander_none.toml unknown in 13 of 20; 0.3 names 154 and the wanderer 16 of 20,
#: every still or wandering family member unknown. An intention named by noise is the worse
#: error (a defender acts on it), so 0.3 stays.
NAME_LEVEL = 0.3

#: A performer this near the ball (centre to centre, m) takes it: the ball's motion from then on
#: is its doing (IntentionEngine._update_ball_owner). A robot of radius 0.2 m touches a ball of
#: radius 0.04 m at 0.24 m; a dribbler stays within about 0.35 m.
OWN_BALL_M = 0.4
#: The most position uncertainty (m) of a ball hidden behind a performer
#: (IntentionEngine._carry_ball): where it was, or pushed on by that performer.
CARRIED_SIGMA_M = 0.25
#: The performer that has the ball keeps it while it stays this near (centre to centre, m): a
#: dribbler pushes the ball on ahead of it, and the observer's estimates of two robots this
#: near one ball are not good to a few centimetres (measured on the rendered camera: a dribbler
#: 4 m away estimated 0.43-0.51 m from its ball, a robot passing beside it at 0.31-0.39 m).
KEEP_BALL_M = 0.6

#: The ball rolls when it moved at least this fast (m/s) over the last ``BALL_MOTION_S`` s of
#: sightings (the observer's odometry frame); a robot then moves it only from behind: within
#: ``PUSH_CONE_DEG`` of the ball's direction of motion, seen from the robot
#: (IntentionEngine._update_ball_owner). A robot beside a rolling ball did not set it rolling.
BALL_ROLLING_MPS = 0.25
BALL_MOTION_S = 0.5
PUSH_CONE_DEG = 60.0
#: A ball changes hands only by what the new robot does, never by where the observer's noise
#: puts it (IntentionEngine._update_ball_owner): a rolling ball goes to a robot behind it that
#: moves with it (its speed along the ball's motion at least ``MOVES_WITH_SHARE`` of the ball's),
#: a resting one to a robot that came to it (nearer to it by ``CAME_TO_BALL_M`` m than
#: ``BALL_MOTION_S`` s before). A ball that rolls to rest beside a robot standing by a goal
#: was not moved by it; 6 m from the observer, that robot's estimate within ``OWN_BALL_M`` of
#: the ball, and behind it, is noise.
MOVES_WITH_SHARE = 0.5
CAME_TO_BALL_M = 0.1


def pushes(robot: tuple[float, float], ball: tuple[float, float], motion: tuple[float, float] | None) -> bool:
    """Whether a robot at ``robot`` may be what moves a ball at ``ball`` rolling by ``motion``
    (any common floor frame, m; ``motion`` the ball's displacement over a short time, or None
    when it is not known to roll): always when the ball is not rolling, else only from behind,
    the ball within ``PUSH_CONE_DEG`` of the direction of motion as the robot sees it."""
    if motion is None:
        return True
    ax, ay = ball[0] - robot[0], ball[1] - robot[1]
    n, m = math.hypot(ax, ay), math.hypot(*motion)
    if n < 1e-6 or m < 1e-9:
        return True
    return (ax * motion[0] + ay * motion[1]) / (n * m) >= math.cos(math.radians(PUSH_CONE_DEG))


#: A module whose evidence resumes after this long without (s) gets the performer's path since
#: weighed late (:meth:`IntentionEngine._replay`).
REPLAY_GAP_S = 1.0


class IntentionEngine:
    """The proposed method for every observed performer.

    ``modules``: a :class:`inference.artifact.LearnedModules` (``names``, ``specs``,
    ``value_table(name)``); ``beta``: the reliability step; ``mount``, ``intr``: the OBSERVER's own
    camera; ``level``: the candidate threshold on g; ``debounce_frames``: frames a new value state
    must persist; ``rise_window``: frames over which the selector's "recent rise" is taken (3,
    0.1 s: it decides between modules of equal g and equal specificity, and what the V is doing
    NOW names the module the performer pursues now; measured by replaying the selector on
    recorded trials, geometric ShootBlueGoal1 seeds 100-139: median first correct 2.25 -> 1.90 s
    plain, 2.17 -> 1.98 s noisy, rendered seeds 0-19 3.07 -> 2.0 s, no success lost on any row;
    15 frames was the earlier default);
    ``forget_after_s``: a performer track unseen this long is forgotten with its reliabilities
    (default ``memory_s``); ``memory_s``: objects out of view are remembered this long (s,
    :mod:`inference.memory`), moved by the observer's own motion (the ``ego_motion`` of
    :meth:`step`); ``fresh_s``: a track not detected for longer than this (s) is no longer a
    sighting (the tracker's coasting prediction knows nothing of the observer's turning; the
    memory does); ``max_sigma_m``: a remembered object whose position uncertainty grew beyond
    this (m) gives no evidence; ``stall_s``, ``stall_beta``: the stall (see the module docstring;
    ``stall_s=0`` turns it off)."""

    def __init__(self, modules, beta: float = 0.1, mount: CameraMount | None = None,
                 intr: Intrinsics | None = None, field: FieldSpec | None = None, level: float = 0.1,
                 debounce_frames: int = 3, rise_window: int = 3, forget_after_s: float | None = None,
                 max_robots: int = 16, value_mode: str = "interp", evidence_period_s: float = 0.3,
                 dv_band: float = 0.02, g_band: float = 0.5, hysteresis: bool = True,
                 memory_s: float = 10.0, fresh_s: float = 0.2, max_sigma_m: float = 0.5,
                 name_level: float | None = None, stall_s: float = 2.0, stall_beta: float = 0.1,
                 heading_mode: str = "module", replay: bool = True, landmark_memory_s: float | None = None,
                 replay_ball: bool = True):
        from inference.modules import value_state
        from inference.value_interp import ValueInterpolator

        if value_mode not in ("interp", "discrete"):
            raise ValueError(f"value_mode must be 'interp' or 'discrete', got {value_mode!r}")
        if not (math.isfinite(evidence_period_s) and evidence_period_s >= 0.0):
            raise ValueError(f"evidence_period_s must be finite and >= 0, got {evidence_period_s!r}")
        if not (math.isfinite(dv_band) and dv_band >= 0.0):
            raise ValueError(f"dv_band must be finite and >= 0, got {dv_band!r}")

        if heading_mode not in HEADING_MODES:
            raise ValueError(f"heading_mode must be one of {HEADING_MODES}, got {heading_mode!r}")
        self.heading_mode = heading_mode
        #: Late evidence (module heading, interp mode): see :meth:`_replay`.
        self.replay = bool(replay) and heading_mode == "module" and value_mode == "interp"
        #: Late evidence puts the ball, before it was first located, where it was found (a
        #: rigid ball lies where it is until a robot moves it); False: such frames are skipped.
        self.replay_ball = bool(replay_ball)
        self._pose = ZERO  # the observer in the frame it started in (its odometry), see _odom
        self._pose_inverse = (ZERO, ZERO)  # (pose, its inverse): see _odom
        self._scratch = PerformerViewEstimator(mount, intr, field, heading_mode="module")
        self._value_state = value_state
        self.modules = modules
        self.names = tuple(modules.names)
        self.specs = {s.name: s for s in modules.specs}
        #: The go-to modules whose arrival ends their progress (:data:`ARRIVAL_ENDS_PROGRESS`).
        self.arrival_ends_progress = tuple(n for n in self.names
                                           if self.specs[n].reward.get("event") in ARRIVAL_ENDS_PROGRESS)
        self.n_variables = {n: len(self.specs[n].variables) for n in self.names}
        # V of a value state the module never visited in learning is unknown, not 0: None there
        # (no evidence), else an estimate landing in such a state would read as a sudden fall.
        visits = getattr(modules, "value_visits", None)
        self.tables = {}
        for n in self.names:
            v = [float(x) for x in modules.value_table(n)]
            if visits is not None:
                seen = visits(n)
                v = [x if seen[i] > 0 else None for i, x in enumerate(v)]
            self.tables[n] = v
        self.ranges = {}
        for n, t in self.tables.items():
            known = [x for x in t if x is not None]
            self.ranges[n] = (max(known) - min(known)) if len(known) > 1 and max(known) > min(known) else 1.0
        self.objects = {n: frozenset(self.specs[n].objects) for n in self.names}
        self.object_order = {n: tuple(self.specs[n].objects) for n in self.names}
        #: The modules whose progress spares each module the stall: those whose objects are
        #: among its own (itself, GoToBall for every ball module, GoToBlue for ShootBlue...).
        self.related = {n: tuple(m for m in self.names if self.objects[m] <= self.objects[n]) for n in self.names}
        if not (math.isfinite(stall_s) and stall_s >= 0.0):
            raise ValueError(f"stall_s must be finite and >= 0, got {stall_s!r}")
        if not (math.isfinite(stall_beta) and 0.0 <= stall_beta <= 1.0):
            raise ValueError(f"stall_beta must be within [0, 1], got {stall_beta!r}")
        # The stall: the window (evidence periods) over which V must make net progress (interp mode).
        self.stall_after = (max(1, int(round(stall_s / evidence_period_s))) if (stall_s > 0.0 and value_mode == "interp"
                                                                              and evidence_period_s > 0.0) else 0)
        self.stall_beta = float(stall_beta)
        # Where a module's task is achieved by the performer standing there: its arrival states.
        # A shot's or pass's "arrival" (ball at the feet, lined up) only launches the task, which
        # the ball achieves: standing there is no exemption from the stall.
        self.arrival = {n: (arrival_states(modules, n) if self.specs[n].reward.get("event") in SELF_ARRIVALS
                            else frozenset()) for n in self.names}
        #: What a period of such a module reads while the performer has arrived: the task's
        #: reward, the value of the achieved state (its learning episode ended there with it),
        #: above every V on the way. Arriving is the last rise; leaving, a fall.
        self.achieved = {n: float(self.specs[n].reward.get("value", 1.0)) for n in self.names if self.arrival[n]}
        self.value_mode = value_mode
        self.evidence_period_s = float(evidence_period_s) if value_mode == "interp" else 0.0
        self.beta = beta
        self.mount = mount or CameraMount()
        self.intr = intr or Intrinsics()
        self.field = field or FieldSpec()
        self.level = level
        self.name_level = NAME_LEVEL if name_level is None else float(name_level)
        self.g_band = float(g_band)
        #: Dead-band judged against the V of the last counted change (see ReliabilityTracker).
        self.hysteresis = bool(hysteresis) and value_mode == "interp"
        self.debounce_frames = max(1, int(debounce_frames))
        self.rise_window = max(1, int(rise_window))
        if not (math.isfinite(memory_s) and memory_s >= 0.0):
            raise ValueError(f"memory_s must be finite and >= 0, got {memory_s!r}")
        self.memory_s = float(memory_s)
        self.forget_after_s = self.memory_s if forget_after_s is None else float(forget_after_s)
        self.fresh_s = float(fresh_s)
        self.max_sigma_m = float(max_sigma_m)
        landmark_s = LANDMARK_MEMORY_S if landmark_memory_s is None else float(landmark_memory_s)
        if not (math.isfinite(landmark_s) and landmark_s >= 0.0):
            raise ValueError(f"landmark_memory_s must be finite and >= 0, got {landmark_memory_s!r}")
        self.memory = ObjectMemory(self.memory_s, growth=MEMORY_GROWTH, default_growth=0.5,
                                   lifetimes=dict.fromkeys(LANDMARKS, max(landmark_s, self.memory_s)))
        self._whole: set[int] = set()  # performer tracks seen whole at least once (ranged by size)
        self.hidden_sightings = 0  # performer sightings ranged by the floor row: partly hidden, or a sliver
        self.max_robots = max_robots
        self.interpolators = {n: ValueInterpolator(self.specs[n], self.tables[n], self.intr.height) for n in self.names}
        # The "unchanged" band on dV, a fraction of each module's value range (interp mode: V is
        # continuous, so estimation jitter would otherwise read as rises and falls).
        self.eps = ({n: dv_band * self.ranges[n] for n in self.names} if value_mode == "interp" else EQUAL_EPS)
        self.robots: dict[int, _Robot] = {}
        self._owner: int | None = None  # the performer track that moves the ball (_update_ball_owner)
        self._ball_path: deque = deque()  # (stamp, ball in the odometry frame) while several performers
        self._superseded: set[int] = set()  # old performer tracks whose robot a new track took over
        self.dropped: Counter = Counter()
        self.frames = 0
        self._last_stamp = -math.inf

    def _drop(self, reason: str) -> None:
        if not self.dropped[reason]:
            log.warning("intention engine: dropping input (%s); counted in .dropped", reason)
        self.dropped[reason] += 1

    def step(self, frame: TrackFrame, ego_motion=None) -> list[IntentionEstimate]:
        """One frame of the observer's tracks -> one estimate per performer track seen now.

        ``ego_motion``: the observer's own body twist since the previous frame
        (:class:`inference.memory.EgoMotion` or :class:`robot.kinematics.Twist`: vx, vy m/s, wz
        rad/s, robot frame; commanded or measured). None: the observer is taken to stand still."""
        if not isinstance(frame, TrackFrame):
            self._drop("not_a_track_frame")
            return []
        stamp = frame.stamp
        if not isinstance(stamp, (int, float)) or not math.isfinite(stamp):
            self._drop("bad_stamp")
            return []
        if stamp < self._last_stamp:
            self._drop("stamp_backwards")
            return []
        if not isinstance(frame.tracks, (tuple, list)):
            self._drop("bad_tracks")
            return []
        dt = stamp - self._last_stamp if math.isfinite(self._last_stamp) else 0.0
        self._last_stamp = stamp
        self.frames += 1
        moved = displacement(ego_motion, dt)
        if moved is not ZERO:
            self._pose = compose(self._pose, moved)
        self.memory.advance(moved, dt)
        for r in self.robots.values():
            r.estimator.advance(moved)
        good = []
        for t in frame.tracks:
            if track_is_sane(t, frame.width, frame.height):
                good.append(t)
            else:
                self._drop("bad_track")
        if len(good) != len(frame.tracks):
            frame = TrackFrame(stamp, frame.seq, frame.width, frame.height, tuple(good))
        points = self._remember(frame)
        seen = []
        perfs = [t for t in good if t.name == PERFORMER and t.status in _USABLE and t.since_seen_s <= self.fresh_s]
        if self._superseded:
            self._superseded &= {t.track_id for t in perfs}
        coasting = {t.track_id for t in perfs if t.since_seen_s > 0.0}
        # measured tracks first: a new one may take over a robot whose old track only coasts
        for perf in sorted(perfs, key=lambda t: t.since_seen_s):
            if perf.track_id in self._superseded:
                continue  # an old track coasting on after a new one took its robot over
            robot = self.robots.get(perf.track_id)
            if robot is None:
                robot = self._reassociate(perf, stamp, coasting)
            if robot is None:
                if len(self.robots) >= self.max_robots:
                    self._drop("too_many_robots")
                    continue
                robot = self.robots[perf.track_id] = _Robot(self)
            robot.last_seen = stamp
            seen.append((robot, perf))
        self._update_ball_owner(points)
        out = [self._step_robot(robot, frame, perf, self._points_for(perf.track_id, robot, points))
               for robot, perf in seen]
        for tid in [tid for tid, r in self.robots.items() if stamp - r.last_seen > self.forget_after_s]:
            del self.robots[tid]
            self.memory.forget(f"{PERFORMER}:{tid}")
            self._whole.discard(tid)
        return out

    def _update_ball_owner(self, points: dict[str, tuple[float, float]]) -> None:
        """Which performer moves the ball: the one nearest it once it is within ``OWN_BALL_M``
        (centre to centre, m) and, while the ball rolls, behind it (:func:`pushes`); kept while
        it stays within ``KEEP_BALL_M``, else until another takes it. None before any has."""
        ball = points.get(BALL)
        if ball is None or len(self.robots) < 2:
            self._ball_path.clear()
            if ball is None:
                return
        motion = self._ball_motion(points) if len(self.robots) > 1 else None
        if len(self.robots) > 1:  # each robot's path, for the hand-over (_takes_ball)
            stamp = self._last_stamp
            for tid, r in self.robots.items():
                e = self.memory.get(f"{PERFORMER}:{tid}")
                if e is None or r.last_seen != stamp:
                    r.path.clear()  # not seen now: its motion is not known
                    continue
                r.path.append((stamp, self._odom((e.x, e.y))))
                while len(r.path) > 1 and stamp - r.path[1][0] >= BALL_MOTION_S:
                    r.path.popleft()
        if self._owner in self.robots:
            e = self.memory.get(f"{PERFORMER}:{self._owner}")
            if e is not None and math.hypot(e.x - ball[0], e.y - ball[1]) <= KEEP_BALL_M:
                return
        near, near_d = None, OWN_BALL_M
        for tid, r in self.robots.items():
            e = self.memory.get(f"{PERFORMER}:{tid}")
            if e is not None:
                d = math.hypot(e.x - ball[0], e.y - ball[1])
                if d <= near_d and pushes((e.x, e.y), ball, motion) and (
                        self._owner is None or self._takes_ball(r, points[BALL], motion)):
                    near, near_d = tid, d
        if near is not None:
            self._owner = near
        elif self._owner not in self.robots:
            self._owner = None

    def _takes_ball(self, robot: _Robot, ball: tuple[float, float], motion: tuple[float, float] | None) -> bool:
        """Whether ``robot``, near the ball, takes it from the performer that has it: by its own
        motion over its path (the last ``BALL_MOTION_S`` s, odometry frame): moving with the
        ball at ``MOVES_WITH_SHARE`` of its speed while it rolls by ``motion`` (m over
        ``BALL_MOTION_S``, the current frame), else having come ``CAME_TO_BALL_M`` nearer to the
        resting ``ball`` (m, the current frame). A robot whose path is too short has not."""
        path = robot.path
        if len(path) < 2:
            return False
        (t0, p0), (t1, p1) = path[0], path[-1]
        dt = t1 - t0
        if dt < 0.6 * BALL_MOTION_S:
            return False
        if motion is not None:
            rx, ry = self._odom_direction(p1[0] - p0[0], p1[1] - p0[1])
            m = math.hypot(*motion)
            # along the ball's motion, per ball-motion window: both as fast over the same time
            along = (rx * motion[0] + ry * motion[1]) / m * (BALL_MOTION_S / dt)
            return along >= MOVES_WITH_SHARE * m
        b = self._odom(ball)
        return math.hypot(p0[0] - b[0], p0[1] - b[1]) - math.hypot(p1[0] - b[0], p1[1] - b[1]) >= CAME_TO_BALL_M

    def _ball_motion(self, points: dict[str, tuple[float, float]]) -> tuple[float, float] | None:
        """The ball's displacement (m, the observer's CURRENT frame) over the last
        ``BALL_MOTION_S`` s of its sightings, when it rolls at ``BALL_ROLLING_MPS`` or faster;
        None when it does not, or too few sightings span the window."""
        e = self.memory.get(BALL)
        path = self._ball_path
        if e is None or not e.seen:
            return None
        stamp = self._last_stamp
        path.append((stamp, self._odom(points[BALL])))
        while len(path) > 1 and stamp - path[1][0] >= BALL_MOTION_S:
            path.popleft()
        t0, (x0, y0) = path[0]
        dt = stamp - t0
        if dt < 0.6 * BALL_MOTION_S or dt > 2.0 * BALL_MOTION_S:
            return None
        x1, y1 = path[-1][1]
        if math.hypot(x1 - x0, y1 - y0) < BALL_ROLLING_MPS * dt:
            return None
        return self._odom_direction(x1 - x0, y1 - y0)

    def _odom_direction(self, dx: float, dy: float) -> tuple[float, float]:
        """A displacement (m) in the observer's odometry frame, in its current frame: it turns
        by minus the observer's heading (no translation: a direction, not a point)."""
        c, s_ = math.cos(self._pose.dth), math.sin(self._pose.dth)
        return c * dx + s_ * dy, -s_ * dx + c * dy

    def _points_for(self, tid: int, robot: _Robot, points: dict[str, tuple[float, float]]) -> dict[str, tuple[float, float]]:
        """The objects as they count for performer ``tid``. The ball's motion is credited to the
        performer that moves it: while ANOTHER performer owns the ball
        (:meth:`_update_ball_owner`), this one's ball is held where it was when the other took
        it (in the observer's odometry frame), so a ball driven toward a goal by one performer
        is no evidence that another is shooting. With one performer nothing changes."""
        if self._owner is None or self._owner == tid or BALL not in points:
            robot.ball_held = None
            return points
        if robot.ball_held is None:
            robot.ball_held = self._odom(points[BALL])
        held = dict(points)
        held[BALL] = move_point(robot.ball_held, self._pose)
        return held

    def _reassociate(self, perf: Track, stamp: float, coasting: set[int] = frozenset()) -> _Robot | None:
        """A new performer track where the memory puts a performer the observer lost (out of
        view, or its track dropped and reborn): the same robot, its reliabilities kept, re-keyed
        to the new track. The gate is the remembered position's 3-sigma circle plus 0.5 m around
        the new track's bearing ray (its range is not trusted: see below). A new track MEASURED
        where an old one only coasts (``coasting``: track ids in this frame not measured in it)
        is the tracker's rebirth of the same robot too: the old track is then superseded, its
        coasting frames ignored until it ends."""
        new = self.memory.get(f"{PERFORMER}:{perf.track_id}")
        if new is None:
            return None
        # A new track's bearing is sure, its range is not: a performer coming into view as the
        # observer turns is cut by the image border, and its track's box (a filter's, lagging
        # the blob) may not touch the border yet; its width is then not its size (measured: a
        # performer 1.4 m away ranged at 4.8 m). Gate on the remembered point's distance from
        # the new bearing's ray from the camera.
        f = self.mount.forward
        b = math.atan2(new.y, new.x - f)
        best, best_d = None, math.inf
        measured = perf.since_seen_s <= 0.0
        for tid, r in self.robots.items():
            if r.last_seen >= stamp:
                continue  # seen this frame: another performer
            e = self.memory.get(f"{PERFORMER}:{tid}")
            if e is None or (e.seen and not (measured and tid in coasting)):
                continue
            along = (e.x - f) * math.cos(b) + e.y * math.sin(b)
            across = abs(-(e.x - f) * math.sin(b) + e.y * math.cos(b))
            d = across if along > 0.0 else math.hypot(e.x - f, e.y)
            if d <= 3.0 * e.sigma + 0.5 and d < best_d:
                best, best_d = tid, d
        if best is None:
            return None
        robot = self.robots.pop(best)
        self.memory.forget(f"{PERFORMER}:{best}")
        if best in coasting:
            self._superseded.add(best)
        if self._owner == best:
            self._owner = perf.track_id
        if best in self._whole:
            self._whole.discard(best)
            self._whole.add(perf.track_id)
        self.robots[perf.track_id] = robot
        return robot

    def _performer_point(self, t: Track, others=()) -> tuple[float, float]:
        """A performer's floor point (observer frame, m). Cut by the image border its width is
        not its size: the range is kept from the memory (the last sighting not cut, moved by the
        observer's motion), no farther than the cut width ranges it, and only the bearing is
        new. Partly hidden by a nearer object (a ball in front of it, a teammate; ``others``: the
        frame's tracks) its width is cut too: it is ranged by its lowest row on the floor instead
        (:func:`hidden_body_point`); so is a sliver of a body (``SLIVER_WIDTH``) whatever hides
        it."""
        left, right = t.u - t.width / 2.0, t.u + t.width / 2.0
        if t.visibility != Visibility.PARTIAL or (left > _EDGE_PX and right < self.intr.width - 1 - _EDGE_PX):
            self._whole.add(t.track_id)
            side = hidden_side(t, others)
            q = hidden_body_point(t, side, self.field.robot_radius, self.intr, self.mount,
                                  CUT_WIDTH if side else SLIVER_WIDTH)
            if q is not None:
                self.hidden_sightings += 1
                return q
            return observer_point(t, PERFORMER, self.field, self.intr, self.mount)
        p = observer_point(t, PERFORMER, self.field, self.intr, self.mount)
        e = self.memory.get(f"{PERFORMER}:{t.track_id}")
        if e is None or t.track_id not in self._whole:
            return p  # never seen whole: the width's range is all there is (watching needs the bearing)
        b = math.atan2(p[1] - 0.0, p[0] - self.mount.forward)
        # The cut width still bounds the range: the whole body is at least that wide, so it is
        # no farther than its cut width ranges it (a performer that drives up to the observer
        # fills the image, cut on both sides, nearer than it was last seen whole).
        r = min(math.hypot(e.x - self.mount.forward, e.y), math.hypot(p[0] - self.mount.forward, p[1]))
        return self.mount.forward + r * math.cos(b), r * math.sin(b)

    def _remember(self, frame: TrackFrame) -> dict[str, tuple[float, float]]:
        """Put this frame's sightings into the memory; return the floor points (observer frame,
        m) of every object seen now or remembered well enough to give evidence."""
        by_name: dict[str, list[Track]] = {}
        for t in frame.tracks:
            by_name.setdefault(t.name, []).append(t)
        perfs = [t for t in by_name.get(PERFORMER, ()) if t.status in _USABLE and t.since_seen_s <= self.fresh_s]
        lead = min(perfs, key=lambda t: t.track_id) if perfs else None
        for name in SEEN_OBJECTS:
            t = _best(by_name.get(name, ()))
            if t is not None and t.since_seen_s <= self.fresh_s:
                self.memory.observe(name, *observer_point(t, name, self.field, self.intr, self.mount, lead,
                                                          frame.tracks))
        for t in perfs:
            if t.track_id not in self._superseded:
                self.memory.observe(f"{PERFORMER}:{t.track_id}", *self._performer_point(t, frame.tracks))
        self._carry_ball(perfs)
        points = {}
        for name in SEEN_OBJECTS:
            e = self.memory.get(name)
            if e is not None and e.sigma <= self.max_sigma_m:
                points[name] = (e.x, e.y)
        return points

    def _carry_ball(self, perfs: list[Track]) -> None:
        """A ball hidden behind a performer stays known, and is pushed by it. While the ball is
        not seen and its remembered point lies behind a seen performer on the observer's line of
        sight (its bearing within the angular half-width of the two bodies side by side, and no
        nearer than the performer), it is where it was, pushed out to the contact distance
        (robot radius + ball radius, centre to centre) along the line from the performer's
        centre when the performer comes nearer than that: a rigid ball before a moving body.
        Its uncertainty is held at ``CARRIED_SIGMA_M`` at most (:meth:`ObjectMemory.carry`).
        A push away from the observer hides the ball it pushes; without this the memory lost it
        within a second (its uncertainty grows at 0.5 m/s)."""
        ball = self.memory.get(BALL)
        if ball is None or ball.seen:
            return
        contact = self.field.robot_radius + self.field.ball_radius
        d_ball = math.hypot(ball.x, ball.y)
        for t in perfs:
            if t.track_id in self._superseded:
                continue
            e = self.memory.get(f"{PERFORMER}:{t.track_id}")
            d_perf = math.hypot(e.x, e.y) if e is not None else 0.0
            if d_perf <= contact or d_ball < d_perf - self.field.ball_radius:
                continue
            half = math.asin(min(1.0, contact / d_perf))
            if abs(wrap(ball.bearing - e.bearing)) > half:
                continue
            bx, by = ball.x, ball.y
            dx, dy = bx - e.x, by - e.y
            d = math.hypot(dx, dy)
            if 1e-6 < d < contact:
                bx, by = e.x + dx * contact / d, e.y + dy * contact / d
            self.memory.carry(BALL, bx, by, CARRIED_SIGMA_M)
            return

    def _step_robot(self, robot: _Robot, frame: TrackFrame, perf: Track,
                    points: dict[str, tuple[float, float]]) -> IntentionEstimate:
        # A performer partly hidden has a wrong apparent size: its range comes from the memory
        # (see _performer_point); never seen whole yet, no evidence this frame (V and g stay).
        interp = self.value_mode == "interp"
        e = self.memory.get(f"{PERFORMER}:{perf.track_id}")
        ball = points.get(BALL)
        robot.ball_now = None if ball is None else self._odom(ball)
        if robot.ball_first is None and robot.ball_now is not None:
            robot.ball_first = (frame.stamp, robot.ball_now)
        if perf.track_id in self._whole and e is not None:
            pp = (e.x, e.y)
            robot.perf_now = self._odom(pp)
            view = robot.estimator.estimate(frame, perf, points, pp)
            observed = robot.estimator.last_observed
            per_module = self.heading_mode == "module"
            self._extend_trail(robot, frame.stamp)
            objects_of = self.objects
            evidence = {n: objects_of[n] <= observed for n in self.names}
            # Looked up once per frame, not once per module (the step's cost is per module).
            view_for, object_order = robot.estimator.view_for, self.object_order
            interpolators, tables, replay, debounce = self.interpolators, self.tables, self.replay, self.debounce_frames
            state, pending, v_now, acc = robot.state, robot.pending, robot.v_now, robot.acc
            for name in self.names:
                if not evidence[name]:
                    continue  # the observer does not see what this module looks at: no evidence
                if replay:
                    last = robot.last_evidence[name]
                    if last is None or frame.stamp - last > REPLAY_GAP_S:
                        self._replay(robot, name, last, frame.stamp, points)
                    robot.last_evidence[name] = frame.stamp
                if per_module:
                    view = view_for(object_order[name])
                if interp:
                    s, v = interpolators[name].state_and_value(view)
                else:
                    s, v = self._value_state(self.specs[name], view), None
                # The debounced value state (hysteresis at bin edges, see the module docstring).
                state[name], pending[name] = debounce_state(state[name], pending[name], s, debounce)
                if v is None and state[name] is not None:
                    v = tables[name][state[name]]
                if v is not None:
                    v_now[name] = v
                    a = acc[name]
                    a[0] += v
                    a[1] += 1
        else:
            evidence = dict.fromkeys(self.names, False)
        values = dict(robot.v_now)
        if not interp:
            # Section 2.4 frame by frame; only modules that got evidence this frame may move g.
            g = robot.reliability.update({n: (values[n] if evidence[n] else None) for n in self.names})
        else:
            g = self._tick(robot, frame.stamp)
        rise = {}
        for n in self.names:
            h = robot.history[n]
            if values[n] is not None and evidence[n]:
                h.append(values[n])
            rise[n] = (h[-1] - h[0]) / self.ranges[n] if len(h) >= 2 else 0.0
        sel = select_intention(g, self.n_variables, rise, self.names, self.level, self.g_band, self.name_level)
        probs = intention_probabilities(g, self.n_variables, sel, self.g_band)
        est = IntentionEstimate(perf.track_id, frame.stamp, values, g, sel.candidates, sel.intention,
                                {n: s for n, s in robot.state.items() if s is not None}, "value", probs)
        robot.last = est
        return est

    def _odom(self, p: tuple[float, float]) -> tuple[float, float]:
        """A point of the observer's current frame in the frame it started in (its odometry)."""
        pose, inv = self._pose_inverse
        if pose is not self._pose:  # the inverse is computed once per pose
            inv = inverse(self._pose)
            self._pose_inverse = (self._pose, inv)
        return move_point(p, inv)

    def _extend_trail(self, robot: _Robot, stamp: float) -> None:
        trail = robot.trail
        trail.append((stamp, robot.perf_now, robot.ball_now))
        while trail and stamp - trail[0][0] > self.memory_s:
            trail.popleft()

    def _replay(self, robot: _Robot, name: str, since: float | None, until: float, points) -> None:
        """Late evidence: a module whose objects the observer had not (or not for a while) had
        gets them now; the performer's remembered path since ``since`` (its trail, within
        ``memory_s``) is weighed for it as it would have been, period by period, before this
        frame's evidence. The objects that stand still (goals, teammates) are where the observer
        has them now; the ball where it was then, and before it was first located (with
        ``replay_ball``) where it was found: a rigid ball lies where it is until a robot moves
        it (other entries without it are skipped). This is the
        observer's memory of the performer's own motion, not a world model: positions in its
        odometry frame, from its own sightings."""
        spec_objects = self.object_order[name]
        static = {o: self._odom(points[o]) for o in spec_objects if o != BALL and o in points}
        lo = -math.inf if since is None else since
        period = self.evidence_period_s
        interp, spec, arrival = self.interpolators[name], self.specs[name], self.arrival[name]
        tracker = robot.reliability
        first = robot.ball_first if self.replay_ball else None
        bucket, acc, last_state, t0 = None, [], None, None
        for stamp, perf, ball in robot.trail:
            if not (lo < stamp < until):
                continue
            pts = dict(static)
            if BALL in spec_objects:
                if ball is None and first is not None and stamp < first[0]:
                    ball = first[1]  # before the ball was first located it lay where it was found
                if ball is None:
                    continue
                pts[BALL] = ball
            if len(pts) != len(spec_objects):
                continue
            offsets = {o: (q[0] - perf[0], q[1] - perf[1]) for o, q in pts.items()}
            view = self._scratch.view_from_offsets(spec_objects, offsets, pts, perf, stamp)
            v = interp.value(view)
            if v is None:
                continue
            t0 = stamp if t0 is None else t0
            k = int((stamp - t0) // period) if period > 0 else len(acc)
            if bucket is not None and k != bucket and acc:
                here = last_state in arrival
                tracker.update_one(name, self._period_value(name, sum(acc) / len(acc), here), here)
                robot.replayed += 1
                acc = []
            bucket = k
            acc.append(v)
            last_state = self._value_state(spec, view)
        if acc:
            here = last_state in arrival
            tracker.update_one(name, self._period_value(name, sum(acc) / len(acc), here), here)
            robot.replayed += 1

    def _period_value(self, name: str, mean: float | None, arrived: bool) -> float | None:
        """The V an evidence period of module ``name`` counts: the mean V of its frames, or the
        task's reward (:attr:`achieved`) while the performer has arrived where a go-to module's
        task is achieved."""
        if arrived and mean is not None and name in self.achieved:
            return self.achieved[name]
        return mean

    def _tick(self, robot: _Robot, stamp: float) -> dict[str, float]:
        """Interp mode: section 2.4's update once per evidence period, on the MEAN interpolated V
        over the period's frames with evidence against the previous period's mean (a module
        without evidence in the whole period: g unchanged). The period is the modules' own
        decision period, the step their values were learned over, stretched to 0.3 s by default
        (see the module docstring); the mean is a low-pass on estimation jitter."""
        if robot.next_tick is None:
            robot.next_tick = stamp + self.evidence_period_s
        if stamp + 1e-9 < robot.next_tick:
            return dict(robot.reliability.g)
        means = {}
        for n, (total, k) in robot.acc.items():
            means[n] = total / k if k else None
            robot.acc[n] = [0.0, 0]
        robot.next_tick = max(robot.next_tick + self.evidence_period_s, stamp)
        arrived = {n: self._arrived(robot, n, stamp) for n in self.names}
        rest = None  # whether the performer came to rest: looked up once, when it matters
        ended = {}
        for n in self.arrival_ends_progress:
            if arrived[n]:
                rest = self._at_rest(robot) if rest is None else rest
                ended[n] = rest
        g = robot.reliability.update({n: self._period_value(n, v, arrived[n]) for n, v in means.items()}, arrived, ended)
        for n in self.achieved:
            a = robot.arrival_from[n]
            if arrived[n] and not a.named and stamp - a.since >= ARRIVAL_NAME_S - 1e-9:
                rest = self._at_rest(robot) if rest is None else rest
                if not rest:
                    continue
                # Arrived where the task is achieved, and stopped there, after rises of V: the
                # go-to's task is done before the observer's eyes; it is named, however short
                # the approach was (few periods, few rises). A robot that only passes through
                # the arrival states (walking round its ball to push it) is not named.
                a.named = True
                if 0.0 < g[n] < self.name_level:
                    g[n] = robot.reliability.raise_to(n, self.name_level)
        return g

    @staticmethod
    def _came(robot: _Robot) -> bool:
        """Whether the performer now stands ``ARRIVAL_CAME_M`` or more from the oldest point
        of its trail (``memory_s`` back, or where it was first seen). False without a trail."""
        p = robot.perf_now
        if p is None or not robot.trail:
            return False
        q = robot.trail[0][1]
        return math.hypot(p[0] - q[0], p[1] - q[1]) >= ARRIVAL_CAME_M

    def came_to_rest(self, track_id: int, rest_s: float = ARRIVAL_NAME_S) -> bool:
        """Whether performer track ``track_id`` came to rest (:meth:`_at_rest`); False for an
        unknown track."""
        robot = self.robots.get(track_id)
        return robot is not None and self._at_rest(robot, rest_s)

    @classmethod
    def _at_rest(cls, robot: _Robot, rest_s: float = ARRIVAL_NAME_S) -> bool:
        """Whether the performer came (:meth:`_came`) and has stood within ``ARRIVAL_STAY_M``
        of where it is now for the last ``rest_s`` s of its trail (what it came to is likely
        within its reach, ahead of it; a robot walking round the ball has not come to rest)."""
        if not cls._came(robot):
            return False
        p, newest = robot.perf_now, robot.trail[-1][0]
        for stamp, q, _ in reversed(robot.trail):
            if q is None:
                continue
            if math.hypot(p[0] - q[0], p[1] - q[1]) > ARRIVAL_STAY_M:
                return False
            if newest - stamp >= rest_s:
                return True
        return False

    def _arrived(self, robot: _Robot, name: str, stamp: float) -> bool:
        """Whether the performer stands where module ``name``'s task is achieved. An arrival
        begins in one of the module's arrival states when the performer came there
        (:meth:`_came`: a robot found standing there, or whose estimate only jitters into the
        state, has not arrived), and lasts while the performer is in one,
        or stays within ``ARRIVAL_STAY_M`` of where it arrived (its estimate drifting across a
        bin edge is not a move); for a module of the ball, only with the ball still within
        ``ARRIVAL_BALL_MOVED_M`` of where it lay when the arrival began (a performer that goes on
        to move the ball dribbles: another task, and no arrival spares it the stall). Called
        once per evidence period."""
        here, start, p = robot.state[name] in self.arrival[name], robot.arrival_from[name], robot.perf_now
        if start is None:
            if not here or not self._came(robot):
                return False
            start = robot.arrival_from[name] = _Arrival(p, stamp)
        elif not here and (p is None or math.hypot(p[0] - start.at[0], p[1] - start.at[1]) > ARRIVAL_STAY_M):
            robot.arrival_from[name] = None
            return False
        b = robot.ball_now
        if BALL not in self.objects[name] or b is None:
            return True
        if start.ball is None:
            start.ball = b
            return True
        return math.hypot(b[0] - start.ball[0], b[1] - start.ball[1]) <= ARRIVAL_BALL_MOVED_M
