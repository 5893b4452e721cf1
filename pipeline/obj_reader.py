"""Geometry-only OBJ parsing, vectorised over the bytes of the file.

:func:`parse_obj` turns the bytes of an OBJ file into vertex positions and the vertex indices of its
faces (one list per ``f`` record, polygons not yet triangulated), reading only ``v`` and ``f``
records: texture coordinates, normals, groups and materials are ignored, so texture seams never
split vertices. The meaning of every record is that of the per-line reader devfab always had
(:func:`record_of_line`, which stays the reference):

* lines end at ``\\n``, ``\\r\\n`` or ``\\r`` (and at the other line breaks of ``str.splitlines``); ``\\``
  at the end of a line continues it on the next one; a line's first whitespace-separated token
  before any ``#`` names its record;
* ``v x y z [...]``: the first three coordinates, parsed as Python's ``float()`` does (further
  numbers, e.g. colours, are ignored);
* ``f i j k [...]``: the part of each token before its first ``/`` is a vertex index, counted from
  1, negative ones relative to the vertices defined before the line; records with fewer than three
  indices are counted and ignored;
* index 0, a relative index reaching before the first vertex, an unreadable number or a vertex with
  fewer than three coordinates raise :class:`ObjLineError` naming the line (the physical line where
  the record starts: the old reader counted joined lines, so a continuation shifted its numbers).

Most lines of a real file are ``v`` and ``f`` records written by a program, and they are parsed
together: the records of one kind are gathered into one block of bytes, their tokens are found and
checked by byte class, and numpy's parser (``numpy.fromstring``: correctly rounded floats, as
``float()``, exact integers) converts the whole block, the ``/...`` parts of face tokens blanked
first. ``CHUNK_LINES`` lines are parsed at a time. Every line the vectorised path cannot be sure about
(a byte outside the plain ASCII of numbers, a token that is not a plain decimal number, leading
whitespace, a record that may be an error) is read by :func:`record_of_line`, so the result is that
of the per-line reader on every file. Memory is a few bytes per byte of the file and a few integers
per token; no Python object is made per vertex or face.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np

__all__ = ["ObjLineError", "ObjRecords", "parse_obj", "record_of_line"]

# byte values
_TAB, _NL, _CR, _SPACE, _HASH, _PLUS, _MINUS, _DOT, _SLASH, _BACKSLASH = 9, 10, 13, 32, 35, 43, 45, 46, 47, 92
_DIGITS = list(range(48, 58))
_MARKS = [69, 101]   # E, e
# control bytes Python's str.splitlines() breaks lines at besides \n and \r (\v \f \x1c \x1d \x1e), and
# the UTF-8 of the other characters it breaks at (U+0085, U+2028, U+2029)
_BREAK_CONTROLS = [11, 12, 28, 29, 30]
_BREAK_SEQUENCES = (b"\xc2\x85", b"\xe2\x80\xa8", b"\xe2\x80\xa9")
_PLAIN_TEXT = bytes([_TAB, _NL, *range(32, 127)])     # printable ASCII, tab and newline
CHUNK_LINES = 1 << 18    # lines parsed together (bounds the transient memory, keeps it in cache)
_INDEX_LIMIT = 10**18    # larger written indices are read per line (int64 parsing is exact below)
_HUGE_INDEX = 1 << 62    # what an index beyond int64 becomes: no vertex


def _lut(values) -> np.ndarray:
    t = np.zeros(256, dtype=bool)
    t[list(values)] = True
    return t


_IS_DIGIT = _lut(_DIGITS)
_IS_WS = _lut([_TAB, _NL, _SPACE])
_IS_MARK = _lut(_MARKS)

_BREAKS = _lut(_BREAK_CONTROLS)
# a line starting with one of these may hold a v or f record behind whitespace that Python's
# str.split() skips (tab, space, \x1f, any non-ASCII space): read per line
_MAYBE_INDENTED = _lut([_TAB, _SPACE, 0x1F, *range(128, 256)])
# after a leading "v" or "f": the record kind for sure (space, tab), or perhaps (read per line)
_KIND_END = _lut([_TAB, _SPACE])
_KIND_MAYBE = _lut([_NL, _HASH, 0x1F, *range(128, 256)])


class ObjLineError(ValueError):
    """An OBJ record devfab cannot read; ``problem`` says what and on which line (the fix is always to
    fix or remove that line)."""

    def __init__(self, problem: str):
        super().__init__(problem)
        self.problem = problem


@dataclass(frozen=True)
class ObjRecords:
    """What an OBJ file holds: ``V (n,3) float64`` positions of the ``v`` records; ``indices`` the
    0-based vertex indices of every ``f`` record with at least three, concatenated in file order, and
    ``counts`` how many each record has; ``short_faces`` the number of ``f`` records with fewer than
    three indices (ignored)."""

    V: np.ndarray
    indices: np.ndarray
    counts: np.ndarray
    short_faces: int


# ---------------------------------------------------------------------------------------------
# the reference: one line
# ---------------------------------------------------------------------------------------------


def record_of_line(line: str, lineno: int, nv: int):
    """The record of one logical OBJ line (continuations joined): ``("v", [x, y, z])``,
    ``("f", [0-based indices])`` (at least three), ``("short", None)`` for an ``f`` record with fewer
    than three indices, or None for anything else; ``nv`` is the number of vertices defined before
    the line. Raises :class:`ObjLineError` for an unreadable or invalid ``v``/``f`` record."""
    tok = line.split("#", 1)[0].split()
    if not tok:
        return None
    kind = tok[0]
    if kind == "v":
        try:
            xyz = [float(x) for x in tok[1:4]]
        except ValueError:
            raise ObjLineError(f"has an unreadable vertex on line {lineno}") from None
        if len(xyz) != 3:
            raise ObjLineError(f"has a vertex with fewer than 3 coordinates on line {lineno}")
        return "v", xyz
    if kind == "f":
        try:
            idx = [int(t.split("/")[0]) for t in tok[1:]]
        except ValueError:
            raise ObjLineError(f"has an unreadable face on line {lineno}") from None
        bad = next((i for i in idx if i == 0 or i < -nv), None)
        if bad is not None:
            raise ObjLineError(f"has face index {bad} on line {lineno} (OBJ counts vertices from 1; "
                               f"{nv} are defined before that line)")
        idx = [i - 1 if i > 0 else nv + i for i in idx]
        return ("f", idx) if len(idx) >= 3 else ("short", None)
    return None


# ---------------------------------------------------------------------------------------------
# lines
# ---------------------------------------------------------------------------------------------


@dataclass
class _Lines:
    """The logical lines of a file in one byte buffer ``buf`` in which every line, its continuations
    joined, ends with ``\\n``: line ``i`` is ``buf[starts[i]:ends[i]]``. ``number(i)`` is the physical
    line number (1-based) where line ``i`` begins: from the byte offsets of the newlines that
    continuations removed (``joined_at``), or listed (``numbers``)."""

    buf: np.ndarray
    starts: np.ndarray
    ends: np.ndarray
    joined_at: np.ndarray | None = None
    numbers: np.ndarray | None = None

    def number(self, i: int) -> int:
        if self.numbers is not None:
            return int(self.numbers[i])
        return int(i + 1 + np.searchsorted(self.joined_at, self.starts[i]))

    def text(self, i: int) -> str:
        return self.buf[self.starts[i]:self.ends[i]].tobytes().decode("utf-8", errors="replace")


def _lines_from_newlines(buf: np.ndarray, ends: np.ndarray, **numbering) -> _Lines:
    starts = np.empty_like(ends)
    starts[:1] = 0
    starts[1:] = ends[:-1] + 1
    return _Lines(buf, starts, ends, **numbering)


def _plain_lines(data: bytes) -> _Lines | None:
    """The lines of a file whose only line breaks are ``\\n`` and ``\\r\\n`` (None for any other file).
    Continuations (``\\`` before a line break) and carriage returns become spaces in place, so byte
    offsets stay those of the file and the line text keeps its tokens."""
    appended = not data.endswith(b"\n")     # a last line without its newline gets one (not a continuation)
    if appended:
        data = data + b"\n"
    arr = np.frombuffer(data, dtype=np.uint8)
    cr = np.zeros(0, dtype=np.int64)
    if data.translate(None, _PLAIN_TEXT):      # some control or non-ASCII byte: look closer
        control = np.flatnonzero(arr < 32)
        kind = arr[control]
        if _BREAKS[kind].any():
            return None
        cr = control[kind == _CR]
        if len(cr) and np.any(arr[cr + 1] != _NL):
            return None
        if arr.max() >= 128 and any(seq in data for seq in _BREAK_SEQUENCES):
            return None
        ends = control[kind == _NL]
    else:
        ends = np.flatnonzero(arr == _NL)
    joined = np.zeros(0, dtype=np.int64)
    backslash = crlf = joined
    if b"\\" in data:                      # (a one-byte search is much faster than "\\\n")
        lf = ends[:-1] if appended else ends
        lf = lf[lf > 0]
        backslash = lf[arr[lf - 1] == _BACKSLASH]
        crlf = cr[cr > 0]
        crlf = crlf[arr[crlf - 1] == _BACKSLASH]
    if len(cr) or len(backslash) or len(crlf):
        buf = np.frombuffer(bytearray(data), dtype=np.uint8)
        buf[cr] = _SPACE
        if len(backslash) or len(crlf):     # "\\\n" and "\\\r\n": the newline goes, the line goes on
            buf[backslash - 1] = buf[crlf - 1] = _SPACE
            joined = np.sort(np.concatenate([backslash, crlf + 1]))
            joined = joined[joined < len(buf) - 1]     # the file's last newline still ends its last line
            buf[joined] = _SPACE
            ends = ends[~np.isin(ends, joined)]
    else:
        buf = arr
    return _lines_from_newlines(buf, ends, joined_at=joined)


def _general_lines(data: bytes) -> _Lines:
    """The lines of any file, as Python's ``str.splitlines`` breaks the decoded text (also at ``\\r``,
    ``\\v``, ``\\f``, ``\\x1c``-``\\x1e``, U+0085, U+2028 and U+2029), continuations joined; a Python loop
    over the lines, for the rare file with such line breaks."""
    text = data.decode("utf-8", errors="replace")
    ended, pieces = text.splitlines(keepends=True), text.splitlines()
    lines, numbers, parts = [], [], []
    for i, (e, p) in enumerate(zip(ended, pieces)):
        if not parts:
            numbers.append(i + 1)
        if e.endswith(("\\\n", "\\\r\n", "\\\r")):   # the old reader read with universal newlines
            parts.append(p[:-1] + " ")
            continue
        lines.append("".join(parts) + p)
        parts = []
    if parts:
        lines.append("".join(parts))
    buf = np.frombuffer(("\n".join(lines) + "\n").encode("utf-8"), dtype=np.uint8)
    return _lines_from_newlines(buf, np.flatnonzero(buf == _NL), numbers=np.asarray(numbers, dtype=np.int64))


def _lines_of(data: bytes) -> _Lines:
    plain = _plain_lines(data)
    return plain if plain is not None else _general_lines(data)


def _classify(lines: _Lines) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(vertex, face, deferred)`` line indices: lines that are ``v`` / ``f`` records for sure (the
    kind letter, then a space or tab), and lines that may be one behind leading whitespace or may be
    an error (read per line); all others hold no record."""
    buf, s = lines.buf, lines.starts
    b0 = buf[s]
    b1 = buf[np.minimum(s + 1, len(buf) - 1)]
    vf = (b0 == ord("v")) | (b0 == ord("f"))
    sure = vf & _KIND_END[b1]
    deferred = np.flatnonzero(_MAYBE_INDENTED[b0] | (vf & _KIND_MAYBE[b1]))
    return np.flatnonzero(sure & (b0 == ord("v"))), np.flatnonzero(sure & (b0 == ord("f"))), deferred


