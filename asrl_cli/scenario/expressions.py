"""Scenario math expressions -> casadi ``SX``, through a strict whitelist over Python's ``ast``.

Scenario files are data, so an expression must never be able to run code: the text is only
parsed (never compiled, evaluated or executed), every node is checked against a whitelist, and
the checked tree is translated node by node into casadi operations. Every error carries the
0-based character offset of the offending part, so a caller can report ``file:line:col``.
"""

from __future__ import annotations

import ast
import bisect
import difflib
import keyword
import math
import operator
import warnings
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import NoReturn

import casadi as ca

from asrl_cli.scenario.limits import MAX_EXPRESSION_CHARS

__all__ = [
    "CONSTANTS",
    "FUNCTIONS",
    "ExpressionError",
    "FunctionSpec",
    "Namespace",
    "WhereError",
    "build_where",
    "names_used",
    "parse",
    "to_casadi",
    "to_casadi_condition",
]

ExpressionText = str | int | float

CONSTANTS: dict[str, float] = {"pi": math.pi, "e": math.e, "inf": math.inf}

_IF_ELSE_ONLY = "only allowed as the condition of if_else(...)"


# ----------------------------------------------------------------------------- errors


class ExpressionError(Exception):
    """A problem in one expression, located so a caller can turn it into ``file:line:col``.

    ``offset`` is the 0-based character offset into the expression text where the problem
    starts; ``message`` is a sentence for people.
    """

    def __init__(self, message: str, offset: int = 0) -> None:
        super().__init__(message)
        self.message = message
        self.offset = offset


class WhereError(ExpressionError):
    """An error in one ``where`` entry; ``name`` says which, ``offset`` is into its text."""

    def __init__(self, message: str, offset: int = 0, name: str = "") -> None:
        super().__init__(message, offset)
        self.name = name


class _Misuse(Exception):
    """Wrong shapes for a function or operator; the caller knows the position and adds it."""


# ----------------------------------------------------------------------------- namespace


@dataclass(frozen=True)
class Namespace:
    """The names an expression may use: bare values, and agent states one dot deep (ego.p)."""

    values: Mapping[str, ca.SX]
    objects: Mapping[str, Mapping[str, ca.SX]] = field(default_factory=dict)

    def known_names(self) -> list[str]:
        """Every resolvable name, sorted, for the 'known: ...' part of error messages."""
        dotted = [f"{obj}.{state}" for obj, states in self.objects.items() for state in states]
        return sorted([*self.values, *dotted])


# ----------------------------------------------------------------------------- shapes


def _is_scalar(x: ca.SX) -> bool:
    return x.shape == (1, 1)


def _describe(x: ca.SX) -> str:
    """Shapes in words, as people read them in an error message."""
    rows, cols = x.shape
    if (rows, cols) == (1, 1):
        return "scalar"
    if cols == 1:
        return f"vector of {rows}"
    return f"{rows}x{cols} matrix"


def _join(words: Sequence[str]) -> str:
    if len(words) == 1:
        return words[0]
    return ", ".join(words[:-1]) + " and " + words[-1]


def _broadcast(args: Sequence[ca.SX], where: str) -> list[ca.SX]:
    """Give all arguments one shape (scalars are repeated) so elementwise ops are well defined."""
    shapes = {a.shape for a in args if not _is_scalar(a)}
    if len(shapes) > 1:
        raise _Misuse(f"shape mismatch in {where}: {_join([_describe(a) for a in args])}")
    if not shapes:
        return list(args)
    rows, cols = shapes.pop()
    return [ca.repmat(a, rows, cols) if _is_scalar(a) else a for a in args]


# ----------------------------------------------------------------------------- functions


@dataclass(frozen=True)
class FunctionSpec:
    """One function of the expression language; ``arity`` and ``doc`` also feed generated docs."""

    name: str
    arity: int
    signature: str
    doc: str
    apply: Callable[[list[ca.SX]], ca.SX] = field(repr=False, compare=False)
    takes_condition: bool = False  # first argument may use comparisons and and/or/not


