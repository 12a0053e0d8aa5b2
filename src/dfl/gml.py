"""Reading GML so that every malformed file is refused at the line at fault.

networkx's reader blames a key without a value on the token after it (often the
next line), a missing ``]`` or an unclosed string on the end of the file, reads
``label ]`` as the label ``"]"``, and crashes outright on a few inputs (``graph
5``, a string spanning a blank line, a repeated ``id``). :func:`read` tokenizes
with networkx's own grammar, refuses each of these with a :class:`DflError`
naming the file, the line and the node, edge or key, and only then hands
networkx a normalised copy (every token on its original line, no comments) to
build the graph from, so attribute values are exactly what networkx makes of
them.

One deliberate difference: a string must end on the line it starts on. networkx
writes no other kind, and allowing them would turn a missing closing quote into
an error at some later line.
"""

from __future__ import annotations

import html
import re
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import NamedTuple

import networkx as nx

from dfl.errors import DflError

# networkx's token grammar (networkx/readwrite/gml.py, parse_gml_lines), in its order of preference; strings stay
# on one line (see the module docstring).
_TOKEN = re.compile(
    r"(?P<key>[A-Za-z][0-9A-Za-z_]*\b)"
    r"|(?P<real>[+-]?(?:[0-9]*\.[0-9]+|[0-9]+\.[0-9]*|INF)(?:[Ee][+-]?[0-9]+)?)"
    r"|(?P<int>[+-]?[0-9]+)"
    r'|(?P<string>"[^"\n]*")'
    r"|(?P<open>\[)"
    r"|(?P<close>\])"
    r"|(?P<skip>#[^\n]*|\s+)")
#: Keys whose value networkx also takes as a bare word (``label Paris``).
_WORD_VALUED = ("id", "label", "source", "target")
#: Keys that networkx needs once per block: a repeated one becomes a list, which it cannot use as a node id.
_ALWAYS_ONCE = {"graph": ("directed", "multigraph"), "node": ("id",), "edge": ("source", "target")}
#: The hint for a bare word after a number, e.g. ``lat 38.9 N``.
_HEMISPHERE_HINT = '; a hemisphere? quote the whole value, lat "38.9 N", or write a signed number'


class _Token(NamedTuple):
    kind: str
    text: str
    line: int


@dataclass
class Block:
    """The ``graph`` block or one ``node`` / ``edge`` block directly inside it, with each key's values as written.

    Attributes:
        kind: ``graph``, ``node`` or ``edge``.
        index: Position among the blocks of its kind (networkx's ``node #i``).
        line: The line of its ``[``.
        fields: key -> ``[(line, value), ...]`` in file order; a value is an int, a float, an unquoted string, or
            the string ``"[...]"`` for a nested block.
    """

    kind: str
    index: int
    line: int
    fields: dict[str, list[tuple[int, object]]] = field(default_factory=dict)
    title: str | None = None  # an edge's name once its ends are known: ``edge Paris - Lyon``

    def first(self, key: str) -> tuple[int, object] | None:
        """``(line, value)`` of the key's first occurrence, or None."""
        values = self.fields.get(key)
        return values[0] if values else None

    def value(self, key: str, default: object = None) -> object:
        got = self.first(key)
        return default if got is None else got[1]

    def line_of(self, key: str) -> int:
        """The line of ``key``, or of the block when the key is absent."""
        got = self.first(key)
        return self.line if got is None else got[0]

    def name(self) -> str:
        """A node's label (HTML entities decoded, as networkx decodes them), else its id."""
        label = self.value("label")
        return html.unescape(str(label)) if label is not None else str(self.value("id"))

    def who(self) -> str:
        """The node as messages name it: ``node 3 'Tokyo'``, ``node 3``, ``node 'Tokyo'`` or ``node #3``."""
        if self.kind == "graph":
            return "the graph"
        if self.title is not None:
            return self.title
        ident, label = self.value("id"), self.value("label")
        name = f"'{html.unescape(str(label))}'" if label is not None else ""
        if isinstance(ident, int):
            return f"node {ident} {name}".rstrip()
        return f"node {name}" if name else f"{self.kind} #{self.index}"


@dataclass
class Gml:
    """A checked GML file: the graph networkx built from it and the blocks it was built from."""

    graph: nx.Graph
    top: Block
    nodes: list[Block]
    edges: list[Block]


