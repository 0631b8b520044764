"""The compiled control law and plant steps against casadi's virtual machine and an independent
numpy evaluation of eqs. (18)-(22) written here;
the fallback where no compiler is available."""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
import pytest

from tpf_offboard.control.config import ETA_ORDER, Envelope, Recovery, Reference, RefMode
from tpf_offboard.control.law import N_IN, VMFunction, build_control_law
from tpf_offboard.control.transverse import ControllerRefusal, TransverseController
from tpf_offboard.core import compiled
from tpf_offboard.core import state as S
from tpf_offboard.dynamics.plant import CablePlant
from tpf_offboard.mission.schema import load_mission
from tpf_offboard.paths.geometry import PathDistance

from .test_controller import random_states
from .test_paths import golden_section_distance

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
                                   integral_along_pole=m.integral_along_pole,
                                   dt_s=1.0 / m.control_rate_hz,
                                   # the law alone: no supervisor (random states leave its
                                   # envelope)
                                   envelope=Envelope(recovery=Recovery(enabled=False)))
    args.update(kw)
    return TransverseController(backend=backend, **args)  # type: ignore[arg-type]


def _law(ctrl: TransverseController) -> object:
    return build_control_law(ctrl.transverse, ctrl.path, ctrl.params, ctrl.reference,
                             ctrl.gains, ctrl.guards, ctrl.dt_s)


def _wrap(a: float, period: float) -> float:
    return (a + 0.5 * period) % period - 0.5 * period


def _reference_input(ctrl: TransverseController, x18: np.ndarray) -> np.ndarray:
    """u = D^-1 (v - L_f^r alpha) of eqs. (18)-(22) in numpy, before saturation, at the state
    and controller time that ``ctrl.step(x18)`` is about to use (the references planned)."""
    assert ctrl._transitions is not None
    c = ctrl.coordinates(np.r_[x18, ctrl.z])
    g, t = ctrl.gains, ctrl.t_s
    tx, tz, te = (tr.at(t) for tr in ctrl._transitions)
    v = np.empty(4)
    v[0] = tx[6] - g.k_xi @ (c.xi - tx[:6]) - g.ki[0] * ctrl.integrators[0]
    v[1] = tz[6] - g.k_zeta @ (c.zeta - tz[:6]) - g.ki[1] * ctrl.integrators[1]
    n = ETA_ORDER[ctrl.reference.mode]
    ref = np.zeros(6)
    ref[6 - n:] = te[:n]
    e = c.eta - ref
    if ctrl.reference.mode is RefMode.STOP and ctrl.path.along_period is not None:
        e[0] = _wrap(float(e[0]), ctrl.path.along_period)
    v[2] = te[n] - g.k_eta @ e - g.ki[2] * ctrl.integrators[2]
    mu_err = np.array([_wrap(c.mu[0] - ctrl.reference.heading_rad, 2 * np.pi), c.mu[1]])
    v[3] = -g.k_mu @ mu_err
    return np.linalg.solve(c.decoupling, v - c.lf_r)


@pytest.mark.parametrize("name", ["sine", "circle"])
def test_compiled_law_equals_the_virtual_machine_at_random_states(name: str, cache: Path) -> None:
    ctrl = _controller(name, "casadi")
    law = _law(ctrl)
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
    ctrl = _controller("sine", "casadi")
    a = compiled.CompiledFunction(ctrl.transverse)
    mtime = a.library_path.stat().st_mtime_ns
    b = compiled.CompiledFunction(ctrl.transverse)
    assert a.library_path == b.library_path
    assert b.library_path.stat().st_mtime_ns == mtime
    assert len(list(cache.glob("*.so"))) == 1