def _function(
    signature: str, doc: str, apply: Callable[[list[ca.SX]], ca.SX], takes_condition: bool = False
) -> FunctionSpec:
    """Derive name and arity from the signature so the docs cannot disagree with the checks."""
    name, _, rest = signature.partition("(")
    params = [p for p in rest.rstrip(")").split(",") if p.strip()]
    return FunctionSpec(name, len(params), signature, doc, apply, takes_condition)


def _unary(fn: Callable[[ca.SX], ca.SX]) -> Callable[[list[ca.SX]], ca.SX]:
    return lambda args: fn(args[0])


def _elementwise(name: str, fn: Callable[..., ca.SX]) -> Callable[[list[ca.SX]], ca.SX]:
    return lambda args: fn(*_broadcast(args, f"{name}()"))


def _sqrt(args: list[ca.SX]) -> ca.SX:
    (x,) = args
    # The derivative of sqrt at 0 is infinite; times a zero inner derivative (a barrier like
    # sqrt(a * max(d - D_s, 0)) at d <= D_s) casadi makes it NaN. 0 keeps jacobians finite.
    return ca.if_else(x > 0, ca.sqrt(ca.fmax(x, 0)), 0)


def _norm(args: list[ca.SX]) -> ca.SX:
    (v,) = args
    if _is_scalar(v):
        return ca.fabs(v)
    # Not casadi's norm_2: its derivative at v = 0 is 0/0 = NaN, which poisons every jacobian
    # (MPC linearisations at rest, barrier rows at contact). This form has the 0 subgradient.
    squared = ca.sumsqr(v)
    return ca.if_else(squared > 0, ca.sqrt(squared), 0)


def _dot(args: list[ca.SX]) -> ca.SX:
    a, b = args
    if a.shape != b.shape:
        shapes = f"{_describe(a)} and {_describe(b)}"
        raise _Misuse(f"dot() needs two vectors of equal length, got {shapes}")
    return ca.dot(a, b)


def _clip(args: list[ca.SX]) -> ca.SX:
    x, lo, hi = _broadcast(args, "clip()")
    return ca.fmin(ca.fmax(x, lo), hi)


def _if_else(args: list[ca.SX]) -> ca.SX:
    cond, a, b = _broadcast(args, "if_else()")
    return ca.if_else(cond, a, b)


FUNCTIONS: dict[str, FunctionSpec] = {
    spec.name: spec
    for spec in (
        _function(
            "sqrt(x)", "Square root, elementwise; 0 for x <= 0, with derivative 0 there.", _sqrt
        ),
        _function("abs(x)", "Absolute value, elementwise.", _unary(ca.fabs)),
        _function("min(a, b)", "Smaller of a and b, elementwise.", _elementwise("min", ca.fmin)),
        _function("max(a, b)", "Larger of a and b, elementwise.", _elementwise("max", ca.fmax)),
        _function("exp(x)", "Exponential, elementwise.", _unary(ca.exp)),
        _function("log(x)", "Natural logarithm, elementwise.", _unary(ca.log)),
        _function("sin(x)", "Sine of an angle in radians, elementwise.", _unary(ca.sin)),
        _function("cos(x)", "Cosine of an angle in radians, elementwise.", _unary(ca.cos)),
        _function("tan(x)", "Tangent of an angle in radians, elementwise.", _unary(ca.tan)),
        _function(
            "atan2(y, x)",
            "Angle of the point (x, y) in (-pi, pi], elementwise.",
            _elementwise("atan2", ca.atan2),
        ),
        _function("tanh(x)", "Hyperbolic tangent, elementwise.", _unary(ca.tanh)),
        _function("sign(x)", "-1, 0 or 1 by the sign of x, elementwise.", _unary(ca.sign)),
        _function(
            "norm(v)",
            "Euclidean length of a vector (abs(x) for a scalar); its derivative at 0 is 0.",
            _norm,
        ),
        _function("dot(a, b)", "Inner product of two vectors of equal length.", _dot),
        _function("clip(x, lo, hi)", "x limited to the interval [lo, hi], elementwise.", _clip),
        _function(
            "if_else(c, a, b)",
            "a where condition c holds, else b; c may use < <= > >= == != and/or/not.",
            _if_else,
            takes_condition=True,
        ),
    )
}

