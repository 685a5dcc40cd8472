"""Reproductions of the paper's robustness study (Section IV) in simulation.

Each experiment is a module with an :class:`~phasepose.experiments.runner.Experiment`
named ``EXPERIMENT``; :func:`run` runs one by name through the common runner
(resumable CSV, worker processes of :mod:`phasepose.runners`, progress bar, markdown
summary, the experiment's own plot).

======================  ================================================
``occlusion``           :mod:`phasepose.experiments.occlusion` (IV-E, Fig. 10)
``noise-light``         :mod:`phasepose.experiments.noise_light` (IV-D, Fig. 9)
``defocus``             :mod:`phasepose.experiments.defocus` (IV-C, Fig. 8)
``resolution``          :mod:`phasepose.experiments.resolution` (IV-A/B, Table I)
``tilt``                :mod:`phasepose.experiments.tilt` (issue 13, the 6-DoF pose)
======================  ================================================

From the shell: ``phasepose experiment NAME [--trials N] [--seed S] [--size 1024]
[--scene paper|real-sampling] [--out DIR] [--workers W]``.  Plots need matplotlib and the resolution
experiment's cross-correlation scikit-image: ``pip install 'phasepose[experiments]'``.
"""

from __future__ import annotations

import importlib

from .runner import Experiment, Summary, run as _run

__all__ = ["NAMES", "get", "run", "main"]

_MODULES = {"occlusion": "occlusion", "noise-light": "noise_light", "defocus": "defocus",
            "resolution": "resolution", "tilt": "tilt"}
#: Experiment names, in the paper's order of Section IV's figures (then the tilt's).
NAMES = tuple(_MODULES)


def get(name: str) -> Experiment:
    """The experiment called ``name``."""
    if name not in _MODULES:
        raise ValueError(f"unknown experiment {name!r}: use one of {', '.join(NAMES)}")
    return importlib.import_module(f".{_MODULES[name]}", __name__).EXPERIMENT


def run(name: str, **options) -> Summary:
    """Run (or resume) the experiment ``name``; see :func:`runner.run` for the options."""
    return _run(get(name), **options)


def main(args) -> int:
    """The ``phasepose experiment`` command: 0 when done, 1 if a wrong valid position
    was found (printed on standard error)."""
    import sys
    from pathlib import Path

    summary = run(args.name, trials=args.trials, seed=args.seed, size=args.size,
                  out=args.out, workers=args.workers, scene=getattr(args, "scene", None))
    out = Path(args.out)
    print(f"wrote {out / (args.name + '.csv')}, {out / (args.name + '.md')}"
          + (f", {out / (args.name + '.png')}" if (out / (args.name + '.png')).exists() else ""))
    for text in summary.critical:
        print(f"phasepose: WRONG VALID POSITION: {text}", file=sys.stderr)
    return 1 if summary.critical else 0
