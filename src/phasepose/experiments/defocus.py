"""Defocus (paper Section IV-C, Fig. 8).

Protocol: a random pose over the whole target, the nominal grey levels
(0 - 3754 of 12 bits) and a fixed white noise of 1 % of that dynamics
(37.5 grey levels, no shot noise, so that the noise does not change with
blur); the point-spread function is swept in periods of the lattice: a
Gaussian of standard deviation :data:`GAUSS_SIGMAS` and, separately, a
uniform disc (geometric defocus) of radius :data:`DISC_RADII`.  Success is a
valid and right position; the blur at which a trial first fails is recorded.

The paper's figure is a defocus range of about 34 times the depth of field
(120 µm against 3.5 µm with a 0.28 NA objective).  In geometric optics a
defocus ``dz`` blurs a point into a disc of radius ``dz tan(asin NA)``, so a
range ``+-dz`` that decodes corresponds to a disc radius ``R`` of
``dz tan(asin NA)``: 34 depths of field of 3.5 µm are a disc of 17.4 µm,
1.93 periods of 9 µm.  :func:`dof_equivalent` makes that conversion.
"""

from __future__ import annotations

import math

import numpy as np

from ..detector import Detector
from ..simulator import Degradations, render
from .common import TARGET, all_right_up_to, measurement_fields, measurement_row, pose_fields, \
    random_pose, rate, scene, trial_rng
from .runner import Experiment, Summary

__all__ = ["EXPERIMENT", "GAUSS_SIGMAS", "DISC_RADII", "run_trial", "summarise",
           "dof_equivalent"]

GAUSS_SIGMAS = tuple(round(0.025 * k, 3) for k in range(41))   # 0 to 1 period
DISC_RADII = tuple(round(0.05 * k, 3) for k in range(41))      # 0 to 2 periods
NOISE = 0.01
PAPER = {"dof_range": 34.0, "na": 0.28, "dof_um": 3.5}
TARGETS = {"gauss_all_right_up_to": 0.4}

FIELDS = ("psf", "blur_periods", "blur_px", "render_seed") + pose_fields() \
    + measurement_fields()


def dof_equivalent(radius_periods: float, *, period: float = TARGET.period,
                   na: float = PAPER["na"], dof: float = PAPER["dof_um"]) -> float:
    """Defocus range (in depths of field) whose ends blur into a disc of this radius."""
    dz = radius_periods * period / math.tan(math.asin(na))
    return 2 * dz / dof


def _camera(psf: str, blur_px: float) -> Degradations:
    white = 3754.0
    kw = {"blur_sigma": blur_px} if psf == "gauss" else {"blur_radius": blur_px}
    return Degradations(black=0.0, white=white, bit_depth=12, read_noise=NOISE * white, **kw)


def run_trial(spec) -> list[dict]:
    cfg = spec.config
    rng = trial_rng(cfg.seed, spec.index)
    pose = random_pose(rng, cfg.size, scene_name=cfg.scene)
    ppp = TARGET.period / pose.pixel_size
    detector = Detector(TARGET, mirrored=pose.mirrored)
    rows = []
    for psf, sweep in (("gauss", GAUSS_SIGMAS), ("disc", DISC_RADII)):
        for blur in sweep:
            seed = int(rng.integers(2**32))
            image = render(TARGET, pose, (cfg.size, cfg.size), _camera(psf, blur * ppp),
                           seed=seed)
            m = detector.measure(image)
            rows.append({"psf": psf, "blur_periods": blur, "blur_px": blur * ppp,
                         "render_seed": seed, **measurement_row(m, pose)})
    return rows


def curve(rows, psf: str) -> list[dict]:
    sweep = GAUSS_SIGMAS if psf == "gauss" else DISC_RADII
    out = []
    for b in sweep:
        sel = [r for r in rows if r["psf"] == psf and r["blur_periods"] == b]
        if sel:
            out.append({"blur": b, "trials": len(sel), "success": rate(r["right"] for r in sel),
                        "valid": rate(r["valid"] for r in sel),
                        "wrong_valid": sum(bool(r["wrong_valid"]) for r in sel)})
    return out