def _ranges(starts: np.ndarray, stops: np.ndarray) -> np.ndarray:
    """Concatenation of ``arange(starts[i], stops[i])``."""
    lens = stops - starts
    total = int(lens.sum())
    if total == 0:
        return np.zeros(0, dtype=np.int64)
    offs = np.cumsum(lens) - lens
    return np.arange(total, dtype=np.int64) + np.repeat(starts - offs, lens)


# ---------------------------------------------------------------------------------------------
# blocks of v or f lines
# ---------------------------------------------------------------------------------------------


class _Block:
    """The ``v`` or ``f`` lines ``lines`` (sorted) as one new byte array ``data``, each ending with its
    newline, the kind letter and everything from a ``#`` on blanked: only the numbers remain, and the
    first byte is a space. ``foreign``: the indices into ``lines`` of lines holding a byte outside
    ``allowed`` (bytes, whitespace included); only a block without any has tokens: ``start``/``stop``
    their byte offsets, ``count`` tokens per line."""

    def __init__(self, lines: _Lines, which: np.ndarray, allowed: bytes):
        self.lines = which
        self.data = data = _block_bytes(lines, which)
        self.newlines = newlines = np.flatnonzero(data == _NL)
        data[0] = _SPACE
        data[newlines[:-1] + 1] = _SPACE
        hashes = np.flatnonzero(data == _HASH)
        if len(hashes):
            line = np.searchsorted(newlines, hashes)
            first = np.ones(len(line), dtype=bool)
            first[1:] = line[1:] != line[:-1]
            data[_ranges(hashes[first], newlines[line[first]])] = _SPACE
        self.foreign = np.zeros(0, dtype=np.int64)
        if data.tobytes().translate(None, allowed):      # some byte outside `allowed`: find it
            self.foreign = self.lines_at(np.flatnonzero(~_lut(allowed)[data]))
            return
        self.ws = ws = data <= _SPACE                     # only tab, newline and space are that low
        self.start = np.flatnonzero(np.greater(ws[:-1], ws[1:])) + 1
        self.count = np.diff(np.searchsorted(self.start, newlines), prepend=0)
        self._stop = None

    @property
    def stop(self) -> np.ndarray:
        if self._stop is None:
            self._stop = np.flatnonzero(np.less(self.ws[:-1], self.ws[1:])) + 1
        return self._stop

    def lines_at(self, pos: np.ndarray) -> np.ndarray:
        """Indices into ``lines`` (sorted, distinct) of the lines holding the bytes at ``pos``."""
        if len(pos) == 0:
            return np.zeros(0, dtype=np.int64)
        return _sorted_unique(np.searchsorted(self.newlines, np.sort(pos)))

    def token_of(self, pos: np.ndarray) -> np.ndarray:
        return np.searchsorted(self.start, pos, side="right") - 1


