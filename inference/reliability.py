"""Reliability g of each behaviour module (paper section 2.4).

For every module the observer keeps a reliability g in [0, 1] that rises by ``beta`` when the
module's estimated state value V of the performer rose since the previous frame, stays when V is
unchanged, and falls by ``beta`` when V fell::

    g <- g + beta   if V_t - V_{t-1} > 0 and g < 1
    g <- g          if V_t - V_{t-1} = 0
    g <- g - beta   if V_t - V_{t-1} < 0 and g > 0

and is kept within [0, 1] (the paper's "another condition").

"Equal" means ``|V_t - V_{t-1}| <= eps`` (default 1e-9): V is looked up from a table of floats, and
the same state can give values that differ in the last bits (a table re-computed, a float32
artifact read into float64), which must count as "unchanged", not as a rise or a fall. A real
change between two value states is many orders of magnitude above that.
"""
from __future__ import annotations

import math
from typing import Iterable, Mapping

#: Differences of V at or below this are "unchanged" (see the module docstring).
EQUAL_EPS = 1e-9


def update_reliability(g: float, v_prev: float | None, v_now: float | None, beta: float = 0.1,
                       eps: float = EQUAL_EPS) -> float:
    """One step of section 2.4: the new reliability from ``g``, the previous and the current V.

    A missing or non-finite V (nothing estimated this frame or the last) is "no evidence": g is
    unchanged. The result is always within [0, 1]."""
    g = min(1.0, max(0.0, g))
    if v_prev is None or v_now is None or not (math.isfinite(v_prev) and math.isfinite(v_now)):
        return g
    dv = v_now - v_prev
    if dv > eps and g < 1.0:
        g += beta
    elif dv < -eps and g > 0.0:
        g -= beta
    else:
        return g  # unchanged means unchanged: no snapping of a g that did not move
    # Clip, and snap float residue (0.1 added ten times is 0.9999999999999999) onto the bounds.
    g = min(1.0, max(0.0, g))
    if abs(g - 1.0) < 1e-9:
        g = 1.0
    elif abs(g) < 1e-9:
        g = 0.0
    return g


