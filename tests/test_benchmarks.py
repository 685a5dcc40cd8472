"""The machinery of benchmarks/bench_ab.py and bench_calls.py, on small images
(their times are not asserted: there are no timed tests)."""

import importlib.util
from pathlib import Path

import pytest

import phasepose

BENCH = Path(__file__).resolve().parents[1] / "benchmarks"


def _module(name):
    spec = importlib.util.spec_from_file_location(name, BENCH / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="module")
def copy():
    """A second copy of the package, as ``--before`` loads one."""
    return _module("bench_measure").load_before(str(Path(phasepose.__file__).parent))


def test_calls_are_timed_in_both_copies(copy):
    module = _module("bench_calls")
    rows = module.call_table(256, [phasepose, copy], n_images=1, passes=1)
    for row in rows:
        # Every function of the list was called and timed, within the whole.
        assert {f"{m}.{n}" for m, n in module.CALLS} <= set(row)
        assert all(v > 0 for v in row.values())
        assert row["phase.lobe"] < row["measure"]
    with pytest.raises(SystemExit) as exit_info:
        module.main(["12"])
    assert exit_info.value.code == 2


def test_ab_times_both_copies(copy):
    module = _module("bench_ab")
    out = module.compare(256, copy, n_images=1, passes=2)
    assert set(out) == {"after", "before", "rfft2"}
    assert out["rfft2"] > 0 and all(least > 0 and med >= least
                                    for least, med in (out["after"], out["before"]))
    with pytest.raises(SystemExit) as exit_info:
        module.main(["--before", "/nonexistent", "--sizes", "100"])
    assert exit_info.value.code == 2
