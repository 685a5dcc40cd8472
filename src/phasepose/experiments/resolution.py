"""Static resolution in nominal and low light (paper Section IV-A/B, Table I).

Protocol: one random pose (from the seed), ``--trials`` frames of it in each
of two conditions, each frame with its own noise:

* ``nominal``: grey levels 0 - 3754 of 12 bits, shot noise (10 000 e- full
  well) and read noise of 1 grey level;
* ``low light``: the same sensor, grey levels 70 - 90.

Each frame is measured by the default :class:`~phasepose.detector.Detector`;
the standard deviations of x, y (pixels along the target axes, and nm) and
θ (rad) are set beside the Cramér-Rao bound of the simulator's image model at
that pose and noise (:func:`phasepose.crb.pose_crb`, pose and grey levels
and pixel size unknown), and beside what a user would otherwise take for
relative motion, ``skimage.registration.phase_cross_correlation`` with
``upsample_factor=1000`` against the first frame (x and y only: it gives
no angle).  Frame 0 is the cross-correlation's reference, so its spread is
over frames 1 and up.
"""

from __future__ import annotations

import functools
import math
import time

import numpy as np

from ..detector import Detector
from ..simulator import render
from .common import LOW_LIGHT, NOMINAL, TARGET, is_right, random_pose, trial_rng
from .runner import Experiment, Summary

__all__ = ["EXPERIMENT", "CONDITIONS", "run_trial", "summarise", "the_pose"]

CONDITIONS = {"nominal": NOMINAL, "low light": LOW_LIGHT}
PAPER = {"nominal": {"x_nm": 0.57, "y_nm": 0.51, "theta_urad": 1.43},
         "low light": {"x_nm": 13.29, "y_nm": 13.85, "theta_urad": 99.84}}
TARGETS = {"crb_ratio": 1.3}
UPSAMPLE = 1000

FIELDS = ("condition", "frame", "render_seed", "valid", "right", "error_x_px", "error_y_px",
          "error_theta", "u_x_px", "u_theta", "pcc_x_px", "pcc_y_px", "measure_s", "pcc_s",
          "profile_valid", "profile_right", "profile_error_x_px", "profile_error_y_px",
          "profile_error_theta", "profile_u_x_px", "profile_u_theta", "profile_s")


def _median_or_nan(values) -> float:
    """Median of the finite values, NaN when there is none."""
    v = np.asarray(values, dtype=float)
    v = v[np.isfinite(v)]
    return float(np.median(v)) if v.size else float("nan")

def the_pose(seed: int, size: int, scene_name: str = "real-sampling"):
    """The one pose of a run (Table I's accuracy is measured at the real image's sampling)."""
    return random_pose(trial_rng(seed, 0, 7), size, scene_name=scene_name)


def _frame(cfg, condition: str, index: int):
    pose = the_pose(cfg.seed, cfg.size, cfg.scene)
    c = list(CONDITIONS).index(condition)
    seed = int(trial_rng(cfg.seed, index, 1 + c).integers(2**32))
    return pose, seed, render(TARGET, pose, (cfg.size, cfg.size), CONDITIONS[condition],
                              seed=seed)


@functools.lru_cache(maxsize=4)
def _reference_frame(cfg, condition: str):
    return _frame(cfg, condition, 0)[2].astype(np.float64)


def _pcc(cfg, condition, image, pose):
    """Shift of ``image`` from frame 0 by phase cross-correlation, in target-axis pixels."""
    try:
        from skimage.registration import phase_cross_correlation
    except ImportError:
        return math.nan, math.nan, math.nan
    t0 = time.perf_counter()
    shift, _, _ = phase_cross_correlation(_reference_frame(cfg, condition),
                                          image.astype(np.float64), upsample_factor=UPSAMPLE)
    seconds = time.perf_counter() - t0
    # The shift (rows, columns) registers the frame onto frame 0: the content
    # moved by minus it, so the pose moved by A^-1 shift (frames.Pose.matrix).
    d = np.linalg.solve(pose.matrix, np.array([shift[1], shift[0]])) / pose.pixel_size
    return float(d[0]), float(d[1]), seconds


def run_trial(spec) -> list[dict]:
    cfg = spec.config
    rows = []
    for condition in CONDITIONS:
        pose, seed, image = _frame(cfg, condition, spec.index)
        row = {"condition": condition, "frame": spec.index, "render_seed": seed}
        for prefix, profile in (("", False), ("profile_", True)):
            det = Detector(TARGET, mirrored=pose.mirrored, profile=profile)
            t0 = time.perf_counter()
            m = det.measure(image)
            row.update(_errors(m, pose, prefix, time.perf_counter() - t0))
        px, py, pcc_s = _pcc(cfg, condition, image, pose)
        row.update(pcc_x_px=px, pcc_y_px=py, pcc_s=pcc_s)
        rows.append(row)
    return rows


