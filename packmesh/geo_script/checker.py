"""The ``.geo`` checker: every token of a script (and of the scripts it includes) against the
allow-list, the file names of ``Include``/``Merge``, and gmsh's line and block readers."""

from __future__ import annotations

import bisect
import re
from pathlib import Path

from ..errors import GeometryError, UnsafeGeometryError
from .allow_list import (
    ALLOWED_KEYWORDS,
    ALLOWED_STRING_OPTIONS,
    CAD_SUFFIXES,
    COMMAND_REASON,
    DEFINE_ATTRIBUTES,
    FILE_COMMANDS,
    GEO_SUFFIXES,
    MAX_NESTING,
    MESH_SUFFIXES,
    OPTION_CATEGORIES,
    REFUSED_CATEGORIES,
    REFUSED_KEYWORD_REASON,
    REFUSED_NUMBER_OPTIONS,
    STRING_KEYWORDS,
    STRING_OPTIONS,
    SUSPECT_OPTION_RE,
)
from .lexer import Token, refusal, tokenize
from .skipper import skip_end


class _Checker:
    def __init__(self, path: Path, root: Path, done: set[Path], stack: list[Path]):
        self.path, self.root, self.done, self.stack = path, root, done, stack
        self.where = str(path)
        # one character a byte, as gmsh counts them (its string limit is in bytes)
        self.text = path.read_bytes().decode("latin-1")
        self.all = tokenize(self.text, self.where)
        self.code = [t for t in self.all if t.kind != "comment"]
        self.index = {id(t): k for k, t in enumerate(self.code)}
        self.starts = [t.start for t in self.all]
        # work the block-skipper model may do in all (see skip_end): linear in the file's size
        self.budget = [6 * len(self.text) + 200_000]

    def fail(self, tok: Token, reason: str) -> UnsafeGeometryError:
        return refusal(self.where, tok.line, tok.text, reason)

    def at(self, k: int) -> Token | None:
        return self.code[k] if 0 <= k < len(self.code) else None

    def is_op(self, k: int, *ops: str) -> bool:
        t = self.at(k)
        return t is not None and t.kind in ("op", "end") and t.text in ops

    def closing(self, k: int) -> int:
        """Index of the bracket closing the one at ``k``."""
        pairs = {"(": ")", "[": "]", "{": "}"}
        opener, depth = self.code[k].text, 0
        for j in range(k, len(self.code)):
            t = self.code[j]
            if t.kind == "op" and t.text == opener:
                depth += 1
            elif t.kind == "op" and t.text == pairs[opener]:
                depth -= 1
                if depth == 0:
                    return j
        raise self.fail(self.code[k], "the bracket is never closed")

    def line_rest_blank(self, tok: Token, what: str) -> None:
        """Only blanks or a ``//`` comment may follow ``tok`` on its line (gmsh goes on at the next line)."""
        k = bisect.bisect_left(self.starts, tok.end)
        if k == len(self.all):
            return
        t = self.all[k]
        gap = self.text[tok.end : t.start]
        if "\n" in gap or (t.kind == "comment" and t.text.startswith("//")):
            return
        raise refusal(self.where, t.line, t.text, f"nothing may follow {what} on its line (gmsh resumes at the "
                    "next line there)")

    def inside_token(self, pos: int) -> Token | None:
        """The token that has ``pos`` strictly inside it, if any."""
        k = bisect.bisect_left(self.starts, pos) - 1
        return self.all[k] if k >= 0 and self.all[k].start < pos < self.all[k].end else None

    def check_file_shape(self) -> None:
        """Refuse the two layouts in which gmsh's line reader and its lexer disagree."""
        lone_cr = re.search(r"\r(?!\n)", self.text)
        if lone_cr:
            line = self.text.count("\n", 0, lone_cr.start()) + 1
            raise refusal(self.where, line, "\\r", "a carriage return without a line feed (gmsh's line reader ends "
                        "a line there, its comments do not)")
        if self.all:
            last = self.all[-1]
            if "\n" not in self.text[last.end :] and "\n" not in last.text[-1:]:
                raise refusal(self.where, last.line, last.text, "the file must end with a line break (on a last "
                            "line without one, gmsh's block skipper stops at once)")

    def check_skip(self, tok: Token, skip: str | None, until: str, until2: str | None = None, sub2: int = 0) -> None:
        """gmsh may pass over the block after ``tok`` with its character scanner: it must stop on code."""
        starts = [tok.end]
        k = self.index[id(tok)]
        if k + 1 < len(self.code):
            starts.append(self.code[k + 1].end)  # in case the parser has read one token ahead
        for s in starts:
            stop = skip_end(self.text, s, skip, until, until2, sub2, self.budget)
            if stop < 0:
                raise self.fail(tok, "too many or too long unclosed blocks to check in reasonable time")
            inside = self.inside_token(stop)
            if inside is not None:
                raise self.fail(inside, f"gmsh's block skipper (started after '{tok.text}' on line {tok.line}) "
                                "would stop inside this token, and gmsh would read the rest of it as code")

    def check(self) -> None:
        self.check_file_shape()
        code = self.code
        define_end = -1
        depth = 0
        for k, tok in enumerate(code):
            nxt = self.at(k + 1)
            if tok.kind == "keyword" and tok.text in ("If", "For"):
                depth += 1
                if depth > MAX_NESTING:
                    raise self.fail(tok, f"more than {MAX_NESTING} nested If/For blocks (gmsh's own limit)")
            elif tok.kind == "keyword" and tok.text in ("EndIf", "EndFor"):
                depth = max(0, depth - 1)
            if k > define_end and tok.kind == "keyword" and tok.text in ("DefineConstant", "DefineNumber",
                                                                          "DefineString"):
                if self.is_op(k + 1, "["):
                    define_end = self.closing(k + 1)
                elif tok.text == "DefineConstant":
                    raise self.fail(tok, "expected '[' after DefineConstant")
            if tok.kind == "keyword":
                self.keyword(k, tok, nxt, k < define_end)
            elif tok.kind == "ident":
                self.ident(k, tok, nxt, k < define_end)

    def keyword(self, k: int, tok: Token, nxt: Token | None, in_define: bool) -> None:
        word = tok.text
        if word not in ALLOWED_KEYWORDS:
            reason = REFUSED_KEYWORD_REASON.get(word, "is not on packmesh's allow-list of geometry statements")
            raise self.fail(tok, reason)
        if word in ("Printf", "Sprintf"):
            if not self.is_op(k + 1, "("):
                raise self.fail(tok, f"expected '(' after {word}")
            close = self.closing(k + 1)
            if self.is_op(close + 1, ">", ">>"):
                raise self.fail(self.code[close + 1], f"{word}(...) {self.code[close + 1].text} writes a file")
        elif word in ("Macro", "Function"):
            if in_define:
                raise self.fail(tok, "a ONELAB 'Macro' attribute makes ONELAB run an action")
            if nxt is None or nxt.kind not in ("ident", "string"):
                raise self.fail(tok, "a macro needs a literal name")
            self.line_rest_blank(nxt, f"'{word} {nxt.text}'")
            self.check_skip(nxt, None, "Return")
        elif word == "Call":
            end = self.at(k + 2)
            if nxt is None or nxt.kind not in ("ident", "string") or end is None or end.kind != "end":
                raise self.fail(tok, "Call needs a literal macro name followed by ';'")
            self.line_rest_blank(end, "'Call'")
        elif word == "For":
            if self.is_op(k + 1, "("):
                close = self.closing(k + 1)
            elif nxt is not None and nxt.kind == "ident" and self.is_op(k + 3, "{"):
                close = self.closing(k + 3)
            else:
                raise self.fail(tok, "expected 'For (a:b)' or 'For i In {a:b}'")
            self.line_rest_blank(self.code[close], "a For header")
            self.check_skip(self.code[close], "For", "EndFor")
        elif word in ("If", "ElseIf"):
            if not self.is_op(k + 1, "("):
                raise self.fail(tok, f"expected '(' after {word}")
            close = self.code[self.closing(k + 1)]
            self.check_skip(close, "If", "EndIf", "ElseIf", 4)
            if word == "ElseIf":
                self.check_skip(close, "If", "EndIf")
        elif word == "Else":
            self.check_skip(tok, "If", "EndIf")
        elif word in ("EndFor", "Return"):
            self.line_rest_blank(tok, f"'{word}'")
        elif word == "Delete":
            self.delete(k, tok, nxt)
        elif word == "ShapeFromFile":
            name = self.at(k + 2)
            if not (self.is_op(k + 1, "(") and name is not None and name.kind == "string" and self.is_op(k + 3, ")")):
                raise self.fail(tok, "ShapeFromFile needs a literal file name")
            self.included(name, CAD_SUFFIXES, "ShapeFromFile")

    def delete(self, k: int, tok: Token, nxt: Token | None) -> None:
        if nxt is None:
            raise self.fail(tok, "Delete needs something to delete")
        if nxt.kind == "end" or self.is_op(k + 1, "{") or (nxt.kind == "keyword" and nxt.text == "Field"):
            return
        if nxt.kind == "ident":
            after = self.at(k + 2)
            if nxt.text == "Embedded" and self.is_op(k + 2, "{"):
                return
            if after is not None and after.kind == "end" and nxt.text not in ("Options", "View", "Views"):
                return  # Delete Physicals; Delete Meshes; Delete <variable>;
        raise self.fail(nxt, "only entities, Field[..], Physicals, Meshes, Model, Variables or a variable may be "
                             "deleted")

    def ident(self, k: int, tok: Token, nxt: Token | None, in_define: bool) -> None:
        word = tok.text
        prev = self.at(k - 1)
        if self.is_option_name(k):
            return  # checked with its category
        if word in FILE_COMMANDS:
            self.file_command(k, tok, nxt)
            return
        if word in REFUSED_CATEGORIES:
            raise self.fail(tok, REFUSED_CATEGORIES[word])
        if nxt is not None and nxt.kind == "op" and nxt.text == ".":
            self.option(k, tok)
            return
        if word in OPTION_CATEGORIES:
            if word == "Mesh":
                raise self.fail(tok, "meshes inside the script (packmesh meshes the geometry itself)")
            raise self.fail(tok, f"expected an option name after '{word}.'")
        if word in COMMAND_REASON:
            raise self.fail(tok, COMMAND_REASON[word])
        if word == "Background":
            if not (nxt is not None and nxt.kind == "keyword" and nxt.text == "Field"):
                raise self.fail(tok, "only 'Background Field = n;' is allowed")
            return
        if in_define and prev is not None and prev.kind == "op" and prev.text == "," and nxt is not None and not (
            nxt.kind in ("op", "end") and nxt.text in (",", "}", "]", ")", ";", "=")
        ):
            if word not in DEFINE_ATTRIBUTES:
                raise self.fail(tok, "is not an allowed ONELAB parameter attribute")
            return
        if nxt is not None and (nxt.kind == "string" or (nxt.kind == "keyword" and nxt.text in STRING_KEYWORDS)):
            raise self.fail(tok, "is not a command packmesh allows (a name followed by a string runs a command)")

    def is_option_name(self, k: int) -> bool:
        """Whether code[k] is the name in ``General.X``, ``Mesh.Color.X``, ... (a known category before it)."""
        if not self.is_op(k - 1, "."):
            return False
        head = self.at(k - 2)
        if head is None:
            return False
        if head.kind == "ident" and head.text in OPTION_CATEGORIES:
            return True
        return head.kind == "keyword" and head.text == "Color" and self.is_option_name(k - 2)

    def option(self, k: int, tok: Token) -> None:
        category = tok.text
        name = self.at(k + 2)
        if category not in OPTION_CATEGORIES:
            raise self.fail(tok, "only General.*, Geometry.* and Mesh.* options are allowed")
        if name is None or name.kind not in ("ident", "keyword"):
            raise self.fail(tok, "expected an option name")
        full = f"{category}.{name.text}"
        if name.text == "Color":
            return  # Category.Color.Item = colour
        if (category, name.text) in REFUSED_NUMBER_OPTIONS:
            raise refusal(self.where, tok.line, full, REFUSED_NUMBER_OPTIONS[(category, name.text)])
        if name.text in STRING_OPTIONS[category] and (category, name.text) not in ALLOWED_STRING_OPTIONS:
            raise refusal(self.where, tok.line, full, "string options name files, fonts or programs")
        if SUSPECT_OPTION_RE.search(name.text) and (category, name.text) not in ALLOWED_STRING_OPTIONS:
            raise refusal(self.where, tok.line, full, "the option deals with files, programs or the network")

    def file_command(self, k: int, tok: Token, nxt: Token | None) -> None:
        end = self.at(k + 2)
        if nxt is None or nxt.kind != "string" or nxt.text[0] != '"' or end is None or end.kind != "end":
            raise self.fail(tok, f"{tok.text} needs a literal double-quoted file name followed by ';'")
        if nxt.line != tok.line:
            raise self.fail(tok, f"{tok.text} and its file name must be on one line")
        self.line_rest_blank(end, f"'{tok.text}'")
        if tok.text == "Include":
            self.included(nxt, GEO_SUFFIXES, "Include")
        else:
            self.included(nxt, GEO_SUFFIXES | CAD_SUFFIXES | MESH_SUFFIXES, tok.text)

    def included(self, name_tok: Token, suffixes: set[str], what: str) -> None:
        name = name_tok.value
        bad = (
            not name
            or name.startswith(("/", "\\", "~"))
            or re.match(r"[A-Za-z]:", name)
            or any(part == ".." for part in re.split(r"[\\/]", name))
            or any(ch < " " for ch in name)
        )
        if bad:
            raise self.fail(name_tok, f"{what} of an absolute path, '..' or an empty name (only files in the "
                                      "input's folder may be read)")
        target = self.path.parent / name
        suffix = Path(name).suffix
        if suffix not in suffixes:
            allowed = ", ".join(sorted(suffixes))
            raise self.fail(name_tok, f"{what} of a '{suffix}' file (gmsh may run it as a script); allowed: {allowed}")
        resolved = target.resolve()
        if not resolved.is_relative_to(self.root):
            raise self.fail(name_tok, f"{what} of a file outside the input's folder")
        if not resolved.is_file():
            raise GeometryError(f"{self.where}:{name_tok.line}: {what} '{name}': no such file")
        if suffix in GEO_SUFFIXES:
            if resolved in self.stack:
                raise self.fail(name_tok, f"{what} cycle: '{name}' includes itself (gmsh would recurse without end)")
            _check_file(resolved, self.root, self.done, self.stack)
        elif suffix == ".msh":
            with resolved.open("rb") as fh:
                head = fh.read(16)
            if not head.startswith((b"$MeshFormat", b"$NOD")):
                raise self.fail(name_tok, f"{what} of a .msh file that is not a gmsh mesh (gmsh would read it as a "
                                          "script)")


def _check_file(path: Path, root: Path, done: set[Path], stack: list[Path]) -> None:
    if path in done:
        return  # included twice, not in a cycle: checked already
    try:
        checker = _Checker(path, root, done, stack + [path])
    except OSError as exc:
        raise GeometryError(f"{path}: cannot read ({exc.strerror})") from exc
    checker.check()
    done.add(path)


def check(path: Path, trust: bool = False) -> None:
    """Refuse a ``.geo`` script, or a file it includes, that is not on the allow-list.

    Raises UnsafeGeometryError naming the file, line and token, and why; GeometryError if an
    included file is missing or unreadable. ``trust`` skips the check (the caller says so).

    Args:
        path: the ``.geo`` script.
        trust: the user vouches for the script; nothing is checked.
    """
    if trust:
        return
    path = Path(path).resolve()
    _check_file(path, path.parent, set(), [])
