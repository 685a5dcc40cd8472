"""The ``phasepose`` command line (SPEC section 4).

Exit status: 0 when every image gave a valid measurement (or the command
succeeded), 1 when some image did not, 2 for bad usage or unreadable input,
always with a one-line message on standard error and no traceback.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
from pathlib import Path

from .config import PHASE_MODELS, POLARITIES

__all__ = ["main"]


class UsageError(Exception):
    """Bad usage or unreadable input: exit status 2."""


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, exit 2, as SPEC section 4 asks
        raise UsageError(f"{self.prog}: {message}")


# -- target options --------------------------------------------------------
def _add_target_options(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("target (a descriptor, or depth and period; --periodic for a "
                             "plain lattice with no code)")
    g.add_argument("--target", metavar="FILE.json", help="target descriptor")
    g.add_argument("--bits", type=int, help="code depth, 4 to 20")
    g.add_argument("--period", type=float, help="lattice period, in --unit")
    g.add_argument("--unit", default="µm", help="length unit: nm, µm (um), mm, m (default µm)")
    g.add_argument("--periodic", action="store_true",
                   help="a plain periodic lattice (SPEC section 7): positions modulo one "
                   "period, angles modulo a quarter turn")
    g.add_argument("--rows", type=int, default=100,
                   help="with --periodic --period: the lattice's extent in rows (default 100)")
    g.add_argument("--cols", type=int, default=100,
                   help="with --periodic --period: the lattice's extent in columns "
                   "(default 100)")


def _target(args):
    from .periodic import PeriodicTarget, load_target
    from .target import Target

    if args.target:
        if args.bits is not None or args.period is not None:
            raise UsageError("give either --target or --bits and --period, not both")
        target = load_target(args.target)
        periodic = isinstance(target, PeriodicTarget)
        if periodic and not args.periodic:
            raise UsageError(f"{args.target} describes a periodic target (PeriodicPattern): "
                             "add --periodic")
        if args.periodic and not periodic:
            raise UsageError(f"{args.target} describes an encoded target (MegarenaPattern), "
                             "not a periodic one: drop --periodic")
        return target
    if args.periodic:
        if args.bits is not None:
            raise UsageError("a periodic target has no code: give --period without --bits")
        if args.period is None:
            raise UsageError("a periodic target needs --period P (or --target FILE.json)")
        return PeriodicTarget(period=args.period, unit=args.unit, n_rows=args.rows,
                              n_cols=args.cols)
    if args.bits is None or args.period is None:
        raise UsageError("a target is needed: --target FILE.json, or --bits N --period P "
                         "(or --periodic --period P)")
    return Target(bits=args.bits, period=args.period, unit=args.unit)


def _add_detector_options(p: argparse.ArgumentParser) -> None:
    """The options of :class:`phasepose.DetectorConfig`, shared by measure and inspect."""
    g = p.add_argument_group("detector options (phasepose.DetectorConfig; defaults are "
                             "those of the Python API)")
    g.add_argument("--mirrored", action="store_true",
                   help="the target is seen from its back (through its glass); the wrong "
                   "choice still gives a valid pose, with x and y exchanged")
    g.add_argument("--polarity", choices=POLARITIES, default="bright",
                   help="bright dots on dark (default), dark on bright, or decide per image "
                        "(auto: not safe under very strong defocus, see docs/DECODER.md)")
    g.add_argument("--profile", action="store_true",
                   help="add the dot-profile fit: 2 to 3 times finer static resolution on "
                        "noisy images, near the Cramer-Rao bound (docs/ROBUSTNESS.md)")
    g.add_argument("--refine", action=argparse.BooleanOptionalAction, default=True,
                   help="remove the estimator's own bias, measured on an exact model image "
                   "(default: on; --no-refine is the faster mode)")
    g.add_argument("--phase-model", choices=PHASE_MODELS, default="radial",
                   help="what is fitted to the lattice phase: planes and the lens's radial "
                   "distortion (default), the paper's planes, or free cubic terms")
    g.add_argument("--bandwidth", type=float, default=0.35, metavar="F",
                   help="band-pass width, as a fraction of f0/3, 0.05 to 0.5 (default 0.35)")
    g.add_argument("--period-range", type=float, nargs=2, default=(4.0, 40.0),
                   metavar=("MIN", "MAX"), help="lattice periods searched, pixels "
                   "(default 4 40)")
    g.add_argument("--min-margin", type=float, default=12.0, metavar="NATS",
                   help="least log-odds of each axis's code placement over the second best "
                   "(default 12: odds of 160 000 to 1; see docs/ROBUSTNESS.md for the risk "
                   "of each setting)")
    g.add_argument("--extra-bits", type=int, default=1, metavar="N",
                   help="decided code bits needed beyond the code depth on each axis, each a "
                   "parity check of the code (default 1)")
    g.add_argument("--focal-px", type=float, metavar="F",
                   help="focal length in pixels (inf: telecentric): measure the 6-DoF pose of "
                   "a tilted target (rvec, tvec, tilt, ambiguous; SPEC section 6, docs/TILT.md)")
    g.add_argument("--principal", type=float, nargs=2, metavar=("CU", "CV"),
                   help="principal point, pixels, with --focal-px (default: the image centre)")


def _detector(args, target):
    """The detector of the command line's options (ValueError: exit 2)."""
    from .config import DetectorConfig, IntegrityPolicy
    from .detector import Detector

    policy = IntegrityPolicy(min_margin=args.min_margin, min_extra_bits=args.extra_bits)
    return Detector(target, DetectorConfig(
        mirrored=args.mirrored, polarity=args.polarity, profile=args.profile,
        refine=args.refine, phase_model=args.phase_model, bandwidth=args.bandwidth,
        period_range=tuple(args.period_range), policy=policy, camera=_camera(args)))


