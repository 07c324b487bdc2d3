"""The text form of formulas: the tokenizer and parser (:func:`parse`, the grammar in the
package's docstring) and the formatter (:func:`format_formula`), its inverse."""

from __future__ import annotations

import math
import re
from functools import singledispatch
from typing import NamedTuple

from ..errors import StlSyntaxError

from .syntax import (Always, And, Eventually, EventuallyAlways, Formula, LinearPredicate,
                     NormPredicate, Not, TrueFormula)

# --------------------------------------------------------------------------------------
# Text form
# --------------------------------------------------------------------------------------

# ASCII only: str.isdigit and \d accept other scripts' digits, which float() would then
# read silently.
_NUMBER = re.compile(r"(?:[0-9]+\.?[0-9]*|\.[0-9]+)(?:[eE][+-]?[0-9]+)?")
_IDENTIFIER = re.compile(r"[A-Za-z_][A-Za-z0-9_]*")
_AGENT_REF = re.compile(r"([px])([0-9]*)")
_KEYWORDS = ("G", "F", "true", "and")
_COMPARISONS = ("<=", ">=", "<", ">")
_SYMBOLS = {
    "(": "(", ")": ")", "[": "[", "]": "]", ",": ",", "|": "|", "^": "^", "*": "*",
    "+": "+", "-": "-", "!": "!", "¬": "!", "&": "&", "∧": "&", "<": "<", ">": ">",
    "≤": "<=", "≥": ">=",
}
# Python's int() refuses digit strings past 4300 characters; no agent id needs 19 digits.
_MAX_INDEX_DIGITS = 18
# Each level costs a few stack frames; this keeps any input far from RecursionError.
_MAX_NESTING = 50


class _Token(NamedTuple):
    kind: str  # "num", "ident", "end", or the symbol itself ("(", "<=", "&", ...)
    text: str
    start: int  # 0-based index into the text
    value: float = 0.0


def _describe(token: _Token) -> str:
    return "end of input" if token.kind == "end" else repr(token.text)


class _Linear(NamedTuple):
    coefficients: dict
    const: float


class _Norm(NamedTuple):
    agents: tuple
    offset: tuple


