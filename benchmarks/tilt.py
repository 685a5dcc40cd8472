"""Benchmark of the 6-DoF pose of tilted targets (issue 13, SPEC section 6).

Random tilted views through a pinhole, rendered exactly (phasepose.model.coverage over
the projected dots) and measured back with the camera given:

* pinhole views: focal length 1500 to 5000 px, tilt 10 to 40 degrees about a random
  axis, any in-plane rotation, both handednesses, 512 x 512 and 640 x 480 images,
  about 10 px per period at the principal point; noise-free, then with a 0.5 px
  Gaussian blur and a read noise of 0.5 % of the dot contrast (12-bit camera);
* telecentric views of the same tilts;
* the stated uncertainties of rvec and tvec against their scatter over noisy frames
  of one tilted pose.

With ``--periodic`` the same views of a plain periodic lattice (SPEC section 7) of the
same period: its pose is relative, so rotations are compared modulo a quarter turn
about the target's normal, (x, y) modulo one period, and tvec with the lattice node
that the measurement's origin is (its error over that node's distance).

    python benchmarks/tilt.py [--poses 200] [--frames 50] [--jobs 2] [--json OUT] [--periodic]
    python benchmarks/tilt.py --track 30     # Detector.track of a tilted stream against measure

Prints a markdown summary (docs/TILT.md holds the figures of a run).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from multiprocessing import Pool

import numpy as np

from phasepose import Detector, Target
from phasepose.camera import Camera, TiltedPose, rotation_from_rvec
from phasepose.experiments.tilt import rotation_error, tilts_for  # shared with the experiment
from phasepose.periodic import PeriodicTarget
from phasepose.simulator import Degradations, render

TARGET = Target(bits=8, period=9.0)
#: The plain lattice of --periodic: the same period, large enough for every view.
GRID = PeriodicTarget(9.0, n_rows=1000, n_cols=1000)
PIXEL = 0.9  # 10 px per period at the principal point
SHAPES = ((512, 512), (480, 640))
#: Read noise (fraction of the dot contrast) of the noisy views, and of the
#: uncertainty test's frames.
NOISE = 0.005
UNCERTAINTY_NOISE = (0.005, 0.02, 0.1)


def random_views(n: int, seed: int, *, focal=(1500.0, 5000.0), tilt=(10.0, 40.0),
                 shapes=SHAPES) -> list[dict]:
    """``n`` random views: focal length (px) and tilt (deg) uniform in their ranges."""
    rng = np.random.default_rng(seed)
    views = []
    for i in range(n):
        angle = math.radians(rng.uniform(*tilt))
        a, b = tilts_for(angle, rng.uniform(0, 2 * math.pi))
        views.append(dict(index=i, focal=float(rng.uniform(*focal)),
                          x=float(rng.uniform(1500.0, 5500.0)),
                          y=float(rng.uniform(1500.0, 5500.0)),
                          theta=float(rng.uniform(-math.pi, math.pi)), a=a, b=b,
                          mirrored=bool(rng.integers(2)), shape=shapes[i % len(shapes)],
                          seed=int(rng.integers(2**31))))
    return views


def _rz(k: int) -> np.ndarray:
    c, s = round(math.cos(k * math.pi / 2)), round(math.sin(k * math.pi / 2))
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def lattice_error(rvec, rot) -> tuple[float, int]:
    """Rotation error modulo a quarter turn about the target's normal (a plain
    lattice's symmetry), and the quarter turns ``k``: ``R_meas ~ R Rz(k pi / 2)``."""
    errs = [rotation_error(rvec, rot @ _rz(k)) for k in range(4)]
    k = int(np.argmin(errs))
    return errs[k], k


def node_error(t_meas, t_true, rot, period: float, keep) -> float:
    """Relative error of a periodic target's tvec: against the lattice node nearest
    to it (``t_true + R (n period)``), over that node's distance."""
    n, *_ = np.linalg.lstsq(rot[keep][:, :2], (t_meas - t_true)[keep], rcond=None)
    node = t_true + rot[:, :2] @ (np.rint(n / period) * period)
    return float(np.linalg.norm((t_meas - node)[keep]) / np.linalg.norm(node[keep]))


