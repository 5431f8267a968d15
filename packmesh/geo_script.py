"""A default-deny check of gmsh ``.geo`` scripts, run before gmsh sees the file.

gmsh's script language can run programs (``SystemCall``), write files (``Save``, ``Printf > f``,
``CreateDir``), end the process (``Exit``) and build any command name from a string (``S2N``).
:func:`check` tokenizes a script exactly as gmsh's lexer (``src/parser/Gmsh.l``) does and accepts
it only if every token is on an allow-list of what a geometry needs. ``Include``/``Merge`` are
followed: a literal, double-quoted name inside the input's folder with a CAD, mesh or ``.geo``
suffix; an included script is itself checked.

Two features of gmsh's reader make it read some text differently from its own lexer, and both
are closed here:

* ``For``, ``Macro``/``Call``, ``Include``/``Merge`` remember and restore the *file position*,
  which gmsh reads line by line: after ``EndFor``, ``Return``, ``Call`` or ``Include`` gmsh goes
  on at the start of a line. So these statements must end their line (only blanks or a ``//``
  comment after them), and the line after a loop or macro header must not start inside a
  string or comment.
* A false ``If``, an empty ``For`` and a ``Macro`` body are passed over by a character scanner
  (``skip``/``skipTest`` in Gmsh.l) that can lose a quote and end inside a string.
  :func:`_skip_end` replays that scanner, and the script is refused unless it ends where this
  tokenizer sees code.
"""

from __future__ import annotations

import bisect
import re
from dataclasses import dataclass
from pathlib import Path

from .errors import GeometryError, UnsafeGeometryError

MAX_STRING = 1023  # gmsh's lexer cuts a longer string and reads the rest as code
MAX_NESTING = 100  # gmsh's MAX_RECUR_TESTS and MAX_RECUR_LOOPS

GEO_SUFFIXES = {".geo"}
# exactly the spellings gmsh's MergeFile recognises; any other spelling is sniffed and may be parsed as a script
CAD_SUFFIXES = {".step", ".STEP", ".stp", ".STP", ".brep", ".brp", ".BRP", ".iges", ".IGES", ".igs", ".IGS"}
MESH_SUFFIXES = {".stl", ".STL", ".msh"}