class _Parser:
    """Recursive descent over a token list; every failure is a StlSyntaxError."""

    def __init__(self, text: str, field: str | None):
        self.text = text
        self.field = field
        self.depth = 0
        self.pos = 0
        self.tokens = self._tokenize()

    # -- plumbing ---------------------------------------------------------------------

    def error(self, message: str, column: int) -> StlSyntaxError:
        return StlSyntaxError(message, self.text, column, self.field)

    def _tokenize(self) -> list[_Token]:
        text, n, i = self.text, len(self.text), 0
        tokens = []
        while i < n:
            ch = text[i]
            if ch.isspace():
                i += 1
                continue
            if ch in "0123456789" or (ch == "." and i + 1 < n and text[i + 1] in "0123456789"):
                match = _NUMBER.match(text, i)
                assert match is not None  # a digit, or '.' and a digit, starts a number
                j = match.end()
                if j < n and (text[j].isalnum() or text[j] in "._"):
                    if text[j] in "eE":
                        hint = ", the exponent needs digits"
                    elif text[j].isalpha():
                        hint = ", use '*' for a product"
                    else:
                        hint = ""
                    raise self.error(
                        f"malformed number {text[i:j]!r}: unexpected {text[j]!r}{hint}", j + 1
                    )
                value = float(match.group())
                if not math.isfinite(value):
                    raise self.error(f"number {match.group()!r} is out of range", i + 1)
                tokens.append(_Token("num", match.group(), i, value))
                i = j
                continue
            if ch.isascii() and (ch.isalpha() or ch == "_"):
                found = _IDENTIFIER.match(text, i)
                assert found is not None  # a letter or '_' starts an identifier
                word = found.group()
                tokens.append(_Token("&" if word == "and" else "ident", word, i))
                i += len(word)
                continue
            two = text[i:i + 2]
            if two in ("<=", ">="):
                tokens.append(_Token(two, two, i))
                i += 2
                continue
            if ch in _SYMBOLS:
                tokens.append(_Token(_SYMBOLS[ch], ch, i))
                i += 1
                continue
            hint = "; comparisons are <=, >=, < and >" if ch == "=" else ""
            raise self.error(f"unexpected character {ch!r}{hint}", i + 1)
        tokens.append(_Token("end", "", n))
        return tokens

    def peek(self) -> _Token:
        return self.tokens[self.pos]

    def advance(self) -> _Token:
        token = self.tokens[self.pos]
        if token.kind != "end":
            self.pos += 1
        return token

    def expect(self, kind: str, what: str) -> _Token:
        token = self.peek()
        if token.kind != kind:
            raise self.error(f"expected {what}, found {_describe(token)}", token.start + 1)
        return self.advance()

    def keyword(self, token: _Token, *words: str) -> bool:
        return token.kind == "ident" and token.text in words

    def build(self, column: int, cls, *args):
        # The parser checks what it can at the right column first; this catches the rest
        # (e.g. coefficients that overflow when summed) so that only StlSyntaxError escapes.
        try:
            return cls(*args)
        except (ValueError, TypeError) as exc:
            raise self.error(str(exc), column) from None

    def enter(self, token: _Token) -> None:
        self.depth += 1
        if self.depth > _MAX_NESTING:
            raise self.error(
                f"formula nested more than {_MAX_NESTING} levels deep", token.start + 1
            )

    # -- grammar ----------------------------------------------------------------------

    def formula(self):
        first = self.peek()
        if first.kind == "end":
            raise self.error("expected a formula, found end of input", first.start + 1)
        if self.keyword(first, "G", "F"):
            result = self.temporal()
            rest = self.peek()
            if rest.kind == "&":
                raise self.error(
                    "a temporal formula cannot be conjoined: write the conjunction in "
                    "parentheses after the operator, G[a,b](psi1 & psi2)",
                    rest.start + 1,
                )
            if rest.kind != "end":
                raise self.error(
                    f"expected end of input after the temporal formula, found {_describe(rest)}",
                    rest.start + 1,
                )
            return result
        result = self.psi()
        rest = self.peek()
        if rest.kind != "end":
            raise self.error(
                f"expected '&' or end of input, found {_describe(rest)}", rest.start + 1
            )
        return result

    def temporal(self):
        op = self.advance()
        a, b = self.interval(op)
        if op.text == "F" and self.keyword(self.peek(), "G"):
            inner = self.advance()
            c, d = self.interval(inner)
            return self.build(op.start + 1, EventuallyAlways, a, b, c, d, self.unary())
        cls = Always if op.text == "G" else Eventually
        return self.build(op.start + 1, cls, a, b, self.unary())

    def interval(self, op: _Token) -> tuple[float, float]:
        left = self.expect("[", f"'[' after '{op.text}'")
        a = self.signed_number("the interval start")
        self.expect(",", "',' between the interval bounds")
        b = self.signed_number("the interval end")
        right = self.expect("]", "']' after the interval end")
        written = self.text[left.start:right.start + 1]
        if a < 0:
            raise self.error(f"interval {written} has a < 0", left.start + 1)
        if a > b:
            raise self.error(f"interval {written} has a > b", left.start + 1)
        return a, b

    def signed_number(self, what: str) -> float:
        sign = self.optional_sign()
        token = self.peek()
        if token.kind != "num":
            raise self.error(
                f"expected a number for {what}, found {_describe(token)}", token.start + 1
            )
        self.advance()
        return sign * token.value

    def optional_sign(self) -> float:
        token = self.peek()
        if token.kind in ("+", "-"):
            self.advance()
            return -1.0 if token.kind == "-" else 1.0
        return 1.0

    def psi(self):
        children = [self.unary()]
        while self.peek().kind == "&":
            self.advance()
            children.append(self.unary())
        if len(children) == 1:
            return children[0]
        flat: list = []
        for child in children:
            # A parenthesised child was flattened when it was parsed: one level suffices.
            flat.extend(child.children if isinstance(child, And) else (child,))
        return And(tuple(flat))

    def unary(self):
        token = self.peek()
        if token.kind == "!":
            self.advance()
            operand = self.peek()
            self.enter(token)
            inner = self.unary()
            self.depth -= 1
            if not isinstance(inner, (NormPredicate, LinearPredicate)):
                raise self.error("negation applies to a single predicate only", operand.start + 1)
            return Not(inner)
        if token.kind == "(":
            self.advance()
            self.enter(token)
            inner = self.psi()
            self.depth -= 1
            self.expect(")", f"')' to close the '(' at column {token.start + 1}")
            return inner
        if self.keyword(token, "true"):
            self.advance()
            return TrueFormula()
        if self.keyword(token, "G", "F"):
            raise self.error(
                f"temporal operator '{token.text}' is only allowed at the start of a formula "
                "(the fragment is G[a,b] psi, F[a,b] psi and F[a,b] G[c,d] psi)",
                token.start + 1,
            )
        if token.kind in ("|", "num", "+", "-", "ident"):
            return self.predicate()
        raise self.error(
            f"expected a predicate, 'true', '!' or '(', found {_describe(token)}", token.start + 1
        )

    def predicate(self):
        start = self.peek()
        column = start.start + 1
        lhs = self.side()
        op = self.peek()
        if op.kind not in _COMPARISONS:
            raise self.error(
                f"expected a comparison '<=' or '>=', found {_describe(op)}", op.start + 1
            )
        self.advance()
        rhs_token = self.peek()
        rhs = self.side()
        after = self.peek()
        if after.kind in _COMPARISONS:
            raise self.error(
                "chained comparisons are not supported: write a conjunction", after.start + 1
            )
        less = op.kind in ("<=", "<")
        if isinstance(lhs, _Norm):
            if not isinstance(rhs, _Linear) or rhs.coefficients:
                raise self.error(
                    "expected a number on the other side of a squared norm", rhs_token.start + 1
                )
            return self.build(column, NormPredicate, lhs.agents, lhs.offset, rhs.const, less)
        if isinstance(rhs, _Norm):
            if lhs.coefficients:
                raise self.error("expected a number on the other side of a squared norm", column)
            return self.build(column, NormPredicate, rhs.agents, rhs.offset, lhs.const, not less)
        # P = lhs - rhs for '>=' and rhs - lhs for '<=', so that the predicate holds at P >= 0.
        plus, minus = (rhs, lhs) if less else (lhs, rhs)
        coefficients = dict(plus.coefficients)
        for key, coeff in minus.coefficients.items():
            coefficients[key] = coefficients.get(key, 0.0) - coeff
        if not coefficients:
            raise self.error("predicate does not depend on any agent", column)
        terms = tuple((agent, k, coeff) for (agent, k), coeff in coefficients.items())
        return self.build(column, LinearPredicate, terms, plus.const - minus.const)

    def side(self):
        return self.norm() if self.peek().kind == "|" else self.linear()

    def linear(self) -> _Linear:
        coefficients: dict[tuple[int, int], float] = {}
        const = 0.0
        sign = self.optional_sign()
        while True:
            token = self.peek()
            if token.kind == "num":
                self.advance()
                if self.peek().kind == "*":
                    self.advance()
                    key = self.variable()
                    coefficients[key] = coefficients.get(key, 0.0) + sign * token.value
                else:
                    const += sign * token.value
            elif token.kind == "ident":
                key = self.variable()
                coefficients[key] = coefficients.get(key, 0.0) + sign
            else:
                raise self.error(
                    f"expected a number, x<i>[k] or p<i>[k], found {_describe(token)}",
                    token.start + 1,
                )
            joiner = self.peek()
            if joiner.kind == "*":
                raise self.error(
                    "expected '+', '-' or a comparison; a coefficient goes before its "
                    "variable (c*x<i>[k]) and variables do not multiply",
                    joiner.start + 1,
                )
            if joiner.kind not in ("+", "-"):
                return _Linear(coefficients, const)
            self.advance()
            sign = (-1.0 if joiner.kind == "-" else 1.0) * self.optional_sign()

    def agent_ref(self, token: _Token, what: str) -> tuple[str, int]:
        match = _AGENT_REF.fullmatch(token.text) if token.kind == "ident" else None
        if match is None:
            if token.kind == "ident" and token.text not in _KEYWORDS:
                raise self.error(f"unknown identifier {token.text!r}", token.start + 1)
            raise self.error(f"expected {what}, found {_describe(token)}", token.start + 1)
        letter, digits = match.groups()
        index_column = token.start + 2
        if not digits:
            raise self.error(f"expected an agent index after {letter!r}", index_column)
        if len(digits) > _MAX_INDEX_DIGITS:
            raise self.error("agent index is too large", index_column)
        agent = int(digits)
        if agent < 1:
            raise self.error("agent index must be a positive integer", index_column)
        return letter, agent

    def variable(self) -> tuple[int, int]:
        token = self.peek()
        if token.kind != "ident":
            raise self.error(
                f"expected x<i>[k] or p<i>[k] after '*', found {_describe(token)}", token.start + 1
            )
        letter, agent = self.agent_ref(token, "x<i>[k] or p<i>[k]")
        self.advance()
        self.expect("[", f"'[' after '{token.text}' (write {token.text}[k] for component k)")
        index = self.peek()
        if index.kind != "num":
            raise self.error(
                f"expected a component index, found {_describe(index)}", index.start + 1
            )
        if not index.text.isdigit():
            raise self.error("component index must be a non-negative integer", index.start + 1)
        if len(index.text) > _MAX_INDEX_DIGITS:
            raise self.error("component index is too large", index.start + 1)
        component = int(index.text)
        if letter == "p" and component > 1:
            raise self.error(
                f"position component must be 0 or 1, got {component}", index.start + 1
            )
        self.advance()
        self.expect("]", "']' after the component index")
        return agent, component

    def position(self) -> int:
        token = self.peek()
        letter, agent = self.agent_ref(token, "a position p<i>")
        if letter != "p":
            raise self.error(
                f"expected a position p<i> inside |...|, found {token.text!r}", token.start + 1
            )
        self.advance()
        if self.peek().kind == "[":
            raise self.error(
                "inside |...| write the whole position p<i>, not a component",
                self.peek().start + 1,
            )
        return agent

    def vector(self) -> tuple[float, float]:
        self.expect("[", "'[' to open the offset vector")
        first = self.signed_number("the first offset component")
        self.expect(",", "',' between the offset components")
        second = self.signed_number("the second offset component")
        token = self.peek()
        if token.kind == ",":
            raise self.error(
                "an offset has exactly 2 components (a planar position)", token.start + 1
            )
        self.expect("]", "']' after the offset vector")
        return first, second

    def signed_vector(self, sign: _Token) -> tuple[float, float]:
        x, y = self.vector()
        return (x, y) if sign.kind == "-" else (-x, -y)

    def norm(self) -> _Norm:
        self.advance()  # "|"
        first = self.position()
        agents: tuple[int, ...] = (first,)
        offset = (0.0, 0.0)
        sign = self.peek()
        if sign.kind in ("+", "-"):
            self.advance()
            token = self.peek()
            if token.kind == "[":
                offset = self.signed_vector(sign)
            elif sign.kind == "+":
                raise self.error(
                    "expected '[' after '+': two positions are compared by their difference "
                    "p<i> - p<j>",
                    token.start + 1,
                )
            else:
                second = self.position()
                if second == first:
                    raise self.error(
                        f"a pair predicate needs two distinct agents, got p{first} twice",
                        token.start + 1,
                    )
                agents = (first, second)
                sign = self.peek()
                if sign.kind in ("+", "-"):
                    self.advance()
                    offset = self.signed_vector(sign)
        self.expect("|", "'|' to close the norm")
        caret = self.peek()
        if caret.kind != "^":
            raise self.error(
                f"expected '^2' after the norm (predicates use the squared norm), found "
                f"{_describe(caret)}",
                caret.start + 1,
            )
        self.advance()
        exponent = self.peek()
        if exponent.kind != "num" or exponent.value != 2.0:
            raise self.error(
                f"expected exponent 2 after '^', found {_describe(exponent)}", exponent.start + 1
            )
        self.advance()
        return _Norm(agents, offset)


