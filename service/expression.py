"""Objective expressions such as ``sqrt(sx**2 + sy**2) + abs(sx - sy)``.

One parser serves both sides of the GP: the daemon evaluates an expression on measured PV values
(floats) and the engine on a prior model's outputs (tensors, differentiably). Only arithmetic, numbers,
the declared names and a small set of functions are allowed; anything else is refused when the
expression is parsed, so a bad config fails at load time, not mid-run.

The daemon parses configs inside a CA put handler and evaluates on its run thread, so parsing must
never raise anything but ExpressionError and evaluation must take bounded time: the source, tree size
and nesting are bounded, function arity is checked, and all scalar arithmetic is in floats (numbers are
floats once parsed, name values are converted), so no integer power can grow a bignum with the GIL held.
Constant subexpressions are computed at parse time and must be finite; a constant exponent is bounded.
"""

from __future__ import annotations

import ast
import functools
import math
import operator
import sys
from collections.abc import Callable, Iterable, Mapping
from typing import Any, NamedTuple

from service.errors import ConfigError

MAX_LENGTH = 2000  # characters: ~60x the LCLS objective, far below what strains Python's parser
MAX_NODES = 500  # numbers, names, operators and calls
MAX_DEPTH = 100  # nesting of those; a sum of n terms nests n deep
MAX_EXPONENT = 100.0  # |constant exponent|: objectives use squares, roots, inverses


def _is_tensor(value: Any) -> bool:
    """A torch tensor? torch is not imported for this: a caller with tensors has imported it already
    (the run loop evaluates floats and stays free of torch)."""
    torch = sys.modules.get("torch")
    return torch is not None and isinstance(value, torch.Tensor)


def _power(base: Any, exponent: Any) -> Any:
    if _is_tensor(base) or _is_tensor(exponent):
        return base**exponent
    # math.pow raises ValueError for a negative base with a fractional exponent, where ** returns a complex
    return math.pow(base, exponent)


_BINARY: dict[type[ast.operator], Callable[[Any, Any], Any]] = {
    ast.Add: operator.add,
    ast.Sub: operator.sub,
    ast.Mult: operator.mul,
    ast.Div: operator.truediv,
    ast.Pow: _power,
}
_UNARY: dict[type[ast.unaryop], Callable[[Any], Any]] = {ast.USub: operator.neg, ast.UAdd: operator.pos}


def _dispatch(scalar: Callable[..., float], tensor: str) -> Callable[..., Any]:
    """`scalar` on numbers; on tensors, the torch function named `tensor`."""

    def call(*args: Any) -> Any:
        like = next((a for a in args if _is_tensor(a)), None)
        if like is None:
            return scalar(*args)
        torch = sys.modules["torch"]
        return getattr(torch, tensor)(*(torch.as_tensor(a, dtype=like.dtype, device=like.device) for a in args))

    return call


def _pairwise(binary: Callable[[Any, Any], Any]) -> Callable[..., Any]:
    """min/max of 2+ arguments, nested because torch.minimum/maximum are binary."""
    return lambda *args: functools.reduce(binary, args)


class _Function(NamedTuple):
    call: Callable[..., Any]
    min_args: int
    max_args: int | None  # None: no upper bound


FUNCTIONS: dict[str, _Function] = {
    "sqrt": _Function(_dispatch(math.sqrt, "sqrt"), 1, 1),
    "abs": _Function(_dispatch(abs, "abs"), 1, 1),
    "exp": _Function(_dispatch(math.exp, "exp"), 1, 1),
    "log": _Function(_dispatch(math.log, "log"), 1, 1),
    "log10": _Function(_dispatch(math.log10, "log10"), 1, 1),
    "min": _Function(_pairwise(_dispatch(min, "minimum")), 2, None),
    "max": _Function(_pairwise(_dispatch(max, "maximum")), 2, None),
}

# A compiled expression: a float (constant) or a function of the named values.
_Compiled = float | Callable[[Mapping[str, Any]], Any]


class ExpressionError(ConfigError):
    """An objective expression that cannot be parsed or uses something not allowed."""


def _short(text: str, limit: int = 80) -> str:
    return repr(text if len(text) <= limit else text[: limit - 3] + "...")


def _number(value: Any) -> Any:
    """Tensors stay tensors; anything else becomes a float, so arithmetic on it stays in bounded time."""
    return value if _is_tensor(value) else float(value)