# every word gmsh's lexer returns as a keyword (Gmsh.l); any other identifier is a plain name (tSTRING)
KEYWORDS = frozenset(
    """
    newreg newp newl newc newll newcl news newsl newv newf
    Abort Abs AbsolutePath Acos AdaptMesh Affine Alias AliasWithOptions ArcCos Append ArcSin ArcTan ArcTan2 Asin
    Atan Atan2 BSpline Betti Bezier Box Block BooleanCoherence BooleanCommon BooleanCut BooleanDifference
    BooleanFragments BooleanFuse BooleanIntersection BooleanSection BooleanUnion BoundingBox Call Catenary
    CatmullRom Ceil CenterOfMass Chamfer Characteristic Circle ClassifySurfaces Closest CodeName Coherence
    Cohomology Color ColorTable Combine Compound Cone Coordinates CopyOptions Cos Cosh Cpu CreateGeometry
    CreateTopology CreateMeshEdges CreateMeshFaces CurrentDir CurrentDirectory CurrentFileName Curvature Curve
    Cylinder DefineConstant DefineNumber DefineString Degenerated Delete Dilate DimNameSpace DirName Disk Draw
    Ellipse Ellipsis Ellipsoid Elliptic Else ElseIf EndFor EndIf Error Euclidian Euclidean Exists Exit Exp
    Extrude Fabs Field FileExists Fillet Find FixRelativePath Floor Fmod For Function GMSH_MAJOR_VERSION
    GMSH_MINOR_VERSION GMSH_PATCH_VERSION GeoEntity GetEnv GetForced GetForcedStr GetNumber GetString
    GetStringValue GetValue GmshExecutableName HealShapes Hide Hole Homology Hypot INTERPOLATION_SCHEME If In
    Intersect Knots Layers Length Levelset LinSpace Line List ListFromFile Log Log10 LogSpace LowerCase
    LowerCaseIn MPI_Rank MPI_Size Macro Mass MatrixOfInertia Max Memory MeshAlgorithm MeshSize
    MeshSizeFromBoundary Min Modulo N2S NameStruct NameToString NewModel Normal Nurbs OnelabAction OnelabRun
    Order Parametric Parent Periodic Physical Pi Plane Plugin Point PolarSphere Printf Quadric Rand Recombine
    Rectangle Recursive RecombineMesh RefineMesh RelocateMesh ReorientMesh RenumberMeshNodes
    RenumberMeshElements Return ReverseMesh Reverse Rotate Round Ruled S2N ScaleLastLayer SetChanged SetFactory
    SetTag SetMaxTag SetNumber SetPartition SetString Sewing ShapeFromFile Show Sin Sinh Slide Smoother Sphere
    Spline Split Sprintf Sqrt Step Str StrCat StrChoice StrCmp StrFind StrLen StrPrefix StrRelative StrReplace
    StrSub StringToName Struct Surface Symmetry SyncModel T2 T3 TIME Tan Tanh TestLevel TextAttributes
    ThickSolid ThruSections Today Torus TotalMemory TransformMesh Transfinite Translate UndefineConstant Unique
    UnsplitWindow UpperCase Using Volume Warning Wedge Wire
    """.split()
)
# keywords Gmsh.l spells with a character class
_KEYWORD_RE = re.compile(
    r"Quad[tT]ri[aA]dd[vV]erts|Quad[tT]ri[nN]o[nN]ew[vV]erts|Recomb[lL]aterals|Transf[qQ]uad[tT]ri"
)

# keywords a geometry needs: entities, booleans, transformations, groups, sizes, control flow, maths, strings
ALLOWED_KEYWORDS = frozenset(
    """
    newreg newp newl newc newll newcl news newsl newv newf
    Abs Acos ArcCos ArcSin ArcTan ArcTan2 Asin Atan Atan2 Ceil Cos Cosh Exp Fabs Floor Fmod Hypot Log Log10
    Max Min Modulo Pi Rand Round Sin Sinh Sqrt Tan Tanh LinSpace LogSpace List Unique Exists GetForced
    GetForcedStr Find GMSH_MAJOR_VERSION GMSH_MINOR_VERSION GMSH_PATCH_VERSION
    Point Curve Line Circle Ellipse Ellipsis Ellipsoid Spline CatmullRom BSpline Bezier Nurbs Knots Order
    Catenary Plane Surface Volume Sphere Box Block Cylinder Cone Torus Wedge Rectangle Disk ThruSections Ruled
    ThickSolid Extrude Layers Recombine ScaleLastLayer Fillet Chamfer Compound Wire Coherence HealShapes Sewing
    BooleanUnion BooleanIntersection BooleanDifference BooleanFragments BooleanCommon BooleanCut BooleanFuse
    BooleanCoherence BooleanSection Translate Rotate Dilate Symmetry Affine Intersect Split Using
    Recursive Delete Physical SetFactory SetTag SetMaxTag SyncModel GeoEntity BoundingBox Mass CenterOfMass
    Transfinite Periodic Characteristic Length MeshSize MeshSizeFromBoundary MeshAlgorithm Field Smoother
    Reverse ReverseMesh Degenerated Parent Hole Elliptic Euclidian Euclidean Coordinates Normal
    ClassifySurfaces CreateGeometry CreateTopology Color Show Hide Closest Homology Cohomology
    For In EndFor If ElseIf Else EndIf Macro Function Return Call
    DefineConstant DefineNumber DefineString Step
    Printf Error Warning Sprintf Str StrCat StrPrefix StrRelative StrSub StrLen StrFind StrCmp StrChoice
    StrReplace UpperCase LowerCase LowerCaseIn NameToString N2S
    ShapeFromFile
    """.split()
)

