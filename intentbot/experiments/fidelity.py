"""Estimation fidelity: how close the observer's ESTIMATE of the performer's view is to the view
the performer really has (a diagnostic: only the simulation knows the truth).

For every frame of a demonstration (:func:`intentbot.experiments.scenario.run_trial` with a ``probe``) the
performer's TRUE :class:`~inference.view.SelfView` is its own camera's measurement
(:func:`sim_backend.geometric_camera.measure` at the performer's pose, then
:func:`inference.view.view_from_detections`), and the ESTIMATED ones are what the proposed
estimator (:mod:`inference.estimation`) and the baseline's coordinate transformation
(:mod:`inference.baseline`) made of the observer's tracks in that frame. Compared, per frame in
which the observer saw the object(s) concerned (the estimate says nothing about the others):

- ``in_view``: per object, both say "in the performer's view" or both say "out of it";
- ``y_bin``: per object in both views, the same y bin (the modules' 6 distance bins);
- ``theta_bin``: per (ball, target) pair in both views, the same theta bin (5 bins);
- ``state``: per module, the same value state (:func:`inference.modules.value_state`), the number
  the whole method rests on;
- ``y_err_px`` and ``theta_err_rad``: mean absolute errors where both are defined, and
  ``az_bias_rad``: the mean signed azimuth error per object (a systematic bias, e.g. a goal placed
  at its nearest corner, shows here);
- ``y_trend``: per object, over every ``TREND_FRAMES`` window in which the TRUE row moved by more
  than ``TREND_PX``, whether the estimated row moved the same way (nearer / farther). The method
  rests on V's temporal difference, so this is what g actually sees, even where the bins are off.

Nothing here is used by the methods; it is read-only on their state (``last_view``).
"""
from __future__ import annotations

import math
from collections import defaultdict
from dataclasses import dataclass, field

from inference.estimation import SEEN_OBJECTS, wrap
from inference.modules import quantise, value_state
from inference.view import SelfView, view_from_detections

#: Window (frames at 30 Hz) and minimum true row change (px) of the ``y_trend`` comparison.
TREND_FRAMES = 15
TREND_PX = 4.0


@dataclass
class Tally:
    """Agreement counts: ``hits`` of ``n``, plus a running sum for a mean error."""

    hits: int = 0
    n: int = 0
    err_sum: float = 0.0
    err_n: int = 0

    def add(self, ok: bool) -> None:
        self.hits += int(ok)
        self.n += 1

    def add_err(self, e: float) -> None:
        self.err_sum += e
        self.err_n += 1

    @property
    def rate(self) -> float | None:
        return self.hits / self.n if self.n else None

    @property
    def mean_err(self) -> float | None:
        return self.err_sum / self.err_n if self.err_n else None

    def merge(self, o: "Tally") -> None:
        self.hits += o.hits
        self.n += o.n
        self.err_sum += o.err_sum
        self.err_n += o.err_n


@dataclass
class Fidelity:
    """Agreement of one estimator with the truth (keys: object, "ball/target" pair, module)."""

    in_view: dict = field(default_factory=lambda: defaultdict(Tally))
    y_bin: dict = field(default_factory=lambda: defaultdict(Tally))
    theta_bin: dict = field(default_factory=lambda: defaultdict(Tally))
    state: dict = field(default_factory=lambda: defaultdict(Tally))
    az_bias: dict = field(default_factory=lambda: defaultdict(Tally))
    y_trend: dict = field(default_factory=lambda: defaultdict(Tally))
    frames: int = 0
    #: Per object, recent (true y, estimated y) while both in view (px); reset when either leaves.
    _rows: dict = field(default_factory=lambda: defaultdict(list))

    def merge(self, o: "Fidelity") -> None:
        for name in ("in_view", "y_bin", "theta_bin", "state", "az_bias", "y_trend"):
            mine, theirs = getattr(self, name), getattr(o, name)
            for k, t in theirs.items():
                mine[k].merge(t)
        self.frames += o.frames

    def summary(self) -> dict:
        def rates(d):
            return {k: (round(t.rate, 4) if t.rate is not None else None) for k, t in sorted(d.items())}

        def errs(d):
            return {k: (round(t.mean_err, 4) if t.mean_err is not None else None) for k, t in sorted(d.items())}

        return {"frames": self.frames, "in_view": rates(self.in_view), "y_bin": rates(self.y_bin),
                "y_err_px": errs(self.y_bin), "theta_bin": rates(self.theta_bin),
                "theta_err_rad": errs(self.theta_bin), "state": rates(self.state),
                "az_bias_rad": errs(self.az_bias), "y_trend": rates(self.y_trend)}


