"""The selector of section 2.4: which modules explain the performer's behaviour, and which one is
its intention.

Candidates are the modules whose estimated V has been going up: reliability g at or above
``level`` (default 0.1, i.e. more rises than falls so far). From the candidates ONE intention is
named by this order, none of which uses ground truth:

1. the larger g (the paper's reliability);
2. on a tie of g (within ``band``, default 0 i.e. 1e-6; several modules sit at g = 1 together,
   e.g. GoToBall rises during every shot or pass, Fig. 18, and the engine passes a band of a few
   beta steps: g counts rises, and a shot's V, which rises only while ball AND target come
   nearer, collects its rises later than GoToBall's): the module that explains MORE state
   variables, then the larger g. A shot explains
   the ball getting nearer AND the target getting nearer AND the two lining up; GoToBall explains
   only the first. The more specific hypothesis that is equally well supported wins;
3. then the larger recent normalised rise of V: (V now - V ``window`` frames ago) divided by the
   module's value range (max - min of its V table), so modules with different reward scales
   compare fairly;
4. then the order of the module list (deterministic, documented; no preference hidden in it
   beyond being the artifact's order).

When no module is a candidate (nothing seen, nothing rose), or the best candidate's g is below
``name_level``, the answer is ``None``: "unknown", never a default module.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Mapping, Sequence

G_TIE = 1e-6


@dataclass(frozen=True)
class Selection:
    """``candidates``: module names in decreasing preference; ``intention``: the first, or None."""

    candidates: tuple[str, ...]
    intention: str | None


def select_intention(g: Mapping[str, float], n_variables: Mapping[str, int],
                     recent_rise: Mapping[str, float] | None = None, order: Sequence[str] | None = None,
                     level: float = 0.1, band: float = 0.0, name_level: float = 0.0) -> Selection:
    """Candidates and the inferred intention from the reliabilities ``g`` (see module docstring).

    ``n_variables``: state variables per module; ``recent_rise``: normalised recent V rise per
    module (missing = 0); ``order``: the final tie-break (default: the order of ``g``)."""
    order = list(order) if order is not None else list(g)
    rank = {n: i for i, n in enumerate(order)}
    rise = recent_rise or {}
    cands = [n for n in g if g[n] >= level - G_TIE]
    if not cands:
        return Selection((), None)
    top = max(g[n] for n in cands)
    # "Equally supported": g within ``band`` of the best (quantised onto the tie tolerance so
    # sorting treats near-equal g as equal). Inside it the more specific module wins, then g.
    # A candidate is named only once its g has reached ``name_level``: below it, a few more rises
    # than falls is what a performer with no intention shows too (its V goes up and down). The
    # ranking (and the band of equal support) is among the nameable ones, so a weakly supported
    # specific module never hides a nameable one; the rest follow in the same order.
    tie_at, name_at, last = top - band - G_TIE, name_level - G_TIE, len(rank)

    def key(n: str) -> tuple:
        gn, nv = g[n], n_variables.get(n, 0)
        tied = gn >= tie_at
        return (gn < name_at, not tied, -nv if tied else 0, -round(gn / G_TIE), -nv,
                -rise.get(n, 0.0), rank.get(n, last))

    cands.sort(key=key)
    return Selection(tuple(cands), None if g[cands[0]] < name_at else cands[0])


#: Parameters of :func:`intention_probabilities` (see there), chosen by the Brier score over
#: the modules and "none" on the procedural families (geometric, seeds 1-2, 20 demonstrations of
#: each of the seven modules and of "none": the tuning set; the answer at the end of each), with
#: the engine as it is (each module read under its own heading, late evidence, the stall on net
#: progress): over gain 0.5-2, offset 0-0.6, bonus 1.5-3.5 and "none" bias 0-3 the best was
#: 1.5 / 0 / 2.5 / 2.0, Brier 0.430 on the tuning set (0.435 with the earlier 1 / 0.1 / 2.5 /
#: 1.5, fitted on the engine before the stall on net progress, which left an unknown answer
#: 0.41 confident and right 0.59 of the time on the seeds that took no part). docs/results.md
#: has the diagram on those seeds. Fitted again with the arrival rules (an arrival names its
#: go-to; the tuning set's Brier 0.278 with 1.5 / 0 / 2.5 / 2.0, answers right more often than
#: said): over gain 1-8, bonus 1-4 and "none" bias 1-3.5 (offset 0), recomputed from each
#: demonstration's reliabilities, the best was 3.5 / 0 / 2.5 / 2.5, Brier 0.265.
PROB_GAIN = 3.5
PROB_OFFSET = 0.0
PROB_NAMED_BONUS = 2.5
PROB_NONE_BIAS = 2.5


def intention_probabilities(g: Mapping[str, float], n_variables: Mapping[str, int], selection: Selection,
                            band: float = 0.0, gain: float = PROB_GAIN, offset: float = PROB_OFFSET,
                            named_bonus: float = PROB_NAMED_BONUS, none_bias: float = PROB_NONE_BIAS) -> dict[str, float]:
    """The probability that each module is the performer's intention, from the reliabilities:
    a softmax over the modules and one more outcome, "none of them", of the scores
    ``gain * (g - offset)``, the selected intention's raised by ``named_bonus`` (it won the
    selector's tie-breaks: several modules sit at g = 1 during a shot, Fig. 18, and only one is
    the intention); "none of them" scores 0, or ``none_bias`` while nothing is named. With every
    g at 0 "none of them" takes most of the mass. The returned values sum to at most 1;
    1 - sum is "none of them". One function, so the confidence the intention record publishes
    has one definition."""
    scores = {n: gain * (float(v) - offset) + (named_bonus if n == selection.intention else 0.0) for n, v in g.items()}
    none = none_bias if selection.intention is None else 0.0
    top = max([none, *scores.values()])
    ex = {n: math.exp(s - top) for n, s in scores.items()}
    den = math.exp(none - top) + sum(ex.values())
    return {n: e / den for n, e in ex.items()}