# why some keywords are refused; any other keyword off the allow-list gets the generic reason
_REFUSED_KEYWORD_REASON = {
    "Exit": "ends the program",
    "Abort": "ends the program",
    "OnelabRun": "runs another program",
    "S2N": "turns a string into a command name",
    "StringToName": "turns a string into a command name",
    "GetEnv": "reads the environment",
    "FileExists": "probes the file system",
    "ListFromFile": "reads another file",
    "GetValue": "reads the terminal",
    "GetNumber": "reads ONELAB parameters",
    "GetString": "reads ONELAB parameters",
    "GetStringValue": "reads ONELAB parameters",
    "SetNumber": "sets ONELAB parameters",
    "SetString": "sets ONELAB parameters",
    "OnelabAction": "reads ONELAB's action",
    "Plugin": "runs a gmsh plugin (plugins read and write files)",
    "GmshExecutableName": "names a program",
    "AbsolutePath": "builds file names",
    "CurrentDir": "builds file names",
    "CurrentDirectory": "builds file names",
    "CurrentFileName": "builds file names",
    "DirName": "builds file names",
    "FixRelativePath": "builds file names",
    "Struct": "defines name spaces (not needed for a geometry)",
    "NewModel": "replaces the model",
    "CopyOptions": "copies view options",
}

# plain names gmsh's grammar compares against to run a command (strcmp in Gmsh.y)
_COMMAND_REASON = {
    "System": "runs another program",
    "SystemCall": "runs another program",
    "NonBlockingSystemCall": "runs another program",
    "OnelabRun": "runs another program",
    "Save": "writes a file",
    "Print": "writes a file",
    "CreateDir": "creates a directory",
    "SendToServer": "talks to a server",
    "SetName": "renames the model file",
    "Sleep": "makes gmsh wait",
    "OptimizeMesh": "meshes inside the script (packmesh meshes the geometry itself)",
    "Remesh": "meshes inside the script (packmesh meshes the geometry itself)",
    "SetOrder": "meshes inside the script (packmesh meshes the geometry itself)",
    "PartitionMesh": "meshes inside the script (packmesh meshes the geometry itself)",
    "CreateOverlaps": "meshes inside the script (packmesh meshes the geometry itself)",
    "SplitMesh": "meshes inside the script (packmesh meshes the geometry itself)",
    "CutMesh": "meshes inside the script (packmesh meshes the geometry itself)",
    "CutMeshTri": "meshes inside the script (packmesh meshes the geometry itself)",
    "SetCurrentWindow": "drives the graphical interface",
    "SplitCurrentWindowHorizontal": "drives the graphical interface",
    "SplitCurrentWindowVertical": "drives the graphical interface",
    "Views": "acts on post-processing views",
    "PostView": "acts on post-processing views",
    # mesh-size fields and field options that run a program or read a file (gmsh's Field.cpp)
    "ExternalProcess": "a mesh-size field that runs another program",
    "CommandLine": "runs another program",
    "Structured": "a mesh-size field that reads a file",
    "FileName": "names a file",
}
_OPTION_CATEGORIES = {"General", "Geometry", "Mesh"}
_REFUSED_CATEGORIES = {"Solver": "names programs gmsh runs", "Print": "controls file output",
                       "PostProcessing": "acts on post-processing views", "View": "acts on post-processing views"}
