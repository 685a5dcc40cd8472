"""The ``phasepose`` command line (SPEC section 4).

Exit status: 0 when every image gave a valid measurement (or the command
succeeded), 1 when some image did not, 2 for bad usage or unreadable input,
always with a one-line message on standard error and no traceback.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

__all__ = ["main"]


class UsageError(Exception):
    """Bad usage or unreadable input: exit status 2."""


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, exit 2, as SPEC section 4 asks
        raise UsageError(f"{self.prog}: {message}")


# -- target options --------------------------------------------------------
def _add_target_options(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("target (a descriptor, or depth and period)")
    g.add_argument("--target", metavar="FILE.json", help="target descriptor")
    g.add_argument("--bits", type=int, help="code depth, 4 to 20")
    g.add_argument("--period", type=float, help="lattice period, in --unit")
    g.add_argument("--unit", default="µm", help="length unit: nm, µm (um), mm, m (default µm)")


def _target(args):
    from .target import Target

    if args.target:
        if args.bits is not None or args.period is not None:
            raise UsageError("give either --target or --bits and --period, not both")
        return Target.load(args.target)
    if args.bits is None or args.period is None:
        raise UsageError("a target is needed: --target FILE.json, or --bits N --period P")
    return Target(bits=args.bits, period=args.period, unit=args.unit)


def _size(text: str) -> tuple[int, int]:
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise UsageError(f"--size must be WxH in pixels, e.g. 1024x768, got {text!r}") from None
    if w <= 0 or h <= 0:
        raise UsageError(f"image size must be positive, got {text!r}")
    return w, h


# -- degradations ------------------------------------------------------------
_DEGRADATION_OPTIONS = (
    ("blur_sigma", float, "Gaussian point-spread function sigma, pixels"),
    ("blur_radius", float, "disc point-spread function radius, pixels"),
    ("dust", int, "number of dust specks on the target"),
    ("illumination", float, "non-uniform illumination amplitude, 0 to 1"),
    ("occlusion", float, "fraction of the image covered by black discs, 0 to 1"),
    ("black", float, "grey level of the background"),
    ("white", float, "grey level of the dots"),
    ("bit_depth", int, "bit depth of the camera: 8, 10, 12 or 16"),
    ("full_well", float, "shot noise: electrons at the white level"),
    ("read_noise", float, "read noise, grey levels (standard deviation)"),
)


def _add_degradation_options(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("degradations (none by default)")
    for name, typ, help_ in _DEGRADATION_OPTIONS:
        g.add_argument("--" + name.replace("_", "-"), type=typ, help=help_)
    g.add_argument("--seed", type=int, default=None, help="seed of the random degradations")


def _degradations(args):
    from .simulator import Degradations

    kw = {}
    for name, _, _ in _DEGRADATION_OPTIONS:
        v = getattr(args, name)
        if v is not None:
            kw[name] = v
    if "full_well" in kw:
        kw["shot_noise"] = kw.pop("full_well")
    return Degradations(**kw) if kw else None


# -- commands ------------------------------------------------------------------
def _cmd_generate(args) -> int:
    from .exports import export

    target = _target(args)
    export(target, args.output, region=args.region)
    print(f"wrote {args.output}")
    return 0


def _cmd_render(args) -> int:
    import numpy as np

    from .pose import Pose
    from .io import write_image
    from .simulator import render
    from .target import atomic_write

    target = _target(args)
    w, h = _size(args.size)
    pose = Pose(args.x, args.y, args.theta, args.pixel_size, args.mirrored)
    out = Path(args.output)
    if out.suffix.lower() not in (".png", ".tif", ".tiff"):
        raise UsageError(f"render writes .png, .tif or .tiff, not {out.name!r}")
    deg = _degradations(args)
    image = render(target, pose, (h, w), deg, seed=args.seed)
    if image.dtype.kind == "f":
        depth = 16
        image = np.rint(np.clip(image, 0, 1) * 65535).astype(np.uint16)
    else:
        depth = 8 if image.dtype == np.uint8 else 16
    write_image(out, image, bit_depth=depth)
    sidecar = out.with_suffix(".json")
    truth = {"file": out.name, "target": target.to_descriptor(), **pose.to_dict(),
             "unit": target.unit, "size": [w, h], "seed": args.seed,
             "degradations": None if deg is None else _jsonable(deg)}
    atomic_write(sidecar, json.dumps(truth, indent=2, ensure_ascii=False) + "\n")
    print(f"wrote {out} and {sidecar}")
    return 0


def _jsonable(obj):
    from dataclasses import asdict

    return {k: (list(v) if isinstance(v, tuple) else v) for k, v in asdict(obj).items()}


def _cmd_measure(args) -> int:
    """Measure files, folders, globs, TIFF stacks and videos (see campaign.py).

    With ``--csv`` / ``--parquet`` the table is resumable: rerunning the same
    command measures only the frames it does not hold yet.
    """
    import signal

    from . import campaign

    target = _target(args)
    if args.json and args.parquet:
        raise UsageError("give --json, or a table (--csv, --parquet), not both")
    if args.jobs is not None and args.jobs < 1:
        raise UsageError(f"--jobs must be at least 1, got {args.jobs}")
    settings = campaign.DetectorSettings.from_target(target, mirrored=args.mirrored,
                                                     polarity=args.polarity,
                                                     profile=args.profile)
    paths = campaign.expand_inputs(args.images)  # ValueError: exit 2
    tables = []
    try:
        for name in (args.csv, args.parquet):
            if name:
                tables.append(campaign.open_table(name, overwrite=args.overwrite))
    except campaign.TableError:
        for t in tables:
            t.close()
        raise
    progress = campaign.Progress(sys.stderr)
    if (args.json or not tables) and sys.stdout.isatty():
        progress.enabled = False  # rows are printed on this terminal already

    def on_row(row):
        reason = row["reason"] or ""
        if reason.startswith(campaign.UNREADABLE + ":"):
            # Not a measurement: say why on stderr, carry on with the other frames.
            progress.clear()
            print(f"phasepose: {reason[len(campaign.UNREADABLE) + 1:].strip()}",
                  file=sys.stderr)
        elif args.json:
            print(json.dumps(row, ensure_ascii=False))
        elif not tables:
            print(_human(row))

    def on_term(signum, frame):
        raise KeyboardInterrupt

    try:
        old_term = signal.signal(signal.SIGTERM, on_term)
    except ValueError:  # not the main thread
        old_term = None
    try:
        summary = campaign.run_campaign(paths, settings, tables=tables, jobs=args.jobs,
                                        dask=args.dask, track=args.track, on_row=on_row,
                                        progress=progress)
    except KeyboardInterrupt:
        progress.clear()
        where = "; ".join(f"{t.rows_written} rows are in {t.path}" for t in tables)
        print("phasepose: interrupted" + (f"; {where}: rerun the same command to continue"
                                          if where else ""), file=sys.stderr)
        return 130
    finally:
        if old_term is not None:
            signal.signal(signal.SIGTERM, old_term)
    progress.close(summary)
    return summary.exit_status


def _human(row: dict) -> str:
    name = row["file"] if row["frame"] == 0 and not _is_stack(row["file"]) \
        else f"{row['file']}[{row['frame']}]"
    if row["valid"]:
        return (f"{name}: x = {row['x']:.4f} {row['unit']}, y = {row['y']:.4f} {row['unit']}, "
                f"theta = {row['theta']:.6f} rad, pixel size = {row['pixel_size']:.6f} "
                f"{row['unit']}/px (u(x) = {row['u_x']:.2g}, u(y) = {row['u_y']:.2g} "
                f"{row['unit']})" + (", tracked" if row["tracked"] else ""))
    return f"{name}: not valid: {row['reason']}"


def _is_stack(name: str) -> bool:
    from .io import VIDEO_SUFFIXES

    return Path(name).suffix.lower() in VIDEO_SUFFIXES


def _cmd_plot(args) -> int:
    """Draw a campaign table (see plots.campaign_figure)."""
    import fnmatch

    from .plots import campaign_figure, save_figure
    from .tables import read_table

    rows = read_table(args.table)
    if args.file:
        rows = [r for r in rows if fnmatch.fnmatchcase(r["file"], args.file)
                or fnmatch.fnmatchcase(Path(r["file"]).name, args.file)]
        if not rows:
            raise UsageError(f"no row of {args.table} comes from a file matching {args.file!r}")
    out = Path(args.output) if args.output else Path(args.table).with_suffix(".png")
    static = {"static": True, "moving": False}.get(args.kind)
    fig = campaign_figure(rows, static=static, frame_interval=args.frame_interval,
                          title=args.title or Path(args.table).name)
    save_figure(fig, out)
    print(f"wrote {out}")
    return 0


def _cmd_inspect(args) -> int:
    """Draw how one frame is measured, step by step (see plots.inspection_figure)."""
    from .detector import Detector
    from .explain import explain
    from .io import VIDEO_SUFFIXES, ImageReadError, open_sequence, read_image
    from .plots import inspection_figure, save_figure

    target = _target(args)
    path = Path(args.image)
    stack = path.suffix.lower() in VIDEO_SUFFIXES or path.suffix.lower() in (".tif", ".tiff")
    if args.frame < 0:
        raise UsageError(f"--frame must be 0 or more, got {args.frame}")
    if stack:
        image = None
        with open_sequence(path) as seq:
            for index, _, img in seq.frames(args.frame):
                if index == args.frame:
                    image = img
                    break
        if image is None:
            raise UsageError(f"{path} has no frame {args.frame}")
        if isinstance(image, ImageReadError):
            raise image
    elif args.frame:
        raise UsageError(f"{path} is a single image: it has no frame {args.frame}")
    else:
        image = read_image(path)
    label = path.name + (f" frame {args.frame}" if stack else "")
    suffix = f"-frame{args.frame}" if stack else ""
    out = Path(args.output) if args.output else path.with_name(f"{path.stem}{suffix}-inspect.png")
    ex = explain(Detector(target, mirrored=args.mirrored, polarity=args.polarity), image)
    save_figure(inspection_figure(ex, title=label), out)
    print(f"wrote {out}")
    return 0 if ex.measurement.valid else 1


def _cmd_demo(args) -> int:
    from .detector import Detector
    from .pose import Pose
    from .simulator import Degradations, render
    from .target import Target

    target = Target(bits=12, period=9.0, unit="µm", description="demo: 12-bit, 9 µm")
    pose = Pose(x=34827.5, y=26760.0, theta=2.9989, pixel_size=0.6118)
    deg = Degradations(blur_sigma=1.0, illumination=0.3, black=200, white=3500,
                       bit_depth=12, shot_noise=20000, read_noise=3.0, dust=5)
    image = render(target, pose, (856, 1024), deg, seed=1)
    m = Detector(target).measure(image)
    print("phasepose demo: a 1024 x 856 image of a 12-bit, 9 µm target rendered with blur, "
          "uneven light, noise and dust (seed 1)")
    print(f"{'':10s}{'true':>16s}{'measured':>16s}{'error':>12s}")
    for label, t, v, unit in (("x", pose.x, m.x, "µm"), ("y", pose.y, m.y, "µm"),
                              ("theta", pose.theta, m.theta, "rad"),
                              ("pixel", pose.pixel_size, m.pixel_size, "µm/px")):
        print(f"{label:10s}{t:16.6f}{v:16.6f}{v - t:12.2e}  {unit}")
    print("valid" if m.valid else f"not valid: {m.reason}")
    return 0 if m.valid else 1


def _cmd_experiment(args) -> int:
    from .experiments import main as run_experiment

    return run_experiment(args)


def _cmd_bench(args) -> int:
    from .bench import run_benchmark

    if args.frames < 1 or args.passes < 1 or any(v < 64 for v in args.sizes):
        raise UsageError("bench needs --frames >= 1, --passes >= 1 and sizes of at least "
                         "64 pixels")
    run_benchmark(sizes=tuple(args.sizes), frames=args.frames, passes=args.passes,
                  seed=args.seed)
    return 0


def _parser() -> argparse.ArgumentParser:
    from . import __version__

    p = _Parser(prog="phasepose", description="Absolute in-plane (x, y, theta) positioning by "
                "vision from phase-encoded pseudo-periodic targets.")
    p.add_argument("--version", action="version", version=f"phasepose {__version__}")
    sub = p.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)

    m = sub.add_parser("measure", help="measure the pose in images, stacks and videos")
    m.add_argument("images", nargs="+", metavar="IMAGE",
                   help="image files, folders, glob patterns, TIFF stacks, videos")
    _add_target_options(m)
    m.add_argument("--mirrored", action="store_true", help="the target is seen from its back")
    m.add_argument("--polarity", choices=("auto", "bright", "dark"), default="bright",
                   help="bright dots on dark (default), dark on bright, or decide per image "
                        "(auto: not safe under very strong defocus, see docs/DECODER.md)")
    m.add_argument("--profile", action="store_true",
                   help="add the dot-profile fit: 2 to 3 times finer static resolution on "
                        "noisy images, near the Cramer-Rao bound (docs/ROBUSTNESS.md)")
    out = m.add_mutually_exclusive_group()
    out.add_argument("--json", action="store_true", help="one JSON object per image")
    out.add_argument("--csv", metavar="FILE", help="write a CSV table (resumable)")
    m.add_argument("--parquet", metavar="FILE",
                   help="write a Parquet table (resumable; optional 'parquet' extra)")
    m.add_argument("--overwrite", action="store_true",
                   help="start the tables anew instead of resuming them")
    m.add_argument("--jobs", type=int, metavar="N",
                   help="worker processes (default: all cores; 1: in this process)")
    m.add_argument("--dask", metavar="ADDRESS",
                   help="measure on the Dask cluster of this scheduler, e.g. "
                   "tcp://10.0.0.1:8786 (optional 'dask' extra)")
    m.add_argument("--track", action="store_true",
                   help="in sequences (stacks, videos, a folder's images), carry the absolute "
                   "position over frames whose code cannot be read when their phase follows "
                   "on from the frames before (tracked rows; see docs/CAMPAIGNS.md)")
    m.set_defaults(func=_cmd_measure)

    r = sub.add_parser("render", help="render the camera image of a target at a pose")
    _add_target_options(r)
    r.add_argument("--x", type=float, required=True, help="x of the image centre, in --unit")
    r.add_argument("--y", type=float, required=True, help="y of the image centre, in --unit")
    r.add_argument("--theta", type=float, required=True, help="angle, rad")
    r.add_argument("--pixel-size", type=float, required=True, help="unit per pixel")
    r.add_argument("--size", required=True, help="WxH in pixels")
    r.add_argument("--mirrored", action="store_true")
    _add_degradation_options(r)
    r.add_argument("-o", "--output", required=True, help="OUT.png or OUT.tif")
    r.set_defaults(func=_cmd_render)

    g = sub.add_parser("generate", help="write a target as json, png, svg, gds or oas")
    _add_target_options(g)
    g.add_argument("--region", type=float, nargs=4, metavar=("X", "Y", "W", "H"),
                   help="region to draw, in the target unit")
    g.add_argument("-o", "--output", required=True, help="OUT.json|png|svg|gds|oas")
    g.set_defaults(func=_cmd_generate)

    e = sub.add_parser("experiment", help="run (or resume) a robustness experiment of the "
                       "paper's Section IV: CSV of every trial, PNG plot, markdown summary")
    e.add_argument("name", choices=("occlusion", "noise-light", "defocus", "resolution"))
    e.add_argument("--trials", type=int, default=None, help="trials (default: the protocol's)")
    e.add_argument("--seed", type=int, default=0, help="seed of the run (default 0)")
    e.add_argument("--size", type=int, default=1024, help="image side, pixels (default 1024)")
    e.add_argument("--scene", choices=("paper", "real-sampling"), default=None,
                   help="field of view: paper (40 periods across, the default) or "
                   "real-sampling (69.7 periods across, as the real image; the default of "
                   "resolution)")
    e.add_argument("--out", default="experiments", help="output folder (default ./experiments)")
    e.add_argument("--workers", type=int, default=None, help="processes (default: all CPUs)")
    e.set_defaults(func=_cmd_experiment)

    pl = sub.add_parser("plot", help="draw a campaign table: trajectory, x, y, theta "
                        "against time; histograms and Allan deviations when static")
    pl.add_argument("table", metavar="RESULTS", help="a table of measure --csv or --parquet")
    pl.add_argument("-o", "--output", help="OUT.png|svg|pdf (default: RESULTS.png)")
    kind = pl.add_mutually_exclusive_group()
    kind.add_argument("--static", dest="kind", action="store_const", const="static",
                      help="a stability study: add histograms and Allan deviations")
    kind.add_argument("--moving", dest="kind", action="store_const", const="moving",
                      help="a motion: trajectory and time series only")
    pl.add_argument("--file", metavar="PATTERN", help="only the rows of files matching this")
    pl.add_argument("--frame-interval", type=float, metavar="SECONDS",
                    help="time between rows, instead of the table's times")
    pl.add_argument("--title", help="title of the figure")
    pl.set_defaults(func=_cmd_plot)

    ins = sub.add_parser("inspect", help="draw how one frame is measured, step by step")
    ins.add_argument("image", metavar="IMAGE", help="an image, TIFF stack or video")
    _add_target_options(ins)
    ins.add_argument("--mirrored", action="store_true", help="the target is seen from its back")
    ins.add_argument("--polarity", choices=("auto", "bright", "dark"), default="bright")
    ins.add_argument("--frame", type=int, default=0, help="frame of a stack or video")
    ins.add_argument("-o", "--output", help="OUT.png|svg|pdf (default: IMAGE-inspect.png)")
    ins.set_defaults(func=_cmd_inspect)

    d = sub.add_parser("demo", help="render a built-in example, measure it, compare")
    d.set_defaults(func=_cmd_demo)

    b = sub.add_parser("bench", help="time a measurement against one FFT (benchmark)")
    b.add_argument("--sizes", type=int, nargs="+", default=[256, 512, 1024, 2048],
                   help="square image sizes, pixels")
    b.add_argument("--frames", type=int, default=20, help="poses per size (median)")
    b.add_argument("--passes", type=int, default=3, help="passes over the poses of each mode")
    b.add_argument("--seed", type=int, default=1)
    b.set_defaults(func=_cmd_bench)
    return p


def main(argv=None) -> int:
    """Entry point of the ``phasepose`` command."""
    try:
        parser = _parser()
        args = parser.parse_args(argv)
        if not getattr(args, "command", None):
            parser.print_help()
            return 2
        return args.func(args)
    except UsageError as exc:
        msg = str(exc)
        print(msg if msg.startswith("phasepose") else f"phasepose: {msg}", file=sys.stderr)
        return 2
    except ValueError as exc:
        print(f"phasepose: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("phasepose: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        return 0


if __name__ == "__main__":
    sys.exit(main())
