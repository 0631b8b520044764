"""The filter's memory: a time-ordered window of measurements with the filter node after each
(a late sample is inserted where it belongs and the nodes after it are recomputed), and the
timeline of commanded inputs (each holds from its timestamp until the next). Pure bookkeeping:
the maths of a node comes from a :class:`NodeProcessor` (the filter)."""

from __future__ import annotations

import bisect
import math
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Literal, Protocol

import numpy as np

from .samples import ORDER, Measurement


@dataclass
class Node:
    """Filter state after one measurement event (never mutated once stored).

    ``t_s`` [s, vehicle clock]; ``x`` (n,) and ``P`` (n, n) the filter state (the plant state
    of :mod:`tpf_offboard.core.state`, then the force biases [N]) and its covariance; ``taut``
    the cable mode; ``last_payload_t_s`` [s] the newest fused payload fix; ``reject_run`` the
    consecutive gated samples per stream; ``cable_m`` [m] the learnt cable length (part of the
    node so that a rewind replays it too); the agility state of the force biases (see
    :class:`~tpf_offboard.estimation.config.EstimatorConfig`)."""

    t_s: float
    x: np.ndarray
    P: np.ndarray
    taut: bool
    last_payload_t_s: float
    reject_run: tuple[int, ...]
    cable_m: float = 0.0
    #: whether the cable has been taut with the payload hanging (off the ground, below the
    #: vehicle) since the start: until then a lift-off measures the length (see
    #: ``LIFT_OFF_RISE_M_S``; both on the floor farther apart than the nominal length also read
    #: as taut)
    cable_known: bool = False
    #: running means of the payload's and the accelerometer's squared Mahalanobis distances,
    #: and until when [s] the payload's / the vehicle's force bias is agile
    innovation_load: float = 3.0
    innovation_quad: float = 3.0
    agile_load_until_s: float = -math.inf
    agile_quad_until_s: float = -math.inf
    #: the innovation (3,) [m/s^2] of the accelerometer's newest gated sample while its run of
    #: gated samples lasts (None when the last one was fused): the next gated one continues the
    #: run only if it is alike (see :meth:`~tpf_offboard.estimation.ekf.PayloadEKF._update_accel`)
    accel_run_innovation: np.ndarray | None = None


class NodeProcessor(Protocol):
    """What the window needs from the filter: the node after one measurement."""

    def process(self, prev: Node, sample: Measurement, first: bool) -> tuple[Node, bool]:
        """The node after ``sample`` starting from ``prev``, and whether the sample was used;
        ``first``: it is offered for the first time (not replayed).

        Parameters
        ----------
        prev : Node
            The node before ``sample``.
        sample : Measurement
            The sample (internal frames, vehicle clock [s]).
        first : bool
            Whether it is offered for the first time.

        Returns
        -------
        tuple of (Node, bool)
            The new node and whether the sample was used.
        """
        ...


@dataclass(frozen=True)
class Replay:
    """What a replay did: how many of the new samples were used, how many older ones were
    processed again, and whether it rewound behind newer events."""

    used: int
    replayed: int
    rewound: bool


