"""The BASELINE of paper section 4.3: coordinate transformation + tracing state-transition
probabilities (in the manner of Doya et al. [2]), on the same tracks as the proposed method.

State estimation (Figs. 20, 21):

- **Coordinate transformation.** The observer assumes floor tiles, i.e. a flat floor seen through
  its calibrated camera: :func:`robot.camera_model.pixel_to_floor` maps each track's floor contact
  point (centroid column, lowest row) to a floor position in the observer's robot frame. The
  performer's centre is taken one body radius beyond its contact point along the viewing ray.
- **y in the performer's image**: the floor distance performer -> object through the observer's
  own camera model (:func:`robot.camera_model.floor_row`), as in Fig. 20.
- **Heading and the potential image plane for x** (Fig. 21): the paper assumes the observer's
  vision gives the performer's direction. Here the same rule as the proposed method's, so neither
  gets an advantage: it faces the ball while the ball is seen (smoothed), else the direction of
  its motion over the floor relative to the static landmarks (goals, teammates, so
  the observer's own turning cancels), held while it is still. Each object's bearing from that heading places it on a virtual image plane in front
  of the performer: within half the field of view it is seen (its azimuth), beyond it is lost on
  that side.
- The resulting :class:`~inference.view.SelfView` gives every module's value state through the
  same :func:`inference.modules.value_state`, debounced like the proposed method's.

Inference by state-transition probabilities: every ``period_s`` (the modules' decision period,
the time step their P(s'|s) was counted at) the module's value state is sampled and the observed
transition s -> s' (staying included) is scored under the module's on-policy model
``transition_matrix(name)``, smoothed with ``alpha`` per entry (a transition never seen in
learning is unlikely, not impossible), as a log-likelihood RATIO against a uniform transition over
that module's S states: ``log(S * P(s'|s))``. The ratio makes modules with different state counts
comparable. The scores are summed over a sliding ``window_s``; the most likely module (largest
sum, above 0 = better than chance) is the intention; with no transition in the window, or none
better than chance, the answer is None ("unknown"). For the output record, ``g`` carries the
softmax of the window scores (a posterior over modules under a flat prior), ``values`` the
modules' V of the estimated state.
"""
from __future__ import annotations

import logging
import math
from collections import Counter, deque

import numpy as np

from inference.estimation import BALL, LANDMARKS, SEEN_OBJECTS, wrap
from inference.intention import IntentionEstimate, track_is_sane
from inference.view import ObjectView, SelfView
from robot.camera_model import CameraMount, Intrinsics, floor_row, pixel_to_floor
from robot.field import PERFORMER, FieldSpec
from robot.observation import Track, TrackFrame, TrackStatus, Visibility

log = logging.getLogger(__name__)
_USABLE = (TrackStatus.CONFIRMED, TrackStatus.COASTING)


def floor_position(t: Track, mount: CameraMount, intr: Intrinsics) -> tuple[float, float] | None:
    """Floor point (observer robot frame, m) under a track's contact point, or None above the
    horizon."""
    return pixel_to_floor(t.u, t.bottom, mount, intr)


