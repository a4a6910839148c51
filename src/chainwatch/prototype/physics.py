"""Discretisation and per-body parameters of the nonlinear double-chain virtual prototype.

Built from the conveyor description only (:class:`chainwatch.conveyor.Conveyor`); nothing here
uses the observer's linear model.

Model (one loop per chain, both chains alike unless a fault differs)
--------------------------------------------------------------------
* **Bodies.**  Each chain loop of length L is cut into N = ``refine`` x n lumped bodies
  (``refine`` bodies per observer element).  Bodies are Lagrangian: body k has an arc position
  s_k(t) along the loop, measured in the direction of travel from the tail sprocket (s = 0).
  The description's link i spans the centres of elements i and i + 1 (length lambda_i, see
  :mod:`chainwatch.conveyor`); its ``refine`` prototype links of length lambda_i / refine put
  bodies (i - 1) refine .. i refine - 1 at rest at the centre of element i and evenly after it.
  So body 0 is on the tail sprocket and body refine n/2 on the head sprocket (the centre of
  element n/2 + 1, ``Conveyor.head_position_m``), like the observer's elements 1 and n/2+1;
  with uniform lengths body k sits at k L / N.  The carrying strand is 0 < s mod L < head
  position; which bodies are on it and at a sprocket follow from s mod L at every step.
* **Mass.**  Chain mass per metre times the body's length (half its two links), plus the
  scrapers fixed to that body (each scraper's mass is shared equally by the chains); on the
  carrying strand the coal lying ahead of the body's scrapers (coal per chain per metre times
  the part of the body's span on the carrying strand) moves with it.  Coal is picked up at the
  tail and discharged at the head; its momentum flux is neglected.  ``[[element]] mass_kg``
  (the element's whole moving mass in the description) sets the bodies of that element to the
  override less the coal the description puts on the element, which they carry by position.
  It is inertia only: as in the linear model, the friction those bodies feel stays that of
  the description's chain and flights (``resistance_n_s_per_m`` sets an element's resistance).
* **Links.**  Link k joins body k and k+1 (link N-1 closes the ring).  Kelvin-Voigt and
  tension-only: T_k = max(0, k_k e_k + c_k de_k/dt) while the link is taut, 0 when slack, with
  e_k = s_{k+1} - s_k - l0_k the stretch, k_k = EA / l_k (l_k its length), c_k = beta k_k (beta =
  ``Conveyor.damping_time_constant_s``, a material constant, so the damping does not depend on
  the discretisation).  Element overrides of the description (``[[element]]``) act on the links of
  that element (stiffness and damping rescaled from the element to the link length; a
  stiffness override without a damping one keeps c = beta k, so a zero stiffness is a broken
  link).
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
  mu = ``friction.chain_trough_carrying`` / ``chain_trough_return`` (default
  ``chain_trough``) for chain and scrapers on the part of the body on that strand and
  ``friction.coal_trough`` for the coal on the carrying strand.  Where an element has
  ``[[element]] resistance_n_s_per_m`` f_j, the place it occupies (from contact point j - 1 to
  j, fixed to the frame) resists instead with f_j v0 / l_j newtons per metre of body there
  (v0 the steady chain speed), Coulomb like the rest: the description's f_j is the Coulomb
  force of element j at the steady speed over that speed.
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
from chainwatch.points import to_index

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
    body_length_m: float  # mean body length L / N, m
    body_lengths_m: np.ndarray  # (N,) length of chain each body stands for, m
    rest_positions_m: np.ndarray  # (N,) arc position of each body at rest, m
    head_position_m: float  # arc position of the head sprocket, m
    base_mass_kg: np.ndarray  # (N,) chain + scrapers of one chain, without coal
    friction_mass_kg: np.ndarray  # (N,) the same before [[element]] mass_kg overrides
    link_k: np.ndarray  # (C, N) N/m
    link_c: np.ndarray  # (C, N) N s/m
    link_l0: np.ndarray  # (C, N) unstretched length, m
    scraper_k: np.ndarray  # (N,) left-right coupling per body, N/m
    scraper_c: np.ndarray  # (N,) N s/m
    tooth_k: float
    tooth_c: float
    pitch_radius_m: float
    teeth: int
    mu_chain: float  # carrying strand
    mu_chain_return: float
    mu_coal: float
    resistance_edges_m: np.ndarray  # (n,) start of the place of element 1..n (m), increasing
    resistance_per_m: np.ndarray  # (n,) override resistance there (N per metre), -1 if none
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

    Element j (1-based) of the observer's numbering is centred at
    ``Conveyor.element_positions_m`` (element 1 on the tail sprocket, element n/2 + 1 on the
    head sprocket); contact point i is the end of element i (``Conveyor.contact_point_positions_m``:
    (i - 1/2) L / n for uniform lengths).  Point n closes the ring.
    """
    return np.array(conveyor.contact_point_positions_m, dtype=float)


def _default_refine(conveyor: Conveyor) -> int:
    if float(conveyor.link_lengths_m.min()) / 2 >= 2 * conveyor.spec.chain.pitch_m:
        return 2
    return 1