_ARITHMETIC: dict[type[ast.operator], tuple[str, Callable[[ca.SX, ca.SX], ca.SX]]] = {
    ast.Add: ("+", operator.add),
    ast.Sub: ("-", operator.sub),
    ast.Mult: ("*", operator.mul),
    ast.Div: ("/", operator.truediv),
    ast.Pow: ("**", ca.power),
}

_UNSUPPORTED_OPERATORS: dict[type[ast.operator], str] = {
    ast.Mod: "%",
    ast.FloorDiv: "//",
    ast.MatMult: "@",
    ast.BitAnd: "&",
    ast.BitOr: "|",
    ast.BitXor: "^",
    ast.LShift: "<<",
    ast.RShift: ">>",
}

_COMPARISONS: dict[type[ast.cmpop], tuple[str, Callable[[ca.SX, ca.SX], ca.SX]]] = {
    ast.Lt: ("<", ca.lt),
    ast.LtE: ("<=", ca.le),
    ast.Gt: (">", ca.gt),
    ast.GtE: (">=", ca.ge),
    ast.Eq: ("==", ca.eq),
    ast.NotEq: ("!=", ca.ne),
}

_REFUSED: dict[str, str] = {
    "Lambda": "lambda expressions are not allowed",
    "ListComp": "comprehensions are not allowed",
    "SetComp": "comprehensions are not allowed",
    "DictComp": "comprehensions are not allowed",
    "GeneratorExp": "comprehensions are not allowed",
    "IfExp": "'a if c else b' is not allowed; use if_else(c, a, b)",
    "Dict": "dicts are not allowed",
    "Set": "sets are not allowed",
    "Tuple": "tuples are not allowed; write a vector as [a, b]",
    "JoinedStr": "strings are not allowed",
    "NamedExpr": "assignments (:=) are not allowed",
    "Starred": "unpacking with '*' is not allowed",
    "Slice": "slices are not allowed; index with an integer like v[0]",
    "Await": "'await' is not allowed",
    "Yield": "'yield' is not allowed",
    "YieldFrom": "'yield' is not allowed",
}


# ----------------------------------------------------------------------------- source text


class _Source:
    """The text as written and as handed to ``ast``, with the offset map between the two.

    Three rewrites make Python parse what people write: line breaks become spaces (a YAML block
    may wrap a long expression; same length, so offsets stay exact), leading blanks are dropped
    (Python would call them an indent), and each '^' becomes '**'. Reading '^' as BitXor instead
    would give it the wrong precedence: 'a + b^2' would mean '(a + b)^2' and '-x^2' '(-x)^2'.
    """

    def __init__(self, text: str) -> None:
        self.text = text
        flat = text.replace("\r", " ").replace("\n", " ")
        body = flat.lstrip()
        self._lead = len(flat) - len(body)
        self._carets: list[int] = []  # where in `parsed` a '^' became '**'
        pieces = body.split("^")
        chunks, length = [pieces[0]], len(pieces[0])
        for piece in pieces[1:]:
            self._carets.append(length)
            chunks.append("**" + piece)
            length += 2 + len(piece)
        self.parsed = "".join(chunks)  # a single line
        self._encoded = self.parsed.encode()

    def original(self, pos: int) -> int:
        """Map a character offset in ``parsed`` back to the text as written."""
        pos -= bisect.bisect_left(self._carets, pos)
        return min(max(pos + self._lead, 0), len(self.text))

    def _char(self, col: int) -> int:
        """AST columns count UTF-8 bytes; people count characters."""
        return len(self._encoded[:col].decode("utf-8", "ignore"))

    def start(self, node: ast.AST) -> int:
        return self.original(self._char(node.col_offset))

    def operator_pos(self, left: ast.AST, right: ast.AST) -> int:
        """The operator sits between its operands, after any closing and opening parentheses."""
        begin, end = self._char(left.end_col_offset), self._char(right.col_offset)
        for i in range(begin, end):
            if not self.parsed[i].isspace() and self.parsed[i] not in "()":
                return self.original(i)
        return self.original(begin)

    def operator_symbol(self, pos: int, default: str) -> str:
        """Name '^' in messages when the author wrote '^' rather than '**'."""
        return "^" if self.text[pos : pos + 1] == "^" else default

    def syntax_error_pos(self, err: SyntaxError) -> int:
        if err.lineno != 1 or not err.offset:
            return len(self.text.rstrip())
        return self.original(err.offset - 1)


