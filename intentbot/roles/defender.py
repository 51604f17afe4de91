"""The defender: the observer acts on the intention it infers, moving before the ball does.

Frame: the **odometry frame** (x, y m, headings rad counter-clockwise), i.e. the robot's pose when
the role started, moved by its own wheel odometry (:class:`robot.kinematics.Odometry` from the
ODrive encoder estimates). Every position the role uses is the robot's own estimate in that frame:
each object's floor contact point is found from its Kalman track's lowest image row and column
through the camera model (:func:`robot.camera_model.pixel_to_floor`, the ground plane), moved out
by the object's radius along the viewing ray (the ball's lowest row grazes it below its centre:
:func:`robot.camera_model.sphere_centre_beyond`), and put into the odometry frame at the robot's pose
when the frame was taken (its stamp, interpolated in the last :data:`POSE_HISTORY_S` of odometry,
:meth:`DefenderRole.pose_at`; the frame arrives tens of milliseconds later) (:class:`ObjectMemory`).
A ball whose box an image side cuts keeps the place it was last seen whole at (the sliver's column
and lowest row are not the ball's). Static objects (goals, teammates) are averaged, so a goal
seen once stays known while the robot turns away from it, and a box that an image side cuts
stands in for one only until the object is seen whole, and never when it is much narrower than a
cut box seen before (a sliver at the image's edge is the object's end, not its centre); the
ball's and the performer's velocities are the low-passed differences of their positions.

The decision (:func:`decide`, pure) by strategy (:data:`STRATEGIES`):

* ``intention`` (the inferred intention) and ``oracle`` (the true one, given at the start or
  told later, :meth:`DefenderRole.tell`; until then it holds as on unknown): on
  ShootBlue / ShootYellow the target is on the segment from the ball toward that goal, between
  ``standoff_min`` and ``standoff_max`` m from the ball (ahead of a rolling ball, where the
  defender stands on the line, however near; and ``goal_margin`` in front of the
  goal; a ball nearer the goal than that leaves room for is a lost shot, :func:`shot_lost`, and
  it holds while that ball rolls; a target that a body's keep-out moves within the robot's
  radius of the goal is none either): from the point of that segment nearest to the robot, the
  first it reaches ``lead_margin_s`` before a ball leaving now at ``ball_speed`` (or at its own
  speed along the line, when it rolls faster) would, on a straight path clear of a resting
  ball's keep-out (:func:`blocking_point`: a defender beside the ball gets ahead of it rather
  than racing it along its path, pinned to the ball's keep-out; while the ball the performer drives
  leads it to that point, :func:`ball_leads`, the point keeps out of the performer's disc only,
  not the slide band round it); on PassToTeammate1/2 the same on the lane from
  the ball to that teammate (short of the teammate's keep-out); on a GoTo intention or unknown
  it holds position and watches. A shot or pass inferred stands through GoTo or unknown answers
  for ``threat_memory_s``, and for as long as the ball is seen rolling toward its destination
  (:func:`ball_heads_for`).
* ``reactive``: what a robot without intention inference can do: it waits until the ball moves
  (speed above ``ball_moving``), extrapolates the ball's velocity and goes to the first point of
  the ball's path it can reach in time (:func:`intercept_point`); a point within ``goal_margin``
  of a goal (the race lost, the ball going into the mouth) is none: it holds.
* ``still``: never moves.

The motion (:func:`drive_twist`, pure): translate toward the target (omni base: in any direction)
at most ``max_speed`` m/s (proportional near the target), while yawing to face the performer
(at most ``max_turn`` rad/s). It never drives into the performer or a teammate (their positions
as the defender itself knows them): a target inside a keep-out disc grown by :func:`clearance`
is moved to that rim; it closes on a body no faster than :func:`approach_limit` (slowing down
before the rim), within ``slide_margin`` of the rim it only slides round, at most ``near_speed``
faster than the body itself moves that way (a standing teammate: ``near_speed``; a performer
running beside the defender can be overtaken, not only followed), it gives way to a body that
comes at it (the performer does not know it is there: it moves off at least as fast as the body
comes, into a resting ball's keep-out if need be, never into another body's; holding, with
nothing to block, it also steps along the rim out of the body's line of travel, so that a body
walking on passes it rather than driving it before it into a goal's frame; boxed in by another
robot behind it, it slides along the rim out of that line, backing only as far as it may;
blocking, it stands its ground for a moving ball that comes at it in the way of a robot driving it,
:func:`ball_leads`, until that ball has met it or the robot is inside its keep-out disc: the
ball meets it first, and that is the block), and inside the disc
it backs out, never toward another body; the ball is kept out of only while it is at rest
(:func:`ball_at_rest`: a moving ball is what the defender blocks, and meeting it is the block);
a body in the straight way to the target is passed on its tangent, ``detour_margin`` outside the
slide band, at full speed (:func:`detour`), not followed along its rim. A body so near that its floor
contact is below the image is ranged by its width (:meth:`ObjectMemory.near_body_point`; when a
side of the image cuts it too, at the range it was last measured at), and kept no farther than
the image's bottom row allows (:meth:`ObjectMemory.cut_range`).

When the performer is lost (not seen for ``lost_after_s``) the role holds position and searches:
it turns toward the performer's last position, then sweeps. The daemon's arbiter still stops the
base when the intentions go stale (:func:`base_twist`).
"""
from __future__ import annotations

import math
import threading
from collections import deque
from dataclasses import dataclass, field

from robot.camera_model import pixel_to_floor, sphere_centre_beyond
from robot.config import DefenderSection
from robot.field import BALL, BLUE_GOAL, PERFORMER, TEAMMATE1, TEAMMATE2, YELLOW_GOAL, FieldSpec, segment_distance
from robot.kinematics import Twist
from inference.estimation import cut_by_side, observer_point

#: Strategy names (``intentbot bench defend``, the decision message's ``strategy``).
STRATEGIES = ("intention", "reactive", "oracle", "still")
#: Intention -> the goal it shoots at.
SHOT_GOALS = {"ShootBlue": BLUE_GOAL, "ShootYellow": YELLOW_GOAL}
#: The reactive strategy's reason (then the goal's name) while it holds for a race lost to a goal.
LOST_RACE = "reactive: hold, no intercept clear of "
#: Intention -> the teammate it passes to.
PASS_MATES = {"PassToTeammate1": TEAMMATE1, "PassToTeammate2": TEAMMATE2}
#: The field's bodies (their sizes: a near body is ranged by its width; the radii below).
FIELD = FieldSpec()
#: Radius (m) by which an object's centre lies behind its nearest floor contact, along the ray.
OBJECT_RADII = {BALL: FIELD.ball_radius, PERFORMER: FIELD.robot_radius, TEAMMATE1: FIELD.teammate_radius,
                TEAMMATE2: FIELD.teammate_radius, BLUE_GOAL: 0.0, YELLOW_GOAL: 0.0}
