"""Surrogate plant: a reduced model of the relative viscosity under simple OCS (SO).

The particle engine is the real plant; this is the cheap stand-in both sides of the loop use:
the simulation server runs it when a scene asks for ``plant = "surrogate"`` (only the
controller's behaviour matters), and the controller side uses it for design and tests
(``shearloop tune``, ``controller.design``). It depends on numpy and the standard library only.

Model (``docs/physics.md#what-the-paper-found``; Ness, Mari & Cates 2018, Fig. 1C-D)
----------------------------------------------------------------------------------
Steady state at reduced frequency ``omega = w gamma0 / rate`` and volume fraction ``phi``::

    eta_lo(phi)  = a_lo * (1 - phi / phi_lo) ** -2      steady shear (omega = 0), jams at phi_lo ~ 0.58
    eta_hi(phi)  = a_hi * (1 - phi / phi_hi) ** -2      high-frequency SO limit, jams at phi_hi ~ 0.60
    eta_ss       = eta_hi + (eta_lo - eta_hi) / (1 + (omega / omega_c) ** p)

so the drop is the contact stress that OCS removes; it is steepest (on a log-omega axis) near
``omega ~ omega_c ~ 1`` and levels off above about 6-10 (``p ~ 2``), and it grows with ``phi``
because ``phi_lo < phi_hi``. The plant gain ``d eta_ss / d omega`` is negative and vanishes at
``omega -> 0`` (for ``p > 1``) and at large omega: the operating point matters (gain scheduling).

Dynamics: first order in *primary strain* (the suspension forgets its contact network over a
strain scale, not a time scale -- rate-independent rheology)::

    d eta / d strain = (eta_ss(omega) - eta) / relaxation_strain(omega)
    1 / relaxation_strain = 1 / strain_scale + omega / (relax_cycles * 2 pi * gamma0_ref)

``strain_scale`` is the relaxation by primary shear alone; the second rate says that the cross
oscillation reorganises the contacts in about ``relax_cycles`` of its cycles (the paper, Fig. 2B
inset: ~20 cycles; one cycle is ``2 pi gamma0 / omega`` of primary strain), so the plant is
faster at high omega (``relax_cycles = 0`` switches this off: a constant strain scale). It is
integrated exactly over a step ``d_strain`` with omega held (zero-order hold). The value returned
for a step is the *window average* of eta over the step, as the engine's samples are window
averages, times ``1 + noise`` with ``noise`` an AR(1) sequence in strain (std ``noise_rel``,
correlation strain ``noise_corr_strain``; white when that is 0, and then its std scales as
``sqrt(noise_ref_strain / d_strain)`` like a window average of short-correlated noise). Noise is
drawn only when the caller passes a ``numpy.random.Generator``: deterministic when seeded,
noise-free without one.

Dissipation per unit volume and unit primary strain (the paper's ``W``)::

    W = eta + k_zy * eta_hi(phi) * omega ** 2 / 2

the primary part ``sigma_xy rate / rate = eta`` plus the direct cost of the cross shear, which
grows as ``omega ** 2`` (``rate_zy`` amplitude ``omega rate``, ``<cos^2> = 1/2``, a cross-flow
viscosity ``k_zy eta_hi``). Its minimum over omega is the extremum a dissipation-seeking
controller looks for.

Units: strains dimensionless; viscosities relative to the solvent; ``W`` in ``eta_0 rate_ref``.
The model is fitted at one amplitude ``gamma0_ref`` (0.01, the paper's); it does not model gamma0.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields, replace
from typing import Any, Mapping

import numpy as np

from .checks import finite, integer, non_negative, open_interval, positive

__all__ = [
    "SurrogateParams",
    "SurrogateState",
    "DEFAULT_PARAMS",
    "eta_lo",
    "eta_hi",
    "eta_ss",
    "d_eta_ss_d_omega",
    "omega_for_eta",
    "dissipation_per_strain",
    "relaxation_strain",
    "initial_state",
    "surrogate_step",
    "simulate_open_loop",
]


@dataclass(frozen=True)
class SurrogateParams:
    """Parameters of the surrogate plant (validated on construction).

    Attributes
    ----------
    a_lo : float
        Prefactor of the steady-shear viscosity divergence, > 0.
    phi_lo : float
        Jamming fraction under steady shear, in (0, 1).
    a_hi : float
        Prefactor of the high-frequency SO viscosity divergence, > 0.
    phi_hi : float
        Jamming fraction under high-frequency SO, in (0, 1), >= ``phi_lo``.
    omega_c : float
        Reduced frequency of half drop, > 0 (dimensionless).
    p : float
        Steepness of the drop, > 0.
    strain_scale : float
        Relaxation strain of eta towards eta_ss by primary shear alone (omega -> 0), > 0.
    relax_cycles : float
        OCS cycles needed to reorganise the contacts, >= 0 (0: no omega dependence).
    noise_rel : float
        Relative std of one sample's multiplicative noise, >= 0.
    noise_corr_strain : float
        Correlation strain of the AR(1) noise, >= 0 (0: white).
    noise_ref_strain : float
        Sample window the noise level refers to (strain), > 0.
    noise_n : int
        Particle number the noise level was measured at (noise ~ 1/sqrt(N), see :meth:`for_n`).
    k_zy : float
        Cross-flow viscosity in units of eta_hi, for the dissipation W, >= 0.
    phi_ref : float
        Default operating volume fraction (the one the fit was made at), < ``phi_lo``.
    gamma0_ref : float
        Cross-strain amplitude the model refers to (dimensionless), > 0.
    """

    a_lo: float = 1.327
    phi_lo: float = 0.58
    a_hi: float = 0.639
    phi_hi: float = 0.60
    omega_c: float = 1.0
    p: float = 2.0
    strain_scale: float = 0.5
    relax_cycles: float = 20.0
    noise_rel: float = 0.415
    noise_corr_strain: float = 0.343
    noise_ref_strain: float = 0.05
    noise_n: int = 48
    k_zy: float = 0.595
    phi_ref: float = 0.55
    gamma0_ref: float = 0.01

    def __post_init__(self) -> None:
        def where(name: str) -> str:
            return f"SurrogateParams: {name!r}"

        for name in ("a_lo", "a_hi", "omega_c", "p", "strain_scale", "noise_ref_strain", "gamma0_ref"):
            positive(where(name), getattr(self, name))
        for name in ("noise_rel", "noise_corr_strain", "k_zy", "relax_cycles"):
            non_negative(where(name), getattr(self, name))
        for name in ("phi_lo", "phi_hi", "phi_ref"):
            open_interval(where(name), getattr(self, name), 0.0, 1.0)
        if self.phi_hi < self.phi_lo:
            raise ValueError(f"SurrogateParams: phi_hi ({self.phi_hi}) must be >= phi_lo ({self.phi_lo}): "
                             "OCS delays jamming, it does not advance it")
        if self.phi_ref >= self.phi_lo:
            raise ValueError(f"SurrogateParams: phi_ref ({self.phi_ref}) must be below phi_lo ({self.phi_lo})")
        integer(where("noise_n"), self.noise_n, 1, strict=True)
        # canonical plain Python types (from_dict may hand in numpy scalars)
        for f in fields(self):
            v = getattr(self, f.name)
            object.__setattr__(self, f.name, int(v) if f.name == "noise_n" else float(v))

    # -- (de)serialisation ------------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        """Plain ``dict`` (JSON-ready) of all parameters."""
        return asdict(self)

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> "SurrogateParams":
        """Build from a mapping; unknown keys raise ``ValueError`` naming them; missing keys default."""
        if not isinstance(data, Mapping):
            raise ValueError(f"SurrogateParams.from_dict: expected a mapping, got {type(data).__name__}")
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ValueError(f"SurrogateParams: unknown parameter(s) {', '.join(map(repr, unknown))}; "
                             f"known: {', '.join(sorted(known))}")
        return cls(**dict(data))

    def replace(self, **changes: Any) -> "SurrogateParams":
        """Copy with some fields changed (validated)."""
        return replace(self, **changes)

    def for_n(self, n: int) -> "SurrogateParams":
        """Copy whose noise level is rescaled to ``n`` particles (stress noise ~ 1/sqrt(N))."""
        n = integer("for_n: n", n, 1)
        return replace(self, noise_rel=self.noise_rel * math.sqrt(self.noise_n / n), noise_n=n)


#: Default parameters (= the field defaults above). Fitted with
#: ``shearloop fit-surrogate --quick --fit-shape omega_c --out params.json`` (engine scene "so",
#: N = 48, phi = 0.55, gamma0 = 0.01, seed 1, preshear 2, 2 strain at each omega in 0, 1, 3, 10,
#: and a step 0 -> 10; ~4 min on one core; ``--refit params.json`` refits the stored data):
#: a_lo = 1.327, a_hi = 0.639 (eta_r 496 in steady shear, 92 under fast OCS), k_zy = 0.595, and
#: noise_rel = 0.415 per 0.05-strain sample with a 0.343 correlation strain at N = 48. Held at
#: the paper's values instead, because the tiny-N data cannot resolve them (each steady point
#: carries +-20-35 % once the correlated noise is counted; the paired step 0 -> 10 is clearer:
#: 476 -> 129): phi_lo = 0.58 and phi_hi = 0.60 (one phi only), p = 2, omega_c = 1 (the fit runs
#: to its bound 5, driven by one high point at omega = 3; the paper finds the steepest drop near
#: omega ~ 1), relax_cycles = 20 (Fig. 2B inset; the engine's step falls by 63 % within ~0.1
#: strain, about 16 cycles at omega = 10) and strain_scale = 0.5 (contact rebuild by primary
#: shear alone; the engine's build-up transients take 0.5-1 strain; the step at omega = 10 alone
#: cannot separate it from the OCS rate). Use ``DEFAULT_PARAMS.for_n(N)`` for another N.
DEFAULT_PARAMS = SurrogateParams()


# --------------------------------------------------------------------------------------------
# steady state
# --------------------------------------------------------------------------------------------
def _phi(phi: float | None, params: SurrogateParams) -> float:
    ph = params.phi_ref if phi is None else float(phi)
    if not 0.0 < ph < params.phi_lo:
        raise ValueError(f"surrogate: phi must lie in (0, phi_lo = {params.phi_lo}) (the model jams at phi_lo "
                         f"without OCS), got {phi!r}")
    return ph


def eta_lo(phi: float | None, params: SurrogateParams = DEFAULT_PARAMS) -> float:
    """Steady-shear (omega = 0) relative viscosity at ``phi``."""
    ph = _phi(phi, params)
    return params.a_lo * (1.0 - ph / params.phi_lo) ** -2


def eta_hi(phi: float | None, params: SurrogateParams = DEFAULT_PARAMS) -> float:
    """High-frequency SO limit of the relative viscosity at ``phi``."""
    ph = _phi(phi, params)
    return params.a_hi * (1.0 - ph / params.phi_hi) ** -2


def _drop(phi: float | None, params: SurrogateParams) -> tuple[float, float]:
    hi = eta_hi(phi, params)
    lo = eta_lo(phi, params)
    return hi, max(lo - hi, 0.0)


def eta_ss(omega: Any, phi: float | None = None, params: SurrogateParams = DEFAULT_PARAMS) -> Any:
    """Steady-state relative viscosity at reduced frequency ``omega`` (scalar or array, >= 0).

    Negative omega is treated as 0 (the actuator frequency is a magnitude).
    """
    hi, drop = _drop(phi, params)
    w = np.maximum(np.asarray(omega, dtype=float), 0.0)
    out = hi + drop / (1.0 + (w / params.omega_c) ** params.p)
    return float(out) if out.ndim == 0 else out


def d_eta_ss_d_omega(omega: Any, phi: float | None = None, params: SurrogateParams = DEFAULT_PARAMS) -> Any:
    """Local static gain ``d eta_ss / d omega`` (negative; scalar or array)."""
    _, drop = _drop(phi, params)
    w = np.maximum(np.asarray(omega, dtype=float), 0.0)
    x = w / params.omega_c
    with np.errstate(divide="ignore", invalid="ignore"):
        xp1 = x ** (params.p - 1.0)  # at omega = 0: 0 for p > 1, 1 for p = 1, inf for p < 1
    out = -drop * params.p / params.omega_c * xp1 / (1.0 + x ** params.p) ** 2
    return float(out) if out.ndim == 0 else out


def omega_for_eta(eta: float, phi: float | None = None, params: SurrogateParams = DEFAULT_PARAMS,
                  omega_max: float = math.inf) -> float:
    """Inverse of :func:`eta_ss`: the omega whose steady state is ``eta`` (clipped to [0, omega_max]).

    Above ``eta_lo`` returns 0; at or below ``eta_hi`` (unreachable) returns ``omega_max``.
    """
    hi, drop = _drop(phi, params)
    eta = float(eta)
    if drop <= 0.0 or eta >= hi + drop:
        return 0.0
    if eta <= hi:
        return float(omega_max)
    return float(min(params.omega_c * (drop / (eta - hi) - 1.0) ** (1.0 / params.p), omega_max))


def dissipation_per_strain(eta: float, omega: float, phi: float | None = None,
                           params: SurrogateParams = DEFAULT_PARAMS) -> float:
    """Dissipation per unit volume and primary strain ``W = eta + k_zy eta_hi omega^2 / 2``."""
    w = max(float(omega), 0.0)
    return float(eta) + params.k_zy * eta_hi(phi, params) * 0.5 * w * w


# --------------------------------------------------------------------------------------------
# dynamics
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class SurrogateState:
    """State of the surrogate plant.

    Attributes
    ----------
    eta : float
        Noise-free relative viscosity at the end of the last step.
    noise : float
        Current value of the AR(1) relative noise.
    strain : float
        Primary strain accumulated (dimensionless).
    """

    eta: float
    noise: float = 0.0
    strain: float = 0.0


def relaxation_strain(omega: float, params: SurrogateParams = DEFAULT_PARAMS) -> float:
    """Strain constant of the first-order relaxation at ``omega`` (see the module docstring)."""
    rate = 1.0 / params.strain_scale
    if params.relax_cycles > 0:
        rate += max(float(omega), 0.0) / (params.relax_cycles * 2.0 * math.pi * params.gamma0_ref)
    return 1.0 / rate


def initial_state(omega: float = 0.0, phi: float | None = None,
                  params: SurrogateParams = DEFAULT_PARAMS) -> SurrogateState:
    """Steady state at ``omega`` (strain 0, no noise)."""
    return SurrogateState(eta=float(eta_ss(omega, phi, params)))


def surrogate_step(state: SurrogateState, omega: float, d_strain: float,
                   params: SurrogateParams = DEFAULT_PARAMS, rng: np.random.Generator | None = None,
                   phi: float | None = None) -> tuple[SurrogateState, float]:
    """Advance the plant by ``d_strain`` with ``omega`` held; return ``(state, eta_r)``.

    Parameters
    ----------
    state : SurrogateState
    omega : float
        Reduced frequency applied over the step (>= 0; negative is clipped to 0).
    d_strain : float
        Primary strain of the step, > 0.
    params : SurrogateParams
    rng : numpy.random.Generator, optional
        Source of the measurement noise; ``None``: noise-free (``noise_rel`` is ignored).
    phi : float, optional
        Volume fraction (default ``params.phi_ref``).

    Returns
    -------
    (SurrogateState, float)
        New state and the measured eta_r: the window average of eta over the step times
        ``1 + noise``.
    """
    d = positive("surrogate_step: d_strain", d_strain)
    w = finite("surrogate_step: omega", omega)
    target = eta_ss(max(w, 0.0), phi, params)
    x = d / relaxation_strain(w, params)
    decay = math.exp(-x)
    eta0 = state.eta
    eta1 = target + (eta0 - target) * decay
    # exact mean of the exponential over the window: (1 - e^-x) / x, with its series near 0
    frac = (-math.expm1(-x) / x) if x > 1e-8 else 1.0 - 0.5 * x
    mean = target + (eta0 - target) * frac
    noise = state.noise
    if rng is not None and params.noise_rel > 0.0:
        if params.noise_corr_strain > 0.0:
            a = math.exp(-d / params.noise_corr_strain)
            noise = a * noise + math.sqrt(max(1.0 - a * a, 0.0)) * params.noise_rel * float(rng.standard_normal())
        else:
            sd = params.noise_rel * math.sqrt(params.noise_ref_strain / d)
            noise = sd * float(rng.standard_normal())
    measured = mean * (1.0 + noise)
    return SurrogateState(eta=eta1, noise=noise, strain=state.strain + d), float(measured)


def simulate_open_loop(omegas: Any, d_strain: float, params: SurrogateParams = DEFAULT_PARAMS,
                       state: SurrogateState | None = None, rng: np.random.Generator | None = None,
                       phi: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Run the plant over a sequence of held omegas; return ``(strain, eta_r)`` arrays (end of each step).

    ``state`` defaults to the steady state at ``omegas[0]``.
    """
    om = np.asarray(omegas, dtype=float).ravel()
    st = state if state is not None else initial_state(float(om[0]) if om.size else 0.0, phi, params)
    strain = np.empty(om.size)
    eta = np.empty(om.size)
    for k, w in enumerate(om):
        st, eta[k] = surrogate_step(st, float(w), d_strain, params, rng, phi)
        strain[k] = st.strain
    return strain, eta
