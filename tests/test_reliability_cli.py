"""Reliability of the commands (issue 15): odd descriptors, guarded output paths, sizes
checked before allocating, refusals in one line on stderr with exit status 2."""

import errno
import json
import os

import numpy as np
import pytest

from phasepose import Pose, render
from phasepose.cli import main
from phasepose.io import write_image
from phasepose.target import Target

TARGET = Target(bits=12, period=9.0)
TARGET_ARGS = ["--bits", "12", "--period", "9"]
RENDER = ["--x", "30000", "--y", "26000", "--theta", "0.3", "--pixel-size", "1.2"]


def run_cli(capsys, *argv):
    code = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return code, out, err


def one_line_refusal(capsys, *argv, match=""):
    code, out, err = run_cli(capsys, *argv)
    assert code == 2, (code, err)
    assert err.count("\n") == 1 and err.startswith("phasepose: "), err
    assert "Traceback" not in err and match in err, err
    return err


@pytest.fixture()
def image(tmp_path):
    path = tmp_path / "a.png"
    write_image(path, render(TARGET, Pose(30000, 26000, 0.3, 1.2), (400, 400)))
    return path


def descriptor(tmp_path, name="t.json", **fields):
    body = {"codeDepth": 12, "period": 9, "unit": "µm", **fields}
    path = tmp_path / name
    path.write_text(json.dumps({"MegarenaPattern": body}), encoding="utf-8")
    return path


# -- descriptors ------------------------------------------------------------------------
@pytest.mark.parametrize("roi", [[[1], [2], [3], [4]], [1, 2, None, 4], [1, 2, "x", 4],
                                 [1, 2, True, 4], {"x": 1}, [1, 2, 3], [1e400, 0, 1, 1]])
def test_odd_regions_of_interest_are_one_line(tmp_path, capsys, image, roi):
    path = descriptor(tmp_path, regionOfInterest=roi)
    one_line_refusal(capsys, "measure", image, "--target", path, match="regionOfInterest")


@pytest.mark.parametrize("fields, match", [
    (dict(codeDepth=[12]), "codeDepth must be an integer"),
    (dict(codeDepth=10**400), "not supported"),
    (dict(period=10**400), "period"),
    (dict(period={"a": 1}), "period must be a number"),
    (dict(unit=["µm"]), "unit must be a string"),
    (dict(dotSize=[]), "dotSize"),
    (dict(description=[1, 2]), "text"),
])
def test_odd_fields_are_one_line(tmp_path, capsys, image, fields, match):
    path = descriptor(tmp_path, **fields)
    one_line_refusal(capsys, "measure", image, "--target", path, match=match)


def test_deep_and_huge_descriptors_are_one_line(tmp_path, capsys, image):
    deep = tmp_path / "deep.json"
    deep.write_text("[" * 100000 + "]" * 100000)
    one_line_refusal(capsys, "measure", image, "--target", deep, match="nested")
    nested = descriptor(tmp_path, "nested.json", extra=json.loads("[" * 200 + "]" * 200))
    one_line_refusal(capsys, "measure", image, "--target", nested, match="nested")
    big = tmp_path / "big.json"
    big.write_text(json.dumps({"MegarenaPattern": {"codeDepth": 12, "period": 9, "unit": "µm",
                                                   "blob": "x" * (2 << 20)}}))
    one_line_refusal(capsys, "measure", image, "--target", big, match="bytes")
    digits = tmp_path / "digits.json"
    digits.write_text('{"MegarenaPattern": {"codeDepth": 1' + "0" * 5000 + "}}")
    one_line_refusal(capsys, "measure", image, "--target", digits, match="not valid JSON")


def test_a_device_or_a_link_to_it_as_descriptor_is_refused(tmp_path, capsys, image):
    link = tmp_path / "zero.json"
    link.symlink_to("/dev/zero")
    for target in ("/dev/zero", link):
        one_line_refusal(capsys, "measure", image, "--target", target, match="character device")
    one_line_refusal(capsys, "measure", image, "--target", tmp_path, match="folder")


def test_kept_descriptor_keys_still_round_trip(tmp_path):
    path = descriptor(tmp_path, regionOfInterest=[0, 0, 3000, 2000], custom={"a": [1, {"b": 2}]},
                      codeSize=12)
    target = Target.load(path)
    assert target.region_of_interest == (0.0, 0.0, 3000.0, 2000.0)
    assert target.to_descriptor()["MegarenaPattern"]["custom"] == {"a": [1, {"b": 2}]}


