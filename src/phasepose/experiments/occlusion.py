"""Occlusion (paper Section IV-E, Fig. 10).

Protocol: a random pose over the whole target; black discs of radius 20 to
75 pixels (per 1024 pixels) added one by one at random places until the image
is covered.  The image is measured at every requested covered fraction of
:data:`FRACTIONS`, each time with the discs of the previous steps still in
place (the simulator's masks for one seed are nested) and the same noise
elsewhere.  Success is a valid and right position (within a quarter period);
a valid wrong position is counted apart, and any is a critical finding.
"""

from __future__ import annotations

import math

import numpy as np

from ..detector import Detector
from ..simulator import render
from .common import (TARGET, camera, measurement_fields, measurement_row, pose_fields,
                     random_pose, rate, scene, trial_rng)
from .common import reason_kind as _reason_kind
from .runner import Experiment, Summary

__all__ = ["EXPERIMENT", "FRACTIONS", "run_trial", "summarise", "direction_fields", "true_signs"]

#: Requested covered fractions, every 5 %.
FRACTIONS = tuple(round(0.05 * k, 2) for k in range(21))
#: The paper's figures and the issue's targets.
PAPER = {"all_right_up_to": 0.15, "ninety_up_to": 0.55, "trials": 300}
TARGETS = {"all_right_up_to": 0.30, "ninety_up_to": 0.65}

FIELDS = ("step", "fraction_requested", "fraction", "render_seed") + pose_fields() \
    + measurement_fields() + ("direction_odds", "direction_right")


def run_trial(spec) -> list[dict]:
    cfg = spec.config
    rng = trial_rng(cfg.seed, spec.index)
    view = scene(cfg.scene)
    pose = random_pose(rng, cfg.size, scene_name=view)
    render_seed = int(rng.integers(2**32))
    detector = Detector(TARGET, mirrored=pose.mirrored)
    rows = []
    for step, f in enumerate(FRACTIONS):
        deg = camera(occlusion=f, occlusion_radius=view.occlusion_radius)
        image, masks = render(TARGET, pose, (cfg.size, cfg.size), deg, seed=render_seed,
                              return_masks=True)
        m = detector.measure(image, keep_steps=True)
        rows.append({"step": step, "fraction_requested": f,
                     "fraction": masks.occluded_fraction, "render_seed": render_seed,
                     **measurement_row(m, pose), **direction_fields(m, pose)})
    return rows


def direction_fields(m, pose) -> dict:
    """Where the global cell left an axis's direction to the code
    (:func:`phasepose.stages.read_codes`): ``direction_odds``, the least
    |log-odds| (nats) of the directions compared, and ``direction_right``,
    1 when the direction the code favoured is the pose's on every such axis,
    else 0; NaN and -1 where the cell decided both directions."""
    codes = None if m.stages is None else m.stages.codes
    if codes is None or not codes.direction_odds:
        return {"direction_odds": math.nan, "direction_right": -1}
    truth = true_signs(m.stages.phase.planes, pose)
    right = all((codes.cell.sign[ax] if odds >= 0 else -codes.cell.sign[ax]) == truth[ax]
                for ax, odds in codes.direction_odds.items())
    return {"direction_odds": float(min(abs(v) for v in codes.direction_odds.values())),
            "direction_right": int(right)}


def true_signs(planes, pose) -> tuple[int, int]:
    """The direction of each phase plane along the target axis it measures, from
    the pose: +1 where the plane's phase grows with the target's line index
    (the convention of :attr:`phasepose.decoding.GlobalCell.sign`)."""
    k = pose.pixel_size / TARGET.period
    m = -1.0 if pose.mirrored else 1.0
    t = pose.theta
    axes = (k * np.array([math.cos(t), math.sin(t)]),
            m * k * np.array([-math.sin(t), math.cos(t)]))
    out = []
    for pl in planes:
        along = [float(pl.frequency @ a) for a in axes]
        out.append(1 if along[int(np.argmax(np.abs(along)))] > 0 else -1)
    return tuple(out)


