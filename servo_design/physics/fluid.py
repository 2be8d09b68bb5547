"""Hydraulic fluid: effective bulk modulus, density, viscosity, wave speed.

Pressures are gauge pressures [Pa] (relative to atmosphere), as catalogues
state them, unless a function says "absolute".
References: thesis chapter 3 (eqs. 3.1.4-3.1.14); Lee (1977), Hoffmann (1981),
Eggerth (1980) as quoted there and in Beater (1999), *Entwurf hydraulischer
Maschinen*; Merritt (1967), *Hydraulic Control Systems*, sec. 2.6 (entrained air).
"""
from __future__ import annotations

import numpy as np

from ._jit import jitable

#: Eggerth's coefficients (thesis Table 3.1, after Beater 1999):
#: temperature [degC], k1 [m^2/N], k2 [m^2/N], lambda [-]
EGGERTH_TABLE = np.array([
    [20.0, 4.943e-10, 1.954e-10, 1.48],
    [50.0, 5.469e-10, 3.2785e-10, 1.258],
    [90.0, 5.762e-10, 4.775e-10, 1.1],
])

#: Standard atmosphere [Pa], to turn gauge into absolute pressure.
P_ATM = 101325.0


@jitable
def bulk_modulus_constant(p, E0):
    """Constant bulk modulus [Pa]: ``E0`` broadcast to the shape of ``p``."""
    return E0 + 0.0 * p


@jitable
def lee_saturation_pressure(a1, a2, a3, p_max):
    """Gauge pressure [Pa] where Lee's formula reaches ``E_max``.

    Solves ``a1 * log10(a2 p / p_max + a3) = 1``; with the defaults this is
    301.8 bar, just above Lee's stated range 0 ... p_max = 280 bar.
    """
    return p_max * (10.0 ** (1.0 / a1) - a3) / a2


@jitable
def bulk_modulus_lee(p, a1=0.5, a2=90.0, a3=3.0, E_max=1.8e9, p_max=2.8e7, p_sat=-1.0):
    """Effective bulk modulus of Lee (1977), thesis eq. 3.1.12 [Pa].

    ``E'(p) = a1 E_max log10(a2 p / p_max + a3)``. The thesis's eqs.
    4.3.24-4.3.25 carry an extra factor 100 inside the log; that is an
    erratum (it would give E' > E_max at p = 0). Valid for 0 <= p <= p_max;
    the pressure is clamped to [0, p_sat], with p_sat from
    :func:`lee_saturation_pressure`, so E' stays in [E'(0), E_max].

    Parameters
    ----------
    p : array_like
        Gauge pressure [Pa].
    a1, a2, a3 : float
        Lee's coefficients [-].
    E_max : float
        Bulk modulus of the pure oil [Pa].
    p_max : float
        Reference maximum pressure [Pa].
    p_sat : float
        The saturation pressure [Pa] if known (the plant stores it with its
        parameters: the power costs more than the rest of the formula in a
        compiled right-hand side); negative: computed here.
    """
    if p_sat < 0.0:
        p_sat = lee_saturation_pressure(a1, a2, a3, p_max)
    pc = np.minimum(np.maximum(p, 0.0), p_sat)
    return a1 * E_max * np.log10(a2 * pc / p_max + a3)


@jitable
def bulk_modulus_lee_d(p, a1=0.5, a2=90.0, a3=3.0, E_max=1.8e9, p_max=2.8e7, p_sat=-1.0):
    """dE'/dp of :func:`bulk_modulus_lee` [-] (zero where the pressure is clamped)."""
    if p_sat < 0.0:
        p_sat = lee_saturation_pressure(a1, a2, a3, p_max)
    inside = (p > 0.0) & (p < p_sat)
    return inside * a1 * E_max * a2 / (p_max * np.log(10.0) * (a2 * p / p_max + a3))


@jitable
def bulk_modulus_hoffmann(p, E_max=1.8e9):
    """Effective bulk modulus of Hoffmann (1981), thesis eq. 3.1.13 [Pa].

    ``E'(p) = E_max (1 - exp(-0.4 - 2e-7 p))`` with ``p`` in Pa; negative
    gauge pressures are clamped to 0.
    """
    pc = np.maximum(p, 0.0)
    return E_max * (1.0 - np.exp(-0.4 - 2.0e-7 * pc))


@jitable
def bulk_modulus_hoffmann_d(p, E_max=1.8e9):
    """dE'/dp of :func:`bulk_modulus_hoffmann` [-]."""
    return (p > 0.0) * E_max * 2.0e-7 * np.exp(-0.4 - 2.0e-7 * np.maximum(p, 0.0))


def eggerth_coefficients(temperature_c):
    """Eggerth's (k1, k2, lambda) at ``temperature_c`` [degC].

    Linear interpolation in the thesis's Table 3.1 (20, 50, 90 degC); held
    constant outside 20 ... 90 degC (no extrapolation).
    """
    t = EGGERTH_TABLE
    return (float(np.interp(temperature_c, t[:, 0], t[:, 1])),
            float(np.interp(temperature_c, t[:, 0], t[:, 2])),
            float(np.interp(temperature_c, t[:, 0], t[:, 3])))


@jitable
def bulk_modulus_eggerth(p, k1, k2, lam, p0=1.0e6, p_min=1.0e5):
    """Effective bulk modulus of Eggerth (1980), thesis eq. 3.1.14 [Pa].

    ``E'(p) = 1 / (k1 + k2 (p / p0)**(-lam))`` with p0 = 10 bar. The formula
    falls to zero as p -> 0, so the pressure is clamped to ``p >= p_min``.

    Parameters
    ----------
    p : array_like
        Gauge pressure [Pa].
    k1, k2 : float
        Compliances [m^2/N]; 1/k1 is the limit at high pressure.
    lam : float
        Exponent [-].
    p0, p_min : float
        Reference and lowest pressure [Pa].
    """
    pc = np.maximum(p, p_min)
    return 1.0 / (k1 + k2 * (pc / p0) ** (-lam))


