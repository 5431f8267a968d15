"""Size specifications: the local sphere diameter (node spacing) as a number, an expression in
x, y, z, ``auto`` (from the container's local thickness) or ``gmsh`` (a ``.geo`` file's own
background mesh-size field).

An expression is parsed with :mod:`ast` and compiled by walking an allow-list of node types
into a NumPy-vectorised closure; nothing of the text is ever passed to ``eval`` or ``exec``.
Allowed: numbers, the names ``x y z pi e``, unary ``+ -``, binary ``+ - * / **`` (``^`` is read as
``**``), and calls of ``sqrt exp log sin cos tanh abs`` (one argument) and ``min max`` (two to
:data:`MAX_ARGS` arguments). Everything else is refused with a one-line :class:`InputError`
naming the spec and the offending token.
"""

from __future__ import annotations

import ast
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .errors import InputError

# Limits that keep a hostile spec cheap to refuse: its length, the depth of its syntax tree,
# the size of any exponent that is a literal, and the arguments of min / max.
MAX_SPEC_LENGTH = 500
MAX_DEPTH = 32
MAX_EXPONENT = 64.0
MAX_ARGS = 16

_UNARY: dict[str, Callable[[Any], Any]] = {
    "sqrt": np.sqrt, "exp": np.exp, "log": np.log, "sin": np.sin, "cos": np.cos, "tanh": np.tanh, "abs": np.abs,
}
_VARIADIC: dict[str, Callable[..., Any]] = {
    "min": lambda *a: np.minimum.reduce(np.broadcast_arrays(*a)),
    "max": lambda *a: np.maximum.reduce(np.broadcast_arrays(*a)),
}
_CONSTANTS = {"pi": math.pi, "e": math.e}
_VARIABLES = {"x": 0, "y": 1, "z": 2}
_BINARY: dict[type, Callable[[Any, Any], Any]] = {
    ast.Add: np.add, ast.Sub: np.subtract, ast.Mult: np.multiply, ast.Div: np.true_divide, ast.Pow: np.power,
}
_BINARY_TOKEN = {ast.Add: "+", ast.Sub: "-", ast.Mult: "*", ast.Div: "/", ast.Pow: "**"}

# A compiled node: (x, y, z) arrays (m,) -> (m,) array or a float.
_Node = Callable[[np.ndarray, np.ndarray, np.ndarray], Any]


@dataclass(frozen=True)
class SizeSpec:
    """A parsed ``--size`` spec.

    kind: "constant", "expression", "auto" or "gmsh"; spec: the text given; constant: the value
    of a constant spec (also of an expression without x, y, z), else None; function: the
    compiled expression ``(m, 3) -> (m,)`` for kind "expression", else None.
    """

    kind: str
    spec: str
    constant: float | None = None
    function: Callable[[np.ndarray], np.ndarray] | None = field(default=None, compare=False, repr=False)


@dataclass(frozen=True)
class SizeField:
    """A local sphere diameter field: ``field(points (m, 3)) -> (m,)`` diameters in model units.

    kind: "constant", "expression", "auto", "gmsh" or "callable"; spec: the text given (for the
    report); constant: the diameter of a constant field, else None; function: the underlying
    ``(m, 3) -> (m,)`` map (None for a constant); info: what built the field (for ``auto``
    and ``gmsh``: its parameters and statistics), for the report; fallback: see below.

    Calling the field checks its values: a value that is not positive and finite raises
    InputError naming the spec and the point.
    """

    kind: str
    spec: str
    constant: float | None = None
    function: Callable[[np.ndarray], np.ndarray] | None = field(default=None, compare=False, repr=False)
    info: dict = field(default_factory=dict, compare=False, repr=False)
    #: another field that meets the same sphere count, for the thickness check to try where it
    #: refuses this one (``auto`` at a fixed n: the thin sections coarsened together, not floored)
    fallback: SizeField | None = field(default=None, compare=False, repr=False)

    def __call__(self, points: np.ndarray) -> np.ndarray:
        p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        if self.function is None:
            return np.full(len(p), float(self.constant))
        with np.errstate(all="ignore"):
            raw = self.function(p)
        try:
            values = np.broadcast_to(np.asarray(raw, dtype=np.float64), (len(p),)).copy()
        except (ValueError, TypeError) as exc:
            shape = getattr(raw, "shape", type(raw).__name__)
            raise InputError(f"size '{self.spec}': the field returned {shape} for {len(p)} points "
                             f"(it must give one diameter per point)") from exc
        bad = ~(np.isfinite(values) & (values > 0))
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            where = ", ".join(f"{c:.6g}" for c in p[i])
            raise InputError(f"size '{self.spec}': the field is {values[i]:.6g} at ({where}); a sphere diameter "
                             f"must be positive and finite ({int(bad.sum())} of {len(p)} points)")
        return values


def _refuse(spec: str, why: str) -> InputError:
    return InputError(f"--size '{_shorten(spec)}': {why}")


def _shorten(text: str, limit: int = 60) -> str:
    return text if len(text) <= limit else text[:limit] + "..."


