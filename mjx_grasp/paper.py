"""The paper's printed figures (Merzic et al. 2019, Tables I-III; docs/paper.md, "The paper in numbers"): success %
on the test set per table, object and column. Data only: the baselines (P>0.5, CT) and the experiments read it."""

from __future__ import annotations

# Success % on the test set, as printed in the paper.
PAPER: dict[int, dict[str, dict[str, float]]] = {
    1: {
        "donut": {"P>0.5": 37, "CT": 57, "-C": 81, "C": 91},
        "bottle": {"P>0.5": 31, "CT": 43, "-C": 58, "C": 62},
        "hammer": {"P>0.5": 26, "CT": 27, "-C": 45, "C": 48},
        "drill": {"P>0.5": 15, "CT": 22, "-C": 38, "C": 46},
        "tape": {"P>0.5": 17, "CT": 28, "-C": 35, "C": 37},
    },
    2: {
        "donut": {"P>0.5": 48.0, "CT": 48.3, "-C": 51.7, "C": 56.3},
        "bottle": {"P>0.5": 22.1, "CT": 51.5, "-C": 67.7, "C": 69.1},
        "hammer": {"P>0.5": 26.4, "CT": 34.9, "-C": 35.8, "C": 38.7},
        "drill": {"P>0.5": 7.3, "CT": 20.7, "-C": 23.2, "C": 25.6},
        "tape": {"P>0.5": 15.6, "CT": 33.3, "-C": 40.0, "C": 41.5},
    },
    3: {
        "donut": {"P>0.5": 37.9, "CT": 48.3, "-C -N": 50.6, "C -N": 51.7, "-C N": 52.9, "C N": 56.3},
        "bottle": {"P>0.5": 27.9, "CT": 51.5, "-C -N": 64.7, "C -N": 64.7, "-C N": 63.2, "C N": 70.6},
        "hammer": {"P>0.5": 16.0, "CT": 34.9, "-C -N": 33.9, "C -N": 35.8, "-C N": 34.9, "C N": 39.6},
        "drill": {"P>0.5": 7.3, "CT": 20.7, "-C -N": 18.3, "C -N": 19.5, "-C N": 19.5, "C N": 28.0},
        "tape": {"P>0.5": 15.5, "CT": 33.3, "-C -N": 39.3, "C -N": 40.7, "-C N": 43.7, "C N": 44.4},
    },
}

# The paper's CT, "constant torque on every joint", as one action for every object: full flexion torque on the
# three fingers (2 N m each), the spread motor at zero torque, so the preshape is kept (a spread torque of the
# CT grid's size would drive the spread to a joint limit within the 10 s episode). Fractions of the motor limits.
PAPER_CT_ACTION: tuple[float, float, float, float] = (1.0, 1.0, 1.0, 0.0)
