"""Cramér–Rao bounds of a polarisation measurement (PHYSICS.md §7;
``echolock_analysis::cramer_rao``). Each returns variances (rad² for phases)."""

from __future__ import annotations

from typing import Dict

from . import _echolock

__all__ = ["gaussian_even", "poisson_even", "poisson_sawtooth"]


def gaussian_even(n: float, sigma: float, c_prime: float, polarisation: float) -> Dict[str, float]:
    """N readings with white noise ``sigma`` spread evenly over whole periods, no envelope.

    Returns ``var_c``, ``var_a`` (amplitude ``A = C′|P|``), ``var_phase_rad2`` and
    ``var_polarisation``; ``sigma`` and ``c_prime`` in the same unit (e.g. A).
    """
    return _echolock.cramer_rao_gaussian_even(n, sigma, c_prime, polarisation)


def poisson_even(n_total: float, polarisation: float) -> Dict[str, float]:
    """``n_total`` expected counts at a rate ∝ 1 + P cos θ, θ uniform (Ω0 known).

    Returns ``var_polarisation`` and ``var_phase_rad2``.
    """
    return _echolock.cramer_rao_poisson_even(n_total, polarisation)


def poisson_sawtooth(
    n_total: float, polarisation: float, phase_rad: float = 0.0, rotation_known: bool = True
) -> Dict[str, float]:
    """The spin-rotator's counts from a sawtooth drive; with ``rotation_known=False`` the
    rotation per period is estimated from the same counts (the calibration-free bound).

    Returns ``var_polarisation`` and ``var_phase_rad2`` (NaN outside 0 ≤ P < 1).
    """
    return _echolock.cramer_rao_poisson_sawtooth(n_total, polarisation, phase_rad, rotation_known)
