"""Hostile mission files: random and mutated YAML into ``parse_mission`` (hypothesis), alias bombs,
deep nesting, huge numbers, and path expressions that try to reach Python. The loader either
returns a mission or raises :class:`MissionError` whose text is ``file:line: key: message``;
no other exception ever escapes, and no expression is ever evaluated by Python.
"""

from __future__ import annotations

import copy
import re
import time
from pathlib import Path
from typing import Any

import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from tests.sitl_helpers import MISSIONS
from tpf_offboard.mission.schema import MissionError, parse_mission

SRC = "hostile.yaml"
#: file:line: then a key (dotted, maybe with [i]) or "(top level)", then a message
ERROR = re.compile(r"^hostile\.yaml:(\d+): (\S.*?): \S")
BUNDLED = {p.stem: yaml.safe_load(p.read_text()) for p in sorted(MISSIONS.glob("*.yaml"))}
SETTINGS = settings(max_examples=150, deadline=None, derandomize=True,
                    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])


def check(text: str) -> MissionError | None:
    """Parse; a MissionError must be well formed (returned), anything else fails the test."""
    try:
        parse_mission(text, SRC)
    except MissionError as exc:
        msg = str(exc)
        assert ERROR.match(msg), f"malformed error: {msg!r}"
        assert "\n" not in msg and "Traceback" not in msg
        line = int(ERROR.match(msg).group(1))  # type: ignore[union-attr]
        assert 1 <= line <= max(1, text.count("\n") + 1), msg
        return exc
    return None


# --- random text and random YAML ----------------------------------------------------------------

scalars = st.one_of(
    st.none(), st.booleans(), st.integers(), st.floats(allow_nan=True, allow_infinity=True),
    st.text(max_size=20), st.sampled_from([1e308, -1e308, 10**400, "1e999", ".nan", ".inf",
                                            "-.inf", "0x7fffffff", "", "~"]),
)
yaml_values = st.recursive(scalars, lambda inner: st.one_of(
    st.lists(inner, max_size=6), st.dictionaries(st.text(max_size=10), inner, max_size=6)),
    max_leaves=30)


@SETTINGS
@given(st.text(max_size=300))
def test_random_text(text: str) -> None:
    check(text)


@SETTINGS
@given(yaml_values)
def test_random_yaml_documents(doc: Any) -> None:
    check(yaml.safe_dump(doc, allow_unicode=True))


# --- mutations of the bundled missions ----------------------------------------------------------


def _paths(d: Any, prefix: tuple[Any, ...] = ()) -> list[tuple[Any, ...]]:
    out = [prefix] if prefix else []
    if isinstance(d, dict):
        for k, v in d.items():
            out += _paths(v, (*prefix, k))
    elif isinstance(d, list):
        for i, v in enumerate(d):
            out += _paths(v, (*prefix, i))
    return out


def _get(d: Any, path: tuple[Any, ...]) -> Any:
    for p in path:
        d = d[p]
    return d


@st.composite
def mutated(draw: st.DrawFn) -> str:
    name = draw(st.sampled_from(sorted(BUNDLED)))
    doc = copy.deepcopy(BUNDLED[name])
    for _ in range(draw(st.integers(1, 4))):
        paths = _paths(doc)
        if not paths:
            break
        path = draw(st.sampled_from(paths))
        parent = _get(doc, path[:-1])
        key = path[-1]
        op = draw(st.sampled_from(["drop", "retype", "huge", "nest", "rename", "dup"]))
        if op == "drop":
            del parent[key]
        elif op == "retype":
            parent[key] = draw(yaml_values)
        elif op == "huge":
            parent[key] = draw(st.sampled_from([1e308, -1e308, 10**40, 1e-320, float("nan"),
                                                float("inf"), 2**63, -(2**63)]))
        elif op == "nest":
            v: Any = parent[key]
            for _ in range(draw(st.integers(1, 60))):
                v = [v] if draw(st.booleans()) else {"k": v}
            parent[key] = v
        elif op == "rename" and isinstance(parent, dict):
            parent[draw(st.text(min_size=1, max_size=12))] = parent.pop(key)
        elif op == "dup" and isinstance(parent, dict) and isinstance(key, str):
            text = yaml.safe_dump(doc, sort_keys=False)
            # a duplicated top-level key, textually (safe_dump cannot write one)
            return text + f"{path[0]}: {yaml.safe_dump(_get(doc, path[:1])).strip()}\n" \
                if len(path) == 1 else text
    return yaml.safe_dump(doc, sort_keys=False)


