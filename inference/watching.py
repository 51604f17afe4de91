"""Active watching: where the observer turns (and, a little, moves) to see what it needs.

A pure controller on the observer's own memory (:class:`inference.memory.ObjectMemory`: objects
and performers in its body frame, m, +x forward, +y left, with their age) and the leading
candidate modules' objects. Output: a robot-frame body twist (vx, vy m/s, wz rad/s), bounded.

Rules, in order:

1. **Keep clear**: any body the observer remembers (performers, teammates, the ball) nearer than
   ``clearance_m`` (centre to centre) pushes the observer straight away from it, harder the
   nearer it is, at ``max_speed`` from ``brace_m`` in; the observer never drives toward
   anything. A performer does not know the observer is there: one that comes at it (its
   velocity over the ground, :attr:`inference.estimation.PerformerViewEstimator.velocity`,
   toward the observer) is kept clear of by where it will pass nearest within ``lookahead_s``
   (the observer standing): the nearer that point, the faster the observer steps out of its
   line of travel, square to it and to the side it is on, at up to ``escape_speed``, so that
   the performer passes rather than drives the observer before it; one whose way passes
   farther than ``clearance_m`` is no reason to move. It knows no wall, so translation is kept
   on a leash: it never strays more than ``leash_m`` (by its own odometry) from where it
   started, which keeps it off the walls it started clear of; at the leash it still slides
   along it, and only a body nearer than ``brace_m`` is escaped past the leash, up to
   ``escape_leash_m`` (a wall is a risk, a robot that drives into the observer a certainty).
   A remembered body is taken as near as its uncertainty allows: its distance less what its
   1-sigma uncertainty grew since it was seen (at most ``doubt_cap_m``; odometry drifts, so a
   teammate seen 8 s before may stand 0.2 m nearer than remembered).
   **It moves only over ground it has seen**: the camera sees ahead only, and a body it never
   saw (a teammate beside or behind it, a ball that rolled there) is not in its memory. The
   controller keeps, per sector of bearing (``SEEN_SECTORS`` of them, in its odometry frame),
   when that sector was last inside the field of view; a translation goes ahead only toward
   ground whose sectors within ``way_half_rad`` of its direction (a body beside the path
   reaches into it) were all in view within ``seen_s``, else it turns to the nearest such
   direction within 75 degrees (only its part along the wanted one), else it is dropped: the
   observer stands. The one exception is a body nearer than ``brace_m`` where it was seen
   (not where it may be by its uncertainty), now or on its way (a collision certain outweighs
   one possible): that escape goes on, seen or not, and a
   performer coming nearly head-on (the observer within ``body_radius_m`` of its line of
   travel) is stepped aside from on the side that was seen, if only one was. A step round a
   body hiding the performer (rule 4) over ground not seen first turns to look at it.
2. **Performer in view**: keep it there, and keep in view with it as many of the leading
   candidates' objects as fit in the field of view less ``margin_rad`` each side (the farthest
   from the performer dropped first). No turn while everything wanted is already in that window
   (a still camera gives steadier tracks); else turn toward the window's centre. While an
   object the modules need has never been located, the floor points 1 and 2 m ahead of the
   performer's travel are framed too, and, once it came to rest
   (:meth:`inference.intention.IntentionEngine.came_to_rest`), first the point
   :data:`REACH_AHEAD_M` ahead of it.
3. **Performer lost but remembered**: turn toward where it was last seen (its remembered bearing,
   moved by the observer's own motion).
4. **Lost behind a nearer body**: a performer lost where a remembered body nearer to the
   observer (a teammate, another performer) covers its bearing (their angular half-widths, from
   ``body_radius_m``, overlap) is looked for around that body: the observer turns toward it and
   steps sideways, to the side the performer was moving to across the line of sight (else the
   side it was on), at ``max_speed`` (on its leash; together with keeping clear, never toward
   a body inside the clearance), for up to ``hidden_s``; parallax moves the nearer body across
   the image faster than the farther performer.
5. **Never seen, or not where remembered**: after ``search_delay_s`` (a performer in the image
   may not have a confirmed track yet), sweep, turning at ``sweep_rate`` toward the side it was
   last seen on (else left).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from inference.memory import EgoMotion, ObjectMemory, displacement

#: Memory keys of the bodies the observer keeps clear of (besides every performer).
BODIES = ("ball", "teammate1", "teammate2")
#: Memory keys of the bodies that may hide a performer (besides every other performer; the ball
#: is too small to hide a robot).
SCREENS = ("teammate1", "teammate2")
#: A hidden performer moving across the line of sight at least this fast (m/s) is looked for on
#: the side it moves to (it comes out there), not the side it was last seen on.
CROSSING_MPS = 0.05
#: The ground round the observer is kept as this many sectors of bearing (10 degrees each) for
#: when each was last in view (see rule 1 of the module docstring).
SEEN_SECTORS = 36
#: The directions tried, in order, for a translation whose own way is over ground not seen
#: (rad from the wanted direction): the nearest first, up to 75 degrees.
WAY_TURNS = tuple(s * math.radians(a) for a in (15, 30, 45, 60, 75) for s in (1.0, -1.0))
#: A performer that came and stopped has what it came to within reach: the floor point this far
#: (m) ahead of it (a robot's radius, a ball's, and a little) is framed first.
REACH_AHEAD_M = 0.35


def _wrap(a: float) -> float:
    return math.atan2(math.sin(a), math.cos(a))


def _clamp(x: float, lim: float) -> float:
    return max(-lim, min(lim, x))


@dataclass(frozen=True)
class WatchDecision:
    """A command and why: ``twist`` (EgoMotion), ``mode`` ("watch", "reacquire", "look_around",
    "sweep"), ``target`` (the bearing turned toward, rad, None when not turning to a target)."""

    twist: EgoMotion
    mode: str
    target: float | None = None


class WatchController:
    """See the module docstring. ``hfov``: the observer's horizontal field of view (rad);
    ``max_turn`` (rad/s), ``max_speed`` (m/s): bounds; ``gain``: turn rate per rad of error;
    ``lost_s``: a performer unseen this long while its remembered bearing is in front is not
    there any more: sweep; ``escape_speed`` (m/s, at least ``max_speed``): the bound while
    keeping clear of a body that comes at the observer or is nearer than ``brace_m``;
    ``seen_s`` (s): ground last in view longer ago than this is not known to be clear (a teammate
    seen there stays remembered about this long); ``way_half_rad``: the half-width of the way a
    translation needs seen (rad: a body of ``body_radius_m`` beside the observer's own path, at
    the clearance, reaches into about 30 degrees of it); ``doubt_cap_m``: the most a remembered
    body is taken nearer for its uncertainty (m)."""

    def __init__(self, hfov: float, max_turn: float = 1.2, gain: float = 2.5, margin_rad: float = 0.15,
                 sweep_rate: float = 1.2, clearance_m: float = 0.75, max_speed: float = 0.25,
                 leash_m: float = 0.5, lost_s: float = 1.0, centre_deadband: float = math.radians(10.0),
                 search_delay_s: float = 0.5, body_radius_m: float = 0.2, hidden_s: float = 4.0,
                 brace_m: float = 0.55, escape_leash_m: float = 1.0, escape_speed: float = 0.5,
                 lookahead_s: float = 1.0, seen_s: float = 20.0, way_half_rad: float = math.radians(30.0),
                 doubt_cap_m: float = 0.3):
        self.hfov = float(hfov)
        self.max_turn, self.gain, self.margin = float(max_turn), float(gain), float(margin_rad)
        self.sweep_rate = float(sweep_rate)
        self.clearance_m, self.max_speed, self.leash_m = float(clearance_m), float(max_speed), float(leash_m)
        self.lost_s = float(lost_s)
        self.centre_deadband = float(centre_deadband)
        self.search_delay_s = float(search_delay_s)
        self.body_radius_m, self.hidden_s = float(body_radius_m), float(hidden_s)
        self.brace_m, self.escape_leash_m = float(brace_m), max(float(escape_leash_m), float(leash_m))
        self.escape_speed = max(float(escape_speed), self.max_speed)
        self.lookahead_s = float(lookahead_s)
        self.seen_s, self.way_half = float(seen_s), float(way_half_rad)
        self.doubt_cap_m = float(doubt_cap_m)
        self._clock = 0.0  # s of odometry (the sum of the dt given to moved)
        self._yaw = 0.0  # the observer's heading in the frame it started in (rad, odometry)
        self._seen_at: list[float | None] = [None] * SEEN_SECTORS  # clock when each sector was in view
        self._unseen_s = 0.0
        self._dt = 0.0
        self._home = (0.0, 0.0)  # where the observer started, in its current frame (m)
        self._sweep_sign = 1.0
        self._last: EgoMotion = EgoMotion()
        #: The last :class:`WatchDecision` (None before the first).
        self.last: WatchDecision | None = None

    def reset(self) -> None:
        """Start afresh where the observer stands now: the leash's origin here, no search under way.
        (Called from another thread than :meth:`step`: one tuple assignment each.)"""
        self._home = (0.0, 0.0)
        self._unseen_s = 0.0
        self._seen_at = [None] * SEEN_SECTORS

    def moved(self, twist, dt: float) -> None:
        """The observer held ``twist`` for ``dt`` s (its own odometry): keeps the leash's origin
        in the observer's current frame."""
        from inference.memory import move_point

        d = displacement(twist, dt)
        self._home = move_point(self._home, d)
        self._dt = dt if (math.isfinite(dt) and dt > 0.0) else 0.0
        self._clock += self._dt
        self._yaw = _wrap(self._yaw + d.dth)

    def _sector(self, bearing: float) -> int:
        """The sector (index) of a bearing (rad, the observer's current frame)."""
        a = (self._yaw + bearing) % (2.0 * math.pi)
        return min(SEEN_SECTORS - 1, int(a / (2.0 * math.pi) * SEEN_SECTORS))

    def _look(self) -> None:
        """Mark the sectors inside the field of view now as seen."""
        width = 2.0 * math.pi / SEEN_SECTORS
        half = self.hfov / 2.0
        for i in range(SEEN_SECTORS):
            if abs(_wrap((i + 0.5) * width - self._yaw)) <= half:
                self._seen_at[i] = self._clock

    def ground_seen(self, bearing: float) -> bool:
        """Whether the ground toward ``bearing`` (rad, the observer's frame) was all in view
        within ``seen_s``: the sector of that bearing and every sector whose centre lies within
        ``way_half_rad`` of it."""
        width = 2.0 * math.pi / SEEN_SECTORS
        own = self._sector(bearing)
        for i, at in enumerate(self._seen_at):
            if i == own or abs(_wrap((i + 0.5) * width - self._yaw - bearing)) <= self.way_half:
                if at is None or self._clock - at > self.seen_s:
                    return False
        return True

    def _seen_way(self, vx: float, vy: float) -> tuple[float, float]:
        """(vx, vy) if its way is over ground seen (:meth:`ground_seen`), else its part along the
        nearest direction that is (within 75 degrees), else (0, 0)."""
        n = math.hypot(vx, vy)
        if n <= 1e-9:
            return vx, vy
        phi = math.atan2(vy, vx)
        if self.ground_seen(phi):
            return vx, vy
        for turn in WAY_TURNS:
            if self.ground_seen(phi + turn):
                s = n * math.cos(turn)
                return s * math.cos(phi + turn), s * math.sin(phi + turn)
        return 0.0, 0.0

    def step(self, engine, estimates, dt: float, candidates: int = 2, ego=None) -> EgoMotion:
        """One control period with an :class:`inference.intention.IntentionEngine`: account for
        the observer's motion over the last ``dt`` s (``ego``: its measured body twist, vx vy m/s,
        wz rad/s; None: the last command was held), frame the performer of the first
        (oldest-track) estimate and the objects of its ``candidates`` leading modules; the twist
        to hold next (:attr:`last` has the whole decision)."""
        self.moved(self._last if ego is None else ego, dt)
        focus: list[str] = []
        ahead: tuple[float, ...] = ()
        # Every tracked performer's velocity over the ground (m/s, observer frame), for keeping
        # clear of one that comes at the observer.
        velocities = {f"performer:{tid}": v for tid, r in engine.robots.items()
                      if (v := getattr(r.estimator, "velocity", None)) is not None}
        if estimates:
            est = min(estimates, key=lambda e: e.track_id)
            for name in est.candidates[:candidates]:
                for obj in engine.objects.get(name, ()):
                    if obj not in focus:
                        focus.append(obj)
            wanted = set().union(*engine.objects.values()) if engine.objects else set()
            known = {n for n, e in engine.memory.entries.items() if e.sigma <= engine.max_sigma_m}
            robot = engine.robots.get(est.track_id)
            if wanted - known and robot is not None:
                ahead = self.ahead_bearings(robot.estimator)
                if engine.came_to_rest(est.track_id):
                    ahead = self.ahead_bearings(robot.estimator, (REACH_AHEAD_M,)) + ahead
        return self.command(engine.memory, tuple(focus), ahead, velocities).twist

    @staticmethod
    def ahead_bearings(estimator, distances: tuple[float, ...] = (1.0, 2.0)) -> tuple[float, ...]:
        """Bearings (rad, observer frame) of the floor points ``distances`` (m) ahead of the
        performer along its direction of travel (``estimator``: its
        :class:`inference.estimation.PerformerViewEstimator`): what it moves toward, where the
        objects it pursues are likely to be. Empty while its heading is unknown."""
        h, p = estimator.heading, estimator.position
        if h is None or p is None:
            return ()
        return tuple(math.atan2(p[1] + d * math.sin(h), p[0] + d * math.cos(h)) for d in distances)

    def command(self, memory: ObjectMemory, focus: tuple[str, ...] = (), ahead: tuple[float, ...] = (),
                velocities: dict[str, tuple[float, float]] | None = None) -> WatchDecision:
        """The twist for now from the memory and the leading candidates' objects ``focus``, the
        bearings ``ahead`` of the performer (rad) to frame with it while some object is still
        unknown, and ``velocities`` (memory key -> m/s over the ground, observer frame) of the
        bodies that move."""
        self._look()
        perf = [(k, e) for k, e in memory.entries.items() if k.startswith("performer")]
        wz, mode, target = 0.0, "sweep", None
        step = None  # sideways step (vx, vy) around a body hiding the performer
        if perf:
            key, p = min(perf, key=lambda ke: ke[1].age)
            if p.seen:
                mode = "watch"
                others = [memory.entries[n].bearing for n in focus if n in memory.entries] + list(ahead)
                if not others:
                    # Nothing else to frame: keep the performer near the centre of the image, so
                    # what surrounds it on every side stays in view.
                    if abs(p.bearing) > self.centre_deadband:
                        target = p.bearing - math.copysign(self.centre_deadband, p.bearing)
                else:
                    got = self._fit(p.bearing, others)
                    half = self.hfov / 2.0 - self.margin
                    if not all(abs(b) <= half for b in got):
                        target = (min(got) + max(got)) / 2.0
                wz = 0.0 if target is None else self.gain * target
                self._sweep_sign = 1.0 if p.bearing >= 0.0 else -1.0
            elif p.age <= self.hidden_s and (step := self._around(memory, key, p, (velocities or {}).get(key))) is not None:
                mode, target = "look_around", p.bearing
                wz = self.gain * p.bearing
            elif p.age <= self.lost_s or abs(p.bearing) > self.hfov / 4.0:
                mode, target = "reacquire", p.bearing
                wz = self.gain * p.bearing
                self._sweep_sign = 1.0 if p.bearing >= 0.0 else -1.0
        if mode == "sweep":
            # A performer may be in the image already, its track not yet confirmed: wait a
            # moment before turning away to search.
            self._unseen_s += self._dt
            wz = self._sweep_sign * self.sweep_rate if self._unseen_s >= self.search_delay_s else 0.0
        else:
            self._unseen_s = 0.0
        wz = _clamp(wz, self.max_turn)
        vx, vy, braced = self._keep_clear(memory, velocities or {})
        if step is not None:
            # The step round a hiding body goes on while keeping clear (which it only yields to:
            # no part of it toward a body inside the clearance), within max_speed of the two.
            # Each part is on its leash already.
            sx, sy = self._leashed(*self._clear_of(memory, *step))
            tx, ty = vx + sx, vy + sy
            n, top = math.hypot(tx, ty), max(self.max_speed, math.hypot(vx, vy))
            vx, vy = (tx / n * top, ty / n * top) if n > top else (tx, ty)
        if vx or vy:
            # Only over ground seen; a way turned to must not lead toward a body either, nor off
            # the leash (each part is on its leash already), nor, so mended, off seen ground.
            leash = self.escape_leash_m if braced else self.leash_m
            wx, wy = self._seen_way(vx, vy)
            if (wx, wy) != (vx, vy):
                wx, wy = self._leashed(*self._clear_of(memory, wx, wy), leash)
                if (wx or wy) and not self.ground_seen(math.atan2(wy, wx)):
                    wx, wy = 0.0, 0.0
            if math.hypot(wx, wy) < 0.5 * math.hypot(vx, vy):
                if braced:
                    # A body on the observer, or on its way to it: a collision certain outweighs
                    # one possible; it escapes as it must, seen or not.
                    wx, wy = vx, vy
                elif mode == "look_around":
                    # The performer is hidden: nothing is lost by a glance at the ground the
                    # step would go over, before it is taken.
                    target = math.atan2(vy, vx)
                    wz = _clamp(self.gain * target, self.max_turn)
            vx, vy = wx, wy
        self._last = EgoMotion(vx, vy, wz)
        self.last = WatchDecision(self._last, mode, target)
        return self.last

    def _around(self, memory: ObjectMemory, key: str, p, velocity: tuple[float, float] | None = None) -> tuple[float, float] | None:
        """The sideways step (vx, vy m/s, robot frame) that looks around the nearest remembered
        body covering the lost performer ``p`` (memory key ``key``), or None when none does. It
        steps to the side the performer was last seen moving to across the line of sight
        (``velocity``, m/s over the ground, observer frame; at least :data:`CROSSING_MPS`), else
        to the side of the body it was on."""
        def half(d: float) -> float:
            return math.asin(min(1.0, self.body_radius_m / d)) if d > 1e-6 else math.pi / 2.0

        best = None
        for k, e in memory.entries.items():
            if k == key or not (k.startswith("performer") or k in SCREENS):
                continue
            d = e.distance
            if d >= p.distance or d <= 1e-6:
                continue
            gap = _wrap(p.bearing - e.bearing)
            if abs(gap) < half(d) + half(p.distance) and (best is None or d < best[0]):
                best = (d, e, gap)
        if best is None:
            return None
        _, e, gap = best
        b = e.bearing
        side = 1.0 if gap >= 0.0 else -1.0  # the side of the body the performer was on
        if velocity is not None:
            across = -velocity[0] * math.sin(b) + velocity[1] * math.cos(b)  # + : to the left
            if abs(across) >= CROSSING_MPS:
                side = 1.0 if across > 0.0 else -1.0  # where it will come out
        return -side * math.sin(b) * self.max_speed, side * math.cos(b) * self.max_speed

    def _clear_of(self, memory: ObjectMemory, vx: float, vy: float) -> tuple[float, float]:
        """(vx, vy) without its part toward any remembered body nearer than ``clearance_m``."""
        for k, e in memory.entries.items():
            if not (k.startswith("performer") or k in BODIES):
                continue
            d = e.distance
            if d > 1e-6 and self._near(memory, e) < self.clearance_m:
                nx, ny = e.x / d, e.y / d
                toward = vx * nx + vy * ny
                if toward > 0.0:
                    vx, vy = vx - toward * nx, vy - toward * ny
        return vx, vy

    def _near(self, memory: ObjectMemory, e) -> float:
        """How near a remembered body may be (m, centre to centre): its distance less what its
        uncertainty grew since it was seen, at most ``doubt_cap_m``."""
        doubt = min(self.doubt_cap_m, max(0.0, e.sigma - memory.sigma0))
        return max(0.0, e.distance - doubt)

    def _leashed(self, vx: float, vy: float, leash: float | None = None) -> tuple[float, float]:
        """(vx, vy) unless it takes the observer farther than ``leash`` (default ``leash_m``) from
        home; at the leash the part along its rim is kept (the observer still slides round)."""
        leash = self.leash_m if leash is None else leash
        hx, hy = self._home  # the observer relative to home is (-hx, -hy)
        r = math.hypot(hx, hy)
        if r >= leash and (vx * -hx + vy * -hy) > 0.0:
            ux, uy = -hx / r, -hy / r
            o = vx * ux + vy * uy
            return vx - o * ux, vy - o * uy
        return vx, vy

    def _fit(self, perf_b: float, others: list[float]) -> list[float]:
        """The performer's bearing and the others that fit in one window with it (farthest from
        the performer dropped first)."""
        width = self.hfov - 2.0 * self.margin
        keep = sorted(others, key=lambda b: abs(_wrap(b - perf_b)))
        out = [perf_b]
        for b in keep:
            lo, hi = min(out + [b]), max(out + [b])
            if hi - lo <= width:
                out.append(b)
        return out

    def _keep_clear(self, memory: ObjectMemory, velocities: dict[str, tuple[float, float]]) -> tuple[float, float, bool]:
        """The translation (vx, vy m/s, robot frame) that keeps clear of every remembered body
        (rule 1 of the module docstring); (0, 0) when none is near. Third: whether a body seen
        within ``brace_m``, now or on its way, braces the observer (its escape may go blind)."""
        vx = vy = 0.0
        inner = min(self.brace_m, self.clearance_m - 1e-6)
        braced = escaping = False

        def push(d: float) -> float:  # 0 at the clearance, 1 from the brace in
            return min(1.0, (self.clearance_m - d) / (self.clearance_m - inner)) if d < self.clearance_m else 0.0

        for k, e in memory.entries.items():
            if not (k.startswith("performer") or k in BODIES):
                continue
            d = e.distance
            if d <= 1e-6:
                continue
            # Where it stands (as near as its uncertainty allows): straight away from it.
            near = self._near(memory, e)
            a = push(near)
            vx, vy = vx - e.x / d * a, vy - e.y / d * a
            # Braced for (which lets an escape go over ground not seen) only by where it was
            # seen: the doubt widens the push, never a blind move.
            braced = braced or d <= inner
            # A performer's velocity is as of its last sighting: only a fresh one says where it goes.
            bvx, bvy = velocities.get(k, (0.0, 0.0)) if e.age <= self.lost_s else (0.0, 0.0)
            v2 = bvx * bvx + bvy * bvy
            if v2 < 1e-6:
                continue
            # Where it will pass: the nearest it comes to the observer (standing) within
            # lookahead_s on its way, which says how urgently to step aside.
            t = min(self.lookahead_s, max(0.0, -(e.x * bvx + e.y * bvy) / v2))
            if t <= 0.0:
                continue  # it moves away
            px, py = e.x + bvx * t, e.y + bvy * t
            dp = math.hypot(px, py)
            a = push(dp)
            if a <= 0.0:
                continue
            # Out of its line of travel, square to it, on the side of it the observer is on
            # (head-on: its left): backing away from a body that keeps coming only delays it.
            v = math.sqrt(v2)
            side = bvx * -e.y - bvy * -e.x  # cross(its velocity, observer - body)
            sign = -1.0 if side < -1e-3 * v else 1.0
            if abs(side) / v < self.body_radius_m:
                # Nearly head-on, either side will do: the one over ground seen, if only one is.
                def way(sg: float) -> float:
                    return math.atan2(bvx * sg, -bvy * sg)

                if not self.ground_seen(way(sign)) and self.ground_seen(way(-sign)):
                    sign = -sign
            vx, vy = vx - bvy / v * sign * a, vy + bvx / v * sign * a
            escaping = True
            braced = braced or dp <= inner
        n = math.hypot(vx, vy)
        if n <= 1e-9:
            return 0.0, 0.0, braced
        top = self.escape_speed if escaping or braced else self.max_speed
        vx, vy = vx / n * top * min(1.0, n), vy / n * top * min(1.0, n)
        # The leash: no translation that takes the observer farther than leash_m from home,
        # except away from a body already braced for (up to escape_leash_m).
        return (*self._leashed(vx, vy, self.escape_leash_m if braced else self.leash_m), braced)
