"""The docstrings' Examples run, and the documented modules document every public name.

The Examples sections are the API reference's (``docs/api``): each is run here, as it
is written, against the installed package.  A module that needs an optional extra
which is not installed is skipped, never half-imported.
"""

import doctest
import importlib
import importlib.util
import inspect
import pkgutil
import re
from pathlib import Path

import pytest

import phasepose

MODULES = sorted(["phasepose"] + [m.name for m in pkgutil.walk_packages(phasepose.__path__,
                                                                          "phasepose.")])


def _has_examples(name: str) -> bool:
    """Whether the module's source holds a doctest, read without importing it."""
    origin = importlib.util.find_spec(name).origin
    return ">>> " in Path(origin).read_text(encoding="utf-8")


# The modules with Examples; a module gains its test with its first example.
WITH_EXAMPLES = [name for name in MODULES if _has_examples(name)]

# Modules whose every public function, class and method has a numpydoc docstring with
# Parameters, Returns and a doctested Examples section (issue 16).  The others are being
# reshaped; add each here once its docstrings are written.
DOCUMENTED = [
    "phasepose",
    "phasepose.sequence",
    "phasepose.target",
    "phasepose.pose",
    "phasepose.measurement",
    "phasepose.allan",
    "phasepose.model",
    "phasepose.simulator",
    "phasepose.exports",
    "phasepose.crb",
    "phasepose.phase",
    "phasepose.dotprofile",
]

OPTIONS = doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE


def _import(name):
    try:
        return importlib.import_module(name)
    except ImportError as exc:  # an optional extra (matplotlib, pyarrow, av, dask...)
        pytest.skip(f"{name} needs {exc.name}, not installed")


@pytest.mark.parametrize("name", WITH_EXAMPLES)
def test_docstring_examples_run(name, tmp_path, monkeypatch):
    module = _import(name)
    tests = [t for t in doctest.DocTestFinder().find(module, name) if t.examples]
    assert tests, f"{name} has '>>> ' in its source but no docstring example was found"
    monkeypatch.chdir(tmp_path)  # an example that writes a file writes it here
    report = []
    runner = doctest.DocTestRunner(optionflags=OPTIONS)
    for test in tests:
        runner.run(test, out=report.append)
    assert runner.failures == 0, "".join(report)
    assert runner.tries >= len(tests)


def _public(module):
    """(qualified name, object) of the public functions, classes and methods defined in
    ``module`` (its ``__all__``)."""
    for name in module.__all__:
        obj = getattr(module, name)
        if not (inspect.isfunction(obj) or inspect.isclass(obj)):
            continue
        if obj.__module__ != module.__name__:
            continue
        yield name, obj
        if inspect.isclass(obj):
            for attr, value in vars(obj).items():
                value = getattr(value, "__func__", value)  # classmethod, staticmethod
                if not attr.startswith("_") and inspect.isfunction(value):
                    yield f"{name}.{attr}", value


def _missing_sections(obj) -> list[str]:
    doc = inspect.getdoc(obj) or ""
    missing = []
    if "Examples\n--------" not in doc or ">>>" not in doc:
        missing.append("Examples")
    if inspect.isfunction(obj):
        signature = inspect.signature(obj)
        params = [p for p in signature.parameters if p not in ("self", "cls")]
        if params and "Parameters\n----------" not in doc:
            missing.append("Parameters")
        if signature.return_annotation not in (None, "None") and "Returns\n-------" not in doc:
            missing.append("Returns")
    return missing


def test_the_documented_modules_have_examples():
    assert set(DOCUMENTED) <= set(WITH_EXAMPLES)


@pytest.mark.parametrize("name", DOCUMENTED)
def test_public_names_have_numpydoc_sections(name):
    module = importlib.import_module(name)
    lacking = {qual: miss for qual, obj in _public(module) if (miss := _missing_sections(obj))}
    assert not lacking, f"{name}: docstrings lacking sections: {lacking}"
    assert inspect.getdoc(module), f"{name} has no module docstring"


def test_a_missing_section_is_noticed():
    def undocumented(x):
        """One line only."""
        return x

    assert _missing_sections(undocumented) == ["Examples", "Parameters", "Returns"]


def test_every_module_is_in_the_api_reference():
    page = Path(__file__).resolve().parents[1] / "docs" / "api" / "modules.rst"
    if not page.exists():
        pytest.skip("the docs folder is not beside the tests")
    listed = set(re.findall(r"^   (phasepose\.\w+)$", page.read_text(encoding="utf-8"), re.M))
    modules = {m for m in MODULES if m.count(".") == 1 and not m.split(".")[1].startswith("_")}
    assert modules - listed == set(), "add these modules to docs/api/modules.rst"
    assert listed - modules == set(), "docs/api/modules.rst lists modules that do not exist"