STATIC = (BLUE_GOAL, YELLOW_GOAL, TEAMMATE1, TEAMMATE2)
#: The objects that move: ObjectMemory keeps a velocity for each.
MOVERS = (BALL, PERFORMER)
#: A static object seen only cut by an image side: a cut box narrower than this share of the
#: widest seen so far does not move its estimate.
CUT_KEEP = 0.8

XY = tuple[float, float]
#: The config section's defaults (the fields a robot's config sets).
_CONFIG = DefenderSection()


@dataclass(frozen=True)
class DefenderParams:
    """Tuning of the defender (m, m/s, rad/s, s). Keep-out radii are centre to centre. The
    fields a robot's config sets (``[defender]``, :class:`robot.config.DefenderSection`) default
    to that section's defaults: one definition of each."""

    max_speed: float = _CONFIG.max_speed  # m/s
    max_turn: float = _CONFIG.max_turn  # rad/s
    gain: float = 2.0  # (m/s) per m of target error
    turn_gain: float = 2.5  # (rad/s) per rad of bearing
    arrive_tol: float = 0.04  # m: no creeping round the target
    standoff_min: float = _CONFIG.standoff_min  # m from the ball
    standoff_max: float = _CONFIG.standoff_max  # m from the ball: the farthest blocking point
    goal_margin: float = 0.3  # m: a shot's blocking point stays this far in front of the goal
    ball_speed: float = 0.5  # m/s: how fast a ball that leaves now is taken to travel
    lead_margin_s: float = 0.3  # s: the blocking point is reached this long before that ball
    keepout_performer: float = _CONFIG.keepout_performer  # m
    keepout_teammate: float = _CONFIG.keepout_teammate  # m
    keepout_ball: float = 0.42  # m, except for the reactive strategy, which goes for the ball
    slide_margin: float = 0.15  # m: within this of a keep-out rim it only slides round
    detour_margin: float = 0.1  # m: a body in the way is passed this far outside its slide band
    brake_gain: float = 2.0  # (m/s) per m: closing speed on a body beyond the slide margin
    near_speed: float = 0.4  # m/s: speed limit within the slide margin of a keep-out rim
    aside_gain: float = 2.0  # holding, a step out of a body's way is at most this times its closing speed
    ball_moving: float = 0.25  # m/s: the reactive defender acts above this ball speed
    threat_memory_s: float = 3.0  # s: a shot or pass inferred is acted on this long through GoTo / unknown
    threat_follow_deg: float = 30.0  # deg: ... and as long as the ball is seen rolling within this of its way there
    intercept_horizon_s: float = 3.0
    lost_after_s: float = 0.5
    search_turn_s: float = 1.5
    sweep_speed: float = 0.8  # rad/s
    sweep_period_s: float = 4.0

    def __post_init__(self):
        if not (self.max_speed > 0 and self.max_turn > 0 and 0 < self.standoff_min <= self.standoff_max
                and self.brake_gain > 0 and 0 < self.near_speed and self.slide_margin >= 0
                and self.aside_gain >= 0 and self.goal_margin >= 0):
            raise ValueError(f"bad defender parameters: {self}")


@dataclass(frozen=True)
class Decision:
    """What the defender wants: ``target_xy`` (odometry frame, m; None: hold where it is),
    ``heading`` (rad, odometry frame: the direction it faces, toward the performer; None: keep),
    and ``reason`` (one line)."""

    target_xy: XY | None
    heading: float | None
    reason: str


@dataclass(frozen=True)
class Scene:
    """What the defender knows now, odometry frame: its own ``pose`` (x m, y m, heading rad),
    the ``ball`` and its velocity ``ball_vel`` (m/s; None: unknown), the ``performer`` and the
    static ``objects`` (name -> (x, y) m), the performer's velocity ``performer_vel`` (m/s;
    None: unknown), and whether the ball's place is a fresh measurement (``ball_measured``)."""

    pose: tuple[float, float, float]
    ball: XY | None = None
    ball_vel: XY | None = None
    performer: XY | None = None
    objects: dict[str, XY] = field(default_factory=dict)
    performer_vel: XY | None = None
    #: whether ``ball`` was measured within :data:`MEASURED_S` (not only held where it was last
    #: seen whole, as a ball cut by an image side is)
    ball_measured: bool = True


def _wrap(a: float) -> float:
    return math.atan2(math.sin(a), math.cos(a))


#: Half the camera's horizontal view the defender plans with (rad): a little inside the 30 deg.
HALF_VIEW = math.radians(26.0)
#: The performer is kept at most this far off the optical axis (rad).
PERFORMER_OFF_AXIS = math.radians(22.0)


def _facing(scene: Scene) -> float | None:
    """The direction to face (rad, odometry frame): the performer kept within
    :data:`PERFORMER_OFF_AXIS` of the optical axis, turned within that so that as many of the ball
    (counted twice), the goals and the teammates as possible share the view (the inference needs
    the ball and the performer's target in view); None when the performer was never seen."""
    if scene.performer is None:
        return None
    x, y, _ = scene.pose
    bp = math.atan2(scene.performer[1] - y, scene.performer[0] - x)
    others = [(scene.ball, 2.0, FIELD.ball_radius)] if scene.ball is not None else []
    others += [(p, 1.0, 0.0) for p in scene.objects.values()]
    # (bearing, weight, angular half-width): a near ball counts only when it shows whole (a ball
    # a side of the image cuts keeps the place it was last seen whole at, so one dribbled at the
    # defender from the view's edge would not be seen coming).
    bearings = [(math.atan2(p[1] - y, p[0] - x), w,
                 math.asin(min(1.0, r / max(math.hypot(p[0] - x, p[1] - y), 1e-9)))) for p, w, r in others]
    best, best_score = bp, -1.0
    steps = 11
    for i in range(-steps, steps + 1):
        h = bp + PERFORMER_OFF_AXIS * i / steps
        score = sum(w for b, w, half in bearings if abs(_wrap(b - h)) + half <= HALF_VIEW) - 0.01 * abs(i) / steps
        if score > best_score:
            best, best_score = h, score
    return _wrap(best)


def bodies(scene: Scene, params: DefenderParams, ball: bool = False) -> list[tuple[XY, float, XY, bool]]:
    """The bodies the defender keeps out of: (centre m, keep-out radius m, velocity m/s, robot),
    odometry frame: the performer and each known teammate (robots), and with ``ball`` the ball
    (not a robot: a defender on its way to a blocking point must not touch it first, but one
    giving way to a robot may). Velocities: the ball's and the performer's as measured (capped
    at ``max_speed``: a jump of a track is not a body running; unknown: zero), the teammates'
    zero."""
    def capped(v: XY | None) -> XY:
        if v is None:
            return 0.0, 0.0
        n = math.hypot(*v)
        return v if n <= params.max_speed else (v[0] / n * params.max_speed, v[1] / n * params.max_speed)

    out = []
    if ball and scene.ball is not None:
        out.append((scene.ball, params.keepout_ball, capped(scene.ball_vel), False))
    if scene.performer is not None:
        out.append((scene.performer, params.keepout_performer, capped(scene.performer_vel), True))
    for mate in (TEAMMATE1, TEAMMATE2):
        if mate in scene.objects:
            out.append((scene.objects[mate], params.keepout_teammate, (0.0, 0.0), True))
    return out