def first_failures(rows, psf: str) -> list[float]:
    """Per trial, the least blur (periods) at which the image is not decoded right."""
    out = []
    for t in sorted({r["trial"] for r in rows}):
        fails = [r["blur_periods"] for r in rows
                 if r["trial"] == t and r["psf"] == psf and not r["right"]]
        out.append(min(fails) if fails else math.inf)
    return out


def summarise(rows, config, trials) -> Summary:
    fig = {"trials": trials, "wrong_valid": sum(bool(r["wrong_valid"]) for r in rows)}
    lines = [f"{trials} trials, {config.size} x {config.size} px, "
             f"{scene(config.scene).caption(config.size)}, grey levels 0-3754 of 12 bits, "
             f"white noise {NOISE:.0%} of the dynamics, default Detector.", ""]
    for psf, label in (("gauss", "Gaussian sigma"), ("disc", "disc radius")):
        table = curve(rows, psf)
        ff = first_failures(rows, psf)
        finite = [f for f in ff if math.isfinite(f)]
        fig[psf] = {"curve": table, "all_right_up_to": all_right_up_to(table, "blur"),
                    "first_failure_min": min(ff) if ff else math.nan,
                    "first_failure_median": float(np.median(ff)) if ff else math.nan,
                    "never_failed": len(ff) - len(finite)}
        lines += [f"**{label}** (periods): every image right up to "
                  f"{fig[psf]['all_right_up_to']:.3g}; first failure at "
                  f"{fig[psf]['first_failure_min']:.3g} (least over trials), median "
                  f"{fig[psf]['first_failure_median']:.3g}.", ""]
    g, d = fig["gauss"], fig["disc"]
    fig["dof_range"] = dof_equivalent(d["all_right_up_to"]) if math.isfinite(
        d["all_right_up_to"]) else math.nan
    lines += [
        "| | paper | target | here |",
        "|---|---|---|---|",
        f"| Gaussian PSF: every image right up to sigma | - | {TARGETS['gauss_all_right_up_to']} "
        f"period | {g['all_right_up_to']:.3g} period |",
        f"| defocus range (depths of field, NA {PAPER['na']}, geometric disc) | "
        f"{PAPER['dof_range']:.0f} | - | {fig['dof_range']:.1f} (disc radius "
        f"{d['all_right_up_to']:.3g} period) |",
        f"| wrong valid positions | - | 0 | {fig['wrong_valid']} |",
        "",
        "| blur (periods) | Gaussian: success | valid | disc: success | valid | wrong valid |",
        "|---|---|---|---|---|---|",
    ]
    gt = {lv["blur"]: lv for lv in g["curve"]}
    dt = {lv["blur"]: lv for lv in d["curve"]}
    for b in sorted(set(gt) | set(dt)):
        a, c = gt.get(b), dt.get(b)
        cells = [f"{b:.3g}"]
        cells += [f"{a['success']:.0%}", f"{a['valid']:.0%}"] if a else ["", ""]
        cells += [f"{c['success']:.0%}", f"{c['valid']:.0%}"] if c else ["", ""]
        cells.append(str((a["wrong_valid"] if a else 0) + (c["wrong_valid"] if c else 0)))
        lines.append("| " + " | ".join(cells) + " |")
    critical = []
    for r in rows:
        if r["wrong_valid"]:
            critical.append(f"trial {r['trial']} {r['psf']} {r['blur_periods']} period, render "
                            f"seed {r['render_seed']}, pose x={r['x_true']!r} y={r['y_true']!r} "
                            f"theta={r['theta_true']!r} pixel_size={r['pixel_size_true']!r} "
                            f"mirrored={r['mirrored']}: error {r['error_x_px']:.1f}, "
                            f"{r['error_y_px']:.1f} px")
    if critical:
        lines += ["", "**Wrong valid positions (critical):**", ""] + [f"- {c}" for c in critical]
    return Summary(fig, "\n".join(lines), critical)


# -- the experiment's figure, registered with it below -----------------------------
def plot(rows, config):
    """The figure of this experiment (matplotlib is imported only here)."""
    from .plotting import pyplot

    plt = pyplot()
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


EXPERIMENT = Experiment(
    name="defocus", title="Defocus (paper Section IV-C)", fields=FIELDS,
    run_trial=run_trial, summarise=summarise, default_trials=20, protocol=2, plot=plot)