def _camera(args):
    """The Camera of --focal-px and --principal, or None."""
    if args.focal_px is None:
        if args.principal is not None:
            raise UsageError("--principal needs --focal-px")
        return None
    from .camera import Camera

    return Camera(args.focal_px, None if args.principal is None else tuple(args.principal))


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


# -- guarded output: every command that writes goes through these ---------------------
def _output(path, *, inputs=(), what: str = "") -> Path:
    """The path of an output file, checked before anything is computed or written.

    Refuses, with a one-line UsageError: a folder or a non-regular file in its place, a
    missing or unwritable folder, and a path that is one of ``inputs`` (``what`` names
    that input in the message).
    """
    path = Path(path)
    folder = path.parent
    if path.is_dir():
        raise UsageError(f"cannot write {path}: it is a folder")
    if path.exists() and not path.is_file():
        raise UsageError(f"cannot write {path}: it is not a regular file")
    if not folder.exists():
        raise UsageError(f"cannot write {path}: folder {folder} does not exist")
    if not folder.is_dir():
        raise UsageError(f"cannot write {path}: {folder} is not a folder")
    if not os.access(folder, os.W_OK | os.X_OK):
        raise UsageError(f"cannot write {path}: folder {folder} is not writable")
    for given in inputs:
        if given is not None and _same_file(path, Path(given)):
            raise UsageError(f"cannot write {path}: it is {what or 'an input of this command'}")
    return path


def _same_file(a: Path, b: Path) -> bool:
    try:
        if a.exists() and b.exists():
            return os.path.samefile(a, b)
        return a.resolve() == b.resolve()
    except OSError:
        return False


def _output_folder(path) -> Path:
    """A folder to write into (made if missing): one line if it cannot be."""
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise UsageError(f"cannot write into {path}: it is not a folder")
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UsageError(f"cannot make folder {path}: {exc.strerror or exc}") from None
    if not os.access(path, os.W_OK | os.X_OK):
        raise UsageError(f"cannot write into {path}: the folder is not writable")
    return path


def _write_output(path: Path, data) -> None:
    """Write an output file atomically (target.atomic_write): a failure, a full disk
    say, is one line and leaves the file as it was."""
    from . import target

    try:
        target.atomic_write(path, data)
    except OSError as exc:
        raise UsageError(f"cannot write {path}: {exc.strerror or exc}") from None