def obstacles(scene: Scene, params: DefenderParams, ball: bool = False) -> list[tuple[XY, float]]:
    """The keep-out discs ((centre, radius) m) of :func:`bodies`."""
    return [(c, r) for c, r, _, _ in bodies(scene, params, ball)]


def clearance(params: DefenderParams) -> float:
    """How far outside a keep-out rim a target is put (m): the slide margin, within which
    :func:`drive_twist` never closes on the body, plus the arrival tolerance, so the target can
    be reached rather than circled."""
    return params.slide_margin + params.arrive_tol


def keep_out(target: XY, discs: list[tuple[XY, float]], margin: float = 0.0) -> XY:
    """``target`` moved radially onto the rim of every disc (a keep-out disc grown by ``margin``,
    m) it lies inside."""
    x, y = target
    for _ in range(3):  # overlapping discs: a few passes
        moved = False
        for (cx, cy), r0 in discs:
            r = r0 + margin
            d = math.hypot(x - cx, y - cy)
            if d < r:
                ux, uy = ((x - cx) / d, (y - cy) / d) if d > 1e-9 else (1.0, 0.0)
                x, y, moved = cx + ux * r, cy + uy * r, True
        if not moved:
            break
    return x, y


def blocking_point(me: XY, ball: XY, dest: XY, s_min: float, s_max: float, speed: float | None = None,
                   ball_speed: float = 0.5, margin_s: float = 0.3, clear_m: float = 0.0, step: float = 0.05,
                   on_line_m: float = 0.2, rolling: bool = False) -> XY:
    """A point of the segment from ``ball`` toward ``dest`` between ``s_min`` and ``s_max`` m from
    the ball (m, one frame). Without ``speed``: the one nearest to ``me``. With the defender's
    ``speed`` (m/s): the first one from that nearest point toward ``dest`` that the defender
    reaches ``margin_s`` s before a ball leaving now at ``ball_speed`` m/s would, on a straight
    path that passes no nearer than ``clear_m`` to the ball; else the farthest (a defender beside
    the ball gets ahead of it instead of racing it along its path). A defender already on the
    line (within ``on_line_m``) ahead of the ball stands its ground: the nearest point (being hit
    there is the block); ahead of a ``rolling`` ball it stands where it is, however near the ball
    (a point kept ``s_min`` from a ball that rolls at it recedes as fast as the ball comes, and the
    ball never meets it). A destination nearer than ``s_min`` gives the midpoint of ball and
    destination."""
    dx, dy = dest[0] - ball[0], dest[1] - ball[1]
    n = math.hypot(dx, dy)
    if n < 1e-6:
        return ball
    ux, uy = dx / n, dy / n
    hi = min(s_max, n)
    lo = min(s_min, hi)
    if n <= s_min:
        lo = hi = n / 2.0
    s_me = (me[0] - ball[0]) * ux + (me[1] - ball[1]) * uy
    s = max(lo, min(hi, s_me))
    on_line = s_me >= 0.0 and abs((me[0] - ball[0]) * uy - (me[1] - ball[1]) * ux) <= on_line_m
    if on_line and rolling:
        s = min(hi, s_me)
    if speed is not None and speed > 0.0 and ball_speed > 0.0 and not on_line:
        while s < hi:
            px, py = ball[0] + s * ux, ball[1] + s * uy
            if (math.hypot(px - me[0], py - me[1]) / speed + margin_s <= s / ball_speed
                    and segment_distance(ball, me, (px, py)) >= clear_m):
                break
            s = min(hi, s + step)
    return ball[0] + s * ux, ball[1] + s * uy


def intercept_point(me: XY, ball: XY, vel: XY, speed: float, horizon_s: float, dt: float = 0.05) -> XY:
    """The first point of the ball's straight path (``ball`` + ``vel`` t, m and m/s) that a robot
    at ``me`` moving at ``speed`` m/s reaches no later than the ball; the point of the path
    (within ``horizon_s``) nearest to ``me`` when none is reachable in time."""
    best, best_d = ball, math.inf
    t = 0.0
    while t <= horizon_s + 1e-9:
        p = (ball[0] + vel[0] * t, ball[1] + vel[1] * t)
        d = math.hypot(p[0] - me[0], p[1] - me[1])
        if d <= speed * t:
            return p
        if d < best_d:
            best, best_d = p, d
        t += dt
    return best


def decide(strategy: str, intention: str | None, scene: Scene, params: DefenderParams) -> Decision:
    """The defender's decision (see the module docstring) for ``strategy`` given the intention
    (a module name, or None: unknown) and what it knows (``scene``, odometry frame)."""
    heading = _facing(scene)
    me = scene.pose[:2]
    if strategy == "still":
        return Decision(None, None, "still: stays where it started")
    if strategy == "reactive":
        if scene.ball is None or scene.ball_vel is None:
            return Decision(None, heading, "reactive: ball not known, watching")
        speed = math.hypot(*scene.ball_vel)
        if speed < params.ball_moving:
            return Decision(None, heading, "reactive: ball at rest, watching")
        p = keep_out(intercept_point(me, scene.ball, scene.ball_vel, params.max_speed, params.intercept_horizon_s),
                     obstacles(scene, params), clearance(params))
        for goal_name in SHOT_GOALS.values():
            goal = scene.objects.get(goal_name)
            if goal is not None and math.hypot(p[0] - goal[0], p[1] - goal[1]) < params.goal_margin:
                # A race lost to the goal: the only point left is in its mouth, where the
                # performer walking on after its ball meets the defender.
                return Decision(None, heading, f"{LOST_RACE}{goal_name}")
        return Decision(p, heading, f"reactive: intercept the ball moving at {speed:.2f} m/s")
    if strategy not in ("intention", "oracle"):
        raise ValueError(f"unknown strategy {strategy!r} (expected one of {', '.join(STRATEGIES)})")
    if intention in SHOT_GOALS:
        dest_name, what = SHOT_GOALS[intention], "shot"
    elif intention in PASS_MATES:
        dest_name, what = PASS_MATES[intention], "pass"
    else:
        return Decision(None, heading, f"hold: {intention or 'unknown'}, watching")
    if scene.ball is None:
        return Decision(None, heading, f"hold: {intention} but the ball is not known")
    dest = scene.objects.get(dest_name)
    if dest is None:
        return Decision(None, heading, f"hold: {intention} but {dest_name} is not known")
    far = math.hypot(dest[0] - scene.ball[0], dest[1] - scene.ball[1])
    if what == "pass":  # stop short of the receiver's keep-out
        s_max = min(params.standoff_max, far - params.keepout_teammate - clearance(params))
    else:  # in front of the goal
        s_max = min(params.standoff_max, far - params.goal_margin)
        if shot_lost(scene, intention, params):
            return Decision(None, heading, lost_reason(intention))
    rest = ball_at_rest(scene, params)
    speed = params.ball_speed
    if not rest:  # a ball already under way toward the destination: at least its own speed along the line
        ux, uy = (dest[0] - scene.ball[0]) / max(far, 1e-6), (dest[1] - scene.ball[1]) / max(far, 1e-6)
        speed = max(speed, scene.ball_vel[0] * ux + scene.ball_vel[1] * uy)
    p = blocking_point(me, scene.ball, dest, params.standoff_min, max(s_max, 0.05), params.max_speed,
                       speed, params.lead_margin_s, params.keepout_ball + params.slide_margin if rest else 0.0,
                       rolling=not rest)
    reason = f"{intention}: block the {what} line ball -> {dest_name}"
    discs = obstacles(scene, params, ball=rest)
    if scene.performer is not None and ball_leads(scene, params, scene.performer, p):
        # The ball the performer drives lies between it and the point: the ball meets the
        # defender there before the performer can, so the point keeps out of the performer's
        # disc itself, not of the slide band round it (the ball meets it with the performer's
        # centre some 0.62 m away; the band reaches 0.74 m, and a point kept outside it receded
        # before the dribble as fast as the performer came).
        p = keep_out(p, [d for d in discs if d[0] != scene.performer], clearance(params))
        p = keep_out(p, [(scene.performer, params.keepout_performer)])
    else:
        p = keep_out(p, discs, clearance(params))
    if what == "shot" and math.hypot(p[0] - dest[0], p[1] - dest[1]) < FIELD.robot_radius:
        # moved out of a body's keep-out so far toward the goal that the defender's body would
        # reach into its mouth: no block there either (moved less, it stays a block)
        return Decision(None, heading, f"hold: {intention}, no blocking point clear of {dest_name}")
    return Decision(p, heading, reason)


