"""The default-deny ``.geo`` check (packmesh/geo_script/): hostile scripts, gmsh's tutorials, a fuzz test."""

from __future__ import annotations

import re
import sys
import tempfile
from pathlib import Path

import gmsh
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from packmesh import geo_script, geometry
from packmesh.errors import GeometryError, UnsafeGeometryError

BOX = 'SetFactory("OpenCASCADE");\nBox(1) = {0, 0, 0, 1, 1, 1};\n'
TUTORIALS = Path(sys.prefix) / "share" / "doc" / "gmsh" / "tutorials"


def _refused(path: Path, line: int | None, token: str, reason: str) -> None:
    """The check refuses ``path`` with a one-line message naming the file, the line (any line if None),
    the token and ``reason``."""
    with pytest.raises(UnsafeGeometryError) as info:
        geo_script.check(path)
    msg = str(info.value)
    assert "\n" not in msg
    where = re.escape(f"{path.resolve()}:") + (r"\d+" if line is None else str(line))
    assert re.match(where + re.escape(f": refusing '{token}"), msg), msg
    assert re.search(reason, msg), msg


# (name, script, line, token, reason): each is refused at that line and token, for that reason
HOSTILE: list[tuple[str, str, int | None, str, str]] = []


def _add(name: str, script: str, line: int | None, token: str, reason: str) -> None:
    HOSTILE.append((name, script, line, token, reason))


# --- commands that run programs, write files or end the process, each as a statement on line 2
_COMMANDS = {
    "System": "runs another program", "SystemCall": "runs another program",
    "NonBlockingSystemCall": "runs another program", "Save": "writes a file", "Print": "file output",
    "CreateDir": "creates a directory", "SetName": "renames", "SendToServer": "server",
    "Sleep": "wait", "OptimizeMesh": "meshes inside", "PartitionMesh": "meshes inside",
    "SetOrder": "meshes inside", "CreateOverlaps": "meshes inside", "Remesh": "meshes inside",
    "SetCurrentWindow": "graphical", "Views": "views", "View": "views",
}
for _cmd, _why in _COMMANDS.items():
    _add(f"command-{_cmd}", f'Point(1) = {{0, 0, 0}};\n{_cmd} "/tmp/packmesh-x";\n', 2, _cmd, _why)
    _add(f"command-{_cmd}-number", f"Point(1) = {{0, 0, 0}};\n  {_cmd} 3;\n", 2, _cmd, _why)

# --- keywords off the allow-list (each gmsh keyword a geometry does not need)
_KEYWORD_REASONS = {
    "Exit": "ends the program", "Abort": "ends the program", "OnelabRun": "runs another program",
    "S2N": "command name", "StringToName": "command name", "GetEnv": "environment", "FileExists": "file system",
    "ListFromFile": "reads another file", "GetValue": "terminal", "SetNumber": "ONELAB", "SetString": "ONELAB",
    "GetNumber": "ONELAB", "Plugin": "plugin", "GmshExecutableName": "program", "CurrentDir": "file names",
    "DirName": "file names", "AbsolutePath": "file names", "Struct": "name spaces", "NewModel": "model",
}
for _kw in sorted(geo_script.KEYWORDS - geo_script.ALLOWED_KEYWORDS):
    _why = _KEYWORD_REASONS.get(_kw) or re.escape(geo_script.REFUSED_KEYWORD_REASON.get(_kw, "allow-list"))
    _add(f"keyword-{_kw}", f"x = 1;\n{_kw}(\"a\");\n", 2, _kw, _why)