def _sorted_unique(a: np.ndarray) -> np.ndarray:
    keep = np.ones(len(a), dtype=bool)
    keep[1:] = a[1:] != a[:-1]
    return a[keep]


def _block_bytes(lines: _Lines, which: np.ndarray) -> np.ndarray:
    brk = np.flatnonzero(np.diff(which) != 1) + 1
    first = which[np.concatenate([[0], brk])]
    last = which[np.concatenate([brk - 1, [len(which) - 1]])]
    a, b = lines.starts[first], lines.ends[last] + 1
    if len(a) == 1:
        return lines.buf[a[0]:b[0]].copy()
    if len(a) < 64:
        return np.concatenate([lines.buf[x:y] for x, y in zip(a.tolist(), b.tolist())])
    return lines.buf[_ranges(a, b)]


_WS_BYTES = bytes([_TAB, _NL, _SPACE])
_VERTEX_BYTES = bytes(_DIGITS + [_DOT, _PLUS, _MINUS, *_MARKS]) + _WS_BYTES
_FACE_BYTES = bytes(_DIGITS + [_PLUS, _MINUS, _SLASH]) + _WS_BYTES


def _bad_signs(d: np.ndarray, pos: np.ndarray, after_mark_ok: bool) -> np.ndarray:
    """Of the ``+``/``-`` at ``pos``: those not at the start of a token (or, if ``after_mark_ok``, right
    after an exponent mark) or not followed by a digit (or a point, at the start of a number)."""
    p, q = d[pos - 1], d[pos + 1]
    ok = _IS_WS[p] & (_IS_DIGIT[q] | ((q == _DOT) & after_mark_ok))
    if after_mark_ok:
        ok |= _IS_MARK[p] & _IS_DIGIT[q]
    return pos[~ok]


