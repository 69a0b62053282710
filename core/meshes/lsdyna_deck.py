"""A streaming reader of LS-DYNA keyword decks (.k, .key, .dyn): nodes, shells and solids.

    read_lsdyna_deck(path) -> LsDynaDeck     (coordinates in the deck's own length unit)
    write_lsdyna_deck(path, node_ids, coords, shells=None, solids=None, *, free_format=False)

Keywords read:
 * *NODE: NID, X, Y, Z (TC, RC ignored). Fixed columns 8/16/16/16 (standard), 10/16/16/16 with
   the i10 suffix `%` (`*NODE %`) or `*KEYWORD I10=Y`, 20/20/20/20 with the long suffix `+`
   (`*NODE +`) or `*KEYWORD LONG=Y`. A card containing a comma is free format (comma separated),
   in any block. X, Y and Z must be present (a blank coordinate is refused as a truncated card,
   although LS-DYNA would read it as 0: exports always write them). Fortran `D` exponents read.
 * *ELEMENT_SHELL: EID, PID, N1..N4 (8 columns each; 10 with `%`, 20 with `+`). N4 blank, 0 or
   equal to N3 gives a triangle. Options THICKNESS, BETA, MCID (one extra card per element) and
   OFFSET (one more) are skipped over; other options (COMPOSITE, DOF, ...) are refused.
 * *ELEMENT_SOLID and *ELEMENT_TSHELL: EID, PID, N1..N8 on one card; N5..N8 blank or 0 are taken
   as N4 (a tetrahedron). Degenerate hexahedra (tet N4=N5=..=N8, pentahedron N5=N6, N7=N8,
   pyramid N5=..=N8) are resolved by fea_mesh's face reduction. Option ORTHO (two extra cards)
   is skipped over; the two-card (EID/PID card, then node card) format and other options are
   refused.
 * *INCLUDE: each card is a file name, relative to the including file's folder (then to the
   main deck's folder and the *INCLUDE_PATH / *INCLUDE_PATH_RELATIVE folders); read in place.
   Other *INCLUDE_* variants (TRANSFORM, ...) are refused: they would change the geometry.
 * *END ends the file it is in. `$` starts a comment card; blank cards are ignored.
 * Line-like and point-like elements (*ELEMENT_BEAM, _DISCRETE, _MASS, _SEATBELT, _INERTIA,
   _SPH, _PLOTEL, ...) are skipped with a count in info["skipped"]; any other *ELEMENT_ keyword
   is refused (it may be surface we cannot read). Every other keyword is skipped.

Streaming: cards are gathered CHUNK lines at a time and parsed with numpy (fixed columns are
cut out of a byte array and parsed by one np.fromstring call); no Python object per node
except the line itself while its chunk is pending. Node ids are mapped to row indices with a
vectorised argsort/searchsorted after the whole deck is read.

Errors (InputError naming the file and line): empty deck, no *NODE, no elements, truncated or
unparsable card, duplicate node id, element referencing an undefined node (element and node
ids named), unsupported keyword option, missing include file.
"""
from __future__ import annotations

import re
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import InputError

CHUNK = 65536          # cards parsed per numpy batch

_SKIPPED_ELEMENTS = ("BEAM", "DISCRETE", "MASS", "SEATBELT", "INERTIA", "SPH", "PLOTEL",
                     "BEARING", "DIRECT_MATRIX_INPUT", "GENERALIZED", "LANCZOS")
_SHELL_OPTIONS = {"THICKNESS": 1, "BETA": 1, "MCID": 1, "OFFSET": 1}
_SOLID_OPTIONS = {"ORTHO": 2}
_WIDTHS = {"node": {"std": (8, 16, 16, 16), "i10": (10, 16, 16, 16), "long": (20, 20, 20, 20)},
           "elem": {"std": 8, "i10": 10, "long": 20}}


