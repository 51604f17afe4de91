"""V of a CONTINUOUS estimated state: the learned value table interpolated between bin centres.

A module's value table lives on quantised states (Table 1: each object's lowest image row y in 6
bins, theta in 5 bins, plus "out of sight" / "undefined"). Looked up at the quantised state, V
changes only when the estimate crosses a bin edge, so the reliability g of section 2.4 gets
evidence a few times per demonstration. The estimate itself is continuous (a row in
px, an angle in rad), so the observer can read the table the way a value-function approximator
would: multilinearly between the centres of neighbouring bins of the ORDERED variables (y and
theta). Then V moves every frame the performer's state moves, in the direction of the table's
local slope, and g follows the trend instead of rare crossings.

Rules (all pure functions of the table, the spec and a :class:`~inference.view.SelfView`):

- A variable whose value is "out of sight" / "undefined" is not interpolated: it stays at that
  discrete value (there is no "between" in view and out of view).
- Bin centres: the midpoint of each inner bin; the two open end bins get a centre half a
  neighbouring bin's width beyond their edge (the y end bin is cut at the image's last row).
  Outside the outermost centres the value is held (no extrapolation).
- Corners of the interpolation cell that the module never visited in learning carry no value
  (their V is unknown, not 0); the weights are renormalised over the visited corners. If none is
  visited the result is None: no evidence.
"""
from __future__ import annotations

import bisect
import math

from inference.modules import ModuleSpec, StateVariable, _wrap, quantise, variable_value
from inference.view import _NOT_SEEN, SelfView
from robot.observation import Visibility

_OUT = Visibility.OUT


def bin_centres(var: StateVariable, image_height: int = 240) -> tuple[float, ...]:
    """Centre of every bin of an ordered variable (px for y, rad for theta), ascending."""
    e = var.edges
    if len(e) == 1:
        return (e[0] - 0.5, e[0] + 0.5)
    inner = [(a + b) / 2.0 for a, b in zip(e, e[1:])]
    first = e[0] - (e[1] - e[0]) / 2.0
    last = e[-1] + (e[-1] - e[-2]) / 2.0
    if var.kind == "y":
        first = max(first, e[0] / 2.0)
        last = min(last, (e[-1] + (image_height - 1)) / 2.0)
    return (first, *inner, last)


def axis_weights(x: float, centres: tuple[float, ...]) -> tuple[tuple[int, float], ...]:
    """The (bin, weight) pairs of ``x`` between the two nearest bin ``centres`` (weights sum to 1)."""
    if x <= centres[0]:
        return ((0, 1.0),)
    if x >= centres[-1]:
        return ((len(centres) - 1, 1.0),)
    k = bisect.bisect_right(centres, x) - 1
    t = (x - centres[k]) / (centres[k + 1] - centres[k])
    return ((k, 1.0 - t), (k + 1, t))


def continuous_value(var: StateVariable, view: SelfView) -> float | None:
    """The unquantised value of an ordered variable in ``view`` (row px, theta rad), or None when
    it is out of sight / undefined (the same rules as :func:`inference.modules.variable_value`).
    Called per variable per module per frame: it reads the view's objects directly (an object
    is in view when its visibility is not OUT and it has a row, :attr:`ObjectView.in_view`)."""
    objects = view.objects
    first = objects.get(var.objects[0], _NOT_SEEN)
    if first.visibility == _OUT or first.y is None:
        return None
    kind = var.kind
    if kind == "y":
        y = float(first.y)
        return y if math.isfinite(y) else None
    if kind == "theta":
        second = objects.get(var.objects[1], _NOT_SEEN)
        if second.visibility == _OUT or second.y is None or first.azimuth is None or second.azimuth is None:
            return None
        th = _wrap(float(second.azimuth) - float(first.azimuth))
        return th if math.isfinite(th) else None
    return None


class ValueInterpolator:
    """Interpolated V of one module. ``table``: V per value state, None where never visited."""

    def __init__(self, spec: ModuleSpec, table: list[float | None], image_height: int = 240):
        self.spec = spec
        self.table = table
        self.vars = spec.variables
        self.centres = tuple(bin_centres(v, image_height) if v.kind in ("y", "theta") else () for v in self.vars)
        # Mixed-radix place value of each variable (first variable most significant).
        place, p = [], 1
        for v in reversed(self.vars):
            place.append(p)
            p *= v.n_values
        self.place = tuple(reversed(place))
        # What state_and_value reads of each variable, looked up once: (the variable, its edges,
        # its bin centres or () when it is not interpolated, place value, out value).
        self._plan = tuple((v, v.edges, c, pl, v.out_value) for v, c, pl in zip(self.vars, self.centres, self.place))

    def value(self, view: SelfView) -> float | None:
        """Interpolated V (see the module docstring) of the module's state in ``view``."""
        return self.state_and_value(view)[1]

    def state_and_value(self, view: SelfView) -> tuple[int, float | None]:
        """(value state, interpolated V) of the module in ``view``, from one reading of each
        variable: the state is :func:`inference.modules.value_state`'s (an ordered variable's
        continuous value quantised by its edges, out of sight at its out value; other kinds by
        :func:`inference.modules.variable_value`), V as :meth:`value`."""
        state = base = 0  # base: the table index's part fixed on every corner
        corners = [(1.0, 0)]  # (weight, table index less base) of the interpolation cell's corners
        for var, edges, c, pl, out in self._plan:
            x = continuous_value(var, view) if c else None
            if x is None:
                idx = out if c else variable_value(var, view)
                base += out * pl
            else:
                idx = quantise(x, edges)
                axis = axis_weights(x, c)
                if len(axis) == 1:
                    base += axis[0][0] * pl
                else:
                    (k0, w0), (k1, w1) = axis
                    a0, a1 = k0 * pl, k1 * pl
                    corners = [(w * w0, s + a0) for w, s in corners] + [(w * w1, s + a1) for w, s in corners]
            state += idx * pl  # the same mixed-radix place values as the table's corners
        num = den = 0.0
        table = self.table
        for w, s in corners:
            v = table[s + base]
            if v is None or w <= 0.0:
                continue
            num += w * v
            den += w
        return state, (num / den if den > 0.0 else None)
