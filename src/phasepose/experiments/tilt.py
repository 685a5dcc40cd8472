"""Tilt (issue 13, SPEC section 6): success and errors of the 6-DoF pose against the tilt.

Protocol: a random pose over the whole target (any in-plane angle, either
side, a random direction of tilt), seen at every tilt of :data:`TILTS_DEG`
through each lens of :data:`FOCALS_PX` (pinholes of 1500, 3000 and 5000
pixels and a telecentric lens), with the scene's pixel size at the principal
point, the nominal camera (12 bits, shot and read noise) and a 0.5 px
Gaussian blur, and measured with the camera given.  Success is a valid
measurement whose absolute position is within a quarter period and whose
rotation is right: the reported one when it is unambiguous, one of the two
when ``ambiguous`` (as it always is telecentric).  A valid measurement with a
wrong position, or an unambiguous one with the wrong rotation (the tilt's
mirror image), is a wrong valid result and a critical finding.

The errors are those of the right solution: the rotation angle of
``R_measured R_true^T`` (rad), the translation's error over the distance
(pinholes), the tilt's error (rad) and the position's error at the principal
point (pixels).  The views and the error measures are those of
``benchmarks/tilt.py``, which imports them from here.
"""

from __future__ import annotations

import math

import numpy as np

from ..camera import Camera, TiltedPose, rotation_from_rvec
from ..detector import Detector
from ..simulator import render
from .common import TARGET, all_right_up_to, camera, pixel_size, rate, reason_kind, scene, trial_rng
from .runner import Experiment, Summary

__all__ = ["EXPERIMENT", "TILTS_DEG", "FOCALS_PX", "tilts_for", "rotation_error", "run_trial",
           "summarise", "curve"]

#: Tilts of the sweep, degrees.
TILTS_DEG = (0.0, 10.0, 20.0, 30.0, 40.0, 50.0, 60.0)
#: Focal lengths, pixels (inf: telecentric).
FOCALS_PX = (1500.0, 3000.0, 5000.0, math.inf)
#: Blur of every view (pixels, Gaussian sigma).
BLUR_PX = 0.5
#: A rotation further than this from the truth (rad) is wrong: the mirror
#: solution of a tilt t is 2 t away.
WRONG_ROTATION = 1e-2

FIELDS = ("tilt_deg", "focal_px", "azimuth", "tilt_x", "tilt_y", "x_true", "y_true",
          "theta_true", "pixel_size_true", "mirrored", "render_seed", "valid", "right",
          "wrong_valid", "ambiguous", "rotation_right", "rot_err", "rot_err_alt",
          "rot_err_right", "t_rel", "tilt_err", "error_x_px", "error_y_px", "z", "reason")


def tilts_for(tilt: float, azimuth: float) -> tuple[float, float]:
    """``(A, B)`` of ``Rx(A) Ry(B)`` whose normal is tilted by ``tilt`` (rad) towards
    ``azimuth`` (rad)."""
    b = math.asin(math.sin(tilt) * math.cos(azimuth))
    a = math.acos(min(1.0, math.cos(tilt) / math.cos(b))) * (1 if math.sin(azimuth) >= 0 else -1)
    return a, b


def rotation_error(rvec, rot) -> float:
    """Angle (rad) of the rotation between ``rvec`` (Rodrigues, rad) and the matrix ``rot``."""
    rel = rotation_from_rvec(rvec) @ np.asarray(rot).T
    return math.acos(max(-1.0, min(1.0, (float(np.trace(rel)) - 1) / 2)))


def _lens(focal: float) -> str:
    return "telecentric" if math.isinf(focal) else f"f = {focal:.0f} px"


def _view(rng, size: int, scene_name) -> dict:
    """The random part of a trial's views: a place, an angle, a side, a direction of tilt."""
    s = pixel_size(size, TARGET, scene_name)
    # A view tilted by 60 degrees reaches twice as far on the target, more at the
    # far side of a short focal length: a wide margin keeps it on the target.
    margin = 4 * math.hypot(size, size) * s + 2 * TARGET.period
    x, y = rng.uniform(margin, TARGET.size - margin, 2)
    return dict(x=float(x), y=float(y), theta=float(rng.uniform(-math.pi, math.pi)),
                mirrored=bool(rng.integers(2)), azimuth=float(rng.uniform(0, 2 * math.pi)),
                s=s)


