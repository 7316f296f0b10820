"""Shared helpers: the `echolock` binary to compare with, scratch folders, the facility data."""

import json
import os
import pathlib
import subprocess

import numpy as np
import pytest

ROOT = pathlib.Path(__file__).resolve().parents[2]
REQUIRE_ENV = "ECHOLOCK_REQUIRE_FACILITY_DATA"


def _target_dir():
    env = os.environ.get("CARGO_TARGET_DIR")
    return pathlib.Path(env) if env else ROOT / "target"


@pytest.fixture(scope="session")
def cli():
    """The `echolock` binary: $ECHOLOCK_BIN (scripts/test sets it), else built here."""
    path = os.environ.get("ECHOLOCK_BIN")
    if not path:
        subprocess.run(
            ["cargo", "build", "--quiet", "-p", "echolock-cli", "--bin", "echolock"],
            cwd=ROOT,
            check=True,
        )
        path = str(_target_dir() / "debug" / "echolock")
    return path


@pytest.fixture()
def run_cli(cli):
    """Run the binary; returns the CompletedProcess (text)."""

    def run(*args, check=True):
        p = subprocess.run([cli, *map(str, args)], capture_output=True, text=True)
        if check and p.returncode != 0:
            raise AssertionError(f"echolock {' '.join(map(str, args))}: {p.stderr}")
        return p

    return run


@pytest.fixture()
def cli_json(run_cli):
    def run(*args):
        return json.loads(run_cli(*args).stdout)

    return run


@pytest.fixture(scope="session")
def facility():
    """`../shared/data/cambridge` beside the repository (as `echolock-testdata` finds it):
    skips when absent, fails when absent and ECHOLOCK_REQUIRE_FACILITY_DATA=1."""
    d = ROOT.parent / "shared" / "data" / "cambridge"
    if (d / "README.md").is_file():
        return d
    if os.environ.get(REQUIRE_ENV) == "1":
        pytest.fail(f"the Cambridge facility data are required ({REQUIRE_ENV}=1) but {d} is absent")
    pytest.skip(f"the Cambridge facility data are not at {d} (set {REQUIRE_ENV}=1 to make this a failure)")


def read_csv(path):
    """A CSV the command wrote, as {column: float64 array} (every value read back exactly)."""
    with open(path) as f:
        header = f.readline().strip().split(",")
        rows = [line.strip().split(",") for line in f if line.strip()]
    return {h: np.array([float(r[k]) for r in rows], dtype=np.float64) for k, h in enumerate(header)}


def plain(v):
    """numpy arrays as lists, recursively (to compare with `json.loads` of the command)."""
    if isinstance(v, np.ndarray):
        return v.tolist()
    if isinstance(v, dict):
        return {k: plain(x) for k, x in v.items()}
    if isinstance(v, list):
        return [plain(x) for x in v]
    return v


def assert_columns_equal(got, want):
    assert list(got) == list(want)
    for k in want:
        assert got[k].dtype == np.float64, k
        assert np.array_equal(got[k], want[k], equal_nan=True), k