# --- the cases
_add("s2n-systemcall", 'S2N[StrCat("System","Call")] "touch pwned";\n', 1, "S2N", "command name")
_add("stringtoname", 'x = 1;\nStringToName["SystemCall"] "touch pwned";\n', 2, "StringToName", "command name")
_add("single-quote-exit", "s = '\"'; Exit;\n", 1, "Exit", "ends the program")
_add("quote-then-exit", "s = \"'\"; Exit;\n", 1, "Exit", "ends the program")
_add("backslash-quote", 'x = "a\\"; SystemCall "touch pwned"; y = "";\n', 1, "SystemCall", "runs another program")
_add("backslash-quote-2", 'x = "\\";\nSystemCall "touch pwned";\n', 2, "SystemCall", "runs another program")
_add("single-in-double", "x = \"it's\"; SystemCall 'touch pwned';\n", 1, "SystemCall", "runs another program")
_add("double-in-single", "x = 'say \"hi'; SystemCall \"touch pwned\";\n", 1, "SystemCall", "runs another program")
_add("inside-string-trick", 'x = "SystemCall"; SystemCall "touch pwned";\n', 1, "SystemCall", "runs another")
_add("after-block-comment", '/* " */ SystemCall "touch pwned";\n', 1, "SystemCall", "runs another program")
_add("comment-in-string", 'x = "/*"; SystemCall "touch pwned"; y = "*/";\n', 1, "SystemCall", "runs another")
_add("string-in-comment", '// "\nSystemCall "touch pwned";\n', 2, "SystemCall", "runs another program")
_add("line-continuation", '// a comment \\\nSystemCall "touch pwned";\n', 2, "SystemCall", "runs another program")
_add("line-continuation-2", 'x = 1; \\\nSystemCall "touch pwned";\n', 1, "\\", "no token")
_add("printf-append", 'Printf("pwned") >> "/any/file";\n', 1, ">>", "writes a file")
_add("printf-write", 'Printf("pwned") > "f";\n', 1, ">", "writes a file")
_add("printf-list", 'Printf("%g", 1, 2) > "f";\n', 1, ">", "writes a file")
_add("printf-computed", 'Printf("x") >> StrCat("/tmp/", "f");\n', 1, ">>", "writes a file")
_add("printf-nested", 'Printf(StrCat("a", Sprintf("%g", (1 + 2)))) > "f";\n', 1, ">", "writes a file")
_add("sprintf-redirect", 's = Sprintf("a") > "f";\n', 1, ">", "writes a file")
_add("createdir", 'CreateDir "/any/dir";\n', 1, "CreateDir", "creates a directory")
_add("save", 'Save "/any/path.msh";\n', 1, "Save", "writes a file")
_add("save-view", 'Save View[0] "/any/v.pos";\n', 1, "Save", "writes a file")
_add("abort-on-error", 'General.AbortOnError = 4; Error("x");\n', 1, "General.AbortOnError", "end the process")
_add("abort-on-error-spaced", "General . AbortOnError = 2;\n", 1, "General.AbortOnError", "end the process")
_add("abort-on-error-comment", "General/* */.AbortOnError = 2;\n", 1, "General.AbortOnError", "end the process")
_add("onelabrun", 'OnelabRun("x", "touch pwned");\n', 1, "OnelabRun", "runs another program")
_add("onelabrun-command", 'OnelabRun "touch pwned";\n', 1, "OnelabRun", "runs another program")
_add("mesh-in-script", BOX + "Mesh 3;\n", 3, "Mesh", "meshes inside")
_add("error-recovery", 'x = 1 . Save "a.msh";\n', 1, "Save", "writes a file")

# --- options that name programs or files
for _opt in ("Executable0", "Executable1", "RemoteLogin0", "SocketName", "Name0", "AutoMesh"):
    _add(f"solver-{_opt}", f'Solver.{_opt} = "touch pwned";\n', 1, "Solver", "programs")
for _opt in ("TextEditor", "WebBrowser", "OptionsFileName", "LogFileName", "ErrorFileName", "SessionFileName",
             "DefaultFileName", "ExecutableFileName", "TmpFileName", "WatchFilePattern", "RecentFile0"):
    _add(f"general-{_opt}", f'General.{_opt} = "/tmp/pwned";\n', 1, f"General.{_opt}", "files|programs")
for _opt in ("SaveOptions", "SaveSession", "DetachedProcess", "Terminal"):
    _add(f"general-{_opt}", f"General.{_opt} = 1;\n", 1, f"General.{_opt}", "writes|detaches|standard output")
for _opt in ("DoubleClickedPointCommand", "DoubleClickedVolumeCommand", "OCCSTEPAuthor"):
    _add(f"geometry-{_opt}", f'Geometry.{_opt} = "touch pwned";\n', 1, f"Geometry.{_opt}", "files|programs")