class Expression:
    """A parsed, validated arithmetic expression over named values."""

    def __init__(self, source: str, names: Iterable[str]):
        self.source = source
        self.names = tuple(names)
        if not isinstance(source, str):
            raise ExpressionError(f"expression must be a string, got {type(source).__name__}")
        try:
            self._compiled = self._compile(self._parse())
        except (RecursionError, MemoryError) as err:  # the limits should prevent it; never let it escape
            raise ExpressionError(f"expression {_short(source)} is too complex ({type(err).__name__})") from None

    def __reduce__(self) -> tuple[type[Expression], tuple[str, tuple[str, ...]]]:
        # Pickled as its source, compiled again on arrival (a prior sent to the engine's worker process)
        return Expression, (self.source, self.names)

    def _refuse(self, problem: str) -> ExpressionError:
        return ExpressionError(f"expression {_short(self.source)} {problem}")

    def _parse(self) -> ast.expr:
        if len(self.source) > MAX_LENGTH:
            raise self._refuse(f"is {len(self.source)} characters long; the limit is {MAX_LENGTH}")
        try:
            tree = ast.parse(self.source, mode="eval").body
        except (SyntaxError, ValueError) as err:  # ValueError: e.g. unencodable surrogates
            reason = err.msg if isinstance(err, SyntaxError) else str(err)
            raise ExpressionError(f"cannot parse expression {_short(self.source)}: {reason}") from None
        # Walk without recursion, so a deep tree is measured before anything recursive touches it.
        nodes, stack = 0, [(tree, 0)]
        while stack:
            node, depth = stack.pop()
            if isinstance(node, ast.expr):  # operators and contexts are not counted
                nodes, depth = nodes + 1, depth + 1
                if nodes > MAX_NODES:
                    raise self._refuse(f"has more than {MAX_NODES} parts (numbers, names, operators, calls)")
                if depth > MAX_DEPTH:
                    raise self._refuse(f"nests more than {MAX_DEPTH} deep")
            stack.extend((child, depth) for child in ast.iter_child_nodes(node) if isinstance(child, ast.expr))
        return tree

    def _compile(self, node: ast.expr) -> _Compiled:
        match node:
            case ast.Constant(value=v) if isinstance(v, (int, float)) and not isinstance(v, bool):
                return self._fold(float, [v], node)
            case ast.Name(id=name):
                if name not in self.names:
                    raise self._refuse(f"uses unknown name {name!r}; known: {', '.join(self.names)}")
                return lambda values: _number(values[name])
            case ast.BinOp(op=op, left=left, right=right) if type(op) in _BINARY:
                parts = [self._compile(left), self._compile(right)]
                if isinstance(op, ast.Pow) and isinstance(parts[1], float) and abs(parts[1]) > MAX_EXPONENT:
                    raise self._refuse(f"raises to the power {parts[1]:g}; the limit is ±{MAX_EXPONENT:g}")
                return self._fold(_BINARY[type(op)], parts, node)
            case ast.UnaryOp(op=op, operand=operand) if type(op) in _UNARY:
                return self._fold(_UNARY[type(op)], [self._compile(operand)], node)
            case ast.Call(func=ast.Name(id=fn), args=args, keywords=[]) if fn in FUNCTIONS:
                f, parts = FUNCTIONS[fn], [self._compile(a) for a in args]
                if len(parts) < f.min_args or (f.max_args is not None and len(parts) > f.max_args):
                    wanted = f"exactly {f.min_args}" if f.max_args == f.min_args else f"at least {f.min_args}"
                    raise self._refuse(f"calls {fn} with {len(parts)} argument(s); {fn} takes {wanted}")
                return self._fold(f.call, parts, node)
        raise self._refuse(
            f"contains {_short(ast.unparse(node))}, which is not allowed; "
            f"use numbers, + - * / **, the names {', '.join(self.names)} and {', '.join(FUNCTIONS)}"
        )

    def _fold(self, fn: Callable[..., Any], parts: list[Any], node: ast.expr) -> _Compiled:
        """Compute `fn` now if all parts are constants (it must be finite), else defer it to evaluation."""
        if all(not callable(p) for p in parts):
            try:
                value = fn(*parts)
            except (ArithmeticError, ValueError) as err:
                raise self._refuse(f"has a constant {_short(ast.unparse(node))} that fails: {err}") from None
            if not math.isfinite(value):
                raise self._refuse(f"has a constant {_short(ast.unparse(node))} that is not finite")
            return value
        return lambda values: fn(*(p(values) if callable(p) else p for p in parts))

    def __call__(self, values: Mapping[str, Any]) -> Any:
        """Floats give a float (or ArithmeticError/ValueError, e.g. log 0); tensors give a tensor."""
        missing = [n for n in self.names if n not in values]
        if missing:
            raise ExpressionError(f"expression {_short(self.source)} needs values for {', '.join(missing)}")
        return self._compiled(values) if callable(self._compiled) else self._compiled

    def __repr__(self) -> str:
        return f"Expression({self.source!r})"