def _y_edges(specs) -> tuple[float, ...]:
    for s in specs:
        for v in s.variables:
            if v.kind == "y":
                return v.edges
    raise ValueError("no module has a y variable")


def _pairs(specs) -> dict[str, tuple[tuple[str, str], tuple[float, ...]]]:
    out = {}
    for s in specs:
        for v in s.variables:
            if v.kind == "theta":
                out[f"{v.objects[0]}/{v.objects[1]}"] = (tuple(v.objects), v.edges)
    return out


def compare_views(true: SelfView, est: SelfView, observed: frozenset, specs, fid: Fidelity) -> None:
    """Add one frame's comparison of ``est`` against ``true`` to ``fid``. ``observed``: the
    objects the observer saw in that frame (only those are scored)."""
    fid.frames += 1
    y_edges = _y_edges(specs)
    for o in SEEN_OBJECTS:
        if o not in observed:
            continue
        t, e = true.get(o), est.get(o)
        fid.in_view[o].add(t.in_view == e.in_view)
        if t.in_view and e.in_view:
            ok = quantise(t.y, y_edges) == quantise(e.y, y_edges)
            fid.y_bin[o].add(ok)
            fid.y_bin[o].add_err(abs(t.y - e.y))
            fid.az_bias[o].add(True)
            fid.az_bias[o].add_err(wrap(e.azimuth - t.azimuth))
            rows = fid._rows[o]
            rows.append((t.y, e.y))
            if len(rows) > TREND_FRAMES:
                (ty0, ey0) = rows.pop(0)
                dt_, de_ = t.y - ty0, e.y - ey0
                if abs(dt_) > TREND_PX:
                    fid.y_trend[o].add(dt_ * de_ > 0)
        else:
            fid._rows.pop(o, None)
    for key, ((a, b), edges) in _pairs(specs).items():
        if a not in observed or b not in observed:
            continue
        ta, tb, ea, eb = true.get(a), true.get(b), est.get(a), est.get(b)
        if ta.in_view and tb.in_view and ea.in_view and eb.in_view:
            tt, et = wrap(tb.azimuth - ta.azimuth), wrap(eb.azimuth - ea.azimuth)
            fid.theta_bin[key].add(quantise(tt, edges) == quantise(et, edges))
            fid.theta_bin[key].add_err(abs(wrap(et - tt)))
    for s in specs:
        if set(s.objects) <= observed:
            fid.state[s.name].add(value_state(s, true) == value_state(s, est))


class FidelityProbe:
    """A ``probe`` for :func:`intentbot.experiments.scenario.run_trial`: each frame, the performer's true
    view against the proposed estimate (``value``) and the baseline's (``transition``)."""

    def __init__(self, specs, mount, intr):
        self.specs, self.mount, self.intr = list(specs), mount, intr
        self.fid = {"value": Fidelity(), "transition": Fidelity()}
        self._true_prev: SelfView | None = None
        self._seq = 0
        #: The baseline's scoring fed the TRUE value states (an oracle): answers per frame.
        self.oracle_answers: list = []
        self._oracle = None

    def __call__(self, state, tracks, engine, baseline) -> None:
        from sim_backend.geometric_camera import measure

        own = measure(state, "performer", self.mount, self.intr, stamp=tracks.stamp, seq=self._seq)
        self._seq += 1
        true = view_from_detections(own, self.intr, self._true_prev)
        self._true_prev = true
        if self._oracle is None:
            self._oracle = baseline.new_scorer()
        states = {sp.name: value_state(sp, true) for sp in self.specs}
        self.oracle_answers.append(self._oracle.observe(tracks.stamp, states)[0])
        for r in engine.robots.values():
            r.estimator.travel_view = True  # the view by travel, for the comparison below
        if engine.robots:
            r = engine.robots[min(engine.robots)]
            v = r.estimator.last_view
            if v is not None and v.stamp == tracks.stamp:
                compare_views(true, v, r.estimator.last_observed, self.specs, self.fid["value"])
        if baseline.robots:
            r = baseline.robots[min(baseline.robots)]
            v = r.estimator.last_view
            if v is not None and v.stamp == tracks.stamp:
                # The baseline's view covers every object the observer had a floor point for.
                observed = frozenset(n for n in SEEN_OBJECTS if any(t.name == n for t in tracks.tracks))
                compare_views(true, v, observed, self.specs, self.fid["transition"])


