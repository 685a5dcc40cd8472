"""Drawing the experiments' figures: matplotlib, imported only here, only to draw.

Each experiment draws its own figure (its ``plot``, registered with its
:class:`~phasepose.experiments.runner.Experiment`), with :func:`pyplot`; the
runner saves it with :func:`save`.  The numerics never import this module,
and it imports no experiment.
"""

from __future__ import annotations

import matplotlib

from .._files import temporary_beside

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

__all__ = ["pyplot", "save"]


def pyplot():
    """``matplotlib.pyplot``, on the Agg back end (no display needed)."""
    return plt


def save(fig, path) -> None:
    """Write ``fig`` to ``path`` (PNG, atomically: :mod:`phasepose._files`) and free it."""
    try:
        with temporary_beside(path) as tmp:
            fig.savefig(tmp, format="png", dpi=110, bbox_inches="tight")
    finally:
        plt.close(fig)
