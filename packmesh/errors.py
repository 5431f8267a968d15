"""Exceptions raised by packmesh; the CLI turns them into one-line messages."""

from __future__ import annotations


class PackmeshError(Exception):
    """Base class of every error packmesh raises on purpose."""


class InputError(PackmeshError):
    """A parameter is out of range or inconsistent (n < 1, overlap outside (0, 1), ...)."""


class GeometryError(PackmeshError):
    """The geometry file is missing, unreadable, unsupported, or not a closed container."""


class UnsafeGeometryError(GeometryError):
    """A ``.geo`` script would run shell commands or end the process."""


class GmshError(GeometryError):
    """gmsh crashed, exited, ran out of memory or failed during a call in its worker process."""


class GmshTimeoutError(GmshError):
    """A gmsh call passed its deadline; the worker process was stopped."""


class ResourceError(PackmeshError):
    """The run would need more memory than the machine has."""


class OutputError(PackmeshError):
    """An output file cannot be written."""


class PackingError(PackmeshError):
    """A run ended in a state that would be a wrong answer (a centre outside the container, an
    impossible density); nothing is written."""
