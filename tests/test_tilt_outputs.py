"""Where the user sees the 6-DoF pose (issue 13 item 4, SPEC section 6): the campaign
tables' columns, plot --tilt, inspect's perspective lattice, the tilt experiment, the
Measurement's fields from numpy, and the JSON keys of measure --json."""

import csv
import json
import math

import numpy as np
import pytest

from phasepose import Detector, Target
from phasepose.camera import Camera, TiltedPose, rotation_from_rvec
from phasepose.cli import main
from phasepose.io import write_image
from phasepose.measurement import Measurement
from phasepose.simulator import render
from phasepose.tables import COLUMNS, POSE_COLUMNS, CsvTable, measurement_row, read_table

SMALL = Target(bits=6, period=9.0)
SHAPE = (256, 288)
POSE = TiltedPose(800.0, 700.0, 0.6, 0.9, 0.35, -0.3)
FOCAL = 2000.0
TARGET_OPTIONS = ["--bits", "6", "--period", "9"]
PINHOLE = Camera(FOCAL)


def _write(path, pose=POSE, camera=PINHOLE):
    image = render(SMALL, pose, SHAPE, camera=camera)
    write_image(path, np.rint(image * 65535).astype(np.uint16), bit_depth=16)
    return path


def _header(path):
    with open(path, newline="", encoding="utf-8") as fh:
        return tuple(next(csv.reader(fh)))


@pytest.fixture(scope="module")
def tilted(tmp_path_factory):
    folder = tmp_path_factory.mktemp("tilted")
    a = _write(folder / "a.png")
    b = _write(folder / "b.png", TiltedPose(820.0, 690.0, 0.62, 0.9, 0.3, -0.25))
    junk = folder / "c.png"
    junk.write_bytes(b"not an image")
    return folder, [a, b, junk]


# -- the tables' columns -----------------------------------------------------------------
def test_pose_columns_are_spec_keys_flattened():
    assert POSE_COLUMNS[:6] == ("rvec_x", "rvec_y", "rvec_z", "tvec_x", "tvec_y", "tvec_z")
    for key in ("tilt", "ambiguous", "rvec_alt_x", "rvec_alt_z", "u_rvec_y", "u_tilt"):
        assert key in POSE_COLUMNS
    assert not set(POSE_COLUMNS) & set(COLUMNS)


def test_campaign_tables_with_a_camera_hold_the_6dof_pose(tilted, tmp_path, capsys):
    folder, files = tilted
    out_csv, out_pq = tmp_path / "t.csv", tmp_path / "t.parquet"
    tables = ["--csv", str(out_csv)]
    if _has_pyarrow():
        tables += ["--parquet", str(out_pq)]
    code = main(["measure", *map(str, files), *TARGET_OPTIONS, "--focal-px", str(FOCAL),
                 *tables, "--jobs", "1"])
    capsys.readouterr()
    assert code == 2  # the junk file is unreadable; the others are measured
    assert _header(out_csv) == COLUMNS + POSE_COLUMNS
    m = Detector(SMALL, camera=Camera(FOCAL)).measure(render(SMALL, POSE, SHAPE,
                                                             camera=Camera(FOCAL)))
    for path in [out_csv] + ([out_pq] if _has_pyarrow() else []):
        rows = {r["file"].rsplit("/", 1)[-1]: r for r in read_table(path)}
        a, junk = rows["a.png"], rows["c.png"]
        assert a["valid"] and not junk["valid"]
        # The CSV reads back every float exactly; the image is the 16-bit file's.
        got = np.array([a[f"rvec_{c}"] for c in "xyz"])
        assert np.abs(got - np.array(m.rvec)).max() < 1e-6
        assert _rotation_error(got, POSE.rotation) < 1e-3
        t_true = POSE.translation(Camera(FOCAL))
        t_got = np.array([a[f"tvec_{c}"] for c in "xyz"])
        assert np.linalg.norm(t_got - t_true) < 1e-3 * np.linalg.norm(t_true)
        assert abs(a["tilt"] - POSE.tilt) < 1e-3 and a["ambiguous"] is False
        assert all(a[c] is not None for c in POSE_COLUMNS)
        assert all(junk[c] is None for c in POSE_COLUMNS)
    # Resuming the same command measures nothing again and keeps the columns.
    code = main(["measure", *map(str, files), *TARGET_OPTIONS, "--focal-px", str(FOCAL),
                 *tables, "--jobs", "1"])
    capsys.readouterr()
    assert _header(out_csv) == COLUMNS + POSE_COLUMNS and len(read_table(out_csv)) == 3


