"""Noise and non-uniform illumination (paper Section IV-D, Fig. 9).

Protocol: a random pose over the whole target, measured noise-free for the
reference bits; then three progressions of 100 images each (one trial each,
``trial = 3 pose + case``), step ``k`` at ``t = k / 99``, from the nominal
camera (grey levels 0 - 3754 of 12 bits, shot and read noise) to beyond
what decodes:

* ``noise``: white noise of standard deviation ``1 + 2999 t`` grey levels
  (up to 80 % of the dynamics, clipped by the 12-bit range as a camera is);
* ``light``: poor and uneven light: the dot level falls to
  ``3754 (1 - 0.99 t)`` (1 % of the dynamics at the end) under a
  non-uniform illumination of amplitude ``0.95 t``, with the sensor's own
  shot and read noise;
* ``noise+light``: both: the dot level falls to ``3754 (1 - 0.9 t)``
  under illumination ``0.95 t``, with white noise ``1 + 749 t`` (twice the
  remaining dynamics at the end).

Every image has its own noise and illumination bump.  Every coding line of
every image is recorded with its coding ratio and LLR (``Measurement.bits``)
and its lighting dynamics ``(white - black) L / 4096``, ``L`` the mean of the
simulator's illumination field over the line's coding dots (the paper's x
axis of Fig. 9, taken from the truth rather than estimated).  A line's bit is
compared with that of the same code line in the reference decode.
"""

from __future__ import annotations

import math

import numpy as np

from ..detector import Detector
from ..simulator import render
from .common import NOMINAL, TARGET, camera, is_right, random_pose, scene, trial_rng
from .common import reason_kind as _reason_kind
from .runner import Experiment, Summary

__all__ = ["EXPERIMENT", "CASES", "STEPS", "run_trial", "summarise"]

CASES = ("noise", "light", "noise+light")
STEPS = 100
PAPER = {"bits": 14500, "wrong_bits": 43, "wrong_positions": 0}
TARGETS = {"wrong_bit_rate": 0.001, "wrong_positions": 0}

FIELDS = ("pose", "case", "step", "read_noise", "illumination", "render_seed", "x_true",
          "y_true", "theta_true", "mirrored", "valid", "right", "wrong_valid", "reason",
          "axis", "line", "code_index", "aligned", "ref_bit", "bit", "ratio", "llr",
          "contrast", "margin", "start", "ref_start")


def degradations(case: str, step: int):
    """The camera of step ``step`` of a progression."""
    t = step / (STEPS - 1)
    white = NOMINAL.white_level
    if case == "noise":
        return camera(read_noise=1.0 + 2999.0 * t)
    if case == "light":
        return camera(white=white * (1 - 0.99 * t), illumination=0.95 * t)
    if case == "noise+light":
        return camera(white=white * (1 - 0.9 * t), illumination=0.95 * t,
                      read_noise=1.0 + 749.0 * t)
    raise ValueError(f"unknown case {case!r}: use one of {', '.join(CASES)}")


def _reference(detector, pose, size):
    m = detector.measure(render(TARGET, pose, (size, size)))
    if not is_right(m, pose):
        raise RuntimeError(f"the noise-free image at {pose} does not decode: {m.reason}")
    return {c.axis: {c.start + j: b for j, b in enumerate(c.bits) if b >= 0} for c in m.bits}, \
        {c.axis: c for c in m.bits}


def _line_contrast(pose, size, axis: str, code_index: int, light, dyn: float) -> float:
    """Mean lighting dynamics over the coding dots of one code line, over 4096."""
    p = TARGET.period
    k = 3 * code_index + 1
    X0, Y0 = pose.to_target(np.array([0, size - 1, size - 1, 0.0]),
                            np.array([0, 0, size - 1, size - 1.0]), (size, size))
    lo, hi = (Y0.min(), Y0.max()) if axis == "x" else (X0.min(), X0.max())
    other = np.arange(max(0, math.floor(lo / p)), math.ceil(hi / p) + 1)
    other = other[other % 3 != 1]
    if axis == "x":
        u, v = pose.to_image(np.full(other.size, k * p), other * p, (size, size))
    else:
        u, v = pose.to_image(other * p, np.full(other.size, k * p), (size, size))
    iu, iv = np.rint(u).astype(int), np.rint(v).astype(int)
    inside = (iu >= 0) & (iu < size) & (iv >= 0) & (iv < size)
    if not np.any(inside):
        return math.nan
    return float(light[iv[inside], iu[inside]].mean() * dyn / 4096.0)


