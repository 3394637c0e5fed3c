"""Size fields: the wanted edge length at every point (uniform, or finer near a region,
a point or a plane), respected by :func:`slicefem.meshing.improve.improve`.

A :class:`SizeField` is a frozen description; :meth:`SizeField.__call__` evaluates it on
points (and optionally their region ids), vectorised. The field is the minimum of the
base size and every refinement; each refinement grows linearly (``grading``) away from
where it applies, so the mesh coarsens smoothly.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from slicefem._errors import InputError

__all__ = ["Refinement", "SizeField", "parse_size"]


@dataclass(frozen=True, slots=True)
class Refinement:
    """One local refinement of a :class:`SizeField`.

    Attributes
    ----------
    kind : {"point", "plane", "region"}
    size : float
        Edge length where the refinement applies.
    at : tuple of float
        ``"point"``: ``(x, y, z)``; ``"plane"``: ``(nx, ny, nz, d)`` for the plane
        ``n·x = d`` (``n`` is normalised); ``"region"``: unused.
    region : int
        Region id for ``"region"`` (the size applies inside that region).
    radius : float, default: 0
        Distance within which ``size`` applies fully.
    grading : float, default: 0.5
        Growth of the size per unit distance beyond ``radius`` (``0``: a step).
    """

    kind: str
    size: float
    at: tuple[float, ...] = ()
    region: int = 0
    radius: float = 0.0
    grading: float = 0.5

    def __post_init__(self) -> None:
        if self.kind not in ("point", "plane", "region"):
            raise InputError(f"refinement kind must be 'point', 'plane' or 'region'; got {self.kind!r}")
        if not self.size > 0:
            raise InputError(f"refinement size must be positive; got {self.size}")
        need = {"point": 3, "plane": 4, "region": 0}[self.kind]
        if len(self.at) != need:
            raise InputError(f"a {self.kind} refinement needs {need} coordinates in 'at'; "
                             f"got {len(self.at)}")


@dataclass(frozen=True, slots=True)
class SizeField:
    """Wanted edge length: ``min(base, refinements...)``.

    Attributes
    ----------
    base : float
        Size everywhere (``inf``: no global limit).
    refinements : tuple of Refinement

    Examples
    --------
    >>> import numpy as np
    >>> f = SizeField(1.0, (Refinement("point", 0.1, (0, 0, 0), grading=0.5),))
    >>> f(np.array([[0, 0, 0], [1, 0, 0], [5, 0, 0]], float)).round(3).tolist()
    [0.1, 0.6, 1.0]
    """

    base: float = float("inf")
    refinements: tuple[Refinement, ...] = field(default_factory=tuple)

    def __post_init__(self) -> None:
        if not self.base > 0:
            raise InputError(f"base size must be positive; got {self.base}")
        object.__setattr__(self, "refinements", tuple(self.refinements))

    def __call__(self, points: ArrayLike, region: ArrayLike | None = None) -> NDArray[np.float64]:
        """Size at ``points`` ``(n, 3)``; ``region`` ``(n,)`` ids for region refinements.

        Returns
        -------
        (n,) float
        """
        p = np.asarray(points, float).reshape(-1, 3)
        h = np.full(len(p), float(self.base))
        for r in self.refinements:
            if r.kind == "point":
                d = np.linalg.norm(p - np.asarray(r.at, float), axis=1)
            elif r.kind == "plane":
                n = np.asarray(r.at[:3], float)
                nn = float(np.linalg.norm(n))
                d = np.abs(p @ (n / nn) - r.at[3] / nn)
            else:
                if region is None:
                    continue
                inside = np.asarray(region).reshape(-1) == r.region
                h = np.where(inside, np.minimum(h, r.size), h)
                continue
            h = np.minimum(h, r.size + r.grading * np.maximum(d - r.radius, 0.0))
        return h

    @property
    def uniform(self) -> bool:
        """True when there are no refinements."""
        return not self.refinements

    @property
    def min_size(self) -> float:
        """The smallest size anywhere."""
        return min([self.base] + [r.size for r in self.refinements])


def parse_size(spec: str | float | SizeField | None, region_ids: dict[str, int] | None = None
               ) -> SizeField | None:
    """A :class:`SizeField` from a number or a CLI string.

    Parameters
    ----------
    spec : str, float, SizeField or None
        ``"0.5"`` (uniform), or ``;``-separated items ``BASE``,
        ``point:x,y,z:SIZE[:RADIUS[:GRADING]]``, ``plane:nx,ny,nz,d:SIZE[...]``,
        ``region:LABEL:SIZE``; e.g. ``"1.0;region:enamel:0.3;plane:0,0,1,0:0.2"``.
    region_ids : dict of str to int, optional
        Label → region id, for ``region:LABEL``.

    Returns
    -------
    SizeField or None

    Raises
    ------
    InputError
        For an unreadable item or an unknown label.

    Examples
    --------
    >>> parse_size("2;point:0,0,1:0.5:1").refinements[0].radius
    1.0
    """
    if spec is None or isinstance(spec, SizeField):
        return spec
    if isinstance(spec, (int, float)):
        return SizeField(float(spec))
    base, refs = float("inf"), []
    for item in str(spec).split(";"):
        item = item.strip()
        if not item:
            continue
        parts = item.split(":")
        try:
            if len(parts) == 1:
                base = float(parts[0])
                continue
            kind = parts[0]
            extra = [float(x) for x in parts[3:5]]
            kw = dict(zip(("radius", "grading"), extra))
            if kind == "region":
                ids = region_ids or {}
                if parts[1] not in ids:
                    raise InputError(f"size: unknown region {parts[1]!r}; known: "
                                     f"{', '.join(sorted(ids)) or 'none'}")
                refs.append(Refinement("region", float(parts[2]), (), ids[parts[1]], **kw))
            else:
                at = tuple(float(x) for x in parts[1].split(","))
                refs.append(Refinement(kind, float(parts[2]), at, **kw))
        except (ValueError, IndexError) as err:
            raise InputError(f"size: cannot read {item!r} ({err}); expected e.g. "
                             "'1.0;point:0,0,1:0.2:0.5;region:enamel:0.3'") from err
    return SizeField(base, tuple(refs))
