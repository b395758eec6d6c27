"""GenICam formula expressions (SwissKnife, IntSwissKnife, Converter, IntConverter).

GenApi formulas are C-like expressions over named variables: arithmetic ``+ - * / % **``,
bit operations ``& | ^ ~ << >>``, comparisons ``= <> < > <= >=``, logic ``&& || !``, the
conditional ``?:``, the functions SGN, NEG, ABS, SQRT, TRUNC, FLOOR, CEIL, ROUND, SIN, COS,
TAN, ASIN, ACOS, ATAN, EXP, LN, LG and the constants PI and E. Integer formulas
(``IntSwissKnife``, ``IntConverter``) evaluate in 64-bit integers with C division; the others
in double precision. ``Formula.parse`` compiles once; ``evaluate`` runs with a variable map.
"""

from __future__ import annotations

import math
import re
from collections.abc import Callable, Mapping
from dataclasses import dataclass

__all__ = ["FormulaError", "Formula"]

Number = int | float
_Eval = Callable[[Mapping[str, Number]], Number]


class FormulaError(ValueError):
    """A GenICam formula does not parse or cannot be evaluated."""


_TOKEN = re.compile(
    r"\s*(?:"
    r"(?P<num>0[xX][0-9a-fA-F]+|(?:\d+\.\d*|\.\d+|\d+)(?:[eE][+-]?\d+)?)"
    r"|(?P<name>[A-Za-z_][A-Za-z0-9_.]*)"
    r"|(?P<op>\*\*|<<|>>|<=|>=|<>|&&|\|\||[-+*/%&|^~!=<>?:(),])"
    r")"
)

# binary operators: precedence (higher binds tighter) and right-associativity
_BINARY: dict[str, tuple[int, bool]] = {
    "||": (1, False),
    "&&": (2, False),
    "|": (3, False),
    "^": (4, False),
    "&": (5, False),
    "=": (6, False),
    "<>": (6, False),
    "<": (7, False),
    ">": (7, False),
    "<=": (7, False),
    ">=": (7, False),
    "<<": (8, False),
    ">>": (8, False),
    "+": (9, False),
    "-": (9, False),
    "*": (10, False),
    "/": (10, False),
    "%": (10, False),
    "**": (11, True),
}

_FUNCTIONS: dict[str, Callable[..., float]] = {
    "SGN": lambda x: float((x > 0) - (x < 0)),
    "NEG": lambda x: -x,
    "ABS": abs,
    "SQRT": math.sqrt,
    "TRUNC": lambda x: float(math.trunc(x)),
    "FLOOR": lambda x: float(math.floor(x)),
    "CEIL": lambda x: float(math.ceil(x)),
    "ROUND": lambda x, n=0: float(round(x, int(n))),
    "SIN": math.sin,
    "COS": math.cos,
    "TAN": math.tan,
    "ASIN": math.asin,
    "ACOS": math.acos,
    "ATAN": math.atan,
    "EXP": math.exp,
    "LN": math.log,
    "LG": math.log10,
}
_CONSTANTS = {"PI": math.pi, "E": math.e}
_INT64_MASK = (1 << 64) - 1


def _wrap64(v: int) -> int:
    v &= _INT64_MASK
    return v - (1 << 64) if v >> 63 else v


def _cdiv(a: int, b: int) -> int:
    q = abs(a) // abs(b)
    return q if (a >= 0) == (b >= 0) else -q


def _cmod(a: int, b: int) -> int:
    return a - b * _cdiv(a, b)


