"""Ground truth for evaluation: a per-control-period record (CSV file, or any other sink later,
e.g. the telemetry fan-out) and the truth-based summary."""

from __future__ import annotations

import csv
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any, Protocol

import numpy as np

STATE_COLUMNS = (
    "load_x_m", "load_y_m", "load_z_m", "load_vx_m_s", "load_vy_m_s", "load_vz_m_s",
    "quad_x_m", "quad_y_m", "quad_z_m", "quad_vx_m_s", "quad_vy_m_s", "quad_vz_m_s",
    "roll_rad", "pitch_rad", "yaw_rad", "rate_x_rad_s", "rate_y_rad_s", "rate_z_rad_s",
)
COLUMNS = ("t_s", *STATE_COLUMNS, "tau_x_nm", "tau_y_nm", "tau_z_nm", "thrust_n", "tension_n",
           "taut", "load_grounded", "quad_grounded", "armed", "mode")


@dataclass(frozen=True)
class TruthSample:
    """One control period of truth: world ENU z-up, body FLU (the internal state layout)."""

    t_s: float
    x18: np.ndarray
    applied_input: np.ndarray  # (tau1, tau2, tau3 [N m], thrust [N]) as acted
    tension_n: float
    taut: bool
    load_grounded: bool
    quad_grounded: bool
    armed: bool
    mode: str


class TruthSink(Protocol):
    """Where the truth of each control period goes (a CSV record, a Zenoh publisher)."""

    def write(self, sample: TruthSample) -> None:
        """Take one control period's truth.

        Parameters
        ----------
        sample : TruthSample
            The truth (world ENU z-up, body FLU).
        """
        ...

    def close(self) -> None:
        """Flush and release (at the end of the run)."""
        ...


class CsvTruthRecord:
    """Truth record as CSV (header :data:`COLUMNS`, floats with 17 significant digits so that two
    runs can be compared byte for byte).

    Parameters
    ----------
    path : str or pathlib.Path
        The CSV file, created or truncated.

    Parameters
    ----------
    path : str or pathlib.Path
        The CSV file, created or truncated.
    """

    def __init__(self, path: str | Path) -> None:
        self._file: IO[str] = open(path, "w", newline="", encoding="utf-8")  # noqa: SIM115
        self._csv = csv.writer(self._file)
        self._csv.writerow(COLUMNS)

    def write(self, s: TruthSample) -> None:
        """Append one row.

        Parameters
        ----------
        s : TruthSample
            The control period's truth.
        """
        nums = [s.t_s, *s.x18.tolist(), *s.applied_input.tolist(), s.tension_n]
        self._csv.writerow([f"{v:.17g}" for v in nums]
                           + [int(s.taut), int(s.load_grounded), int(s.quad_grounded),
                              int(s.armed), s.mode])

    def close(self) -> None:
        """Close the file."""
        self._file.close()


class TruthPublisherSink:
    """Truth over the telemetry fan-out: ``tpf/<vehicle>/truth/state`` (schema ``tpf.Truth``),
    decimated to ``rate_hz``; ``publish`` is the never-blocking
    :meth:`tpf_offboard.telemetry.zenoh_io.TelemetryPublisher.publish`.

    Parameters
    ----------
    publish : callable
        ``publish(key_suffix, msg)``, never blocking.
    rate_hz : float
        The published rate [Hz, plant time].

    Parameters
    ----------
    publish : callable
        ``publish(key_suffix, msg)``, never blocking.
    rate_hz : float
        The published rate [Hz, plant time].
    """

    def __init__(self, publish: Callable[[str, Any], None], rate_hz: float = 50.0) -> None:
        from tpf_offboard.telemetry import keys
        from tpf_offboard.telemetry.schemas import TruthMsg

        self._publish = publish
        self._key = keys.TRUTH
        self._msg = TruthMsg
        self._period_s = 1.0 / rate_hz
        self._next_s = -1.0

    def write(self, s: TruthSample) -> None:
        """Publish ``s`` if a period has passed since the last one published.

        Parameters
        ----------
        s : TruthSample
            The control period's truth.
        """
        if s.t_s + 1e-9 < self._next_s:
            return
        self._next_s = s.t_s + self._period_s
        self._publish(self._key, self._msg.from_state_vector(s.t_s, s.x18, s.tension_n, s.taut))

    def close(self) -> None:
        """Nothing to do (the publisher is closed by its owner)."""
        pass