@dataclass
class LsDynaDeck:
    node_ids: np.ndarray      # (n,) int64, sorted ascending
    coords: np.ndarray        # (n, 3) float64, deck units, row i is node node_ids[i]
    shells: np.ndarray        # (s, 4) int64 row indices into coords; triangles have n4 == n3
    shell_ids: np.ndarray     # (s,) int64 element ids
    solids: np.ndarray        # (v, 8) int64 row indices into coords (LS-DYNA node order)
    solid_ids: np.ndarray     # (v,) int64
    files: list = field(default_factory=list)       # main deck then includes, in read order
    info: dict = field(default_factory=dict)


class _State:
    def __init__(self, main: Path):
        self.main = main
        self.fmt = "std"
        self.node_ids, self.node_xyz = [], []
        self.shell_ids, self.shell_nodes = [], []
        self.solid_ids, self.solid_nodes = [], []
        self.skipped: dict[str, int] = {}
        self.files: list[Path] = []
        self.search_dirs: list[Path] = []
        self.keywords = 0
        self.cards = 0


def _parse_keyword(line: str, state: _State) -> tuple[str, str]:
    """'*NODE %' -> ('NODE', 'i10'); '*ELEMENT_SHELL+' -> ('ELEMENT_SHELL', 'long')."""
    text = line[1:].split("$", 1)[0].strip()
    head, _, rest = text.partition(" ")
    head = head.upper()
    fmt = state.fmt
    if head.endswith("%"):
        head, fmt = head[:-1], "i10"
    elif head.endswith("+"):
        head, fmt = head[:-1], "long"
    elif head.endswith("-"):
        head, fmt = head[:-1], "std"
    rest = rest.strip().upper()
    if rest.startswith("%"):
        fmt = "i10"
    elif rest.startswith("+"):
        fmt = "long"
    elif rest.startswith("-"):
        fmt = "std"
    if head == "KEYWORD":
        if re.search(r"LONG\s*=\s*Y", rest):
            state.fmt = fmt = "long"
        elif re.search(r"I10\s*=\s*Y", rest):
            state.fmt = fmt = "i10"
    return head, fmt


def _fail(path, lineno, what, line=None, fix=None):
    where = f"line {lineno}: " if lineno is not None else ""
    if isinstance(line, bytes):
        line = line.decode("latin-1")
    shown = f" (card: {line.rstrip()[:100]!r})" if line is not None else ""
    raise InputError(f"{where}{what}{shown}", path=path, fix=fix)


def _parse_cards(lines, linenos, widths, names, n_required, path, keyword) -> np.ndarray:
    """(n, len(widths)) float64 from fixed-column or comma-separated cards. Fields after the
    first n_required may be blank (read as 0)."""
    nf = len(widths)
    out = np.zeros((len(lines), nf))
    comma = [i for i, s in enumerate(lines) if b"," in s] if b"," in b"".join(lines) else []
    fixed = range(len(lines))
    if comma:
        cset = set(comma)
        fixed = [i for i in range(len(lines)) if i not in cset]
        for i in comma:
            parts = [p.strip().decode("latin-1") for p in lines[i].split(b",")]
            parts += [""] * (nf - len(parts))
            for k in range(nf):
                if parts[k] == "":
                    if k < n_required:
                        _fail(path, linenos[i], f"*{keyword} card truncated: field {names[k]} "
                              f"missing", lines[i])
                    continue
                try:
                    out[i, k] = float(parts[k].replace("D", "E").replace("d", "e"))
                except ValueError:
                    _fail(path, linenos[i], f"*{keyword} field {names[k]} is not a number: "
                          f"{parts[k]!r}", lines[i])
    if len(fixed) == 0:
        return out
    fixed = np.asarray(fixed)
    W = int(sum(widths))
    sub = lines if len(fixed) == len(lines) else [lines[i] for i in fixed]
    lengths = set(map(len, sub))
    if len(lengths) == 1 and min(lengths) >= W:          # exported decks: one card length
        L = lengths.pop()
        arr = np.frombuffer(b"".join(sub), np.uint8).reshape(len(sub), L)[:, :W]
    else:
        arr = np.frombuffer(b"".join([s[:W].ljust(W) for s in sub]), np.uint8).reshape(len(sub), W)
    arr = np.where(arr == 9, 32, arr).astype(np.uint8) if (arr == 9).any() else arr   # tabs
    buf = np.full((len(sub), W + nf), 32, np.uint8)
    start = 0
    for k, w in enumerate(widths):
        col = arr[:, start:start + w]
        blank = (col == 32).all(1)
        if blank.any():
            if k < n_required:
                i = fixed[int(np.argmax(blank))]
                _fail(path, linenos[i], f"*{keyword} card truncated: field {names[k]} (columns "
                      f"{start + 1}-{start + w}) is blank", lines[i],
                      fix="a fixed-format card needs every field in its columns; the file may be cut short")
        buf[:, start + k:start + k + w] = col
        buf[blank, start + k + w - 1] = ord("0")
        start += w
    buf[(buf == ord("D")) | (buf == ord("d"))] = ord("E")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        vals = np.fromstring(buf.tobytes(), dtype=np.float64, sep=" ")
    if vals.size != len(sub) * nf:
        _find_bad_field(lines, linenos, fixed, widths, names, path, keyword)
    out[fixed] = vals.reshape(len(sub), nf)
    return out


