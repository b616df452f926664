"""Public API docstrings (numpydoc), checked as python-control's docstrings_test does: every
public function and class of the checked modules has a docstring, and every parameter of its
signature is described in its "Parameters" section (or, for a class, in the class docstring).

Public methods (properties, static and class methods included) of the public classes are checked
the same way. Every module of ``twin`` and ``controllers`` is checked (the scenario scripts shipped as
``twin.scenarios`` are scripts, not API)."""

from __future__ import annotations

import importlib
import inspect
import re

import pytest


def _all_modules() -> list[str]:
    import pkgutil

    import controllers
    import twin

    names = ["twin", "controllers"]
    for pkg in (twin, controllers):
        names += [
            m.name
            for m in pkgutil.walk_packages(pkg.__path__, pkg.__name__ + ".")
            if not (m.name.startswith("twin.scenarios") or m.name.endswith("__main__"))
        ]
    return sorted(names)


CHECKED = _all_modules()


def _public(module):
    names = getattr(module, "__all__", None) or [n for n in vars(module) if not n.startswith("_")]
    for name in names:
        obj = getattr(module, name)
        if (inspect.isfunction(obj) or inspect.isclass(obj)) and getattr(obj, "__module__", "") == module.__name__:
            yield name, obj


def _public_methods(cls):
    """Public methods, properties, static and class methods defined in the class itself."""
    for name, member in vars(cls).items():
        if name.startswith("_"):
            continue
        if isinstance(member, property):
            member = member.fget
        elif isinstance(member, (staticmethod, classmethod)):
            member = member.__func__
        if inspect.isfunction(member):
            yield name, member


def _documented_params(doc: str, sections=("Parameters",)) -> set[str]:
    names = set()
    for section in sections:
        m = re.search(rf"(?:^|\n)\s*{section}\n\s*-+\n(.*?)(\n\s*[A-Z][a-z]+\n\s*-+\n|\Z)", doc, re.S)
        if not m:
            continue
        for line in m.group(1).splitlines():
            mm = re.match(r"\s{0,8}([A-Za-z_][\w, ]*?)\s*:", line)
            if mm:
                names |= {n.strip() for n in mm.group(1).split(",")}
    return names


def _undocumented(obj) -> list[str]:
    doc = inspect.getdoc(obj) or ""
    if not doc.strip():
        return ["(no docstring)"]
    target = obj.__init__ if inspect.isclass(obj) else obj
    try:
        params = [
            p
            for p in inspect.signature(target).parameters.values()
            if p.name not in ("self", "cls") and p.kind not in (p.VAR_POSITIONAL, p.VAR_KEYWORD)
        ]
    except (TypeError, ValueError):
        return []
    if not params:
        return []
    # a class may describe its constructor's arguments as its attributes (dataclasses)
    documented = _documented_params(doc, ("Parameters", "Attributes") if inspect.isclass(obj) else ("Parameters",))
    return [p.name for p in params if p.name not in documented]


@pytest.mark.parametrize("module_name", CHECKED)
def test_public_api_is_documented(module_name):
    module = importlib.import_module(module_name)
    missing = {f"{module_name}.{name}": bad for name, obj in _public(module) if (bad := _undocumented(obj))}
    assert not missing, f"undocumented parameters: {missing}"


@pytest.mark.parametrize("module_name", CHECKED)
def test_public_methods_are_documented(module_name):
    module = importlib.import_module(module_name)
    missing = {
        f"{module_name}.{cname}.{name}": bad
        for cname, cls in _public(module)
        if inspect.isclass(cls)
        for name, meth in _public_methods(cls)
        if (bad := _undocumented(meth))
    }
    assert not missing, f"undocumented methods or parameters: {missing}"


def test_every_module_is_checked():
    assert {
        "twin.model.samples",
        "twin.imaging.stages",
        "twin.sim.lever.events",
        "controllers.design",
        "twin.io.rerun.recorder",
    } <= set(CHECKED)
    assert len(CHECKED) > 50


def test_the_checker_sees_a_missing_parameter():
    def f(a, b):
        """Do it.

        Parameters
        ----------
        a : int
            The a.
        """

    assert _undocumented(f) == ["b"]

    class C:
        def m(self, x):
            """Do it."""

        @property
        def p(self):
            return 1

    assert dict((n, _undocumented(f)) for n, f in _public_methods(C)) == {"m": ["x"], "p": ["(no docstring)"]}