# ----------------------------------------------------------------------------- checking


def _dunder(name: str) -> bool:
    return name.startswith("__")


def _int_literal(node: ast.AST) -> int | None:
    """The value of an index like 2 or -1, or None if the index is anything else."""
    negative = isinstance(node, ast.UnaryOp) and isinstance(node.op, ast.USub)
    inner = node.operand if negative else node
    if isinstance(inner, ast.Constant) and type(inner.value) is int:
        return -inner.value if negative else inner.value
    return None


def _listing(names: Sequence[str], limit: int = 30) -> str:
    shown = ", ".join(names[:limit]) or "none"
    return shown + (f", ... ({len(names) - limit} more)" if len(names) > limit else "")


def _unknown(kind: str, name: str, known: Sequence[str], extra: Sequence[str] = ()) -> str:
    """'unknown name ...' with what exists, and a suggestion when one is close."""
    message = f"unknown {kind} '{name}' (known: {_listing(known)}"
    message += f"; constants: {', '.join(extra)})" if extra else ")"
    close = difflib.get_close_matches(name, [*known, *extra], n=1, cutoff=0.5)
    return message + (f"; did you mean '{close[0]}'?" if close else "")


class _Checker:
    """Refuses everything outside the whitelist, naming what was found and where."""

    def __init__(self, src: _Source) -> None:
        self._src = src

    def fail(self, node: ast.AST, message: str) -> NoReturn:
        raise ExpressionError(message, self._src.start(node))

    def check(self, node: ast.AST, condition: bool = False) -> None:
        """``condition`` is true only directly inside the condition of if_else(...)."""
        kind = type(node).__name__
        method = getattr(self, f"_check_{kind}", None)
        if method is None:
            self.fail(node, _REFUSED.get(kind, f"{kind} syntax is not allowed in expressions"))
        method(node, condition)

    def _check_Constant(self, node: ast.Constant, condition: bool) -> None:
        value = node.value
        if type(value) in (int, float):
            return
        if isinstance(value, str | bytes):
            self.fail(node, "strings are not allowed")
        if isinstance(value, bool):
            self.fail(node, "True/False are not allowed; write a comparison inside if_else(...)")
        self.fail(node, f"{value!r} is not allowed; only real numbers are")

    def _check_Name(self, node: ast.Name, condition: bool) -> None:
        if _dunder(node.id):
            self.fail(node, f"names starting with '__' are not allowed: '{node.id}'")

    def _check_Attribute(self, node: ast.Attribute, condition: bool) -> None:
        base = node.value
        if not isinstance(base, ast.Name):
            self.fail(node, "attribute access is limited to agent states like ego.p, one dot deep")
        if _dunder(base.id) or _dunder(node.attr):
            message = f"attribute access is limited to agent states like ego.p, not '{node.attr}'"
            self.fail(node, message)

    def _check_BinOp(self, node: ast.BinOp, condition: bool) -> None:
        if type(node.op) not in _ARITHMETIC:
            symbol = _UNSUPPORTED_OPERATORS.get(type(node.op), type(node.op).__name__)
            pos = self._src.operator_pos(node.left, node.right)
            raise ExpressionError(f"operator '{symbol}' is not supported", pos)
        self.check(node.left)
        self.check(node.right)

    def _check_UnaryOp(self, node: ast.UnaryOp, condition: bool) -> None:
        if isinstance(node.op, ast.Not):
            if not condition:
                self.fail(node, f"'not' is {_IF_ELSE_ONLY}")
            self.check(node.operand, condition=True)
            return
        if isinstance(node.op, ast.Invert):
            self.fail(node, "operator '~' is not supported")
        self.check(node.operand)

    def _check_Compare(self, node: ast.Compare, condition: bool) -> None:
        if not condition:
            self.fail(node, f"comparison {_IF_ELSE_ONLY}")
        if any(type(op) not in _COMPARISONS for op in node.ops):
            self.fail(node, "'is' and 'in' are not allowed; compare with < <= > >= == !=")
        for operand in (node.left, *node.comparators):
            self.check(operand)

    def _check_BoolOp(self, node: ast.BoolOp, condition: bool) -> None:
        if not condition:
            word = "and" if isinstance(node.op, ast.And) else "or"
            self.fail(node, f"'{word}' is {_IF_ELSE_ONLY}")
        for value in node.values:
            self.check(value, condition=True)

    def _check_Call(self, node: ast.Call, condition: bool) -> None:
        func = node.func
        if isinstance(func, ast.Lambda):
            self.check(func)
        if not isinstance(func, ast.Name):
            self.fail(func, "only the built-in functions can be called, by name, like sqrt(x)")
        if node.keywords:
            self.fail(node.keywords[0], "keyword arguments are not allowed")
        spec = FUNCTIONS.get(func.id)
        if spec is None:
            self.fail(func, _unknown("function", func.id, sorted(FUNCTIONS)))
        if len(node.args) != spec.arity and not any(isinstance(a, ast.Starred) for a in node.args):
            wanted = f"{spec.arity} argument" + ("" if spec.arity == 1 else "s")
            self.fail(node, f"{spec.name}() takes {wanted}, got {len(node.args)}")
        for i, arg in enumerate(node.args):
            self.check(arg, condition=spec.takes_condition and i == 0)

    def _check_List(self, node: ast.List, condition: bool) -> None:
        if not node.elts:
            self.fail(node, "empty vectors [] are not allowed")
        for element in node.elts:
            self.check(element)

    def _check_Subscript(self, node: ast.Subscript, condition: bool) -> None:
        self.check(node.value)
        index = node.slice
        if isinstance(index, ast.Slice):
            self.fail(index, _REFUSED["Slice"])
        if isinstance(index, ast.Tuple):
            self.fail(index, "only one index is allowed, like v[0]")
        if _int_literal(index) is None:
            self.fail(index, "an index must be an integer literal like v[0] or v[-1]")