class _Parser:
    def __init__(self, text: str, integer: bool, declared: frozenset[str]) -> None:
        self.text = text
        self.integer = integer
        self.declared = declared
        self.tokens: list[tuple[str, str]] = []
        self.names: set[str] = set()
        pos = 0
        text_len = len(text)
        while pos < text_len:
            if text[pos:].strip() == "":
                break
            m = _TOKEN.match(text, pos)
            if m is None or m.end() == pos:
                raise FormulaError(f"unexpected character {text[pos:].strip()[:1]!r} in {text!r}")
            kind = m.lastgroup
            assert kind is not None
            self.tokens.append((kind, m.group(kind)))
            pos = m.end()
        self.i = 0

    def peek(self) -> tuple[str, str] | None:
        return self.tokens[self.i] if self.i < len(self.tokens) else None

    def take(self, value: str | None = None) -> tuple[str, str]:
        tok = self.peek()
        if tok is None:
            raise FormulaError(f"unexpected end of formula {self.text!r}")
        if value is not None and tok[1] != value:
            raise FormulaError(f"expected {value!r}, found {tok[1]!r} in {self.text!r}")
        self.i += 1
        return tok

    # conditional ::= binary ('?' conditional ':' conditional)?
    def conditional(self) -> _Eval:
        cond = self.binary(1)
        tok = self.peek()
        if tok is not None and tok[1] == "?":
            self.take("?")
            yes = self.conditional()
            self.take(":")
            no = self.conditional()
            return lambda env: yes(env) if cond(env) else no(env)
        return cond

    def binary(self, min_prec: int) -> _Eval:
        left = self.unary()
        while True:
            tok = self.peek()
            if tok is None or tok[0] != "op" or tok[1] not in _BINARY:
                return left
            prec, right_assoc = _BINARY[tok[1]]
            if prec < min_prec:
                return left
            self.take()
            right = self.binary(prec if right_assoc else prec + 1)
            left = self._combine(tok[1], left, right)

    def _combine(self, op: str, a: _Eval, b: _Eval) -> _Eval:
        integer = self.integer
        if op in ("&", "|", "^", "<<", ">>"):
            bitops: dict[str, Callable[[int, int], int]] = {
                "&": lambda x, y: x & y,
                "|": lambda x, y: x | y,
                "^": lambda x, y: x ^ y,
                "<<": lambda x, y: x << y,
                ">>": lambda x, y: x >> y,
            }
            fn = bitops[op]
            return lambda env: _wrap64(fn(int(a(env)), int(b(env))))
        if op == "&&":
            return lambda env: int(bool(a(env)) and bool(b(env)))
        if op == "||":
            return lambda env: int(bool(a(env)) or bool(b(env)))
        if op in ("=", "<>", "<", ">", "<=", ">="):
            cmp: dict[str, Callable[[Number, Number], bool]] = {
                "=": lambda x, y: x == y,
                "<>": lambda x, y: x != y,
                "<": lambda x, y: x < y,
                ">": lambda x, y: x > y,
                "<=": lambda x, y: x <= y,
                ">=": lambda x, y: x >= y,
            }
            c = cmp[op]
            return lambda env: int(c(a(env), b(env)))
        if op == "/":
            if integer:
                return lambda env: _div_int(a(env), b(env))
            return lambda env: _div_float(a(env), b(env))
        if op == "%":
            return lambda env: _mod(a(env), b(env), integer)
        arith: dict[str, Callable[[Number, Number], Number]] = {
            "+": lambda x, y: x + y,
            "-": lambda x, y: x - y,
            "*": lambda x, y: x * y,
            "**": lambda x, y: x**y,
        }
        f = arith[op]
        if integer:
            return lambda env: _wrap64(int(f(a(env), b(env))))
        return lambda env: float(f(a(env), b(env)))

    def unary(self) -> _Eval:
        tok = self.peek()
        if tok is not None and tok[0] == "op" and tok[1] in ("-", "+", "~", "!"):
            self.take()
            inner = self.unary()
            if tok[1] == "-":
                return lambda env: -inner(env)
            if tok[1] == "+":
                return inner
            if tok[1] == "~":
                return lambda env: _wrap64(~int(inner(env)))
            return lambda env: int(not inner(env))
        return self.primary()

    def primary(self) -> _Eval:
        kind, value = self.take()
        if kind == "num":
            num: Number = int(value, 16) if value[:2].lower() == "0x" else _parse_dec(value)
            if self.integer:
                num = int(num)
            return lambda env: num
        if kind == "name":
            key = value.upper()
            nxt = self.peek()
            if nxt is not None and nxt[1] == "(":
                fn = _FUNCTIONS.get(key)
                if fn is None:
                    raise FormulaError(f"unknown function {value!r} in {self.text!r}")
                self.take("(")
                args = [self.conditional()]
                while self.peek() is not None and self.peek() == ("op", ","):
                    self.take(",")
                    args.append(self.conditional())
                self.take(")")
                integer = self.integer

                def call(env: Mapping[str, Number]) -> Number:
                    try:
                        r = fn(*(x(env) for x in args))
                    except (ValueError, TypeError, OverflowError) as exc:
                        raise FormulaError(f"{value}() failed in {self.text!r}: {exc}") from exc
                    return int(r) if integer else r

                return call
            if key in _CONSTANTS and value not in self.declared:
                const = _CONSTANTS[key]
                return lambda env: const
            self.names.add(value)
            text = self.text
            return lambda env: _lookup(env, value, text)
        if value == "(":
            inner = self.conditional()
            self.take(")")
            return inner
        raise FormulaError(f"unexpected {value!r} in {self.text!r}")


def _parse_dec(text: str) -> Number:
    return float(text) if any(c in text for c in ".eE") else int(text)


def _lookup(env: Mapping[str, Number], name: str, text: str) -> Number:
    try:
        return env[name]
    except KeyError:
        raise FormulaError(f"formula {text!r} uses {name!r}, which has no value") from None


def _div_int(x: Number, y: Number) -> int:
    if int(y) == 0:
        raise FormulaError("integer division by zero in a GenICam formula")
    return _wrap64(_cdiv(int(x), int(y)))


def _div_float(x: Number, y: Number) -> float:
    if y == 0:
        raise FormulaError("division by zero in a GenICam formula")
    return float(x) / float(y)


def _mod(x: Number, y: Number, integer: bool) -> Number:
    if y == 0:
        raise FormulaError("modulo by zero in a GenICam formula")
    if integer or (isinstance(x, int) and isinstance(y, int)):
        return _cmod(int(x), int(y))
    return math.fmod(x, y)


@dataclass(frozen=True, slots=True)
class Formula:
    """A compiled formula; ``variables`` are the names it reads."""

    text: str
    integer: bool
    variables: frozenset[str]
    _fn: _Eval

    @classmethod
    def parse(
        cls, text: str, *, integer: bool = False, declared: frozenset[str] = frozenset()
    ) -> Formula:
        """Compile ``text``; names in ``declared`` are variables even if they spell PI or E."""
        p = _Parser(text, integer, declared)
        if not p.tokens:
            raise FormulaError("empty GenICam formula")
        fn = p.conditional()
        rest = p.peek()
        if rest is not None:
            raise FormulaError(f"unexpected {rest[1]!r} after the end of {text!r}")
        return cls(text, integer, frozenset(p.names), fn)

    def evaluate(self, variables: Mapping[str, Number]) -> Number:
        value = self._fn(variables)
        return _wrap64(int(value)) if self.integer else float(value)
