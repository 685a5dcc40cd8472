"""One configuration: DetectorConfig and IntegrityPolicy, from the API, the CLI and campaigns."""

import json
import math

import pytest

import phasepose
from phasepose import Detector, DetectorConfig, IntegrityPolicy, Pose, Target
from phasepose.cli import main
from phasepose.io import write_image
from phasepose.simulator import render

TARGET = Target(bits=12, period=9.0)
POSE = Pose(x=20013.7, y=30007.2, theta=0.41, pixel_size=9.0 / 11.0)


def test_public_names_import_from_the_package():
    for name in ("Target", "Detector", "Measurement", "Pose", "render", "read_image", "export",
                 "run_campaign", "DetectorConfig", "IntegrityPolicy"):
        assert name in phasepose.__all__ and getattr(phasepose, name) is not None


def test_config_round_trips_through_plain_data():
    cfg = DetectorConfig(mirrored=True, polarity="dark", bandwidth=0.2, period_range=(5, 30),
                         phase_model="cubic", profile=True, refine=False, max_step=0.3,
                         policy=IntegrityPolicy(min_margin=15.0, min_extra_bits=2))
    data = json.loads(json.dumps(cfg.to_dict()))
    assert DetectorConfig.from_dict(data) == cfg
    assert DetectorConfig.from_dict({}) == DetectorConfig()


@pytest.mark.parametrize("options, message", [
    ({"polarity": "grey"}, "polarity"),
    ({"bandwidth": 0.9}, "bandwidth"),
    ({"bandwidth": math.nan}, "bandwidth"),
    ({"period_range": (40, 4)}, "period range"),
    ({"period_range": "4-40"}, "period range"),
    ({"phase_model": "spline"}, "phase model"),
    ({"max_step": 0.5}, "max_step"),
    ({"mirrored": "yes"}, "mirrored"),
    ({"policy": {"min_margin": 12}}, "policy"),
])
def test_bad_options_are_refused_with_their_name(options, message):
    with pytest.raises(ValueError, match=message):
        DetectorConfig(**options)
    with pytest.raises(ValueError, match=message):
        Detector(TARGET, **options)


@pytest.mark.parametrize("options, message", [
    ({"min_margin": -1.0}, "min_margin"),
    ({"min_margin": math.inf}, "min_margin"),
    ({"min_extra_bits": 1.5}, "min_extra_bits"),
    ({"min_extra_bits": -1}, "min_extra_bits"),
    ({"max_fit_rms": 0.0}, "max_fit_rms"),
])
def test_bad_thresholds_are_refused_with_their_name(options, message):
    with pytest.raises(ValueError, match=message):
        IntegrityPolicy(**options)


def test_unknown_options_are_named():
    with pytest.raises(ValueError, match="unknown detector option.*colour"):
        Detector(TARGET, colour="red")
    with pytest.raises(ValueError, match="unknown detector option.*colour"):
        DetectorConfig.from_dict({"colour": "red"})
    with pytest.raises(ValueError, match="unknown integrity threshold.*margin"):
        DetectorConfig.from_dict({"policy": {"margin": 3}})


def test_options_given_one_by_one_override_the_config():
    det = Detector(TARGET, DetectorConfig(profile=True), refine=False)
    assert det.config == DetectorConfig(profile=True, refine=False)
    assert det.mirrored is False and det.policy == IntegrityPolicy()


def test_the_policy_decides_valid():
    # The same image is valid under the default margin and refused when the
    # least margin asked for exceeds the one it has: the knob reaches the rule.
    image = render(TARGET, POSE, (512, 512))
    m = Detector(TARGET, refine=False).measure(image)
    assert m.valid and abs(m.x - POSE.x) < 1e-3
    margin = min(c.margin for c in m.bits)
    strict = Detector(TARGET, refine=False, policy=IntegrityPolicy(min_margin=margin + 1))
    refused = strict.measure(image)
    assert not refused.valid and "not conclusive" in refused.reason
    decided = min(c.decided for c in m.bits)
    extra = decided - TARGET.bits + 1
    fewer = Detector(TARGET, refine=False, policy=IntegrityPolicy(min_extra_bits=extra))
    assert "needed" in fewer.measure(image).reason


@pytest.fixture
def frame(tmp_path):
    path = tmp_path / "f.png"
    write_image(path, render(TARGET, POSE, (512, 512)))
    return path


TARGET_ARGS = ["--bits", "12", "--period", "9"]


def test_cli_options_reach_the_detector(frame, capsys):
    # --no-refine and the plane model change the measured digits (the bias
    # correction and the distortion terms), not the decoded position.
    results = {}
    for extra in ([], ["--no-refine"], ["--phase-model", "plane", "--bandwidth", "0.3"]):
        assert main(["measure", str(frame), *TARGET_ARGS, "--json", *extra]) == 0
        row = json.loads(capsys.readouterr().out)
        assert row["valid"] and abs(row["x"] - POSE.x) < 0.01
        results[tuple(extra)] = row["x"]
    assert len(set(results.values())) == 3
    assert main(["measure", str(frame), *TARGET_ARGS, "--json", "--min-margin", "1000"]) == 1
    row = json.loads(capsys.readouterr().out)
    assert not row["valid"] and "not conclusive" in row["reason"]


@pytest.mark.parametrize("extra, message", [
    (["--bandwidth", "2"], "bandwidth"),
    (["--min-margin", "-3"], "min_margin"),
    (["--extra-bits", "-1"], "min_extra_bits"),
    (["--period-range", "40", "4"], "period range"),
    (["--phase-model", "spline"], "phase-model"),
])
def test_cli_bad_detector_options_are_one_line(frame, capsys, extra, message):
    assert main(["measure", str(frame), *TARGET_ARGS, *extra]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and message in err


def test_campaign_settings_record_every_option(frame, tmp_path):
    table = tmp_path / "run.csv"
    assert main(["measure", str(frame), *TARGET_ARGS, "--csv", str(table), "--jobs", "1",
                 "--no-refine", "--min-margin", "14"]) == 0
    record = json.loads((tmp_path / "run.csv.settings.json").read_text(encoding="utf-8"))
    cfg = DetectorConfig.from_dict(record["detector"])
    assert cfg == DetectorConfig(refine=False, policy=IntegrityPolicy(min_margin=14.0))
    assert record["target"]["MegarenaPattern"]["codeDepth"] == 12


def test_detector_pickles_with_its_config():
    import pickle

    det = Detector(TARGET, refine=False, phase_model="plane")
    back = pickle.loads(pickle.dumps(det))
    assert back.config == det.config and back.target == det.target
    image = render(TARGET, POSE, (512, 512))
    m = det.measure(image)
    assert m.valid and back.measure(image).to_dict() == m.to_dict()   # NaN ratios: by value