def run_trial(spec) -> list[dict]:
    cfg = spec.config
    pose_index, case = divmod(spec.index, len(CASES))
    case = CASES[case]
    pose = random_pose(trial_rng(cfg.seed, pose_index), cfg.size, scene_name=cfg.scene)
    detector = Detector(TARGET, mirrored=pose.mirrored)
    ref_bits, ref_codes = _reference(detector, pose, cfg.size)
    rng = trial_rng(cfg.seed, spec.index, 1)
    rows = []
    for step in range(STEPS):
        deg = degradations(case, step)
        seed = int(rng.integers(2**32))
        image, masks = render(TARGET, pose, (cfg.size, cfg.size), deg, seed=seed,
                              return_masks=True)
        m = detector.measure(image)
        right = is_right(m, pose)
        base = {"pose": pose_index, "case": case, "step": step, "read_noise": deg.read_noise,
                "illumination": deg.illumination, "render_seed": seed, "x_true": pose.x,
                "y_true": pose.y, "theta_true": pose.theta, "mirrored": pose.mirrored,
                "valid": bool(m.valid), "right": right, "wrong_valid": bool(m.valid and not right),
                "reason": m.reason or ""}
        empty = {"axis": "", "line": -1, "code_index": -1, "aligned": "", "ref_bit": -1,
                 "bit": -1, "ratio": math.nan, "llr": math.nan, "contrast": math.nan,
                 "margin": math.nan, "start": -1, "ref_start": -1}
        lines = []
        for code in m.bits:
            ref = ref_codes[code.axis]
            if right:
                start, aligned = code.start, "code"
            elif len(code.bits) == len(ref.bits):
                start, aligned = ref.start, "span"
            else:
                start, aligned = None, "none"
            for j, bit in enumerate(code.bits):
                index = -1 if start is None else start + j
                lines.append({
                    "axis": code.axis, "line": j, "code_index": index, "aligned": aligned,
                    "ref_bit": ref_bits[code.axis].get(index, -1) if index >= 0 else -1,
                    "bit": bit, "ratio": code.coding_ratios[j], "llr": code.llr[j],
                    "margin": math.nan if code.margin is None else code.margin,
                    "start": -1 if code.start is None else code.start,
                    "ref_start": ref.start if len(code.bits) == len(ref.bits) else -1,
                    "contrast": (_line_contrast(pose, cfg.size, code.axis, index,
                                                masks.illumination, deg.white_level - deg.black)
                                 if index >= 0 else math.nan)})
        rows += [{**base, **ln} for ln in lines] or [{**base, **empty}]
    return rows


def _images(rows):
    seen = {}
    for r in rows:
        seen.setdefault((r["trial"], r["step"]), r)
    return list(seen.values())


def compared(rows):
    """Lines whose bit is compared: aligned, decided, with a reference bit."""
    return [r for r in rows if r["axis"] and r["code_index"] >= 0 and r["bit"] >= 0
            and r["ref_bit"] >= 0]


