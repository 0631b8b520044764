"""Physical parameters of the vehicle and its payload."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from importlib import resources
from typing import Any

import numpy as np
import yaml


@dataclass(frozen=True)
class VehicleParams:
    """Quadrotor + point-mass payload on a massless cable (SI units)."""

    quad_mass_kg: float = 0.85
    payload_mass_kg: float = 0.13
    inertia_kg_m2: tuple[float, float, float] = (0.01, 0.0082, 0.0148)
    cable_length_m: float = 1.0
    gravity_m_s2: float = 9.81
    max_thrust_n: float = 16.0
    max_torque_nm: float = 0.8

    @property
    def total_mass_kg(self) -> float:
        """Vehicle plus payload mass [kg]."""
        return self.quad_mass_kg + self.payload_mass_kg

    @property
    def hover_thrust_n(self) -> float:
        """Thrust that holds the vehicle and its hanging payload at rest [N]."""
        return self.total_mass_kg * self.gravity_m_s2

    @property
    def hover_tension_n(self) -> float:
        """Cable tension of the hanging payload at rest, m_l g [N]."""
        return self.payload_mass_kg * self.gravity_m_s2

    def replace(self, **changes: Any) -> VehicleParams:
        """A copy with some fields changed.

        Parameters
        ----------
        **changes
            Field name -> new value (units as the field names say).

        Returns
        -------
        VehicleParams
        """
        return dataclasses.replace(self, **changes)

    def perturbed(
        self,
        rng: np.random.Generator,
        mass_frac: float = 0.01,
        length_frac: float = 0.01,
        inertia_frac: float = 0.10,
    ) -> VehicleParams:
        """A copy with each parameter scaled by 1 + U(-frac, frac) (the paper's Sec. V levels).

        Parameters
        ----------
        rng : numpy.random.Generator
            The draws' source.
        mass_frac : float
            Relative spread of both masses.
        length_frac : float
            Relative spread of the cable length.
        inertia_frac : float
            Relative spread of each principal inertia.

        Returns
        -------
        VehicleParams
        """

        def scale(frac: float) -> float:
            return float(1.0 + rng.uniform(-frac, frac))

        inertia = tuple(float(j * scale(inertia_frac)) for j in self.inertia_kg_m2)
        return self.replace(
            quad_mass_kg=self.quad_mass_kg * scale(mass_frac),
            payload_mass_kg=self.payload_mass_kg * scale(mass_frac),
            cable_length_m=self.cable_length_m * scale(length_frac),
            inertia_kg_m2=(inertia[0], inertia[1], inertia[2]),
        )


VEHICLE_FIELDS = frozenset(f.name for f in dataclasses.fields(VehicleParams))


def default_vehicle_dict() -> dict[str, Any]:
    """The bundled Table I parameter file (tpf_offboard/data/qdrone.yaml) as a dict.

    Returns
    -------
    dict
        Field name -> value, units in the names (``quad_mass_kg``, ...).
    """
    text = resources.files("tpf_offboard").joinpath("data/qdrone.yaml").read_text()
    data: dict[str, Any] = yaml.safe_load(text)
    return data


def default_vehicle() -> VehicleParams:
    """The bundled Table I vehicle (the QDrone of the paper).

    Returns
    -------
    VehicleParams
    """
    d = default_vehicle_dict()
    d["inertia_kg_m2"] = tuple(d["inertia_kg_m2"])
    return VehicleParams(**d)