@jitable
def bulk_modulus_eggerth_d(p, k1, k2, lam, p0=1.0e6, p_min=1.0e5):
    """dE'/dp of :func:`bulk_modulus_eggerth` [-]."""
    pc = np.maximum(p, p_min)
    den = k1 + k2 * (pc / p0) ** (-lam)
    return (p > p_min) * k2 * lam * (pc / p0) ** (-lam) / pc / (den * den)


@jitable
def bulk_modulus_air(p, E_oil, air_fraction, n=1.4, p_ref=P_ATM, p_abs_min=1.0e4):
    """Effective bulk modulus of oil with entrained free air [Pa].

    Oil of bulk modulus ``E_oil`` carries free air of volume fraction
    ``air_fraction`` at the absolute reference pressure ``p_ref``. The gas
    follows ``p V**n = const``. With ``g = r (p_ref / P)**(1/n)``, the gas-to-oil
    volume ratio at absolute pressure P (r = x0/(1-x0)), the series compliance
    gives ``E' = (1 + g) / (1/E_oil + g / (n P))`` (Merritt 1967, sec. 2.6).

    Parameters
    ----------
    p : array_like
        Gauge pressure [Pa].
    E_oil : float
        Bulk modulus of the air-free oil [Pa].
    air_fraction : float
        Free-air volume fraction at ``p_ref`` [-], 0 <= x0 < 1.
    n : float
        Polytropic exponent [-] (1 isothermal, 1.4 adiabatic).
    p_ref : float
        Absolute reference pressure [Pa].
    p_abs_min : float
        Lowest absolute pressure used [Pa] (clamp near vacuum).
    """
    P = np.maximum(p + P_ATM, p_abs_min)
    g = air_fraction / (1.0 - air_fraction) * (p_ref / P) ** (1.0 / n)
    return (1.0 + g) / (1.0 / E_oil + g / (n * P))


@jitable
def bulk_modulus_air_d(p, E_oil, air_fraction, n=1.4, p_ref=P_ATM, p_abs_min=1.0e4):
    """dE'/dp of :func:`bulk_modulus_air` [-]."""
    P = np.maximum(p + P_ATM, p_abs_min)
    g = air_fraction / (1.0 - air_fraction) * (p_ref / P) ** (1.0 / n)
    num = 1.0 + g
    den = 1.0 / E_oil + g / (n * P)
    dnum = -g / (n * P)
    dden = -g * (1.0 + n) / (n * n * P * P)
    return (p + P_ATM > p_abs_min) * (dnum * den - num * dden) / (den * den)


@jitable
def cavitation_factor(p, p_vapour, width, floor=1e-6):
    """Factor on the bulk modulus that stops a chamber pressure at the vapour pressure [-].

    As the absolute pressure falls to the vapour pressure, dissolved air and
    vapour come out of the oil and its effective bulk modulus collapses; a
    chamber that keeps losing oil then fills with vapour instead of reaching
    an impossible negative absolute pressure. Modelled as
    ``g = floor + (1 - floor) * smoothstep((p + P_ATM - p_vapour) / width)``,
    with smoothstep ``3z^2 - 2z^3`` on [0, 1]: exactly 1 for absolute
    pressures ``>= p_vapour + width``, so it never acts at working pressures.

    Parameters
    ----------
    p : array_like
        Gauge pressure [Pa].
    p_vapour : float
        Absolute vapour (cavitation) pressure [Pa].
    width : float
        Transition width [Pa], > 0.
    floor : float
        Smallest factor [-], > 0 (keeps the model regular).
    """
    z = np.minimum(np.maximum((p + P_ATM - p_vapour) / width, 0.0), 1.0)
    return floor + (1.0 - floor) * z * z * (3.0 - 2.0 * z)


@jitable
def cavitation_factor_d(p, p_vapour, width, floor=1e-6):
    """d/dp of :func:`cavitation_factor` [1/Pa]."""
    z = np.minimum(np.maximum((p + P_ATM - p_vapour) / width, 0.0), 1.0)
    return (1.0 - floor) * 6.0 * z * (1.0 - z) / width


@jitable
def density_pressure(p, rho0, E):
    """Density vs pressure, thesis eq. 3.1.8: ``rho0 (1 + p / E)`` [kg/m^3]."""
    return rho0 * (1.0 + p / E)


@jitable
def viscosity_temperature(theta, eta0, lam, theta0):
    """Dynamic viscosity vs temperature, thesis eq. 3.1.4 [Pa s].

    ``eta0 exp(-lam (theta - theta0))``; ``theta``, ``theta0`` [degC or K,
    the same for both], ``lam`` [1/K].
    """
    return eta0 * np.exp(-lam * (theta - theta0))


@jitable
def viscosity_pressure(p, eta0, alpha_p):
    """Dynamic viscosity vs pressure (Barus), thesis eq. 3.1.5 [Pa s].

    ``eta0 exp(alpha_p p)`` with the viscosity-pressure coefficient ``alpha_p`` [1/Pa].
    """
    return eta0 * np.exp(alpha_p * p)


@jitable
def wave_speed(E, rho):
    """Speed of sound in the oil, ``sqrt(E / rho)`` [m/s]."""
    return np.sqrt(E / rho)