def _bad_number_bytes(block: _Block) -> np.ndarray:
    """Positions in a vertex block whose token is not a decimal number ``[+-]?(D+.?D*|.D+)([eE][+-]?D+)?``
    (the block holds only digits, ``.eE+-`` and whitespace): each sign, point and exponent mark is
    checked against its neighbours, and no token may hold two points, two marks or a point after its
    mark. A block starts with a space and ends with a newline, so every ``pos ± 1`` exists."""
    d = block.data
    bad = []
    sign = np.flatnonzero((d == _PLUS) | (d == _MINUS))
    if len(sign):
        bad.append(_bad_signs(d, sign, after_mark_ok=True))
    dot = np.flatnonzero(d == _DOT)
    if len(dot):
        p, q = d[dot - 1], d[dot + 1]
        ok = (_IS_DIGIT[p] & (_IS_DIGIT[q] | _IS_WS[q] | _IS_MARK[q])) | (
            (_IS_WS[p] | (p == _PLUS) | (p == _MINUS)) & _IS_DIGIT[q])
        bad.append(dot[~ok])
        t = block.token_of(dot)
        bad.append(dot[1:][t[1:] == t[:-1]])                  # two points in one token
    mark = np.flatnonzero((d == _MARKS[0]) | (d == _MARKS[1]))
    if len(mark):
        p, q = d[mark - 1], d[mark + 1]
        bad.append(mark[~((_IS_DIGIT[p] | (p == _DOT)) & (_IS_DIGIT[q] | (q == _PLUS) | (q == _MINUS)))])
        t = block.token_of(mark)
        bad.append(mark[1:][t[1:] == t[:-1]])                # two marks in one token
        if len(dot):   # the first point after each mark, if in the mark's token
            j = np.searchsorted(dot, mark)
            after = dot[np.minimum(j, len(dot) - 1)]
            bad.append(mark[(j < len(dot)) & (after < block.stop[t])])
    return np.concatenate(bad) if bad else np.zeros(0, dtype=np.int64)