# -- commands ------------------------------------------------------------------
def _cmd_generate(args) -> int:
    from .exports import export

    target = _target(args)
    out = _output(args.output, inputs=[args.target], what="the --target descriptor read")
    try:
        export(target, out, region=args.region)
    except ValueError as exc:
        if args.region is None and "export a region" in str(exc):
            raise UsageError(f"{exc} (give --region X Y W H, in {target.unit})") from None
        raise
    print(f"wrote {out}")
    return 0


def _cmd_render(args) -> int:
    import numpy as np

    from .io import write_image
    from .simulator import render

    target = _target(args)
    w, h = _size(args.size)
    pose, camera = _render_pose(args)
    out = Path(args.output)
    if out.suffix.lower() not in (".png", ".tif", ".tiff"):
        raise UsageError(f"render writes .png, .tif or .tiff, not {out.name!r}")
    _output(out, inputs=[args.target], what="the --target descriptor read")
    # The true pose goes beside the image, as OUT.json (SPEC section 4).
    sidecar = _output(out.with_suffix(".json"), inputs=[args.target],
                      what=f"the --target descriptor, and render writes the true pose of "
                      f"{out.name} beside it as {out.stem}.json: name the image otherwise")
    deg = _degradations(args)
    image = render(target, pose, (h, w), deg, seed=args.seed,  # ValueError above MAX_PIXELS
                   camera=camera)
    if image.dtype.kind == "f":
        depth = 16
        image = np.rint(np.clip(image, 0, 1) * 65535).astype(np.uint16)
    else:
        depth = 8 if image.dtype == np.uint8 else 16
    write_image(out, image, bit_depth=depth)
    truth = {"file": out.name, "target": target.to_descriptor(),
             **(pose.to_dict() if camera is None else pose.to_dict(camera)),
             "unit": target.unit, "size": [w, h], "seed": args.seed,
             "degradations": None if deg is None else _jsonable(deg)}
    _write_output(sidecar, json.dumps(truth, indent=2, ensure_ascii=False) + "\n")
    print(f"wrote {out} and {sidecar}")
    return 0


def _render_pose(args):
    """The pose and camera of render's options: a Pose, or a TiltedPose and its Camera
    when a focal length, a tilt or a principal point is given (focal length
    default: telecentric)."""
    from .pose import Pose

    if args.focal_px is None and args.principal is None and not args.tilt_x \
            and not args.tilt_y:
        return Pose(args.x, args.y, args.theta, args.pixel_size, args.mirrored), None
    from .camera import Camera, TiltedPose

    camera = Camera(math.inf if args.focal_px is None else args.focal_px,
                    None if args.principal is None else tuple(args.principal))
    return TiltedPose(args.x, args.y, args.theta, args.pixel_size, args.tilt_x or 0.0,
                      args.tilt_y or 0.0, args.mirrored), camera


def _jsonable(obj):
    from dataclasses import asdict

    return {k: (list(v) if isinstance(v, tuple) else v) for k, v in asdict(obj).items()}