def _token(spec: str, node: ast.AST) -> str:
    """The source text of ``node`` (shortened), to name the offending part of a spec."""
    seg = ast.get_source_segment(spec, node)
    return _shorten(seg if seg else type(node).__name__, 40)


class _Compiler:
    """Walks a parsed expression over the allow-list and builds the vectorised closure.

    Each compiled node is returned with its value when it is constant (no x, y, z below it),
    so that literal overflows (``9**9**9``, ``1e400``) are refused when parsing.
    """

    def __init__(self, spec: str):
        self.spec = spec

    def refuse(self, node: ast.AST, why: str) -> InputError:
        return _refuse(self.spec, f"{why} '{_token(self.spec, node)}'")

    def compile(self, node: ast.AST, depth: int = 0) -> tuple[_Node, float | None]:
        if depth > MAX_DEPTH:
            raise _refuse(self.spec, f"nested more than {MAX_DEPTH} deep")
        if isinstance(node, ast.Constant):
            return self._constant(node)
        if isinstance(node, ast.Name):
            return self._name(node)
        if isinstance(node, ast.UnaryOp) and isinstance(node.op, (ast.UAdd, ast.USub)):
            inner, value = self.compile(node.operand, depth + 1)
            if isinstance(node.op, ast.UAdd):
                return inner, value
            return self._fold(node, lambda x, y, z: np.negative(inner(x, y, z)), value, lambda v: -v)
        if isinstance(node, ast.BinOp) and type(node.op) in _BINARY:
            return self._binary(node, depth)
        if isinstance(node, ast.Call):
            return self._call(node, depth)
        raise self.refuse(node, "not allowed in a size expression:")

    def _fold(self, node: ast.AST, fn: _Node, *constant) -> tuple[_Node, float | None]:
        """``fn`` with the constant value of its node, if all its inputs are constant."""
        inputs, op = constant[:-1], constant[-1]
        if any(v is None for v in inputs):
            return fn, None
        with np.errstate(all="ignore"):
            value = float(op(*inputs))
        if not math.isfinite(value):
            raise self.refuse(node, "overflows or is undefined:")
        return (lambda x, y, z: value), value

    def _constant(self, node: ast.Constant) -> tuple[_Node, float]:
        v = node.value
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise self.refuse(node, "not a number:")
        try:
            value = float(v)
        except OverflowError:
            raise self.refuse(node, "number too large:") from None
        if not math.isfinite(value):
            raise self.refuse(node, "number too large:")
        return (lambda x, y, z: value), value

    def _name(self, node: ast.Name) -> tuple[_Node, float | None]:
        if node.id in _VARIABLES:
            axis = _VARIABLES[node.id]
            return (lambda x, y, z: (x, y, z)[axis]), None
        if node.id in _CONSTANTS:
            value = _CONSTANTS[node.id]
            return (lambda x, y, z: value), value
        raise self.refuse(node, "unknown name (use x, y, z, pi, e):")

    def _binary(self, node: ast.BinOp, depth: int) -> tuple[_Node, float | None]:
        left, lv = self.compile(node.left, depth + 1)
        right, rv = self.compile(node.right, depth + 1)
        op = _BINARY[type(node.op)]
        if isinstance(node.op, ast.Pow) and rv is not None and abs(rv) > MAX_EXPONENT:
            raise self.refuse(node, f"exponent larger than {MAX_EXPONENT:g} in")
        return self._fold(node, lambda x, y, z: op(left(x, y, z), right(x, y, z)), lv, rv, op)

    def _call(self, node: ast.Call, depth: int) -> tuple[_Node, float | None]:
        if not isinstance(node.func, ast.Name) or node.func.id not in (*_UNARY, *_VARIADIC):
            raise self.refuse(node.func, "not an allowed function (sqrt exp log sin cos tanh abs min max):")
        name = node.func.id
        if node.keywords:
            raise self.refuse(node, "keyword arguments are not allowed:")
        if any(isinstance(a, ast.Starred) for a in node.args):
            raise self.refuse(node, "starred arguments are not allowed:")
        count = len(node.args)
        if name in _UNARY and count != 1:
            raise self.refuse(node, f"{name} takes one argument, got {count}:")
        if name in _VARIADIC and not 2 <= count <= MAX_ARGS:
            raise self.refuse(node, f"{name} takes 2 to {MAX_ARGS} arguments, got {count}:")
        compiled = [self.compile(a, depth + 1) for a in node.args]
        args = [c for c, _ in compiled]
        values = [v for _, v in compiled]
        fn = _UNARY.get(name) or _VARIADIC[name]
        if name in _UNARY:
            a0 = args[0]
            return self._fold(node, lambda x, y, z: fn(a0(x, y, z)), values[0], fn)
        return self._fold(node, lambda x, y, z: fn(*(a(x, y, z) for a in args)), *values, fn)


