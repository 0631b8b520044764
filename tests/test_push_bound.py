"""scripts/push_bound.py: its starting state is the steady motion of the project's rigid model
on the path, and its optimiser does no worse than holding that motion's input."""

from __future__ import annotations

import importlib.util
import math
import sys
from pathlib import Path
from types import ModuleType

import numpy as np
import pytest

from tpf_offboard.core import state as S
from tpf_offboard.dynamics.models import build_model_functions
from tpf_offboard.mission.schema import load_mission

ROOT = Path(__file__).resolve().parent.parent
pytestmark = pytest.mark.unit


def _bound() -> ModuleType:
    spec = importlib.util.spec_from_file_location("push_bound", ROOT / "scripts" / "push_bound.py")
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    sys.modules["push_bound"] = mod  # its dataclass looks its module up there
    spec.loader.exec_module(mod)
    return mod


@pytest.mark.parametrize(("mission", "at_m"), [("circle", 3.873), ("sine", 19.645)])
def test_the_steady_motion_is_the_rigid_models(mission: str, at_m: float) -> None:
    """On the path, the cable at its length and not stretching, and the project's rigid model
    with the steady thrust accelerates both bodies as the motion along the path does (its
    second difference in the curve parameter) and pulls the payload with m_l |a_l + g|."""
    pb = _bound()
    path = ROOT / "missions" / f"{mission}.yaml"
    m = load_mission(path)
    v = m.vehicle
    steady = pb.steady_motion(m)
    x12, f0 = (np.asarray(a).ravel() for a in steady(at_m))
    pq, vq, pl, vl = x12[0:3], x12[3:6], x12[6:9], x12[9:12]
    assert np.linalg.norm(pq - pl) == pytest.approx(v.cable_length_m, rel=1e-12)
    assert abs(float(np.dot(pq - pl, vq - vl))) < 1e-12
    assert np.linalg.norm(pl - np.asarray(m.path.sigma(at_m)).ravel()) < 1e-12
    # the kinematic accelerations: a central second difference along the path in time
    dt = 1e-3
    rate = float(m.reference.speed)
    before = np.asarray(steady(at_m - rate * dt)[0]).ravel()
    after = np.asarray(steady(at_m + rate * dt)[0]).ravel()
    acc = (after - 2 * x12 + before) / dt**2
    # the model's, with the thrust along f0 (attitude with any yaw: f0's direction, rates 0)
    x = np.zeros(S.N_PLANT)
    x[S.QUAD_POS], x[S.QUAD_VEL], x[S.LOAD_POS], x[S.LOAD_VEL] = pq, vq, pl, vl
    fn = f0 / np.linalg.norm(f0)
    x[S.EULER] = (-math.asin(fn[1]), math.atan2(fn[0], fn[2]), 0.0)
    u = np.array([0.0, 0.0, 0.0, float(np.linalg.norm(f0))])
    xdot, tension = build_model_functions(v).rigid(x, u, np.zeros(3), np.zeros(3))
    xdot = np.asarray(xdot).ravel()
    # the second difference's own error is O(dt^2 * the fourth derivative): well below 1e-4
    assert np.allclose(xdot[S.QUAD_VEL], acc[0:3], atol=1e-4), (xdot[S.QUAD_VEL], acc[0:3])
    assert np.allclose(xdot[S.LOAD_VEL], acc[6:9], atol=1e-4), (xdot[S.LOAD_VEL], acc[6:9])
    g = np.array([0.0, 0.0, v.gravity_m_s2])
    assert float(tension) == pytest.approx(
        v.payload_mass_kg * float(np.linalg.norm(xdot[S.LOAD_VEL] + g)), rel=1e-9)


def test_the_optimiser_does_no_worse_than_holding_still() -> None:
    """A 0.4 s horizon of the circle's 0.5 N push: the optimal peak is positive and below the
    peak of holding the steady input through the push, which the optimiser could have chosen."""
    pb = _bound()
    pr = pb.problem(load_mission(ROOT / "missions" / "circle.yaml"), 0.4)
    push = np.array([0.5, 0.0, 0.0])
    r = pb.least_peak(pr, 3.873, push, 2.0, 35.0)
    assert r["status"] == "Solve_Succeeded", r
    held = pb.held_peak(pr, 3.873, push, 2.0)
    assert 0.0 < float(r["peak_m"]) < held, (r, held)
    assert float(r["max_tilt_deg"]) <= 35.0 + 1e-6
    assert float(r["min_tension_n"]) >= -1e-6  # a cable pulls only (the default bound)


def test_a_controller_that_learns_late_does_no_better_than_the_clairvoyant() -> None:
    """The same 0.4 s problem with the push known only after 0.1 s (the steady input held
    until then): its least peak lies between the clairvoyant's and holding still's, and the
    0.1 s cost it centimetres (measured 4.52 -> 7.52 cm, held 11.85 cm)."""
    pb = _bound()
    pr = pb.problem(load_mission(ROOT / "missions" / "circle.yaml"), 0.4)
    push = np.array([0.5, 0.0, 0.0])
    clairvoyant = pb.least_peak(pr, 3.873, push, 2.0, 35.0)
    late = pb.least_peak(pr, 3.873, push, 2.0, 35.0, react_after_s=0.1)
    assert clairvoyant["status"] == "Solve_Succeeded", clairvoyant
    assert late["status"] == "Solve_Succeeded", late
    assert float(late["react_after_s"]) == pytest.approx(0.1)
    held = pb.held_peak(pr, 3.873, push, 2.0)
    # IPOPT's tolerance (1e-9 on the squared peak) is far below the 0.1 mm margin
    assert float(clairvoyant["peak_m"]) - 1e-4 <= float(late["peak_m"]) <= held + 1e-4, \
        (clairvoyant, late, held)
    assert float(late["peak_m"]) > float(clairvoyant["peak_m"]) + 0.01, (clairvoyant, late)
    assert float(late["min_tension_n"]) >= -1e-6


def test_an_optimiser_that_does_not_converge_gives_no_figure(
        capsys: pytest.CaptureFixture[str]) -> None:
    """IPOPT stopped by its iteration limit: one line naming its status on stderr, no figure on
    stdout, exit status 1 (not a traceback, not a bound)."""
    pb = _bound()
    rc = pb.main([str(ROOT / "missions" / "circle.yaml"), "--at", "3.873", "--horizon", "0.2",
                  "--max-iter", "1"])
    out, err = capsys.readouterr()
    assert rc == 1
    assert "IPOPT did not converge (Maximum_Iterations_Exceeded)" in err
    assert "Traceback" not in err
    assert "least peak" not in out