# string options of these categories that only set a value (all others name files or commands)
_ALLOWED_STRING_OPTIONS = {("Geometry", "OCCTargetUnit"), ("Geometry", "PipeDefaultTrihedron")}
_STRING_OPTIONS = {
    "General": """AxesFormatX AxesFormatY AxesFormatZ AxesLabelX AxesLabelY AxesLabelZ BackgroundImageFileName
        BuildInfo BuildOptions DefaultFileName Display ErrorFileName ExecutableFileName FileName FltkTheme
        GraphicsFont GraphicsFontEngine GraphicsFontTitle LogFileName NumberFormat OptionsFileName RecentFile0
        RecentFile1 RecentFile2 RecentFile3 RecentFile4 RecentFile5 RecentFile6 RecentFile7 RecentFile8
        RecentFile9 ScriptingLanguages TextEditor TmpFileName Version WatchFilePattern WebBrowser
        SessionFileName""".split(),
    "Geometry": """DoubleClickedPointCommand DoubleClickedCurveCommand DoubleClickedLineCommand
        DoubleClickedSurfaceCommand DoubleClickedVolumeCommand OCCTargetUnit OCCSTEPDescription
        OCCSTEPImplementationLevel OCCSTEPModelName OCCSTEPTimeStamp OCCSTEPAuthor OCCSTEPOrganization
        OCCSTEPPreprocessorVersion OCCSTEPOriginatingSystem OCCSTEPAuthorization OCCSTEPSchemaIdentifier
        PipeDefaultTrihedron""".split(),
    "Mesh": [],
}
_REFUSED_NUMBER_OPTIONS = {
    ("General", "AbortOnError"): "makes gmsh end the process on the first error",
    ("General", "SaveOptions"): "writes gmsh's option file",
    ("General", "SaveSession"): "writes gmsh's session file",
    ("General", "DetachedProcess"): "detaches the programs gmsh runs",
    ("General", "Terminal"): "sends gmsh's messages to standard output",
}
# any option whose name says it deals with files, programs or the network
_SUSPECT_OPTION_RE = re.compile(r"file|command|editor|browser|executable|socket|server|login|client|save|abort|exit",
                                re.IGNORECASE)
_DELETE_WORDS = {"Physicals", "Meshes", "Model", "Variables", "All"}
# ONELAB attributes a DefineConstant may carry; others (Macro, ...) make ONELAB act
_DEFINE_ATTRIBUTES = {"Name", "Label", "ShortHelp", "Help", "Min", "Max", "Step", "Range", "Choices", "Visible",
                      "ReadOnly", "ReadOnlyRange", "Highlight", "Closed", "Units", "Graph", "AutoCheck", "Loop",
                      "NeverChanged", "Enum"}
_FILE_COMMANDS = {"Include", "Merge", "MergeWithBoundingBox"}
_STRING_KEYWORDS = {"StrCat", "Sprintf", "Str", "StrPrefix", "StrRelative", "StrSub", "StrReplace", "UpperCase",
                    "LowerCase", "LowerCaseIn", "StrChoice", "N2S", "NameToString", "S2N", "StringToName", "GetEnv",
                    "Today", "GetString", "GetStringValue", "GetForcedStr", "CurrentDir", "CurrentDirectory",
                    "CurrentFileName", "DirName", "AbsolutePath", "FixRelativePath", "GmshExecutableName",
                    "OnelabAction", "CodeName"}

_OPERATORS = ("...", "+=", "-=", "*=", "/=", "::", "||", "&&", "++", "--", "==", "!=", "<=", ">=", ">>", "<<")
_SINGLE = set("=:,(){}[]+-*/^%<>!?~#.&|")
_NUMBER_RE = re.compile(
    r"[0-9]+\.[0-9]*(?:[Ee][-+]?[0-9]+)?|[0-9]*\.[0-9]+(?:[Ee][-+]?[0-9]+)?|[0-9]+[Ee][-+]?[0-9]+|[0-9]+"
)
_IDENT_RE = re.compile(r"[A-Za-z_][A-Za-z_0-9]*")


@dataclass(frozen=True)
class Token:
    """One lexeme: ``kind`` is ident, keyword, number, string, op, end or comment.

    ``text`` is the source text (a string's with its quotes); ``value`` is a string's content;
    ``start``/``end`` are offsets into the script; ``line`` is 1-based (gmsh counts ``\\n``).
    """

    kind: str
    text: str
    line: int
    start: int
    end: int
    value: str = ""