# -- guarded output ----------------------------------------------------------------------
def test_writing_into_a_missing_or_non_folder_is_one_line(tmp_path, capsys, image):
    (tmp_path / "file").write_text("x")
    bad = tmp_path / "file" / "out.png"
    one_line_refusal(capsys, "inspect", image, *TARGET_ARGS, "-o", bad, match="not a folder")
    one_line_refusal(capsys, "render", *TARGET_ARGS, *RENDER, "--size", "64x64", "-o", bad,
                     match="not a folder")
    one_line_refusal(capsys, "generate", *TARGET_ARGS, "--region", "0", "0", "100", "100",
                     "-o", tmp_path / "no" / "t.svg", match="does not exist")
    one_line_refusal(capsys, "experiment", "resolution", "--trials", "1", "--out",
                     tmp_path / "file" / "e", match="cannot make folder")
    one_line_refusal(capsys, "inspect", image, *TARGET_ARGS, "-o", tmp_path, match="folder")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.png", "file"]


def test_plot_of_a_folder_and_into_a_bad_place_is_one_line(tmp_path, capsys, image):
    csv = tmp_path / "run.csv"
    assert run_cli(capsys, "measure", image, *TARGET_ARGS, "--csv", csv, "--jobs", "1")[0] == 0
    one_line_refusal(capsys, "plot", tmp_path, match="is a folder, not a table")
    (tmp_path / "file").write_text("x")
    one_line_refusal(capsys, "plot", csv, "-o", tmp_path / "file" / "p.png", match="not a folder")
    one_line_refusal(capsys, "plot", csv, "-o", csv, match="the table to draw")
    assert run_cli(capsys, "plot", csv, "-o", tmp_path / "p.png")[0] == 0


def test_a_full_disk_on_the_sidecar_is_one_line_and_keeps_the_old_one(tmp_path, capsys,
                                                                      monkeypatch):
    import phasepose.target as target_module

    out = tmp_path / "r.png"
    args = ["render", *TARGET_ARGS, *RENDER, "--size", "64x64", "-o", out]
    assert run_cli(capsys, *args)[0] == 0
    before = (tmp_path / "r.json").read_bytes()
    real = target_module.atomic_write

    def full(path, data):
        if str(path).endswith(".json"):
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(path))
        real(path, data)

    monkeypatch.setattr(target_module, "atomic_write", full)
    one_line_refusal(capsys, *args, "--seed", "3", match="No space left on device")
    assert (tmp_path / "r.json").read_bytes() == before


def test_a_full_disk_on_a_figure_is_one_line(tmp_path, capsys, image, monkeypatch):
    import phasepose.target as target_module

    def full(path, data):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(path))

    monkeypatch.setattr(target_module, "atomic_write", full)
    one_line_refusal(capsys, "inspect", image, *TARGET_ARGS, "-o", tmp_path / "i.png",
                     match="No space left on device")
    assert not (tmp_path / "i.png").exists()


def test_render_refuses_huge_sizes_before_allocating(tmp_path, capsys):
    one_line_refusal(capsys, "render", *TARGET_ARGS, *RENDER, "--size", "100000x100000",
                     "-o", tmp_path / "big.png", match="above the limit")
    with pytest.raises(ValueError, match="above the limit"):
        render(TARGET, Pose(30000, 26000, 0.3, 1.2), (100000, 100000))
    assert list(tmp_path.iterdir()) == []


def test_render_does_not_overwrite_its_target_descriptor(tmp_path, capsys):
    target = descriptor(tmp_path, "X.json")
    text = target.read_text(encoding="utf-8")
    one_line_refusal(capsys, "render", "--target", target, *RENDER, "--size", "64x64",
                     "-o", tmp_path / "X.png", match="--target descriptor")
    assert target.read_text(encoding="utf-8") == text
    assert not (tmp_path / "X.png").exists()
    code, out, err = run_cli(capsys, "render", "--target", target, *RENDER, "--size", "64x64",
                             "-o", tmp_path / "frame.png")
    assert code == 0 and "frame.json" in out
    truth = json.loads((tmp_path / "frame.json").read_text(encoding="utf-8"))
    assert truth["x"] == 30000 and truth["target"]["MegarenaPattern"]["codeDepth"] == 12