def shot_lost(scene: Scene, intention: str | None, params: DefenderParams) -> bool:
    """Whether a shot (``intention`` ShootBlue / ShootYellow) can no longer be blocked: its ball
    is nearer the goal (as the defender knows both) than ``goal_margin`` plus ``keepout_ball``, so
    no room is left between them for the defender's body. Following the ball there drives the
    defender into the goal's mouth, where the performer walking on after its ball meets it; a
    defender that holds instead (and steps out of the performer's way) stays clear."""
    goal = scene.objects.get(SHOT_GOALS.get(intention, ""))
    if goal is None or scene.ball is None:
        return False
    return math.hypot(goal[0] - scene.ball[0], goal[1] - scene.ball[1]) < params.goal_margin + params.keepout_ball


def lost_reason(intention: str) -> str:
    """The decision's reason while a shot is lost by its goal (:func:`shot_lost`)."""
    return f"hold: {intention}, the ball too near {SHOT_GOALS[intention]} to block"


def ball_heads_for(scene: Scene, threat: str, params: DefenderParams) -> bool:
    """Whether the ball is seen rolling (at least ``ball_moving``) toward the destination of
    ``threat`` (a shot's goal, a pass's teammate, as the defender knows it): its velocity within
    ``threat_follow_deg`` of the direction from the ball to there. What the defender sees the
    ball do then confirms the threat it inferred, whatever the inference says while the ball
    rolls (the performer pushing a ball reads as GoToBall too)."""
    dest_name = SHOT_GOALS.get(threat) or PASS_MATES.get(threat)
    dest = scene.objects.get(dest_name) if dest_name else None
    if dest is None or scene.ball is None or ball_at_rest(scene, params):
        return False
    dx, dy = dest[0] - scene.ball[0], dest[1] - scene.ball[1]
    n, v = math.hypot(dx, dy), math.hypot(*scene.ball_vel)
    if n < 1e-6:
        return False
    cos = (dx * scene.ball_vel[0] + dy * scene.ball_vel[1]) / (n * v)
    return cos >= math.cos(math.radians(params.threat_follow_deg))


def ball_at_rest(scene: Scene, params: DefenderParams) -> bool:
    """Whether the ball is taken to be at rest (its velocity unknown or below ``ball_moving``):
    only then does the defender keep out of its way. A ball the performer has set rolling is what
    the defender blocks: meeting it is the block, and a defender that kept clear of a moving ball
    could only run beside it."""
    return scene.ball_vel is None or math.hypot(*scene.ball_vel) < params.ball_moving


#: A ball's place is a fresh measurement (:attr:`Scene.ball_measured`) this long (s) after it was
#: last measured: a few frames.
MEASURED_S = 0.25
#: How near (m) beyond touching the defender (centres robot + ball radius apart) the ball, as the
#: defender knows it, counts as having met it (:func:`ball_leads`).
BALL_MEETS_M = 0.03


def ball_leads(scene: Scene, params: DefenderParams, body: XY, me: XY) -> bool:
    """Whether a moving ball (not :func:`ball_at_rest`), measured afresh (``scene.ball_measured``),
    that has not yet met the defender at ``me`` (centres farther apart than robot + ball radius +
    :data:`BALL_MEETS_M`) rolls toward it in the way of ``body`` coming at it (m, odometry
    frame): ahead of the body on the straight line from the body to the defender, within robot +
    ball radius of that line. A robot that drives such a ball (a dribble) meets the defender only
    after the ball does."""
    if scene.ball is None or not scene.ball_measured or ball_at_rest(scene, params):
        return False  # a ball only held where it was last seen whole may have met it already
    reach = FIELD.robot_radius + FIELD.ball_radius
    bx, by = scene.ball[0] - me[0], scene.ball[1] - me[1]
    if math.hypot(bx, by) <= reach + BALL_MEETS_M or scene.ball_vel[0] * bx + scene.ball_vel[1] * by >= 0.0:
        return False  # it has met the defender, or it does not come at it
    wx, wy = me[0] - body[0], me[1] - body[1]
    way = math.hypot(wx, wy)
    if way < 1e-9:
        return False
    ux, uy = wx / way, wy / way
    ax, ay = scene.ball[0] - body[0], scene.ball[1] - body[1]
    along = ax * ux + ay * uy
    return 0.0 < along < way and abs(ax * uy - ay * ux) < reach