def run_trial(spec) -> list[dict]:
    cfg = spec.config
    rng = trial_rng(cfg.seed, spec.index)
    view = _view(rng, cfg.size, cfg.scene)
    deg = camera(blur_sigma=BLUR_PX)
    rows = []
    for focal in FOCALS_PX:
        cam = Camera(focal)
        detector = Detector(TARGET, mirrored=view["mirrored"], camera=cam)
        for tilt_deg in TILTS_DEG:
            a, b = tilts_for(math.radians(tilt_deg), view["azimuth"])
            pose = TiltedPose(view["x"], view["y"], view["theta"], view["s"], a, b,
                              view["mirrored"])
            seed = int(rng.integers(2**32))
            image = render(TARGET, pose, (cfg.size, cfg.size), deg, seed=seed, camera=cam)
            m = detector.measure(image)
            rows.append({"tilt_deg": tilt_deg, "focal_px": focal, "azimuth": view["azimuth"],
                         "tilt_x": a, "tilt_y": b, "x_true": pose.x, "y_true": pose.y,
                         "theta_true": pose.theta, "pixel_size_true": pose.pixel_size,
                         "mirrored": pose.mirrored, "render_seed": seed,
                         **_errors(m, pose, cam)})
    return rows


def _errors(m, pose: TiltedPose, cam: Camera) -> dict:
    """The measurement's columns: validity, rightness and the errors of the right solution."""
    out = dict.fromkeys(("ambiguous", "rotation_right", "rot_err", "rot_err_alt",
                         "rot_err_right", "t_rel", "tilt_err", "error_x_px", "error_y_px",
                         "z"), math.nan)
    out.update(valid=bool(m.valid), right=False, wrong_valid=False, reason=m.reason or "")
    if not m.valid:
        out.update(ambiguous=False, rotation_right=False)
        return out
    rot = pose.rotation
    err, err_alt = rotation_error(m.rvec, rot), rotation_error(m.rvec_alt, rot)
    alt = bool(m.ambiguous) and err_alt < err  # the other solution is the right one
    rot_right = (err_alt if alt else err) < WRONG_ROTATION
    ex, ey = (m.x - pose.x) / pose.pixel_size, (m.y - pose.y) / pose.pixel_size
    place = abs(m.x - pose.x) < TARGET.period / 4 and abs(m.y - pose.y) < TARGET.period / 4
    t_true = pose.translation(cam)
    t_meas = np.array(m.tvec_alt if alt else m.tvec, dtype=float)
    keep = np.isfinite(t_true)
    out.update(ambiguous=bool(m.ambiguous), rotation_right=bool(rot_right), rot_err=err,
               rot_err_alt=err_alt, rot_err_right=min(err, err_alt) if m.ambiguous else err,
               t_rel=(float(np.linalg.norm((t_meas - t_true)[keep]) / np.linalg.norm(t_true))
                      if not cam.telecentric else math.nan),
               tilt_err=float(m.tilt) - pose.tilt, error_x_px=ex, error_y_px=ey,
               z=m.diagnostics.get("perspective_z", math.nan),
               right=bool(place and rot_right), wrong_valid=not (place and rot_right))
    return out


def _finite(values) -> list[float]:
    return [float(v) for v in values if isinstance(v, (int, float)) and math.isfinite(v)]


def curve(rows, focal: float) -> list[dict]:
    """Per tilt, for one lens: success, validity, ambiguity, wrong valid results and the
    errors (median and largest) of the right solutions."""
    out = []
    for t in TILTS_DEG:
        sel = [r for r in rows if r["tilt_deg"] == t and r["focal_px"] == focal]
        if not sel:
            continue
        ok = [r for r in sel if r["right"]]
        row = {"tilt": t, "views": len(sel), "success": rate(r["right"] for r in sel),
               "valid": rate(r["valid"] for r in sel),
               "ambiguous": sum(bool(r["ambiguous"]) for r in sel if r["valid"]),
               "wrong_valid": sum(bool(r["wrong_valid"]) for r in sel)}
        for key, col in (("rot", "rot_err_right"), ("t_rel", "t_rel"),
                         ("tilt", "tilt_err"), ("xy_px", None)):
            vals = (_finite(max(abs(r["error_x_px"]), abs(r["error_y_px"])) for r in ok)
                    if col is None else _finite(abs(r[col]) for r in ok))
            row[key + "_median"] = float(np.median(vals)) if vals else math.nan
            row[key + "_max"] = max(vals) if vals else math.nan
        out.append(row)
    return out


