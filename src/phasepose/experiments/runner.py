"""The common runner of the experiments: resumable CSV, process pool, progress, summary.

An experiment is a list of independent *trials*, each a pure function of
``(seed, size, trial index)`` that returns its rows.  The runner writes every
trial's rows to ``OUT/NAME.csv`` as soon as the trial is done, so a rerun
with the same settings skips the trials already written (a trial cut off
half-way is dropped and run again), and a rerun with more ``--trials``
extends the run.  When all trials are in, the summary is computed from the
CSV alone, written as ``OUT/NAME.md``, and plotted to ``OUT/NAME.png`` when
matplotlib is installed.
"""

from __future__ import annotations

import csv
import json
import math
import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

from ..target import atomic_write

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
        Worker processes; default the number of CPUs.  1 runs in this process.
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
    workers = (os.cpu_count() or 1) if workers is None else workers
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise ValueError(f"workers must be a positive integer, got {workers!r}")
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
    bar = _Progress(experiment.name, trials, trials - len(todo), enabled=progress)
    specs = [TrialSpec(config, i) for i in todo]
    with open(csv_path, "a", newline="", encoding="utf-8") as fh:
        writer = csv.DictWriter(fh, fieldnames=columns, extrasaction="raise")

        def write(index, rows):
            for r in rows:
                writer.writerow({"trial": index, "rows_in_trial": len(rows), **r})
            fh.flush()
            bar.update()

        if workers == 1 or len(specs) <= 1:
            for spec in specs:
                write(spec.index, experiment.run_trial(spec))
        else:
            with ProcessPoolExecutor(max_workers=min(workers, len(specs))) as pool:
                futures = {pool.submit(experiment.run_trial, s): s.index for s in specs}
                for fut in as_completed(futures):
                    write(futures[fut], fut.result())
    bar.close()

    rows = [r for r in read_rows(csv_path) if r["trial"] < trials]
    summary = experiment.summarise(rows, config, trials)
    plot_note = _plot(experiment.name, rows, stem.with_suffix(".png"), config)
    command = (f"phasepose experiment {experiment.name} --trials {trials} --seed {seed} "
               f"--size {size} --scene {scene}")
    text = (f"# {experiment.title}\n\n`{command}` (protocol {config.protocol}; "
            f"{len(rows)} rows in `{csv_path.name}`; {plot_note}; phasepose "
            f"{version})\n\n{summary.markdown}\n")
    atomic_write(stem.with_suffix(".md"), text)
    return summary


def read_rows(path) -> list[dict]:
    """Rows of an experiment's CSV, numbers and booleans parsed back."""
    with open(path, newline="", encoding="utf-8") as fh:
        return [{k: _parse(v) for k, v in row.items()} for row in csv.DictReader(fh)]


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


def _complete_trials(path: Path, columns) -> dict[int, list[dict]]:
    """Rows of the trials written whole; a trial cut off by an interruption is left out."""
    if not path.exists():
        return {}
    with open(path, newline="", encoding="utf-8") as fh:
        reader = csv.DictReader(fh)
        if reader.fieldnames is not None and tuple(reader.fieldnames) != tuple(columns):
            raise ValueError(f"{path} has other columns than this experiment writes: "
                             "use another --out")
        by_trial: dict[int, list[dict]] = {}
        for row in reader:
            if None in row or any(v is None for v in row.values()):
                continue  # a line cut short
            try:
                index, count = int(row["trial"]), int(row["rows_in_trial"])
            except ValueError:
                continue
            by_trial.setdefault(index, []).append((count, row))
    done = {}
    for index, items in by_trial.items():
        count = items[0][0]
        if len(items) == count and all(c == count for c, _ in items):
            done[index] = [r for _, r in items]
    return done


def _rewrite(path: Path, columns, rows) -> None:
    import io

    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=columns, lineterminator="\r\n")
    writer.writeheader()
    writer.writerows(rows)
    atomic_write(path, buf.getvalue())


def _parse(text):
    if text is None or text == "":
        return None
    if text in ("True", "False"):
        return text == "True"
    try:
        return int(text)
    except ValueError:
        pass
    try:
        return float(text)
    except ValueError:
        return text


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
def _plot(name: str, rows, path: Path, config: RunConfig) -> str:
    try:
        from . import plotting
    except ImportError:
        return "no plot: matplotlib is not installed (pip install 'phasepose[experiments]')"
    if not plotting.has_plot(name):
        return "no plot"
    plotting.plot(name, rows, path, config)
    return f"plot `{path.name}`"


# -- progress -----------------------------------------------------------------------
class _Progress:
    """A one-line progress bar on a terminal; a line every 5 % (or minute) in a log."""

    def __init__(self, label: str, total: int, done: int, *, enabled: bool = True,
                 stream=None):
        self.label, self.total, self.done = label, total, done
        self.first = done
        self.stream = stream or sys.stderr
        self.enabled = enabled
        self.tty = enabled and hasattr(self.stream, "isatty") and self.stream.isatty()
        self.start = self.last = time.monotonic()
        self.last_done = done
        if enabled and done:
            self._print(f"{label}: {done} of {total} trials already in the CSV, resuming")
        self._show(force=True)

    def update(self, n: int = 1) -> None:
        self.done += n
        self._show()

    def close(self) -> None:
        if self.tty or self.done != self.last_done:
            self._show(force=True)
        if self.tty:
            self.stream.write("\n")
            self.stream.flush()

    def _show(self, force: bool = False) -> None:
        if not self.enabled:
            return
        now = time.monotonic()
        step = max(1, self.total // 20)
        if not (force or self.tty or self.done - self.last_done >= step or now - self.last > 60):
            return
        self.last, self.last_done = now, self.done
        frac = self.done / self.total if self.total else 1.0
        elapsed = now - self.start
        ran = self.done - self.first
        eta = elapsed / ran * (self.total - self.done) if ran else math.nan
        bar = "#" * int(30 * frac) + "." * (30 - int(30 * frac))
        text = (f"{self.label} [{bar}] {self.done}/{self.total} trials, "
                f"{_clock(elapsed)} elapsed, {_clock(eta)} left")
        if self.tty:
            self.stream.write("\r" + text)
            self.stream.flush()
        else:
            self._print(text)

    def _print(self, text: str) -> None:
        self.stream.write(text + "\n")
        self.stream.flush()


def _clock(seconds: float) -> str:
    if not math.isfinite(seconds):
        return "?"
    m, s = divmod(int(round(seconds)), 60)
    h, m = divmod(m, 60)
    return f"{h}h{m:02d}m{s:02d}s" if h else f"{m}m{s:02d}s"
