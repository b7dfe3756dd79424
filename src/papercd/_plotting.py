"""The one place that imports matplotlib's pyplot for papercd's figure functions.

Imported lazily so ``import papercd`` does not pull in matplotlib. The backend is
left to matplotlib (it picks Agg by itself where there is no display) so a user's
interactive backend is never switched; the command line selects Agg itself.
"""

from __future__ import annotations

__all__ = ["pyplot"]


def pyplot():
    """Return ``matplotlib.pyplot``."""
    import matplotlib.pyplot as plt

    return plt
