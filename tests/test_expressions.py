"""The scenario expression language: values it computes, shapes, and what it refuses (and where)."""

from __future__ import annotations

import ast
import math
import operator

import casadi as ca
import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from asrl_cli.scenario.expressions import (
    CONSTANTS,
    FUNCTIONS,
    ExpressionError,
    Namespace,
    WhereError,
    build_where,
    names_used,
    parse,
    to_casadi,
    to_casadi_condition,
)

SYMBOLS: dict[str, ca.SX] = {
    "x": ca.SX.sym("x"),
    "y": ca.SX.sym("y"),
    "D_s": ca.SX.sym("D_s"),
    "a_brake": ca.SX.sym("a_brake"),
    "ego.p": ca.SX.sym("ego_p", 2),
    "ego.v": ca.SX.sym("ego_v", 2),
    "other.p": ca.SX.sym("other_p", 2),
    "other.v": ca.SX.sym("other_v", 2),
}

# A fixed state: ego at (3, 4) moving along +x, the other agent parked at the origin.
POINT: dict[str, object] = {
    "x": 0.5,
    "y": 2.0,
    "D_s": 1.0,
    "a_brake": 2.0,
    "ego.p": [3.0, 4.0],
    "ego.v": [1.0, 0.0],
    "other.p": [0.0, 0.0],
    "other.v": [0.0, 0.0],
}


def namespace() -> Namespace:
    bare = {k: v for k, v in SYMBOLS.items() if "." not in k}
    objects: dict[str, dict[str, ca.SX]] = {}
    for key, sym in SYMBOLS.items():
        if "." in key:
            agent, state = key.split(".")
            objects.setdefault(agent, {})[state] = sym
    return Namespace(values=bare, objects=objects)


def evaluate(expr: ca.SX, **overrides: object) -> np.ndarray:
    """Numbers, not printed formulas, are what the language promises."""
    point = {**POINT, **{k.replace("__", "."): v for k, v in overrides.items()}}
    fn = ca.Function("f", list(SYMBOLS.values()), [expr])
    return np.asarray(fn(*[point[k] for k in SYMBOLS]).full(), dtype=float)


def value(text: str | float, **overrides: object) -> np.ndarray:
    return evaluate(to_casadi(text, namespace()), **overrides)


def refusal(text: str, ns: Namespace | None = None) -> ExpressionError:
    with pytest.raises(ExpressionError) as info:
        to_casadi(text, ns or namespace())
    return info.value


# ----------------------------------------------------------------------------- values

BARRIER_WHERE = {"dp": "ego.p - other.p", "dv": "ego.v - other.v", "dist": "norm(dp)"}
BARRIER_H = "dot(dp, dv) / dist + sqrt(a_brake * max(dist - D_s, 0))"


def test_braking_distance_barrier_matches_hand_computation() -> None:
    ns = build_where(BARRIER_WHERE, namespace())
    h = to_casadi(BARRIER_H, ns)
    # dp = (3, 4), |dp| = 5, dv = (1, 0): 3/5 + sqrt(2 * (5 - 1))
    assert evaluate(h).item() == pytest.approx(0.6 + math.sqrt(8.0))
    # Inside the safety distance the braking term is clamped to zero.
    assert evaluate(h, D_s=10.0).item() == pytest.approx(0.6)