def _find_bad_field(lines, linenos, fixed, widths, names, path, keyword):
    for i in fixed:
        s, start = lines[i], 0
        for k, w in enumerate(widths):
            text = s[start:start + w].decode("latin-1").strip()
            start += w
            if text == "":
                continue
            try:
                float(text.replace("D", "E").replace("d", "e"))
                if " " in text:
                    raise ValueError
            except ValueError:
                _fail(path, linenos[i], f"*{keyword} field {names[k]} is not a number: {text!r}",
                      s, fix="fixed-format fields must stay inside their columns")
    _fail(path, None, f"*{keyword} cards could not be parsed")


def _as_ids(vals, lines, linenos, names, path, keyword, positive=True):
    ids = vals.astype(np.int64)
    bad = (ids != vals) | ((ids <= 0) if positive else (ids < 0))
    if bad.any():
        r, c = np.argwhere(bad)[0]
        _fail(path, linenos[r], f"*{keyword} field {names[c]} must be a positive integer, "
              f"got {vals[r, c]!r}", lines[r])
    return ids


class _Block:
    def __init__(self, kind, keyword, fmt, per_card, path, state):
        self.kind, self.keyword, self.fmt = kind, keyword, fmt
        self.per_card = per_card        # cards per element (extra option cards skipped)
        self.path, self.state = path, state
        self.lines, self.linenos = [], []
        self.limit = CHUNK * per_card

    def add_many(self, lines, first_lineno):
        numbers = np.arange(first_lineno, first_lineno + len(lines))
        if any(map(bytes.isspace, lines)):               # blank cards are ignored
            keep = [k for k, b in enumerate(lines) if not b.isspace()]
            lines, numbers = [lines[k] for k in keep], numbers[keep]
        self.lines.extend(lines)
        self.linenos.append(numbers)
        while len(self.lines) >= self.limit:
            self.flush(count=self.limit)

    def flush(self, final=False, count=None):
        linenos = np.concatenate(self.linenos) if self.linenos else np.zeros(0, np.int64)
        if count is None or count >= len(self.lines):
            lines, self.lines, self.linenos = self.lines, [], []
        else:
            lines, self.lines = self.lines[:count], self.lines[count:]
            linenos, rest = linenos[:count], linenos[count:]
            self.linenos = [rest]
        if final and len(lines) % self.per_card:
            _fail(self.path, linenos[-1], f"*{self.keyword} ends inside an element: "
                  f"{self.per_card} cards per element expected", lines[-1],
                  fix="the file may be cut short")
        if not lines:
            return
        if self.per_card > 1:
            lines, linenos = lines[::self.per_card], linenos[::self.per_card]
        st = self.state
        st.cards += len(lines)
        if self.kind == "node":
            names = ("NID", "X", "Y", "Z")
            v = _parse_cards(lines, linenos, _WIDTHS["node"][self.fmt], names, 4, self.path, self.keyword)
            st.node_ids.append(_as_ids(v[:, :1], lines, linenos, names, self.path, self.keyword)[:, 0])
            st.node_xyz.append(v[:, 1:])
        elif self.kind == "shell":
            names = ("EID", "PID", "N1", "N2", "N3", "N4")
            v = _parse_cards(lines, linenos, (_WIDTHS["elem"][self.fmt],) * 6, names, 5,
                             self.path, self.keyword)
            ids = _as_ids(v, lines, linenos, names, self.path, self.keyword, positive=False)
            n = ids[:, 2:]
            n[n[:, 3] == 0, 3] = n[n[:, 3] == 0, 2]
            self._check_nonzero(ids, names, lines, linenos, 5)
            st.shell_ids.append(ids[:, 0])
            st.shell_nodes.append(n)
        else:
            names = ("EID", "PID") + tuple(f"N{k}" for k in range(1, 9))
            v = _parse_cards(lines, linenos, (_WIDTHS["elem"][self.fmt],) * 10, names, 6,
                             self.path, self.keyword)
            if v.shape[0] and (v[:, 2:] == 0).all(1).any():
                i = int(np.argmax((v[:, 2:] == 0).all(1)))
                _fail(self.path, linenos[i], f"*{self.keyword}: two-card element format (EID/PID "
                      "card, then a node card) is not supported", lines[i],
                      fix="write solids with EID, PID, N1..N8 on one card")
            ids = _as_ids(v, lines, linenos, names, self.path, self.keyword, positive=False)
            self._check_nonzero(ids, names, lines, linenos, 6)
            n = ids[:, 2:]
            for k in range(4, 8):
                z = n[:, k] == 0
                n[z, k] = n[z, 3]
            st.solid_ids.append(ids[:, 0])
            st.solid_nodes.append(n)

    def _check_nonzero(self, ids, names, lines, linenos, upto):
        bad = ids[:, :upto] <= 0
        bad[:, 1] = ids[:, 1] < 0
        if bad.any():
            r, c = np.argwhere(bad)[0]
            _fail(self.path, linenos[r], f"*{self.keyword} field {names[c]} must be positive, "
                  f"got {ids[r, c]}", lines[r])