def measure_view(job) -> dict:
    view, telecentric, noise = job[:3]
    periodic = len(job) > 3 and job[3]
    target = GRID if periodic else TARGET
    cam = Camera(math.inf if telecentric else view["focal"])
    pose = TiltedPose(view["x"], view["y"], view["theta"], PIXEL, view["a"], view["b"],
                      view["mirrored"])
    image = render(target, pose, view["shape"], degraded(noise) if noise else None,
                   seed=view["seed"], camera=cam)
    options = dict(polarity="bright") if periodic else {}
    t0 = time.perf_counter()
    m = Detector(target, mirrored=view["mirrored"], camera=cam, **options).measure(image)
    out = dict(index=view["index"], shape=list(view["shape"]), focal=view["focal"],
               tilt=pose.tilt, valid=m.valid, reason=m.reason,
               seconds=time.perf_counter() - t0)
    if not m.valid:
        return out
    rot = pose.rotation
    t_true = pose.translation(cam)
    keep = np.isfinite(t_true)
    if periodic:
        (err, k), (err_alt, k_alt) = lattice_error(m.rvec, rot), lattice_error(m.rvec_alt, rot)
        right_alt = err_alt < err
        t_meas = np.array(m.tvec_alt if right_alt else m.tvec)
        t_rel = node_error(t_meas, t_true, rot, target.period, keep)
        # (x, y) in the measurement's axes: the truth turned by the quarter turns.
        truth = _rz(k_alt if right_alt else k)[:2, :2].T @ [pose.x, pose.y]
        xy = max(abs(math.remainder(m.x - truth[0], target.period)),
                 abs(math.remainder(m.y - truth[1], target.period)))
    else:
        err = rotation_error(m.rvec, rot)
        err_alt = rotation_error(m.rvec_alt, rot)
        right_alt = err_alt < err
        t_meas = np.array(m.tvec_alt if right_alt else m.tvec)
        t_rel = float(np.linalg.norm((t_meas - t_true)[keep]) / np.linalg.norm(t_true[keep]))
        xy = max(abs(m.x - pose.x), abs(m.y - pose.y))
    out.update(ambiguous=m.ambiguous, rot_err=err, rot_err_alt=err_alt,
               rot_err_best=min(err, err_alt), t_rel=t_rel,
               xy_err_periods=xy / target.period,
               tilt_err=m.tilt - pose.tilt, z=m.diagnostics.get("perspective_z"))
    return out


def uncertainty_frames(frames: int, seed: int) -> list[dict]:
    a, b = tilts_for(math.radians(25.0), 0.7)
    base = dict(focal=2500.0, x=3210.0, y=2875.0, theta=0.4, a=a, b=b, mirrored=False,
                shape=(512, 512))
    return [dict(base, index=i, seed=seed + i) for i in range(frames)]


def degraded(noise: float) -> Degradations:
    """The 0.5 px blur and a read noise of ``noise`` times the dot contrast (12 bits)."""
    return Degradations(blur_sigma=0.5, black=200.0, white=3800.0, bit_depth=12,
                        read_noise=noise * 3600.0)


def measure_frame(job) -> dict:
    view, noise = job[:2]
    periodic = len(job) > 2 and job[2]
    target = GRID if periodic else TARGET
    cam = Camera(view["focal"])
    pose = TiltedPose(view["x"], view["y"], view["theta"], PIXEL, view["a"], view["b"])
    image = render(target, pose, view["shape"], degraded(noise), seed=view["seed"], camera=cam)
    options = dict(polarity="bright") if periodic else {}
    m = Detector(target, camera=cam, **options).measure(image)
    if not m.valid:
        return dict(valid=False, reason=m.reason)
    err = lattice_error(m.rvec, pose.rotation)[0] if periodic \
        else rotation_error(m.rvec, pose.rotation)
    return dict(valid=True, rvec=list(m.rvec), tvec=list(m.tvec), u_rvec=list(m.u_rvec),
                u_tvec=list(m.u_tvec), ambiguous=m.ambiguous, rot_err=err)