def _syntax_tree(src: _Source) -> ast.Expression:
    """Python's parser, with its errors and odd limits turned into ExpressionError."""
    if len(src.text) > MAX_EXPRESSION_CHARS:
        raise ExpressionError(
            f"expression has {len(src.text):,} characters, more than {MAX_EXPRESSION_CHARS:,}; "
            "name parts of it in `where:`",
            MAX_EXPRESSION_CHARS,
        )
    if "\x00" in src.text:
        raise ExpressionError("null characters are not allowed", src.text.index("\x00"))
    if not src.parsed.strip():
        raise ExpressionError("empty expression", 0)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # e.g. SyntaxWarning for "'a'()"; we refuse it anyway
            # The newline gives errors at the end of the input a real column.
            return ast.parse(src.parsed + "\n", mode="eval")
    except SyntaxError as err:
        raise ExpressionError(f"syntax error: {err.msg}", src.syntax_error_pos(err)) from None
    except (RecursionError, MemoryError):
        raise ExpressionError("expression is too deeply nested", 0) from None


def _checked_tree(src: _Source, condition: bool) -> ast.Expression:
    tree = _syntax_tree(src)
    try:
        _Checker(src).check(tree.body, condition)
    except RecursionError:
        raise ExpressionError("expression is too deeply nested", 0) from None
    return tree


