"""A thin container for regular 3D images: label volumes, CT/CBCT intensities, resampled fields."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ["ImageVolume"]


@dataclass(frozen=True, slots=True)
class ImageVolume:
    """A scalar image on a regular axis-aligned grid.

    Attributes
    ----------
    values : (nx, ny, nz) array
        ``values[i, j, k]`` is the sample at ``origin + spacing * (i, j, k)``. For VTK
        (x fastest) use ``values.ravel(order="F")``.
    spacing : (3,) float
    origin : (3,) float
    name : str, default: "values"
        What the values are ("HU", "label", "von_mises", ...).
    meta : dict
        Free-form metadata (e.g. the source file, label names for label volumes).

    Examples
    --------
    >>> import numpy as np
    >>> v = ImageVolume(np.zeros((4, 5, 6)), spacing=(0.5, 0.5, 1.0))
    >>> v.shape, v.bounds.tolist()
    ((4, 5, 6), [0.0, 0.0, 0.0, 1.5, 2.0, 5.0])
    """

    values: NDArray
    spacing: NDArray[np.float64] = field(default_factory=lambda: np.ones(3))
    origin: NDArray[np.float64] = field(default_factory=lambda: np.zeros(3))
    name: str = "values"
    meta: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        vals = np.asarray(self.values)
        if vals.ndim != 3:
            raise ValueError(f"values must be a 3D array; got shape {vals.shape}")
        sp = np.asarray(self.spacing, dtype=np.float64).reshape(3)
        if (sp <= 0).any() or not np.isfinite(sp).all():
            raise ValueError(f"spacing must be positive and finite; got {sp.tolist()}")
        org = np.asarray(self.origin, dtype=np.float64).reshape(3)
        for a in (vals, sp, org):
            a.flags.writeable = False
        object.__setattr__(self, "values", vals)
        object.__setattr__(self, "spacing", sp)
        object.__setattr__(self, "origin", org)

    @property
    def shape(self) -> tuple[int, int, int]:
        """``(nx, ny, nz)``."""
        return tuple(int(s) for s in self.values.shape)  # type: ignore[return-value]

    @property
    def bounds(self) -> NDArray[np.float64]:
        """``[xmin, ymin, zmin, xmax, ymax, zmax]`` of the sample points."""
        hi = self.origin + self.spacing * (np.array(self.shape) - 1)
        return np.r_[self.origin, hi]

    def axis_coordinates(self, axis: int) -> NDArray[np.float64]:
        """Coordinates of the sample planes along ``axis`` (0, 1 or 2)."""
        return self.origin[axis] + self.spacing[axis] * np.arange(self.shape[axis])

    def with_values(self, values: ArrayLike, name: str | None = None) -> ImageVolume:
        """A copy on the same grid with other values."""
        return dataclasses.replace(self, values=np.asarray(values), name=name or self.name)

    def __repr__(self) -> str:
        return (f"<ImageVolume '{self.name}': shape {self.shape}, spacing "
                f"{np.round(self.spacing, 6).tolist()}, dtype {self.values.dtype}>")
