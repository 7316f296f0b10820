"""The analyses against the command line: fourpoint (CSV), isf, calibrate, response fit,
compare (JSON), read_dy, and the Cramér–Rao bounds."""

import math

import numpy as np
import pytest

import echolock
from conftest import ROOT, assert_columns_equal, plain, read_csv


def test_fourpoint_equals_the_cli_csv(run_cli, facility, tmp_path):
    mat = facility / "mat" / "dy019253.mat"
    run_cli("fourpoint", mat, "--out", tmp_path / "r.csv")
    r = echolock.fourpoint(mat)
    mean = r.pop("mean")
    assert_columns_equal(r, read_csv(tmp_path / "r.csv"))
    assert_columns_equal(mean, read_csv(tmp_path / "r_mean.csv"))
    assert len(r["Pmag"]) == 390


def test_fourpoint_export_and_noise_option(run_cli, facility, tmp_path):
    raw = facility / "dy" / "ASSA_dy018713_raw.csv"
    meta = facility / "dy" / "ASSA_dy018713.json"
    run_cli("fourpoint", "--raw", raw, "--meta", meta, "--noise", "per-set", "--out", tmp_path / "r.csv")
    r = echolock.fourpoint(raw=raw, meta=meta, noise="per-set")
    mean = r.pop("mean")
    assert_columns_equal(r, read_csv(tmp_path / "r.csv"))
    assert_columns_equal(mean, read_csv(tmp_path / "r_mean.csv"))


def test_fourpoint_errors(facility):
    with pytest.raises(OSError):
        echolock.fourpoint(facility / "mat" / "no-such-file.mat")
    with pytest.raises(ValueError, match="--noise"):
        echolock.fourpoint(facility / "mat" / "dy019253.mat", noise="loud")
    with pytest.raises(ValueError, match="nothing to reduce"):
        echolock.fourpoint()


def test_read_dy(facility):
    d = echolock.read_dy(facility / "mat" / "dy019253.mat")
    assert d["ibase_a"].dtype == np.float64
    assert len(d["times_ps"]) == len(d["ibase_a"]) == len(d["polarisation"])
    loop = d["loops"][0]
    assert loop["currents_a"].shape == loop["readings_a"].shape
    assert loop["currents_a"].shape[1] == 4
    assert math.isfinite(d["dk_per_angstrom"])


def isf_files(facility):
    files = sorted((facility / "isf" / "ir111_125K").glob("*.mat"))
    assert files, "no ISF files"
    return files


def test_isf_equals_the_cli_json(cli_json, facility):
    files = isf_files(facility)
    want = cli_json("isf", "--json", *files)
    assert plain(echolock.isf(files)) == want
    want = cli_json("isf", "--json", "--weights", "sigma", "--fix", "c=0.1", *files[:4])
    got = echolock.isf(files[:4], weights="sigma", fix={"c": 0.1})
    assert plain(got) == want
    assert isinstance(got["fits"][0], dict)


def test_isf_bad_options(facility):
    files = isf_files(facility)[:1]
    with pytest.raises(ValueError, match="--model"):
        echolock.isf(files, model="cubic")
    with pytest.raises(ValueError, match="modle"):
        echolock.isf(files, modle="exp")
    with pytest.raises(ValueError, match="results are returned"):
        echolock.isf(files, out="somewhere")


def test_calibrate_equals_the_cli_json(cli_json, facility):
    scan = facility / "calib" / "beam_2021-06-23T10-22-19_scan.csv"
    want = cli_json("calibrate", "--json", "--scan", scan)
    assert echolock.calibrate(scan) == want
    cols = np.loadtxt(scan, delimiter=",", skiprows=1)
    got = echolock.calibrate((cols[:, 0], cols[:, 1]))
    want["scan"] = "<arrays>"
    assert got == want


def test_response_fit_equals_the_cli_json(run_cli, cli_json, tmp_path):
    trace = tmp_path / "t.csv"
    run_cli("response", "measure", "--config", ROOT / "configs" / "response-table1.toml", "--cycles", 20, "--out", trace)
    want = cli_json("response", "fit", "--json", "--trace", trace, "--frequency-hz", 10)
    got = echolock.response_fit(trace, 10.0)
    want.pop("analysis_wall_seconds")
    got.pop("analysis_wall_seconds")
    assert plain(got) == want
    with pytest.raises(ValueError, match="--method"):
        echolock.response_fit(trace, 10.0, method="guess")


def test_compare_equals_the_cli_json(cli_json):
    args = dict(budget_s=60.0, runs=2, method=["spin-rotator"], case=["white-noise"], threads=1)
    want = cli_json(
        "compare", "--json", "--budget-s", 60, "--runs", 2, "--method", "spin-rotator", "--case", "white-noise",
        "--threads", 1,
    )
    got = echolock.compare(**args)
    want.pop("wall_seconds")
    got.pop("wall_seconds")
    assert plain(got) == want


def test_cramer_rao_bounds():
    n, p = 1e6, 0.5
    b = echolock.cramer_rao.poisson_even(n, p)
    r = math.sqrt(1 - p * p)
    assert b["var_polarisation"] == pytest.approx(p * p / (n * (1 / r - 1)), rel=1e-12)
    assert b["var_phase_rad2"] == pytest.approx(1 / (n * (1 - r)), rel=1e-12)
    g = echolock.cramer_rao.gaussian_even(100.0, 1.0, 2.0, 0.5)
    assert g["var_c"] == pytest.approx(0.01)
    s = echolock.cramer_rao.poisson_sawtooth(n, p)
    assert s["var_polarisation"] == pytest.approx(b["var_polarisation"], rel=1e-3)
    free = echolock.cramer_rao.poisson_sawtooth(n, p, rotation_known=False)
    assert free["var_polarisation"] > s["var_polarisation"]


def test_compare_scan_equals_the_cli_json(cli_json, tmp_path):
    cfg = tmp_path / "scan.toml"
    cfg.write_text(
        "[scan]\nspin_echo_times_ps = [0, 20, 60, 150, 400]\npoint_time_s = 20\n"
        "[calibration]\nduration_s = 40\n"
    )
    want = cli_json("compare", "--scan", "--json", "--runs", 2, "--threads", 1, "--config", cfg)
    got = echolock.compare(str(cfg), scan=True, runs=2, threads=1)
    want.pop("wall_seconds")
    got.pop("wall_seconds")
    assert plain(got) == want
    assert {r["method"] for r in got["methods"]} == {"four-point", "spin-rotator"}
    with pytest.raises(ValueError, match="--budget-s"):
        echolock.compare(scan=True, budget_s=100.0)