def _is_number(value: object) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool)


def _text(value: object) -> str:
    if not isinstance(value, str):
        kind = "a boolean" if isinstance(value, bool) else type(value).__name__
        raise ExpressionError(f"expected an expression (text or a number), got {kind}", 0)
    return value


def _number(value: int | float) -> float:
    """A YAML number as a float: `.inf` is infinity (as the constant inf), `.nan` is refused."""
    try:
        number = float(value)
    except OverflowError:
        raise ExpressionError("number is too large", 0) from None
    if math.isnan(number):
        raise ExpressionError("nan is not a number an expression can use", 0)
    return number


def parse(text: ExpressionText, *, condition: bool = False) -> ast.Expression:
    """Check syntax and the whitelist only (no names, no shapes); raises ExpressionError.

    With ``condition=True`` the whole expression may be a condition (comparisons, and/or/not).
    """
    if _is_number(text):
        return ast.fix_missing_locations(ast.Expression(body=ast.Constant(_number(text))))
    return _checked_tree(_Source(_text(text)), condition)


def _collect_names(node: ast.AST, found: set[str]) -> None:
    if isinstance(node, ast.Name):
        found.add(node.id)
        return
    if isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name):
        found.add(f"{node.value.id}.{node.attr}")
        return
    children = node.args if isinstance(node, ast.Call) else ast.iter_child_nodes(node)
    for child in children:
        _collect_names(child, found)


def names_used(text: ExpressionText, *, condition: bool = False) -> set[str]:
    """Bare and dotted ("ego.p") names the expression references, constants like pi included.

    Function names are not included; they are not looked up in a namespace.
    """
    found: set[str] = set()
    _collect_names(parse(text, condition=condition).body, found)
    return found


# ----------------------------------------------------------------------------- building


def _as_sx(raw: object) -> ca.SX | None:
    try:
        return raw if isinstance(raw, ca.SX) else ca.SX(raw)
    except Exception:  # casadi raises NotImplementedError or TypeError for unusable types
        return None