def summarise(rows, config, trials) -> Summary:
    images = _images(rows)
    lines = [r for r in rows if r["axis"]]
    comp = compared(rows)
    wrong = [r for r in comp if r["bit"] != r["ref_bit"]]
    fig = {"trials": trials, "images": len(images), "lines": len(lines), "bits": len(comp),
           "wrong_bits": len(wrong), "wrong_bit_rate": len(wrong) / len(comp) if comp else math.nan,
           "erasures": sum(1 for r in lines if r["bit"] < 0),
           "unaligned": sum(1 for r in lines if r["aligned"] == "none"),
           "valid_images": sum(bool(r["valid"]) for r in images),
           "right_images": sum(bool(r["right"]) for r in images),
           "wrong_positions": sum(bool(r["wrong_valid"]) for r in images)}
    low = [r for r in comp if r["contrast"] < 0.05]
    fig["wrong_bits_low_contrast"] = sum(1 for r in low if r["bit"] != r["ref_bit"])
    fig["bits_low_contrast"] = len(low)
    per_case = {}
    for case in CASES:
        ci = [r for r in images if r["case"] == case]
        cc = [r for r in comp if r["case"] == case]
        fails = sorted(r["step"] for r in ci if not r["right"])
        first = fails[0] if fails else None
        per_case[case] = {"first_failure_step": first,
                          "first_failure": _describe(degradations(case, first)) if fails else "-",
                          "images": len(ci), "right": sum(bool(r["right"]) for r in ci),
                          "wrong_valid": sum(bool(r["wrong_valid"]) for r in ci),
                          "bits": len(cc), "wrong_bits": sum(r["bit"] != r["ref_bit"] for r in cc)}
    fig["cases"] = per_case
    text = [
        f"{trials} trials ({len(images)} images), {config.size} x {config.size} px, "
        f"{scene(config.scene).caption(config.size)}, default Detector.",
        "",
        "| | paper | target | here |",
        "|---|---|---|---|",
        f"| coding lines compared | {PAPER['bits']} | - | {fig['bits']} |",
        f"| wrong bits | {PAPER['wrong_bits']} ({PAPER['wrong_bits'] / PAPER['bits']:.2%}) | "
        f"<= {TARGETS['wrong_bit_rate']:.1%} | {fig['wrong_bits']} "
        f"({fig['wrong_bit_rate']:.3%}) |",
        f"| wrong valid positions | 0 | 0 | {fig['wrong_positions']} |",
        f"| images decoded right | all | all | {fig['right_images']} of {len(images)} |",
        "",
        f"Of the wrong bits, {fig['wrong_bits_low_contrast']} are on lines of dynamics below "
        f"0.05 ({fig['bits_low_contrast']} such lines compared).  Undecided lines (LLR 0, an "
        f"erasure, not an error): {fig['erasures']}; lines that could not be matched to the "
        f"reference (the run's span changed in an image not decoded right): {fig['unaligned']}.",
        "",
        "| case | images | decoded right | first not decoded right at | wrong valid | "
        "bits compared | wrong bits |",
        "|---|---|---|---|---|---|---|",
    ]
    for case, c in per_case.items():
        step = "-" if c["first_failure_step"] is None else \
            f"step {c['first_failure_step']} ({c['first_failure']})"
        text.append(f"| {case} | {c['images']} | {c['right']} | {step} | {c['wrong_valid']} | "
                    f"{c['bits']} | {c['wrong_bits']} |")
    failed = [r for r in images if not r["right"]]
    if failed:
        text += ["", f"Images not decoded right ({len(failed)}), by reason:", ""]
        kinds = {}
        for r in failed:
            key = _reason_kind(r["reason"]) or "valid but wrong"
            kinds[key] = kinds.get(key, 0) + 1
        text += [f"- {k}: {v}" for k, v in sorted(kinds.items(), key=lambda kv: -kv[1])]
    critical = [f"trial {r['trial']} {r['case']} step {r['step']} render seed {r['render_seed']} "
                f"pose x={r['x_true']!r} y={r['y_true']!r} theta={r['theta_true']!r} "
                f"mirrored={r['mirrored']}" for r in images if r["wrong_valid"]]
    if critical:
        text += ["", "**Wrong valid positions (critical):**", ""] + [f"- {c}" for c in critical]
    return Summary(fig, "\n".join(text), critical)


def _describe(d) -> str:
    return (f"dots at {d.white_level:.0f} grey levels, illumination {d.illumination:.2f}, "
            f"white noise {d.read_noise:.0f}")


# -- the experiment's figure, registered with it below -----------------------------
def plot(rows, config):
    """The figure of this experiment (matplotlib is imported only here)."""
    from matplotlib.colors import LogNorm

    from .plotting import pyplot

    plt = pyplot()
    comp = [r for r in compared(rows) if math.isfinite(r["contrast"])
            and math.isfinite(r["ratio"])]
    fig, ax = plt.subplots(figsize=(6.4, 4.4))
    c = np.array([r["contrast"] for r in comp])
    q = np.array([r["ratio"] for r in comp])
    wrong = np.array([r["bit"] != r["ref_bit"] for r in comp], bool)
    if c.size:
        h = ax.hist2d(c, np.clip(q, -0.5, 1.5), bins=(60, 80),
                      range=((0, max(0.95, c.max())), (-0.5, 1.5)), cmin=1, cmap="viridis",
                      norm=LogNorm())
        fig.colorbar(h[3], ax=ax, label="coding lines")
        ax.plot(c[wrong], np.clip(q[wrong], -0.5, 1.5), "m.", ms=4,
                label=f"wrongly binarised ({wrong.sum()} of {c.size})")
    ax.axhline(0.5, color="k", lw=0.8, ls="--")
    ax.set(xlabel="line lighting dynamics (fg - bg) / 4096", ylabel="coding ratio",
           title="Noise and uneven light: coding ratio against dynamics")
    ax.legend(fontsize=8, loc="upper right")
    return fig


EXPERIMENT = Experiment(
    name="noise-light", title="Noise and non-uniform illumination (paper Section IV-D)",
    fields=FIELDS, run_trial=run_trial, summarise=summarise, default_trials=3, protocol=3,
    plot=plot)
