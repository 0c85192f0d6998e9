import gc
import math
import re
import time
from collections.abc import Iterator

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from service.expression import MAX_DEPTH, MAX_EXPONENT, MAX_LENGTH, MAX_NODES, Expression, ExpressionError

LCLS = "sqrt(sx**2 + sy**2) + abs(sx - sy)"


def test_lcls_objective_on_floats():
    assert Expression(LCLS, ["sx", "sy"])({"sx": 3.0, "sy": 4.0}) == pytest.approx(6.0)


def test_tensor_evaluation_is_differentiable_and_matches_floats():
    sx = torch.tensor([0.3, 0.05], dtype=torch.float64, requires_grad=True)
    sy = torch.tensor([0.1, 0.05], dtype=torch.float64)
    f = Expression(LCLS, ["sx", "sy"])({"sx": sx, "sy": sy})
    expected = [math.hypot(0.3, 0.1) + 0.2, math.hypot(0.05, 0.05)]
    assert f.detach().tolist() == pytest.approx(expected)
    f.sum().backward()
    assert sx.grad is not None and torch.isfinite(sx.grad).all()


@pytest.mark.parametrize(
    "source, fragment",
    [
        ("__import__('os')", "not allowed"),
        ("sx.real", "not allowed"),
        ("sz + 1", "unknown name 'sz'"),
        ("sqrt(", "cannot parse"),
    ],
)
def test_refused_expressions_name_the_problem(source, fragment):
    with pytest.raises(ExpressionError, match=fragment):
        Expression(source, ["sx", "sy"])


def test_missing_value_is_named():
    with pytest.raises(ExpressionError, match="sy"):
        Expression(LCLS, ["sx", "sy"])({"sx": 1.0})


# --- safety: a config is refused at parse time, fast, or evaluates in bounded time -----------------------------

NAMES = ["sx", "sy"]
FAST = 0.5  # CPU seconds (a loaded box makes wall time wait); a refusal or an evaluation takes well under a millisecond


@pytest.fixture(autouse=True)
def without_collections() -> Iterator[None]:
    """No garbage collection while these tests time themselves. Late in a CI run one timed evaluation
    took 0.66 s of CPU once and well under FAST when Hypothesis replayed it: a pause of the process (a
    collection of the suite's heap is the likely one), not the expression's time. Reference counting
    still frees everything without cycles."""
    gc.disable()
    try:
        yield
    finally:
        gc.enable()


def _refusal(source: str) -> tuple[str, float]:
    start = time.process_time()
    with pytest.raises(ExpressionError) as err:
        Expression(source, NAMES)
    return str(err.value), time.process_time() - start


@pytest.mark.parametrize(
    "source, fragment",
    [
        ("sx + 10**10**10", "power 1e\\+10; the limit is ±100"),  # used to compute a bignum with the GIL held
        ("-" * 30000 + "sx", "30002 characters long; the limit is 2000"),  # used to raise MemoryError
        ("sx+" * 5000, "characters long"),  # used to raise RecursionError
        ("-" * MAX_DEPTH + "sx", f"nests more than {MAX_DEPTH} deep"),
        ("+".join(["sx"] * (MAX_DEPTH + 1)), f"nests more than {MAX_DEPTH} deep"),
        ("min(" + ",".join(["1"] * MAX_NODES) + ")", f"more than {MAX_NODES} parts"),
        ("sx ** 1e3", "power 1000"),
        ("sx ** -(50 * 3)", "power -150"),
        ("1" * 400 + " * sx", "too large to convert to float"),
        ("1e999 * sx", "not finite"),
        ("sx + 1e300 * 1e300", "not finite"),
        ("log(0) + sx", "'log\\(0\\)' that fails"),
        ("1 / (1 - 1) + sx", "that fails: float division by zero"),
        ("sx\0", "null bytes"),
        ("\ud800", "surrogates not allowed"),
        ("(" * 300 + "sx" + ")" * 300, "cannot parse"),
    ],
)
def test_hostile_expressions_are_refused_at_parse_time_fast(source, fragment):
    message, elapsed = _refusal(source)
    assert re.search(fragment, message), message
    assert len(message) < 400  # the source is shortened in the message
    assert elapsed < FAST


