"""Speed and memory of a measurement: run from the repository root with

    python benchmarks/bench_measure.py            (or: phasepose bench)

It prints a markdown table (see phasepose/bench.py for what each column is).
Threads are pinned to one per process so that the numbers are single-core.
"""

import os

for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(var, "1")

from phasepose.bench import run_benchmark  # noqa: E402

if __name__ == "__main__":
    run_benchmark()