def trial_fidelity(scenario, seed: int, camera: str = "geometric", modules=None, specs=None,
                   noise_scale: float = 1.0, drop_rate: float | None = None) -> dict[str, Fidelity]:
    """Run one trial of ``scenario`` and return the per-method :class:`Fidelity`."""
    from inference.artifact import load_artifact
    from robot.config import load_config
    from intentbot.experiments.scenario import run_trial

    cfg = load_config()
    modules = modules if modules is not None else load_artifact()
    probe = FidelityProbe(specs if specs is not None else modules.specs, cfg.mount(), cfg.intrinsics())
    run_trial(scenario, seed, camera=camera, modules=modules, config=cfg, probe=probe,
              noise_scale=noise_scale, drop_rate=drop_rate)
    probe.fid["oracle_final"] = probe.oracle_answers[-1] if probe.oracle_answers else None
    return probe.fid


def mean_rate(d: dict) -> float | None:
    """Frame-weighted mean agreement over a dict of Tally."""
    n = sum(t.n for t in d.values())
    return sum(t.hits for t in d.values()) / n if n else None


class TrueViewProbe(FidelityProbe):
    """A :class:`FidelityProbe` that also runs a second proposed engine on the performer's TRUE
    view (an oracle estimator: what the method would answer with a perfect estimate of what the
    performer sees, over the objects the observer itself tracks that frame). Comparing its
    answers (``true_answers``) with the real engine's separates the trials the ESTIMATE loses
    from those in which the performer's own view shows no intention (measured, ShootBlueGoal1
    seeds 0-19, rendered: the four trials in which the learned performer orbits its ball and
    never shoots, 1, 13, 14, 17, are lost with the true view too on 1, 13 and 14).

    ``engine_factory()`` builds the oracle's :class:`inference.intention.IntentionEngine` (the
    same modules and parameters as the real one). The true view carries the performer's true
    heading, so the oracle reads one view for every module (its heading mode is set to
    "travel": no module's own heading). Read-only on the trial."""

    def __init__(self, specs, mount, intr, engine_factory):
        super().__init__(specs, mount, intr)
        self.oracle_engine = engine_factory()
        self.oracle_engine.heading_mode = "travel"
        self.true_answers: list = []

    def __call__(self, state, tracks, engine, baseline) -> None:
        super().__call__(state, tracks, engine, baseline)
        true = self._true_prev
        seen = frozenset(n for n in SEEN_OBJECTS
                         if any(t.name == n and t.status.value in ("confirmed", "coasting") for t in tracks.tracks))

        def oracle_estimate(frame, performer, est):
            # The oracle's estimator returns the performer's true view (diagnostic only).
            est.last_observed, est.last_view = seen, true
            return true

        for r in self.oracle_engine.robots.values():
            r.estimator.estimate = lambda f, p, *_a, _e=r.estimator: oracle_estimate(f, p, _e)
        ests = self.oracle_engine.step(tracks)
        for r in self.oracle_engine.robots.values():  # a robot born this frame used the real one
            r.estimator.estimate = lambda f, p, *_a, _e=r.estimator: oracle_estimate(f, p, _e)
        self.true_answers.append(min(ests, key=lambda e: e.track_id).intention if ests else None)


def trial_true_view(scenario, seed: int, camera: str = "geometric", modules=None) -> tuple:
    """Run one trial of ``scenario``; return (the real engine's final answer, the true-view
    oracle's final answer, the oracle's per-frame answers)."""
    from inference.artifact import load_artifact
    from inference.intention import IntentionEngine
    from robot.config import load_config
    from intentbot.experiments.scenario import run_trial

    cfg = load_config()
    modules = modules if modules is not None else load_artifact()
    probe = TrueViewProbe(modules.specs, cfg.mount(), cfg.intrinsics(),
                          lambda: IntentionEngine(modules, beta=cfg.inference.beta, mount=cfg.mount(), intr=cfg.intrinsics()))
    res = run_trial(scenario, seed, camera=camera, modules=modules, config=cfg, probe=probe)
    return res.methods["value"].final, (probe.true_answers[-1] if probe.true_answers else None), probe.true_answers