def _cmd_measure(args) -> int:
    """Measure files, folders, globs, TIFF stacks and videos (see phasepose.campaign).

    With ``--csv`` / ``--parquet`` the table is resumable: rerunning the same
    command measures only the frames it does not hold yet.
    """
    import signal

    from tqdm import tqdm

    from . import campaign
    from .runners import jobs_warning

    target = _target(args)
    if args.json and args.parquet:
        raise UsageError("give --json, or a table (--csv, --parquet), not both")
    if args.jobs is not None and args.jobs < 1:
        raise UsageError(f"--jobs must be at least 1, got {args.jobs}")
    detector = _detector(args, target)
    paths = campaign.expand_inputs(args.images)  # ValueError: exit 2
    if args.dask is None and jobs_warning(args.jobs):
        print(f"phasepose: --jobs {args.jobs}: {jobs_warning(args.jobs)}", file=sys.stderr)
    tables = []
    try:
        for name in (args.csv, args.parquet):
            if name:
                tables.append(campaign.open_table(name, overwrite=args.overwrite))
    except campaign.TableError:
        for t in tables:
            t.close()
        raise
    for t in tables:
        for line in t.dropped:
            print(f"phasepose: {line}", file=sys.stderr)
    # No bar when the rows are printed on this same terminal.
    progress = sys.stderr.isatty() and not ((args.json or not tables) and sys.stdout.isatty())
    names = _FrameNames()

    def on_row(row):
        reason = row["reason"] or ""
        if reason.startswith(campaign.UNREADABLE + ":"):
            # Not a measurement: say why on stderr, carry on with the other frames.
            tqdm.write(f"phasepose: {reason[len(campaign.UNREADABLE) + 1:].strip()}",
                       file=sys.stderr)
        elif args.json:
            tqdm.write(json.dumps(row, ensure_ascii=False), file=sys.stdout)
        elif not tables:
            tqdm.write(_human(row, names(row)), file=sys.stdout)

    def on_term(signum, frame):
        raise KeyboardInterrupt

    try:
        old_term = signal.signal(signal.SIGTERM, on_term)
    except ValueError:  # not the main thread
        old_term = None
    try:
        summary = campaign.run_campaign(paths, detector, tables=tables, jobs=args.jobs,
                                        dask=args.dask, track=args.track,
                                        continuity=args.continuity, on_row=on_row,
                                        progress=progress)
    except KeyboardInterrupt:
        where = "; ".join(f"{t.rows_written} rows are in {t.path}" for t in tables)
        print("phasepose: interrupted" + (f"; {where}: rerun the same command to continue"
                                          if where else ""), file=sys.stderr)
        return 130
    except campaign.WorkerStartupError as exc:
        raise UsageError(str(exc)) from None
    finally:
        if old_term is not None:
            signal.signal(signal.SIGTERM, old_term)
    for t in tables:
        for line in t.dropped[len(summary.dropped):]:  # found when merging a journal
            print(f"phasepose: {line}", file=sys.stderr)
    if progress:
        rate = summary.measured / summary.seconds if summary.seconds > 0 else 0.0
        tracked = f" ({summary.tracked} tracked)" if summary.tracked else ""
        print(f"phasepose: {summary.measured} frames measured in {summary.seconds:.1f} s "
              f"({rate:.1f} frames/s), {summary.skipped} already done; {summary.valid} "
              f"valid{tracked}, {summary.not_valid} not valid, {summary.unreadable} "
              "unreadable", file=sys.stderr)
    return summary.exit_status


class _FrameNames:
    """``stack.tif[3]`` for the frames of a stack or a video (frame 0 too), ``f.png``
    for a single image."""

    def __init__(self):
        self._multi: dict[str, bool] = {}

    def __call__(self, row: dict) -> str:
        file = row["file"]
        if row["frame"] or self._is_sequence(file):
            return f"{file}[{row['frame']}]"
        return file

    def _is_sequence(self, file: str) -> bool:
        if file not in self._multi:
            from .io import VIDEO_SUFFIXES, ImageReadError, open_sequence

            suffix = Path(file).suffix.lower()
            multi = suffix in VIDEO_SUFFIXES
            if suffix in (".tif", ".tiff"):
                try:
                    with open_sequence(file) as seq:
                        multi = seq.n_frames != 1
                except (ImageReadError, OSError, ValueError):
                    multi = False
            self._multi[file] = multi
        return self._multi[file]


def _human(row: dict, name: str | None = None) -> str:
    name = name or (row["file"] if row["frame"] == 0 else f"{row['file']}[{row['frame']}]")
    if row["valid"]:
        return (f"{name}: x = {row['x']:.4f} {row['unit']}, y = {row['y']:.4f} {row['unit']}, "
                f"theta = {row['theta']:.6f} rad, pixel size = {row['pixel_size']:.6f} "
                f"{row['unit']}/px (u(x) = {row['u_x']:.2g}, u(y) = {row['u_y']:.2g} "
                f"{row['unit']})" + (", tracked" if row["tracked"] else "")
                + _human_3d(row))
    return f"{name}: not valid: {row['reason']}"