def parse(text: str, field: str | None = None) -> Formula:
    """Read a formula from its text form (grammar in the module docstring).

    Parameters
    ----------
    text : str
        E.g. ``"G[4,5](|p1 - [0,2]|^2 <= 7.05 & |p1 - p2|^2 <= 26.75)"``.
    field : str, optional
        Dotted path of the scenario field the text came from, for the error message.

    Returns
    -------
    formula
        A temporal formula, or a non-temporal psi when no operator is written.

    Raises
    ------
    StlSyntaxError
        For any text that does not parse, with the 1-based column of the offending
        character and what was expected there.

    Examples
    --------
    >>> phi = parse("G[4,5](|p1 - [0,2]|^2 <= 7.05 & |p1 - p2|^2 <= 26.75)")
    >>> phi.a, phi.b
    (4.0, 5.0)
    >>> format_formula(phi)
    'G[4, 5](|p1 - [0, 2]|^2 <= 7.05 & |p1 - p2|^2 <= 26.75)'
    """
    if not isinstance(text, str):
        raise TypeError(f"parse expects a str, got {type(text).__name__}")
    return _Parser(text, field).formula()


def _number(value: float) -> str:
    # repr() is the shortest text that reads back to the same float; integers print bare
    # so that the case-study tasks read as written.
    if value == 0.0:
        return "0"
    if value.is_integer() and abs(value) < 1e15:
        return str(int(value))
    return repr(value)


