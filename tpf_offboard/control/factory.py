"""What the companion, the offline loop and the scenario suite call each control step, whichever
law flies: the :class:`PathFollowingController` contract, and :func:`make_controller`, the one
place that turns ``controller: transverse | geometric`` into a controller.

:class:`~tpf_offboard.control.transverse.TransverseController` and
:class:`~tpf_offboard.control.geometric.GeometricController` satisfy the contract.
:func:`make_controller` reads its configuration through :class:`ControllerSpec`, which a
:class:`~tpf_offboard.mission.schema.Mission` satisfies (the control layer does not import the
mission layer).
"""

from __future__ import annotations

from typing import Literal, Protocol

import numpy as np

from tpf_offboard.control.config import (
    Compensation,
    Envelope,
    Guards,
    IntegralSchedule,
    Poles,
    Reference,
    Shaping,
)
from tpf_offboard.control.geometric import GeometricController, GeometricGains
from tpf_offboard.control.transverse import Coordinates, SaturationCounters, TransverseController
from tpf_offboard.core.params import VehicleParams
from tpf_offboard.paths.geometry import Path

ControllerKind = Literal["transverse", "geometric"]
CONTROLLERS: tuple[ControllerKind, ...] = ("transverse", "geometric")


class ControlCommand(Protocol):
    """One step's saturated output: thrust along body +b3 [N], body FLU torques [N m]."""

    @property
    def thrust_n(self) -> float:
        """Collective thrust along body +z [N], saturated."""
        ...

    @property
    def torque_nm(self) -> np.ndarray:
        """Body torques [N m], FLU, shape (3,), saturated."""
        ...

    @property
    def saturated(self) -> bool:
        """Whether a limit (thrust, torque or envelope) acted this step."""
        ...

    @property
    def coords(self) -> Coordinates | None:
        """The transverse coordinates (telemetry), None for a law that has none."""


class PathFollowingController(Protocol):
    """A path-following law: :meth:`step` once per control period on the plant state (18,
    world z-up), raising :class:`~tpf_offboard.control.transverse.ControllerRefusal` where it
    cannot act; ``counters`` counts its steps and saturations."""

    counters: SaturationCounters

    def step(self, x18: np.ndarray) -> ControlCommand:
        """The command to hold over the next period; advances the law's own states.

        Parameters
        ----------
        x18 : numpy.ndarray, shape (18,)
            The plant state (paper order, world z-up, body FLU, SI units).

        Returns
        -------
        ControlCommand
            Thrust [N] and body FLU torques [N m], saturated to the vehicle's limits.

        Raises
        ------
        ControllerRefusal
            Where the law cannot act (a non-finite state, a tilt past its guard, ...).
        """

    def compensate(
        self,
        x18: np.ndarray,
        tension_n: float,
        force_bias_n: np.ndarray,
        cable_length_m: float,
    ) -> None:
        """Hand the estimator's view of the design model's constants to the next :meth:`step`
        (each law takes what its model has and its ``compensation`` selects; :meth:`reset`
        restores the nominal ones).

        Parameters
        ----------
        x18 : numpy.ndarray, shape (18,)
            The estimated state the estimates go with.
        tension_n : float
            The cable tension [N].
        force_bias_n : numpy.ndarray, shape (6,)
            External forces on the payload then on the vehicle [N], world z-up.
        cable_length_m : float
            The cable length [m].
        """

    def reset(self, thrust_n: float | None = None) -> None:
        """Start over: the next step plans the approach from the state then. ``thrust_n`` is
        the thrust being applied at the hand-over [N] (default: hover).

        Parameters
        ----------
        thrust_n : float, optional
            The thrust applied at the hand-over [N]; None: the hover thrust.
        """

    def planned_offset(self) -> float:
        """How far from the path the shaped approach wants the payload now [m]."""

    def set_link_delay(self, delay_s: float | None) -> None:
        """The link's one-way delay [s] (0 in lockstep; None while unknown), for a law that
        schedules its gains on it (the transverse law: at its next (re)start, or at once when
        the link slows down under its fast poles).

        Parameters
        ----------
        delay_s : float or None
            The delay [s].
        """


