"""Conveyor description: a validated TOML file (or a shipped preset) and its derived quantities.

This module is the root of the dependency arrows: the linear model, the virtual prototype and every
later stage read a :class:`Conveyor`; nothing here imports them.  All values are SI: metres,
kilograms, newtons, seconds, radians.  Contact points and elements are 1-based in the file (see
:mod:`chainwatch.points`).

A description looks like this (every table and field is documented on its model class below)::

    name = "my_face"
    n_elements = 146
    num_chains = 2

    [chain]
    wire_diameter_m = 0.048
    pitch_m = 0.152
    mass_per_m_kg = 48.5
    axial_stiffness_n = 1.9e8

    [geometry]
    loop_length_m = 602.0          # or element_length_m
    sprocket_element_length_m = 4.2  # optional: elements 1 and n/2+1 (the sprocket wraps)

    [damping]
    ratio = 0.05                   # on the first elastic mode, or coefficient_n_s_per_m

    [sprocket]
    teeth = 8                      # pitch_radius_m computed from the round-link formula

    [drives.head]
    speed_rad_s = 3.333
    ramp_s = 1.0
    ramp_shape = "smooth"          # or "linear", "s-curve"
    torque_share = 2.0

    [drives.tail]
    speed_rad_s = 3.333
    ramp_s = 1.0
    torque_share = 1.0

    [load]
    coal_kg_per_m = 534.0

    [friction]
    chain_trough = 0.35            # both strands, unless chain_trough_carrying/_return is given
    coal_trough = 0.5

    [tension]
    pretension_n = 250e3

    [sensors]
    left = [10, 30, 50]
    noise_n = 2000.0
    sample_rate_hz = 1000.0

    [estimator]                    # optional: how the estimator predicts (see Estimator)
    time_update = "coulomb"        # default "linear"

    [[element]]                    # per-element overrides (wear, faults, lengths)
    index = 37
    stiffness_n_per_m = 2.0e7

Element lengths and positions
-----------------------------
Element j (1..n) is a piece of chain of length l_j, its mass lumped at its centre; element 1 is
centred on the tail sprocket (0 m) and element n/2 + 1 on the head sprocket.  Contact point i is
the end of element i (where element i + 1 begins), so link i, whose stiffness and damping are
those of contact point i, spans the centres of elements i and i + 1: its length is
lambda_i = (l_i + l_{i+1}) / 2 and k_i = EA / lambda_i.  The loop length is the sum of the l_j.
Elements with a length of their own (``geometry.sprocket_element_length_m``, ``[[element]]
length_m``) keep it; the others have ``geometry.element_length_m`` each, or share equally what
``geometry.loop_length_m`` leaves.  Positions along the loop are metres from the tail sprocket
in the direction of travel (:meth:`Conveyor.point_position_m`, :meth:`Conveyor.nearest_point`).
"""

from __future__ import annotations

import math
import re
import tomllib
from dataclasses import dataclass
from functools import cached_property
from importlib import resources
from pathlib import Path
from typing import Annotated, Any, Literal

import numpy as np
from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    ValidationError,
    field_validator,
    model_validator,
)

from chainwatch.errors import ConfigError
from chainwatch.points import check_points, to_index, to_point

__all__ = [
    "GRAVITY",
    "MAX_ELEMENTS",
    "RAMP_SHAPES",
    "Conveyor",
    "ElementArrays",
    "list_presets",
    "load_conveyor",
    "ramp_fraction",
    "ramp_peak_rate",
    "round_link_pitch_radius",
]

#: Standard gravity, m/s^2.
GRAVITY = 9.80665

#: Largest ``n_elements``: the modal analysis (``chainwatch info``) and the observer design work
#: on dense 2n x 2n matrices, whose eigen-decomposition and Riccati solution take time growing
#: as n^3 (minutes at n = 1000) and memory as n^2.
MAX_ELEMENTS = 1000

Positive = Annotated[float, Field(gt=0, allow_inf_nan=False)]
NonNegative = Annotated[float, Field(ge=0, allow_inf_nan=False)]
Coefficient = Annotated[float, Field(ge=0, le=2, allow_inf_nan=False)]

#: Start-up ramp shapes: speed fraction w(x) at x = t / ramp_s in [0, 1].
#: ``smooth``: (1 - cos(pi x)) / 2 (zero acceleration at both ends); ``linear``: x (constant
#: acceleration); ``s-curve``: 10 x^3 - 15 x^4 + 6 x^5 (zero acceleration and jerk at both ends).
RAMP_SHAPES = ("smooth", "linear", "s-curve")

#: Peak of dw/dx of each ramp shape: the peak acceleration is this x speed / ramp_s.
_RAMP_PEAK = {"smooth": math.pi / 2, "linear": 1.0, "s-curve": 1.875}