class CoordinateTransformEstimator:
    """The performer's view by coordinate transformation (see the module docstring)."""

    def __init__(self, mount: CameraMount, intr: Intrinsics, field: FieldSpec, heading_tau_s: float = 0.3,
                 min_speed: float = 0.06):
        self.mount, self.intr, self.field = mount, intr, field
        self.hfov = 2.0 * math.atan2(intr.width / 2.0, intr.fx)
        self.heading_tau_s, self.min_speed = heading_tau_s, min_speed
        self.heading: float | None = None
        self._vel = (0.0, 0.0)
        self._prev: dict[str, tuple[float, float]] = {}
        self._prev_stamp: float | None = None
        self._side: dict[str, int] = {}
        #: The last estimated view (diagnostics read it; None before the first estimate).
        self.last_view: SelfView | None = None
        self._radius = {"ball": field.ball_radius, "teammate1": field.teammate_radius, "teammate2": field.teammate_radius}

    def estimate(self, frame: TrackFrame, perf: Track) -> SelfView | None:
        p = floor_position(perf, self.mount, self.intr)
        if p is None:
            return None
        r = math.hypot(*p)
        if r > 1e-6:  # centre one radius beyond the near contact point, along the ray
            k = (r + self.field.robot_radius) / r
            p = (p[0] * k, p[1] * k)
        rel: dict[str, tuple[float, float]] = {}
        for name in SEEN_OBJECTS:
            ts = [t for t in frame.of(name) if t.status in _USABLE]
            if not ts:
                continue
            t = min(ts, key=lambda t: (t.since_seen_s, -t.width * t.height))
            q = floor_position(t, self.mount, self.intr)
            if q is not None:
                rq, ro = math.hypot(*q), self._radius.get(name, 0.0)
                if rq > 1e-6:
                    q = (q[0] * (rq + ro) / rq, q[1] * (rq + ro) / rq)
                rel[name] = (q[0] - p[0], q[1] - p[1])
        dt = None if self._prev_stamp is None else frame.stamp - self._prev_stamp
        self._update_heading(frame.stamp, rel)
        if BALL in rel:
            want = math.atan2(rel[BALL][1], rel[BALL][0])
            if dt is None or not 0.0 < dt < 0.5:
                self.heading = want
            else:
                self.heading = wrap(self.heading + min(1.0, dt / self.heading_tau_s) * wrap(want - self.heading))
        half = self.hfov / 2.0
        objects = {}
        for name, (dx, dy) in rel.items():
            az = wrap(math.atan2(dy, dx) - self.heading)
            if abs(az) > half:
                self._side[name] = 1 if az > 0 else -1
                objects[name] = ObjectView(side=self._side[name])
                continue
            self._side[name] = 1 if az > 0 else -1
            y = floor_row(max(math.hypot(dx, dy) - self._radius.get(name, 0.0), 1e-3), self.mount, self.intr)
            vis = Visibility.FULL
            if not math.isfinite(y) or y > self.intr.height - 1:
                y, vis = float(self.intr.height - 1), Visibility.PARTIAL
            objects[name] = ObjectView(y=float(y), azimuth=az, visibility=vis)
        for name, side in self._side.items():
            objects.setdefault(name, ObjectView(side=side))
        self.last_view = SelfView(objects, frame.stamp, self.intr.height, self.hfov)
        return self.last_view

    def _update_heading(self, stamp: float, rel: dict[str, tuple[float, float]]) -> None:
        prev, prev_stamp = self._prev, self._prev_stamp
        self._prev, self._prev_stamp = rel, stamp
        if self.heading is None:
            self.heading = math.atan2(rel[BALL][1], rel[BALL][0]) if BALL in rel else 0.0
        if prev_stamp is None or not (0.0 < stamp - prev_stamp < 0.5):
            return
        dt = stamp - prev_stamp
        moves = [(-(rel[n][0] - prev[n][0]) / dt, -(rel[n][1] - prev[n][1]) / dt)
                 for n in LANDMARKS if n in rel and n in prev]
        if not moves:
            return
        vx = sum(m[0] for m in moves) / len(moves)
        vy = sum(m[1] for m in moves) / len(moves)
        a = min(1.0, dt / self.heading_tau_s)
        self._vel = (self._vel[0] + a * (vx - self._vel[0]), self._vel[1] + a * (vy - self._vel[1]))
        if math.hypot(*self._vel) >= self.min_speed and BALL not in rel:
            self.heading = math.atan2(self._vel[1], self._vel[0])


class _Robot:
    def __init__(self, eng: "TransitionBaseline"):
        self.estimator = CoordinateTransformEstimator(eng.mount, eng.intr, eng.field)
        self.state: dict[str, int | None] = {n: None for n in eng.names}
        self.pending: dict[str, tuple[int | None, int]] = {n: (None, 0) for n in eng.names}
        self.sampled: dict[str, int | None] = {n: None for n in eng.names}
        self.next_sample = -math.inf
        self.scores: deque = deque()  # (stamp, {name: llr})
        self.last_seen = -math.inf


