"""`sitl` raises only its own error family (sitl.errors), each member also a builtin exception."""

from __future__ import annotations

import ast
import builtins
import importlib
import inspect
import math
import pkgutil
from pathlib import Path

import numpy as np
import pytest

import sitl
from sitl import errors
from sitl.errors import SitlError

SITL_DIR = Path(sitl.__file__).parent
#: the abstract-method marker, raised by stubs that subclasses override
ALLOWED_BUILTINS = frozenset({"NotImplementedError"})
#: modules that the parallel wip/sitlap branch is rewriting: converted there, not here
PENDING: frozenset[str] = frozenset()  # modules not yet converted (none left)
BUILTIN_EXCEPTIONS = frozenset(
    name for name, obj in vars(builtins).items()
    if isinstance(obj, type) and issubclass(obj, BaseException))


def _raised_name(node: ast.Raise) -> str | None:
    exc = node.exc.func if isinstance(node.exc, ast.Call) else node.exc
    return exc.id if isinstance(exc, ast.Name) else None


def bare_builtin_raises(source: str, filename: str) -> list[str]:
    """`file:line: raise X` for every raise of a builtin exception class in `source`."""
    found = []
    for node in ast.walk(ast.parse(source, filename)):
        if isinstance(node, ast.Raise) and node.exc is not None:
            name = _raised_name(node)
            if name in BUILTIN_EXCEPTIONS and name not in ALLOWED_BUILTINS:
                found.append((node.lineno, f"{filename}:{node.lineno}: raise {name}"))
    return [text for _, text in sorted(found)]


def test_the_check_finds_a_bare_builtin() -> None:
    source = ("def f(x):\n    if x:\n        raise ValueError('bad')\n"
              "    raise FloatingPointError\n")
    assert bare_builtin_raises(source, "m.py") == ["m.py:3: raise ValueError",
                                                    "m.py:4: raise FloatingPointError"]
    assert bare_builtin_raises("raise SettingsError('x')\nraise NotImplementedError\n"
                               "try:\n    pass\nexcept ValueError:\n    raise\n", "m.py") == []


def test_no_sitl_module_raises_a_bare_builtin() -> None:
    found: list[str] = []
    for path in sorted(SITL_DIR.rglob("*.py")):
        relative = path.relative_to(SITL_DIR).as_posix()
        if relative not in PENDING:
            found += bare_builtin_raises(path.read_text(encoding="utf-8"), f"sitl/{relative}")
    assert found == []


def _sitl_modules() -> list[str]:
    names = ["sitl"]
    for info in pkgutil.walk_packages([str(SITL_DIR)], prefix="sitl."):
        names.append(info.name)
    return names


def test_every_exception_class_of_sitl_is_in_the_family() -> None:
    outside = []
    for name in _sitl_modules():
        relative = name.removeprefix("sitl.").replace(".", "/") + ".py"
        if relative in PENDING or name == "sitl.__main__":  # __main__ runs the CLI
            continue
        module = importlib.import_module(name)
        for cls_name, cls in inspect.getmembers(module, inspect.isclass):
            if (cls.__module__ == name and issubclass(cls, BaseException)
                    and not issubclass(cls, SitlError)):
                outside.append(f"{name}.{cls_name}")
    assert outside == []


def test_each_family_member_is_also_a_builtin_exception() -> None:
    members = [cls for _, cls in inspect.getmembers(errors, inspect.isclass)
               if issubclass(cls, SitlError) and cls is not SitlError]
    assert len(members) >= 10
    for cls in members:
        builtin_bases = [base for base in cls.__mro__
                         if base.__module__ == "builtins" and base not in (Exception,
                                                                            BaseException, object)]
        assert builtin_bases, f"{cls.__name__} subclasses no builtin exception"


def test_callers_catching_the_builtins_still_catch_them() -> None:
    from sitl.autopilot.modes import Flavour, VehicleKind, mode_table
    from sitl.environment import WindParams
    from sitl.onboard import PlaneControlSettings
    from sitl.plants import FixedWing, FixedWingParams
    from sitl.plants.rigid_body import normalize_quaternion

    with pytest.raises(ValueError, match="dt_s"):
        FixedWingParams(dt_s=1.0)
    with pytest.raises(ValueError):
        PlaneControlSettings(bank_limit_rad=-0.1)
    with pytest.raises(ValueError):
        WindParams(speed_m_s=-1.0)
    with pytest.raises(ValueError, match="finite"):
        FixedWing().step(0.0, np.zeros(15), [math.nan, 0.0, 0.0])
    with pytest.raises(ArithmeticError, match="quaternion"):
        normalize_quaternion([0.0] * 13)
    with pytest.raises(KeyError):
        mode_table(Flavour.PX4, VehicleKind.COPTER).by_name("NO_SUCH_MODE")