def _fail(where: str, line: int, token: str, reason: str) -> UnsafeGeometryError:
    shown = token if len(token) <= 40 else token[:37] + "..."
    shown = shown.replace("\n", "\\n").replace("\r", "\\r")
    return UnsafeGeometryError(f"{where}:{line}: refusing '{shown}': {reason}")


def tokenize(text: str, where: str = "<script>") -> list[Token]:
    """Split ``text`` into gmsh tokens, comments included, exactly as gmsh's lexer reads it.

    gmsh strings run to the next quote of the same kind (no escapes, newlines included);
    ``//`` comments run to ``\\n``; ``/* */`` comments do not nest. Raises UnsafeGeometryError
    for what gmsh would misread: a NUL byte, an unterminated string or comment, a string over
    gmsh's 1023-character limit, a character gmsh has no token for.
    """
    tokens: list[Token] = []
    i, n, line = 0, len(text), 1
    while i < n:
        c = text[i]
        if c in " \t\r\f\n":
            line += c == "\n"
            i += 1
            continue
        start, start_line = i, line
        if c == "\0":
            raise _fail(where, line, "\\0", "a NUL byte ends gmsh's reading of the file")
        if text.startswith("/*", i):
            j = text.find("*/", i + 2)
            if j < 0:
                raise _fail(where, line, "/*", "the comment is never closed")
            i = j + 2
            kind = "comment"
        elif text.startswith("//", i):
            j = text.find("\n", i)
            i = n if j < 0 else j
            kind = "comment"
        elif c in "\"'":
            j = text.find(c, i + 1)
            if j < 0:
                raise _fail(where, line, c, "the string is never closed")
            if j - i - 1 > MAX_STRING:
                raise _fail(where, line, text[i : i + 20], f"a string longer than gmsh's {MAX_STRING} characters")
            i = j + 1
            kind = "string"
        elif "0" <= c <= "9" or (c == "." and i + 1 < n and "0" <= text[i + 1] <= "9"):
            i = _NUMBER_RE.match(text, i).end()
            kind = "number"
        elif c.isascii() and (c.isalpha() or c == "_"):
            i = _IDENT_RE.match(text, i).end()
            word = text[start:i]
            kind = "keyword" if word in KEYWORDS or _KEYWORD_RE.fullmatch(word) else "ident"
        elif c == ";":
            i += 1
            kind = "end"
        else:
            op = next((o for o in _OPERATORS if text.startswith(o, i)), None)
            if op is None and c not in _SINGLE:
                raise _fail(where, line, c, "gmsh has no token for this character")
            i += len(op) if op else 1
            kind = "op"
        piece = text[start:i]
        if "\0" in piece:
            raise _fail(where, start_line, "\\0", "a NUL byte ends gmsh's reading of the file")
        line += piece.count("\n")
        value = piece[1:-1] if kind == "string" else ""
        tokens.append(Token(kind, piece, start_line, start, i, value))
    return tokens


def _is_alpha(ch: str) -> bool:
    return ("a" <= ch <= "z") or ("A" <= ch <= "Z") or ch == "_"