def ramp_fraction(x: np.ndarray | float, shape: str) -> np.ndarray:
    """Speed fraction (0..1) of a start-up ramp of ``shape`` at x = t / ramp_s (clipped to 0..1).

    See :data:`RAMP_SHAPES`.  Returns an array of the shape of ``x``.
    """
    u = np.clip(np.asarray(x, dtype=float), 0.0, 1.0)
    if shape == "smooth":
        return 0.5 * (1.0 - np.cos(np.pi * u))
    if shape == "linear":
        return u
    if shape == "s-curve":
        return u**3 * (10.0 - 15.0 * u + 6.0 * u**2)
    raise ConfigError(f"ramp_shape: must be one of {', '.join(RAMP_SHAPES)} (got {shape!r})")


def ramp_peak_rate(shape: str) -> float:
    """Peak of d(speed fraction)/d(t / ramp_s) of a ramp ``shape`` (pi/2, 1 or 1.875)."""
    if shape not in _RAMP_PEAK:
        raise ConfigError(f"ramp_shape: must be one of {', '.join(RAMP_SHAPES)} (got {shape!r})")
    return _RAMP_PEAK[shape]


def round_link_pitch_radius(pitch_m: float, wire_diameter_m: float, teeth: int) -> float:
    """Pitch radius (m) of a round-link chain sprocket with ``teeth`` pockets.

    ``R = 0.5 * sqrt((p / sin(90 deg / z))**2 + (d / cos(90 deg / z))**2)``; for the paper's
    48x152 chain and z = 8 this gives 0.390 m, matching 1.0 m/s at 2.56 rad/s.
    """
    half = math.pi / (2 * teeth)
    return 0.5 * math.hypot(pitch_m / math.sin(half), wire_diameter_m / math.cos(half))


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class Chain(_Strict):
    """Round-link chain, one strand.

    Attributes
    ----------
    wire_diameter_m : link wire diameter d (m), e.g. 0.048 for 48x152 chain.
    pitch_m : inner link length p (m), e.g. 0.152.
    mass_per_m_kg : chain mass per metre of one strand (kg/m).
    axial_stiffness_n : EA (N).  Default: OrcaFlex studless rule EA = 0.854e11 * d**2 N (d in m).
    grade_mpa : chain grade (MPa); sets the default breaking force.
    breaking_force_n : minimum breaking force (N).  Default: grade * 2 * pi * d**2 / 4.
    """

    wire_diameter_m: Positive
    pitch_m: Positive
    mass_per_m_kg: Positive
    axial_stiffness_n: Positive | None = None
    grade_mpa: Positive = 800.0
    breaking_force_n: Positive | None = None

    @model_validator(mode="after")
    def _link_shape(self) -> Chain:
        if self.pitch_m <= 2 * self.wire_diameter_m:
            raise ValueError(
                f"pitch_m ({self.pitch_m}) must exceed twice wire_diameter_m "
                f"({self.wire_diameter_m}) for a round link"
            )
        return self

    @property
    def ea_n(self) -> float:
        """Axial stiffness EA (N), given or from the OrcaFlex studless-chain rule."""
        if self.axial_stiffness_n is not None:
            return self.axial_stiffness_n
        return 0.854e11 * self.wire_diameter_m**2

    @property
    def mbf_n(self) -> float:
        """Minimum breaking force (N), given or from the grade: grade * 2 * (pi d^2 / 4)."""
        if self.breaking_force_n is not None:
            return self.breaking_force_n
        return self.grade_mpa * 1e6 * 2 * math.pi * self.wire_diameter_m**2 / 4


class Geometry(_Strict):
    """Loop size and element lengths.

    Give exactly one of ``loop_length_m`` (m, the sum of the element lengths) and
    ``element_length_m`` (m, the length of every element without a length of its own).
    ``sprocket_element_length_m`` (m) is the length of elements 1 and n/2 + 1, the chain
    wrapped round the tail and head sprockets (e.g. a multibody loop's 1.67 m sprocket wraps
    against 0.29 m elements on the strands); ``[[element]] length_m`` sets any element's.
    """

    loop_length_m: Positive | None = None
    element_length_m: Positive | None = None
    sprocket_element_length_m: Positive | None = None

    @model_validator(mode="after")
    def _exactly_one(self) -> Geometry:
        if (self.loop_length_m is None) == (self.element_length_m is None):
            raise ValueError("give exactly one of loop_length_m and element_length_m")
        return self