def _errors(m, pose, prefix, seconds) -> dict:
    """The columns of one measurement of a frame (names prefixed by ``prefix``)."""
    s = pose.pixel_size
    out = {"valid": bool(m.valid), "right": is_right(m, pose),
           "error_x_px": (m.x - pose.x) / s if m.valid else math.nan,
           "error_y_px": (m.y - pose.y) / s if m.valid else math.nan,
           "error_theta": math.remainder(m.theta - pose.theta, 2 * math.pi)
           if math.isfinite(m.theta) else math.nan,
           "u_x_px": m.uncertainty.x / s, "u_theta": m.uncertainty.theta}
    out = {prefix + k: v for k, v in out.items()}
    out["profile_s" if prefix else "measure_s"] = seconds
    return out


def _spread(sel, bound, prefix: str = "") -> dict:
    """Validity, spread, bias and stated uncertainty of one detector's columns
    (named ``prefix`` + the plain names), and the spread over the bound."""
    p = prefix
    f = {p + "valid": sum(bool(r[p + "valid"]) for r in sel),
         p + "wrong_valid": sum(bool(r[p + "valid"]) and not r[p + "right"] for r in sel),
         p + "std_x_px": _std(r[p + "error_x_px"] for r in sel),
         p + "std_y_px": _std(r[p + "error_y_px"] for r in sel),
         p + "std_theta": _std(r[p + "error_theta"] for r in sel),
         p + "mean_x_px": float(np.nanmean([r[p + "error_x_px"] for r in sel])),
         p + "mean_y_px": float(np.nanmean([r[p + "error_y_px"] for r in sel])),
         p + "median_u_x_px": float(np.nanmedian([r[p + "u_x_px"] for r in sel])),
         p + "median_u_theta": float(np.nanmedian([r[p + "u_theta"] for r in sel]))}
    f[p + "ratio_x"] = f[p + "std_x_px"] / bound.x_px
    f[p + "ratio_y"] = f[p + "std_y_px"] / bound.y_px
    f[p + "ratio_theta"] = f[p + "std_theta"] / bound.theta
    return f


def _std(values) -> float:
    v = np.asarray([x for x in values if x is not None and math.isfinite(x)], float)
    return float(v.std(ddof=1)) if v.size > 1 else math.nan


def bounds(config) -> dict:
    """The Cramér-Rao bound of each condition at the run's pose."""
    from ..crb import pose_crb

    pose = the_pose(config.seed, config.size, config.scene)
    return {c: pose_crb(TARGET, pose, (config.size, config.size), d)
            for c, d in CONDITIONS.items()}


