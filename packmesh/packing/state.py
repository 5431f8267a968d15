"""The per-sphere state of a run, registered in one place.

Every array with one entry (or one column) per internal sphere lives in a :class:`SphereState`:
the centres, the radii, the input index of each sphere, and whatever a relaxation or guard
adds (FIRE's velocities, the wall guard's last safe positions). Reordering the spheres (cell
order) or removing some (trapped spheres, plugs) goes through :meth:`SphereState.permute` and
:meth:`SphereState.remove`, which apply it to every registered array, so no array can fall out
of step with the others.
"""

from __future__ import annotations

import numpy as np


class SphereState:
    """Per-sphere arrays; the last axis of each is the sphere.

    X: (3, n) centres (the layout of the compiled kernels; the NumPy gathers of the rare
    checks are also faster on 1-D rows); r: (n,) radii; ids: (n,) input index of each sphere
    still in the run. More arrays join with :meth:`register`.
    """

    def __init__(self, x: np.ndarray, r: np.ndarray):
        self._arrays: dict[str, np.ndarray] = {"r": np.ascontiguousarray(r, dtype=np.float64)}
        self.register("X", np.ascontiguousarray(np.asarray(x, dtype=np.float64).T))
        self.register("ids", np.arange(len(self.r)))
        self.n_start = self.n

    def register(self, name: str, array: np.ndarray) -> np.ndarray:
        """Add (or replace) a per-sphere array; returns it."""
        if array.shape[-1] != self.n:
            raise ValueError(f"per-sphere array {name} has {array.shape[-1]} entries, not {self.n}")
        self._arrays[name] = array
        return array

    def __getitem__(self, name: str) -> np.ndarray:
        return self._arrays[name]

    def get(self, name: str) -> np.ndarray | None:
        return self._arrays.get(name)

    @property
    def X(self) -> np.ndarray:
        return self._arrays["X"]

    @property
    def r(self) -> np.ndarray:
        return self._arrays["r"]

    @property
    def ids(self) -> np.ndarray:
        return self._arrays["ids"]

    @property
    def n(self) -> int:
        return len(self._arrays["r"])

    def scale_radii(self, factor: float) -> None:
        """Multiply every radius by ``factor`` (the growth and shrink steps of eqs. 1 and 4)."""
        self._arrays["r"] *= factor

    def _select(self, index: np.ndarray) -> None:
        for name, a in self._arrays.items():
            self._arrays[name] = np.ascontiguousarray(a[..., index])

    def permute(self, order: np.ndarray) -> None:
        """Reorder every array: new position k holds old sphere order[k]."""
        self._select(order)

    def remove(self, idx: np.ndarray) -> np.ndarray:
        """Remove the spheres ``idx`` from every array; returns the (n_old,) mask of those kept."""
        keep = np.ones(self.n, dtype=bool)
        keep[idx] = False
        self._select(keep)
        return keep