def test_render_help_documents_the_sidecar_and_mirrored(capsys):
    with pytest.raises(SystemExit):
        main(["render", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    assert "OUT.json" in text and "--target descriptor (refused)" in text
    assert "x and y exchanged" in text


def test_helps_say_what_every_option_does(capsys):
    for command, option in (("render", "--mirrored"), ("inspect", "--polarity"),
                            ("bench", "--seed"), ("inspect", "-o")):
        with pytest.raises(SystemExit):
            main([command, "--help"])
        text = capsys.readouterr().out
        line = next(ln for ln in text.splitlines() if ln.strip().startswith(option))
        rest = text[text.index(line):].splitlines()
        assert len(" ".join(rest[:2]).split()) > 4, (command, option, rest[:2])
    with pytest.raises(SystemExit):
        main(["inspect", "--help"])
    assert "-inspect.png" in capsys.readouterr().out


def test_inspect_writes_its_default_name_beside_the_image(tmp_path, capsys, image):
    code, out, err = run_cli(capsys, "inspect", image, *TARGET_ARGS)
    assert code == 0
    assert (tmp_path / "a-inspect.png").is_file()
    one_line_refusal(capsys, "inspect", image, *TARGET_ARGS, "-o", image,
                     match="an input of this command")


def test_generate_of_a_whole_target_svg_names_the_region_option(tmp_path, capsys):
    err = one_line_refusal(capsys, "generate", *TARGET_ARGS, "-o", tmp_path / "t.svg",
                           match="--region X Y W H")
    assert "µm" in err
    assert run_cli(capsys, "generate", *TARGET_ARGS, "--region", "0", "0", "2000", "2000",
                   "-o", tmp_path / "t.svg")[0] == 0


def test_readme_generate_lines_work(tmp_path, capsys):
    from pathlib import Path

    readme = (Path(__file__).resolve().parents[1] / "README.md").read_text(encoding="utf-8")
    lines = [ln.split("#")[0].split() for ln in readme.splitlines()
             if ln.startswith("phasepose generate")]
    assert lines
    for words in lines:
        out = tmp_path / Path(words[words.index("-o") + 1]).name
        words[words.index("-o") + 1] = str(out)
        if out.suffix in (".gds", ".oas"):
            pytest.importorskip("gdstk")
        assert run_cli(capsys, *words[1:])[0] == 0, words
        assert out.stat().st_size > 0


def test_an_experiment_whose_every_trial_fails_exits_non_zero(tmp_path, capsys):
    code, out, err = run_cli(capsys, "experiment", "resolution", "--size", "128",
                             "--trials", "1", "--workers", "1", "--out", tmp_path / "e")
    assert code == 1
    lines = [ln for ln in err.splitlines() if ln.startswith("phasepose")]
    assert len(lines) == 1 and "no trial" in lines[0] and "--size 128" in lines[0]
    assert "Warning" not in err


def test_offset_labels_never_say_the_unit_twice():
    from phasepose.plots import offset_label

    assert offset_label("x", 4999.998, "µm", "µm") == "x − 4999.998 (µm)"
    assert offset_label("x", 4999.998, "µm", "nm") == "x − 4999.998 µm (nm)"
    assert offset_label("θ", 0.0, "rad", "µrad") == "θ (µrad)"


def test_campaign_plot_labels(tmp_path):
    pytest.importorskip("matplotlib")
    from phasepose.campaign import measurement_row
    from phasepose.detector import Detector
    from phasepose.plots import campaign_figure

    det = Detector(TARGET)
    rows = [measurement_row("a.png", i, float(i),
                            det.measure(render(TARGET, Pose(30000 + 0.01 * i, 26000, 0.3, 1.2),
                                               (400, 400)))) for i in range(3)]
    fig = campaign_figure(rows)
    labels = [ax.get_ylabel() for ax in fig.axes] + [ax.get_xlabel() for ax in fig.axes]
    assert any(lb.startswith("x − 30000") for lb in labels)
    assert not any("µm (µm)" in lb or "µm  (µm)" in lb for lb in labels), labels


def test_inspect_legend_is_outside_the_image(tmp_path, image):
    pytest.importorskip("matplotlib")
    from phasepose.detector import Detector
    from phasepose.explain import explain
    from phasepose.io import read_image
    from phasepose.plots import inspection_figure

    fig = inspection_figure(explain(Detector(TARGET), read_image(image)))
    ax = fig.axes[0]
    legend = ax.get_legend()
    assert legend is not None
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    canvas = FigureCanvasAgg(fig)
    canvas.draw()
    box = legend.get_window_extent(canvas.get_renderer())
    image_box = ax.get_window_extent(canvas.get_renderer())
    assert box.y1 <= image_box.y0 + 1  # below the picture, not over it
    np.testing.assert_array_less(0, box.width)


def test_inspect_of_an_exact_image_draws_its_thumbnail(image):
    """An exact rendered image has a black background: the ratio is infinite, the panel
    shows the dot intensity instead of "no dot in view"."""
    pytest.importorskip("matplotlib")
    from phasepose.detector import Detector
    from phasepose.explain import explain
    from phasepose.io import read_image
    from phasepose.plots import inspection_figure

    fig = inspection_figure(explain(Detector(TARGET), read_image(image)))
    panel = next(ax for ax in fig.axes if ax.get_title().startswith("(e)"))
    assert panel.images, "the thumbnail panel is empty"