def test_jacobian_of_barrier_matches_hand_derivation() -> None:
    ns = build_where(BARRIER_WHERE, namespace())
    h = to_casadi("dot(dp, dv) / norm(dp)", ns)
    # d/dv (dp.dv/|dp|) = dp/|dp|;  d/dp = dv/|dp| - (dp.dv) dp/|dp|^3
    d_dv = evaluate(ca.jacobian(h, SYMBOLS["ego.v"]))
    d_dp = evaluate(ca.jacobian(h, SYMBOLS["ego.p"]))
    np.testing.assert_allclose(d_dv, [[0.6, 0.8]])
    np.testing.assert_allclose(d_dp, [[0.2 - 3 * 3 / 125, -3 * 4 / 125]])


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        ("x^2", 0.25),
        ("x**2", 0.25),
        ("-y^2", -4.0),  # power binds tighter than unary minus, as in maths
        ("(-y)^2", 4.0),
        ("x + y^2", 4.5),  # not (x + y)^2, which a BitXor reading of '^' would give
        ("2^3^2", 512.0),  # right-associative
        ("y ^ -1", 0.5),
        ("2 * y ** 3 / 4", 4.0),
        ("1.5e-3 * 2E3 + 1e1", 13.0),
        ("-D_s * y * abs(y) + (a_brake * norm(ego.v) + 1) * x", -2.5),
        ("pi + e + 7", math.pi + math.e + 7),
    ],
)
def test_arithmetic_and_power(text: str, expected: float) -> None:
    assert value(text).item() == pytest.approx(expected)


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        ("sqrt(y * 8)", 4.0),
        ("abs(-x)", 0.5),
        ("exp(x) * exp(-x)", 1.0),
        ("log(e^3)", 3.0),
        ("sin(pi / 6)", 0.5),
        ("cos(pi)", -1.0),
        ("tan(pi / 4)", 1.0),
        ("atan2(-1, -1)", -3 * math.pi / 4),
        ("tanh(x)", math.tanh(0.5)),
        ("sign(-y) + sign(0)", -1.0),
        ("min(x, y) + 10 * max(x, y)", 20.5),
        ("norm(ego.p)", 5.0),
        ("norm(-x)", 0.5),
        ("dot(ego.p, [2, -1])", 2.0),
        ("dot(x, y)", 1.0),
        ("clip(y, -1, 1) + clip(-y, -1, 1) + clip(x, -1, 1)", 0.5),
    ],
)
def test_functions(text: str, expected: float) -> None:
    assert value(text).item() == pytest.approx(expected)


@pytest.mark.parametrize(
    ("text", "x", "expected"),
    [
        ("if_else(x > 1, x, -x)", 2.0, 2.0),
        ("if_else(x > 1, x, -x)", 0.5, -0.5),
        ("if_else(0 < x <= 1, 1, 0)", 1.0, 1.0),
        ("if_else(0 < x <= 1, 1, 0)", 1.5, 0.0),
        ("if_else(x == 2 or not x >= 0, 1, 0)", 2.0, 1.0),
        ("if_else(x == 2 or not x >= 0, 1, 0)", -3.0, 1.0),
        ("if_else(x == 2 or not x >= 0, 1, 0)", 3.0, 0.0),
        ("if_else(x != 0 and y < 3, 1, 0)", 0.0, 0.0),
        ("if_else(x > 0, sqrt(x), 0)", -4.0, 0.0),  # the unused branch's NaN does not leak
    ],
)
def test_if_else(text: str, x: float, expected: float) -> None:
    assert value(text, x=x).item() == pytest.approx(expected)


def test_condition_at_top_level_is_a_separate_entry_point() -> None:
    cond = to_casadi_condition("D_s > 0 and x < 1", namespace())
    assert evaluate(cond).item() == 1.0
    assert evaluate(cond, D_s=0.0).item() == 0.0


def test_vectors_indexing_and_broadcasting() -> None:
    np.testing.assert_allclose(value("[x, 2 * y, 1]"), [[0.5], [4.0], [1.0]])
    assert value("ego.p[0] - ego.p[-1] + [x, y][1]").item() == pytest.approx(1.0)
    assert value("x[0] + x[-1]").item() == pytest.approx(1.0)  # a scalar is a vector of one
    np.testing.assert_allclose(value("2 * ego.p + 1"), [[7.0], [9.0]])
    np.testing.assert_allclose(value("ego.p / [1, 2] - x"), [[2.5], [1.5]])
    np.testing.assert_allclose(value("max(ego.p, 3.5)"), [[3.5], [4.0]])
    np.testing.assert_allclose(value("clip(ego.p, 0, 3.5)"), [[3.0], [3.5]])
    np.testing.assert_allclose(value("if_else(ego.p > 3.5, ego.p, 0)"), [[0.0], [4.0]])
    np.testing.assert_allclose(value("ego.p ^ 2"), [[9.0], [16.0]])


def test_yaml_numbers_are_accepted_as_numbers_or_text() -> None:
    ns = namespace()
    assert evaluate(to_casadi(3.5, ns)).item() == 3.5
    assert evaluate(to_casadi(2, ns)).item() == 2.0
    assert evaluate(to_casadi("3.5", ns)).item() == 3.5
    assert math.isinf(evaluate(to_casadi(float("inf"), ns)).item())
    with pytest.raises(ExpressionError, match="boolean"):
        to_casadi(True, ns)