class EventWindow:
    """Measurements and the nodes after them, oldest first; index 0 is the base (no sample)."""

    def __init__(self) -> None:
        self.times: list[float] = []
        self._keys: list[tuple[float, int]] = []
        self._samples: list[Measurement | None] = []
        self.nodes: list[Node] = []

    def __bool__(self) -> bool:
        return bool(self.nodes)

    def reset(self, node: Node) -> None:
        """Start over from ``node`` as the base.

        Parameters
        ----------
        node : Node
            The new base (index 0).
        """
        self.times = [node.t_s]
        self._keys = [(node.t_s, -1)]
        self._samples = [None]
        self.nodes = [node]

    def insert(self, sample: Measurement) -> int | Literal["too_old", "duplicate"]:
        """Put ``sample`` into the window (with a placeholder node, for :meth:`replay`); its
        index, or why not.

        Parameters
        ----------
        sample : Measurement
            The sample; events at the same time go in the order of :data:`ORDER`.

        Returns
        -------
        int or {"too_old", "duplicate"}
            Its index, or ``too_old`` (before the base) or ``duplicate`` (the same time and kind).
        """
        t = float(sample.t_s)
        if t < self.times[0]:
            return "too_old"
        key = (t, ORDER[type(sample)])
        i = bisect.bisect_left(self._keys, key)
        if i < len(self._keys) and self._keys[i] == key and i > 0:
            return "duplicate"
        i = max(i, 1)  # never before the base
        self._keys.insert(i, key)
        self.times.insert(i, t)
        self._samples.insert(i, sample)
        self.nodes.insert(i, self.nodes[i - 1])  # placeholder, recomputed by replay
        return i

    def replay(self, i: int, processor: NodeProcessor,
               new: frozenset[int] | set[int] = frozenset()) -> Replay:
        """Recompute nodes ``i..`` from node ``i-1``; ``new``: ids of the samples offered now.

        Parameters
        ----------
        i : int
            The first index to recompute (>= 1).
        processor : NodeProcessor
            The filter.
        new : set of int
            ``id()`` of the samples offered now (first time), the others are replays.

        Returns
        -------
        Replay
            How many new samples were used and how many older ones were processed again.
        """
        rewound = i < len(self.times) - len(new)
        used = replayed = 0
        for k in range(i, len(self.times)):
            s = self._samples[k]
            assert s is not None
            is_new = id(s) in new
            node, ok = processor.process(self.nodes[k - 1], s, first=is_new)
            self.nodes[k] = node
            if is_new:
                used += ok
            else:
                replayed += 1
        return Replay(used, replayed, rewound)

    def trim(self, history_s: float) -> float | None:
        """Forget what is older than ``history_s`` [s] before the newest event, keeping the
        newest node at or before that horizon as the base; the new base time [s], or None if
        nothing was dropped.

        Parameters
        ----------
        history_s : float
            How much history to keep [s].

        Returns
        -------
        float or None
            The new base's time [s], or None.
        """
        horizon = self.times[-1] - history_s
        k = bisect.bisect_right(self.times, horizon) - 1
        if k <= 0:
            return None
        del self.times[:k]
        del self._keys[:k]
        del self._samples[:k]
        del self.nodes[:k]
        self._samples[0] = None
        return self.times[0]

    def index_at(self, t_s: float) -> int:
        """Index of the newest node at or before ``t_s`` (0 before the window).

        Parameters
        ----------
        t_s : float
            Vehicle time [s].

        Returns
        -------
        int
            The index.
        """
        return max(bisect.bisect_right(self.times, t_s) - 1, 0)

    def first_after(self, t_s: float) -> int:
        """Index of the first node after ``t_s``.

        Parameters
        ----------
        t_s : float
            Vehicle time [s].

        Returns
        -------
        int
            The index (``len(times)`` when none is after).
        """
        return bisect.bisect_right(self.times, t_s)


class InputTimeline:
    """Commanded inputs u (4,) by their time [s]; ``base`` holds before the first.

    Parameters
    ----------
    base : numpy.ndarray, shape (4,)
        The input before the first recorded one (:mod:`tpf_offboard.core.state` layout).
    """

    def __init__(self, base: np.ndarray) -> None:
        self.base = base
        self.times: list[float] = []
        self._values: list[np.ndarray] = []

    def add(self, t_s: float, u: np.ndarray) -> bool:
        """Insert ``u`` from ``t_s`` on; False (nothing changed) for a duplicate time.

        Parameters
        ----------
        t_s : float
            Vehicle time [s] from which it holds.
        u : numpy.ndarray, shape (4,)
            Body FLU torque [N m] and thrust [N] (:mod:`tpf_offboard.core.state` layout).

        Returns
        -------
        bool
            True if it was inserted.
        """
        i = bisect.bisect_left(self.times, t_s)
        if i < len(self.times) and self.times[i] == t_s:
            return False
        self.times.insert(i, t_s)
        self._values.insert(i, u)
        return True

    def at(self, t_s: float) -> np.ndarray:
        """The input in effect at ``t_s``.

        Parameters
        ----------
        t_s : float
            Vehicle time [s].

        Returns
        -------
        numpy.ndarray, shape (4,)
            The input (``base`` before the first).
        """
        k = bisect.bisect_right(self.times, t_s) - 1
        return self._values[k] if k >= 0 else self.base

    def trim(self, t_s: float) -> None:
        """Drop inputs before ``t_s`` except the one in effect at ``t_s``.

        Parameters
        ----------
        t_s : float
            Vehicle time [s].
        """
        k = bisect.bisect_right(self.times, t_s) - 1
        if k > 0:
            del self.times[:k]
            del self._values[:k]

    def segments(self, t0_s: float, t1_s: float) -> Iterator[tuple[float, np.ndarray]]:
        """(duration [s], input) of each piece of [t0_s, t1_s] over which one input holds, in
        order; pieces of zero length are skipped.

        Parameters
        ----------
        t0_s, t1_s : float
            The interval [s, vehicle time].

        Yields
        ------
        tuple of (float, numpy.ndarray)
            Duration [s] and the input (4,) that holds over it.
        """
        t = t0_s
        k = bisect.bisect_right(self.times, t)
        times, values = self.times, self._values
        while t < t1_s:
            t_end = times[k] if k < len(times) else t1_s
            t_end = min(t_end, t1_s)
            u = values[k - 1] if k > 0 else self.base
            dt = t_end - t
            if dt > 0.0:
                yield dt, u
            t = t_end
            k += 1