class _Builder:
    """Translates a checked tree into casadi, resolving names and checking shapes on the way."""

    def __init__(self, src: _Source, ns: Namespace) -> None:
        self._src = src
        self._ns = ns
        self._constants: dict[int, bool] = {}  # id(node) -> its value was a finite constant

    def fail(self, node: ast.AST, message: str) -> NoReturn:
        raise ExpressionError(message, self._src.start(node))

    def value(self, node: ast.AST) -> ca.SX:
        result = getattr(self, f"_value_{type(node).__name__}")(node)
        if result.is_constant():
            values = [float(v) for v in ca.DM(result).full().ravel()]
            finite = all(math.isfinite(v) for v in values)
            if not finite and isinstance(node, ast.BinOp | ast.Call | ast.UnaryOp):
                self._refuse_overflow(node, values)
            self._constants[id(node)] = finite
        return result

    def _refuse_overflow(self, node: ast.AST, values: list[float]) -> None:
        """1/0, x/0, log(0) or 10^400 is a mistake (casadi folds constants, so it would reach
        the simulator as inf or nan); `-inf` or `2 * inf` of the constant inf is meant, and a
        NaN is never."""
        operands = [c for c in ast.iter_child_nodes(node) if isinstance(c, ast.expr)]
        if isinstance(node, ast.Call):
            operands = list(node.args)
        of_infinity = any(self._constants.get(id(c)) is False for c in operands)
        if not of_infinity or any(math.isnan(v) for v in values):
            text = ast.get_source_segment(self._src.parsed, node) or "this"
            word = "nan" if any(math.isnan(v) for v in values) else "infinite"
            self.fail(node, f"{text} is {word} (a constant that is not a finite number)")

    def condition(self, node: ast.AST) -> ca.SX:
        """A condition is 1 where true and 0 where false, elementwise."""
        if isinstance(node, ast.Compare):
            return self._comparison(node)
        if isinstance(node, ast.BoolOp):
            logic = ca.logic_and if isinstance(node.op, ast.And) else ca.logic_or
            parts = [self.condition(v) for v in node.values]
            result = parts[0]
            for part in parts[1:]:
                result = self._elementwise(logic, [result, part], "a logical operator", node)
            return result
        if isinstance(node, ast.UnaryOp) and isinstance(node.op, ast.Not):
            return ca.logic_not(self.condition(node.operand))
        return self.value(node)

    def _elementwise(
        self, fn: Callable[..., ca.SX], args: list[ca.SX], where: str, at: ast.AST | int
    ) -> ca.SX:
        try:
            return fn(*_broadcast(args, where))
        except _Misuse as err:
            pos = at if isinstance(at, int) else self._src.start(at)
            raise ExpressionError(str(err), pos) from None

    def _comparison(self, node: ast.Compare) -> ca.SX:
        """A chain like 0 < x <= 1 means (0 < x) and (x <= 1), as in Python."""
        operands = [node.left, *node.comparators]
        values = [self.value(operand) for operand in operands]
        terms = []
        for i, op in enumerate(node.ops):
            symbol, fn = _COMPARISONS[type(op)]
            pos = self._src.operator_pos(operands[i], operands[i + 1])
            terms.append(self._elementwise(fn, values[i : i + 2], f"'{symbol}'", pos))
        result = terms[0]
        for term in terms[1:]:
            result = self._elementwise(ca.logic_and, [result, term], "a comparison chain", node)
        return result

    def _value_Constant(self, node: ast.Constant) -> ca.SX:
        # A literal that overflows (1e999, 10**400 as an int) is a typo, not infinity.
        try:
            number = float(node.value)
        except OverflowError:
            number = math.inf
        if not math.isfinite(number):
            text = ast.get_source_segment(self._src.parsed, node) or str(node.value)
            message = f"{text} is not a finite number (write inf for infinity)"
            raise ExpressionError(message, self._src.start(node))
        return ca.SX(number)

    def _resolved(self, label: str, raw: object, node: ast.AST) -> ca.SX:
        """Namespace entries may be numbers or DM too; matrices are refused where they are used."""
        value = _as_sx(raw)
        if value is None:
            self.fail(node, f"'{label}' has a value of type {type(raw).__name__}, not a number")
        if value.shape[1] != 1:
            shape = _describe(value)
            self.fail(node, f"'{label}' is a {shape}; only scalars and column vectors work")
        return value

    def _value_Name(self, node: ast.Name) -> ca.SX:
        name = node.id
        if name in self._ns.values:
            return self._resolved(name, self._ns.values[name], node)
        if name in CONSTANTS:
            return ca.SX(CONSTANTS[name])
        if name in self._ns.objects:
            states = ", ".join(f"{name}.{s}" for s in self._ns.objects[name]) or "none"
            self.fail(node, f"'{name}' is an agent; use one of its states ({states})")
        if name in FUNCTIONS:
            self.fail(node, f"'{name}' is a function; call it like {FUNCTIONS[name].signature}")
        self.fail(node, _unknown("name", name, self._ns.known_names(), list(CONSTANTS)))

    def _value_Attribute(self, node: ast.Attribute) -> ca.SX:
        assert isinstance(node.value, ast.Name)  # guaranteed by _Checker
        label = f"{node.value.id}.{node.attr}"
        states = self._ns.objects.get(node.value.id, {})
        if node.attr in states:
            return self._resolved(label, states[node.attr], node)
        self.fail(node, _unknown("name", label, self._ns.known_names()))

    def _value_BinOp(self, node: ast.BinOp) -> ca.SX:
        left, right = self.value(node.left), self.value(node.right)
        symbol, fn = _ARITHMETIC[type(node.op)]
        pos = self._src.operator_pos(node.left, node.right)
        where = f"'{self._src.operator_symbol(pos, symbol)}'"
        return self._elementwise(fn, [left, right], where, pos)

    def _value_UnaryOp(self, node: ast.UnaryOp) -> ca.SX:
        operand = self.value(node.operand)
        return -operand if isinstance(node.op, ast.USub) else operand

    def _value_Call(self, node: ast.Call) -> ca.SX:
        assert isinstance(node.func, ast.Name)  # guaranteed by _Checker
        spec = FUNCTIONS[node.func.id]
        args = [
            self.condition(arg) if spec.takes_condition and i == 0 else self.value(arg)
            for i, arg in enumerate(node.args)
        ]
        try:
            return spec.apply(args)
        except _Misuse as err:
            raise ExpressionError(str(err), self._src.start(node)) from None

    def _value_List(self, node: ast.List) -> ca.SX:
        elements = [self.value(e) for e in node.elts]
        for element, element_node in zip(elements, node.elts, strict=True):
            if not _is_scalar(element):
                shape = _describe(element)
                self.fail(element_node, f"vector elements must be scalars, got {shape}")
        return ca.vertcat(*elements)

    def _value_Subscript(self, node: ast.Subscript) -> ca.SX:
        vector = self.value(node.value)
        index = _int_literal(node.slice)
        assert index is not None  # guaranteed by _Checker
        # A scalar (e.g. a state of size 1) is a vector of one: theta[0] is theta.
        n = vector.shape[0]
        if not -n <= index < n:
            shape = "scalar" if _is_scalar(vector) else _describe(vector)
            self.fail(node.slice, f"index {index} is out of range for a {shape} ({-n}..{n - 1})")
        return vector[index % n]