def test_namespace_values_may_be_plain_numbers() -> None:
    ns = Namespace(values={"k": 2.0, "w": np.array([1.0, 2.0])})
    np.testing.assert_allclose(ca.evalf(to_casadi("k * w", ns)).full(), [[2.0], [4.0]])


# ----------------------------------------------------------------------------- refusals


@pytest.mark.parametrize(
    ("text", "offset", "fragment"),
    [
        ("__import__('os').system('x')", 0, "only the built-in functions can be called"),
        ("ego.__class__", 0, "attribute access is limited to agent states like ego.p"),
        ("ego.p.x", 0, "attribute access is limited to agent states like ego.p"),
        ("(lambda: 1)()", 1, "lambda"),
        ("[x for x in y]", 0, "comprehensions are not allowed"),
        ("'abc'", 0, "strings are not allowed"),
        ("x + f'{x}'", 4, "strings are not allowed"),
        ("f(x=1)", 2, "keyword arguments are not allowed"),
        ("a + norm(b, c)", 4, "norm() takes 1 argument, got 2"),
        ("clip(x, 1)", 0, "clip() takes 3 arguments, got 2"),
        ("1 +", 3, "syntax error"),
        ("x * (y", 4, "syntax error"),
        ("ego.p + [1, 2, 3]", 6, "shape mismatch in '+': vector of 2 and vector of 3"),
        ("x + ego.p ^ [1, 2, 3]", 10, "shape mismatch in '^': vector of 2 and vector of 3"),
        ("dot(ego.p, [1, 2, 3])", 0, "vector of 2 and vector of 3"),
        ("x < 1", 0, "comparison only allowed as the condition of if_else(...)"),
        ("x + (y >= 1)", 5, "comparison only allowed as the condition of if_else(...)"),
        ("if_else(x, y < 1, 0)", 11, "comparison only allowed as the condition of if_else(...)"),
        ("x and y", 0, "'and' is only allowed as the condition of if_else(...)"),
        ("not x", 0, "'not' is only allowed as the condition of if_else(...)"),
        ("x if y else 1", 0, "use if_else(c, a, b)"),
        ("x % 2", 2, "operator '%' is not supported"),
        ("ego.p @ ego.v", 6, "operator '@' is not supported"),
        ("x, y", 0, "tuples are not allowed"),
        ("{x: 1}", 0, "dicts are not allowed"),
        ("ego.p[0:1]", 6, "slices are not allowed"),
        ("ego.p[x]", 6, "integer literal"),
        ("ego.p[2]", 6, "index 2 is out of range for a vector of 2"),
        ("x[1]", 2, "index 1 is out of range for a scalar (-1..0)"),
        ("[ego.p, 1]", 1, "vector elements must be scalars, got vector of 2"),
        ("[]", 0, "empty vectors"),
        ("True", 0, "True/False are not allowed"),
        ("2j", 0, "only real numbers"),
        ("sqrt(*x)", 5, "unpacking"),
        ("(z := 1)", 1, ":="),
        ("ego", 0, "'ego' is an agent"),
        ("sqrt + 1", 0, "'sqrt' is a function"),
        ("x + sqr(y)", 4, "unknown function 'sqr'"),
        ("", 0, "empty expression"),
    ],
)
def test_refused_inputs_are_located(text: str, offset: int, fragment: str) -> None:
    error = refusal(text)
    assert fragment in error.message
    assert error.offset == offset


def test_unknown_name_lists_known_names_and_suggests_the_closest() -> None:
    error = refusal("D_z + 1")
    assert error.offset == 0
    assert error.message.startswith("unknown name 'D_z' (known: D_s, a_brake, ego.p, ego.v,")
    assert error.message.endswith("did you mean 'D_s'?")
    assert "did you mean 'ego.p'?" in refusal("egp.p * 2").message
    assert "did you mean 'sqrt'?" in refusal("sqtr(x)").message


def test_scenario_text_cannot_run_code(tmp_path) -> None:
    marker = tmp_path / "ran"
    attempts = [
        f"__import__('os').system('touch {marker}')",
        f"[c for c in ().__class__.__base__.__subclasses__()]('{marker}')",
        f"open('{marker}', 'w')",
    ]
    for text in attempts:
        with pytest.raises(ExpressionError):
            to_casadi(text, namespace())
    assert not marker.exists()


