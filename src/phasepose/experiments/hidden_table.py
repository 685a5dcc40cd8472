"""How often a coding dot is hidden, given which always-present dots around it are.

The measurement behind :data:`phasepose.decoding.HIDDEN_GIVEN_REFERENCES`:
the occlusion masks of the simulator (:func:`phasepose.simulator.occlusion_mask`,
the paper's black discs) are sampled on a square lattice of the scene's
period, at a random angle and offset, and for every coding dot (cell sites
(1, 0) and (1, 2) and their transposes) the state of the always-present dots
of its inner ring (within sqrt(2) periods, 3 of them) and outer ring (sqrt(2)
to sqrt(5), 4 or 5) is counted.  The result is the observed chance that the
dot is hidden, per (inner dark, outer dark) count.

From the shell::

    python -m phasepose.experiments.hidden_table --scene paper --size 1024 \\
        --fractions 0.1 0.4 0.7 --plot docs/images/robustness-hidden-table.png
"""

from __future__ import annotations

import math

import numpy as np

from ..simulator import occlusion_mask
from .common import scene as get_scene

__all__ = ["measure", "main"]

_PRESENT = {(0, 2), (2, 0), (2, 2)}
_CODING = ((1, 0), (1, 2), (0, 1), (2, 1))


def _rings(site):
    inner, outer = [], []
    for d1 in range(-2, 3):
        for d2 in range(-2, 3):
            r2 = d1 * d1 + d2 * d2
            if 0 < r2 <= 5 and ((site[0] + d1) % 3, (site[1] + d2) % 3) in _PRESENT:
                (inner if r2 <= 2 else outer).append((d1, d2))
    return inner, outer


def _sample(mask, a, b, size, period, offset, c, s):
    """The mask (1 hidden, 0 visible, -1 out of view) at lattice points ``(a, b)``."""
    x = size / 2 + (a * period + offset[0]) * c - (b * period + offset[1]) * s
    y = size / 2 + (a * period + offset[0]) * s + (b * period + offset[1]) * c
    xi, yi = np.rint(x).astype(int), np.rint(y).astype(int)
    ok = (xi >= 0) & (xi < size) & (yi >= 0) & (yi < size)
    v = np.full(a.shape, -1)
    v[ok] = mask[yi[ok], xi[ok]]
    return v


def measure(fraction: float, *, scene_name: str = "paper", size: int = 1024, masks: int = 40,
            seed: int = 0):
    """Counts ``(dots, hidden)`` of coding dots per (inner dark 0-3, outer dark 0-5).

    The outer count is scaled to 5 (a dot of sites (1, 2) has 4 outer
    references) and rounded.
    """
    view = get_scene(scene_name)
    period = view.period_px(size)
    rng = np.random.default_rng(seed)
    dots = np.zeros((4, 6), dtype=np.int64)
    hidden = np.zeros((4, 6), dtype=np.int64)
    n = int(0.75 * size / period) + 6
    i, j = np.meshgrid(np.arange(-n, n), np.arange(-n, n), indexing="ij")
    for _ in range(masks):
        mask = occlusion_mask((size, size), fraction, radius=view.occlusion_radius,
                              seed=int(rng.integers(2**31)))
        theta = rng.uniform(0, math.pi)
        frame = (size, period, rng.uniform(0, 3 * period, 2), math.cos(theta), math.sin(theta))

        def at(a, b, mask=mask, frame=frame):
            return _sample(mask, a, b, *frame)

        here = at(i, j)
        for site in _CODING:
            inner, outer = _rings(site)
            sel = (i % 3 == site[0]) & (j % 3 == site[1]) & (here >= 0)
            d_in = np.zeros(i.shape, int)
            d_out = np.zeros(i.shape, int)
            for d1, d2 in inner + outer:
                v = at(i + d1, j + d2)
                sel &= v >= 0
                if (d1, d2) in inner:
                    d_in += v == 1
                else:
                    d_out += v == 1
            d_out = np.rint(5.0 * d_out / len(outer)).astype(int)
            np.add.at(dots, (d_in[sel], d_out[sel]), 1)
            np.add.at(hidden, (d_in[sel], d_out[sel]), here[sel] == 1)
    return dots, hidden


def main(argv=None) -> int:
    import argparse

    from ..decoding import HIDDEN_GIVEN_REFERENCES

    p = argparse.ArgumentParser(prog="python -m phasepose.experiments.hidden_table",
                                description=__doc__.split("\n")[0])
    p.add_argument("--scene", default="paper")
    p.add_argument("--size", type=int, default=1024)
    p.add_argument("--fractions", type=float, nargs="+", default=[0.1, 0.4, 0.7])
    p.add_argument("--masks", type=int, default=40)
    p.add_argument("--plot", help="PNG of the observed rates beside the decoder's table")
    args = p.parse_args(argv)
    results = {}
    for f in args.fractions:
        dots, hidden = measure(f, scene_name=args.scene, size=args.size, masks=args.masks)
        results[f] = (dots, hidden)
        print(f"occlusion {f:.0%}: hidden / dots, rows inner dark 0-3, columns outer dark 0-5")
        for a in range(4):
            print("  " + "  ".join(f"{hidden[a, b] / dots[a, b]:.3f} ({dots[a, b]})"
                                   if dots[a, b] else "  -  " for b in range(6)))
    if args.plot:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        table = np.asarray(HIDDEN_GIVEN_REFERENCES)
        fig, axes = plt.subplots(1, 4, figsize=(12, 3.2), sharey=True)
        for a, ax in enumerate(axes):
            for f, (dots, hidden) in results.items():
                ok = dots[a] >= 20
                rate = np.where(ok, hidden[a] / np.maximum(dots[a], 1), np.nan)
                ax.plot(np.arange(6), rate, "o-", ms=4, label=f"observed, {f:.0%} occluded")
            ax.plot(np.arange(6), table[a], "k--", lw=1.5, label="decoder's table")
            ax.set_title(f"{a} of 3 inner references dark", fontsize=9)
            ax.set_xlabel("outer references dark (of 5)")
            ax.set_yscale("log")
            ax.set_ylim(1e-3, 1.2)
        axes[0].set_ylabel("chance the coding dot is hidden")
        axes[0].legend(fontsize=7)
        fig.suptitle(f"Scene {args.scene}, {args.size} px, {args.masks} masks per level "
                     "(cells with at least 20 dots)", fontsize=9)
        fig.tight_layout()
        fig.savefig(args.plot, dpi=110)
        plt.close(fig)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
