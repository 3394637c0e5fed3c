"""Small array checks with argument names in their messages (the pyvista ``name=`` idea)."""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ["as_points", "check_finite", "check_shape", "check_sorted"]


def check_shape(arr: np.ndarray, shape: tuple[int | None, ...], name: str = "Array") -> None:
    """Raise ``ValueError`` unless ``arr`` has ``shape`` (``None`` matches any length).

    Examples
    --------
    >>> import numpy as np
    >>> check_shape(np.zeros((4, 3)), (None, 3), name="points")
    >>> check_shape(np.zeros((4, 2)), (None, 3), name="points")
    Traceback (most recent call last):
    ...
    ValueError: points must have shape (n, 3); got (4, 2)
    """
    ok = arr.ndim == len(shape) and all(s is None or s == a for s, a in zip(shape, arr.shape))
    if not ok:
        want = ", ".join("n" if s is None else str(s) for s in shape)
        if len(shape) == 1:
            want += ","
        raise ValueError(f"{name} must have shape ({want}); got {tuple(arr.shape)}")


def check_finite(arr: np.ndarray, name: str = "Array") -> None:
    """Raise ``ValueError`` naming the first non-finite entry of ``arr``."""
    bad = ~np.isfinite(arr)
    if bad.any():
        idx = tuple(int(i) for i in np.argwhere(bad)[0])
        raise ValueError(f"{name} must be finite; got {arr[idx]} at index {idx}")


def check_sorted(arr: np.ndarray, *, strict: bool = False, name: str = "Array") -> None:
    """Raise ``ValueError`` unless the 1-D ``arr`` is (strictly) increasing."""
    d = np.diff(arr)
    bad = d <= 0 if strict else d < 0
    if bad.any():
        i = int(np.argmax(bad))
        rel = "strictly increasing" if strict else "increasing"
        raise ValueError(f"{name} must be {rel}; got {arr[i]!r} then {arr[i + 1]!r} at index {i}")


def as_points(arr: ArrayLike, dim: int = 3, name: str = "points") -> NDArray[np.float64]:
    """Return ``arr`` as a C-contiguous ``(n, dim) float64`` array, checked finite."""
    out = np.ascontiguousarray(arr, dtype=np.float64)
    check_shape(out, (None, dim), name=name)
    check_finite(out, name=name)
    return out