def _build(text: ExpressionText, ns: Namespace, condition: bool) -> ca.SX:
    if _is_number(text):
        return ca.SX(_number(text))
    src = _Source(_text(text))
    tree = _checked_tree(src, condition)
    builder = _Builder(src, ns)
    try:
        return builder.condition(tree.body) if condition else builder.value(tree.body)
    except RecursionError:
        raise ExpressionError("expression is too deeply nested", 0) from None


def to_casadi(text: ExpressionText, ns: Namespace) -> ca.SX:
    """Build the casadi expression for ``text``; a YAML number may be passed as int or float."""
    return _build(text, ns, condition=False)


def to_casadi_condition(text: ExpressionText, ns: Namespace) -> ca.SX:
    """Like to_casadi, but the whole text may be a condition (e.g. active_if: "D_s > 0")."""
    return _build(text, ns, condition=True)


def _where_name_problem(name: object, ns: Namespace) -> str | None:
    """Sub-expression names must be plain and new, so no expression silently means two things."""
    if not isinstance(name, str) or not name.isidentifier() or keyword.iskeyword(name):
        return f"'{name}' is not a valid name (letters, digits and '_', not starting with a digit)"
    if _dunder(name):
        return f"names starting with '__' are not allowed: '{name}'"
    if name in ns.values:
        return f"'{name}' is already defined"
    if name in ns.objects:
        return f"'{name}' is the name of an agent"
    if name in CONSTANTS or name in FUNCTIONS:
        kind = "constant" if name in CONSTANTS else "function"
        return f"'{name}' is the name of a built-in {kind}"
    return None


def build_where(where: Mapping[str, ExpressionText], ns: Namespace) -> Namespace:
    """Evaluate named sub-expressions in order, each seeing the previous ones; return the result.

    Errors are WhereError with ``name`` set and the offset relative to that sub-expression's text.
    """
    values = dict(ns.values)
    for name, text in where.items():
        problem = _where_name_problem(name, Namespace(values, ns.objects))
        if problem is not None:
            raise WhereError(f"in where.{name}: {problem}", 0, str(name))
        try:
            values[name] = to_casadi(text, Namespace(values, ns.objects))
        except ExpressionError as err:
            raise WhereError(f"in where.{name}: {err.message}", err.offset, name) from None
    return Namespace(values, ns.objects)
