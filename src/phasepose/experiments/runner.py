"""The common runner of the experiments: resumable CSV, worker processes, progress, summary.

An experiment is a list of independent *trials*, each a pure function of
``(seed, size, trial index)`` that returns its rows.  The runner writes every
trial's rows to ``OUT/NAME.csv`` as soon as the trial is done, so a rerun
with the same settings skips the trials already written (a trial cut off
half-way is dropped and run again), and a rerun with more ``--trials``
extends the run.  When all trials are in, the summary is computed from the
CSV alone, written as ``OUT/NAME.md``, and plotted to ``OUT/NAME.png`` (by the
experiment's own ``plot``) when matplotlib is installed.

The trials run through the package's one execution layer
(:mod:`phasepose.runners`), the CSV is read back by its one validating reader
(:func:`phasepose.tables.read_csv`), and whole files are written by its one
atomic write (:mod:`phasepose._files`).
"""

from __future__ import annotations

import csv
import io
import json
import os
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

from .._files import atomic_write
from ..runners import InlineRunner, ProcessRunner, check_jobs, progress_bar
from ..tables import TableError, read_csv

__all__ = ["Experiment", "RunConfig", "TrialSpec", "Summary", "run", "read_rows"]

_KEY_FIELDS = ("trial", "rows_in_trial")


@dataclass(frozen=True)
class RunConfig:
    """Settings of a run, fixed for all its trials (a rerun must repeat them).

    ``size`` is the side of the square images in pixels; ``protocol`` the
    version of the experiment's protocol, bumped when its trials change;
    ``scene`` the name of the field of view (:data:`.common.SCENES`).
    """

    experiment: str
    seed: int
    size: int
    protocol: int
    scene: str = "paper"


@dataclass(frozen=True)
class TrialSpec:
    """What a worker needs to run one trial."""

    config: RunConfig
    index: int


@dataclass(frozen=True)
class Summary:
    """What a run found: ``figures`` (name -> number, for tests and tables) and
    ``markdown`` (the human summary, without the title)."""

    figures: dict
    markdown: str
    critical: list = field(default_factory=list)


@dataclass(frozen=True)
class Experiment:
    """One experiment of ``phasepose experiment``.

    Attributes
    ----------
    name : str
        Command-line name.
    title : str
        Heading of the summary.
    fields : tuple of str
        CSV columns of a row (besides the trial index and its row count).
    run_trial : callable
        ``run_trial(spec: TrialSpec) -> list[dict]``, module level (it is
        sent to worker processes).
    summarise : callable
        ``summarise(rows: list[dict], config: RunConfig, trials: int) -> Summary``.
    default_trials : int
        Trials run when ``--trials`` is not given.
    protocol : int
        Version of the protocol (see :class:`RunConfig`).
    plot : callable, optional
        ``plot(rows, config) -> matplotlib Figure``: the experiment's own
        figure (its module imports matplotlib only when drawing).
    scenes : tuple of str
        The scenes (:data:`.common.SCENES`) it runs in, its default first.
    """

    name: str
    title: str
    fields: tuple[str, ...]
    run_trial: Callable
    summarise: Callable
    default_trials: int
    protocol: int = 1
    plot: Callable | None = None
    scenes: tuple[str, ...] = ("paper", "real-sampling")


def run(experiment: Experiment, *, trials: int | None = None, seed: int = 0, size: int = 1024,
        out=".", workers: int | None = None, progress: bool = True,
        scene: str | None = None) -> Summary:
    """Run (or resume) an experiment and write its CSV, summary and plot.

    Parameters
    ----------
    experiment : Experiment
    trials : int, optional
        Number of trials (default ``experiment.default_trials``).
    seed : int
        Seed of the whole run; trial ``i`` draws from ``SeedSequence([seed, i])``.
    size : int
        Side of the images, pixels.
    out : path
        Folder of the outputs (created if needed).
    workers : int, optional
        Worker processes; default the cores this process may use.  1 runs
        in this process.
    progress : bool
        Show a progress bar on standard error.
    scene : str, optional
        Field of view, one of ``experiment.scenes`` (default its first).

    Returns
    -------
    Summary

    Raises
    ------
    ValueError
        On bad settings, or when ``out`` holds a run of this experiment made
        with other settings.
    """
    trials = experiment.default_trials if trials is None else trials
    for name, value, least in (("trials", trials, 1), ("seed", seed, 0), ("size", size, 64)):
        if isinstance(value, bool) or not isinstance(value, int) or value < least:
            raise ValueError(f"{name} must be an integer >= {least}, got {value!r}")
    workers = check_jobs(workers, "workers")
    scene = experiment.scenes[0] if scene is None else scene
    if scene not in experiment.scenes:
        raise ValueError(f"the {experiment.name} experiment has no scene {scene!r}: use one "
                         f"of {', '.join(experiment.scenes)}")
    config = RunConfig(experiment.name, seed, size, experiment.protocol, scene)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    stem = out / experiment.name
    csv_path, meta_path = stem.with_suffix(".csv"), stem.with_suffix(".json")
    columns = _KEY_FIELDS + tuple(experiment.fields)
    _check_meta(meta_path, config, columns)

    # The source is stamped before any trial runs: the code imported now is what runs.
    version = _code_version()
    done = _complete_trials(csv_path, columns)
    _rewrite(csv_path, columns, [r for i in sorted(done) for r in done[i]])
    todo = [i for i in range(trials) if i not in done]
    if progress and done and todo:
        print(f"{experiment.name}: {trials - len(todo)} of {trials} trials already in the "
              "CSV, resuming", file=sys.stderr)
    _run_trials(experiment, [TrialSpec(config, i) for i in todo], csv_path, columns, workers,
                progress_bar(trials, desc=experiment.name, unit="trial",
                             initial=trials - len(todo), enabled=progress))

    rows = [r for r in read_rows(csv_path) if r["trial"] < trials]
    summary = experiment.summarise(rows, config, trials)
    plot_note = _plot(experiment, rows, stem.with_suffix(".png"), config)
    command = (f"phasepose experiment {experiment.name} --trials {trials} --seed {seed} "
               f"--size {size} --scene {scene}")
    text = (f"# {experiment.title}\n\n`{command}` (protocol {config.protocol}; "
            f"{len(rows)} rows in `{csv_path.name}`; {plot_note}; phasepose "
            f"{version})\n\n{summary.markdown}\n")
    atomic_write(stem.with_suffix(".md"), text)
    return summary


