"""Safe arithmetic expressions of time, for time-varying parameters written in scenario files.

``"0.2 * t - 0.1"`` becomes a callable of the CasADi time symbol. Only numbers, ``t``, the
operators ``+ - * / **`` and the functions below are accepted; anything else is refused with the
offending text.
"""

from __future__ import annotations

import ast
from collections.abc import Callable
from typing import Any

import casadi as ca

from ..errors import ConfigurationError

__all__ = ["parse_time_parameter", "time_expression"]

_FUNCTIONS: dict[str, Callable[..., Any]] = {
    "sin": ca.sin,
    "cos": ca.cos,
    "tan": ca.tan,
    "exp": ca.exp,
    "log": ca.log,
    "sqrt": ca.sqrt,
    "tanh": ca.tanh,
    "atan": ca.atan,
    "fabs": ca.fabs,
    "abs": ca.fabs,
}
_CONSTANTS = {"pi": ca.pi}
_ALLOWED = (
    ast.Expression,
    ast.BinOp,
    ast.UnaryOp,
    ast.Call,
    ast.Name,
    ast.Load,
    ast.Constant,
    ast.Add,
    ast.Sub,
    ast.Mult,
    ast.Div,
    ast.Pow,
    ast.USub,
    ast.UAdd,
)


def time_expression(text: str) -> Callable[[Any], Any]:
    """Compile ``text`` (an expression of ``t``) into a callable of the time symbol.

    Raises
    ------
    ConfigurationError
        On a syntax error or a name, operator or construct that is not allowed.
    """
    try:
        tree = ast.parse(text, mode="eval")
    except SyntaxError as exc:
        raise ConfigurationError(f"bad time expression {text!r}: {exc.msg}") from exc
    for node in ast.walk(tree):
        if not isinstance(node, _ALLOWED):
            raise ConfigurationError(
                f"time expression {text!r}: {type(node).__name__} is not allowed"
            )
        if (
            isinstance(node, ast.Name)
            and node.id not in _FUNCTIONS
            and node.id not in _CONSTANTS
            and node.id != "t"
        ):
            raise ConfigurationError(
                f"time expression {text!r}: unknown name {node.id!r}; "
                f"use t, pi and {sorted(_FUNCTIONS)}"
            )
        if isinstance(node, ast.Call) and not (
            isinstance(node.func, ast.Name) and node.func.id in _FUNCTIONS
        ):
            raise ConfigurationError(
                f"time expression {text!r}: only {sorted(_FUNCTIONS)} may be called"
            )
        if isinstance(node, ast.Constant) and not isinstance(node.value, (int, float)):
            raise ConfigurationError(
                f"time expression {text!r}: constant {node.value!r} is not a number"
            )
    code = compile(tree, "<time expression>", "eval")

    def value(t: Any) -> Any:
        return eval(code, {"__builtins__": {}}, {**_FUNCTIONS, **_CONSTANTS, "t": t})

    value.__doc__ = text
    return value


def parse_time_parameter(value: Any) -> Any:
    """A scenario value as a parameter: numbers pass through; strings (alone or in a list) become
    callables of time."""
    if isinstance(value, str):
        return time_expression(value)
    if isinstance(value, list) and any(isinstance(v, str) for v in value):
        parts = [time_expression(v) if isinstance(v, str) else float(v) for v in value]
        return lambda t: ca.vertcat(*[p(t) if callable(p) else p for p in parts])
    return value