class Damping(_Strict):
    """Chain damping: a ratio on the first elastic mode, or an explicit element coefficient.

    ``ratio`` (0 <= ratio < 1) sets stiffness-proportional damping c_j = beta * k_j with
    beta = 2 * ratio / omega_1, omega_1 the first elastic angular frequency of the uniform ring
    (base element mass and stiffness, overrides excluded).  ``coefficient_n_s_per_m`` sets
    c_j directly (N s/m per element) for elements of the mean length L / n; with element
    lengths of their own, c_j = beta k_j with beta = coefficient / (EA n / L), so the damping,
    like the stiffness, follows each link's length.
    """

    ratio: Annotated[float, Field(ge=0, lt=1, allow_inf_nan=False)] | None = None
    coefficient_n_s_per_m: NonNegative | None = None

    @model_validator(mode="after")
    def _exactly_one(self) -> Damping:
        if (self.ratio is None) == (self.coefficient_n_s_per_m is None):
            raise ValueError("give exactly one of ratio and coefficient_n_s_per_m")
        return self


class Sprocket(_Strict):
    """Drive sprockets (head and tail alike): ``teeth`` z, and ``pitch_radius_m`` R (m).

    R defaults to the round-link formula :func:`round_link_pitch_radius`.
    """

    teeth: Annotated[int, Field(ge=3, le=40)]
    pitch_radius_m: Positive | None = None


class Drive(_Strict):
    """A speed-controlled drive.

    Attributes
    ----------
    speed_rad_s : steady sprocket angular speed (rad/s) after start-up.
    ramp_s : duration of the start-up from rest (s); 0 means a step.
    ramp_shape : the start-up's speed shape, one of :data:`RAMP_SHAPES` (``smooth``, the
        half-cosine, by default; ``linear``; ``s-curve``), see :func:`ramp_fraction`.
    torque_share : relative weight of this drive in the steady torque split (head 2, tail 1
        means 2:1); weights are normalised over the two drives.
    """

    speed_rad_s: Positive
    ramp_s: NonNegative = 1.0
    ramp_shape: Literal["smooth", "linear", "s-curve"] = "smooth"
    torque_share: Positive = 1.0

    def speed_at(self, t_s: np.ndarray | float) -> np.ndarray:
        """Speed reference (rad/s) at ``t_s`` (s from start-up): the ramp, then the steady speed."""
        t = np.asarray(t_s, dtype=float)
        if self.ramp_s <= 0:
            return np.where(t > 0, self.speed_rad_s, 0.0)
        return self.speed_rad_s * ramp_fraction(t / self.ramp_s, self.ramp_shape)


class Drives(_Strict):
    """The head (maingate) drive on element n/2+1 and the tail (tailgate) drive on element 1."""

    head: Drive
    tail: Drive

    @model_validator(mode="after")
    def _one_speed(self) -> Drives:
        h, t = self.head.speed_rad_s, self.tail.speed_rad_s
        if abs(h - t) > 1e-9 * max(h, t):
            raise ValueError(
                f"tail.speed_rad_s ({t}) must equal head.speed_rad_s ({h}): "
                "a closed chain loop on equal sprockets runs at one speed"
            )
        return self


class Load(_Strict):
    """Conveyed load and flights.

    Attributes
    ----------
    coal_kg_per_m : coal on the carrying strand per metre of face, whole conveyor (kg/m); it is
        shared equally by the chains.
    scraper_mass_kg : mass of one scraper (flight bar) (kg), shared equally by the chains.
    scraper_spacing_m : distance between scrapers along the chain (m).
    """

    coal_kg_per_m: NonNegative = 0.0
    scraper_mass_kg: NonNegative = 0.0
    scraper_spacing_m: Positive = 1.0


class Friction(_Strict):
    """Coulomb friction coefficients on the trough (pan).

    Attributes
    ----------
    chain_trough : chain and flights on the trough, both strands unless a strand has its own.
    chain_trough_carrying : chain and flights on the carrying strand (default ``chain_trough``).
    chain_trough_return : chain and flights on the return strand (default ``chain_trough``).
    coal_trough : coal on the trough (the carrying strand; the return strand carries none).
    """

    chain_trough: Coefficient = 0.35
    chain_trough_carrying: Coefficient | None = None
    chain_trough_return: Coefficient | None = None
    coal_trough: Coefficient = 0.5

    @property
    def carrying(self) -> float:
        """Chain coefficient of the carrying strand."""
        c = self.chain_trough_carrying
        return self.chain_trough if c is None else c

    @property
    def returning(self) -> float:
        """Chain coefficient of the return strand."""
        r = self.chain_trough_return
        return self.chain_trough if r is None else r


class Tension(_Strict):
    """Take-up: ``pretension_n`` is the uniform static tension (N) at standstill.

    The closed loop conserves its total stretch, so the pretension is also the stiffness-weighted
    mean tension while running.
    """

    pretension_n: NonNegative