def _bodies(conveyor: Conveyor, refine: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(rest positions, link lengths, body lengths) of the N = refine n bodies (m)."""
    n = conveyor.n
    nb = refine * n
    big_l = conveyor.loop_length_m
    if conveyor.uniform_lengths:
        lb = big_l / nb
        return np.arange(nb) * lb, np.full(nb, lb), np.full(nb, lb)
    links = np.repeat(conveyor.link_lengths_m / refine, refine)
    pos = np.concatenate([[0.0], np.cumsum(links[:-1])])
    cells = 0.5 * (links + np.roll(links, 1))
    return pos, links, cells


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
    rest, link_len, cell = _bodies(conveyor, refine)
    pitch = spec.chain.pitch_m
    shortest = float(link_len.min())
    shortest_link = float(conveyor.link_lengths_m.min())
    if shortest_link < pitch * (1 - 1e-9):
        i = int(np.argmin(conveyor.link_lengths_m))
        raise ConfigError(
            f"geometry: the link from element {i + 1} to element {(i + 1) % n + 1} is "
            f"{shortest_link:.4f} m, shorter than one chain link ({pitch} m): the prototype "
            "needs elements of at least one pitch; make the loop longer, the elements fewer or "
            "the given element lengths longer"
        )
    if shortest < pitch * (1 - 1e-9):
        longest_ok = max(1, int(shortest_link / pitch))
        raise ConfigError(
            f"physics.refine: {refine} bodies per element makes a body {shortest:.4f} m long, "
            f"shorter than one chain link ({pitch} m); use refine <= {longest_ok}"
        )
    nc = spec.num_chains
    ea = spec.chain.ea_n
    beta = conveyor.damping_time_constant_s

    # scrapers: evenly spaced along the loop, fixed to the nearest body
    ld = spec.load
    n_scr = max(1, round(big_l / ld.scraper_spacing_m))
    scr_pos = np.arange(n_scr) * (big_l / n_scr)
    if conveyor.uniform_lengths:
        owner = np.rint(scr_pos / lb).astype(np.int64) % nb
    else:
        ext = np.concatenate([rest, [big_l]])
        hi = np.clip(np.searchsorted(ext, scr_pos), 1, nb)
        owner = np.where(scr_pos - ext[hi - 1] <= ext[hi] - scr_pos, hi - 1, hi) % nb
    count = np.bincount(owner, minlength=nb).astype(float)
    base_mass = spec.chain.mass_per_m_kg * cell + count * ld.scraper_mass_kg / nc
    friction_mass = base_mass.copy()

    k_link = ea / link_len
    link_k = np.tile(k_link, (nc, 1))
    link_c = beta * link_k
    # element overrides: element j's link (contact point j) -> the refine links inside it.
    # An element's stiffness k_e applies to its whole link; each of its `refine` links in
    # series then has refine * k_e (and likewise the damping).  Mass is spread evenly.
    coal_on = conveyor.element_coal_kg()
    for k, ov in enumerate(spec.element):
        j = to_index(ov.index, conveyor.n, what="element")
        sl = slice(j * refine, (j + 1) * refine)
        if ov.stiffness_n_per_m is not None:
            link_k[:, sl] = ov.stiffness_n_per_m * refine
            link_c[:, sl] = beta * link_k[:, sl]  # c = beta k, unless given
        if ov.damping_n_s_per_m is not None:
            link_c[:, sl] = ov.damping_n_s_per_m * refine
        if ov.mass_kg is not None:
            own = ov.mass_kg - coal_on[j]
            if not own > 0:
                raise ConfigError(
                    f"element[{k}].mass_kg: {ov.mass_kg} kg is not more than the "
                    f"{coal_on[j]:.6g} kg of coal the description puts on element {ov.index}; "
                    "give the element's whole moving mass (chain, flights and coal)"
                )
            base_mass[sl] = own / refine
    t0 = spec.tension.pretension_n
    with np.errstate(divide="ignore"):
        l0 = np.where(link_k > 0, link_len - t0 / np.where(link_k > 0, link_k, 1.0), link_len)
    if np.any(l0 <= 0):
        raise ConfigError("tension.pretension_n: stretches a link beyond its own length")

    # resistance overrides: a place fixed to the frame, from contact point j - 1 to j
    ends = conveyor.contact_point_positions_m
    edges = np.concatenate([[ends[-1] - big_l], ends[:-1]])
    res_per_m = np.full(n, -1.0)
    v0 = conveyor.chain_speed_m_s
    ell = conveyor.element_lengths_m
    for ov in spec.element:
        if ov.resistance_n_s_per_m is not None:
            j = to_index(ov.index, conveyor.n, what="element")
            res_per_m[j] = ov.resistance_n_s_per_m * v0 / ell[j]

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
        body_lengths_m=cell,
        rest_positions_m=rest,
        head_position_m=float(rest[refine * (n // 2)]) if not conveyor.uniform_lengths
        else 0.5 * big_l,
        base_mass_kg=base_mass,
        friction_mass_kg=friction_mass,
        link_k=link_k,
        link_c=link_c,
        link_l0=l0,
        scraper_k=scraper_k,
        scraper_c=scraper_c,
        tooth_k=k_t,
        tooth_c=c_t,
        pitch_radius_m=conveyor.pitch_radius_m,
        teeth=spec.sprocket.teeth,
        mu_chain=spec.friction.carrying,
        mu_chain_return=spec.friction.returning,
        mu_coal=spec.friction.coal_trough,
        resistance_edges_m=edges,
        resistance_per_m=res_per_m,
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
