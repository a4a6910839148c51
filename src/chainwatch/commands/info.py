"""The work of ``chainwatch info``."""

from __future__ import annotations

from typing import Any

import click

from chainwatch.commands import echo_warnings
from chainwatch.conveyor import load_conveyor
from chainwatch.describe import describe
from chainwatch.fileio import (
    strict_json,
)

__all__ = ["cmd_info"]


def _info_text(rep: dict[str, Any]) -> str:
    m = rep["element_mass_kg"]
    k = rep["element_stiffness_n_per_m"]
    lines = [
        f"conveyor      {rep['name']}  ({rep['source']})",
        f"elements      n = {rep['n']}, element length "
        + (f"{rep['element_length_m']:.3f} m" if rep["element_length_min_m"]
           == rep["element_length_max_m"] else
           f"{rep['element_length_min_m']:.3f} .. {rep['element_length_max_m']:.3f} m")
        + f", loop {rep['loop_length_m']:.1f} m, {rep['num_chains']} chain(s)",
        f"element mass  {min(m):.2f} .. {max(m):.2f} kg",
        f"stiffness     {min(k):.4g} .. {max(k):.4g} N/m  (EA {rep['axial_stiffness_n']:.3g} N)",
        f"sprocket      R = {rep['pitch_radius_m']:.4f} m, chain speed "
        f"{rep['chain_speed_m_s']:.3f} m/s",
        f"frequencies   lowest elastic {rep['lowest_elastic_frequency_hz']:.3f} Hz, highest "
        f"{rep['highest_frequency_hz']:.2f} Hz (undamped); fastest eigenvalue "
        f"{rep['max_eigenvalue_magnitude_1_per_s']:.4g} 1/s",
        f"steady        tension {rep['min_tension_n'] / 1e3:.2f} kN (point "
        f"{rep['min_tension_point']}) .. {rep['max_tension_n'] / 1e3:.2f} kN (point "
        f"{rep['max_tension_point']}); torques head {rep['steady_torque_head_n_m'] / 1e3:.2f} "
        f"kN m, tail {rep['steady_torque_tail_n_m'] / 1e3:.2f} kN m",
        f"strength      max tension {rep['max_tension_n'] / 1e3:.1f} kN vs breaking force "
        f"{rep['breaking_force_n'] / 1e3:.0f} kN: "
        + (f"safety factor {rep['safety_factor']:.2f}" if rep.get("safety_factor") is not None
           else "no safety factor (the steady tension is not positive everywhere)"),
    ]
    return "\n".join(lines)


def cmd_info(conveyor: str, as_json: bool) -> None:
    """Summarise CONVEYOR: elements, natural frequencies, steady tension, strength."""
    rep = describe(load_conveyor(conveyor))
    echo_warnings(rep.get("warnings", []))
    if as_json:
        click.echo(strict_json(rep))
    else:
        click.echo(_info_text(rep))