def read_rows(path) -> list[dict]:
    """Rows of an experiment's CSV, numbers and booleans parsed back (a damaged row
    is left out, and named on standard error)."""
    with open(path, "rb") as fh:
        columns = tuple(next(csv.reader([fh.readline().decode("utf-8", "replace")]), ()))
    return read_csv(path, columns, _KINDS, on_drop=_warn)


def _warn(message: str) -> None:
    print(f"phasepose: {message}", file=sys.stderr)


def _call_trial(run_trial, spec, _array=None):
    """The work of a runner: one trial's rows."""
    return run_trial(spec)


def _run_trials(experiment, specs, csv_path: Path, columns, workers: int, bar) -> None:
    """Run ``specs`` and append each trial's rows to the CSV (flushed and fsynced) as
    soon as it is done, in trial order."""
    if workers == 1 or len(specs) <= 1:
        runner = InlineRunner(_call_trial, experiment.run_trial)
    else:
        runner = ProcessRunner(_call_trial, experiment.run_trial, min(workers, len(specs)))
    with runner, open(csv_path, "a", newline="", encoding="utf-8") as fh:
        writer = csv.DictWriter(fh, fieldnames=columns, extrasaction="raise")
        for o in runner.map((spec, None) for spec in specs):
            if o.error is not None:
                raise o.error
            for r in o.value:
                writer.writerow({"trial": o.item.index, "rows_in_trial": len(o.value), **r})
            fh.flush()
            os.fsync(fh.fileno())
            bar.update()
    bar.close()


# -- resumable CSV ---------------------------------------------------------------
def _check_meta(path: Path, config: RunConfig, columns) -> None:
    meta = {"experiment": config.experiment, "seed": config.seed, "size": config.size,
            "protocol": config.protocol, "scene": config.scene, "columns": list(columns)}
    if path.exists():
        old = json.loads(path.read_text(encoding="utf-8"))
        if old != meta:
            diff = ", ".join(f"{k} {old.get(k)!r} (now {v!r})" for k, v in meta.items()
                             if old.get(k) != v and k != "columns")
            raise ValueError(f"{path.parent} holds a {config.experiment} run made with other "
                             f"settings ({diff or 'other columns'}): use another --out or the "
                             "same settings")
        return
    atomic_write(path, json.dumps(meta, indent=2) + "\n")


_KINDS = {"trial": "int", "rows_in_trial": "int"}  # the experiments' fields: "auto"


def _complete_trials(path: Path, columns) -> dict[int, list[dict]]:
    """Rows of the trials written whole (as text, to be written back as they are); a
    trial cut off by an interruption, or with a damaged row, is left out."""
    if not path.exists():
        return {}
    text_kinds = dict.fromkeys(columns, "str") | _KINDS
    try:
        rows = read_csv(path, tuple(columns), text_kinds)
    except TableError:
        raise ValueError(f"{path} has other columns than this experiment writes: "
                         "use another --out") from None
    by_trial: dict[int, list[dict]] = {}
    for row in rows:
        if row["trial"] is not None and row["rows_in_trial"] is not None:
            by_trial.setdefault(row["trial"], []).append(row)
    done = {}
    for index, items in by_trial.items():
        count = items[0]["rows_in_trial"]
        if len(items) == count and all(r["rows_in_trial"] == count for r in items):
            done[index] = [{k: ("" if v is None else v) for k, v in r.items()} for r in items]
    return done


def _rewrite(path: Path, columns, rows) -> None:
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=columns, lineterminator="\r\n")
    writer.writeheader()
    writer.writerows(rows)
    atomic_write(path, buf.getvalue())


def _code_version() -> str:
    """The package version, with the git commit of its source when it has one."""
    import subprocess

    from .. import __version__

    here = Path(__file__).resolve().parent
    try:
        commit = subprocess.run(["git", "-C", str(here), "describe", "--always", "--dirty"],
                                capture_output=True, text=True, timeout=10)
    except (OSError, subprocess.SubprocessError):
        return __version__
    described = commit.stdout.strip()
    return f"{__version__}, source {described}" if commit.returncode == 0 and described \
        else __version__


# -- plot ---------------------------------------------------------------------------
def _plot(experiment: Experiment, rows, path: Path, config: RunConfig) -> str:
    if experiment.plot is None:
        return "no plot"
    try:
        from .plotting import save
    except ImportError:
        return "no plot: matplotlib is not installed (pip install 'phasepose[experiments]')"
    save(experiment.plot(rows, config), path)
    return f"plot `{path.name}`"