def levels(rows) -> list[dict]:
    """Success, validity and wrong valid positions per requested fraction."""
    out = []
    for f in FRACTIONS:
        sel = [r for r in rows if r["fraction_requested"] == f]
        if not sel:
            continue
        out.append({"requested": f, "achieved": float(np.mean([r["fraction"] for r in sel])),
                    "trials": len(sel), "success": rate(r["right"] for r in sel),
                    "valid": rate(r["valid"] for r in sel),
                    "wrong_valid": sum(bool(r["wrong_valid"]) for r in sel)})
    return out


def _up_to(table, least: float) -> float:
    """Largest requested fraction up to which every level's success is >= ``least``."""
    best = math.nan
    for lv in table:
        if lv["success"] + 1e-12 < least:
            break
        best = lv["requested"]
    return best


def summarise(rows, config, trials) -> Summary:
    table = levels(rows)
    wrong = [r for r in rows if r["wrong_valid"]]
    fig = {"trials": trials, "all_right_up_to": _up_to(table, 1.0),
           "ninety_up_to": _up_to(table, 0.9), "wrong_valid": len(wrong),
           "levels": table}
    lines = [
        f"{trials} trials, {config.size} x {config.size} px, "
        f"{scene(config.scene).caption(config.size)}, nominal camera (0-3754 of 12 bits, "
        "shot + read noise), default Detector.",
        "",
        "| | paper (300 trials) | target | here |",
        "|---|---|---|---|",
        f"| 100 % success up to | {PAPER['all_right_up_to']:.0%} | "
        f"{TARGETS['all_right_up_to']:.0%} | {fig['all_right_up_to']:.0%} |",
        f"| >= 90 % success up to | {PAPER['ninety_up_to']:.0%} | "
        f"{TARGETS['ninety_up_to']:.0%} | {fig['ninety_up_to']:.0%} |",
        f"| wrong valid positions | (not reported) | 0 | {fig['wrong_valid']} |",
        "",
        "| requested occlusion | achieved (mean) | success | valid | wrong valid |",
        "|---|---|---|---|---|",
    ]
    for lv in table:
        lines.append(f"| {lv['requested']:.0%} | {lv['achieved']:.1%} | {lv['success']:.1%} | "
                     f"{lv['valid']:.1%} | {lv['wrong_valid']} |")
    reasons = {}
    for r in rows:
        if not r["valid"] and r["fraction_requested"] <= 0.7:
            key = _reason_kind(r["reason"])
            reasons[key] = reasons.get(key, 0) + 1
    if reasons:
        lines += ["", "Why the images up to 70 % were not valid (counts of reasons):", ""]
        lines += [f"- {k}: {v}" for k, v in sorted(reasons.items(), key=lambda kv: -kv[1])]
    decided = [r for r in rows if isinstance(r.get("direction_odds"), float)
               and math.isfinite(r["direction_odds"])]
    if decided:
        least = min(r["direction_odds"] for r in decided)
        lines += ["", f"Axis directions left by the global cell to the code: {len(decided)} "
                  f"images, least log-odds {least:.1f} nats, the favoured direction wrong on "
                  f"{sum(r['direction_right'] == 0 for r in decided)}; "
                  f"{sum(bool(r['right']) for r in decided)} right, "
                  f"{sum(bool(r['wrong_valid']) for r in decided)} wrong valid."]
    critical = []
    if wrong:
        lines += ["", "**Wrong valid positions (critical):**", ""]
        for r in wrong:
            text = (f"trial {r['trial']} step {r['step']} (occlusion {r['fraction']:.3f}), "
                    f"render seed {r['render_seed']}, pose x={r['x_true']!r} y={r['y_true']!r} "
                    f"theta={r['theta_true']!r} pixel_size={r['pixel_size_true']!r} "
                    f"mirrored={r['mirrored']}: error {r['error_x_px']:.1f}, "
                    f"{r['error_y_px']:.1f} px")
            critical.append(text)
            lines.append(f"- {text}")
    return Summary(fig, "\n".join(lines), critical)


# -- the experiment's figure, registered with it below -----------------------------
def plot(rows, config):
    """The figure of this experiment (matplotlib is imported only here)."""
    from .plotting import pyplot

    plt = pyplot()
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


EXPERIMENT = Experiment(
    name="occlusion", title="Occlusion (paper Section IV-E)", fields=FIELDS,
    run_trial=run_trial, summarise=summarise, default_trials=300, protocol=3, plot=plot)
