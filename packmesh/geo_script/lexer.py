"""gmsh's ``.geo`` lexer (``src/parser/Gmsh.l``), reproduced token for token.

:func:`tokenize` splits a script as gmsh reads it, comments included, so that the checker sees
exactly the words gmsh will run; :data:`KEYWORDS` are the words gmsh's lexer returns as keywords.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

from ..errors import UnsafeGeometryError

MAX_STRING = 1023  # gmsh's lexer cuts a longer string and reads the rest as code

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


def refusal(where: str, line: int, token: str, reason: str) -> UnsafeGeometryError:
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
            raise refusal(where, line, "\\0", "a NUL byte ends gmsh's reading of the file")
        if text.startswith("/*", i):
            j = text.find("*/", i + 2)
            if j < 0:
                raise refusal(where, line, "/*", "the comment is never closed")
            i = j + 2
            kind = "comment"
        elif text.startswith("//", i):
            j = text.find("\n", i)
            i = n if j < 0 else j
            kind = "comment"
        elif c in "\"'":
            j = text.find(c, i + 1)
            if j < 0:
                raise refusal(where, line, c, "the string is never closed")
            if j - i - 1 > MAX_STRING:
                raise refusal(where, line, text[i : i + 20], f"a string longer than gmsh's {MAX_STRING} characters")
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
                raise refusal(where, line, c, "gmsh has no token for this character")
            i += len(op) if op else 1
            kind = "op"
        piece = text[start:i]
        if "\0" in piece:
            raise refusal(where, start_line, "\\0", "a NUL byte ends gmsh's reading of the file")
        line += piece.count("\n")
        value = piece[1:-1] if kind == "string" else ""
        tokens.append(Token(kind, piece, start_line, start, i, value))
    return tokens