class Sensors(_Strict):
    """Tension-sensor layout: 1-based contact points on each chain, noise and sample rate.

    Attributes
    ----------
    left, right : contact points (1..n) with a tension sensor on the left / right chain.
    noise_n : standard deviation of the tension measurement noise (N).
    sample_rate_hz : sample rate of the tension sensors and drive signals (Hz).
    offset_n : per-sensor zero offset (N), keyed by the recording's column name
        (``tension_left_5 = 850.0``): what the sensor reads above the true tension; the
        estimator subtracts it from every reading of that column (``chainwatch fit`` measures
        it).  A column not named has no offset.
    """

    left: list[int] = Field(default_factory=list)
    right: list[int] = Field(default_factory=list)
    noise_n: NonNegative = 2000.0
    sample_rate_hz: Positive = 1000.0
    offset_n: dict[str, Annotated[float, Field(allow_inf_nan=False)]] = Field(
        default_factory=dict)


class Estimator(_Strict):
    """How chainwatch's estimator predicts the ring between two samples (a choice of the
    estimator, not a property of the face: a recording made with another choice is the same
    face).

    Attributes
    ----------
    time_update : ``"linear"`` (default): the linear model of eq (5), whose resistance is the
        Coulomb friction linearised at the steady speed (a viscous f_j v_j); every observer,
        full or lumped, runs it compiled.  ``"coulomb"``: the full observer predicts with each
        element's own smoothed Coulomb force F_j tanh(v_j / ``friction_speed_m_s``)
        (F_j = f_j v0, the description's Coulomb force) and tension-only links (a link
        carries no compression), the ring's mass-weighted mean speed held to the measured
        chain speed by f_j (vbar - v_meas); its gain is the linear design's
        (:mod:`chainwatch.coulomb_update`).  Full observer only (``i0 = 1``), with the
        measured drive speeds; a plain loop, about 0.1-0.2 ms per sample.  It chooses the
        prediction of :func:`chainwatch.tdea.estimate_recording` (``chainwatch estimate``):
        fault detection, ``validate``, ``fit`` and ``reproduce`` run their observers with the
        linear update whatever it says.
    friction_speed_m_s : speed scale v_eps (m/s) of the smoothed Coulomb law
        tanh(v / v_eps) of ``time_update = "coulomb"``.
    """

    time_update: Literal["linear", "coulomb"] = "linear"
    friction_speed_m_s: Positive = 0.01


class ElementOverride(_Strict):
    """Per-element values that replace the uniform ones for element ``index`` (1..n).

    The stiffness and damping of element j are those of link j, i.e. of contact point j (joining
    element j and j+1).  The damping follows a stiffness override (c = beta k) unless
    ``damping_n_s_per_m`` is given, so ``stiffness_n_per_m = 0`` is a broken link.
    ``mass_kg`` is the whole moving mass of the element (chain, flights and coal);
    ``resistance_n_s_per_m`` the whole resistance of the place the element occupies (f_j, the
    Coulomb force at the steady speed over that speed).  ``length_m`` (m) is the element's
    length; the uniform stiffness, damping, mass and resistance of the element and its link
    follow it (an explicit override wins).
    """

    index: int
    length_m: Positive | None = None
    mass_kg: Positive | None = None
    stiffness_n_per_m: NonNegative | None = None
    damping_n_s_per_m: NonNegative | None = None
    resistance_n_s_per_m: NonNegative | None = None


class ConveyorSpec(_Strict):
    """The whole description, as read from TOML.  Use :class:`Conveyor` for derived values."""

    name: str = "conveyor"
    description: str = ""
    n_elements: int = 146
    num_chains: Literal[1, 2] = 2
    chain: Chain
    geometry: Geometry
    damping: Damping
    sprocket: Sprocket
    drives: Drives
    load: Load = Field(default_factory=Load)
    friction: Friction = Field(default_factory=Friction)
    tension: Tension
    sensors: Sensors = Field(default_factory=Sensors)
    element: list[ElementOverride] = Field(default_factory=list)
    estimator: Estimator = Field(default_factory=Estimator)
    sources: dict[str, str] = Field(default_factory=dict)

    @field_validator("n_elements")
    @classmethod
    def _even_n(cls, n: int) -> int:
        if n < 4 or n % 2:
            raise ValueError("must be even and >= 4")
        if n > MAX_ELEMENTS:
            raise ValueError(
                f"at most {MAX_ELEMENTS}: the modal analysis and the observer design use dense "
                f"2n x 2n matrices whose decomposition takes time growing as n^3 (minutes at "
                f"n = {MAX_ELEMENTS}, hours and gigabytes beyond); describe a long loop with "
                "fewer, longer elements (geometry.element_length_m)"
            )
        return n

    @model_validator(mode="after")
    def _points_in_range(self) -> ConveyorSpec:
        n = self.n_elements
        check_points(self.sensors.left, n, field="sensors.left")
        check_points(self.sensors.right, n, field="sensors.right")
        for key in self.sensors.offset_n:
            m = re.fullmatch(r"tension_(left|right)_([0-9]+)", key)
            if m is None or not 1 <= int(m.group(2)) <= n:
                raise ValueError(f"sensors.offset_n: key {key!r} must name a tension column "
                                 f"'tension_left_<i>' or 'tension_right_<i>', i in 1..{n}")
        seen: set[int] = set()
        for k, ov in enumerate(self.element):
            if not 1 <= ov.index <= n:
                raise ValueError(f"element[{k}].index: element {ov.index} must be in 1..{n}")
            if ov.index in seen:
                raise ValueError(f"element[{k}].index: element {ov.index} is overridden twice")
            seen.add(ov.index)
        _element_lengths(self)
        return self