def detour(me: XY, target: XY, discs: list[tuple[XY, float]], margin: float) -> XY:
    """Where to head for ``target`` (m, one frame) round keep-out ``discs`` (centre, radius m)
    grown by ``margin``: the target itself while the straight way there clears every grown disc;
    else, for the nearest disc in the way, the point where the way touches it (the tangent on
    the side nearer the target's direction). From inside a grown disc: the target (the slide
    rule of :func:`drive_twist` takes over there). A body that moves (the ball, the performer)
    is passed at full speed rather than followed along its rim."""
    best = None
    for (cx, cy), r0 in discs:
        R = r0 + margin
        d = math.hypot(cx - me[0], cy - me[1])
        if d <= R or segment_distance((cx, cy), me, target) >= R:
            continue
        if math.hypot(target[0] - cx, target[1] - cy) < R:
            continue  # the target itself is by this body: going there is the slide rule's business
        if best is None or d < best[0]:
            best = (d, (cx, cy), R)
    if best is None:
        return target
    d, (cx, cy), R = best
    base = math.atan2(cy - me[1], cx - me[0])
    a = math.asin(min(1.0, R / d))
    want = math.atan2(target[1] - me[1], target[0] - me[0])
    side = min((base + a, base - a), key=lambda h: abs(_wrap(h - want)))
    length = math.sqrt(max(d * d - R * R, 0.0))
    return me[0] + length * math.cos(side), me[1] + length * math.sin(side)


def approach_limit(d: float, r: float, params: DefenderParams) -> float:
    """The fastest the defender may close on a body whose keep-out disc (radius ``r``, m) has its
    centre ``d`` m away (m/s, >= 0): none within ``slide_margin`` of the rim (it slides round),
    beyond that ``brake_gain`` (m/s per m) times the distance left, so it slows down before the
    rim rather than stopping at it from full speed."""
    return max(0.0, params.brake_gain * (d - r - params.slide_margin))


def _limit_approach(vx: float, vy: float, limits: list[tuple[float, float, float]]) -> tuple[float, float]:
    """(vx, vy) (m/s) with its component along each unit vector (nx, ny) at most its limit (m/s,
    >= 0): a few passes of removing each excess, then a scaling toward zero (the zero velocity
    meets every limit, and scaling down keeps the limits met) for whatever the passes left."""
    for _ in range(3):
        for nx, ny, lim in limits:
            over = vx * nx + vy * ny - lim
            if over > 0:
                vx, vy = vx - over * nx, vy - over * ny
    k = 1.0
    for nx, ny, lim in limits:
        toward = vx * nx + vy * ny
        if toward > lim + 1e-12:
            k = min(k, lim / toward)
    return vx * k, vy * k


def drive_twist(scene: Scene, decision: Decision, params: DefenderParams, avoid_ball: bool = True) -> Twist:
    """The robot-frame twist (m/s, rad/s) that carries out ``decision``, yawing to face
    ``decision.heading`` at most ``max_turn``. Translation: toward the target at most
    ``max_speed``; round every keep-out disc (the performer's and the known teammates', the ball's
    too with ``avoid_ball``; positions as the defender knows them): it closes on a body no faster
    than :func:`approach_limit`, within ``slide_margin`` of a rim it slides round (head-on: on
    the left, a fixed side so it does not dither) at most ``near_speed`` plus the body's own
    speed in the direction it moves (:func:`bodies`), gives way to a body that comes at
    it there (moves off at least as fast as it comes, within ``max_speed``; a resting ball's
    keep-out does not stop that, another body's does; holding (no target) it also moves along the
    rim out of the body's line of travel, :func:`_aside`, at up to ``near_speed`` and
    ``aside_gain`` times the body's closing speed), and inside a disc it backs out (never toward
    another body)."""
    x, y, th = scene.pose
    vx = vy = 0.0
    if decision.target_xy is not None:
        ex, ey = decision.target_xy[0] - x, decision.target_xy[1] - y
        d = math.hypot(ex, ey)
        if d > params.arrive_tol:
            v = min(params.max_speed, params.gain * d)
            wx, wy = detour((x, y), decision.target_xy, obstacles(scene, params, ball=avoid_ball),
                            params.slide_margin + params.detour_margin)
            ex, ey = wx - x, wy - y
            dw = math.hypot(ex, ey)
            if dw > 1e-9:
                vx, vy = ex / dw * v, ey / dw * v
    limits, near, gives = [], [], []
    backx = backy = 0.0
    blocking = decision.target_xy is not None
    for (cx, cy), r, body_v, robot in bodies(scene, params, ball=avoid_ball):
        ox, oy = cx - x, cy - y
        d = math.hypot(ox, oy)
        if d < 1e-6:
            continue
        nx, ny = ox / d, oy / d
        toward = vx * nx + vy * ny
        if d < r + params.slide_margin:
            near.append(body_v)
            if toward > 0:
                speed = math.hypot(vx, vy)
                vx, vy = vx - toward * nx, vy - toward * ny  # slide round, never closer
                if math.hypot(vx, vy) < 0.3 * speed:  # head-on: go round on the left
                    vx, vy = -ny * speed, nx * speed
            coming = min(params.max_speed, -(body_v[0] * nx + body_v[1] * ny))  # its own speed toward the defender
            if coming > 0.0 and robot and blocking and d >= r and ball_leads(scene, params, (cx, cy), (x, y)):
                # Standing its ground for the ball: a robot driving a moving ball at a blocking
                # defender meets it only after that ball does (the ball lies between them); the
                # block is the ball meeting it. Inside the keep-out disc it gives way again.
                coming = 0.0
            if coming > 0.0:
                gives.append((nx, ny, coming, body_v))
                away = -(vx * nx + vy * ny)
                if coming > away:
                    # Give way: a body that comes at the defender (the performer does not know
                    # it is there) is not waited for; it moves off at least as fast (the limits
                    # below still keep it from backing into another body).
                    vx, vy = vx - (coming - away) * nx, vy - (coming - away) * ny
        if d < r:
            back = min(params.max_speed, params.gain * (r - d))
            backx, backy = backx - back * nx, backy - back * ny
        limits.append((nx, ny, approach_limit(d, r, params), robot))
    vx, vy = _limit_approach(vx + backx, vy + backy, [lim[:3] for lim in limits])
    v = math.hypot(vx, vy)
    cap = params.max_speed
    if v > 1e-12:
        for bvx, bvy in near:
            # Within a body's slide band: at most near_speed, plus what the body itself moves in
            # the same direction (a teammate stands still; a performer running beside the
            # defender can be overtaken, not only followed). A scaling: no limit above is undone.
            cap = min(cap, params.near_speed + max(0.0, (bvx * vx + bvy * vy) / v))
    if v > cap:
        vx, vy = vx / v * cap, vy / v * cap
    holding = decision.target_xy is None
    for nx, ny, coming, body_v in gives:
        # The speed limits above scale the whole velocity; giving way keeps its share: the part
        # along the rim is what gives (within max_speed), and only while no body is closed on.
        away = -(vx * nx + vy * ny)
        if away < coming - 1e-12 or holding:
            if holding:
                back = max(coming, away)  # backing out of the disc may be faster than the body comes
                room = math.sqrt(max(params.max_speed ** 2 - back ** 2, 0.0))
                # Nothing to block: it also steps out of the body's line of travel, along the
                # rim to the side of that line it is on, so a body that walks on does not drive
                # it before it (into a goal's frame or the field's end) but passes it; at most
                # aside_gain times its closing speed (a few cm/s of noise is no reason to slide).
                ways = [(-back * nx + ux, -back * ny + uy) for ux, uy in
                        _aside(nx, ny, body_v, min(room, params.near_speed, params.aside_gain * coming))]
                ways.append((-back * nx, -back * ny))
            else:
                room = math.sqrt(max(params.max_speed ** 2 - coming ** 2, 0.0))
                tx, ty = vx + away * nx, vy + away * ny  # the part along the rim
                t = math.hypot(tx, ty)
                k = min(1.0, room / t) if t > 1e-12 else 0.0
                ways = [(tx * k - coming * nx, ty * k - coming * ny)]
            # Boxed (another robot behind it, e.g. the receiver of a pass it blocks): it slides
            # out of the body's line of travel along the rim, backing only as much as it can.
            for back in (coming, 0.5 * coming, 0.0):
                room = math.sqrt(max(params.max_speed ** 2 - back ** 2, 0.0))
                ways += [(-back * nx + ux, -back * ny + uy) for ux, uy in _aside(nx, ny, body_v, room)]
            # A robot is given way to even into a resting ball's keep-out (a ball nudged is no
            # collision); never into another robot's.
            for wx, wy in ways:
                if all(wx * lx + wy * ly <= lim + 1e-12 for lx, ly, lim, robot in limits if robot):
                    vx, vy = wx, wy
                    break
    wz = 0.0
    if decision.heading is not None:
        err = _wrap(decision.heading - th)
        wz = max(-params.max_turn, min(params.max_turn, params.turn_gain * err))
    c, s = math.cos(th), math.sin(th)
    return Twist(c * vx + s * vy, -s * vx + c * vy, wz)  # odometry frame -> robot frame


