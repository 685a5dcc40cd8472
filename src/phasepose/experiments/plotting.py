"""Plots of the experiments (matplotlib, imported here only).

:func:`plot` draws the figure of one experiment from its CSV rows; the
numerics never import this module, and the runner imports it only when
matplotlib is installed.
"""

from __future__ import annotations

import math

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

__all__ = ["plot", "has_plot", "compare_occlusion"]


def has_plot(name: str) -> bool:
    """Whether experiment ``name`` has a figure."""
    return name in _DRAW


def plot(name: str, rows, path, config) -> None:
    """Write the figure of experiment ``name`` to ``path`` (PNG)."""
    if name not in _DRAW:
        raise ValueError(f"no plot for experiment {name!r}")
    fig = _DRAW[name](rows, config)
    fig.savefig(path, dpi=110, bbox_inches="tight")
    plt.close(fig)


def _occlusion(rows, config):
    from .occlusion import PAPER, TARGETS, levels

    table = levels(rows)
    trials = len({r["trial"] for r in rows})
    f = [lv["achieved"] * 100 for lv in table]
    fig, ax = plt.subplots(figsize=(6.4, 4.0))
    ax.plot(f, [lv["success"] * 100 for lv in table], "o-", label="success (valid and right)")
    ax.plot(f, [lv["valid"] * 100 for lv in table], "s--", ms=3, label="valid")
    wrong = [x for x, lv in zip(f, table, strict=True) if lv["wrong_valid"]]
    if wrong:
        ax.plot(wrong, [0] * len(wrong), "rx", ms=10, label="wrong valid (critical)")
    for lim, style, label in ((PAPER["all_right_up_to"], ":", "paper: 100 % up to"),
                              (PAPER["ninety_up_to"], "-.", "paper: 90 % up to")):
        ax.axvline(lim * 100, color="grey", ls=style, lw=1, label=f"{label} {lim:.0%}")
    ax.plot([TARGETS["all_right_up_to"] * 100], [100], "g^", label="targets")
    ax.plot([TARGETS["ninety_up_to"] * 100], [90], "g^")
    ax.set(xlabel="occluded fraction of the image (%)", ylabel="rate (%)", ylim=(-3, 103),
           xlim=(0, 100),
           title=f"Occlusion: {trials} trials, {config.size} px, default Detector")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="lower left")
    return fig


def compare_occlusion(runs: dict, path, title: str = "Occlusion") -> None:
    """Success against occlusion of several runs (label -> CSV rows) on one figure."""
    from .occlusion import PAPER, levels

    fig, ax = plt.subplots(figsize=(6.4, 4.0))
    for label, rows in runs.items():
        table = levels(rows)
        ax.plot([lv["achieved"] * 100 for lv in table], [lv["success"] * 100 for lv in table],
                "o-", ms=4, label=label)
    ax.plot([PAPER["all_right_up_to"] * 100, PAPER["ninety_up_to"] * 100], [100, 90], "k*",
            ms=10, label="paper: 100 % up to 15 %, 90 % up to 55 %")
    ax.set(xlabel="occluded fraction of the image (%)", ylabel="success (%)", ylim=(-3, 103),
           xlim=(0, 100), title=title)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="lower left")
    fig.savefig(path, dpi=110, bbox_inches="tight")
    plt.close(fig)


def _noise_light(rows, config):
    from .noise_light import compared

    comp = [r for r in compared(rows) if math.isfinite(r["contrast"])
            and math.isfinite(r["ratio"])]
    fig, ax = plt.subplots(figsize=(6.4, 4.4))
    c = np.array([r["contrast"] for r in comp])
    q = np.array([r["ratio"] for r in comp])
    wrong = np.array([r["bit"] != r["ref_bit"] for r in comp], bool)
    if c.size:
        h = ax.hist2d(c, np.clip(q, -0.5, 1.5), bins=(60, 80),
                      range=((0, max(0.95, c.max())), (-0.5, 1.5)), cmin=1, cmap="viridis",
                      norm=matplotlib.colors.LogNorm())
        fig.colorbar(h[3], ax=ax, label="coding lines")
        ax.plot(c[wrong], np.clip(q[wrong], -0.5, 1.5), "m.", ms=4,
                label=f"wrongly binarised ({wrong.sum()} of {c.size})")
    ax.axhline(0.5, color="k", lw=0.8, ls="--")
    ax.set(xlabel="line lighting dynamics (fg - bg) / 4096", ylabel="coding ratio",
           title="Noise and uneven light: coding ratio against dynamics")
    ax.legend(fontsize=8, loc="upper right")
    return fig


def _defocus(rows, config):
    from .defocus import curve

    fig, ax = plt.subplots(figsize=(6.4, 4.0))
    for psf, label, style in (("gauss", "Gaussian PSF, sigma", "o-"),
                              ("disc", "disc PSF (defocus), radius", "s-")):
        t = curve(rows, psf)
        ax.plot([lv["blur"] for lv in t], [lv["success"] * 100 for lv in t], style, ms=3,
                label=f"{label}")
        w = [lv["blur"] for lv in t if lv["wrong_valid"]]
        if w:
            ax.plot(w, [0] * len(w), "rx", ms=9, label=f"wrong valid ({psf})")
    for r0 in (0.610, 1.117):
        ax.axvline(r0, color="grey", lw=0.8, ls=":")
    ax.axvline(0.4, color="g", lw=1, ls="--", label="target: Gaussian 0.4 period")
    ax.set(xlabel="blur (periods; dotted: zeros of the disc's transfer at the lattice "
           "frequency)", ylabel="success (%)", ylim=(-3, 103),
           title=f"Defocus: {len({r['trial'] for r in rows})} trials, 1 % noise")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    return fig


def _resolution(rows, config):
    from .resolution import CONDITIONS, bounds

    crb = bounds(config)
    fig, axes = plt.subplots(1, 2, figsize=(9.6, 4.2))
    for ax, c in zip(axes, CONDITIONS, strict=True):
        sel = [r for r in rows if r["condition"] == c]
        ex = np.array([r["error_x_px"] for r in sel], float)
        ey = np.array([r["error_y_px"] for r in sel], float)
        px = np.array([r["pcc_x_px"] for r in sel if r["frame"] > 0], float)
        py = np.array([r["pcc_y_px"] for r in sel if r["frame"] > 0], float)
        ax.plot(ex - np.nanmean(ex), ey - np.nanmean(ey), ".", ms=3, label="Detector")
        if all("profile_error_x_px" in r for r in sel):
            qx = np.array([r["profile_error_x_px"] for r in sel], float)
            qy = np.array([r["profile_error_y_px"] for r in sel], float)
            ax.plot(qx - np.nanmean(qx), qy - np.nanmean(qy), ".", ms=3,
                    label="Detector(profile=True)")
        if np.isfinite(px).any():
            ax.plot(px - np.nanmean(px), py - np.nanmean(py), "x", ms=3, alpha=0.5,
                    label="phase cross-correlation (1/1000 px)")
        b = crb[c]
        t = np.linspace(0, 2 * np.pi, 200)
        ax.plot(2 * b.x_px * np.cos(t), 2 * b.y_px * np.sin(t), "k-", lw=1,
                label="2 x Cramér-Rao bound")
        ax.set(title=f"{c}: {len(sel)} frames", xlabel="x - mean (px)", ylabel="y - mean (px)")
        ax.set_aspect("equal", adjustable="datalim")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    fig.tight_layout()
    return fig


_DRAW = {"occlusion": _occlusion, "noise-light": _noise_light, "defocus": _defocus,
         "resolution": _resolution}