def _element_lengths(spec: ConveyorSpec) -> np.ndarray:
    """Lengths l_j (m) of elements 1..n (0-based array); ValueError naming the field if the
    given lengths cannot make up the loop."""
    n, g = spec.n_elements, spec.geometry
    own = np.full(n, np.nan)
    if g.sprocket_element_length_m is not None:
        own[[0, n // 2]] = g.sprocket_element_length_m
    for ov in spec.element:
        if ov.length_m is not None:
            own[to_index(ov.index, n, what="element")] = ov.length_m
    free = np.isnan(own)
    if g.element_length_m is not None:
        return np.where(free, g.element_length_m, own)
    fixed = float(np.sum(own[~free]))
    if not free.any():
        if abs(fixed - g.loop_length_m) > 1e-9 * g.loop_length_m:
            raise ValueError(
                f"geometry.loop_length_m: {g.loop_length_m} m, but the {n} element lengths "
                f"given sum to {fixed:.6g} m; give the sum, or leave an element without a length"
            )
        return own
    rest = g.loop_length_m - fixed
    if not rest > 0:
        raise ValueError(
            f"geometry.loop_length_m: {g.loop_length_m} m leaves {rest:.6g} m for the "
            f"{int(free.sum())} elements without a length of their own (the others take "
            f"{fixed:.6g} m); make the loop longer or the given lengths shorter"
        )
    if free.all():
        return np.full(n, g.loop_length_m / n)
    return np.where(free, rest / int(free.sum()), own)


@dataclass(frozen=True)
class ElementArrays:
    """Per-element parameters of one chain loop, 0-based arrays of length n (SI units).

    Attributes
    ----------
    mass_kg : m_j, moving mass of element j (chain, flights' share, coal on the carrying strand).
    stiffness_n_per_m : k_j, stiffness of link j (contact point j).
    damping_n_s_per_m : c_j, damping of link j.
    resistance_n_s_per_m : f_j, viscous resistance of element j to ground (the linear model's
        equivalent of the Coulomb friction at the steady speed: f_j = F_j / v0).
    """

    mass_kg: np.ndarray
    stiffness_n_per_m: np.ndarray
    damping_n_s_per_m: np.ndarray
    resistance_n_s_per_m: np.ndarray

    @property
    def n(self) -> int:
        return int(self.mass_kg.size)


class Conveyor:
    """A validated conveyor description with its derived quantities.

    Build one with :func:`load_conveyor` (preset name or TOML path) or :meth:`from_dict`.
    """

    def __init__(self, spec: ConveyorSpec, source: str = "<dict>") -> None:
        self.spec = spec
        self.source = source

    # ----------------------------------------------------------------- construction
    @classmethod
    def from_dict(cls, data: dict[str, Any], source: str = "<dict>") -> Conveyor:
        """Validate a description held in a dict (the parsed TOML)."""
        try:
            spec = ConveyorSpec.model_validate(data)
        except ValidationError as exc:
            raise ConfigError(_format_validation_error(exc, source)) from None
        return cls(spec, source)

    def replace(self, **changes: Any) -> Conveyor:
        """A copy with top-level tables replaced, e.g. ``replace(n_elements=50)``; re-validated."""
        data = self.spec.model_dump()
        data.update(changes)
        return Conveyor.from_dict(data, source=f"{self.source} (modified)")

    # ----------------------------------------------------------------- basic properties
    @property
    def name(self) -> str:
        return self.spec.name

    @property
    def n(self) -> int:
        """Number of elements (and contact points) of one chain loop."""
        return self.spec.n_elements

    @property
    def uniform_lengths(self) -> bool:
        """True when no element has a length of its own (all are L / n)."""
        g = self.spec.geometry
        return g.sprocket_element_length_m is None and all(
            ov.length_m is None for ov in self.spec.element
        )

    @cached_property
    def element_lengths_m(self) -> np.ndarray:
        """Lengths l_j (m) of elements 1..n, 0-based array of shape (n,); they sum to the loop."""
        if self.uniform_lengths:
            g = self.spec.geometry
            loop = g.loop_length_m if g.loop_length_m is not None else g.element_length_m * self.n
            out = np.full(self.n, loop / self.n)
        else:
            out = _element_lengths(self.spec)
        out.setflags(write=False)
        return out

    @property
    def link_lengths_m(self) -> np.ndarray:
        """Lengths lambda_i = (l_i + l_{i+1}) / 2 (m) of links 1..n (centre of element i to
        centre of element i + 1), shape (n,)."""
        ell = self.element_lengths_m
        return 0.5 * (ell + np.roll(ell, -1))

    @property
    def loop_length_m(self) -> float:
        """Loop length L (m): the sum of the element lengths."""
        g = self.spec.geometry
        if g.loop_length_m is not None:
            return g.loop_length_m
        if self.uniform_lengths:
            return g.element_length_m * self.n
        return float(np.sum(self.element_lengths_m))

    @property
    def element_length_m(self) -> float:
        """Mean element length L / n (m); every element's length when the lengths are uniform."""
        return self.loop_length_m / self.n

    @property
    def element_positions_m(self) -> np.ndarray:
        """Positions (m) of the centres of elements 1..n along the loop from the tail sprocket,
        shape (n,): element 1 at 0, element j + 1 at element j's plus lambda_j."""
        lam = self.link_lengths_m
        return np.concatenate([[0.0], np.cumsum(lam[:-1])])

    @property
    def head_position_m(self) -> float:
        """Position (m) of the head sprocket along the loop: the centre of element n/2 + 1
        (L / 2 when the lengths are symmetric)."""
        return float(self.element_positions_m[self.n // 2])

    @property
    def contact_point_positions_m(self) -> np.ndarray:
        """Positions (m) of contact points 1..n along the loop from the tail sprocket, shape
        (n,): the end of element i, i.e. (i - 1/2) L / n for uniform lengths."""
        ell = self.element_lengths_m
        if self.uniform_lengths:
            return (np.arange(1, self.n + 1) - 0.5) * self.loop_length_m / self.n
        return self.element_positions_m + 0.5 * ell

    def point_position_m(self, point: int) -> float:
        """Position (m) along the loop from the tail sprocket of 1-based contact ``point``."""
        return float(self.contact_point_positions_m[to_index(point, self.n)])

    def nearest_point(self, position_m: float) -> int:
        """The 1-based contact point nearest ``position_m`` (m along the loop from the tail
        sprocket, in the direction of travel; taken modulo the loop length).

        Raises
        ------
        ConfigError
            If ``position_m`` is not a finite number.
        """
        if isinstance(position_m, bool) or not isinstance(position_m, int | float | np.number) \
                or not math.isfinite(position_m):
            raise ConfigError(f"position_m: must be a finite number of metres (got {position_m!r})")
        big_l = self.loop_length_m
        d = np.abs(self.contact_point_positions_m - float(position_m) % big_l)
        d = np.minimum(d, big_l - d)
        return to_point(int(np.argmin(d)))

    @property
    def face_length_m(self) -> float:
        """Length of one strand (m): half the loop."""
        return self.loop_length_m / 2

    @property
    def pitch_radius_m(self) -> float:
        s = self.spec.sprocket
        if s.pitch_radius_m is not None:
            return s.pitch_radius_m
        c = self.spec.chain
        return round_link_pitch_radius(c.pitch_m, c.wire_diameter_m, s.teeth)

    @property
    def chain_speed_m_s(self) -> float:
        """Steady chain speed v0 = omega * R (m/s)."""
        return self.spec.drives.head.speed_rad_s * self.pitch_radius_m

    @property
    def torque_shares(self) -> tuple[float, float]:
        """(head, tail) fractions of the total steady drive force, summing to 1."""
        h = self.spec.drives.head.torque_share
        t = self.spec.drives.tail.torque_share
        return h / (h + t), t / (h + t)

    @property
    def moving_mass_per_m_kg(self) -> float:
        """Chain plus this chain's share of the flights (kg/m), both strands."""
        ld = self.spec.load
        flights = ld.scraper_mass_kg / ld.scraper_spacing_m / self.spec.num_chains
        return self.spec.chain.mass_per_m_kg + flights

    @property
    def coal_per_chain_kg_per_m(self) -> float:
        """Coal carried by one chain per metre of carrying strand (kg/m)."""
        return self.spec.load.coal_kg_per_m / self.spec.num_chains

    @property
    def carrying_resistance_n_per_m(self) -> float:
        """Coulomb resistance per metre of carrying strand, one chain (N/m)."""
        fr = self.spec.friction
        return GRAVITY * (
            fr.carrying * self.moving_mass_per_m_kg
            + fr.coal_trough * self.coal_per_chain_kg_per_m
        )

    @property
    def return_resistance_n_per_m(self) -> float:
        """Coulomb resistance per metre of return strand, one chain (N/m)."""
        return GRAVITY * self.spec.friction.returning * self.moving_mass_per_m_kg

    @property
    def element_stiffness_n_per_m(self) -> float:
        """Link stiffness k = EA / l_e (N/m) of the mean element length l_e = L / n."""
        return self.spec.chain.ea_n / self.element_length_m

    @property
    def carrying_elements(self) -> np.ndarray:
        """Boolean mask (0-based) of the elements that carry coal: elements 1..n/2.

        Element 1 (on the tail sprocket) picks the coal up, element n/2+1 (on the head sprocket)
        has discharged it, so the n/2 loaded elements span the carrying strand's length.
        """
        mask = np.zeros(self.n, dtype=bool)
        mask[: self.n // 2] = True
        return mask

    def startup_speed_rad_s(self, t_s: np.ndarray | float) -> np.ndarray:
        """(2, ...) head and tail speed references (rad/s) at ``t_s`` (s from start-up), each
        drive's ramp of its ``ramp_shape`` (:func:`ramp_fraction`)."""
        drives = self.spec.drives
        return np.stack([drives.head.speed_at(t_s), drives.tail.speed_at(t_s)])

    @property
    def startup_ramp_s(self) -> float:
        """End of the drives' start-up ramp (s from start-up): the later of head and tail."""
        drives = self.spec.drives
        return max(drives.head.ramp_s, drives.tail.ramp_s)

    @property
    def first_elastic_omega_rad_s(self) -> float:
        """First elastic angular frequency of the uniform ring with coal (rad/s).

        omega_1 = 2 sqrt(k / m_mean) sin(pi / n), with m_mean the mean element mass; exact for a
        uniform ring, and the reference for the damping ratio.
        """
        m_mean = float(self._base_mass().mean())
        return 2 * math.sqrt(self.element_stiffness_n_per_m / m_mean) * math.sin(math.pi / self.n)

    @property
    def damping_time_constant_s(self) -> float:
        """beta (s) of the stiffness-proportional damping c = beta * k.

        From ``damping.ratio``: beta = 2 * ratio / omega_1; from an explicit coefficient:
        beta = c / k.  beta is a material property, independent of the discretisation.
        """
        d = self.spec.damping
        if d.ratio is not None:
            return 2 * d.ratio / self.first_elastic_omega_rad_s
        return d.coefficient_n_s_per_m / self.element_stiffness_n_per_m

    # ----------------------------------------------------------------- element arrays
    def _base_mass(self) -> np.ndarray:
        le = self.element_lengths_m
        mass = self.moving_mass_per_m_kg * le
        mass[self.carrying_elements] += self.coal_per_chain_kg_per_m * le[self.carrying_elements]
        return mass

    def element_coal_kg(self) -> np.ndarray:
        """Coal (kg) the description puts on each element of one chain, shape (n,): coal per
        chain per metre x l_j on elements 1..n/2, 0 on the return strand."""
        return np.where(self.carrying_elements,
                        self.coal_per_chain_kg_per_m * self.element_lengths_m, 0.0)

    def element_arrays(self) -> ElementArrays:
        """Per-element m_j, k_j, c_j, f_j for the linear model (eqs 1-4), overrides applied.

        m_j and f_j follow the element length l_j, k_j = EA / lambda_j and c_j = beta k_j the
        link length lambda_j (see the module docstring).
        """
        le = self.element_lengths_m
        v0 = self.chain_speed_m_s
        mass = self._base_mass()
        k = self.spec.chain.ea_n / self.link_lengths_m
        c = self.damping_time_constant_s * k
        coulomb = np.where(
            self.carrying_elements,
            self.carrying_resistance_n_per_m * le,
            self.return_resistance_n_per_m * le,
        )
        f = coulomb / v0
        for ov in self.spec.element:
            j = to_index(ov.index, self.n, what="element")
            if ov.mass_kg is not None:
                mass[j] = ov.mass_kg
            if ov.stiffness_n_per_m is not None:
                k[j] = ov.stiffness_n_per_m
                c[j] = self.damping_time_constant_s * k[j]  # c = beta k, unless given
            if ov.damping_n_s_per_m is not None:
                c[j] = ov.damping_n_s_per_m
            if ov.resistance_n_s_per_m is not None:
                f[j] = ov.resistance_n_s_per_m
        return ElementArrays(mass, k, c, f)

    def sensor_offsets_n(self, side: str, points: list[int] | tuple[int, ...]) -> np.ndarray:
        """(q,) the zero offsets (N) of the sensors at 1-based ``points`` on ``side``.

        From ``sensors.offset_n``; 0 for a sensor it does not name.
        """
        off = self.spec.sensors.offset_n
        return np.array([off.get(f"tension_{side}_{p}", 0.0) for p in points], dtype=float)

    # ----------------------------------------------------------------- presentation
    def summary(self) -> dict[str, Any]:
        """Headline description values (SI), for reports and ``chainwatch info``."""
        return {
            "name": self.name,
            "source": self.source,
            "n": self.n,
            "num_chains": self.spec.num_chains,
            "loop_length_m": self.loop_length_m,
            "element_length_m": self.element_length_m,
            "element_length_min_m": float(self.element_lengths_m.min()),
            "element_length_max_m": float(self.element_lengths_m.max()),
            "pitch_radius_m": self.pitch_radius_m,
            "chain_speed_m_s": self.chain_speed_m_s,
            "axial_stiffness_n": self.spec.chain.ea_n,
            "breaking_force_n": self.spec.chain.mbf_n,
            "pretension_n": self.spec.tension.pretension_n,
            "torque_share_head": self.torque_shares[0],
            "torque_share_tail": self.torque_shares[1],
            "sensors_left": list(self.spec.sensors.left),
            "sensors_right": list(self.spec.sensors.right),
        }

    def __repr__(self) -> str:
        return f"Conveyor({self.name!r}, n={self.n}, loop={self.loop_length_m:.1f} m)"


# --------------------------------------------------------------------- loading
def _format_validation_error(exc: ValidationError, source: str) -> str:
    """One line per problem: ``conveyor <source>: field <a.b.c>: <rule> (got <value>)``."""
    lines = []
    for err in exc.errors():
        loc = ".".join(str(p) for p in err["loc"])
        msg = err["msg"].removeprefix("Value error, ")
        if err["type"] == "extra_forbidden":
            msg = "unknown field (check the spelling against the documented fields)"
        elif err["type"] == "missing":
            msg = "required field is missing"
        got = err.get("input")
        shown = "" if err["type"] in ("missing", "model_type") or isinstance(got, dict) else (
            f" (got {got!r})"
        )
        where = f"field '{loc}': " if loc else ""
        lines.append(f"{where}{msg}{shown}")
    head = f"conveyor {source}: "
    return head + "; ".join(lines)


def list_presets() -> dict[str, str]:
    """Shipped preset names and their one-line descriptions."""
    out = {}
    for entry in sorted(resources.files("chainwatch.presets").iterdir(), key=lambda p: p.name):
        if entry.name.endswith(".toml"):
            data = tomllib.loads(entry.read_text(encoding="utf-8"))
            out[entry.name[:-5]] = data.get("description", "")
    return out


def _read_text(path: Path) -> str:
    """The UTF-8 text of a description file; :class:`ConfigError` if unreadable or binary."""
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise ConfigError(f"conveyor '{path}': cannot be read: {exc.strerror or exc}") from None
    try:
        return raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ConfigError(
            f"conveyor '{path}': not a UTF-8 text file (byte 0x{raw[exc.start]:02x} at offset "
            f"{exc.start}); a description is a TOML text file (see `chainwatch presets` for "
            "examples)"
        ) from None


def load_conveyor(name_or_path: str | Path) -> Conveyor:
    """Load a conveyor from a preset name (see :func:`list_presets`) or a TOML file path.

    Raises
    ------
    ConfigError
        If the name is neither a preset nor a readable UTF-8 text file, the TOML is malformed,
        or a value breaks a rule (``n_elements`` above :data:`MAX_ELEMENTS`, ...); the message
        names the field.
    """
    text_name = str(name_or_path)
    presets = resources.files("chainwatch.presets")
    preset = presets / f"{text_name}.toml"
    if "/" not in text_name and not text_name.endswith(".toml") and preset.is_file():
        text, source = preset.read_text(encoding="utf-8"), f"preset '{text_name}'"
    else:
        path = Path(name_or_path)
        if not path.is_file():
            known = ", ".join(list_presets())
            raise ConfigError(
                f"conveyor '{text_name}': neither a preset ({known}) nor a TOML file"
            )
        text, source = _read_text(path), f"'{path}'"
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"conveyor {source}: not valid TOML: {exc}") from None
    return Conveyor.from_dict(data, source=source)