def test_telecentric_table_has_no_depth(tilted, tmp_path, capsys):
    folder = tilted[0]
    path = _write(folder / "tele.png", camera=Camera(math.inf))
    out = tmp_path / "tele.csv"
    code = main(["measure", str(path), *TARGET_OPTIONS, "--focal-px", "inf", "--csv", str(out),
                 "--jobs", "1"])
    capsys.readouterr()
    (row,) = read_table(out)
    assert code == 0 and row["valid"] and row["ambiguous"] is True
    assert row["tvec_z"] is None and row["tvec_alt_z"] is None and row["u_tvec_z"] is None
    assert row["tvec_x"] is not None and abs(row["tilt"] - POSE.tilt) < 3e-3
    best = min(_rotation_error([row[f"{k}_{c}"] for c in "xyz"], POSE.rotation)
               for k in ("rvec", "rvec_alt"))
    assert best < 1e-3
    # The line measure prints says the tilt and the ambiguity too.
    assert main(["measure", str(path), *TARGET_OPTIONS, "--focal-px", "inf", "--jobs",
                 "1"]) == 0
    line = capsys.readouterr().out.strip()
    assert f"tilt = {row['tilt']:.6f} rad" in line and ", -) µm" in line
    assert line.endswith("ambiguous (see rvec_alt in --json)")


def test_tables_without_a_camera_keep_their_columns(tilted, tmp_path, capsys):
    folder, files = tilted
    out = tmp_path / "plain.csv"
    main(["measure", str(files[0]), *TARGET_OPTIONS, "--csv", str(out), "--jobs", "1"])
    capsys.readouterr()
    assert _header(out) == COLUMNS
    (row,) = read_table(out)
    assert "tilt" not in row and "rvec_x" not in row


def test_a_table_written_without_the_columns_gains_them(tmp_path):
    # A table of the columns of before (no camera), then rows with a 6-DoF pose:
    # the table is rewritten with the new columns, its old rows kept, their cells empty.
    cam = Camera(FOCAL)
    plain = Detector(SMALL).measure(render(SMALL, POSE.planar, SHAPE))
    tilted = Detector(SMALL, camera=cam).measure(render(SMALL, POSE, SHAPE, camera=cam))
    path = tmp_path / "old.csv"
    t = CsvTable(path)
    t.append(measurement_row("old.png", 0, 1.0, plain))
    t.close()
    before = path.read_bytes()
    assert _header(path) == COLUMNS
    t = CsvTable(path)
    assert t.columns == COLUMNS and t.rows_written == 1
    t.append(measurement_row("new.png", 0, 2.0, tilted))
    t.close()
    assert _header(path) == COLUMNS + POSE_COLUMNS
    old, new = read_table(path)
    assert old["x"] == plain.x and all(old[c] is None for c in POSE_COLUMNS)
    assert (new["rvec_x"], new["rvec_y"], new["rvec_z"]) == tilted.rvec
    assert new["u_tilt"] == tilted.u_tilt
    # Every old row's fields are as they were written.
    old_line = before.splitlines()[1].decode()
    assert path.read_bytes().splitlines()[1].decode() == old_line + "," * len(POSE_COLUMNS)
    # Reopened, the table knows its columns and resumes.
    t = CsvTable(path)
    assert t.columns == COLUMNS + POSE_COLUMNS and set(t.done) == {("old.png", 0),
                                                                    ("new.png", 0)}
    t.close()
    if _has_pyarrow():
        from phasepose.tables import ParquetTable

        pq_path = tmp_path / "old.parquet"
        p = ParquetTable(pq_path)
        p.append(measurement_row("old.png", 0, 1.0, plain))
        p.close()
        assert "tilt" not in read_table(pq_path)[0]
        p = ParquetTable(pq_path)
        p.append(measurement_row("new.png", 0, 2.0, tilted))
        p.close()
        old, new = read_table(pq_path)
        assert old["tilt"] is None and old["x"] == plain.x
        assert (new["rvec_x"], new["rvec_y"], new["rvec_z"]) == tilted.rvec


def test_a_damaged_6dof_cell_is_dropped_and_named(tmp_path):
    cam = Camera(FOCAL)
    m = Detector(SMALL, camera=cam).measure(render(SMALL, POSE, SHAPE, camera=cam))
    path = tmp_path / "t.csv"
    t = CsvTable(path)
    t.append(measurement_row("a.png", 0, 1.0, m))
    t.append(measurement_row("b.png", 0, 2.0, m))
    t.close()
    lines = path.read_text(encoding="utf-8").splitlines()
    cells = lines[1].split(",")
    cells[COLUMNS.__len__() + POSE_COLUMNS.index("ambiguous")] = "maybe"
    lines[1] = ",".join(cells)
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    said = []
    rows = read_table(path, on_drop=said.append)
    assert [r["file"] for r in rows] == ["b.png"]
    assert len(said) == 1 and "ambiguous is not True or False" in said[0]