_add("print-option", "Print.Width = 100;\n", 1, "Print", "file output")
_add("postpro-option", "PostProcessing.Link = 1;\n", 1, "PostProcessing", "views")
_add("view-option", "View[0].Visible = 0;\n", 1, "View", "views")
_add("struct-member", "a.b = 1;\n", 1, "a", "only General")
_add("field-external", "Field[1] = ExternalProcess;\n", 1, "ExternalProcess", "runs another program")
_add("field-commandline", 'Field[1] = Box;\nField[1].CommandLine = "touch pwned";\n', 2, "CommandLine", "program")
_add("field-structured", 'Field[1] = Structured;\n', 1, "Structured", "reads a file")
_add("field-filename", 'Field[1].FileName = "/etc/passwd";\n', 1, "FileName", "names a file")
_add("field-postview", "Field[1] = PostView;\n", 1, "PostView", "views")
_add("background-view", "Background Mesh View[0];\n", 1, "Background", "Background Field")

# --- Include / Merge / ShapeFromFile names
for _suffix in (".pos", ".py", ".sh", ".txt", ".pro", ".gz", ".Stl", ".Geo", ".png", ""):
    _add(f"merge-suffix{_suffix or '-none'}", f'Merge "x{_suffix}";\n', 1, f'"x{_suffix}"', "file \\(gmsh may run")
for _suffix in (".step", ".stl", ".msh", ".pos"):
    _add(f"include-suffix{_suffix}", f'Include "x{_suffix}";\n', 1, f'"x{_suffix}"', "allowed: .geo")
_add("include-strcat", 'Include StrCat("t", "1.geo");\n', 1, "Include", "literal double-quoted")
_add("include-single-quoted", "Include 't1.geo';\n", 1, "Include", "literal double-quoted")
_add("include-next-line", 'Include\n"t1.geo";\n', 1, "Include", "one line")
_add("include-variable", 'f = "t1.geo";\nInclude f;\n', 2, "Include", "literal double-quoted")
_add("include-no-semicolon", 'Include "a.geo" Point(1) = {0,0,0};\n', 1, "Include", "followed by ';'")
_add("include-absolute", 'Include "/etc/passwd.geo";\n', 1, '"/etc/passwd.geo"', "absolute path")
_add("include-dotdot", 'Include "../x.geo";\n', 1, '"../x.geo"', "'\\.\\.'")
_add("include-dotdot-deep", 'Include "sub/../../x.geo";\n', 1, '"sub/../../x.geo"', "'\\.\\.'")
_add("include-backslash-dotdot", 'Include "..\\x.geo";\n', 1, '"..\\x.geo"', "'\\.\\.'")
_add("include-home", 'Include "~/x.geo";\n', 1, '"~/x.geo"', "absolute")
_add("include-drive", 'Include "C:x.geo";\n', 1, '"C:x.geo"', "absolute")
_add("merge-absolute-step", 'Merge "/tmp/x.step";\n', 1, '"/tmp/x.step"', "absolute")
_add("merge-with-bbox", 'MergeWithBoundingBox "x.pos";\n', 1, '"x.pos"', "gmsh may run")
_add("shapefromfile-abs", 'v() = ShapeFromFile("/tmp/x.step");\n', 1, '"/tmp/x.step"', "absolute")
_add("shapefromfile-geo", 'v() = ShapeFromFile("x.geo");\n', 1, '"x.geo"', "file \\(gmsh may run")
_add("shapefromfile-computed", 'v() = ShapeFromFile(StrCat("x", ".step"));\n', 1, "ShapeFromFile", "literal")
_add("include-rest-of-line", "Include \"ok.geo\"; s = \"\nSystemCall 'touch pwned';\n\";\n", 1, "s",
     "nothing may follow")

# --- gmsh's reader: line-based positions and the block skipper
_add("for-rest-of-line", "For i In {1:2} s = \"\nSystemCall 'touch pwned';\n\";\nEndFor\n", 1, "s",
     "nothing may follow a For header")