def uncertainty_summary(frames: list[dict], noise: float) -> dict:
    """Stated uncertainties (RMS over the frames) against the scatter, per component."""
    ok = [f for f in frames if f["valid"]]
    unc = dict(noise=noise, frames=len(frames), valid=len(ok))
    if len(ok) >= 2:
        for key in ("rvec", "tvec"):
            scatter = np.std([f[key] for f in ok], axis=0, ddof=1)
            stated = np.sqrt(np.mean(np.square([f["u_" + key] for f in ok]), axis=0))
            unc[key + "_scatter"] = scatter.tolist()
            unc[key + "_stated"] = stated.tolist()
            unc[key + "_ratio"] = (stated / scatter).tolist()
        unc["ambiguous"] = sum(f["ambiguous"] for f in ok)
        unc["max_rot_err"] = max(f["rot_err"] for f in ok)
    return unc


def track_stream(job) -> dict:
    """A slow tilted sequence tracked (Detector.track) and measured in full, frame by frame."""
    frames, telecentric, seed = job
    a, b = tilts_for(math.radians(25.0), 0.7)
    cam = Camera(math.inf if telecentric else 2500.0)
    det = Detector(TARGET, camera=cam)
    prev, rows = None, []
    for k in range(frames):
        # 0.05 period, 0.5 mrad of rotation and of tilt a frame.
        pose = TiltedPose(3210.0 + 0.45 * k, 2875.0 - 0.2 * k, 0.4 + 5e-4 * k, PIXEL,
                          a + 5e-4 * k, b - 3e-4 * k)
        image = render(TARGET, pose, (512, 512), degraded(NOISE), seed=seed + k, camera=cam)
        t0 = time.process_time()
        m = det.track(image, prev)
        t1 = time.process_time()
        full = det.measure(image)
        t2 = time.process_time()
        row = dict(tracked=m.tracked, valid=m.valid and full.valid, track_s=t1 - t0,
                   full_s=t2 - t1)
        if row["valid"]:
            keep = np.isfinite(full.tvec)
            row.update(dxy=max(abs(m.x - full.x), abs(m.y - full.y)),
                       dxy_u=max(abs(m.x - full.x) / full.uncertainty.x,
                                 abs(m.y - full.y) / full.uncertainty.y),
                       drot=rotation_error(m.rvec, rotation_from_rvec(full.rvec)),
                       dt_rel=float(np.linalg.norm(np.subtract(m.tvec, full.tvec)[keep])
                                    / np.linalg.norm(np.array(full.tvec)[keep])),
                       err_xy=max(abs(m.x - pose.x), abs(m.y - pose.y)))
        rows.append(row)
        prev = m
    tracked = [r for r in rows if r["tracked"] and r["valid"]]
    out = dict(name="telecentric" if telecentric else "pinhole f = 2500 px", frames=frames,
               valid=sum(r["valid"] for r in rows), tracked=len(tracked),
               median_full_s=float(np.median([r["full_s"] for r in rows])),
               median_track_s=float(np.median([r["track_s"] for r in tracked]))
               if tracked else math.nan)
    for key in ("dxy", "dxy_u", "drot", "dt_rel", "err_xy"):
        out["max_" + key] = max((r[key] for r in tracked), default=math.nan)
    return out


def summarise(name: str, rows: list[dict], *, telecentric: bool = False) -> dict:
    valid = [r for r in rows if r["valid"]]
    s = dict(name=name, views=len(rows), valid=len(valid))
    if not valid:
        return s
    amb = [r for r in valid if r["ambiguous"]]
    unamb = [r for r in valid if not r["ambiguous"]]
    s.update(ambiguous=len(amb),
             # Wrong: the other solution is the right one, and this one is off.
             wrong_unambiguous=sum(1 for r in unamb if r["rot_err"] > r["rot_err_alt"]
                                   and r["rot_err"] > 1e-2),
             max_rot_err=max(r["rot_err_best"] for r in valid),
             max_rot_err_unambiguous=max((r["rot_err"] for r in unamb), default=None),
             max_xy_err_periods=max(r["xy_err_periods"] for r in valid),
             max_tilt_err=max(abs(r["tilt_err"]) for r in valid),
             median_seconds=float(np.median([r["seconds"] for r in rows])))
    if not telecentric:
        s["max_t_rel"] = max(r["t_rel"] for r in valid)
    s["failures"] = [dict(index=r["index"], reason=r["reason"]) for r in rows if not r["valid"]]
    return s