@SETTINGS
@given(mutated())
def test_mutated_bundled_missions(text: str) -> None:
    check(text)


def test_duplicate_key_names_both_lines() -> None:
    text = (MISSIONS / "circle.yaml").read_text() + "duration_s: 5\n"
    exc = check(text)
    assert exc is not None and re.search(r":\d+: duration_s: duplicate key \(first at line \d+\)",
                                         str(exc)), exc


# --- bombs and deep nesting ---------------------------------------------------------------------

BILLION_LAUGHS = """\
a: &a ["lol","lol","lol","lol","lol","lol","lol","lol","lol"]
b: &b [*a,*a,*a,*a,*a,*a,*a,*a,*a]
c: &c [*b,*b,*b,*b,*b,*b,*b,*b,*b]
d: &d [*c,*c,*c,*c,*c,*c,*c,*c,*c]
e: &e [*d,*d,*d,*d,*d,*d,*d,*d,*d]
f: &f [*e,*e,*e,*e,*e,*e,*e,*e,*e]
g: &g [*f,*f,*f,*f,*f,*f,*f,*f,*f]
h: &h [*g,*g,*g,*g,*g,*g,*g,*g,*g]
i: &i [*h,*h,*h,*h,*h,*h,*h,*h,*h]
"""


@pytest.mark.parametrize("text", [
    BILLION_LAUGHS,
    "path:\n  type: circle\n  radius_m: 1\n" + BILLION_LAUGHS.replace("\n", "\n  ")
    .replace("a: &a", "  a: &a", 1).replace("i: &i", "s: &i"),
    "name: x\npath: " + "[" * 5000 + "]" * 5000 + "\n",
    "name: x\npath: " + "{a: " * 3000 + "1" + "}" * 3000 + "\n",
    "name: x\npath: " + "- " * 2000 + "1\n",
    "x: &x [*x]\n",
    "path: !!python/object/apply:os.system ['echo pwned']\n",
    "path: !!python/name:os.system\n",
    "duration_s: 1e999999\npath: {type: circle}\n",
    "control_rate_hz: 99999999999999999999999999999999\npath: {type: circle}\n",
    "\t\x00\x1b[31m: \x7f\n",
])
def test_bombs_and_tags_are_refused_quickly(text: str) -> None:
    t0 = time.perf_counter()
    exc = check(text)
    assert exc is not None
    assert time.perf_counter() - t0 < 5.0, "a hostile file must not take long"


# --- path expressions that try to reach Python -----------------------------------------------

HOSTILE_EXPRESSIONS = [
    "__import__('os').system('echo pwned')",
    "().__class__.__bases__[0].__subclasses__()",
    "x.__class__",
    "lambda: 1",
    "[t for t in (1, 2)]",
    "{'a': 1}",
    "sin(x, key=1)",
    "open('/etc/passwd')",
    "eval('1')",
    "exec('x=1')",
    "getattr(x, 'real')",
    "x if x else 1",
    "x ** 1e9",
    "9 ** 9 ** 9",
    "x ** (x + 100)",
    "'a' * 10**9",
    "f'{x}'",
    "x; import os",
    "(x := 3)",
    "x[0]",
    "sin" + "(" * 200 + "x" + ")" * 200,
    "x" + "+x" * 500,
    "1" * 500,
    "y",  # a variable that is not the graph's
]


@pytest.mark.parametrize("expr", HOSTILE_EXPRESSIONS)
def test_hostile_path_expressions_are_refused(expr: str, tmp_path: Path) -> None:
    marker = tmp_path / "pwned"
    expr = expr.replace("echo pwned", f"touch {marker}")
    text = yaml.safe_dump({
        "name": "hostile", "path": {"type": "graph", "along": "x", "y": expr, "z": "1",
                                    "range_m": [0.0, 5.0]},
    }, sort_keys=False)
    exc = check(text)
    assert exc is not None, expr
    assert re.match(r"hostile\.yaml:\d+: path\.y: bad path expression: ", str(exc)), exc
    assert not marker.exists()


@SETTINGS
@given(st.text(alphabet=st.sampled_from(list("x()+-*/.,0123456789 _abcdefghijklmnopqrstuvwyz"
                                              "'[]{}:=@!~<>|&^%\"\\")), max_size=60))
def test_random_path_expressions(expr: str) -> None:
    text = yaml.safe_dump({"name": "r", "path": {"type": "graph", "along": "x", "y": expr,
                                                 "z": "1", "range_m": [0.0, 5.0]}})
    check(text)