class ReliabilityTracker:
    """The reliabilities of a set of modules for ONE observed robot.

    ``update(values)`` takes this frame's V per module (a missing name or None = not estimated)
    and returns the new g per module. ``eps``: the "unchanged" band on dV, one number or one per
    module name. g starts at ``initial`` (0: no module is believed before the
    performer has shown anything).

    ``hysteresis``: what V_{t-1} is. False: the previous V given. True: the V at the last
    COUNTED change (a rise or fall beyond ``eps``), so a dead-band is a Schmitt trigger rather
    than a filter on steps: a slow rise made of steps each inside the band still counts once it
    has added up to more than the band, and the rises and falls of a V that only oscillates are
    counted by how far it went, so they nearly balance (to within about one step a cycle when the
    cycle is lopsided: a sign-counting rule cannot do better). With a plain step dead-band a
    cycle of one large rise and two small falls (a performer dithering between two actions)
    counts +1 every cycle and walks g up for a module the performer does not pursue (measured:
    ShootBlueGoal1's dithering trials, PassToTeammate2's g climbing to 0.7 on a periodic V).

    ``stall_after``, ``stall_beta``: the stall. A module makes net progress when its mean V over
    the last ``stall_after`` updates with evidence is above the mean over the ``stall_after``
    before by more than ``eps`` (an arrived module's too: a shot "arrives" with the ball at the
    feet and lined up, and goes on from there). While neither a module nor any of its
    ``related`` ones (name -> names; None: every module) makes progress, every update lowers its
    g by ``stall_beta`` unless ``arrived[name]`` (given to :meth:`update`) says the performer is
    where the module's task is achieved. A performer pursuing a
    task makes progress until it arrives; one that only stands, or wanders, or went to the ball
    and stays there, makes none, though its V jitters up and down (a V that stands still is the
    simplest case). Progress on a part of the task counts for the whole: a learned dribble
    toward a goal holds the shot's V nearly flat for seconds (a coarse table) while the
    go-to-goal's V rises, and the shot must not lose its g for it. 0 (the default) turns it
    off: the paper's rule.

    ``ended`` (given to :meth:`update`): the modules whose progress has ended where the
    performer stays arrived: their window goes on (their V stands at the task's value), so it
    shows no progress once it has passed, and the modules they are a part of stall again. For
    an arrival not ended the window stands where the arrival left it while the performer stays
    (its last rise keeps counting as progress for the modules it is a part of)."""

    def __init__(self, names: Iterable[str], beta: float = 0.1, initial: float = 0.0,
                 eps: float | Mapping[str, float] = EQUAL_EPS, hysteresis: bool = False,
                 stall_after: int = 0, stall_beta: float = 0.0, related: Mapping[str, Iterable[str]] | None = None):
        if not 0.0 <= beta <= 1.0:
            raise ValueError(f"beta must be within [0, 1], got {beta!r}")
        self.names = tuple(names)
        self.beta = float(beta)
        # One "unchanged" band for every module, or one per module (a dead-band scaled to each
        # module's value range: modules learn on different reward scales).
        if isinstance(eps, Mapping):
            self.eps = {n: float(eps.get(n, EQUAL_EPS)) for n in self.names}
        else:
            self.eps = {n: float(eps) for n in self.names}
        if any(not (math.isfinite(e) and e >= 0.0) for e in self.eps.values()):
            raise ValueError(f"eps must be finite and >= 0, got {eps!r}")
        self.hysteresis = bool(hysteresis)
        self._initial = min(1.0, max(0.0, float(initial)))
        self.g: dict[str, float] = {n: self._initial for n in self.names}
        self._v: dict[str, float | None] = {n: None for n in self.names}
        if stall_after < 0 or not (math.isfinite(stall_beta) and 0.0 <= stall_beta <= 1.0):
            raise ValueError(f"stall_after must be >= 0 and stall_beta within [0, 1], got {stall_after!r}, {stall_beta!r}")
        self.stall_after, self.stall_beta = int(stall_after), float(stall_beta)
        self._recent: dict[str, list[float]] = {n: [] for n in self.names}  # the last 2 x stall_after V
        self._progress: dict[str, bool] = {n: False for n in self.names}
        self.related = {n: tuple(related[n]) for n in self.names} if related is not None else None
        self._at: dict[str, bool] = {n: False for n in self.names}  # the reference V was an arrival's

    def update(self, values: Mapping[str, float | None], arrived: Mapping[str, bool] | None = None,
               ended: Mapping[str, bool] | None = None) -> dict[str, float]:
        for name in self.names:
            self.update_one(name, values.get(name), bool(arrived and arrived.get(name)), bool(ended and ended.get(name)))
        return dict(self.g)

    def update_one(self, name: str, v: float | None, here: bool = False, ended: bool = False) -> float:
        """One module's update (see :meth:`update`): ``v`` its V now (None: no evidence),
        ``here``: the performer is in one of its arrival states, ``ended``: and the module's
        progress has ended there (see the class docstring). Returns its g."""
        if v is not None and not math.isfinite(v):
            v = None
        prev = self._v[name]
        # Arrived then and now: the task is achieved; V moving between the states where it is
        # achieved (a learned table's few-percent steps there) is neither a rise nor a fall of g.
        stays = here and self._at[name] and v is not None
        if stays and not ended:
            return self.g[name]  # its window of progress stands where the arrival left it
        if not stays:
            self.g[name] = update_reliability(self.g[name], prev, v, self.beta, self.eps[name])
            changed = prev is not None and v is not None and abs(v - prev) > self.eps[name]
            if v is not None and (not self.hysteresis or prev is None or changed):
                self._v[name], self._at[name] = v, here
        if self.stall_after and v is not None:
            k, r = self.stall_after, self._recent[name]
            r.append(v)
            del r[:-2 * k]
            full = len(r) == 2 * k
            self._progress[name] = full and (sum(r[k:]) - sum(r[:k])) / k > self.eps[name]
            if full and not here and not any(self._progress[m] for m in self._related(name)):
                # No net progress over the window, for this module or a part of its task: a
                # performer pursuing it would be making some, unless it has arrived.
                self.g[name] = max(0.0, self.g[name] - self.stall_beta)
        elif self.stall_after:
            self._progress[name] = False  # no evidence: no progress seen
        return self.g[name]

    def _related(self, name: str):
        return self.names if self.related is None else self.related[name]

    def raise_to(self, name: str, g: float) -> float:
        """Raise module ``name``'s g to at least ``g`` (clipped to [0, 1]); returns its g."""
        self.g[name] = max(self.g[name], min(1.0, max(0.0, float(g))))
        return self.g[name]

    def reset(self) -> None:
        self.g = {n: self._initial for n in self.names}
        self._v = {n: None for n in self.names}
        self._recent = {n: [] for n in self.names}
        self._progress = {n: False for n in self.names}
        self._at = {n: False for n in self.names}