def _skip_end(text: str, pos: int, skip: str | None, until: str, until2: str | None = None,
              sub2: int = 0, budget: list[int] | None = None) -> int:
    """Where gmsh's block skipper (``skip``/``skipTest`` in Gmsh.l) stops when started at ``pos``.

    A faithful model of that character scanner, including the characters it swallows while
    comparing a word; returns the offset at which gmsh's lexer goes on (``len(text)`` at the end).
    ``budget`` is a one-item list of the work the scan may still do (a character jumped counts 1,
    a step at a possible word 10); it is decremented, and the scan returns -1 when it runs out.
    """
    n = len(text)
    special = re.compile("[/\"'" + re.escape("".join({w[0] for w in (skip, until, until2) if w})) + "]")
    words = [w for w in (skip, until, until2) if w]
    l_max = max(len(w) for w in words)
    nb_skip, prev, i = 0, "", pos

    def getc() -> str:
        nonlocal i
        if i >= n:
            return ""
        i += 1
        return text[i - 1]

    def past(end_char: str) -> None:  # parsestring: stops after MAX_STRING characters and one more
        nonlocal i
        j = text.find(end_char, i)
        j = n if j < 0 else j
        i = i + MAX_STRING + 1 if j - i > MAX_STRING else min(j + 1, n)

    def past_comment() -> None:  # skipcomments
        nonlocal i
        j = text.find("*/", i)
        i = n if j < 0 else j + 2

    def past_line() -> None:  # skipline
        nonlocal i
        j = text.find("\n", i)
        i = n if j < 0 else j + 1

    while True:
        while True:  # find a character that may start one of the words
            m = special.search(text, i)
            if budget is not None:  # charge the characters jumped, and a step as much as 10 of them
                budget[0] -= 10 + (m.start() if m else n) - i
                if budget[0] < 0:
                    return -1
            if m is None:
                return n
            if m.start() > i:  # plain characters: only the last one matters, as the previous character
                prev = text[m.start() - 1]
                i = m.start()
            c0 = getc()
            if c0 == "/":
                c1 = getc()
                if c1 == "*":
                    past_comment()
                elif c1 == "/":
                    past_line()
                elif c1:
                    i -= 1
            if c0 in "\"'":
                past(c0)
            if not prev or not _is_alpha(prev):
                if c0 == until[0] or (skip and c0 == skip[0]) or (until2 and not nb_skip and c0 == until2[0]):
                    break
            prev = c0
        chars = [c0]
        length = l_max
        eol = False
        for k in range(1, l_max):
            ch = getc()
            if not ch:
                length = k
                eol = True
                break
            if until2 is not None and ch == "\n":  # skipTest stops its window at a line end
                i -= 1
                length = k
                eol = True
                break
            chars.append(ch)
        window = "".join(chars)
        if eol and until2 is not None:
            nxt = ""
        else:
            nxt = text[i] if i < n else ""

        def after(word: str, window: str = window, length: int = length, nxt: str = nxt) -> str:
            return window[len(word)] if len(word) < length else nxt

        if until2 is not None:
            if not nb_skip and window.startswith(until2) and not _is_alpha(after(until2)):
                return i - length  # before ElseIf
            if not nb_skip and window[:sub2] == until2[:sub2] and (len(window) == sub2 or not _is_alpha(window[sub2])):
                return i - (length - sub2)  # after Else
            if window.startswith(until) and not _is_alpha(after(until)):
                i -= length - len(until)
                if not nb_skip:
                    return i
                nb_skip -= 1
                continue
            if skip and window.startswith(skip) and not _is_alpha(after(skip)):
                nb_skip += 1
                continue
        else:
            if window.startswith(until) and not _is_alpha(after(until)):
                if not nb_skip:
                    return i
                nb_skip -= 1
                continue
            if skip and window.startswith(skip) and not _is_alpha(after(skip)):
                nb_skip += 1
                continue
        i -= max(0, length - 2)  # gmsh puts back all but the first two characters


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
        # work the block-skipper model may do in all (see _skip_end): linear in the file's size
        self.budget = [6 * len(self.text) + 200_000]

    def fail(self, tok: Token, reason: str) -> UnsafeGeometryError:
        return _fail(self.where, tok.line, tok.text, reason)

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
        raise _fail(self.where, t.line, t.text, f"nothing may follow {what} on its line (gmsh resumes at the "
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
            raise _fail(self.where, line, "\\r", "a carriage return without a line feed (gmsh's line reader ends "
                        "a line there, its comments do not)")
        if self.all:
            last = self.all[-1]
            if "\n" not in self.text[last.end :] and "\n" not in last.text[-1:]:
                raise _fail(self.where, last.line, last.text, "the file must end with a line break (on a last "
                            "line without one, gmsh's block skipper stops at once)")

    def check_skip(self, tok: Token, skip: str | None, until: str, until2: str | None = None, sub2: int = 0) -> None:
        """gmsh may pass over the block after ``tok`` with its character scanner: it must stop on code."""
        starts = [tok.end]
        k = self.index[id(tok)]
        if k + 1 < len(self.code):
            starts.append(self.code[k + 1].end)  # in case the parser has read one token ahead
        for s in starts:
            stop = _skip_end(self.text, s, skip, until, until2, sub2, self.budget)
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
            reason = _REFUSED_KEYWORD_REASON.get(word, "is not on packmesh's allow-list of geometry statements")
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
        if word in _FILE_COMMANDS:
            self.file_command(k, tok, nxt)
            return
        if word in _REFUSED_CATEGORIES:
            raise self.fail(tok, _REFUSED_CATEGORIES[word])
        if nxt is not None and nxt.kind == "op" and nxt.text == ".":
            self.option(k, tok)
            return
        if word in _OPTION_CATEGORIES:
            if word == "Mesh":
                raise self.fail(tok, "meshes inside the script (packmesh meshes the geometry itself)")
            raise self.fail(tok, f"expected an option name after '{word}.'")
        if word in _COMMAND_REASON:
            raise self.fail(tok, _COMMAND_REASON[word])
        if word == "Background":
            if not (nxt is not None and nxt.kind == "keyword" and nxt.text == "Field"):
                raise self.fail(tok, "only 'Background Field = n;' is allowed")
            return
        if in_define and prev is not None and prev.kind == "op" and prev.text == "," and nxt is not None and not (
            nxt.kind in ("op", "end") and nxt.text in (",", "}", "]", ")", ";", "=")
        ):
            if word not in _DEFINE_ATTRIBUTES:
                raise self.fail(tok, "is not an allowed ONELAB parameter attribute")
            return
        if nxt is not None and (nxt.kind == "string" or (nxt.kind == "keyword" and nxt.text in _STRING_KEYWORDS)):
            raise self.fail(tok, "is not a command packmesh allows (a name followed by a string runs a command)")

    def is_option_name(self, k: int) -> bool:
        """Whether code[k] is the name in ``General.X``, ``Mesh.Color.X``, ... (a known category before it)."""
        if not self.is_op(k - 1, "."):
            return False
        head = self.at(k - 2)
        if head is None:
            return False
        if head.kind == "ident" and head.text in _OPTION_CATEGORIES:
            return True
        return head.kind == "keyword" and head.text == "Color" and self.is_option_name(k - 2)

    def option(self, k: int, tok: Token) -> None:
        category = tok.text
        name = self.at(k + 2)
        if category not in _OPTION_CATEGORIES:
            raise self.fail(tok, "only General.*, Geometry.* and Mesh.* options are allowed")
        if name is None or name.kind not in ("ident", "keyword"):
            raise self.fail(tok, "expected an option name")
        full = f"{category}.{name.text}"
        if name.text == "Color":
            return  # Category.Color.Item = colour
        if (category, name.text) in _REFUSED_NUMBER_OPTIONS:
            raise _fail(self.where, tok.line, full, _REFUSED_NUMBER_OPTIONS[(category, name.text)])
        if name.text in _STRING_OPTIONS[category] and (category, name.text) not in _ALLOWED_STRING_OPTIONS:
            raise _fail(self.where, tok.line, full, "string options name files, fonts or programs")
        if _SUSPECT_OPTION_RE.search(name.text) and (category, name.text) not in _ALLOWED_STRING_OPTIONS:
            raise _fail(self.where, tok.line, full, "the option deals with files, programs or the network")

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