@pytest.mark.parametrize(
    ("text", "offset"),
    [
        ("x +\n  D_z", 6),  # a wrapped YAML block: offsets count the newline
        ("  D_z", 2),  # leading blanks
        ("x^2 + y^3 + D_z", 12),  # '^' is rewritten internally; offsets are of the text as written
        ("αβ + D_z", 5),  # characters, not UTF-8 bytes
    ],
)
def test_offsets_are_characters_into_the_text_as_written(text: str, offset: int) -> None:
    ns = namespace()
    ns = Namespace(values={**ns.values, "αβ": ca.SX.sym("ab")}, objects=ns.objects)
    error = refusal(text, ns)
    assert "unknown name 'D_z'" in error.message
    assert error.offset == offset
    assert text[offset:].startswith("D_z")


def test_parse_checks_syntax_but_not_names() -> None:
    assert isinstance(parse("D_z + norm(q)"), ast.Expression)
    assert isinstance(parse(2.5), ast.Expression)
    with pytest.raises(ExpressionError, match="comparison only"):
        parse("x < 1")
    assert isinstance(parse("x < 1", condition=True).body, ast.Compare)


# ----------------------------------------------------------------------------- names, where


def test_names_used_reports_bare_and_dotted_names_but_not_functions() -> None:
    text = "dot(ego.p - other.p, v) / dist + sqrt(a * max(d - D_s, 0)) + pi + v[0]"
    assert names_used(text) == {"ego.p", "other.p", "v", "dist", "a", "d", "D_s", "pi"}
    assert names_used(4.0) == set()
    assert names_used("if_else(k > 0, 1, 2)") == {"k"}


def test_build_where_chains_and_extends_the_namespace() -> None:
    base = namespace()
    ns = build_where({"dp": "ego.p - other.p", "dist": "norm(dp)", "far": "dist - D_s"}, base)
    assert set(ns.values) == set(base.values) | {"dp", "dist", "far"}
    assert ns.objects == base.objects
    assert "dp" not in base.values
    assert evaluate(ns.values["far"]).item() == pytest.approx(4.0)
    assert ns.known_names() == sorted([*ns.values, "ego.p", "ego.v", "other.p", "other.v"])


def test_build_where_locates_an_error_inside_a_sub_expression() -> None:
    where = {"dp": "ego.p - other.p", "dist": "norm(dq)"}
    with pytest.raises(WhereError) as info:
        build_where(where, namespace())
    error = info.value
    assert error.name == "dist"
    assert error.offset == 5
    assert error.message.startswith("in where.dist: unknown name 'dq'")
    assert "did you mean 'dp'?" in error.message


@pytest.mark.parametrize("name", ["x", "ego", "pi", "norm", "2x", "lambda"])
def test_build_where_refuses_names_that_would_mean_two_things(name: str) -> None:
    with pytest.raises(WhereError) as info:
        build_where({name: "1"}, namespace())
    assert info.value.name == name
    assert info.value.message.startswith(f"in where.{name}: ")


def test_function_table_matches_what_is_enforced() -> None:
    for name, spec in FUNCTIONS.items():
        assert spec.doc and "\n" not in spec.doc
        assert spec.signature.startswith(f"{name}(")
        args = ", ".join(["x"] * (spec.arity + 1))
        error = refusal(f"{name}({args})")
        assert f"{name}() takes {spec.arity} argument" in error.message
    assert CONSTANTS == {"pi": math.pi, "e": math.e, "inf": math.inf}


# ----------------------------------------------------------------------------- property test
# Trees are rendered with as few parentheses as precedence allows, so the test also checks that
# '^', '**', unary minus and the other operators bind as in ordinary maths.

ADD, MUL, NEG, POW, ATOM = 1, 2, 3, 4, 5
BINARY = {"+": ADD, "-": ADD, "*": MUL, "/": MUL}
NUMBERS = [("0", 0.0), ("1", 1.0), ("2", 2.0), ("3", 3.0), ("0.5", 0.5), ("2.5e-1", 0.25)]

leaves = st.one_of(
    st.sampled_from([("num", text, v) for text, v in NUMBERS]),
    st.sampled_from([("var", "x"), ("var", "y")]),
)