def _human_3d(row: dict) -> str:
    """The 6-DoF part of a valid row's line (measured with --focal-px), else ''."""
    if row.get("tilt") is None or row.get("rvec") is None:
        return ""
    rvec = ", ".join(f"{v:.6f}" for v in row["rvec"])
    tvec = ", ".join("-" if v is None else f"{v:.4f}" for v in row["tvec"])
    return (f", tilt = {row['tilt']:.6f} rad ({math.degrees(row['tilt']):.3f} deg), "
            f"rvec = ({rvec}) rad, tvec = ({tvec}) {row['unit']}"
            + (", ambiguous (see rvec_alt in --json)" if row["ambiguous"] else ""))


def _cmd_plot(args) -> int:
    """Draw a campaign table (see plots.campaign_figure)."""
    import fnmatch

    from .plots import campaign_figure, save_figure
    from .tables import read_table

    table = Path(args.table)
    if table.is_dir():
        raise UsageError(f"{table} is a folder, not a table: give the file of measure --csv "
                         "or --parquet")
    if table.exists() and not table.is_file():
        raise UsageError(f"{table} is not a regular file, not a table: not read")
    out = _output(args.output if args.output else table.with_suffix(".png"),
                  inputs=[table], what="the table to draw")
    rows = read_table(args.table, on_drop=lambda m: print(f"phasepose: {m}", file=sys.stderr))
    if args.file:
        rows = [r for r in rows if fnmatch.fnmatchcase(r["file"], args.file)
                or fnmatch.fnmatchcase(Path(r["file"]).name, args.file)]
        if not rows:
            raise UsageError(f"no row of {args.table} comes from a file matching {args.file!r}")
    if args.tilt:
        from .plots import tilt_figure

        if args.kind:
            raise UsageError(f"--tilt draws the tilt and the rotation, not a --{args.kind} "
                             "study: give one of them")
        try:
            fig = tilt_figure(rows, frame_interval=args.frame_interval,
                              title=args.title or table.name)
        except ValueError as exc:
            raise UsageError(f"cannot draw the tilt of {table}: {exc}") from None
    else:
        static = {"static": True, "moving": False}.get(args.kind)
        fig = campaign_figure(rows, static=static, frame_interval=args.frame_interval,
                              title=args.title or table.name)
    save_figure(fig, out)
    print(f"wrote {out}")
    return 0