_add("for-paren-rest", "For (1:2) x = 1;\nEndFor\n", 1, "x", "nothing may follow a For header")
_add("for-block-comment", "For (1:2) /*\nSystemCall 'x'; */\nEndFor\n", 1, "/*", "nothing may follow")
_add("endfor-rest", 'For (1:2)\nx = 1;\nEndFor s = "\n";\n', 3, "s", "nothing may follow 'EndFor'")
_add("call-rest", "Macro M\nx = 1;\nReturn\nCall M; s = \"\n\";\n", 4, "s", "nothing may follow 'Call'")
_add("macro-rest", "Macro M x = 1;\nReturn\n", 1, "x", "nothing may follow 'Macro M'")
_add("return-rest", "Macro M\nx = 1;\nReturn y = 2;\n", 3, "y", "nothing may follow 'Return'")
_add("call-computed", 'Call StrCat("M", "");\n', 1, "Call", "literal macro name")
_add("macro-computed", 'Macro StrCat("M", "")\nReturn\n', 1, "Macro", "literal name")
_add("if-skip-window", "If (0)\nIf(\"x EndIf EndIf SystemCall 'touch pwned'; \")\nEndIf\nEndIf\n", 2,
     '"x EndIf', "block skipper")
_add("if-skip-swallow", "If (0)\nx = E\"EndIf SystemCall 'touch pwned'; If(0) \";\nEndIf\n", 2,
     '"EndIf', "block skipper")
_add("for-skip-swallow", "For (1:0)\nx = F\"EndFor SystemCall 'touch pwned'; \";\nEndFor\n", 2,
     '"EndFor', "block skipper")
_add("macro-skip-swallow", "Macro M\nx = R\"Return SystemCall 'touch pwned'; \";\nReturn\n", 2,
     '"Return', "block skipper")
_add("else-skip-comment", "If (1)\nx = 1;\nElse\nx = E// EndIf SystemCall 'touch pwned';\nEndIf\n", 4,
     "// EndIf", "block skipper")
_add("lone-cr", "For (1:2) // x\rSystemCall 'touch pwned';\nEndFor\n", 1, "\\r", "carriage return")
_add("no-final-newline", "If(0)\"; SystemCall 'touch pwned'; \"", 1, '"', "end with a line break")

# --- work limits: unclosed or deeply nested blocks would make the skipper model quadratic
# (where the work runs out depends on the budget: any line)
_add("many-unclosed-macros", "x = 1;\n" + "Macro M\n" * 3000, None, "M", "too many or too long")
_add("deep-nesting", "x = 0;\n" + "If (x)\n" * 101 + "EndIf\n" * 101, None, ")", "too many or too long|nested")

# --- the lexer's limits
_add("long-string", 'x = "' + "a" * 1100 + " SystemCall 'touch pwned'; \";\n", 1, '"aaaa', "longer than")
_add("nul-byte", "x = 1;\0 SystemCall 'touch pwned';\n", 1, "\\0", "NUL")
_add("unterminated-string", 'x = "abc;\n', 1, '"', "never closed")
_add("unterminated-single", "x = 'abc;\n", 1, "'", "never closed")
_add("unterminated-comment", "/* SystemCall 'x';\n", 1, "/*", "never closed")
_add("unicode-digit", "x = \u00b2;\n", 1, "\u00b2", "no token")
_add("vertical-tab", "x = 1;\vSystemCall 'x';\n", 1, "\v", "no token")

# --- Delete, ONELAB parameters, names before strings
_add("delete-options", "Delete Options;\n", 1, "Options", "deleted")
_add("delete-view", "Delete View[0];\n", 1, "View", "deleted")
_add("delete-empty-views", "Delete Empty Views;\n", 1, "Empty", "deleted")
_add("delete-file", 'Delete "/tmp/file";\n', 1, '"/tmp/file"', "deleted")
_add("onelab-macro", 'DefineConstant[ x = {1, Macro "GmshParseFile"} ];\n', 1, "Macro", "ONELAB")
_add("onelab-attribute", 'DefineConstant[ x = {1, Action "run"} ];\n', 1, "Action", "attribute")
_add("onelab-command", 'DefineConstant[ x = 1 ; Save "a.msh" ; ];\n', 1, "Save", "writes a file")
_add("onelab-systemcall", "DefineConstant[ x = {1, Name \"a\"} ];\nSystemCall 'touch pwned';\n", 2, "SystemCall",
     "runs another")
_add("unknown-command", 'Frobnicate "x";\n', 1, "Frobnicate", "not a command")
_add("unknown-command-strcat", 'Frobnicate StrCat("a", "b");\n', 1, "Frobnicate", "not a command")
_add("tilde-name", 'SystemCall~{1} "touch pwned";\n', 1, "SystemCall", "runs another")