def _aside(nx: float, ny: float, body_v: XY, speed: float) -> list[XY]:
    """The two velocities (m/s) of size ``speed`` along the rim of a body in direction (nx, ny)
    from the defender (unit), the one that leads out of the body's line of travel (velocity
    ``body_v``, m/s) first: the defender lies on one side of that line, and moves further to that
    side. Head-on (within 1 deg of the line) the left of the body's travel comes first."""
    t1, t2 = (-ny * speed, nx * speed), (ny * speed, -nx * speed)
    # The defender relative to the body is (-nx, -ny); its side of the body's line of travel:
    side = body_v[0] * -ny - body_v[1] * -nx  # cross(body_v, defender - body)
    v = math.hypot(*body_v)
    if v < 1e-9 or abs(side) <= math.sin(math.radians(1.0)) * v:
        side = 1.0  # the left of the body's travel
    lx, ly = -body_v[1], body_v[0]  # the left of the body's travel
    first = t1 if (t1[0] * lx + t1[1] * ly) * side > 0 else t2
    return [first, t2 if first is t1 else t1]


def to_robot_frame(pose: tuple[float, float, float], p: XY) -> XY:
    """Odometry-frame point ``p`` (m) in the robot frame of ``pose`` (x forward, y left, m)."""
    x, y, th = pose
    dx, dy = p[0] - x, p[1] - y
    c, s = math.cos(th), math.sin(th)
    return c * dx + s * dy, -s * dx + c * dy


#: Arbiter reasons (intentbot.safety.BaseArbiter) under which the role may still turn in place to
#: search: the inference is alive, only the performer's track is stale.
SEARCH_ALLOWED = ("performer track stale",)


def base_twist(arbiter_mode: str, arbiter_reason: str, arbiter_twist: Twist, role_twist: Twist) -> tuple[Twist, str]:
    """What reaches the base when a role runs (pure): teleop and every stop of the arbiter win
    (estop, stale or missing intentions), except that a stale performer track lets the role search
    (it holds position and turns: the twist passed is the role's own search twist); while the
    arbiter watches, the role drives. Returns (twist, who)."""
    if arbiter_mode == "teleop":
        return arbiter_twist, "teleop"
    if arbiter_mode == "watch":
        return role_twist, "role"
    if arbiter_mode == "stop" and arbiter_reason in SEARCH_ALLOWED:
        return Twist(0.0, 0.0, role_twist.wz), "role search"
    return Twist(), f"stop: {arbiter_reason}"


#: How much odometry (s) the role keeps to place a track frame at the pose it was taken from: a
#: frame reaches the role some 20-100 ms after its capture, and a robot turning at 0.8 rad/s turns
#: 0.04 rad in 50 ms, which at the turn's start and end sweeps a ball 1.5 m away by 6 cm: a ghost
#: velocity of the ball, which the reactive strategy chased and which made a resting ball look
#: rolling (its keep-out then lapses).
POSE_HISTORY_S = 1.0


def _pose_at(history, stamp: float, default: tuple[float, float, float]) -> tuple[float, float, float]:
    """The pose at ``stamp`` from ``history`` ((stamp, pose) in time order): linear between the two
    around it (the heading the short way round), else the nearest end; ``default`` when empty."""
    if not history:
        return default
    if stamp <= history[0][0]:
        return history[0][1]
    if stamp >= history[-1][0]:
        return history[-1][1]
    newer = history[-1]
    for older in reversed(history):  # from the newest: a frame is a few poses old
        if older[0] <= stamp:
            (t0, p0), (t1, p1) = older, newer
            k = 0.0 if t1 <= t0 else (stamp - t0) / (t1 - t0)
            return (p0[0] + k * (p1[0] - p0[0]), p0[1] + k * (p1[1] - p0[1]),
                    _wrap(p0[2] + k * _wrap(p1[2] - p0[2])))
        newer = older
    return history[0][1]


