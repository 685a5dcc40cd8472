"""Measure functions injected into campaigns by the tests (``run_campaign(..., measure=)``).

They live in a module of their own, importable by name, because worker
processes (local or Dask) import them.  Run as a script, this module is the
``phasepose`` command with a measure function given by ``PHASEPOSE_HOOK``
(``slow``, ``slow:SECONDS`` or ``die:NAME:FRAME``), so that a test can interrupt or kill a real
command in the middle of a run however fast the detector is.
"""

import functools
import os
import sys
import time
from pathlib import Path

import numpy as np

from phasepose.detector import Detector

DELAY = 0.05  # seconds before each frame, for slow_measure


def slow_measure(detector, task, image, delay=DELAY):
    """Wait a little before each frame."""
    time.sleep(delay)
    return detector.measure(image)


def die_on(name: str, frame: int):
    """A measure function that ends its process abruptly on frame FRAME of file NAME."""
    return functools.partial(_die_on, name, frame)


def _die_on(name, frame, detector, task, image):
    if Path(task.file).name == name and task.frame == frame:
        os._exit(70)
    return detector.measure(image)


class DieInStack(Detector):
    """A detector whose ``measure_stack`` ends its process abruptly when it meets the
    frame whose grey levels sum to ``marker`` (a worker dying in the middle of a chunk)."""

    def __init__(self, target, marker):
        super().__init__(target)
        self.marker = int(marker)

    def measure_stack(self, frames, **options):
        def watched():
            for f in frames:
                if int(f.sum(dtype=np.int64)) == self.marker:
                    os._exit(70)
                yield f

        return super().measure_stack(watched(), **options)


def hooked(run, measure):
    """``run_campaign`` with ``measure`` given (to monkeypatch the CLI's)."""
    return functools.partial(run, measure=measure)


def _from_env():
    spec = os.environ.get("PHASEPOSE_HOOK", "slow")
    if spec.startswith("die:"):
        _, name, frame = spec.split(":")
        return die_on(name, int(frame))
    if spec.startswith("slow:"):
        return functools.partial(slow_measure, delay=float(spec.split(":")[1]))
    return slow_measure


if __name__ == "__main__":
    from phasepose import campaign
    from phasepose.cli import main

    campaign.run_campaign = hooked(campaign.run_campaign, _from_env())
    sys.exit(main(sys.argv[1:]))