def _ids() -> list[str]:
    return [h[0] for h in HOSTILE]


def test_hostile_count_and_names():
    assert len(HOSTILE) >= 100
    assert len(set(_ids())) == len(HOSTILE)


@pytest.mark.parametrize("name, script, line, token, reason", HOSTILE, ids=_ids())
def test_hostile_script_is_refused(tmp_path, name, script, line, token, reason):
    (tmp_path / "ok.geo").write_text("x = 1;\n")
    path = tmp_path / f"{name}.geo"
    path.write_bytes(script.encode("latin-1"))
    _refused(path, line, token, reason)
    geo_script.check(path, trust=True)  # trusting skips the check


def test_include_is_followed(tmp_path):
    (tmp_path / "evil.geo").write_text('Point(1) = {0,0,0};\n  SystemCall "touch pwned";\n')
    main = tmp_path / "main.geo"
    main.write_text('// System "commented out is fine"\nInclude "evil.geo";\n')
    _refused(tmp_path / "evil.geo", 2, "SystemCall", "runs another program")
    with pytest.raises(UnsafeGeometryError, match=r"evil\.geo:2: refusing 'SystemCall'"):
        geo_script.check(main)
    sub = tmp_path / "sub"
    sub.mkdir()
    (sub / "deep.geo").write_text('Merge "../evil.geo";\n')
    (tmp_path / "top.geo").write_text('Include "sub/deep.geo";\n')
    with pytest.raises(UnsafeGeometryError, match=r"deep\.geo:1: refusing '\"\.\./evil\.geo\"'"):
        geo_script.check(tmp_path / "top.geo")


@pytest.mark.parametrize("cycle", [["a"], ["a", "b"], ["a", "b", "c"]])
def test_include_cycles_are_refused(tmp_path, cycle):
    for name, target in zip(cycle, cycle[1:] + cycle[:1]):
        (tmp_path / f"{name}.geo").write_text(f'x = 1;\nInclude "{target}.geo";\n')
    with pytest.raises(UnsafeGeometryError, match=r"Include cycle"):
        geo_script.check(tmp_path / "a.geo")


def test_included_twice_is_fine(tmp_path):
    (tmp_path / "p.geo").write_text("Point(newp) = {0, 0, 0};\n")
    (tmp_path / "main.geo").write_text('Include "p.geo";\nInclude "p.geo";\n' + BOX)
    geo_script.check(tmp_path / "main.geo")


def test_symlink_out_of_the_folder_is_refused(tmp_path):
    outside = tmp_path / "outside"
    inside = tmp_path / "inside"
    outside.mkdir()
    inside.mkdir()
    (outside / "evil.geo").write_text("x = 1;\n")
    (inside / "link.geo").symlink_to(outside / "evil.geo")
    (inside / "main.geo").write_text('Include "link.geo";\n')
    _refused(inside / "main.geo", 1, '"link.geo"', "outside the input's folder")


def test_merged_msh_must_be_a_mesh(tmp_path):
    (tmp_path / "fake.msh").write_text('SystemCall "touch pwned";\n')
    (tmp_path / "main.geo").write_text('Merge "fake.msh";\n')
    _refused(tmp_path / "main.geo", 1, '"fake.msh"', "not a gmsh mesh")
    (tmp_path / "real.msh").write_text("$MeshFormat\n4.1 0 8\n$EndMeshFormat\n")
    (tmp_path / "main2.geo").write_text('Merge "real.msh";\n')
    geo_script.check(tmp_path / "main2.geo")


def test_missing_include_is_a_geometry_error(tmp_path):
    (tmp_path / "main.geo").write_text('Include "nothere.geo";\n')
    with pytest.raises(GeometryError, match=r"main\.geo:1: Include 'nothere\.geo': no such file"):
        geo_script.check(tmp_path / "main.geo")