class ObjectMemory:
    """Where each object is, in the odometry frame, from the robot's own tracks (see the module
    docstring). ``mount``/``intr``: the robot's camera (:mod:`robot.camera_model`)."""

    def __init__(self, mount, intr, *, static_alpha: float = 0.3, vel_tau_s: float = 0.25, fresh_s: float = 0.1):
        self.mount, self.intr = mount, intr
        self.static_alpha, self.vel_tau_s, self.fresh_s = static_alpha, vel_tau_s, fresh_s
        self.pos: dict[str, XY] = {}
        self.seen_at: dict[str, float] = {}
        self.vel: dict[str, XY] = {}  # each mover's velocity (m/s, odometry frame), low-passed
        self.whole: set[str] = set()  # static objects seen whole (not cut by an image side) at least once
        self.cut_width: dict[str, float] = {}  # static objects seen only cut: the widest box so far (px)
        self.measured_at: dict[str, float] = {}  # when each object's place was last measured (not only held)

    @property
    def ball_vel(self) -> XY | None:
        return self.vel.get(BALL)

    @property
    def performer_vel(self) -> XY | None:
        return self.vel.get(PERFORMER)

    def floor_point(self, track) -> XY | None:
        """A track's object centre in the robot frame (m), or None (above the horizon, or cut by
        the image's bottom edge: its contact point is not in the image)."""
        if track.bottom >= self.intr.height - 1.5:
            return None
        p = pixel_to_floor(track.u, track.bottom, self.mount, self.intr)
        if p is None:
            return None
        return self._centre(track.name, p)

    def cut_range(self, track) -> float | None:
        """For a track cut by the image's bottom edge: the farthest its object's centre can be
        (m, from the robot's centre), i.e. the floor point at the bottom row of its column (its
        contact point lies nearer, below the image) moved out by its radius; None when that row
        looks above the horizon."""
        p = pixel_to_floor(track.u, self.intr.height - 1.0, self.mount, self.intr)
        return None if p is None else math.hypot(*self._centre(track.name, p))

    def near_body_point(self, track, bound: float | None) -> XY | None:
        """For the ball, a performer or a teammate so near that the image's bottom edge cuts its box
        (``bound``: :meth:`cut_range`, None when it is not cut), whose box no side of the image
        cuts: its centre in the robot frame (m) ranged by its size (a body's width, the ball's
        larger extent: :func:`inference.estimation.observer_point`), no farther than ``bound``.
        Else None. Its last range held at a bound 0.57 m away kept a performer that walked on to
        0.45 m where it was, coming at the defender at zero speed, so nothing gave way; a ball
        dribbled at the defender held so read as at rest, and was not stood for."""
        if bound is None or track.name not in (BALL, PERFORMER, TEAMMATE1, TEAMMATE2) or cut_by_side(track, self.intr):
            return None
        q = observer_point(track, track.name, FIELD, self.intr, self.mount)
        d = math.hypot(*q)
        return q if d <= bound or d < 1e-6 else (q[0] * bound / d, q[1] * bound / d)

    def _centre(self, name: str, p: XY) -> XY:
        """An object's centre (robot frame, m) from the floor point ``p`` of its lowest image row:
        an upright body's lies its radius further out, the ball's only as far as
        :func:`robot.camera_model.sphere_centre_beyond` says (moved out by its whole radius it
        read 0.09 m too far at 0.7 m)."""
        d = math.hypot(*p)
        if d <= 1e-6:
            return p
        r = OBJECT_RADII.get(name, 0.0)
        if name == BALL:
            r = sphere_centre_beyond(math.hypot(p[0] - self.mount.forward, p[1]), r, self.mount.height)
        return p[0] + p[0] / d * r, p[1] + p[1] / d * r

    def update(self, frame, pose: tuple[float, float, float], now: float) -> None:
        """Fold one track frame in, seen from ``pose`` (odometry frame) at ``now`` (s)."""
        x, y, th = pose
        c, s = math.cos(th), math.sin(th)
        best: dict[str, object] = {}
        for t in frame.tracks:
            if t.name not in OBJECT_RADII or t.status.value not in ("confirmed", "coasting"):
                continue
            if t.since_seen_s > self.fresh_s:
                continue
            if t.name not in best or t.age_s > best[t.name].age_s:
                best[t.name] = t  # the longest-lived track of a class
        for name, t in best.items():
            old = self.pos.get(name)
            if name == BALL and old is not None and cut_by_side(t, self.intr):
                # A ball the image's side cuts shows a sliver: its column and lowest row are the
                # sliver's (leaving the view, its box's bottom row rose and the ball seemed to
                # roll away at 0.4-0.7 m/s). Still in view: kept where it was last seen whole.
                self.seen_at[name] = now
                continue
            p = self.floor_point(t)
            # Seen, but its floor contact is below the image (near) or unmeasurable: a body seen
            # whole across is ranged by its width; else the new bearing at the last known range
            # (it is still in view, not lost), no farther than a contact below the image allows
            # (an object coming nearer must not be kept far).
            bound = self.cut_range(t) if p is None and t.bottom >= self.intr.height - 1.5 else None
            if p is None:
                p = self.near_body_point(t, bound)
            if p is None:
                from inference.view import azimuth_of_column

                rng = math.hypot(old[0] - x, old[1] - y) if old is not None else None
                if bound is not None:
                    rng = bound if rng is None else min(rng, bound)
                if rng is not None:
                    az = azimuth_of_column(t.u, self.intr)
                    p = (rng * math.cos(az), rng * math.sin(az))
            if p is None:
                continue
            q = (x + c * p[0] - s * p[1], y + s * p[0] + c * p[1])
            old_t = self.seen_at.get(name)
            if name in STATIC:
                # A box the image's left or right side cuts has its centre column off the
                # object's centre, the more so the less of it shows: such a sighting stands in
                # only until a whole one comes (which replaces it), and only while no wider cut
                # box was seen (a sliver at the image's edge is the object's end, not its centre).
                cut = cut_by_side(t, self.intr)
                shown = self.cut_width.get(name)
                if cut and (name in self.whole or (shown is not None and t.width < CUT_KEEP * shown)):
                    self.seen_at[name] = now
                    continue
                if cut:
                    self.cut_width[name] = max(t.width, shown or 0.0)
                elif name not in self.whole:
                    self.whole.add(name)
                    old = None
            if name in STATIC and old is not None:
                a = self.static_alpha
                q = (old[0] + a * (q[0] - old[0]), old[1] + a * (q[1] - old[1]))
            elif name in MOVERS and old is not None and old_t is not None and now - old_t <= 0.5:
                dt = now - old_t
                if dt > 1e-3:
                    raw = ((q[0] - old[0]) / dt, (q[1] - old[1]) / dt)
                    k = min(1.0, dt / self.vel_tau_s)
                    v = self.vel.get(name) or (0.0, 0.0)
                    self.vel[name] = (v[0] + k * (raw[0] - v[0]), v[1] + k * (raw[1] - v[1]))
            elif name in MOVERS:
                self.vel[name] = (0.0, 0.0)
            self.pos[name] = q
            self.seen_at[name] = now
            self.measured_at[name] = now