def _compile_expression(spec: str) -> tuple[Callable[[np.ndarray], np.ndarray], float | None]:
    """The vectorised ``(m, 3) -> (m,)`` map of an expression spec and its value if constant."""
    if len(spec) > MAX_SPEC_LENGTH:
        raise _refuse(spec, f"longer than {MAX_SPEC_LENGTH} characters")
    if not spec.strip():
        raise _refuse(spec, "empty")
    text = spec.replace("^", "**")
    try:
        tree = ast.parse(text.strip(), mode="eval")
    except SyntaxError as exc:
        raise _refuse(spec, f"not an arithmetic expression ({exc.msg})") from None
    except (RecursionError, MemoryError, ValueError):
        raise _refuse(spec, f"nested more than {MAX_DEPTH} deep") from None
    # positions in the tree refer to the translated text; name tokens from it
    node_fn, value = _Compiler(text.strip()).compile(tree.body)

    def function(points: np.ndarray) -> np.ndarray:
        p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        return np.broadcast_to(node_fn(p[:, 0], p[:, 1], p[:, 2]), (len(p),))

    return function, value


def parse_size(text: str) -> SizeSpec:
    """Parse a ``--size`` spec: a number, ``auto``, ``gmsh``, or an arithmetic expression in
    x, y, z (see the module docstring). An expression without x, y, z is a constant. Raises
    InputError naming the spec and the offending token; a constant must be positive and finite.
    """
    if not isinstance(text, str):
        raise InputError(f"--size: expected text, got {type(text).__name__}")
    word = text.strip().lower()
    if word in ("auto", "gmsh"):
        return SizeSpec(word, text.strip())
    function, value = _compile_expression(text)
    if value is not None:
        if not value > 0:
            raise _refuse(text, f"the size is {value:g}; a sphere diameter must be positive")
        return SizeSpec("constant", text.strip(), float(value))
    return SizeSpec("expression", text.strip(), None, function)


def constant_field(diameter: float, spec: str | None = None) -> SizeField:
    """The uniform field of ``diameter``; InputError unless it is positive and finite."""
    if isinstance(diameter, bool) or not isinstance(diameter, (int, float, np.floating, np.integer)):
        raise InputError(f"size: expected a number, got {type(diameter).__name__}")
    d = float(diameter)
    if not (math.isfinite(d) and d > 0):
        raise InputError(f"size {spec or d!r}: a sphere diameter must be positive and finite")
    return SizeField("constant", spec if spec is not None else repr(d), d)


def resolve_size(spec: Any, container, diameter: float, fit=None) -> SizeField:
    """The size field of ``spec`` for ``container``.

    spec: a :class:`SizeField` (returned as is), a number, a spec string (see
    :func:`parse_size`), a :class:`SizeSpec`, or a callable ``(m, 3) points -> (m,)`` diameters.
    diameter: the uniform spacing (2 x the eq. 5 radius at the requested n), the global size
    of ``auto`` (``fit``: how ``auto`` meets a sphere count, see
    :func:`packmesh.feature_size.auto_field`). ``auto`` measures the container's local thickness
    (:mod:`packmesh.feature_size`);
    ``gmsh`` meshes the container's ``.geo`` file at its own sizes in the gmsh worker.
    """
    if isinstance(spec, SizeField):
        return spec
    if isinstance(spec, str):
        spec = parse_size(spec)
    if isinstance(spec, SizeSpec):
        if spec.kind == "constant":
            return SizeField("constant", spec.spec, spec.constant)
        if spec.kind == "expression":
            return SizeField("expression", spec.spec, None, spec.function)
        if spec.kind == "auto":
            from . import feature_size

            return feature_size.auto_field(container, diameter, fit=fit)
        if spec.kind == "gmsh":
            return gmsh_field(container)
        raise InputError(f"--size: unknown kind {spec.kind!r}")
    if isinstance(spec, (int, float, np.floating, np.integer)) and not isinstance(spec, bool):
        return constant_field(spec)
    if callable(spec):
        name = getattr(spec, "__name__", type(spec).__name__)
        return SizeField("callable", f"callable {name}", None, spec)
    raise InputError(f"size: expected a number, a spec string, a SizeField or a callable, got {type(spec).__name__}")


def gmsh_field(container) -> SizeField:
    """The ``.geo`` file's own background mesh-size field, as the local size of gmsh's 3-D mesh
    at its nodes (the mean length of each node's edges), interpolated linearly between nodes
    (nearest node outside their convex hull). InputError unless the container comes from a
    ``.geo`` with a mesh-size field."""
    from scipy.interpolate import LinearNDInterpolator, NearestNDInterpolator

    from . import gmsh_adapter

    source = container.source
    if source.suffix.lower() != ".geo":
        raise InputError(f"--size gmsh: {source} is not a .geo script (only a .geo carries mesh-size fields)")
    nodes, sizes = gmsh_adapter.size_field_nodes(source, container.trust_script, container.gmsh_timeout)
    linear = LinearNDInterpolator(nodes, sizes)
    nearest = NearestNDInterpolator(nodes, sizes)

    def function(points: np.ndarray) -> np.ndarray:
        p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        values = linear(p)
        outside = np.isnan(values)
        if outside.any():
            values[outside] = nearest(p[outside])
        return values

    info = {"nodes": len(nodes), "size_min": float(sizes.min()), "size_median": float(np.median(sizes)),
            "size_max": float(sizes.max())}
    return SizeField("gmsh", "gmsh", None, function, info)