@pytest.mark.parametrize(
    "source, fragment",
    [
        ("min(sx)", "calls min with 1 argument\\(s\\); min takes at least 2"),
        ("max()", "calls max with 0 argument\\(s\\); max takes at least 2"),
        ("sqrt(sx, sy)", "calls sqrt with 2 argument\\(s\\); sqrt takes exactly 1"),
        ("log(sx, 10)", "log takes exactly 1"),
        ("exp()", "exp takes exactly 1"),
        ("min(*sx)", "'\\*sx', which is not allowed"),
        ("max(sx, sy, key=abs)", "not allowed"),
    ],
)
def test_wrong_arity_is_refused_at_parse_time(source, fragment):
    message, _ = _refusal(source)
    assert re.search(fragment, message), message


def test_limits_are_inclusive():
    deepest = "-" * (MAX_DEPTH - 1) + "sx"  # 99 negations and a name: depth 100
    assert Expression(deepest, NAMES)({"sx": 2.0, "sy": 0.0}) == -2.0
    padded = "sx" + " " * (MAX_LENGTH - 2)
    assert Expression(padded, NAMES)({"sx": 2.0, "sy": 0.0}) == 2.0
    assert Expression(f"sx ** {MAX_EXPONENT:g} + sy ** -{MAX_EXPONENT:g}", NAMES)({"sx": 1.0, "sy": 1.0}) == 2.0


def test_integer_values_are_evaluated_as_floats_in_bounded_time():
    start = time.process_time()
    with pytest.raises(OverflowError):  # 10 ** 10 ** 10 in floats; as ints it would run for minutes
        Expression("sx ** sy ** sy", NAMES)({"sx": 10, "sy": 10})
    assert time.process_time() - start < FAST
    assert Expression("sx / sy", NAMES)({"sx": 1, "sy": 2}) == 0.5


def test_domain_errors_are_value_errors_the_caller_maps_to_nan():
    e = Expression("sx ** sy", NAMES)
    with pytest.raises(ValueError):  # ** would return a complex number, which float() cannot take
        e({"sx": -8.0, "sy": 1 / 3})
    with pytest.raises(ValueError):
        Expression("log(sx)", NAMES)({"sx": 0.0, "sy": 0.0})
    with pytest.raises(ZeroDivisionError):
        Expression("sy / sx", NAMES)({"sx": 0.0, "sy": 1.0})


def test_min_max_take_any_number_of_arguments_on_floats_and_tensors():
    e = Expression("max(sx, sy, 0.5) - min(sx, sy, 2, -1)", NAMES)
    assert e({"sx": 0.1, "sy": 0.3}) == pytest.approx(1.5)
    sx = torch.tensor([0.1, 0.9], dtype=torch.float64)
    sy = torch.tensor([0.3, -2.0], dtype=torch.float64)
    assert e({"sx": sx, "sy": sy}).tolist() == pytest.approx([1.5, 2.9])


