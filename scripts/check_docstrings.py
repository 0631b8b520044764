"""Check that the public API's docstrings have their numpydoc sections.

ruff's pydocstyle rules (``D1``, the numpy section rules, ``D417``: pyproject.toml) report a
public module, class or function without a docstring and a ``Parameters`` section that leaves a
parameter out. What they do not report is a docstring that has no ``Parameters`` or ``Returns``
section at all (ruff's ``DOC201`` is preview-only); this script does, so that the lint stage of
``scripts/test.sh`` fails on new public API documented by a summary line alone.

Public means what ruff means: no leading underscore in the module's path, the class or the
function, and not nested in a function. Rules, for each public function and method:

* it takes parameters (besides ``self`` / ``cls``): its docstring has a ``Parameters`` (or
  ``Other Parameters``) section;
* it returns a value (an annotation other than ``None`` / ``NoReturn`` / ``Never``): its
  docstring has a ``Returns`` (or ``Yields``, for a generator or context manager) section;
* a class whose own ``__init__`` takes parameters documents them in a ``Parameters`` section of
  the class docstring or of ``__init__``'s.

Exempt, as one-line summaries suffice there: dunder methods (not ``__call__``), properties
(``@property``, ``@cached_property``, setters) and methods like them (no parameters, a
one-line docstring: the summary says what they return), ``@overload`` stubs, and the modules'
``main(argv) -> int`` entry points.

Usage: ``python scripts/check_docstrings.py [PATH ...]`` (default: ``tpf_offboard sim``). Prints
one ``path:line: name: what is missing`` line per finding and exits 1 if there is any.
"""

from __future__ import annotations

import ast
import re
import sys
from collections.abc import Iterator
from pathlib import Path

DEFAULT_ROOTS = ("tpf_offboard", "sim")
_SECTION = r"^\s*{}\s*\n\s*-{{3,}}\s*$"
_PARAMS = re.compile("|".join(_SECTION.format(s) for s in ("Parameters", "Other Parameters")),
                     re.MULTILINE)
_RETURNS = re.compile("|".join(_SECTION.format(s) for s in ("Returns", "Yields")), re.MULTILINE)
_NO_VALUE = {"None", "NoReturn", "Never"}
_PROPERTY = {"property", "cached_property", "setter", "getter", "deleter", "overload"}

Function = ast.FunctionDef | ast.AsyncFunctionDef


def _is_private(name: str) -> bool:
    return name.startswith("_") and not (name.startswith("__") and name.endswith("__"))


def _is_dunder(name: str) -> bool:
    # __call__ is the API of a callable object: documented as a method (ruff's D102 agrees)
    return name.startswith("__") and name.endswith("__") and name != "__call__"


def _decorator_names(fn: Function) -> set[str]:
    names = set()
    for d in fn.decorator_list:
        node = d.func if isinstance(d, ast.Call) else d
        if isinstance(node, ast.Attribute):
            names.add(node.attr)
        elif isinstance(node, ast.Name):
            names.add(node.id)
    return names


def _parameters(fn: Function, method: bool) -> list[str]:
    a = fn.args
    names = [p.arg for p in (*a.posonlyargs, *a.args, *a.kwonlyargs)]
    names += [p.arg for p in (a.vararg, a.kwarg) if p is not None]
    if method and names and names[0] in ("self", "cls") and "staticmethod" not in \
            _decorator_names(fn):
        names = names[1:]
    return names


def _returns_value(fn: Function) -> bool:
    r = fn.returns
    if r is None:
        return False
    text = ast.unparse(r).strip("'\"")
    return text not in _NO_VALUE


def _check_function(fn: Function, method: bool, where: str) -> Iterator[str]:
    if _is_dunder(fn.name) or _decorator_names(fn) & _PROPERTY:
        return
    doc = ast.get_docstring(fn)
    if doc is None:
        return  # ruff's D102 / D103 report it
    if fn.name == "main" and not method:
        return  # an entry point: argv in, the exit status out, as every program's
    params = _parameters(fn, method)
    missing = []
    if params and not _PARAMS.search(doc):
        missing.append(f"Parameters section ({', '.join(params)})")
    # a method without parameters and a one-line docstring is an accessor (like a property)
    accessor = method and not params and "\n" not in doc.strip()
    if fn.returns is not None and _returns_value(fn) and not accessor \
            and not _RETURNS.search(doc):
        missing.append(f"Returns section (-> {ast.unparse(fn.returns)})")
    if missing:
        yield f"{where}:{fn.lineno}: {fn.name}: no {' and no '.join(missing)}"


def _check_class(cls: ast.ClassDef, where: str) -> Iterator[str]:
    init = None
    for node in cls.body:
        if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
            if node.name == "__init__":
                init = node
            elif not _is_private(node.name):
                yield from _check_function(node, True, where)
        elif isinstance(node, ast.ClassDef) and not _is_private(node.name):
            yield from _check_class(node, where)
    if init is not None and _parameters(init, True):
        docs = [ast.get_docstring(cls) or "", ast.get_docstring(init) or ""]
        if ast.get_docstring(cls) is not None and not any(_PARAMS.search(d) for d in docs):
            yield (f"{where}:{cls.lineno}: {cls.name}: no Parameters section for __init__ "
                   f"({', '.join(_parameters(init, True))})")


def check_file(path: Path) -> list[str]:
    """The findings in one module (none for a private module).

    Parameters
    ----------
    path : pathlib.Path
        A Python source file.

    Returns
    -------
    list of str
        One ``path:line: name: what is missing`` line per finding.
    """
    if any(_is_private(part) for part in path.with_suffix("").parts):
        return []
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    found: list[str] = []
    for node in tree.body:
        if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef) and not _is_private(node.name):
            found += _check_function(node, False, str(path))
        elif isinstance(node, ast.ClassDef) and not _is_private(node.name):
            found += _check_class(node, str(path))
    return found


def main(argv: list[str] | None = None) -> int:
    """Check the files under the given roots; print the findings.

    Returns
    -------
    int
        The exit status: 0 when every public function has its sections, else 1.
    """
    roots = [Path(p) for p in (sys.argv[1:] if argv is None else argv) or DEFAULT_ROOTS]
    files = sorted(f for r in roots for f in ([r] if r.is_file() else r.rglob("*.py")))
    found = [line for f in files for line in check_file(f)]
    for line in found:
        print(line)
    if found:
        print(f"{len(found)} public functions or classes without their numpydoc sections "
              "(scripts/check_docstrings.py)", file=sys.stderr)
    return 1 if found else 0


if __name__ == "__main__":
    sys.exit(main())