def _vertex_lines_to_defer(block: _Block) -> np.ndarray:
    """Indices into ``block.lines`` of the ``v`` lines left to :func:`record_of_line`: a byte that is not
    part of a plain decimal number, a malformed number, fewer than three coordinates."""
    if len(block.foreign):
        return block.foreign
    bad = block.lines_at(_bad_number_bytes(block))
    short = np.flatnonzero(block.count < 3)
    return _sorted_unique(np.sort(np.concatenate([bad, short]))) if len(short) else bad


def _face_lines_to_defer(block: _Block) -> np.ndarray:
    """Indices into ``block.lines`` of the ``f`` lines left to :func:`record_of_line`: a byte that is not
    a digit, sign, ``/`` or whitespace, a token starting with ``/``, a sign not at the start of a token
    or not followed by a digit. Blanks (in place) every token from its first ``/`` on, leaving the
    vertex index."""
    if len(block.foreign):
        return block.foreign
    d = block.data
    bad = [block.start[d[block.start] == _SLASH]]
    slash = np.flatnonzero(d == _SLASH)
    if len(slash):
        t = block.token_of(slash)
        first = np.ones(len(t), dtype=bool)
        first[1:] = t[1:] != t[:-1]
        d[_ranges(slash[first], block.stop[t[first]])] = _SPACE
    sign = np.flatnonzero((d == _PLUS) | (d == _MINUS))
    if len(sign):
        bad.append(_bad_signs(d, sign, after_mark_ok=False))
    return block.lines_at(np.concatenate(bad))


def _parsed(data: np.ndarray, dtype, ntokens: int) -> np.ndarray | None:
    """The numbers of a checked block (numpy's parser: correctly rounded floats, exact integers), or
    None if numpy reads a different number of them than there are tokens."""
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            vals = np.fromstring(data.tobytes(), dtype=dtype, sep=" ")
    except (ValueError, DeprecationWarning):
        return None
    return vals if len(vals) == ntokens else None


