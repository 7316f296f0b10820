"""echolock: spin polarisation in spin-echo spectrometers, from Python.

The functions here are thin wrappers of the Rust library (the extension module
``echolock._echolock``), which calls the ``echolock`` command line's own functions: each
result is what the command prints with ``--json`` (a dict; its lists of numbers as float64
numpy arrays) or writes as CSV (a dict of float64 numpy arrays, column by column).

Units are SI unless the name says otherwise (``_a`` amperes, ``_s`` seconds, ``_mev``,
``_ps``, ``_per_angstrom``, ``_rad``); the conventions are those of the command line
(``echolock <command> --help``).

Errors: bad input raises ``ValueError`` with the command line's one-line message, which
names the key or option (``config: `[beam] energy_mev` = -3: must be in [0.5, 200] (meV)``);
a file that cannot be opened raises ``OSError``. Long calls release the GIL (threads run
simulations in parallel), and Ctrl-C interrupts a simulation (``KeyboardInterrupt``).
"""

from __future__ import annotations

import dataclasses
import os
import warnings
from typing import Any, Dict, Iterable, Mapping, Optional, Tuple, Union

import numpy as np

from . import _echolock, cramer_rao

__all__ = [
    "Simulation",
    "simulate",
    "fourpoint",
    "read_dy",
    "calibrate",
    "response_fit",
    "isf",
    "compare",
    "cramer_rao",
    "__version__",
]

__version__: str = _echolock.__version__

PathLike = Union[str, "os.PathLike[str]"]
Config = Union[None, PathLike, Mapping[str, Any]]


@dataclasses.dataclass(frozen=True)
class Simulation:
    """A simulated measurement (what ``echolock simulate`` writes into its folder).

    Attributes:
        summary: ``summary.json``: the same keys and values as ``echolock simulate --json``
            (``wall_seconds`` is this run's own time).
        periods: ``periods.csv``'s columns (one value per sawtooth period), float64 arrays;
            empty for the four-point method.
        series: ``timeseries.csv``'s columns (``t_s``, ``coil_a``, ``detector_a``,
            ``command_a``, ``dac_code``, ``adc_code``; every ``[run] record_every``-th
            sample), float64 arrays; ``None`` when not asked for.
        config: the fully resolved configuration (``config.toml``) as a dict.
    """

    summary: Dict[str, Any]
    periods: Dict[str, np.ndarray]
    series: Optional[Dict[str, np.ndarray]]
    config: Dict[str, Any]


def simulate(
    config: Config = None,
    *,
    method: str = "spin-rotator",
    series: bool = True,
    seed: Optional[int] = None,
    duration_s: Optional[float] = None,
) -> Simulation:
    """Run a simulated measurement on the modelled instrument (``echolock simulate``).

    Args:
        config: ``None`` for the ``paper`` preset; a dict in the TOML file's shape
            (``{"beam": {"energy_mev": 9.5}}``; keys not given keep the preset's, and a
            top-level ``"preset": "cambridge-2021"`` changes the base); or the path of a
            TOML file.
        method: ``"spin-rotator"`` (the closed loop) or ``"four-point"`` (the calibration
            scan, then four-point sets).
        series: return the per-sample time series (``Simulation.series``).
        seed: random seed; overrides ``[run] seed``.
        duration_s: simulated time (s); overrides ``[run] duration_s``.

    Returns:
        A :class:`Simulation`. The summary equals ``echolock simulate --json`` for the same
        configuration, bit for bit (except ``wall_seconds``).

    Raises:
        ValueError: a bad configuration value, with the key (``config: `[beam] energy_mev` =
            -3: must be in [0.5, 200] (meV)``).
        OSError: ``config`` names a file that cannot be read.
        KeyboardInterrupt: Ctrl-C during the run.
    """
    r = _echolock.simulate(
        config, method=method, series=series, seed=seed, duration_s=duration_s
    )
    return Simulation(**r)


def fourpoint(
    path: Optional[PathLike] = None,
    *,
    raw: Optional[PathLike] = None,
    meta: Optional[PathLike] = None,
    noise: Union[str, float] = "pooled",
) -> Dict[str, Any]:
    """Reduce a facility dy file the facility's way, with uncertainties (``echolock fourpoint``).

    Args:
        path: a MATLAB v5 ``.mat`` dy file; or give ``raw`` and ``meta`` instead.
        raw: the CSV export's readings (``<name>_raw.csv``).
        meta: the export's JSON sidecar (``<name>.json``).
        noise: ``"pooled"``, ``"pooled-shot"``, ``"per-set"``, or a noise level (A).

    Returns:
        The per-set table (``--out RESULTS.csv``) as a dict of float64 arrays: ``loop``,
        ``point``, ``A``, ``B``, ``C``, ``Preal``, ``Pimag``, ``Pmag``, their ``_err``,
        ``deltaPhase_rad``, ``deltaPhase_err_rad``, ``I0_A``, ``bkg_A``; and ``"mean"``, the
        loop-averaged table (``RESULTS_mean.csv``), also a dict of arrays.
    """
    return _echolock.fourpoint(path, raw=raw, meta=meta, noise=noise)