class DefenderRole:
    """The defender as the daemon runs it: feed it track frames (:meth:`on_tracks`), intentions
    (:meth:`on_intention`) and the odometry pose (:meth:`set_pose`); each control tick
    :meth:`tick` gives the robot-frame twist and the :class:`Decision`. Thread-safe (zenoh
    callbacks feed it, the control loop ticks it). ``engaged``: until :meth:`engage`, it only
    watches (an experiment's start); ``oracle``: the true intention for the ``oracle`` strategy
    (None: not known yet, it holds as on unknown until :meth:`tell`)."""

    def __init__(self, mount, intr, params: DefenderParams | None = None, strategy: str = "intention",
                 oracle: str | None = None, engaged: bool = True):
        if strategy not in STRATEGIES:
            raise ValueError(f"unknown strategy {strategy!r} (expected one of {', '.join(STRATEGIES)})")
        self.params = params or DefenderParams()
        self.strategy, self.oracle = strategy, oracle
        self.memory = ObjectMemory(mount, intr)
        self.engaged = engaged
        self._lock = threading.Lock()
        self.pose = (0.0, 0.0, 0.0)
        #: (stamp s, pose) of the last POSE_HISTORY_S of odometry: each track frame is placed at
        #: the pose the robot had when the frame was taken (:meth:`pose_at`).
        self._poses: deque = deque()
        self.intention: str | None = None
        self._lost_since: float | None = None
        self._threat: str | None = None
        self._threat_at = -math.inf
        self._lost_shot: str | None = None  # a shot held as lost by its goal while its ball rolls
        self._lost_race: str | None = None  # reactive: the reason it holds, a race lost to a goal
        self.last: Decision = Decision(None, None, "starting")

    def ready(self, now: float | None = None, facing_tol: float = 0.1) -> bool:
        """The performer and the ball seen within ``lost_after_s`` (``now``: s, wall clock), and
        the robot turned to within ``facing_tol`` (rad) of the heading its last decision wants
        (a robot still turning sees the ball sweep across its view, which reads as motion)."""
        import time

        now = time.time() if now is None else now
        with self._lock:
            seen = [self.memory.seen_at.get(n) for n in (PERFORMER, BALL)]
            want = self.last.heading
            turned = want is None or abs(_wrap(want - self.pose[2])) <= facing_tol
            return turned and all(t is not None and now - t <= self.params.lost_after_s for t in seen)

    def engage(self) -> None:
        with self._lock:
            self.engaged = True

    def tell(self, intention: str | None) -> None:
        """Tell the ``oracle`` strategy the true intention (an experiment's clock decides when:
        how late the truth may come and still be acted on in time)."""
        with self._lock:
            self.oracle = intention

    def set_pose(self, pose: tuple[float, float, float], stamp: float | None = None) -> None:
        """The robot's odometry pose (x m, y m, heading rad) at ``stamp`` (s, the clock of the
        track frames' stamps, the wall clock; default now)."""
        import time

        stamp = time.time() if stamp is None else stamp
        with self._lock:
            self.pose = pose
            h = self._poses
            if h and stamp < h[-1][0]:
                h.clear()  # the clock went back: start the history again
            h.append((stamp, pose))
            while len(h) > 2 and stamp - h[1][0] >= POSE_HISTORY_S:
                h.popleft()

    def pose_at(self, stamp: float) -> tuple[float, float, float]:
        """The odometry pose at ``stamp`` (s), interpolated between the poses set around it; the
        oldest or newest one kept outside them (see :data:`POSE_HISTORY_S`)."""
        with self._lock:
            return _pose_at(self._poses, stamp, self.pose)

    def on_tracks(self, frame, now: float) -> None:
        """Fold a track frame in, taken at ``now`` (s: its stamp), placed at the pose of that moment."""
        with self._lock:
            self.memory.update(frame, _pose_at(self._poses, now, self.pose), now)

    def on_intention(self, intention: str | None, now: float | None = None) -> None:
        """The performer's inferred intention (a module name, or None: unknown) at ``now`` (s,
        wall clock). A shot or pass is remembered: GoToBall rises during a shot too, so a GoTo or
        unknown answer within ``threat_memory_s`` of a shot or pass keeps that threat, and so does
        every such answer while the ball is seen rolling toward the threat's destination
        (:func:`ball_heads_for`, checked each :meth:`tick`)."""
        import time

        now = time.time() if now is None else now
        with self._lock:
            if intention in SHOT_GOALS or intention in PASS_MATES:
                self._threat, self._threat_at = intention, now
                self.intention = intention
            elif self._threat is not None and now - self._threat_at <= self.params.threat_memory_s:
                self.intention = self._threat
            else:
                self._threat = None
                self.intention = intention

    def scene(self, now: float) -> Scene:
        m = self.memory
        def fresh(name: str) -> bool:
            return name in m.seen_at and now - m.seen_at[name] <= 0.5

        return Scene(self.pose, m.pos.get(BALL), m.ball_vel if fresh(BALL) else None, m.pos.get(PERFORMER),
                     {k: v for k, v in m.pos.items() if k in STATIC}, m.performer_vel if fresh(PERFORMER) else None,
                     BALL in m.measured_at and now - m.measured_at[BALL] <= MEASURED_S)

    def tick(self, now: float) -> tuple[Twist, Decision]:
        """This tick's robot-frame twist and decision (``now``: s, the clock of :meth:`on_tracks`)."""
        with self._lock:
            p = self.params
            sc = self.scene(now)
            if self.strategy == "still":
                self.last = Decision(None, None, "still: stays where it started")
                return Twist(), self.last
            seen = self.memory.seen_at.get(PERFORMER)
            if seen is None or now - seen > p.lost_after_s:
                self._lost_since = self._lost_since if self._lost_since is not None else now
                self.last = self._search(sc, now - self._lost_since)
                return drive_twist(sc, self.last, p), self.last
            self._lost_since = None
            if (self._threat is not None and now - self._threat_at <= p.threat_memory_s
                    and ball_heads_for(sc, self._threat, p)):
                self._threat_at = now  # the ball goes where the threat said: it stands
                self.intention = self._threat
            if not self.engaged:
                self.last = Decision(None, _facing(sc), "waiting for the start, watching")
            else:
                intention = self.oracle if self.strategy == "oracle" else self.intention
                if self._lost_shot is not None and (self._lost_shot != intention or ball_at_rest(sc, p)):
                    self._lost_shot = None  # another intention, or the ball stopped: decide afresh
                if self._lost_shot is None and self.strategy != "reactive" and shot_lost(sc, intention, p):
                    self._lost_shot = intention
                if self._lost_shot is not None:
                    # latched while that ball rolls: the estimates of a ball by the goal jitter
                    # across the bound, and a defender must not dither between blocking and holding
                    self.last = Decision(None, _facing(sc), lost_reason(intention))
                elif self._lost_race is not None and not ball_at_rest(sc, p):
                    self.last = Decision(None, _facing(sc), self._lost_race)  # the same latch, reactive
                else:
                    self.last = decide(self.strategy, intention, sc, p)
                    self._lost_race = self.last.reason if self.last.reason.startswith(LOST_RACE) else None
            return drive_twist(sc, self.last, p, avoid_ball=self.strategy != "reactive" and ball_at_rest(sc, p)), self.last

    def _search(self, sc: Scene, lost_for: float) -> Decision:
        """Hold position; turn toward the performer's last position, then sweep."""
        p = self.params
        th = sc.pose[2]
        last = _facing(sc)
        if last is not None and lost_for < p.search_turn_s and abs(_wrap(last - th)) > 0.1:
            return Decision(None, last, "search: turning toward the performer's last position")
        side = 1.0 if last is None or _wrap(last - th) >= 0 else -1.0
        k = int(max(0.0, lost_for - p.search_turn_s) // p.sweep_period_s)
        direction = side if k % 2 == 0 else -side
        # a heading a little ahead of the current one: drive_twist turns toward it at a bounded rate
        step = min(p.max_turn, p.sweep_speed) / p.turn_gain
        return Decision(None, _wrap(th + direction * step), "search: sweeping")