def test_gradients_flow_through_every_function_and_folded_constants():
    source = "sqrt(sx**2 + 1) * exp(-sx / 2**2) + log(abs(sy)) + log10(max(sx, sy, 0)) + 2**sy + sy**(1/3)"
    e = Expression(source, NAMES)
    sx = torch.tensor([0.3, 1.7], dtype=torch.float64, requires_grad=True)
    sy = torch.tensor([0.5, 0.8], dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(lambda a, b: e({"sx": a, "sy": b}), (sx, sy))
    f = e({"sx": sx, "sy": sy})
    assert f[0].item() == pytest.approx(e({"sx": 0.3, "sy": 0.5}))


def test_largest_allowed_expressions_evaluate_fast():
    source = " + ".join(["exp(sx) ** 99"] * 80)  # 480 parts, nesting 82 deep
    e = Expression(source, NAMES)
    start = time.process_time()
    assert e({"sx": 1.0, "sy": 0.0}) == pytest.approx(80 * math.exp(99))
    with pytest.raises(OverflowError):
        e({"sx": 10.0, "sy": 0.0})
    big = torch.full((100_000,), 10.0, dtype=torch.float64)
    assert torch.isinf(e({"sx": big, "sy": big})).all()
    assert time.process_time() - start < FAST


NUMBERS = ["0", "1", "2", "10", "0.5", "99", "1e308", "1e-308", "123456789012345678901"]
LEAVES = st.sampled_from(["sx", "sy"] * 5 + NUMBERS)  # mostly names, so large trees are not mostly constants
OPERATORS = st.sampled_from(["+", "-", "*", "/", "**"])
UNARY_CALLS = st.sampled_from(["sqrt", "abs", "exp", "log", "log10"])
PAIRWISE_CALLS = st.sampled_from(["min", "max"])
CALLS = UNARY_CALLS | PAIRWISE_CALLS


def _split(draw: st.DrawFn, size: int, parts: int) -> list[int]:
    cuts = sorted(draw(st.lists(st.integers(1, size - 1), min_size=parts - 1, max_size=parts - 1, unique=True)))
    return [b - a for a, b in zip([0, *cuts], [*cuts, size])]


@st.composite
def expressions(draw: st.DrawFn, size: int | None = None, any_arity: bool = False) -> str:
    """A random expression with `size` numbers and names (1 to 120 when not given)."""
    if size is None:
        size, any_arity = draw(st.integers(1, 120)), draw(st.booleans())
    if size == 1:
        return draw(LEAVES)
    kind = draw(st.sampled_from(["binary", "negate", "unary call", "min/max"] + ["any call"] * any_arity))
    if kind == "binary":
        left, right = (draw(expressions(n, any_arity)) for n in _split(draw, size, 2))
        return f"({left} {draw(OPERATORS)} {right})"
    if kind == "negate":
        return "-" + draw(expressions(size - 1, any_arity))
    fn = draw(PAIRWISE_CALLS if kind == "min/max" else UNARY_CALLS if kind == "unary call" else CALLS)
    most = min(size, 4)
    count = {"unary call": 1, "min/max": draw(st.integers(2, most)), "any call": draw(st.integers(0, most))}[kind]
    args = [draw(expressions(n, any_arity)) for n in _split(draw, size, count)] if count else []
    return f"{fn}({', '.join(args)})"


VALUES = st.floats() | st.integers(-(10**6), 10**6)


@settings(max_examples=200, deadline=None, derandomize=True)  # ~50 accepted trees of ~100 parts
@given(source=expressions(), sx=VALUES, sy=VALUES)
def test_random_expressions_are_refused_or_evaluate_in_bounded_time(source, sx, sy):
    start = time.process_time()
    try:
        e = Expression(source, NAMES)
    except ExpressionError:
        assert time.process_time() - start < FAST
        return
    try:
        y = e({"sx": sx, "sy": sy})
        assert isinstance(y, float)
    except (ArithmeticError, ValueError):
        y = None
    # tensor arithmetic never raises: log 0 is -inf, 0/0 is nan
    t = e({name: torch.tensor([float(v)], dtype=torch.float64) for name, v in (("sx", sx), ("sy", sy))})
    assert time.process_time() - start < FAST
    if not isinstance(t, torch.Tensor):  # an expression of constants only
        assert isinstance(t, float) and t == y
    elif y is not None and math.isfinite(y) and torch.isfinite(t).all():
        assert t.item() == pytest.approx(y, rel=1e-6, abs=1e-9), "float and tensor evaluation disagree"


@settings(max_examples=300, deadline=None, derandomize=True)
@given(source=st.text() | st.text(alphabet="sxy()+-*/.,0123456789e ", max_size=MAX_LENGTH + 200))
def test_arbitrary_text_raises_nothing_but_expression_error(source):
    start = time.process_time()
    try:
        Expression(source, NAMES)
    except ExpressionError:
        pass
    assert time.process_time() - start < FAST