class ControllerSpec(Protocol):
    """What :func:`make_controller` reads (a mission has all of it)."""

    @property
    def controller(self) -> ControllerKind:
        """Which law: ``transverse`` or ``geometric``."""
        ...

    @property
    def path(self) -> Path:
        """The path (its casadi maps s, along and sigma)."""
        ...

    @property
    def vehicle(self) -> VehicleParams:
        """The nominal vehicle (the design parameters)."""
        ...

    @property
    def reference(self) -> Reference:
        """The along-path reference (speed, stop point or acceleration) and heading."""
        ...

    @property
    def poles(self) -> Poles:
        """The transverse law's poles [1/s] (xi, zeta, eta, mu chains)."""
        ...

    @property
    def guards(self) -> Guards:
        """The refusal thresholds (cond(D), tilt [rad], least thrust [N])."""
        ...

    @property
    def shaping(self) -> Shaping:
        """The reference transitions' limits (acceleration [m/s^2], duration [s])."""
        ...

    @property
    def integral(self) -> bool:
        """Whether the xi1 and zeta1 chains have integral action."""
        ...

    @property
    def integral_poles(self) -> tuple[float, float]:
        """The extra pole [1/s] of each integrating chain (xi, zeta)."""
        ...

    @property
    def integral_along_pole(self) -> float | None:
        """The extra pole [1/s] of the eta chain's integrator (None: no integral along the
        path)."""
        ...

    @property
    def integral_schedule(self) -> IntegralSchedule | None:
        """Faster integral poles on a fast link (None: ``integral_poles`` always)."""
        ...

    @property
    def compensation(self) -> Compensation:
        """Which estimates the law takes in place of the design constants."""
        ...

    @property
    def envelope(self) -> Envelope:
        """The roll/pitch barrier inside the law (on/off, limit [rad])."""
        ...

    @property
    def geometric(self) -> GeometricGains:
        """The geometric law's gains."""
        ...

    @property
    def control_rate_hz(self) -> float:
        """The control rate [Hz]."""
        ...


def make_controller(
    spec: ControllerSpec,
    kind: ControllerKind | None = None,
    params: VehicleParams | None = None,
    backend: str = "auto",
) -> PathFollowingController:
    """The path-following controller of ``spec``.

    Parameters
    ----------
    spec : ControllerSpec
        Usually the mission.
    kind : {"transverse", "geometric"}, optional
        Overrides ``spec.controller``.
    params : VehicleParams, optional
        The design parameters (default: ``spec.vehicle``, the nominal vehicle).
    backend : {"auto", "compiled", "casadi"}
        How the law is evaluated (see either controller).

    Returns
    -------
    PathFollowingController
        Stepping at ``spec.control_rate_hz``.
    """
    kind = spec.controller if kind is None else kind
    p = spec.vehicle if params is None else params
    dt = 1.0 / spec.control_rate_hz
    if kind == "transverse":
        return TransverseController(
            path=spec.path, params=p, reference=spec.reference, poles=spec.poles,
            guards=spec.guards, shaping=spec.shaping, integral=spec.integral,
            integral_poles=spec.integral_poles, integral_schedule=spec.integral_schedule,
            integral_along_pole=spec.integral_along_pole,
            dt_s=dt, backend=backend,
            compensation=spec.compensation, envelope=spec.envelope)
    if kind == "geometric":
        return GeometricController(
            path=spec.path, params=p, reference=spec.reference, gains=spec.geometric,
            guards=spec.guards, shaping=spec.shaping, integral=spec.integral, dt_s=dt,
            backend=backend, compensation=spec.compensation)
    raise ValueError(f"controller {kind!r}: expected one of {', '.join(CONTROLLERS)}")