def _cmd_inspect(args) -> int:
    """Draw how one frame is measured, step by step (see plots.inspection_figure)."""
    from .explain import explain
    from .io import VIDEO_SUFFIXES, ImageReadError, open_sequence, read_image
    from .plots import inspection_figure, save_figure

    target = _target(args)
    path = Path(args.image)
    stack = path.suffix.lower() in VIDEO_SUFFIXES or path.suffix.lower() in (".tif", ".tiff")
    if args.frame < 0:
        raise UsageError(f"--frame must be 0 or more, got {args.frame}")
    suffix = f"-frame{args.frame}" if stack else ""
    # The default name ends in -inspect.png: measure, given the folder, skips it.
    out = _output(args.output if args.output else
                  path.with_name(f"{path.stem}{suffix}-inspect.png"),
                  inputs=[path, args.target], what="an input of this command")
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
    ex = explain(_detector(args, target), image)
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
    import warnings

    from .experiments import main as run_experiment
    from .experiments.runner import read_rows

    out = _output_folder(args.out)
    with warnings.catch_warnings():
        # Statistics of empty or all-NaN columns: said below in one line instead.
        warnings.simplefilter("ignore", RuntimeWarning)
        try:
            code = run_experiment(args)
        except OSError as exc:
            raise UsageError(f"cannot write the {args.name} experiment in {out}: "
                             f"{exc.strerror or exc}") from None
    table = out / f"{args.name}.csv"
    rows = read_rows(table) if table.is_file() else []
    if rows and "valid" in rows[0] and not any(r.get("valid") is True for r in rows):
        print(f"phasepose: no trial of the {args.name} experiment gave a valid measurement "
              f"({len(rows)} rows in {table}, all failed): at --size {args.size} the images "
              "are too small or too degraded for it", file=sys.stderr)
        return 1
    return code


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

    m = sub.add_parser(
        "measure", help="measure the pose in images, stacks and videos",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        description="Measure the pose (x, y, theta, pixel size) of the target in every frame "
        "of the inputs:\nimage files, folders, glob patterns, TIFF stacks and videos. With "
        "--csv or --parquet\nthe table is resumable: the same command again measures only "
        "the frames it lacks.",
        epilog="exit status:\n  0    every frame gave a valid measurement\n"
        "  1    some frames did not (each row says why)\n"
        "  2    bad usage, or some frames could not be read (each named on standard "
        "error)\n  130  interrupted (Ctrl-C, SIGTERM): the rows measured are kept\n\n"
        "Tables, resuming, parallelism, tracking and failure modes: docs/CAMPAIGNS.md")
    m.add_argument("images", nargs="+", metavar="IMAGE",
                   help="image files, folders, glob patterns, TIFF stacks, videos")
    _add_target_options(m)
    _add_detector_options(m)
    out = m.add_mutually_exclusive_group()
    out.add_argument("--json", action="store_true", help="one JSON object per image")
    out.add_argument("--csv", metavar="FILE", help="write a CSV table (resumable)")
    m.add_argument("--parquet", metavar="FILE",
                   help="write a Parquet table (resumable; optional 'parquet' extra)")
    m.add_argument("--overwrite", action="store_true",
                   help="start the tables anew instead of resuming them")
    m.add_argument("--jobs", type=int, metavar="N",
                   help="worker processes (default: all cores; 1: in this process; more "
                   "than the cores is allowed, with a warning)")
    m.add_argument("--dask", metavar="ADDRESS",
                   help="measure on the Dask cluster of this scheduler, e.g. "
                   "tcp://10.0.0.1:8786 (optional 'dask' extra)")
    m.add_argument("--continuity", action=argparse.BooleanOptionalAction, default=True,
                   help="in sequences (stacks, videos, a folder's images), measure a frame "
                   "that follows a valid one from its lattice and code, by phase continuity "
                   "(tracked rows), the code read again every 16 frames and at any doubt "
                   "(a phase step near a quarter period, a fit residual, coding lines that "
                   "do not match the code); positions within about 2e-3 pixel of a "
                   "frame-by-frame run, the same frames valid; several times faster on "
                   "slow motion (default: on; --no-continuity measures every frame on its "
                   "own; see docs/CAMPAIGNS.md)")
    m.add_argument("--track", action="store_true",
                   help="in sequences, also carry the absolute position over frames whose "
                   "code cannot be read (occlusions) when their phase follows on from the "
                   "frames before, and the next frame read confirms it (tracked rows; see "
                   "docs/CAMPAIGNS.md)")
    m.set_defaults(func=_cmd_measure)

    r = sub.add_parser("render", help="render the camera image of a target at a pose",
                       description="Render the camera image of a target at a pose, and write "
                       "the true pose beside it as OUT.json (same name, .json): an existing "
                       "OUT.json is replaced, unless it is the --target descriptor (refused). "
                       "See docs/SIMULATOR.md.")
    _add_target_options(r)
    r.add_argument("--x", type=float, required=True, help="x of the image centre, in --unit")
    r.add_argument("--y", type=float, required=True, help="y of the image centre, in --unit")
    r.add_argument("--theta", type=float, required=True, help="angle, rad")
    r.add_argument("--pixel-size", type=float, required=True, help="unit per pixel")
    r.add_argument("--size", required=True, help="WxH in pixels")
    r.add_argument("--mirrored", action="store_true",
                   help="show the target from its back (through its glass); measure such an "
                   "image with --mirrored: measured without, it still gives a valid pose, with "
                   "x and y exchanged and another theta")
    cam = r.add_argument_group("pinhole camera and tilt (SPEC section 6; none by default)")
    cam.add_argument("--focal-px", type=float, metavar="F",
                     help="focal length, pixels (inf: telecentric, the default with a tilt)")
    cam.add_argument("--principal", type=float, nargs=2, metavar=("CU", "CV"),
                     help="principal point, pixels (default: the image centre)")
    cam.add_argument("--tilt-x", type=float, metavar="A",
                     help="rotation about the camera's x axis, rad: R = Rx(A) Ry(B) Rz(theta)")
    cam.add_argument("--tilt-y", type=float, metavar="B",
                     help="rotation about the camera's y axis, rad")
    _add_degradation_options(r)
    r.add_argument("-o", "--output", required=True,
                   help="OUT.png or OUT.tif; the true pose is written as OUT.json beside it")
    r.set_defaults(func=_cmd_render)

    g = sub.add_parser("generate", help="write a target as json, png, svg, gds or oas")
    _add_target_options(g)
    g.add_argument("--region", type=float, nargs=4, metavar=("X", "Y", "W", "H"),
                   help="region to draw, in the target unit (default: the descriptor's region "
                   "of interest, else the whole target: only .gds, .oas and .json take a "
                   "whole target of many bits)")
    g.add_argument("-o", "--output", required=True, help="OUT.json|png|svg|gds|oas")
    g.set_defaults(func=_cmd_generate)

    e = sub.add_parser("experiment", help="run (or resume) a robustness experiment of the "
                       "paper's Section IV, or the tilt's (docs/TILT.md): CSV of every "
                       "trial, PNG plot, markdown summary")
    e.add_argument("name", choices=("occlusion", "noise-light", "defocus", "resolution",
                                    "tilt"))
    e.add_argument("--trials", type=int, default=None, help="trials (default: the protocol's)")
    e.add_argument("--seed", type=int, default=0, help="seed of the run (default 0)")
    e.add_argument("--size", type=int, default=1024,
                   help="image side, pixels (default 1024; exit 1 if no trial is valid at it)")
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
    pl.add_argument("--tilt", action="store_true",
                    help="draw the tilt and the rotation vector (with their uncertainties) "
                    "against time instead, from a table measured with --focal-px "
                    "(docs/TILT.md)")
    pl.add_argument("--file", metavar="PATTERN", help="only the rows of files matching this")
    pl.add_argument("--frame-interval", type=float, metavar="SECONDS",
                    help="time between rows, instead of the table's times")
    pl.add_argument("--title", help="title of the figure")
    pl.set_defaults(func=_cmd_plot)

    ins = sub.add_parser("inspect", help="draw how one frame is measured, step by step")
    ins.add_argument("image", metavar="IMAGE", help="an image, TIFF stack or video")
    _add_target_options(ins)
    _add_detector_options(ins)
    ins.add_argument("--frame", type=int, default=0, help="frame of a stack or video")
    ins.add_argument("-o", "--output",
                     help="OUT.png|svg|pdf (default: IMAGE-inspect.png beside the image, "
                     "IMAGE-frameN-inspect.png for a stack; measure, given the folder, skips "
                     "files ending in -inspect.png)")
    ins.set_defaults(func=_cmd_inspect)

    d = sub.add_parser("demo", help="render a built-in example, measure it, compare")
    d.set_defaults(func=_cmd_demo)

    b = sub.add_parser("bench", help="time a measurement against one FFT (benchmark)")
    b.add_argument("--sizes", type=int, nargs="+", default=[256, 512, 1024, 2048],
                   help="square image sizes, pixels")
    b.add_argument("--frames", type=int, default=20, help="poses per size (median)")
    b.add_argument("--passes", type=int, default=3, help="passes over the poses of each mode")
    b.add_argument("--seed", type=int, default=1,
                   help="seed of the random poses and noise (default 1)")
    b.set_defaults(func=_cmd_bench)
    return p


def _one_line(exc) -> str:
    """A message on one line: a newline (in a file name, say) is shown as \\n."""
    return str(exc).replace("\r", "\\r").replace("\n", "\\n")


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
        msg = _one_line(exc)
        print(msg if msg.startswith("phasepose") else f"phasepose: {msg}", file=sys.stderr)
        return 2
    except ValueError as exc:
        print(f"phasepose: {_one_line(exc)}", file=sys.stderr)
        return 2
    except OSError as exc:  # an input or output error no command foresaw: still one line
        if isinstance(exc, BrokenPipeError):
            return 0
        where = f"{exc.filename}: " if exc.filename else ""
        print(f"phasepose: {where}{exc.strerror or _one_line(exc)}", file=sys.stderr)
        return 2
    except MemoryError:
        print("phasepose: out of memory", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("phasepose: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