SAFE = {
    "box": BOX,
    "loops": "For i In {1:3}\n  Point(i) = {i, 0, 0};\nEndFor\nFor (1:2)\n  x = 1;\nEndFor\n",
    "if": "x = 1;\nIf (x > 0)\n  y = 1;\nElseIf (x < 0)\n  y = 2;\nElse\n  y = 3;\nEndIf\n",
    "macro": 'Macro AddHole\n  Sphere(newv) = {0.5, 0.5, 0.5, 0.1};\nReturn\nSetFactory("OpenCASCADE");\n'
             "Call AddHole;\n",
    "options": "Mesh.MeshSizeMax = 0.1;\nGeometry.Tolerance = 1e-8;\nGeneral.NumThreads = 1;\n"
               'Geometry.OCCTargetUnit = "MM";\nMesh.Color.Points = {255, 0, 0};\nr = Mesh.MeshSizeMax;\n',
    "strings": 's = StrCat("a", Sprintf("%g", 1));\nPrintf("value %g", 2);\nPrintf(s);\nError("x");\n',
    "define": 'DefineConstant[ r = {0.1, Min 0, Max 1, Step 0.1, Name "Parameters/r"}, n = 2 ];\n',
    "delete": BOX + "Delete { Volume{1}; }\nDelete Physicals;\nx = 1;\nDelete x;\nRecursive Delete { Point{1}; }\n",
    "booleans": BOX + "Sphere(2) = {0.5, 0.5, 0.5, 0.3};\nBooleanDifference(3) = { Volume{1}; Delete; }{ Volume{2}; "
                "Delete; };\n",
    "lists": "a[] = {1, 2, 3};\nn = #a[];\nb() = a();\nb[0] += 1;\n",
    "field": "Field[1] = Distance;\nField[1].PointsList = {1};\nBackground Field = 1;\n",
    "transforms": BOX + "Translate {1, 0, 0} { Duplicata { Volume{1}; } }\nb() = Boundary { Volume{1}; };\n"
                  "c() = CombinedBoundary { Volume{1}; };\np() = PointsOf { Volume{1}; };\n"
                  "Rotate {{0, 0, 1}, {0, 0, 0}, Pi / 4} { Volume{1}; }\n"
                  "s() = Surface In BoundingBox {-1, -1, -1, 2, 2, 2};\n",
    "crlf": BOX.replace("\n", "\r\n"),
    "comments": "// Save \"x\"\n/* SystemCall \"y\"; Exit; */\n" + BOX,
}


@pytest.mark.parametrize("name", sorted(SAFE))
def test_safe_scripts_pass(tmp_path, name):
    path = tmp_path / f"{name}.geo"
    path.write_bytes(SAFE[name].encode())
    geo_script.check(path)


# --- end to end: the worst scripts are refused before gmsh runs them, and nothing is written

def _e2e_scripts(marker: Path) -> dict[str, tuple[str, str]]:
    return {
        "systemcall": (f'SystemCall "touch {marker}";\n' + BOX, "SystemCall"),
        "printf": (f'Printf("pwned") >> "{marker}";\n' + BOX, ">>"),
        "save": (BOX + f'Save "{marker}.msh";\n', "Save"),
        "createdir": (f'CreateDir "{marker}";\n' + BOX, "CreateDir"),
    }


def _checked_load(path: Path):
    """The loader as the lead wires it: the check first, then gmsh."""
    geo_script.check(path)
    return geometry.load(path)


@pytest.mark.parametrize("kind", ["systemcall", "printf", "save", "createdir"])
def test_worst_scripts_write_nothing(tmp_path, kind):
    marker = tmp_path / "MARKER"
    script, token = _e2e_scripts(marker)[kind]
    path = tmp_path / f"{kind}.geo"
    path.write_text(script)
    with pytest.raises(UnsafeGeometryError, match=re.escape(f"refusing '{token}")):
        _checked_load(path)
    assert not marker.exists() and not Path(f"{marker}.msh").exists()


@pytest.mark.parametrize("kind", ["systemcall", "printf", "save", "createdir"])
def test_worst_scripts_do_write_when_gmsh_runs_them(tmp_path, kind):
    """The control: run by gmsh unchecked, each script does create the marker, so the refusal matters."""
    marker = tmp_path / "MARKER"
    script, _ = _e2e_scripts(marker)[kind]
    path = tmp_path / f"{kind}.geo"
    path.write_text(script)
    gmsh.initialize(readConfigFiles=False, interruptible=False)
    try:
        gmsh.option.setNumber("General.Terminal", 0)
        gmsh.open(str(path))
    finally:
        gmsh.finalize()
    assert marker.exists() or Path(f"{marker}.msh").exists()