class _IncludeBlock:
    def __init__(self, keyword, path, state, depth, relative_dirs=False, paths_only=False):
        self.keyword, self.path, self.state, self.depth = keyword, path, state, depth
        self.paths_only, self.relative_dirs = paths_only, relative_dirs
        self.lines = []

    def add_many(self, lines, first_lineno):
        self.lines += [(b.decode("latin-1").strip(), first_lineno + k) for k, b in enumerate(lines)]

    def flush(self, final=False):
        for name, lineno in self.lines:
            if not name:
                continue
            if self.paths_only:
                p = Path(name)
                if not p.is_absolute():
                    p = (self.path.parent if self.relative_dirs else self.state.main.parent) / p
                self.state.search_dirs.append(p)
                continue
            target = _resolve_include(name, self.path, self.state)
            if target is None:
                _fail(self.path, lineno, f"*INCLUDE file {name!r} not found",
                      fix="include paths are taken relative to the including file's folder")
            _read_file(target, self.state, self.depth + 1)
        self.lines = []


def _resolve_include(name, including: Path, state: _State):
    p = Path(name)
    if p.is_absolute():
        return p if p.is_file() else None
    for d in [including.parent, state.main.parent, *state.search_dirs]:
        if (d / p).is_file():
            return d / p
    return None


