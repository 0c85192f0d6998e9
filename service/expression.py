"""Objective expressions such as ``sqrt(sx**2 + sy**2) + abs(sx - sy)``.

One parser serves both sides of the GP: the daemon evaluates an expression on measured PV values
(floats) and the engine on a prior model's outputs (tensors, differentiably). Only arithmetic, numbers,
the declared names and a small set of functions are allowed; anything else is refused when the
expression is parsed, so a bad config fails at load time, not mid-run.
"""

from __future__ import annotations

import ast
import math
import operator
from collections.abc import Callable, Iterable, Mapping
from typing import Any

import torch

_BINARY: dict[type[ast.operator], Callable[[Any, Any], Any]] = {
    ast.Add: operator.add,
    ast.Sub: operator.sub,
    ast.Mult: operator.mul,
    ast.Div: operator.truediv,
    ast.Pow: operator.pow,
}
_UNARY: dict[type[ast.unaryop], Callable[[Any], Any]] = {ast.USub: operator.neg, ast.UAdd: operator.pos}


def _dispatch(scalar: Callable[..., float], tensor: Callable[..., torch.Tensor]) -> Callable[..., Any]:
    def call(*args: Any) -> Any:
        if any(isinstance(a, torch.Tensor) for a in args):
            return tensor(*(torch.as_tensor(a) if not isinstance(a, torch.Tensor) else a for a in args))
        return scalar(*args)

    return call


FUNCTIONS: dict[str, Callable[..., Any]] = {
    "sqrt": _dispatch(math.sqrt, torch.sqrt),
    "abs": _dispatch(abs, torch.abs),
    "exp": _dispatch(math.exp, torch.exp),
    "log": _dispatch(math.log, torch.log),
    "log10": _dispatch(math.log10, torch.log10),
    "min": _dispatch(min, torch.minimum),
    "max": _dispatch(max, torch.maximum),
}


class ExpressionError(ValueError):
    """An objective expression that cannot be parsed or uses something not allowed."""


class Expression:
    """A parsed, validated arithmetic expression over named values."""

    def __init__(self, source: str, names: Iterable[str]):
        self.source = source
        self.names = tuple(names)
        try:
            tree = ast.parse(source, mode="eval")
        except SyntaxError as err:
            raise ExpressionError(f"cannot parse expression {source!r}: {err.msg}") from None
        self._check(tree.body)
        self._tree = tree.body

    def _check(self, node: ast.AST) -> None:
        match node:
            case ast.Constant(value=v) if isinstance(v, (int, float)) and not isinstance(v, bool):
                pass
            case ast.Name(id=name):
                if name not in self.names:
                    raise ExpressionError(
                        f"expression {self.source!r} uses unknown name {name!r}; known: {', '.join(self.names)}"
                    )
            case ast.BinOp(op=op, left=left, right=right) if type(op) in _BINARY:
                self._check(left)
                self._check(right)
            case ast.UnaryOp(op=op, operand=operand) if type(op) in _UNARY:
                self._check(operand)
            case ast.Call(func=ast.Name(id=fn), args=args, keywords=[]) if fn in FUNCTIONS:
                for a in args:
                    self._check(a)
            case _:
                raise ExpressionError(
                    f"expression {self.source!r} contains {ast.unparse(node)!r}, which is not allowed; "
                    f"use numbers, + - * / **, the names {', '.join(self.names)} and {', '.join(FUNCTIONS)}"
                )

    def __call__(self, values: Mapping[str, Any]) -> Any:
        missing = [n for n in self.names if n not in values]
        if missing:
            raise ExpressionError(f"expression {self.source!r} needs values for {', '.join(missing)}")
        return self._eval(self._tree, values)

    def _eval(self, node: ast.AST, values: Mapping[str, Any]) -> Any:
        match node:
            case ast.Constant(value=v):
                return v
            case ast.Name(id=name):
                return values[name]
            case ast.BinOp(op=op, left=left, right=right):
                return _BINARY[type(op)](self._eval(left, values), self._eval(right, values))
            case ast.UnaryOp(op=op, operand=operand):
                return _UNARY[type(op)](self._eval(operand, values))
            case ast.Call(func=ast.Name(id=fn), args=args):
                return FUNCTIONS[fn](*(self._eval(a, values) for a in args))
        raise AssertionError("unreachable: the tree was checked at parse time")

    def __repr__(self) -> str:
        return f"Expression({self.source!r})"
