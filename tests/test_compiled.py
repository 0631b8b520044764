"""The compiled control law and plant steps against casadi's virtual machine and the numpy path;
the fallback where no compiler is available."""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
import pytest

from sim.physics import CablePlant
from tpf_offboard import compiled
from tpf_offboard import state as S
from tpf_offboard.control_law import N_IN, build_control_law
from tpf_offboard.controller import ControllerRefusal, Reference, RefMode, TransverseController
from tpf_offboard.mission import load_mission
from tpf_offboard.paths import PathDistance

from .test_controller import random_states

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture
def cache(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    monkeypatch.setenv("TPF_CACHE_DIR", str(tmp_path / "cache"))
    monkeypatch.delenv("TPF_NO_COMPILE", raising=False)
    return tmp_path / "cache"


def _controller(name: str, backend: str, **kw: object) -> TransverseController:
    m = load_mission(ROOT / "missions" / f"{name}.yaml")
    args: dict[str, object] = dict(path=m.path, params=m.vehicle, reference=m.reference,
                                   poles=m.poles, guards=m.guards, shaping=m.shaping,
                                   integral=m.integral, integral_poles=m.integral_poles,
                                   dt_s=1.0 / m.control_rate_hz)
    args.update(kw)
    return TransverseController(backend=backend, **args)  # type: ignore[arg-type]


@pytest.mark.parametrize("name", ["sine", "circle"])
def test_compiled_law_equals_the_virtual_machine_at_random_states(name: str, cache: Path) -> None:
    ctrl = _controller(name, "numpy")
    law = build_control_law(ctrl)
    cf = compiled.CompiledFunction(law)
    assert cf.library_path.parent == cache
    rng = np.random.default_rng(1)
    for x in random_states(30, seed=2):
        p = np.zeros(N_IN)
        p[:20] = x
        p[20:] = rng.normal(0, 1, N_IN - 20)
        p[20] = abs(p[20])
        vm = np.asarray(law(p)).ravel()
        c = cf(p)[0]
        scale = np.maximum(1.0, np.abs(vm))
        assert np.all(np.abs(c - vm) <= 1e-12 * scale)


def test_library_is_cached_by_source(cache: Path) -> None:
    ctrl = _controller("sine", "numpy")
    a = compiled.CompiledFunction(ctrl.transverse)
    mtime = a.library_path.stat().st_mtime_ns
    b = compiled.CompiledFunction(ctrl.transverse)
    assert a.library_path == b.library_path
    assert b.library_path.stat().st_mtime_ns == mtime
    assert len(list(cache.glob("*.so"))) == 1


@pytest.mark.parametrize("name", ["sine", "circle", "helix"])
def test_compiled_controller_steps_like_the_numpy_path(name: str, cache: Path) -> None:
    ctrls = {b: _controller(name, b) for b in ("numpy", "casadi", "compiled")}
    rng = np.random.default_rng(3)
    x0 = random_states(1, seed=4)[0][: S.N_PLANT]
    for _ in range(200):
        x = x0 + rng.normal(0, 0.02, S.N_PLANT)
        cmds = {b: c.step(x) for b, c in ctrls.items()}
        ref = cmds["numpy"]
        for b in ("casadi", "compiled"):
            cmd = cmds[b]
            assert cmd.saturated == ref.saturated
            assert cmd.thrust_n == pytest.approx(ref.thrust_n, rel=1e-9, abs=1e-9)
            np.testing.assert_allclose(cmd.torque_nm, ref.torque_nm, rtol=1e-9, atol=1e-9)
            assert cmd.u_d == pytest.approx(ref.u_d, rel=1e-8, abs=1e-8)
            np.testing.assert_allclose(cmd.coords.eta, ref.coords.eta, rtol=1e-12, atol=1e-12)
            big = float(np.max(np.abs(ref.coords.decoupling)))
            np.testing.assert_allclose(cmd.coords.decoupling, ref.coords.decoupling,
                                       rtol=1e-12, atol=1e-12 * big)
        # the VM and the C code agree to rounding
        np.testing.assert_allclose(cmds["casadi"].torque_nm, cmds["compiled"].torque_nm,
                                   rtol=1e-12, atol=1e-12)
    for b in ("casadi", "compiled"):
        assert ctrls[b].counters == ctrls["numpy"].counters
        np.testing.assert_allclose(ctrls[b].z, ctrls["numpy"].z, rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(ctrls[b].integrators, ctrls["numpy"].integrators,
                                   rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize("mode", [RefMode.STOP, RefMode.ACCELERATION])
def test_compiled_controller_other_reference_modes(mode: RefMode, cache: Path) -> None:
    order = {RefMode.STOP: 6, RefMode.ACCELERATION: 4}[mode]
    from tpf_offboard.controller import Poles

    poles = Poles(eta=tuple(-2.0 - 0.5 * i for i in range(order)))
    ref = Reference(mode=mode, stop_at=3.0, acceleration=0.1)
    ctrls = {b: _controller("circle", b, reference=ref, poles=poles)
             for b in ("numpy", "compiled")}
    x = random_states(1, seed=5)[0][: S.N_PLANT]
    for _ in range(50):
        a, c = ctrls["numpy"].step(x), ctrls["compiled"].step(x)
        np.testing.assert_allclose(c.torque_nm, a.torque_nm, rtol=1e-9, atol=1e-9)
        assert c.u_d == pytest.approx(a.u_d, rel=1e-8, abs=1e-8)


def test_compiled_controller_refuses_like_the_numpy_path(cache: Path) -> None:
    from tpf_offboard.controller import Guards

    for backend in ("numpy", "compiled"):
        ctrl = _controller("sine", backend, guards=Guards(max_condition=1.0))
        with pytest.raises(ControllerRefusal, match="near singular"):
            ctrl.step(random_states(1)[0][: S.N_PLANT])
        x = random_states(1)[0][: S.N_PLANT]
        x[3] = np.nan
        with pytest.raises(ControllerRefusal, match="not finite"):
            _controller("sine", backend).step(x)


def test_compiled_plant_steps_equal_the_virtual_machine(cache: Path) -> None:
    m = load_mission(ROOT / "missions" / "circle.yaml")
    p = m.vehicle.perturbed(np.random.default_rng(0))
    x0 = m.initial_state(p)
    u = np.array([0.01, -0.005, 0.002, p.hover_thrust_n * 1.05])
    for model in ("paper", "rigid"):
        a = CablePlant(p, model=model, dt_s=0.001, state=x0, compiled=False)
        b = CablePlant(p, model=model, dt_s=0.001, state=x0)
        for _ in range(300):
            a.step(u)
            b.step(u)
        np.testing.assert_allclose(b.state, a.state, rtol=1e-12, atol=1e-12)
        assert b.tension_n == pytest.approx(a.tension_n, rel=1e-12, abs=1e-12)
        np.testing.assert_allclose(b.quad_accel_m_s2, a.quad_accel_m_s2, rtol=1e-9, atol=1e-9)


def test_compiled_path_distance_equals_the_golden_section(cache: Path) -> None:
    path = load_mission(ROOT / "missions" / "sine.yaml").path
    d = PathDistance(path)
    rng = np.random.default_rng(0)
    for q in path.sample(50) + rng.normal(0, 0.3, (50, 3)):
        idx = int(np.argmin(np.sum((d._pts - q) ** 2, axis=1)))
        assert d(q) == pytest.approx(d._refine(q, d._lams[idx]), rel=1e-12, abs=1e-12)


@pytest.mark.parametrize("how", ["TPF_NO_COMPILE", "CC"])
def test_fallback_without_a_compiler(how: str, cache: Path, monkeypatch: pytest.MonkeyPatch,
                                     caplog: pytest.LogCaptureFixture) -> None:
    if how == "TPF_NO_COMPILE":
        monkeypatch.setenv("TPF_NO_COMPILE", "1")
    else:
        monkeypatch.setenv("CC", "/nonexistent/cc")
    assert compiled.find_compiler() is None
    with caplog.at_level(logging.WARNING, logger="tpf_offboard.compiled"):
        auto = _controller("sine", "auto")
    assert auto._law is None  # the numpy path
    assert "falling back to casadi's virtual machine" in caplog.text
    ref = _controller("sine", "numpy")
    x = random_states(1, seed=6)[0][: S.N_PLANT]
    a, r = auto.step(x), ref.step(x)
    assert a.thrust_n == r.thrust_n
    np.testing.assert_array_equal(a.torque_nm, r.torque_nm)
    with pytest.raises(compiled.CompilerUnavailable):
        _controller("sine", "compiled")
    plant = CablePlant(auto.params, model="paper", dt_s=0.001,
                       state=random_states(1)[0][: S.N_PLANT])
    plant.step(np.array([0.0, 0.0, 0.0, 9.0]))  # the VM steps it
    assert np.all(np.isfinite(plant.state))
    assert not list(cache.glob("*.so"))