@singledispatch
def _format_psi(psi) -> str:
    """Text of a non-temporal formula; one rule per node type, registered below."""
    raise TypeError(f"not an STL formula: {psi!r}")


@_format_psi.register
def _(psi: TrueFormula) -> str:
    return "true"


@_format_psi.register
def _(psi: Not) -> str:
    return f"!({_format_psi(psi.predicate)})"


@_format_psi.register
def _(psi: NormPredicate) -> str:
    inside = f"p{psi.agents[0]}"
    if len(psi.agents) == 2:
        inside += f" - p{psi.agents[1]}"
    if len(psi.agents) == 1 or psi.offset != (0.0, 0.0):
        inside += f" - [{_number(psi.offset[0])}, {_number(psi.offset[1])}]"
    return f"|{inside}|^2 {'<=' if psi.upper else '>='} {_number(psi.bound)}"


@_format_psi.register
def _(psi: LinearPredicate) -> str:
    parts: list[str] = []
    for agent, k, coeff in psi.terms:
        magnitude = abs(coeff)
        term = f"x{agent}[{k}]" if magnitude == 1.0 else f"{_number(magnitude)}*x{agent}[{k}]"
        if parts:
            parts.append(f" - {term}" if coeff < 0 else f" + {term}")
        else:
            parts.append(f"-{term}" if coeff < 0 else term)
    return f"{''.join(parts)} >= {_number(-psi.const)}"


@_format_psi.register
def _(psi: And) -> str:
    return " & ".join(
        f"({_format_psi(c)})" if isinstance(c, And) else _format_psi(c) for c in psi.children
    )


def format_formula(formula) -> str:
    """Text form of a formula; ``parse(format_formula(f)) == f`` for every flattened
    formula (those that :func:`parse` and :func:`conjunction` build).

    Parameters
    ----------
    formula : formula

    Returns
    -------
    str
    """
    return _format_formula(formula)


@singledispatch
def _format_formula(formula) -> str:
    return _format_psi(formula)  # a non-temporal psi


@_format_formula.register
def _(formula: Always) -> str:
    return f"G[{_number(formula.a)}, {_number(formula.b)}]({_format_psi(formula.psi)})"


@_format_formula.register
def _(formula: Eventually) -> str:
    return f"F[{_number(formula.a)}, {_number(formula.b)}]({_format_psi(formula.psi)})"


@_format_formula.register
def _(formula: EventuallyAlways) -> str:
    return (f"F[{_number(formula.a)}, {_number(formula.b)}] "
            f"G[{_number(formula.c)}, {_number(formula.d)}]({_format_psi(formula.psi)})")
