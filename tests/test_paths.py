"""Path library, safe expressions and the Assumption 2 / Lemma IV.4 checks."""

from __future__ import annotations

import math

import casadi as ca
import numpy as np
import pytest

from tpf_offboard.core.expr import ExpressionError, parse_expression
from tpf_offboard.paths import geometry as P


def golden_section_distance(d: P.PathDistance, p: np.ndarray, lam0: float) -> float:
    """The reference of :meth:`PathDistance.refine_expression`, written here on floats: 20
    golden-section steps on |sigma(lam) - p|^2 over lam0 -+ one sample step."""
    gr = (math.sqrt(5) - 1) / 2
    a, b = lam0 - d._step, lam0 + d._step

    def dist2(lv: float) -> float:
        q = np.asarray(d.path.sigma(lv)).ravel()
        return float(np.sum((q - p) ** 2))

    c, e = b - gr * (b - a), a + gr * (b - a)
    fc, fe = dist2(c), dist2(e)
    for _ in range(20):
        if fc < fe:
            b, e, fe = e, c, fc
            c = b - gr * (b - a)
            fc = dist2(c)
        else:
            a, c, fc = c, e, fe
            e = a + gr * (b - a)
            fe = dist2(e)
    return math.sqrt(min(fc, fe))

BUILTINS = [P.line(), P.sine(), P.circle(), P.ellipse(), P.helix(), P.figure_eight()]


@pytest.mark.parametrize("path", BUILTINS, ids=lambda p: p.name)
def test_builtin_paths_pass_the_checks_and_s_vanishes_on_sigma(path: P.Path) -> None:
    chk = P.check_path(path, samples=300)
    assert chk.ok, chk.message
    assert chk.max_residual < 1e-9
    assert chk.min_triple_sigma > 0.05


@pytest.mark.parametrize("path", BUILTINS, ids=lambda p: p.name)
def test_along_coordinate_advances_with_the_parameter(path: P.Path) -> None:
    lam = np.linspace(path.domain[0], path.domain[1], 200)[:-1]
    a = np.array([float(path.along(path.sigma(v))) for v in lam])
    da = np.diff(a)
    if path.along_period is not None:
        da = (da + path.along_period / 2) % path.along_period - path.along_period / 2
    assert np.all(da > 0)


def test_arc_length_paths_have_unit_along_rate() -> None:
    for path in (P.line(), P.circle(), P.helix()):
        lam = np.linspace(path.domain[0] + 0.1, path.domain[1] - 0.1, 50)
        a = np.array([float(path.along(path.sigma(v))) for v in lam])
        da = np.diff(a)
        if path.along_period:
            da = (da + path.along_period / 2) % path.along_period - path.along_period / 2
        assert np.allclose(da, np.diff(lam), rtol=1e-9), path.name


def test_sine_is_the_paper_eq_23() -> None:
    p = P.sine()
    y = np.array([0.7, 0.2, 9.5])
    assert np.allclose(np.asarray(p.s(y)).ravel(), [0.2 - np.sin(0.7), 9.5 - 10.0])
    assert float(p.along(y)) == pytest.approx(0.7)


def test_distance_to_the_path() -> None:
    d = P.PathDistance(P.circle(radius_m=1.0, height_m=0.3))
    assert d(np.array([1.1, 0.0, 0.3])) == pytest.approx(0.1, abs=1e-9)
    assert d(np.array([0.0, 0.9, 0.35])) == pytest.approx(np.hypot(0.1, 0.05), abs=1e-9)
    dl = P.PathDistance(P.line((0, 0, 1), (1, 1, 0), 10))
    assert dl(np.array([2.0, 2.0, 1.3])) == pytest.approx(0.3, abs=1e-9)


def test_user_graph_curve() -> None:
    p = P.graph("x", {"y": "0.5*sin(2*x)", "z": "1 + 0.1*x"}, (0.0, 10.0))
    assert P.check_path(p).ok
    assert np.allclose(np.asarray(p.sigma(1.0)).ravel(), [1.0, 0.5 * np.sin(2), 1.1])


def test_refused_path_names_the_failing_point() -> None:
    # s2 = (z - 1)^2 has a vanishing gradient on the curve: rank ds = 1 (Assumption 2 fails)
    p = P.implicit(("y", "(z - 1)**2"), "x", ("lam", "0", "1"), (0.0, 5.0))
    chk = P.check_path(p)
    assert not chk.ok
    assert "Assumption 2" in chk.message
    assert "lam = 0" in chk.message and "point (0, 0, 1) m" in chk.message


def test_path_whose_map_and_parameterization_disagree_is_refused() -> None:
    p = P.implicit(("y", "z - 1"), "x", ("lam", "0.5", "1"), (0.0, 5.0))
    chk = P.check_path(p)
    assert not chk.ok and "disagree" in chk.message


@pytest.mark.parametrize(
    "text, why",
    [
        ("__import__('os').system('true')", "functions"),
        ("x.__class__", "Attribute"),
        ("(lambda: 1)()", "functions"),
        ("x ** 1000", "exponent"),
        ("x ** x", "constant"),
        ("[x for x in range(3)]", "ListComp"),
        ("open('f')", "functions"),
        ("sin(x, 2)", "argument"),
        ("y", "unknown name"),
        ("x +", "syntax"),
        ("'a'", "real number"),
        ("x if x else 1", "IfExp"),
        ("sin(x=1)", "keyword"),
        ("1e400", "out of range"),
        ("-" * 500 + "x", "longer"),
    ],
)
def test_safe_parser_refuses_what_could_reach_python(text: str, why: str) -> None:
    with pytest.raises(ExpressionError, match=why):
        parse_expression(text, {"x": ca.SX.sym("x")})


def test_safe_parser_builds_casadi_expressions() -> None:
    x = ca.SX.sym("x")
    e = parse_expression("2*sin(x)**2 + sqrt(x) - atan2(x, 1) / pi + e", {"x": x})
    f = ca.Function("f", [x], [e])
    v = 0.8
    want = 2 * np.sin(v) ** 2 + np.sqrt(v) - np.arctan2(v, 1) / np.pi + np.e
    assert float(f(v)) == pytest.approx(want)


@pytest.mark.parametrize("name", sorted(P.BUILTIN_PATHS))
def test_windowed_nearest_sample_is_the_global_one(name: str) -> None:
    """The warm-started (windowed) nearest-sample search gives the global search's answer for
    points moving along and near the path, with jumps (across the domain, off the path) and
    across the seam of closed curves."""
    path = P.BUILTIN_PATHS[name]()
    d = P.PathDistance(path)
    rng = np.random.default_rng(7)
    lo, hi = path.domain
    lams = np.concatenate([np.linspace(lo, hi, 1500), np.linspace(hi, lo, 300),
                           rng.uniform(lo, hi, 100)])
    for k, lv in enumerate(lams):
        q = np.asarray(path.sigma(lv)).ravel() + rng.normal(0.0, 0.01 if k % 50 else 1.0, 3)
        if k % 97 == 0:
            q = q + rng.normal(0.0, 5.0, 3)  # a jump off the path
        assert d.nearest_lam(q) == d.global_nearest_lam(q), f"sample {k}"
    assert d.global_searches < len(lams) / 2  # the window served most calls
    for q in path.sample(30) + rng.normal(0.0, 0.2, (30, 3)):
        lam0 = d.global_nearest_lam(q)
        assert d(q) == pytest.approx(golden_section_distance(d, q, lam0), rel=1e-12,
                                     abs=1e-12)