def test_second_load_goes_through_the_index_without_generating_source(
        cache: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """The second CompiledFunction of the same Function finds its library through the index
    entry (no densified copy, no code generator) and evaluates the same; a library deleted
    behind the index is built again."""
    import casadi as ca
    x = ca.SX.sym("x", 3)
    f = ca.Function("index_probe", [x], [ca.vertcat(ca.sin(x[0]) * x[1], x[2] ** 2)],
                    {"cse": True})
    a = compiled.CompiledFunction(f)
    assert len(list(cache.glob("index_probe-*.index.json"))) == 1
    want = a(np.array([0.3, -2.0, 1.5]))[0].copy()

    def no_source(_: object) -> str:
        raise AssertionError("the index entry was not used")

    with monkeypatch.context() as mp:
        mp.setattr(compiled, "generate_source", no_source)
        b = compiled.CompiledFunction(f)
    assert b.library_path == a.library_path
    assert b.signature == a.signature
    np.testing.assert_array_equal(b(np.array([0.3, -2.0, 1.5]))[0], want)
    a.library_path.unlink()
    c = compiled.CompiledFunction(f)  # stale entry: generated and compiled again
    assert c.library_path.is_file()
    np.testing.assert_array_equal(c(np.array([0.3, -2.0, 1.5]))[0], want)


@pytest.mark.parametrize("name", ["sine", "circle", "helix"])
def test_controller_steps_follow_eq_18_on_both_backends(name: str, cache: Path) -> None:
    ctrls = {b: _controller(name, b) for b in ("casadi", "compiled")}
    rng = np.random.default_rng(3)
    x0 = random_states(1, seed=4)[0][: S.N_PLANT]
    for k in range(200):
        x = x0 + rng.normal(0, 0.02, S.N_PLANT)
        if k == 0:
            cmds = {b: c.step(x) for b, c in ctrls.items()}  # plans the references
            continue
        u_ref = _reference_input(ctrls["casadi"], x)
        cmds = {b: c.step(x) for b, c in ctrls.items()}
        for b in ("casadi", "compiled"):
            cmd = cmds[b]
            lim = ctrls[b].params.max_torque_nm
            np.testing.assert_allclose(cmd.torque_nm, np.clip(u_ref[:3], -lim, lim),
                                       rtol=1e-8, atol=1e-9)
            assert cmd.u_d == pytest.approx(u_ref[3], rel=1e-8, abs=1e-8)
        # the VM and the C code agree to rounding
        a, c = cmds["casadi"], cmds["compiled"]
        assert a.saturated == c.saturated
        assert c.thrust_n == pytest.approx(a.thrust_n, rel=1e-12, abs=1e-12)
        np.testing.assert_allclose(c.torque_nm, a.torque_nm, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(c.coords.eta, a.coords.eta, rtol=1e-12, atol=1e-12)
        big = float(np.max(np.abs(a.coords.decoupling)))
        np.testing.assert_allclose(c.coords.decoupling, a.coords.decoupling,
                                   rtol=1e-12, atol=1e-12 * big)
    assert ctrls["compiled"].counters == ctrls["casadi"].counters
    np.testing.assert_allclose(ctrls["compiled"].z, ctrls["casadi"].z, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(ctrls["compiled"].integrators, ctrls["casadi"].integrators,
                               rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize("mode", [RefMode.STOP, RefMode.ACCELERATION])
def test_compiled_controller_other_reference_modes(mode: RefMode, cache: Path) -> None:
    order = {RefMode.STOP: 6, RefMode.ACCELERATION: 4}[mode]
    from tpf_offboard.control.config import Poles

    poles = Poles(eta=tuple(-2.0 - 0.5 * i for i in range(order)))
    ref = Reference(mode=mode, stop_at=3.0, acceleration=0.1)
    ctrls = {b: _controller("circle", b, reference=ref, poles=poles)
             for b in ("casadi", "compiled")}
    x = random_states(1, seed=5)[0][: S.N_PLANT]
    for k in range(50):
        u_ref = _reference_input(ctrls["casadi"], x) if k else None
        a, c = ctrls["casadi"].step(x), ctrls["compiled"].step(x)
        np.testing.assert_allclose(c.torque_nm, a.torque_nm, rtol=1e-9, atol=1e-9)
        assert c.u_d == pytest.approx(a.u_d, rel=1e-8, abs=1e-8)
        if u_ref is not None:
            assert a.u_d == pytest.approx(u_ref[3], rel=1e-8, abs=1e-8)


def test_compiled_controller_refuses_like_the_virtual_machine(cache: Path) -> None:
    from tpf_offboard.control.config import Guards

    for backend in ("casadi", "compiled"):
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
        assert d(q) == pytest.approx(golden_section_distance(d, q, d._lams[idx]), rel=1e-12,
                                     abs=1e-12)


@pytest.mark.parametrize("how", ["TPF_NO_COMPILE", "CC"])
def test_fallback_without_a_compiler(how: str, cache: Path, monkeypatch: pytest.MonkeyPatch,
                                     caplog: pytest.LogCaptureFixture) -> None:
    if how == "TPF_NO_COMPILE":
        monkeypatch.setenv("TPF_NO_COMPILE", "1")
    else:
        monkeypatch.setenv("CC", "/nonexistent/cc")
    assert compiled.find_compiler() is None
    with caplog.at_level(logging.WARNING, logger="tpf_offboard.core.compiled"):
        auto = _controller("sine", "auto")
    assert isinstance(auto._law, VMFunction)  # casadi's virtual machine
    assert "falling back to casadi's virtual machine" in caplog.text
    ref = _controller("sine", "casadi")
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
