"""What a ``.geo`` script may say: the allow-list of keywords, and why the rest is refused.

The tables name gmsh's keywords, plain command names, option categories and options, with the
reason each refused one is dangerous (it runs a program, writes or reads a file, ends gmsh, ...).
"""

from __future__ import annotations

import re

MAX_NESTING = 100  # gmsh's MAX_RECUR_TESTS and MAX_RECUR_LOOPS

GEO_SUFFIXES = {".geo"}
# exactly the spellings gmsh's MergeFile recognises; any other spelling is sniffed and may be parsed as a script
CAD_SUFFIXES = {".step", ".STEP", ".stp", ".STP", ".brep", ".brp", ".BRP", ".iges", ".IGES", ".igs", ".IGS"}
MESH_SUFFIXES = {".stl", ".STL", ".msh"}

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
REFUSED_KEYWORD_REASON = {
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
COMMAND_REASON = {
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
OPTION_CATEGORIES = {"General", "Geometry", "Mesh"}
REFUSED_CATEGORIES = {"Solver": "names programs gmsh runs", "Print": "controls file output",
                       "PostProcessing": "acts on post-processing views", "View": "acts on post-processing views"}
# string options of these categories that only set a value (all others name files or commands)
ALLOWED_STRING_OPTIONS = {("Geometry", "OCCTargetUnit"), ("Geometry", "PipeDefaultTrihedron")}
STRING_OPTIONS = {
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
REFUSED_NUMBER_OPTIONS = {
    ("General", "AbortOnError"): "makes gmsh end the process on the first error",
    ("General", "SaveOptions"): "writes gmsh's option file",
    ("General", "SaveSession"): "writes gmsh's session file",
    ("General", "DetachedProcess"): "detaches the programs gmsh runs",
    ("General", "Terminal"): "sends gmsh's messages to standard output",
}
# any option whose name says it deals with files, programs or the network
SUSPECT_OPTION_RE = re.compile(r"file|command|editor|browser|executable|socket|server|login|client|save|abort|exit",
                                re.IGNORECASE)
# ONELAB attributes a DefineConstant may carry; others (Macro, ...) make ONELAB act
DEFINE_ATTRIBUTES = {"Name", "Label", "ShortHelp", "Help", "Min", "Max", "Step", "Range", "Choices", "Visible",
                      "ReadOnly", "ReadOnlyRange", "Highlight", "Closed", "Units", "Graph", "AutoCheck", "Loop",
                      "NeverChanged", "Enum"}
FILE_COMMANDS = {"Include", "Merge", "MergeWithBoundingBox"}
STRING_KEYWORDS = {"StrCat", "Sprintf", "Str", "StrPrefix", "StrRelative", "StrSub", "StrReplace", "UpperCase",
                    "LowerCase", "LowerCaseIn", "StrChoice", "N2S", "NameToString", "S2N", "StringToName", "GetEnv",
                    "Today", "GetString", "GetStringValue", "GetForcedStr", "CurrentDir", "CurrentDirectory",
                    "CurrentFileName", "DirName", "AbsolutePath", "FixRelativePath", "GmshExecutableName",
                    "OnelabAction", "CodeName"}
