"""`echolock.simulate` against `echolock simulate` for the same configuration."""

import json
import tomllib

import numpy as np
import pytest

import echolock
from conftest import assert_columns_equal, read_csv


def toml_text(d, prefix=""):
    """A two-level config dict as TOML (what the command line reads)."""
    out = []
    for section, keys in d.items():
        out.append(f"[{section}]")
        for k, v in keys.items():
            out.append(f"{k} = {json.dumps(v)}")
    return "\n".join(out) + "\n"


def without_wall(summary):
    s = dict(summary)
    s.pop("wall_seconds")
    return s


def test_default_summary_is_the_cli_default(cli_json, tmp_path):
    want = cli_json("simulate", "--json", "--no-figures", "--no-series", "--out", tmp_path)
    sim = echolock.simulate(series=False)
    assert without_wall(sim.summary) == without_wall(want)
    assert sim.summary["polarisation"] == want["polarisation"]
    assert sim.series is None


CONFIG = {"beam": {"energy_mev": 9.5}, "run": {"duration_s": 12.0, "seed": 7}, "noise": {"count_rate_per_s": 2e6}}


def test_summary_periods_series_config_equal_the_cli(cli_json, tmp_path):
    cfg = tmp_path / "c.toml"
    cfg.write_text(toml_text(CONFIG))
    out = tmp_path / "out"
    want = cli_json("simulate", "--config", cfg, "--json", "--no-figures", "--out", out)
    for config in (CONFIG, cfg, str(cfg)):
        sim = echolock.simulate(config)
        assert without_wall(sim.summary) == without_wall(want)
        assert_columns_equal(sim.periods, read_csv(out / "periods.csv"))
        assert_columns_equal(sim.series, read_csv(out / "timeseries.csv"))
        assert sim.config == tomllib.loads((out / "config.toml").read_text())
    # Without the samples the run steps a period at a time: the same numbers.
    assert without_wall(echolock.simulate(CONFIG, series=False).summary) == without_wall(want)


def test_seed_and_duration_override_as_the_cli(cli_json, tmp_path):
    want = cli_json(
        "simulate", "--seed", 3, "--duration-s", 5, "--json", "--no-figures", "--no-series", "--out", tmp_path
    )
    sim = echolock.simulate(seed=3, duration_s=5, series=False)
    assert without_wall(sim.summary) == without_wall(want)


def test_four_point_summary_equals_the_cli(cli_json, tmp_path):
    config = {"run": {"duration_s": 200.0}, "calibration": {"duration_s": 120.0}}
    cfg = tmp_path / "c.toml"
    cfg.write_text(toml_text(config))
    want = cli_json(
        "simulate", "--method", "four-point", "--config", cfg, "--json", "--no-figures", "--out", tmp_path / "o"
    )
    sim = echolock.simulate(config, method="four-point")
    assert without_wall(sim.summary) == without_wall(want)
    assert_columns_equal(sim.series, read_csv(tmp_path / "o" / "timeseries.csv"))


def test_negative_energy_is_a_value_error_naming_the_key(run_cli, tmp_path):
    cfg = tmp_path / "bad.toml"
    cfg.write_text("[beam]\nenergy_mev = -3\n")
    cli = run_cli("simulate", "--config", cfg, "--out", tmp_path, check=False)
    assert cli.returncode == 2
    with pytest.raises(ValueError) as e:
        echolock.simulate({"beam": {"energy_mev": -3}})
    message = str(e.value)
    assert "`[beam] energy_mev` = -3" in message
    # The command line's message, with the dict named `config` instead of the file.
    assert cli.stderr.strip() == f"echolock: {cfg}: " + message.split(": ", 1)[1]
    with pytest.raises(ValueError, match=r"\[beam\] energy_mev"):
        echolock.simulate(cfg)


def test_other_bad_input():
    with pytest.raises(ValueError, match=r"`\[beam\] energy`: unknown key"):
        echolock.simulate({"beam": {"energy": 8}})
    with pytest.raises(ValueError, match="--duration-s"):
        echolock.simulate(duration_s=-1)
    with pytest.raises(ValueError, match="method"):
        echolock.simulate(method="three-point")
    with pytest.raises(OSError):
        echolock.simulate("/nonexistent/config.toml")


def test_arrays_are_float64_and_own_no_copy():
    sim = echolock.simulate(duration_s=2.0)
    for cols in (sim.periods, sim.series):
        for v in cols.values():
            assert v.dtype == np.float64 and v.ndim == 1
            # The array's memory is the Rust vector's (numpy does not own it: no copy).
            assert not v.flags.owndata