def _extend(sub: st.SearchStrategy) -> st.SearchStrategy:
    small_int = st.sampled_from([("num", str(i), float(i)) for i in range(4)])
    unary = st.sampled_from(["abs", "sqrt", "sin", "cos", "tanh", "exp"])
    return st.one_of(
        st.tuples(st.just("neg"), sub),
        st.tuples(st.just("bin"), st.sampled_from(sorted(BINARY)), sub, sub),
        st.tuples(st.just("pow"), st.sampled_from(["^", "**"]), sub, st.one_of(small_int, sub)),
        st.tuples(st.just("call"), unary, sub),
        st.tuples(st.just("call"), st.sampled_from(["min", "max"]), sub, sub),
        st.tuples(st.just("call"), st.just("clip"), sub, sub, sub),
        st.tuples(st.just("if"), st.sampled_from(["<", "<=", ">", ">="]), sub, sub, sub, sub),
    )


trees = st.recursive(leaves, _extend, max_leaves=10)


def _wrap(text: str, needed: bool) -> str:
    return f"({text})" if needed else text


def render(tree: tuple) -> tuple[str, int]:
    """Expression text for a tree, and the precedence of its outermost operator."""
    kind = tree[0]
    if kind in ("num", "var"):
        return tree[1], ATOM
    if kind == "neg":
        text, prec = render(tree[1])
        return "-" + _wrap(text, prec < NEG), NEG
    if kind == "bin":
        op, (lt, lp), (rt, rp) = tree[1], render(tree[2]), render(tree[3])
        return f"{_wrap(lt, lp < BINARY[op])} {op} {_wrap(rt, rp <= BINARY[op])}", BINARY[op]
    if kind == "pow":
        op, (bt, bp), (et, ep) = tree[1], render(tree[2]), render(tree[3])
        return f"{_wrap(bt, bp <= POW)} {op} {_wrap(et, ep < NEG)}", POW
    if kind == "call":
        return f"{tree[1]}({', '.join(render(arg)[0] for arg in tree[2:])})", ATOM
    a, b, c, d = (render(arg)[0] for arg in tree[2:])
    return f"if_else({a} {tree[1]} {b}, {c}, {d})", ATOM


class Reject(Exception):
    """The reference maths is undefined or ill-conditioned here; skip the example."""


CALLS = {
    "abs": abs,
    "sqrt": math.sqrt,
    "sin": math.sin,
    "cos": math.cos,
    "tanh": math.tanh,
    "exp": math.exp,
    "min": min,
    "max": max,
    "clip": lambda v, lo, hi: min(max(v, lo), hi),
}
ARITHMETIC = {"+": operator.add, "-": operator.sub, "*": operator.mul, "/": operator.truediv}
COMPARE = {"<": float.__lt__, "<=": float.__le__, ">": float.__gt__, ">=": float.__ge__}


def _apply(kind: str, op: str, args: list[float], seen: list[float]) -> float:
    if kind == "neg":
        return -args[0]
    if kind == "bin":
        return ARITHMETIC[op](*args)
    if kind == "pow":
        return math.pow(*args)
    if kind == "call":
        return CALLS[op](*args)
    a, b, c, d = args
    if abs(a - b) <= 1e-9 * max(1.0, *seen):
        raise Reject  # a tie: rounding decides the branch
    return c if COMPARE[op](a, b) else d


def reference(tree: tuple, env: dict[str, float], seen: list[float]) -> float:
    """A tiny evaluator over the generated tree; `seen` collects magnitudes for the tolerance."""
    kind = tree[0]
    if kind == "num":
        result = tree[2]
    elif kind == "var":
        result = env[tree[1]]
    else:
        op = "" if kind == "neg" else tree[1]
        args = [reference(t, env, seen) for t in (tree[1:] if kind == "neg" else tree[2:])]
        try:
            result = _apply(kind, op, args, seen)
        except (ValueError, OverflowError, ZeroDivisionError):
            raise Reject from None
    if not math.isfinite(result) or abs(result) > 1e12:
        raise Reject
    seen.append(abs(result))
    return result


variables = st.one_of(st.integers(-3, 3).map(float), st.floats(-3, 3, allow_nan=False))


@settings(max_examples=150, deadline=None)
@given(tree=trees, x=variables, y=variables)
def test_random_arithmetic_matches_reference(tree: tuple, x: float, y: float) -> None:
    text, _ = render(tree)
    seen: list[float] = [1.0]
    try:
        expected = reference(tree, {"x": x, "y": y}, seen)
    except Reject:
        assume(False)
    got = value(text, x=x, y=y).item()
    assert got == pytest.approx(expected, rel=1e-9, abs=1e-9 * max(seen)), text
