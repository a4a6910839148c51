"""Discretisation and per-body parameters of the nonlinear double-chain virtual prototype.

Built from the conveyor description only (:class:`chainwatch.conveyor.Conveyor`); nothing here
uses the observer's linear model.

Model (one loop per chain, both chains alike unless a fault differs)
--------------------------------------------------------------------
* **Bodies.**  Each chain loop of length L is cut into N = ``refine`` x n lumped bodies of length
  l = L/N (``refine`` bodies per observer element).  Bodies are Lagrangian: body k has an arc
  position s_k(t) along the loop, measured in the direction of travel from the tail sprocket
  (s = 0; the head sprocket is at s = L/2).  At rest body k sits at s = k l, so body 0 is on the
  tail sprocket and body N/2 on the head sprocket, like the observer's elements 1 and n/2+1.
  Whether a body is on the carrying strand (0 < s mod L < L/2) or on the return strand, and which
  bodies are at a sprocket, follow from s mod L at every step.
* **Mass.**  Chain mass per metre times l, plus the scrapers fixed to that body (each scraper's
  mass is shared equally by the chains); on the carrying strand the coal lying ahead of the
  body's scrapers (coal per chain per metre times the part of the body's span on the carrying
  strand) moves with it.  Coal is picked up at the tail and discharged at the head; its momentum
  flux is neglected.
* **Links.**  Link k joins body k and k+1 (link N-1 closes the ring).  Kelvin-Voigt and
  tension-only: T_k = max(0, k_k e_k + c_k de_k/dt) while the link is taut, 0 when slack, with
  e_k = s_{k+1} - s_k - l0_k the stretch, k_k = EA / l, c_k = beta k_k (beta =
  ``Conveyor.damping_time_constant_s``, a material constant, so the damping does not depend on
  the discretisation).  Element overrides of the description (``[[element]]``) act on the links of
  that element (stiffness and damping rescaled from the element to the link length).
* **Pretension and take-up.**  The tail sprocket sits on a hydraulic take-up: a carriage of mass
  ``takeup_mass_kg`` pushed by a cylinder modelled as a preloaded spring (stiffness
  ``takeup_stiffness_n_per_m``, damping ratio ``takeup_damping_ratio``).  Its displacement y
  lengthens the chain path by 2 y (both strands wrap the tail sprocket); the path change enters
  the stretch of the ring-closing link (a mm-scale shift of where that change sits, documented
  simplification).  The unstretched link length l0 = l - T0/k and the cylinder preload
  F0 = 2 T0 x chains make the static tension at rest exactly the pretension T0 with y = 0.
* **Scrapers.**  One scraper every ``scraper_spacing_m`` of chain couples the left and right
  bodies it is fixed to by a spring-damper (stiffness ``scraper_stiffness_n_per_m`` per scraper,
  damping beta times it): the chains can only differ by the compliance of the flight bars.
* **Friction.**  Coulomb, smoothed near zero speed: F = -mu N tanh(v / v_eps), N = m g, with
  mu = ``friction.chain_trough`` for chain and scrapers on both strands and
  ``friction.coal_trough`` for the coal on the carrying strand.
* **Sprockets.**  A sprocket drives the chain through its tooth (pocket) contact, a stiff
  spring-damper of deflection xi with d xi/dt = R_eff(theta) omega - v_chain, where v_chain is the
  chain speed at the sprocket (interpolated linearly between the two bodies either side of the
  sprocket's arc position, weights summing to one) and the contact force is distributed to those
  two bodies by the same weights.  The polygon (chordal) effect: each link subtends pi/z of the
  sprocket, so the effective radius is R_eff = R cos(phi), phi = the link angle within its pitch
  (|phi| <= pi/(2z)); the mean chain speed is omega R sin(pi/2z)/(pi/2z) ~= omega z p / pi.

All values are SI.  0-based arrays inside; contact points are converted only via
:mod:`chainwatch.points`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from chainwatch.conveyor import GRAVITY, Conveyor
from chainwatch.errors import ConfigError

__all__ = ["PhysicsOptions", "PrototypeParams", "build_params", "contact_point_positions"]

#: Young's modulus of chain steel (Pa), for the strain-gauge conversion.
STEEL_E_PA = 2.06e11


@dataclass(frozen=True)
class PhysicsOptions:
    """Modelling choices of the prototype that the conveyor description does not fix.

    Attributes
    ----------
    refine : bodies per observer element (N = refine * n); ``None`` picks 2 when a body is still
        at least one link pair (2 pitches) long, else 1.  A body must hold at least one link.
    v_eps_m_s : speed scale of the smoothed Coulomb friction tanh(v / v_eps) (m/s).
    scraper_stiffness_n_per_m : left-right coupling stiffness of one scraper (N/m); default
        EA / (2 p), a link pair in series with the flight-bar connectors [A].
    tooth_stiffness_n_per_m : sprocket tooth/pocket contact stiffness (N/m); default EA / (2 p) [A].
    takeup_stiffness_n_per_m : hydraulic take-up cylinder stiffness (N/m); default 1e8, an oil
        column of a 200 mm bore, 0.5 m stroke cylinder [A].
    takeup_mass_kg : moving mass of the tail-sprocket carriage (kg) [A].
    takeup_damping_ratio : damping ratio of the carriage on the cylinder [A].
    """

    refine: int | None = None
    v_eps_m_s: float = 0.01
    scraper_stiffness_n_per_m: float | None = None
    tooth_stiffness_n_per_m: float | None = None
    takeup_stiffness_n_per_m: float = 1.0e8
    takeup_mass_kg: float = 5000.0
    takeup_damping_ratio: float = 0.3

    def __post_init__(self) -> None:
        if self.refine is not None and (
            isinstance(self.refine, bool) or not isinstance(self.refine, int) or self.refine < 1
        ):
            raise ConfigError(f"physics.refine: must be an integer >= 1 (got {self.refine!r})")
        for name in ("v_eps_m_s", "takeup_stiffness_n_per_m", "takeup_mass_kg"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v > 0):
                raise ConfigError(f"physics.{name}: must be a positive number (got {v!r})")
        for name in ("scraper_stiffness_n_per_m", "tooth_stiffness_n_per_m"):
            v = getattr(self, name)
            if v is not None and not (math.isfinite(v) and v > 0):
                raise ConfigError(f"physics.{name}: must be a positive number (got {v!r})")
        if not 0 <= self.takeup_damping_ratio < 10:
            raise ConfigError("physics.takeup_damping_ratio: must be in [0, 10)")


@dataclass
class PrototypeParams:
    """Arrays and scalars the integrator needs (SI units, 0-based arrays).

    Per chain c (0 = left, 1 = right) and body/link k in 0..N-1.
    """

    n: int
    num_chains: int
    refine: int
    n_bodies: int
    loop_length_m: float
    body_length_m: float
    base_mass_kg: np.ndarray  # (N,) chain + scrapers of one chain, without coal
    link_k: np.ndarray  # (C, N) N/m
    link_c: np.ndarray  # (C, N) N s/m
    link_l0: np.ndarray  # (C, N) unstretched length, m
    scraper_k: np.ndarray  # (N,) left-right coupling per body, N/m
    scraper_c: np.ndarray  # (N,) N s/m
    tooth_k: float
    tooth_c: float
    pitch_radius_m: float
    teeth: int
    mu_chain: float
    mu_coal: float
    v_eps_m_s: float
    coal_per_chain_kg_per_m: float
    takeup_k: float
    takeup_c: float
    takeup_m: float
    takeup_f0: float
    pretension_n: float
    beta_s: float
    point_positions_m: np.ndarray  # (n,) spatial arc position of contact points 1..n
    scraper_count: np.ndarray  # (N,) scrapers fixed to each body
    options: PhysicsOptions = field(default_factory=PhysicsOptions)

    @property
    def gravity(self) -> float:
        return GRAVITY

    def summary(self) -> dict:
        """JSON-friendly description for recording metadata."""
        return {
            "n_bodies_per_chain": self.n_bodies,
            "refine": self.refine,
            "body_length_m": self.body_length_m,
            "link_stiffness_n_per_m": float(np.median(self.link_k)),
            "damping_time_constant_s": self.beta_s,
            "scraper_stiffness_n_per_m_per_body": float(np.max(self.scraper_k)),
            "tooth_stiffness_n_per_m": self.tooth_k,
            "takeup_stiffness_n_per_m": self.takeup_k,
            "takeup_mass_kg": self.takeup_m,
            "takeup_preload_n": self.takeup_f0,
            "v_eps_m_s": self.v_eps_m_s,
            "scrapers_per_chain": int(self.scraper_count.sum()),
        }


def contact_point_positions(conveyor: Conveyor) -> np.ndarray:
    """Spatial arc positions (m) of contact points 1..n, from the tail sprocket along travel.

    Element j (1-based) of the observer's numbering sits at (j - 1) L / n (element 1 on the tail
    sprocket, element n/2 + 1 on the head sprocket); contact point i joins elements i and i + 1,
    so it is the place (i - 1/2) L / n.  Point n, at L - L/(2n), closes the ring.
    """
    n = conveyor.n
    return (np.arange(1, n + 1) - 0.5) * conveyor.loop_length_m / n


def _default_refine(conveyor: Conveyor) -> int:
    if conveyor.element_length_m / 2 >= 2 * conveyor.spec.chain.pitch_m:
        return 2
    return 1


def build_params(conveyor: Conveyor, options: PhysicsOptions | None = None) -> PrototypeParams:
    """Discretise ``conveyor`` into the prototype's bodies and links.

    Raises
    ------
    ConfigError
        If the refinement makes a body shorter than one chain link.
    """
    opts = options or PhysicsOptions()
    spec = conveyor.spec
    n = conveyor.n
    refine = opts.refine if opts.refine is not None else _default_refine(conveyor)
    nb = refine * n
    big_l = conveyor.loop_length_m
    lb = big_l / nb
    pitch = spec.chain.pitch_m
    if lb < pitch * (1 - 1e-9):
        raise ConfigError(
            f"physics.refine: {refine} bodies per element makes a body {lb:.4f} m long, "
            f"shorter than one chain link ({pitch} m); use refine <= "
            f"{max(1, int(conveyor.element_length_m / pitch))}"
        )
    nc = spec.num_chains
    ea = spec.chain.ea_n
    beta = conveyor.damping_time_constant_s

    # scrapers: evenly spaced along the loop, fixed to the nearest body
    ld = spec.load
    n_scr = max(1, round(big_l / ld.scraper_spacing_m))
    scr_pos = np.arange(n_scr) * (big_l / n_scr)
    owner = np.rint(scr_pos / lb).astype(np.int64) % nb
    count = np.bincount(owner, minlength=nb).astype(float)
    base_mass = spec.chain.mass_per_m_kg * lb + count * ld.scraper_mass_kg / nc

    k_link = ea / lb
    link_k = np.full((nc, nb), k_link)
    link_c = np.full((nc, nb), beta * k_link)
    # element overrides: element j's link (contact point j) -> the refine links inside it.
    # An element's stiffness k_e applies to its whole length l_e; each of its `refine` links in
    # series then has refine * k_e (and likewise the damping).  Mass is spread evenly.
    for ov in spec.element:
        j = ov.index - 1
        sl = slice(j * refine, (j + 1) * refine)
        if ov.stiffness_n_per_m is not None:
            link_k[:, sl] = ov.stiffness_n_per_m * refine
        if ov.damping_n_s_per_m is not None:
            link_c[:, sl] = ov.damping_n_s_per_m * refine
        if ov.mass_kg is not None:
            base_mass[sl] = ov.mass_kg / refine
    t0 = spec.tension.pretension_n
    with np.errstate(divide="ignore"):
        l0 = np.where(link_k > 0, lb - t0 / np.where(link_k > 0, link_k, 1.0), lb)
    if np.any(l0 <= 0):
        raise ConfigError("tension.pretension_n: stretches a link beyond its own length")

    k_s_one = opts.scraper_stiffness_n_per_m or ea / (2 * pitch)
    scraper_k = count * k_s_one if nc == 2 else np.zeros(nb)
    scraper_c = beta * scraper_k
    k_t = opts.tooth_stiffness_n_per_m or ea / (2 * pitch)
    c_t = beta * k_t

    kc = opts.takeup_stiffness_n_per_m
    mc = opts.takeup_mass_kg
    cc = 2 * opts.takeup_damping_ratio * math.sqrt(kc * mc)
    return PrototypeParams(
        n=n,
        num_chains=nc,
        refine=refine,
        n_bodies=nb,
        loop_length_m=big_l,
        body_length_m=lb,
        base_mass_kg=base_mass,
        link_k=link_k,
        link_c=link_c,
        link_l0=l0,
        scraper_k=scraper_k,
        scraper_c=scraper_c,
        tooth_k=k_t,
        tooth_c=c_t,
        pitch_radius_m=conveyor.pitch_radius_m,
        teeth=spec.sprocket.teeth,
        mu_chain=spec.friction.chain_trough,
        mu_coal=spec.friction.coal_trough,
        v_eps_m_s=opts.v_eps_m_s,
        coal_per_chain_kg_per_m=conveyor.coal_per_chain_kg_per_m,
        takeup_k=kc,
        takeup_c=cc,
        takeup_m=mc,
        takeup_f0=2.0 * t0 * nc,
        pretension_n=t0,
        beta_s=beta,
        point_positions_m=contact_point_positions(conveyor),
        scraper_count=count,
        options=opts,
    )
