"""scripts/check_docstrings.py: what it reports on a sample module, what it exempts, and that
the public API of tpf_offboard and tpf_sim has its numpydoc sections (so new API without them
fails the unit tier as well as the lint stage)."""

from __future__ import annotations

import importlib.util
import textwrap
from pathlib import Path
from types import ModuleType

import pytest

ROOT = Path(__file__).resolve().parent.parent

pytestmark = pytest.mark.unit


def _checker() -> ModuleType:
    spec = importlib.util.spec_from_file_location("check_docstrings",
                                                  ROOT / "scripts" / "check_docstrings.py")
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _findings(tmp_path: Path, source: str, name: str = "sample.py") -> list[str]:
    path = tmp_path / name
    path.write_text(textwrap.dedent(source), encoding="utf-8")
    found: list[str] = _checker().check_file(path)
    return found


SAMPLE = '''
    """A module."""


    def no_sections(distance_m: float) -> float:
        """Half of ``distance_m``."""
        return distance_m / 2


    def returns_only(distance_m: float) -> float:
        """Half.

        Returns
        -------
        float
            Half [m].
        """
        return distance_m / 2


    def complete(distance_m: float) -> float:
        """Half.

        Parameters
        ----------
        distance_m : float
            A distance [m].

        Returns
        -------
        float
            Half of it [m].
        """
        return distance_m / 2


    def no_value(distance_m: float) -> None:
        """Nothing back.

        Parameters
        ----------
        distance_m : float
            A distance [m].
        """


    def undocumented(x: float) -> float:
        return x


    def _private(x: float) -> float:
        """Private: no sections needed."""
        return x


    class Box:
        """A box, its __init__ parameters undocumented."""

        def __init__(self, size_m: float) -> None:
            self.size_m = size_m

        @property
        def volume_m3(self) -> float:
            """The volume [m^3]."""
            return self.size_m**3

        def area_m2(self) -> float:
            """An accessor: a one-line docstring suffices."""
            return self.size_m**2

        def scaled(self, k: float) -> float:
            """The size times ``k`` [m]."""
            return k * self.size_m

        def __call__(self, k: float) -> float:
            """Documented like a method."""
            return k

        def __len__(self) -> int:
            return 1
'''


def test_reports_missing_sections_and_exempts_the_trivial(tmp_path: Path) -> None:
    found = _findings(tmp_path, SAMPLE)
    names = [line.split(": ")[1] for line in found]
    assert names == ["no_sections", "returns_only", "scaled", "__call__", "Box"], found
    by_name = dict(zip(names, found, strict=True))
    assert "no Parameters section (distance_m) and no Returns section" in by_name[
        "no_sections"]
    assert "Returns" not in by_name["returns_only"]
    assert "Parameters section for __init__ (size_m)" in by_name["Box"]
    # path:line: the line of the def
    assert by_name["no_sections"].startswith(f"{tmp_path / 'sample.py'}:5: ")


def test_private_module_is_skipped(tmp_path: Path) -> None:
    assert _findings(tmp_path, SAMPLE, name="_private.py") == []


def test_main_exit_status(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    mod = _checker()
    (tmp_path / "ok.py").write_text('"""M."""\n\n\ndef f() -> None:\n    """Nothing."""\n')
    assert mod.main([str(tmp_path / "ok.py")]) == 0
    (tmp_path / "bad.py").write_text(textwrap.dedent(SAMPLE))
    assert mod.main([str(tmp_path)]) == 1
    out = capsys.readouterr()
    assert len(out.out.splitlines()) == 5
    assert "5 public functions or classes" in out.err


def test_the_public_api_has_its_sections() -> None:
    mod = _checker()
    found = [line for root in mod.DEFAULT_ROOTS for f in sorted((ROOT / root).rglob("*.py"))
             for line in mod.check_file(f)]
    assert found == [], "\n".join(found)