# -- plot --tilt -------------------------------------------------------------------------------
def test_plot_tilt_draws_a_camera_table_and_refuses_one_without(tilted, tmp_path, capsys):
    pytest.importorskip("matplotlib")
    folder, files = tilted
    table = tmp_path / "t.csv"
    main(["measure", *map(str, files[:2]), *TARGET_OPTIONS, "--focal-px", str(FOCAL),
          "--csv", str(table), "--jobs", "1"])
    from phasepose.plots import tilt_series

    rows = read_table(table)
    s = tilt_series(rows)
    assert np.array_equal(s["tilt"], [r["tilt"] for r in rows])
    assert np.array_equal(s["u_rvec"][2], [r["u_rvec_z"] for r in rows])
    png = tmp_path / "tilt.png"
    capsys.readouterr()
    assert main(["plot", str(table), "--tilt", "-o", str(png)]) == 0
    assert png.read_bytes()[:4] == b"\x89PNG"
    plain = tmp_path / "plain.csv"
    main(["measure", str(files[0]), *TARGET_OPTIONS, "--csv", str(plain), "--jobs", "1"])
    capsys.readouterr()
    assert main(["plot", str(plain), "--tilt", "-o", str(tmp_path / "no.png")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "no 6-DoF columns" in err and "--focal-px" in err
    assert not (tmp_path / "no.png").exists()


# -- inspect: the perspective lattice -------------------------------------------------------
@pytest.mark.parametrize("focal, mirrored", [(FOCAL, False), (1500.0, True), (math.inf, False)])
def test_inspect_draws_the_fitted_perspective_lattice_on_the_dots(focal, mirrored):
    from phasepose.explain import explain

    cam = Camera(focal)
    pose = TiltedPose(800.0, 700.0, -2.2, 0.9, -0.3, 0.4, mirrored)
    image = render(SMALL, pose, SHAPE, camera=cam)
    ex = explain(Detector(SMALL, mirrored=mirrored, camera=cam), image)
    assert ex.measurement.valid
    pl = ex.perspective
    assert pl is not None and pl.present.sum() > 200
    # The lattice of the fitted pose is the true one to a small fraction of a pixel ...
    u, v = pose.to_image(pl.cols * SMALL.period, pl.rows * SMALL.period, SHAPE, cam)
    assert np.hypot(pl.u - u, pl.v - v).max() < 0.05
    # ... its dots are on the image's dots, its missing dots on the background.
    grey = image[np.rint(pl.v).astype(int), np.rint(pl.u).astype(int)]
    assert grey[pl.present].min() > 0.5 and grey[~pl.present].max() < 0.5
    assert np.array_equal(pl.present, SMALL.dot_present(pl.rows, pl.cols))
    # The thumbnails are read along the projective model: every site in view is
    # sampled, and the global cell they form is the code's.
    th = ex.thumbnails
    assert (th.n_fg > 0).sum() > 200 and ex.cell.score > 0.9


def test_inspect_command_with_a_focal_length(tilted, tmp_path, capsys):
    pytest.importorskip("matplotlib")
    folder, files = tilted
    out = tmp_path / "a-inspect.png"
    assert main(["inspect", str(files[0]), *TARGET_OPTIONS, "--focal-px", str(FOCAL), "-o",
                 str(out)]) == 0
    assert out.read_bytes()[:4] == b"\x89PNG"


def test_no_perspective_lattice_without_a_camera():
    from phasepose.explain import explain

    ex = explain(Detector(SMALL), render(SMALL, POSE.planar, SHAPE))
    assert ex.measurement.valid and ex.perspective is None


# -- the tilt experiment ------------------------------------------------------------------
def test_tilt_experiment_small(tmp_path):
    """At 320 px (8 px per period) every lens decodes and is right up to 40 degrees, and
    no view is ever wrong and valid."""
    from phasepose.experiments import run
    from phasepose.experiments.runner import read_rows
    from phasepose.experiments.tilt import FOCALS_PX, TILTS_DEG

    s = run("tilt", trials=1, seed=1, size=320, out=tmp_path, workers=1, progress=False)
    rows = read_rows(tmp_path / "tilt.csv")
    assert len(rows) == len(FOCALS_PX) * len(TILTS_DEG)
    assert s.figures["wrong_valid"] == 0 and not s.critical
    for r in rows:
        if r["tilt_deg"] <= 40:
            assert r["right"], r
            # Face on, the tilt is read from the second order of the foreshortening
            # (cos t = 1 - t^2 / 2): millirad where the tilted views are at 1e-4.
            bound = 2e-3 if r["tilt_deg"] else 1e-2
            assert r["rot_err_right"] < bound and abs(r["tilt_err"]) < bound, r
            if math.isinf(r["focal_px"]):
                assert r["ambiguous"]
            elif r["tilt_deg"] >= 20:
                assert not r["ambiguous"] and r["t_rel"] < 1e-3, r
    for lens in s.figures["lenses"].values():
        assert lens["all_right_up_to"] >= 40
    assert (tmp_path / "tilt.md").read_text().startswith("# Tilt")


# -- the Measurement's fields, numpy in and out ----------------------------------------------
def test_measurement_6dof_fields_from_numpy():
    m = Measurement(found=True, valid=True, rvec=np.array([[0.1], [0.2], [0.3]]),
                    tvec=np.array([1.0, 2.0, 300.0], dtype=np.float32), tilt=np.float64(0.2),
                    ambiguous=np.bool_(True), rvec_alt=[0.0, 0.0, 0.0], camera=Camera(FOCAL))
    assert m.rvec == (0.1, 0.2, 0.3) and all(type(x) is float for x in m.rvec)
    assert m.tvec == (1.0, 2.0, 300.0) and m.ambiguous is True and type(m.tilt) is float
    assert np.allclose(m.rotation, rotation_from_rvec([0.1, 0.2, 0.3]))
    assert np.array_equal(m.rotation_alt, np.eye(3))
    d = json.loads(json.dumps(m.to_dict()))
    assert d["rvec"] == [0.1, 0.2, 0.3] and d["ambiguous"] is True
    assert m == Measurement(found=True, valid=True, rvec=(0.1, 0.2, 0.3),
                            tvec=(1.0, 2.0, 300.0), tilt=0.2, ambiguous=True,
                            rvec_alt=(0.0, 0.0, 0.0))
    assert Measurement(found=False, valid=False).rotation is None
    with pytest.raises(ValueError, match="rvec must have 3 components"):
        Measurement(found=True, valid=True, rvec=np.zeros(4))


def test_measured_pose_projects_the_target_as_imaged():
    cam = Camera(FOCAL)
    m = Detector(SMALL, camera=cam).measure(render(SMALL, POSE, SHAPE, camera=cam))
    pts = np.array([[700.0, 650.0, 0.0], [900.0, 760.0, 0.0]])
    cam_pts = pts @ m.rotation.T + np.asarray(m.tvec)
    uv = cam_pts[:, :2] / cam_pts[:, 2:] * FOCAL + np.array([(SHAPE[1] - 1) / 2,
                                                             (SHAPE[0] - 1) / 2])
    u, v = POSE.to_image(pts[:, 0], pts[:, 1], SHAPE, cam)
    assert np.abs(uv - np.column_stack([u, v])).max() < 0.05


# -- measure --json: the keys of SPEC section 6 -------------------------------------------
def test_measure_json_has_the_keys_of_spec_section_6(tilted, capsys):
    folder, files = tilted
    spec_keys = {"rvec", "tvec", "tilt", "ambiguous", "rvec_alt"}
    assert main(["measure", str(files[0]), *TARGET_OPTIONS, "--focal-px", str(FOCAL),
                 "--json", "--jobs", "1"]) == 0
    row = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert spec_keys <= set(row)
    assert all(len(row[k]) == 3 and all(isinstance(x, float) for x in row[k])
               for k in ("rvec", "tvec", "rvec_alt"))
    assert isinstance(row["tilt"], float) and 0 <= row["tilt"] < math.pi / 2
    assert row["ambiguous"] is False
    tele = _write(folder / "tele-json.png", camera=Camera(math.inf))
    assert main(["measure", str(tele), *TARGET_OPTIONS, "--focal-px", "inf", "--json",
                 "--jobs", "1"]) == 0
    row = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert row["tvec"][2] is None and row["ambiguous"] is True and spec_keys <= set(row)
    # A frame of a camera campaign that is not measured has the keys too, empty.
    from phasepose.campaign import FrameWork, measure_frame
    from phasepose.campaign.sources import expand_inputs, FrameSource

    work = FrameWork(Detector(SMALL, camera=Camera(FOCAL)))
    (task,) = list(FrameSource(expand_inputs([str(files[2])])))
    row, _ = measure_frame(work, task)
    assert not row["valid"] and spec_keys <= set(row) and row["rvec"] is None
    row, _ = measure_frame(FrameWork(Detector(SMALL)), task)
    assert not spec_keys & set(row)


def _rotation_error(rvec, rot) -> float:
    rel = rotation_from_rvec(rvec) @ rot.T
    return math.acos(max(-1.0, min(1.0, (np.trace(rel) - 1) / 2)))


def _has_pyarrow() -> bool:
    try:
        import pyarrow.parquet  # noqa: F401
    except ImportError:
        return False
    return True