def read_dy(path: PathLike) -> Dict[str, Any]:
    """A dy file's contents (``.mat``, or a CSV export ``<name>_raw.csv`` / ``<name>.json``).

    Returns a dict: ``name``, ``psu``, ``tilt_deg``, ``ibase_a`` (base current per point),
    ``beam`` (``omega0_rad_per_a``, ``sigma_a``), ``wratio``, ``sepoint_poly_coeff``,
    ``loops`` (per loop: ``background_a`` and the raw readings ``currents_a``,
    ``readings_a``, arrays of sets × points per set), ``facility`` (the file's own per-loop
    results, or None), and what ``echolock isf`` reads from it: ``times_ps`` (spin-echo
    times), ``dk_per_angstrom`` (ΔK), ``temperature_k``, ``polarisation`` (|P| per point)
    with ``polarisation_sigma_counts`` and ``polarisation_sigma_scatter`` (None where the
    file does not give them).
    """
    return _echolock.read_dy(path)


def calibrate(
    scan: Union[PathLike, Tuple[Any, Any], Mapping[str, Any]],
    *,
    no_envelope: bool = False,
    field_integral_t_m_per_a: Optional[float] = None,
) -> Dict[str, Any]:
    """Fit a calibration scan with ``C + A exp(-I²/2σ²) cos(ωI + φ)`` (``echolock calibrate``).

    Args:
        scan: a CSV file with the columns ``I_A,detector_A``; or the two columns, as a pair
            ``(currents_a, detector_a)`` or a dict with those keys.
        no_envelope: fit without the Gaussian envelope.
        field_integral_t_m_per_a: field integral per amp of the scanned coil (T·m/A).

    Returns:
        The command's JSON: ``omega0_rad_per_a``, ``sigma_a``, ``amplitude``, ``offset``,
        ``phase_rad``, ``e0_mev``, ``fwhm_mev``, each with its ``_err``, and the fit's
        details.
    """
    return _echolock.calibrate(
        scan, no_envelope=no_envelope, field_integral_t_m_per_a=field_integral_t_m_per_a
    )


def response_fit(
    trace: Union[PathLike, Tuple[Any, Any, Any], Mapping[str, Any]],
    frequency_hz: float,
    **options: Any,
) -> Dict[str, Any]:
    """The apparatus response from a square-wave trace (``echolock response fit``).

    Args:
        trace: a CSV trace (``t_s``, ``coil_a``, ``detector`` or ``detector_<unit>``); or
            the arrays ``(t_s, coil_a, detector)``; or a dict with those keys.
        frequency_hz: the square wave's frequency (Hz).
        **options: the command's options by name: ``method`` (``"joint"``/``"paper"``),
            ``max_frequency_hz``, ``min_snr``, ``threads``, ``detector_column``.

    Returns:
        The response file (``--json``): the fit of
        ``H(s) = G e^(−sτ)/((s/2πf1 + 1)(s/2πf2 + 1))`` with uncertainties and the Bode
        data (arrays).
    """
    return _echolock.response_fit(trace, frequency_hz, **options)


def isf(paths: Union[PathLike, Iterable[PathLike]], **options: Any) -> Dict[str, Any]:
    """Fit intermediate scattering functions (``echolock isf``).

    Args:
        paths: ISF files (raw dy ``.mat``, processed ``.mat``, or CSV exports).
        **options: the command's options by name, e.g. ``model="exp"``, ``weights="sigma"``,
            ``fix={"c": 0.3}``, ``lower={...}``, ``upper={...}``, ``start={...}``,
            ``skip_points=1``, ``t_min_ps=...``, ``ignore_cutoff=True``, ``lattice=...``,
            ``jump_length_angstrom=...``, ``azimuth_deg=...``, ``assume_temperature_k=...``,
            ``arrhenius_dk=[...]``.

    Returns:
        The command's ``--json`` object: per-file ``fits``, the ``chudley_elliott`` jump
        model per temperature, ``arrhenius``, ``failed_files`` and ``notes``. A file the
        command refuses gives a ``RuntimeWarning`` with its one-line reason.

    Raises:
        ValueError: a bad option, or no file could be analysed (the reasons named).
    """
    result, refused = _echolock.isf(paths, **options)
    for message in refused:
        warnings.warn(message, RuntimeWarning, stacklevel=2)
    return result


def compare(config: Config = None, **options: Any) -> Dict[str, Any]:
    """Four-point against spin-rotator at equal beam time, by Monte Carlo (``echolock compare``).

    Args:
        config: as for :func:`simulate`.
        **options: ``budget_s``, ``runs``, ``threads``, ``method`` (a list of
            ``"four-point"``/``"spin-rotator"``), ``case`` (a list of ``"white-noise"``,
            ``"intensity-drift"``, ``"energy-drift"``).

    Returns:
        The command's ``--json`` object (``methods``: one row per method and case, with the
        Cramér–Rao bounds and efficiencies).
    """
    return _echolock.compare(config, **options)