def summarise(rows, config, trials) -> Summary:
    fig = {"trials": trials, "wrong_valid": sum(bool(r["wrong_valid"]) for r in rows),
           "lenses": {}}
    lines = [f"{trials} trials (each: one random pose and direction of tilt, every tilt, every "
             f"lens), {config.size} x {config.size} px, {scene(config.scene).caption(config.size)}"
             " at the principal point, the nominal camera (12 bits, shot and read noise) and a "
             f"{BLUR_PX} px Gaussian blur, measured with the camera given.", "",
             "Every image right (valid, position within a quarter period, rotation right) up "
             "to the tilt of:", "",
             "| lens | every image right up to (deg) | wrong valid |", "|---|---|---|"]
    tables = {}
    for focal in FOCALS_PX:
        table = curve(rows, focal)
        tables[focal] = table
        up_to = all_right_up_to(table, "tilt")
        fig["lenses"][_lens(focal)] = {"curve": table, "all_right_up_to": up_to}
        lines.append(f"| {_lens(focal)} | {up_to:g} | "
                     f"{sum(lv['wrong_valid'] for lv in table)} |")
    lines += ["", "Per lens and tilt: success, views reported `ambiguous` (of the valid "
              "ones), and the errors of the right solutions, median / largest: rotation "
              "(rad), translation (of the distance, pinholes), position at the principal "
              "point (px).", "",
              "| lens | tilt (deg) | success | valid | ambiguous | rotation error (rad) | "
              "translation error | (x, y) error (px) |", "|---|---|---|---|---|---|---|---|"]
    for focal, table in tables.items():
        for lv in table:
            t_rel = ("-" if math.isinf(focal) or not math.isfinite(lv["t_rel_max"]) else
                     f"{100 * lv['t_rel_median']:.3f} % / {100 * lv['t_rel_max']:.3f} %")
            lines.append(f"| {_lens(focal)} | {lv['tilt']:g} | {lv['success']:.0%} | "
                         f"{lv['valid']:.0%} | {lv['ambiguous']} | {lv['rot_median']:.1e} / "
                         f"{lv['rot_max']:.1e} | {t_rel} | {lv['xy_px_median']:.1e} / "
                         f"{lv['xy_px_max']:.1e} |")
    failed = [r for r in rows if not r["valid"]]
    if failed:
        kinds: dict[str, int] = {}
        for r in failed:
            k = reason_kind(r["reason"])
            kinds[k] = kinds.get(k, 0) + 1
        lines += ["", "Why the views that failed were not valid:", ""]
        lines += [f"- {n} x {k}" for k, n in sorted(kinds.items(), key=lambda kv: -kv[1])]
    critical = [f"trial {r['trial']} {_lens(r['focal_px'])} tilt {r['tilt_deg']:g} deg, "
                f"render seed {r['render_seed']}, pose x={r['x_true']!r} y={r['y_true']!r} "
                f"theta={r['theta_true']!r} tilt_x={r['tilt_x']!r} tilt_y={r['tilt_y']!r} "
                f"mirrored={r['mirrored']}: position error {r['error_x_px']:.1f}, "
                f"{r['error_y_px']:.1f} px, rotation error {r['rot_err']:.3g} rad"
                f"{' (ambiguous)' if r['ambiguous'] else ''}"
                for r in rows if r["wrong_valid"]]
    if critical:
        lines += ["", "**Wrong valid results (critical):**", ""] + [f"- {c}" for c in critical]
    return Summary(fig, "\n".join(lines), critical)


# -- the experiment's figure, registered with it below -----------------------------
def plot(rows, config):
    """Success and rotation error against the tilt, one line per lens."""
    from .plotting import pyplot

    plt = pyplot()
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(11, 4.0))
    for focal, style in zip(FOCALS_PX, ("o-", "s-", "^-", "d--"), strict=True):
        t = curve(rows, focal)
        if not t:
            continue
        tilts = [lv["tilt"] for lv in t]
        line, = ax1.plot(tilts, [lv["success"] * 100 for lv in t], style, ms=4,
                         label=_lens(focal))
        w = [lv["tilt"] for lv in t if lv["wrong_valid"]]
        if w:
            ax1.plot(w, [0] * len(w), "rx", ms=9)
        ok = [lv for lv in t if math.isfinite(lv["rot_max"])]
        ax2.semilogy([lv["tilt"] for lv in ok], [max(lv["rot_median"], 1e-8) for lv in ok],
                     style, ms=4, color=line.get_color(), label=f"{_lens(focal)}: median")
        ax2.semilogy([lv["tilt"] for lv in ok], [max(lv["rot_max"], 1e-8) for lv in ok], ":",
                     color=line.get_color(), lw=1)
    ax1.set(xlabel="tilt (deg)", ylabel="success (%)", ylim=(-3, 103),
            title=f"Tilt: {len({r['trial'] for r in rows})} trials, {config.size} px")
    ax2.set(xlabel="tilt (deg)", ylabel="rotation error (rad)",
            title="rotation error of the right solution (dotted: largest)")
    for ax in (ax1, ax2):
        ax.grid(alpha=0.3, which="both")
        ax.legend(fontsize=8)
    return fig


EXPERIMENT = Experiment(
    name="tilt", title="Tilt: the 6-DoF pose against the tilt (issue 13)", fields=FIELDS,
    run_trial=run_trial, summarise=summarise, default_trials=10, protocol=1, plot=plot)