def read(path: Path, *, once: dict[str, tuple[str, ...]]) -> Gml:
    """Read ``path`` as GML with one ``graph [...]`` whose nodes have unique integer ids and whose edges join
    existing nodes. ``once`` names, per block kind, more keys that may appear only once (networkx would turn a
    repeated key into a list, which the caller would then have to refuse without knowing the line).

    Raises:
        DflError: ``PATH: line L: ...`` naming the node, edge or key at fault.
    """
    text = _ascii_text(path)
    lines, top, nodes, edges = _Parser(path, text).parse()
    for block in (top, *nodes):
        _check_once(path, block, (*_ALWAYS_ONCE[block.kind], *once.get(block.kind, ())))
    ids = _check_nodes(path, nodes)
    _check_edges(path, edges, ids, directed=bool(top.value("directed")), multigraph=bool(top.value("multigraph")))
    for block in edges:
        _check_once(path, block, once.get("edge", ()))
    try:
        graph = nx.parse_gml(lines, label="id")
    except (nx.NetworkXError, ValueError) as exc:  # not expected after the checks above; keep it one line anyway
        raise DflError(f"{path}: not a readable GML graph ({str(exc).splitlines()[0]})") from None
    return Gml(graph, top, nodes, edges)


def fail(path: Path, line: int, what: str) -> DflError:
    """The error for ``what`` at ``line`` of ``path``."""
    return DflError(f"{path}: line {line}: {what}")


def _syntax(path: Path, line: int, what: str) -> DflError:
    return DflError(f"{path}: line {line}: not a readable GML graph ({what})")


def _ascii_text(path: Path) -> str:
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise DflError(f"{path}: cannot read ({exc.strerror or exc})") from None
    try:
        return raw.decode("ascii")
    except UnicodeDecodeError as exc:
        line = raw[: exc.start].count(b"\n") + 1
        raise _syntax(path, line, f"byte 0x{raw[exc.start]:02x} is not ASCII; GML writes other characters "
                                  "as &#NNN; entities") from None


def _tokens(path: Path, text: str) -> Iterator[_Token]:
    pos, line = 0, 1
    while pos < len(text):
        match = _TOKEN.match(text, pos)
        if match is None:
            if text[pos] == '"':
                raise _syntax(path, line, "this string is not closed on its line")
            raise _syntax(path, line, f"cannot read {text[pos:].split(None, 1)[0][:20]!r}")
        if match.lastgroup != "skip":
            yield _Token(match.lastgroup, match.group(), line)
        line += match.group().count("\n")
        pos = match.end()
    yield _Token("eof", "", line)


class _Open(NamedTuple):
    key: str
    line: int
    block: Block | None  # the graph, node or edge block this '[' opens; None for a nested one (graphics [...])


class _Parser:
    """One pass over the tokens: checks the key-value structure, collects the blocks, and lays the tokens out
    again for networkx, each on the line it came from."""

    def __init__(self, path: Path, text: str):
        self.path = path
        self.tokens = _tokens(path, text)
        self.out: list[list[str]] = [[] for _ in range(text.count("\n") + 2)]
        self.stack: list[_Open] = []
        self.top: Block | None = None
        self.nodes: list[Block] = []
        self.edges: list[Block] = []
        self.prev: _Token | None = None

    def parse(self) -> tuple[list[str], Block, list[Block], list[Block]]:
        tok = self._next()
        while tok.kind != "eof":
            if tok.kind == "close":
                self._close(tok)
                tok = self._next()
            elif tok.kind == "key":
                tok = self._pair(tok)
            else:
                raise _syntax(self.path, tok.line, f"{self._where()}value {tok.text} has no key before it")
        if self.stack:
            opened = self.stack[-1]
            what = opened.block.who() if opened.block else f"'{opened.key}'"
            raise _syntax(self.path, opened.line, f"the '[' of {what} opened here is never closed")
        if self.top is None:
            raise _syntax(self.path, 1, "no 'graph [ ... ]' in the file")
        return [" ".join(line) for line in self.out], self.top, self.nodes, self.edges

    def _next(self) -> _Token:
        tok = next(self.tokens)
        if tok.kind != "eof":
            self.out[tok.line - 1].append(tok.text)
        return tok

    def _block(self) -> Block | None:
        """The innermost graph, node or edge block around the parser (for naming what is at fault)."""
        return next((o.block for o in reversed(self.stack) if o.block is not None), None)

    def _where(self) -> str:
        block = self._block()
        return "" if block is None or block.kind == "graph" else f"{block.who()}: "

    def _close(self, tok: _Token) -> None:
        if not self.stack:
            raise _syntax(self.path, tok.line, "this ']' closes nothing")
        self.stack.pop()

    def _pair(self, key: _Token) -> _Token:
        """Read ``key value`` or ``key [``; return the token after it."""
        value = self._next()
        if value.kind == "open":
            self._record(key, "[...]")
            self._open(key)
        elif value.kind in ("int", "real", "string") or (
                value.kind == "key" and (key.text in _WORD_VALUED or value.text in ("NAN", "INF"))):
            if not self.stack and key.text == "graph":
                raise _syntax(self.path, key.line, "'graph' must be followed by '[ ... ]'")
            if self._in_graph() and key.text in ("node", "edge"):
                raise _syntax(self.path, key.line, f"'{key.text}' must be followed by '[ ... ]'")
            self._record(key, _value(value, word=key.text in _WORD_VALUED))
        else:
            hint = _HEMISPHERE_HINT if self._after_number(key) else ""
            raise _syntax(self.path, key.line, f"{self._where()}'{key.text}' has no value{hint}")
        self.prev = value
        return self._next()

    def _after_number(self, key: _Token) -> bool:
        return self.prev is not None and self.prev.kind in ("int", "real") and self.prev.line == key.line \
            and key.text.upper() in ("N", "S", "E", "W")

    def _open(self, key: _Token) -> None:
        block = None
        if not self.stack and key.text == "graph":
            if self.top is not None:
                raise _syntax(self.path, key.line, f"a second graph; the first starts at line {self.top.line}")
            block = self.top = Block("graph", 0, key.line)
        elif key.text in ("node", "edge"):
            enclosing = self._block()
            if enclosing is not None and enclosing.kind != "graph":
                raise _syntax(self.path, key.line, f"'{key.text}' inside {enclosing.who()}, which starts at line "
                                                   f"{enclosing.line}; is its ']' missing?")
            if self._in_graph():
                kind = self.nodes if key.text == "node" else self.edges
                block = Block(key.text, len(kind), key.line)
                kind.append(block)
        self.stack.append(_Open(key.text, key.line, block))

    def _in_graph(self) -> bool:
        """Whether the parser is directly inside the top-level graph block."""
        return len(self.stack) == 1 and self.top is not None and self.stack[0].block is self.top

    def _record(self, key: _Token, value: object) -> None:
        if not self.stack:
            return
        block = self.stack[-1].block
        if block is not None:
            block.fields.setdefault(key.text, []).append((key.line, value))