def summarise(rows, config, trials) -> Summary:
    pose = the_pose(config.seed, config.size, config.scene)
    nm = pose.pixel_size * 1000.0  # nm per pixel (target in µm)
    crb = bounds(config)
    fig = {"trials": trials, "pose": pose.to_dict()}
    for c in CONDITIONS:
        sel = [r for r in rows if r["condition"] == c]
        later = [r for r in sel if r["frame"] > 0]
        b = crb[c]
        f = {"frames": len(sel), **_spread(sel, b),
             "pcc_std_x_px": _std(r["pcc_x_px"] for r in later),
             "pcc_std_y_px": _std(r["pcc_y_px"] for r in later),
             "crb_x_px": b.x_px, "crb_y_px": b.y_px, "crb_theta": b.theta,
             "measure_s": float(np.median([r["measure_s"] for r in sel])),
             # NaN without scikit-image (no cross-correlation was timed).
             "pcc_s": _median_or_nan([r["pcc_s"] for r in sel])}
        # The same frames measured with the profile step (Detector(profile=True)).
        if all("profile_error_x_px" in r for r in sel):
            f.update(_spread(sel, b, "profile_"),
                     profile_s=_median_or_nan([r["profile_s"] for r in sel]))
        fig[c] = f
    n, lo = fig["nominal"], fig["low light"]
    fig["degradation_translation"] = 0.5 * (lo["std_x_px"] / n["std_x_px"]
                                            + lo["std_y_px"] / n["std_y_px"])
    fig["degradation_rotation"] = lo["std_theta"] / n["std_theta"]
    text = [
        f"{trials} frames per condition, {config.size} x {config.size} px, pose x = {pose.x:.3f}"
        f" µm, y = {pose.y:.3f} µm, θ = {pose.theta:.6f} rad, pixel size {pose.pixel_size:.6f} "
        f"µm ({TARGET.period / pose.pixel_size:.2f} px per period), mirrored = {pose.mirrored}; "
        f"default Detector; median time per frame {n['measure_s']:.2f} s (Detector), "
        f"{n['pcc_s']:.2f} s (phase cross-correlation).",
        "",
        "| condition | | std x | std y | std θ |",
        "|---|---|---|---|---|",
    ]
    for c in CONDITIONS:
        f, p = fig[c], PAPER[c]
        text += [
            f"| {c} | paper (experiment) | {p['x_nm']} nm | {p['y_nm']} nm | "
            f"{p['theta_urad']} µrad |",
            f"| | Detector | {f['std_x_px']:.3g} px ({f['std_x_px'] * nm:.3g} nm) | "
            f"{f['std_y_px']:.3g} px ({f['std_y_px'] * nm:.3g} nm) | "
            f"{f['std_theta']:.3g} rad ({f['std_theta'] * 1e6:.3g} µrad) |",
            f"| | Cramér-Rao bound | {f['crb_x_px']:.3g} px ({f['crb_x_px'] * nm:.3g} nm) | "
            f"{f['crb_y_px']:.3g} px ({f['crb_y_px'] * nm:.3g} nm) | "
            f"{f['crb_theta']:.3g} rad ({f['crb_theta'] * 1e6:.3g} µrad) |",
            f"| | Detector / bound (target <= {TARGETS['crb_ratio']}) | {f['ratio_x']:.2f} | "
            f"{f['ratio_y']:.2f} | {f['ratio_theta']:.2f} |",
            f"| | phase cross-correlation | {f['pcc_std_x_px']:.3g} px | "
            f"{f['pcc_std_y_px']:.3g} px | (no angle) |",
        ]
        if "profile_ratio_x" in f:
            text += [
                f"| | Detector(profile=True) | {f['profile_std_x_px']:.3g} px "
                f"({f['profile_std_x_px'] * nm:.3g} nm) | {f['profile_std_y_px']:.3g} px "
                f"({f['profile_std_y_px'] * nm:.3g} nm) | {f['profile_std_theta']:.3g} rad "
                f"({f['profile_std_theta'] * 1e6:.3g} µrad) |",
                f"| | profile / bound (target <= {TARGETS['crb_ratio']}) | "
                f"{f['profile_ratio_x']:.2f} | {f['profile_ratio_y']:.2f} | "
                f"{f['profile_ratio_theta']:.2f} |",
            ]
    text += [
        "",
        f"Degradation from nominal to low light: {fig['degradation_translation']:.1f} x in "
        f"translation, {fig['degradation_rotation']:.1f} x in rotation (paper: 26 x and "
        "about 100 x, 70 x from its Table I).  Mean errors (bias, px): nominal "
        f"{n['mean_x_px']:.2g}, {n['mean_y_px']:.2g}; low light {lo['mean_x_px']:.2g}, "
        f"{lo['mean_y_px']:.2g}.  Valid frames: {n['valid']} and {lo['valid']} of "
        f"{n['frames']}; wrong valid: {n['wrong_valid'] + lo['wrong_valid']}.  The "
        f"Detector's own uncertainty u(x) (median): {n['median_u_x_px']:.3g} px nominal, "
        f"{lo['median_u_x_px']:.3g} px low light.",
    ]
    if "profile_ratio_x" in n:
        text += [
            "",
            f"With the profile step: median time per frame {n['profile_s']:.2f} s; mean errors "
            f"(px) nominal {n['profile_mean_x_px']:.2g}, {n['profile_mean_y_px']:.2g}; low light "
            f"{lo['profile_mean_x_px']:.2g}, {lo['profile_mean_y_px']:.2g}; valid "
            f"{n['profile_valid']} and {lo['profile_valid']}, wrong valid "
            f"{n['profile_wrong_valid'] + lo['profile_wrong_valid']}; u(x) (median) "
            f"{n['profile_median_u_x_px']:.3g} px nominal, {lo['profile_median_u_x_px']:.3g} "
            "px low light.",
        ]
    critical = [f"{r['condition']} frame {r['frame']} render seed {r['render_seed']}: valid "
                f"but wrong" for r in rows if r["valid"] and not r["right"]]
    critical += [f"{r['condition']} frame {r['frame']} render seed {r['render_seed']}: valid "
                 f"but wrong with the profile step" for r in rows
                 if r.get("profile_valid") and not r.get("profile_right")]
    return Summary(fig, "\n".join(text), critical)


# -- the experiment's figure, registered with it below -----------------------------
def plot(rows, config):
    """The figure of this experiment (matplotlib is imported only here)."""
    from .plotting import pyplot

    plt = pyplot()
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


EXPERIMENT = Experiment(
    name="resolution", title="Static resolution (paper Section IV-A/B, Table I)", fields=FIELDS,
    run_trial=run_trial, summarise=summarise, default_trials=400, scenes=("real-sampling",),
    plot=plot)
