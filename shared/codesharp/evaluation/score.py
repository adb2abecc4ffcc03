"""The benchmark score of the paper's Table 1, from milestone success rates.

Pure Python (no NumPy, no JAX): the archive service validates and migrates evaluation
records with it, and it has neither.

``benchmark_score`` is Table 1's formula: the geometric mean of (1 + rate in percent),
minus 1, ``exp(mean_i ln(1 + 100 r_i)) - 1``. A milestone no episode reached adds a factor
of 1, so one zero does not hide the other milestones, and the score does not depend on the
number of episodes. Fed the per-milestone rates of the paper's Tables 2, 3 and 5, it gives
Table 1's task-expert scores (0.50, 5.29, 4.68) to the printed digit.

``geometric_mean_score`` is the plain geometric mean of the rates in percent (0 as soon as
one milestone is never reached); it is reported beside the score as ``score_unfloored``.
"""

import math
from collections.abc import Sequence


def benchmark_score(rates: Sequence[float]) -> float:
    """Table 1's score of milestone ``rates`` (fractions in [0, 1]): ``exp(mean ln(1 + 100 r)) - 1``."""
    if not rates:
        return 0.0
    return math.exp(sum(math.log1p(100.0 * r) for r in rates) / len(rates)) - 1.0


def geometric_mean_score(rates: Sequence[float]) -> float:
    """100 × the plain geometric mean of ``rates`` (0 if any rate is 0)."""
    if not rates or min(rates) <= 0:
        return 0.0
    return 100.0 * math.exp(sum(math.log(r) for r in rates) / len(rates))


def scores_agree(stated: float, expected: float) -> bool:
    """Whether a recorded score is the one its rates give (to 0.001, the precision of a
    score rounded to a few digits)."""
    return math.isclose(stated, expected, rel_tol=1e-6, abs_tol=1e-3)