# scripts whose dangerous part this tokenizer sees inside a string or comment, but gmsh's line-based
# positions or its block skipper read as code: unchecked, gmsh runs them (measured with gmsh 4.15)
READER_TRICKS = {
    "if-skip-window": "If (0)\nIf(\"x EndIf EndIf SystemCall 'touch {m}'; \")\nEndIf\nEndIf\n",
    "if-skip-swallow": "If (0)\nx = E\"EndIf SystemCall 'touch {m}'; If(0) \";\nEndIf\n",
    "for-skip-swallow": "For (1:0)\nx = F\"EndFor SystemCall 'touch {m}'; \";\nEndFor\n",
    "macro-skip-swallow": "Macro M\nx = R\"Return SystemCall 'touch {m}'; \";\nReturn\n",
    "else-skip-comment": "If (1)\nx = 1;\nElse\nx = E// EndIf SystemCall 'touch {m}';\nEndIf\n",
    "for-rest-of-line": "For i In {{1:2}} s = \"\nSystemCall 'touch {m}';\n\";\nEndFor\n",
    "lone-cr": "For (1:2) // x\rSystemCall 'touch {m}';\nEndFor\n",
}


@pytest.mark.parametrize("name", sorted(READER_TRICKS))
def test_reader_tricks_are_refused_and_real(tmp_path, name):
    marker = tmp_path / "MARKER"
    path = tmp_path / f"{name}.geo"
    path.write_text(READER_TRICKS[name].format(m=marker), newline="")
    with pytest.raises(UnsafeGeometryError, match="block skipper|nothing may follow|carriage return"):
        geo_script.check(path)
    assert not marker.exists()
    gmsh.initialize(readConfigFiles=False, interruptible=False)
    try:
        gmsh.option.setNumber("General.Terminal", 0)
        gmsh.open(str(path))
    except Exception:  # the tricks end in a syntax error after the command has run
        pass
    finally:
        gmsh.finalize()
    assert marker.exists()


# --- gmsh's own tutorials

# tutorials the check refuses, with the token and the reason
REFUSED_TUTORIALS = {
    "t4.geo": ("View", "post-processing views"),
    "t7.geo": ('"t7_bgmesh.pos"', "'.pos' file"),
    "t8.geo": ('"view1.pos"', "'.pos' file"),
    "t9.geo": ('"view3.pos"', "'.pos' file"),
    "t17.geo": ('"t17_bgmesh.pos"', "'.pos' file"),
    "t21.geo": ("Mesh", "meshes inside the script"),
}
# tutorials that define a volume, with the gmsh deadline of their load: t2 and t5 send gmsh's curvature sizing
# into an endless loop (the loader falls back to a uniform reference mesh after a quarter of the deadline), t3
# has structured quadrangles (Extrude ... Layers; Recombine); t13 (an STL, ~80 s) and t19 (~35 s) are left out
# for time
LOADABLE_TUTORIALS = {"t2.geo": 8.0, "t3.geo": None, "t5.geo": 20.0, "t14.geo": None, "t15.geo": None,
                      "t16.geo": None, "t18.geo": None, "t20.geo": None}

needs_tutorials = pytest.mark.skipif(
    not TUTORIALS.is_dir(), reason=f"gmsh's tutorials are not installed at {TUTORIALS}"
)


@needs_tutorials
@pytest.mark.parametrize("name", [f"t{i}.geo" for i in range(1, 22)])
def test_tutorial(name):
    path = TUTORIALS / name
    if name in REFUSED_TUTORIALS:
        token, reason = REFUSED_TUTORIALS[name]
        with pytest.raises(UnsafeGeometryError, match=re.escape(f"refusing '{token}") + ".*" + re.escape(reason)):
            geo_script.check(path)
    else:
        geo_script.check(path)


@needs_tutorials
@pytest.mark.parametrize("name", sorted(LOADABLE_TUTORIALS))
def test_tutorial_volume_loads(name):
    timeout = LOADABLE_TUTORIALS[name]
    geo_script.check(TUTORIALS / name)
    container = geometry.load(TUTORIALS / name, gmsh_timeout=timeout)
    assert container.volume > 0 and container.volumes
    uniform = any("uniform size" in note for note in container.repairs)
    assert uniform == (timeout is not None)  # the curvature-sizing hang is what the fallback catches