def _make_block(keyword, fmt, path, state, depth, lineno, line):
    if keyword == "NODE":
        return _Block("node", keyword, fmt, 1, path, state)
    if keyword.startswith("ELEMENT_"):
        name = keyword[len("ELEMENT_"):]
        for base, kind, options in (("SHELL", "shell", _SHELL_OPTIONS), ("SOLID", "solid", _SOLID_OPTIONS),
                                    ("TSHELL", "solid", {})):
            if name == base or name.startswith(base + "_"):
                extra = 1
                for opt in name[len(base):].split("_")[1:]:
                    if opt not in options:
                        _fail(path, lineno, f"*{keyword}: option {opt} is not supported", line,
                              fix=f"supported: plain *ELEMENT_{base}" +
                              (f" and options {', '.join(options)}" if options else ""))
                    extra += options[opt]
                return _Block(kind, keyword, fmt, extra, path, state)
        if name.startswith(_SKIPPED_ELEMENTS):
            return ("skip", keyword)
        _fail(path, lineno, f"unsupported element keyword *{keyword}", line,
              fix="only *ELEMENT_SHELL, *ELEMENT_SOLID and *ELEMENT_TSHELL carry canopy surface; "
                  "line and point elements (BEAM, DISCRETE, MASS, ...) are skipped")
    if keyword == "INCLUDE":
        return _IncludeBlock(keyword, path, state, depth)
    if keyword in ("INCLUDE_PATH", "INCLUDE_PATH_RELATIVE"):
        return _IncludeBlock(keyword, path, state, depth, relative_dirs=keyword.endswith("RELATIVE"),
                             paths_only=True)
    if keyword.startswith("INCLUDE"):
        _fail(path, lineno, f"*{keyword} is not supported (it may transform or renumber the "
              "included model)", line, fix="use plain *INCLUDE, or merge the file")
    return None


READ_BYTES = 8 << 20     # the file is read this many bytes at a time


def _read_file(path: Path, state: _State, depth: int = 0):
    """Streams the file in READ_BYTES pieces; lines are classified with numpy (first byte
    '*' keyword, '$' comment, empty) and the runs of cards between them go to the open block."""
    if depth > 20:
        _fail(path, None, "*INCLUDE nested more than 20 deep (an include cycle?)")
    if not path.is_file():
        raise InputError("LS-DYNA deck not found", path=path)
    state.files.append(path)
    block = None
    base = 1                      # line number of the piece's first line
    carry = b""

    def feed(run, first):
        if block is None or not run:
            return
        if isinstance(block, tuple):
            state.skipped[block[1]] = state.skipped.get(block[1], 0) + len(run)
        else:
            block.add_many(run, first)

    ended = False
    with open(path, "rb") as f:
        while not ended:
            data = f.read(READ_BYTES)
            eof = not data
            buf = carry + data
            if eof:
                body, carry = buf, b""
                if not body:
                    break
                if not body.endswith(b"\n"):
                    body += b"\n"
            else:
                cut = buf.rfind(b"\n")
                if cut < 0:
                    carry = buf
                    continue
                body, carry = buf[:cut + 1], buf[cut + 1:]
            if b"\r" in body:
                body = body.replace(b"\r", b"")
            lines = body.split(b"\n")
            lines.pop()                                    # after the final newline
            arr = np.frombuffer(body, np.uint8)
            starts = np.concatenate([[0], np.flatnonzero(arr == 10)[:-1] + 1])
            first = arr[starts]
            special = np.flatnonzero((first == 42) | (first == 36) | (first == 10))
            prev = 0
            for i in special.tolist():
                feed(lines[prev:i], base + prev)
                prev = i + 1
                if first[i] != 42:
                    continue
                if block is not None and not isinstance(block, tuple):
                    block.flush(final=True)
                block = None
                state.keywords += 1
                line = lines[i].decode("latin-1")
                keyword, fmt = _parse_keyword(line, state)
                if keyword == "END":
                    ended = True
                    break
                block = _make_block(keyword, fmt, path, state, depth, base + i, line)
            if not ended:
                feed(lines[prev:], base + prev)
            base += len(lines)
            if eof:
                break
    if block is not None and not isinstance(block, tuple):
        block.flush(final=True)


