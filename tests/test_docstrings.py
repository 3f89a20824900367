"""Every public name has a numpydoc docstring that documents each of its parameters.

As python-control does (``control/tests/docstrings_test.py``): the public names are
``flatctl.__all__``, the layer and baseline packages and every registered plug-in; for a class,
its constructor's parameters are documented in the class docstring, and each public method
defined in flatctl (not inherited from elsewhere) documents its own.
"""

from __future__ import annotations

import dataclasses
import inspect
from typing import Any

import pytest
from numpydoc.docscrape import ClassDoc, FunctionDoc

import flatctl as fc
import flatctl.baselines
import flatctl.layers
from flatctl.registry import plugin_class


def _public_objects() -> dict[str, Any]:
    objects = {f"flatctl.{name}": getattr(fc, name) for name in fc.__all__}
    for module in (flatctl.layers, flatctl.baselines):
        for name in module.__all__:
            objects[f"{module.__name__}.{name}"] = getattr(module, name)
    for group, names in (
        ("flatctl.systems", fc.available_systems()),
        ("flatctl.constraints", fc.available_constraints()),
    ):
        for name in names:
            cls = plugin_class(group, name)
            objects[f"{cls.__module__}.{cls.__name__}"] = cls
    return {k: v for k, v in objects.items() if inspect.isclass(v) or inspect.isfunction(v)}


def _parameters(func: Any) -> list[str]:
    try:
        signature = inspect.signature(func)
    except (TypeError, ValueError):
        return []
    return [
        p.name
        for p in signature.parameters.values()
        if p.name not in ("self", "cls")
        and p.kind not in (p.VAR_POSITIONAL, p.VAR_KEYWORD)
        and not p.name.startswith("_")
    ]


def _documented(
    doc: Any, sections: tuple[str, ...] = ("Parameters", "Other Parameters")
) -> set[str]:
    names: set[str] = set()
    for section in sections:
        for param in doc[section]:
            for name in param.name.replace("*", "").split(","):
                names.add(name.strip())
    return names


def _own_methods(cls: type) -> list[tuple[str, Any]]:
    methods = []
    for name, member in vars(cls).items():
        if name.startswith("_"):
            continue
        func = member.fget if isinstance(member, property) else member
        if isinstance(func, (staticmethod, classmethod)):
            func = func.__func__
        if inspect.isfunction(func):
            methods.append((name, func))
    return methods


def _inherited_doc(cls: type, name: str, func: Any) -> Any:
    """The method's numpydoc, or, for an override whose docstring has no Parameters section,
    the documentation of the method it overrides (as Sphinx's autodoc inherits docstrings)."""
    if func.__doc__:
        doc = FunctionDoc(func)
        if doc["Parameters"] or not _parameters(func):
            return doc
    for base in cls.__mro__[1:]:
        member = base.__dict__.get(name)
        member = member.fget if isinstance(member, property) else member
        if isinstance(member, (staticmethod, classmethod)):
            member = member.__func__
        if inspect.isfunction(member) and member.__doc__:
            return FunctionDoc(member)
    return FunctionDoc(func) if func.__doc__ else None


def _problems(qualname: str, obj: Any) -> list[str]:
    problems = []
    if not inspect.getdoc(obj):
        return [f"{qualname}: no docstring"]
    if inspect.isclass(obj):
        init = obj.__dict__.get("__init__")
        if init is not None:
            init = getattr(init, "__wrapped__", init)
            # a dataclass's constructor parameters are its fields, documented as Attributes
            sections = ("Parameters", "Other Parameters") + (
                ("Attributes",) if dataclasses.is_dataclass(obj) else ()
            )
            missing = set(_parameters(init)) - _documented(ClassDoc(obj), sections)
            problems += [f"{qualname}: parameter {p!r} not documented" for p in sorted(missing)]
        for name, func in _own_methods(obj):
            doc = _inherited_doc(obj, name, func)
            if doc is None:
                problems.append(f"{qualname}.{name}: no docstring")
                continue
            missing = set(_parameters(func)) - _documented(doc)
            problems += [f"{qualname}.{name}: parameter {p!r} not documented" for p in missing]
    else:
        missing = set(_parameters(obj)) - _documented(FunctionDoc(obj))
        problems += [f"{qualname}: parameter {p!r} not documented" for p in sorted(missing)]
    return problems


OBJECTS = _public_objects()


@pytest.mark.parametrize("qualname", sorted(OBJECTS))
def test_public_name_documents_every_parameter(qualname: str) -> None:
    problems = _problems(qualname, OBJECTS[qualname])
    assert not problems, "\n".join(problems)


def test_the_check_finds_an_undocumented_parameter() -> None:
    def documented(a: int, b: int) -> int:
        """Add.

        Parameters
        ----------
        a : int
            First.
        """
        return a + b

    assert _problems("documented", documented) == ["documented: parameter 'b' not documented"]