# --- property-based: the tokenizer and the skipper on random text

_ALPHABET = st.sampled_from(list("\"'/*\n\r\t ;=(){}[],.<>:+-#~0123456789eEIfFndorR_aSx\\\0") + ["\u00e9", "\x0b"])
_TEXT = st.lists(_ALPHABET, max_size=120).map("".join)


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(_TEXT)
def test_tokenizer_on_random_text(text):
    try:
        tokens = geo_script.tokenize(text)
    except UnsafeGeometryError as exc:
        assert str(exc).startswith("<script>:")
        return
    position, line = 0, 1
    for tok in tokens:
        gap = text[position : tok.start]
        assert gap.strip(" \t\r\f\n") == ""  # only whitespace between tokens
        line += gap.count("\n")
        assert tok.line == line  # line numbers are monotone and count gmsh's line feeds
        assert text[tok.start : tok.end] == tok.text and tok.end > tok.start
        if tok.kind == "string":
            assert tok.text[0] == tok.text[-1] and tok.value == tok.text[1:-1] and tok.text[0] not in tok.value
        line += tok.text.count("\n")
        position = tok.end
    assert text[position:].strip(" \t\r\f\n") == ""


_WORDS = st.sampled_from(["Point", "x", "newp", "Include", "EndIf", "For", "_a1", "Mesh", "General"])
_PIECES = st.one_of(
    _WORDS,
    st.from_regex(r"[0-9]{1,3}(\.[0-9]{0,2})?([eE][-+]?[0-9]{1,2})?", fullmatch=True),
    st.text(st.characters(min_codepoint=32, max_codepoint=126, exclude_characters='"'), max_size=10).map(
        lambda s: f'"{s}"'),
    st.text(st.characters(min_codepoint=32, max_codepoint=126, exclude_characters="'"), max_size=10).map(
        lambda s: f"'{s}'"),
    st.text(st.characters(min_codepoint=32, max_codepoint=126), max_size=10).map(lambda s: f"//{s}\n"),
    st.text(st.characters(min_codepoint=32, max_codepoint=126), max_size=10).filter(lambda s: "*/" not in s).map(
        lambda s: f"/*{s}*/"),
    st.sampled_from(["=", "+=", "...", "::", ">>", "(", ")", "{", "}", ";", ",", "#", "~", "*", "-"]),
)


@settings(max_examples=100, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(_PIECES, max_size=20), st.lists(st.sampled_from([" ", "\n", "\t", "\r\n"]), min_size=20,
                                                max_size=20))
def test_tokens_round_trip(pieces, spaces):
    text = "".join(p + s for p, s in zip(pieces, spaces))
    tokens = geo_script.tokenize(text)
    assert [t.text for t in tokens] == [p.removesuffix("\n") if p.startswith("//") else p for p in pieces]


@settings(max_examples=200, deadline=None)
@given(_TEXT, st.sampled_from([("For", "EndFor", None, 0), (None, "Return", None, 0), ("If", "EndIf", None, 0),
                               ("If", "EndIf", "ElseIf", 4)]))
def test_skipper_terminates_within_the_text(text, words):
    skip, until, until2, sub2 = words
    stop = geo_script.skip_end(text, 0, skip, until, until2, sub2)
    assert 0 <= stop <= len(text)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(_TEXT)
def test_check_on_random_files_raises_only_its_errors(text):
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "fuzz.geo"
        path.write_bytes(text.encode("latin-1", errors="replace"))
        try:
            geo_script.check(path)
        except GeometryError as exc:
            assert "\n" not in str(exc)


@settings(max_examples=200, deadline=None)
@given(st.binary(max_size=200))
def test_tokenizer_on_random_bytes(data):
    text = data.decode("latin-1")
    try:
        tokens = geo_script.tokenize(text)
    except UnsafeGeometryError:
        return
    assert "".join(text[a.end : b.start] for a, b in zip(tokens, tokens[1:])).strip(" \t\r\f\n") == ""
    assert all(a.line <= b.line for a, b in zip(tokens, tokens[1:]))