def _value(tok: _Token, *, word: bool) -> object:
    """A value token as networkx converts it (strings unquoted, not yet unescaped); ``word``: the key takes a bare
    word as a string (``label INF`` is the label "INF", ``lat INF`` infinity)."""
    if tok.kind == "int":
        return int(tok.text)
    if tok.kind == "real" or (tok.kind == "key" and not word):
        return float(tok.text)
    if tok.kind == "string":
        return tok.text[1:-1]
    return tok.text


def _check_once(path: Path, block: Block, keys: tuple[str, ...]) -> None:
    for key in keys:
        values = block.fields.get(key, [])
        if len(values) > 1:
            (first, _), (second, _) = values[:2]
            where = f"on line {first}" if first == second else f"on lines {first} and {second}"
            raise fail(path, second, f"{block.who()}: '{key}' given twice ({where})")


def _check_nodes(path: Path, nodes: list[Block]) -> dict[int, Block]:
    """Every node has a unique integer id; returns id -> block."""
    ids: dict[int, Block] = {}
    for block in nodes:
        got = block.first("id")
        if got is None:
            raise fail(path, block.line, f"{block.who()} has no id")
        line, ident = got
        if not isinstance(ident, int):
            raise fail(path, line, f"{block.who()}: id {ident!r} must be an integer")
        if ident in ids:
            raise fail(path, line, f"node id {ident} is given twice ({ids[ident].who()} at line {ids[ident].line}, "
                                   f"{block.who()} at line {block.line})")
        ids[ident] = block
    return ids


def _check_edges(path: Path, edges: list[Block], ids: dict[int, Block], *, directed: bool, multigraph: bool) -> None:
    """Every edge names an existing source and target; outside a multigraph no pair appears twice."""
    seen: dict[object, Block] = {}
    for block in edges:
        _check_once(path, block, _ALWAYS_ONCE["edge"])
        ends = []
        for end in ("source", "target"):
            got = block.first(end)
            if got is None:
                raise fail(path, block.line, f"edge #{block.index} has no {end}")
            if not isinstance(got[1], int) or got[1] not in ids:
                raise fail(path, got[0], f"edge #{block.index}: {end} {got[1]!r} is not a node id")
            ends.append(got[1])
        block.title = f"edge {ids[ends[0]].name()} - {ids[ends[1]].name()}"
        pair = tuple(ends) if directed else frozenset(ends)
        if pair in seen and not multigraph:
            raise fail(path, block.line, f"{block.title} appears twice (lines {seen[pair].line} and {block.line})")
        seen.setdefault(pair, block)