def _vertex_chunk(lines: _Lines, which: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(lines read, their (k,3) positions, lines deferred)`` of the ``v`` lines ``which``."""
    block = _Block(lines, which, _VERTEX_BYTES)
    bad = _vertex_lines_to_defer(block)
    if len(bad):
        keep = np.delete(which, bad)
        if len(keep) == 0:
            return keep, np.zeros((0, 3)), which
        kept, V, deferred = _vertex_chunk(lines, keep)
        return kept, V, np.sort(np.concatenate([which[bad], deferred]))
    vals = _parsed(block.data, np.float64, len(block.start))
    if vals is None:
        return np.zeros(0, dtype=np.int64), np.zeros((0, 3)), which
    if np.all(block.count == 3):
        return which, vals.reshape(-1, 3), np.zeros(0, dtype=np.int64)
    first = np.cumsum(block.count) - block.count
    return which, vals[first[:, None] + np.arange(3)], np.zeros(0, dtype=np.int64)


def _face_chunk(lines: _Lines, which: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """``(lines read, their vertex indices as written, indices per line, lines deferred)`` of the ``f``
    lines ``which``."""
    block = _Block(lines, which, _FACE_BYTES)
    bad = _face_lines_to_defer(block)
    vals = None if len(bad) else _parsed(block.data, np.int64, len(block.start))
    if vals is not None and np.any(np.abs(vals) >= _INDEX_LIMIT):
        tok_line = np.repeat(np.arange(len(which)), block.count)
        bad = _sorted_unique(tok_line[np.abs(vals) >= _INDEX_LIMIT])
    if len(bad):
        keep = np.delete(which, bad)
        if len(keep) == 0:
            return keep, np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64), which
        kept, vals, count, deferred = _face_chunk(lines, keep)
        return kept, vals, count, np.sort(np.concatenate([which[bad], deferred]))
    if vals is None:
        return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64), which
    return which, vals, block.count, np.zeros(0, dtype=np.int64)


def _in_chunks(fn, lines: _Lines, which: np.ndarray, size: int, progress=None):
    """``fn(lines, chunk)`` over chunks of ``size`` lines of ``which``, results concatenated part by part
    (``fn`` returns the lines it read first and the lines it deferred last); ``progress(fraction)``
    after each chunk."""
    parts = []
    for s in range(0, len(which), size):
        parts.append(fn(lines, which[s:s + size]))
        if progress is not None:
            progress(min(s + size, len(which)) / len(which))
    if not parts:
        return None
    out = [np.concatenate(p) if len(p) > 1 else p[0] for p in zip(*parts)]
    if len(out[-1]) == 0:
        out[0] = which                   # every line read
    return tuple(out)


# ---------------------------------------------------------------------------------------------
# the file
# ---------------------------------------------------------------------------------------------


def _vertices_before(value, count, nv_line, tokens) -> np.ndarray:
    """The number of vertices defined before the line of each of the face ``tokens``."""
    return nv_line[np.searchsorted(np.cumsum(count), tokens, side="right")]


def _first_bad_face_line(flines, value, count, nv_line) -> tuple[int, int] | None:
    """``(line, index)`` of the first ``f`` line with index 0 or a relative index before the first
    vertex, or None."""
    neg = np.flatnonzero(value < 0)
    bad = np.flatnonzero(value == 0)
    if len(neg):
        bad = np.union1d(bad, neg[value[neg] < -_vertices_before(value, count, nv_line, neg)])
    if len(bad) == 0:
        return None
    t = int(bad[0])
    line = int(np.searchsorted(np.cumsum(count), t, side="right"))
    return int(flines[line]), int(value[t])


def _merge_by_line(lines_a: np.ndarray, a: np.ndarray, lines_b: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Rows of ``a`` (at lines ``lines_a``) and of ``b`` (at ``lines_b``) in line order."""
    if len(lines_b) == 0:
        return a
    order = np.argsort(np.concatenate([lines_a, lines_b]), kind="stable")
    return np.concatenate([a, b])[order]


def _merge_face_lists(lines_a, idx_a, count_a, lines_b, lists_b) -> tuple[np.ndarray, np.ndarray]:
    """The index lists of the face records at lines ``lines_a`` (concatenated ``idx_a``, ``count_a``
    each) and ``lists_b`` (at ``lines_b``), concatenated in line order: ``(indices, counts)``. An index
    beyond int64 points to no vertex: it is clamped, and reported as such by the checks downstream."""
    count_b = np.asarray([len(x) for x in lists_b], dtype=np.int64)
    idx_b = np.asarray([min(i, _HUGE_INDEX) for x in lists_b for i in x], dtype=np.int64)
    idx, count = np.concatenate([idx_a, idx_b]), np.concatenate([count_a, count_b])
    first = np.cumsum(count) - count
    order = np.argsort(np.concatenate([lines_a, np.asarray(lines_b, dtype=np.int64)]), kind="stable")
    return idx[_ranges(first[order], first[order] + count[order])], count[order]


def _kind(text: str) -> str:
    """``"v"``, ``"f"`` or ``""``: the record a line holds (its first token before any ``#``)."""
    tok = text.split("#", 1)[0].split(None, 1)
    return tok[0] if tok and tok[0] in ("v", "f") else ""


def parse_obj(data: bytes, chunk_lines: int = CHUNK_LINES, progress=None) -> ObjRecords:
    """The ``v`` and ``f`` records of an OBJ file's bytes (see the module docstring), parsing
    ``chunk_lines`` lines at a time and calling ``progress(fraction done, what)`` (if given) as it goes;
    raises :class:`ObjLineError` for the first unreadable or invalid record."""
    empty = np.zeros(0, dtype=np.int64)
    report = progress if progress is not None else (lambda fraction, what: None)
    report(0.0, "finding lines")
    lines = _lines_of(data)
    vlines, flines, deferred = _classify(lines)
    share = len(vlines) / max(len(vlines) + 2 * len(flines), 1)     # a face line costs about two vertex lines
    vlines, V, dv = _in_chunks(_vertex_chunk, lines, vlines, chunk_lines,
                               lambda f: report(0.1 + 0.85 * share * f, "reading vertices")) or (
        empty, np.zeros((0, 3)), empty)
    flines, value, count, df = _in_chunks(_face_chunk, lines, flines, chunk_lines,
                                          lambda f: report(0.1 + 0.85 * (share + (1 - share) * f), "reading faces")) or (
        empty, empty, empty, empty)
    deferred = np.sort(np.concatenate([deferred, dv, df]))
    texts = [lines.text(i) for i in deferred.tolist()]
    kinds = np.asarray([_kind(t) for t in texts], dtype="U1")
    vertex_lines = np.sort(np.concatenate([vlines, deferred[kinds == "v"]])) if len(deferred) else vlines
    nv_face = np.searchsorted(vertex_lines, flines)
    first_bad = _first_bad_face_line(flines, value, count, nv_face)
    slow_v, slow_v_lines, slow_f, slow_f_lines, short = [], [], [], [], 0
    for i, text, nv in zip(deferred.tolist(), texts, np.searchsorted(vertex_lines, deferred).tolist()):
        if first_bad is not None and i > first_bad[0]:
            break
        rec = record_of_line(text, lines.number(i), nv)
        if rec is None:
            continue
        if rec[0] == "v":
            slow_v.append(rec[1])
            slow_v_lines.append(i)
        elif rec[0] == "f":
            slow_f.append(rec[1])
            slow_f_lines.append(i)
        else:
            short += 1
    if first_bad is not None:
        line, bad = first_bad
        raise ObjLineError(f"has face index {bad} on line {lines.number(line)} (OBJ counts vertices from 1; "
                           f"{int(np.searchsorted(vertex_lines, line))} are defined before that line)")
    V = _merge_by_line(vlines, V, np.asarray(slow_v_lines, dtype=np.int64),
                       np.asarray(slow_v, dtype=np.float64).reshape(-1, 3))
    idx = value - 1
    neg = np.flatnonzero(value < 0)
    if len(neg):
        idx[neg] = _vertices_before(value, count, nv_face, neg) + value[neg]
    short += int(np.count_nonzero(count < 3))
    keep = count >= 3
    if not keep.all():
        idx, count, flines = idx[np.repeat(keep, count)], count[keep], flines[keep]
    if slow_f:
        idx, count = _merge_face_lists(flines, idx, count, slow_f_lines, slow_f)
    return ObjRecords(V=V, indices=idx, counts=count, short_faces=short)