def plot(results: dict, path: str) -> None:
    """Rotation error and the perspective's z against the tilt, per condition."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(10, 4))
    for (name, rows), marker in zip(results.items(), "o^s", strict=False):
        ok = [r for r in rows if r["valid"]]
        deg = [math.degrees(r["tilt"]) for r in ok]
        ax1.semilogy(deg, [max(r["rot_err_best"], 1e-7) for r in ok], marker, ms=3, label=name,
                     alpha=0.7)
        if not name.startswith("telecentric"):
            ax2.semilogy(deg, [max(abs(r["z"]), 1e-2) for r in ok], marker, ms=3, label=name,
                         alpha=0.7)
    ax1.axhline(1e-3, color="k", lw=0.8, ls="--")
    ax1.set(xlabel="tilt (deg)", ylabel="rotation error (rad)",
            title="rotation error (the right solution)")
    ax2.axhline(5.0, color="k", lw=0.8, ls="--")
    ax2.set(xlabel="tilt (deg)", ylabel="|z| (standard deviations)",
            title="perspective's evidence for the tilt's sign")
    ax1.legend(fontsize=7)
    ax2.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--poses", type=int, default=200, help="random pinhole views (default 200)")
    p.add_argument("--frames", type=int, default=50, help="noisy frames of the uncertainty test")
    p.add_argument("--jobs", type=int, default=2, help="worker processes (default 2)")
    p.add_argument("--seed", type=int, default=13)
    p.add_argument("--json", help="write every row and the summaries here")
    p.add_argument("--plot", help="draw the errors against the tilt here (PNG)")
    p.add_argument("--weak", type=int, default=0, metavar="N",
                   help="also N views of weak perspective, where the tilt's sign is in doubt")
    p.add_argument("--track", type=int, default=0, metavar="N",
                   help="only: a slow tilted sequence of N frames tracked and measured in full")
    p.add_argument("--periodic", action="store_true",
                   help="a plain periodic lattice (SPEC section 7) instead of the coded target")
    args = p.parse_args(argv)
    per = args.periodic
    if args.track:
        return track_main(args)
    if args.poses < 1 or args.frames < 2 or args.jobs < 1:
        p.error("--poses >= 1, --frames >= 2 and --jobs >= 1 are needed")
    views = random_views(args.poses, args.seed)
    results, summaries = {}, []
    with Pool(args.jobs) as pool:
        for name, tele, noise in (("pinhole, noise-free", False, 0.0),
                                  ("pinhole, 0.5 % noise and 0.5 px blur", False, NOISE),
                                  ("telecentric, noise-free", True, 0.0)):
            rows = pool.map(measure_view, [(v, tele, noise, per) for v in views], chunksize=4)
            results[name] = rows
            summaries.append(summarise(name, rows, telecentric=tele))
            print(json.dumps(summaries[-1]), file=sys.stderr)
        weak = []
        if args.weak:
            # Weak perspectives: where the ambiguity must be flagged, never decided wrong.
            wviews = random_views(args.weak, args.seed + 2000, focal=(20000.0, 200000.0),
                                  tilt=(3.0, 15.0), shapes=((320, 320),))
            weak = pool.map(measure_view, [(v, False, 0.1, per) for v in wviews], chunksize=4)
            results["weak perspective, 10 % noise"] = weak
            summaries.append(summarise("weak perspective (f 20 000 to 200 000 px, tilt 3 to "
                                       "15 deg, 320 x 320), 10 % noise", weak))
        uncs = []
        for noise in UNCERTAINTY_NOISE:
            jobs = [(v, noise, per) for v in uncertainty_frames(args.frames, args.seed + 1000)]
            uncs.append(uncertainty_summary(pool.map(measure_frame, jobs), noise))
    print("| views | valid | ambiguous | wrong unambiguous | max rotation error (rad) | "
          "max translation error (of distance) | max (x, y) error (period) | "
          "max tilt error (rad) | median time (s) |")
    print("|---|---|---|---|---|---|---|---|---|")
    for s in summaries:
        t_rel = s.get("max_t_rel")
        print(f"| {s['name']}: {s['views']} | {s['valid']} | {s.get('ambiguous', '-')} | "
              f"{s.get('wrong_unambiguous', '-')} | {s.get('max_rot_err', math.nan):.2e} | "
              + ("-" if t_rel is None else f"{100 * t_rel:.4f} %")
              + f" | {s.get('max_xy_err_periods', math.nan):.2e} | "
              f"{s.get('max_tilt_err', math.nan):.2e} | {s.get('median_seconds', math.nan):.2f} |")
    print()
    print("| read noise (of contrast) | valid frames | rvec: stated / scatter | "
          "tvec: stated / scatter | rvec scatter (rad) | tvec scatter (unit) |")
    print("|---|---|---|---|---|---|")
    for unc in uncs:
        if "rvec_ratio" not in unc:
            continue
        print(f"| {100 * unc['noise']:g} % | {unc['valid']} of {unc['frames']} | "
              + ", ".join(f"{r:.2f}" for r in unc["rvec_ratio"]) + " | "
              + ", ".join(f"{r:.2f}" for r in unc["tvec_ratio"]) + " | "
              + ", ".join(f"{v:.1e}" for v in unc["rvec_scatter"]) + " | "
              + ", ".join(f"{v:.1e}" for v in unc["tvec_scatter"]) + " |")
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(dict(summaries=summaries, uncertainty=uncs, rows=results), fh, indent=1)
    if weak:
        print()
        print("Weak perspective: |z| against the right solution (views right / views):")
        print()
        print("| abs(z) | views | right |")
        print("|---|---|---|")
        ok = [r for r in weak if r["valid"]]
        for lo, hi in ((0, 1), (1, 2), (2, 3), (3, 5), (5, 8), (8, math.inf)):
            sel = [r for r in ok if lo <= abs(r["z"]) < hi]
            right = sum(r["rot_err"] < r["rot_err_alt"] for r in sel)
            print(f"| {lo} to {hi} | {len(sel)} | {right} |")
    if args.plot:
        plot({k: v for k, v in results.items() if not k.startswith("weak")}, args.plot)
    failed = any(s["valid"] < s["views"] for s in summaries)
    return 1 if failed else 0


def track_main(args) -> int:
    """``--track N``: tracked against full measurements, pinhole and telecentric."""
    with Pool(min(args.jobs, 2)) as pool:
        streams = pool.map(track_stream, [(args.track, tele, args.seed + 3000)
                                          for tele in (False, True)])
    print("| stream | frames valid | tracked | max (x, y) difference (unit) | "
          "same, of u(x, y) | max rotation difference (rad) | max tvec difference "
          "(of distance) | max (x, y) error (unit) | median CPU time full / tracked (s) |")
    print("|---|---|---|---|---|---|---|---|---|")
    for s in streams:
        print(f"| {s['name']} | {s['valid']} of {s['frames']} | {s['tracked']} | "
              f"{s['max_dxy']:.1e} | {s['max_dxy_u']:.2f} | {s['max_drot']:.1e} | "
              f"{s['max_dt_rel']:.1e} | {s['max_err_xy']:.1e} | "
              f"{s['median_full_s']:.3f} / {s['median_track_s']:.3f} |")
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(dict(track=streams), fh, indent=1)
    return 0 if all(s["tracked"] == s["frames"] - 1 for s in streams) else 1


if __name__ == "__main__":
    sys.exit(main())