def read_lsdyna_deck(path: str | Path) -> LsDynaDeck:
    path = Path(path)
    if not path.is_file():
        raise InputError("LS-DYNA deck not found", path=path)
    if path.stat().st_size == 0:
        raise InputError("the LS-DYNA deck is empty", path=path)
    state = _State(path)
    _read_file(path, state)
    if not state.node_ids:
        raise InputError("no *NODE cards in the LS-DYNA deck" +
                         (" (no keywords at all: is this a keyword deck?)" if state.keywords == 0 else ""),
                         path=path)
    ids = np.concatenate(state.node_ids)
    xyz = np.concatenate(state.node_xyz)
    order = np.argsort(ids, kind="stable")
    ids, xyz = ids[order], xyz[order]
    dup = np.flatnonzero(ids[1:] == ids[:-1])
    if dup.size:
        raise InputError(f"node id {int(ids[dup[0]])} is defined more than once "
                         f"({dup.size} duplicate ids)", path=path)

    def mapped(chunks, eid_chunks, width, what):
        if not chunks:
            return np.zeros((0, width), np.int64), np.zeros(0, np.int64)
        nodes, eids = np.concatenate(chunks), np.concatenate(eid_chunks)
        pos = np.searchsorted(ids, nodes)
        pos_c = np.minimum(pos, len(ids) - 1)
        bad = ids[pos_c] != nodes
        if bad.any():
            r, c = np.argwhere(bad)[0]
            raise InputError(f"{what} element {int(eids[r])} references node {int(nodes[r, c])}, "
                             f"which no *NODE card defines ({int(bad.any(1).sum())} elements affected)",
                             path=path, fix="the deck may be incomplete: check its *INCLUDE files")
        return pos_c, eids

    shells, shell_ids = mapped(state.shell_nodes, state.shell_ids, 4, "*ELEMENT_SHELL")
    solids, solid_ids = mapped(state.solid_nodes, state.solid_ids, 8, "*ELEMENT_SOLID")
    if len(shells) + len(solids) == 0:
        skipped = ", ".join(f"*{k} ({n} cards)" for k, n in state.skipped.items())
        raise InputError("the LS-DYNA deck has no *ELEMENT_SHELL or *ELEMENT_SOLID elements" +
                         (f"; skipped {skipped}" if skipped else ""), path=path)
    info = {"format": "lsdyna", "nodes": len(ids), "shells": len(shells), "solids": len(solids),
            "skipped": dict(state.skipped), "files": [str(p) for p in state.files],
            "cards": state.cards}
    return LsDynaDeck(node_ids=ids, coords=xyz, shells=shells, shell_ids=shell_ids, solids=solids,
                      solid_ids=solid_ids, files=list(state.files), info=info)


def write_lsdyna_deck(path, node_ids, coords, shells=None, solids=None, *, free_format=False,
                      title="ChuteScope") -> Path:
    """A small deck writer (tests, benchmark): shells (s, 3|4) and solids (v, 8) as node IDS,
    element ids 1.. in order, part 1. Fixed columns 8/16/16/16 unless free_format."""
    path = Path(path)
    node_ids = np.asarray(node_ids, np.int64)
    coords = np.asarray(coords, np.float64)
    with open(path, "w", encoding="ascii", newline="\n") as f:
        f.write(f"*KEYWORD\n*TITLE\n{title}\n*NODE\n")
        if free_format:
            np.savetxt(f, np.column_stack([node_ids, coords]), fmt=["%d", "%.17g", "%.17g", "%.17g"],
                       delimiter=",")
        else:
            rec = np.empty(len(node_ids), dtype=[("i", np.int64), ("x", "f8"), ("y", "f8"), ("z", "f8")])
            rec["i"], rec["x"], rec["y"], rec["z"] = node_ids, coords[:, 0], coords[:, 1], coords[:, 2]
            np.savetxt(f, rec, fmt="%8d%16.9e%16.9e%16.9e")
        eid = 1
        for kw, els in (("*ELEMENT_SHELL", shells), ("*ELEMENT_SOLID", solids)):
            if els is None or len(els) == 0:
                continue
            els = np.asarray(els, np.int64)
            if els.shape[1] == 3:
                els = np.column_stack([els, els[:, 2]])
            block = np.column_stack([np.arange(eid, eid + len(els)), np.ones(len(els), np.int64), els])
            eid += len(els)
            f.write(kw + "\n")
            np.savetxt(f, block, fmt="%d" if free_format else "%8d",
                       delimiter="," if free_format else "")
        f.write("*END\n")
    return path