class TransitionBaseline:
    """The section 4.3 method for every observed performer (see the module docstring)."""

    def __init__(self, modules, mount: CameraMount | None = None, intr: Intrinsics | None = None,
                 field: FieldSpec | None = None, period_s: float | None = None, window_s: float = 3.0,
                 alpha: float = 1e-3, debounce_frames: int = 2, forget_after_s: float = 2.0):
        from inference.modules import value_state

        self._value_state = value_state
        self.names = tuple(modules.names)
        self.specs = {s.name: s for s in modules.specs}
        self.tables = {n: np.asarray(modules.value_table(n), dtype=float) for n in self.names}
        self.log_ratio = {}
        for n in self.names:
            p = np.asarray(modules.transition_matrix(n), dtype=float)
            s = p.shape[0]
            p = (np.nan_to_num(p, nan=0.0) + alpha)
            p = p / p.sum(axis=1, keepdims=True)
            self.log_ratio[n] = np.log(s * p)
        actions = getattr(modules, "actions", None)
        self.period_s = period_s if period_s is not None else float(getattr(actions, "decision_period_s", 0.2) or 0.2)
        self.mount = mount or CameraMount()
        self.intr = intr or Intrinsics()
        self.field = field or FieldSpec()
        self.window_s = window_s
        self.debounce_frames = max(1, int(debounce_frames))
        self.forget_after_s = forget_after_s
        self.robots: dict[int, _Robot] = {}
        self.dropped: Counter = Counter()
        self._last_stamp = -math.inf

    def step(self, frame: TrackFrame) -> list[IntentionEstimate]:
        if not isinstance(frame, TrackFrame) or not isinstance(frame.stamp, (int, float)) \
                or not math.isfinite(frame.stamp) or frame.stamp < self._last_stamp:
            self.dropped["bad_frame"] += 1
            return []
        self._last_stamp = frame.stamp
        good = tuple(t for t in frame.tracks if track_is_sane(t, frame.width, frame.height))
        self.dropped["bad_track"] += len(frame.tracks) - len(good)
        frame = TrackFrame(frame.stamp, frame.seq, frame.width, frame.height, good)
        out = []
        for perf in good:
            if perf.name != PERFORMER or perf.status not in _USABLE:
                continue
            robot = self.robots.setdefault(perf.track_id, _Robot(self))
            robot.last_seen = frame.stamp
            out.append(self._step_robot(robot, frame, perf))
        for tid in [t for t, r in self.robots.items() if frame.stamp - r.last_seen > self.forget_after_s]:
            del self.robots[tid]
        return out

    def _step_robot(self, robot: _Robot, frame: TrackFrame, perf: Track) -> IntentionEstimate:
        stamp = frame.stamp
        view = None
        if perf.visibility != Visibility.PARTIAL and perf.since_seen_s < 0.5:
            view = robot.estimator.estimate(frame, perf)
        if view is not None:
            for n in self.names:
                s = self._value_state(self.specs[n], view)
                cur = robot.state[n]
                if cur is None:
                    robot.state[n] = s
                elif s != cur:
                    p, k = robot.pending[n]
                    k = k + 1 if p == s else 1
                    if k >= self.debounce_frames:
                        robot.state[n], robot.pending[n] = s, (None, 0)
                    else:
                        robot.pending[n] = (s, k)
                else:
                    robot.pending[n] = (None, 0)
        if stamp >= robot.next_sample and all(robot.state[n] is not None for n in self.names):
            robot.next_sample = stamp + self.period_s
            inc = {}
            for n in self.names:
                s_prev, s_now = robot.sampled[n], robot.state[n]
                if s_prev is not None:
                    inc[n] = float(self.log_ratio[n][s_prev, s_now])
                robot.sampled[n] = s_now
            if inc:
                robot.scores.append((stamp, inc))
        while robot.scores and robot.scores[0][0] < stamp - self.window_s:
            robot.scores.popleft()
        total = {n: sum(sc[1].get(n, 0.0) for sc in robot.scores) for n in self.names}
        intention, cands, post = None, (), {n: 0.0 for n in self.names}
        if robot.scores:
            m = max(total.values())
            z = sum(math.exp(total[n] - m) for n in self.names)
            post = {n: math.exp(total[n] - m) / z for n in self.names}
            ranked = sorted(self.names, key=lambda n: (-total[n], self.names.index(n)))
            cands = tuple(n for n in ranked if total[n] > 0.0)
            intention = cands[0] if cands else None
        values = {n: (float(self.tables[n][robot.state[n]]) if robot.state[n] is not None else None) for n in self.names}
        return IntentionEstimate(perf.track_id, stamp, values, post, cands, intention,
                                 {n: s for n, s in robot.state.items() if s is not None}, "transition")
