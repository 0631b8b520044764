"""Built casadi Functions kept across processes (tpf_offboard/core/buildcache.py): a second
build with the same inputs reads the graphs back instead of building them, gives the same
numbers to the bit, and any change of an input (one ulp of a float) builds again; inputs it
cannot key exactly are never cached; a corrupt entry is rebuilt."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path

import casadi as ca
import numpy as np
import pytest

from tpf_offboard.core import buildcache
from tpf_offboard.core.buildcache import NotCanonical, cached_functions, canonical
from tpf_offboard.core.params import VehicleParams
from tpf_offboard.estimation.config import EstimatorConfig
from tpf_offboard.estimation.ekf import PayloadEKF
from tpf_offboard.estimation.samples import PayloadPositionSample, QuadPoseSample

pytestmark = pytest.mark.unit


@dataclass(frozen=True)
class _Inputs:
    gain: float
    name: str
    limits: tuple[float, ...]


@pytest.fixture(autouse=True)
def _own_cache(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("TPF_CACHE_DIR", str(tmp_path / "cache"))


def _builder(calls: list[float]) -> Callable[[], dict[str, ca.Function]]:
    def build() -> dict[str, ca.Function]:
        calls.append(1.0)
        x = ca.SX.sym("x", 2)
        return {"f": ca.Function("f", [x], [ca.sin(x) * 0.1 + x[0] * x[1]], {"cse": True}),
                "g": ca.Function("g", [x], [ca.sumsqr(x)])}
    return build


def test_second_build_reads_the_graphs_back() -> None:
    calls: list[float] = []
    inputs = (_Inputs(0.1, "a", (1.0, 2.0)),)
    first = cached_functions("test-family", inputs, _builder(calls))
    second = cached_functions("test-family", inputs, _builder(calls))
    assert len(calls) == 1
    assert list(second) == ["f", "g"]
    for name in ("f", "g"):
        assert second[name].serialized == first[name].serialized
        assert second[name].serialized == second[name].function.serialize()
        v = np.array([0.3, -1.7])
        assert np.array_equal(np.asarray(first[name].function(v)),
                              np.asarray(second[name].function(v)))


def test_any_change_of_an_input_builds_again() -> None:
    calls: list[float] = []
    base = _Inputs(0.1, "a", (1.0, 2.0))
    cached_functions("test-family", (base,), _builder(calls))
    cached_functions("test-family", (replace(base, gain=math.nextafter(0.1, 1.0)),),
                     _builder(calls))
    cached_functions("test-family", (replace(base, limits=(1.0, 2.0, 3.0)),), _builder(calls))
    cached_functions("other-family", (base,), _builder(calls))
    assert len(calls) == 4


def test_inputs_without_an_exact_key_are_never_cached() -> None:
    calls: list[float] = []
    with pytest.raises(NotCanonical):
        canonical(object())
    cached_functions("test-family", (object(),), _builder(calls))
    cached_functions("test-family", (object(),), _builder(calls))
    assert len(calls) == 2


def test_a_corrupt_entry_is_built_again(tmp_path: Path) -> None:
    calls: list[float] = []
    cached_functions("test-family", (1.0,), _builder(calls))
    (entry,) = (tmp_path / "cache").glob("test-family-*.functions.json")
    entry.write_text('{"f": "not a casadi serialization"}')
    again = cached_functions("test-family", (1.0,), _builder(calls))
    assert len(calls) == 2
    assert float(again["g"].function(np.array([3.0, 4.0]))) == 25.0


def test_canonical_tells_floats_apart_exactly() -> None:
    assert canonical(0.1) != canonical(math.nextafter(0.1, 1.0))
    assert canonical(1) != canonical(1.0) != canonical(True)
    assert canonical(np.arange(3.0)) != canonical(np.arange(3.0).reshape(3, 1))
    assert canonical({"b": 1.0, "a": None}) == canonical({"a": None, "b": 1.0})


def test_the_estimator_from_the_cache_is_the_same_to_the_bit() -> None:
    """Two filters, the second from the cached kernels: the same estimate, bit for bit."""
    p = VehicleParams(cable_length_m=0.4)
    outs = []
    for _ in range(2):
        ekf = PayloadEKF(p, EstimatorConfig())
        for k in range(40):
            t = 0.005 * k
            ekf.add(QuadPoseSample(t_s=t, pos_m=(0.01 * k, 0.0, 1.0),
                                   quat_wxyz=(1.0, 0.0, 0.0, 0.0)))
            ekf.add(PayloadPositionSample(t_s=t + 0.001, pos_m=(0.01 * k, 0.0, 0.6)))
        est = ekf.estimate(0.25)
        assert est is not None
        outs.append(np.concatenate([est.x, est.covariance.ravel(), est.force_bias_n]))
    assert len(list(Path(buildcache.cache_dir()).glob("estimator-kernels-*"))) == 1
    assert np.array_equal(outs[0], outs[1])
