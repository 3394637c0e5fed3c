"""A parallel-projection camera shared by the numpy renderers and the VTK scenes.

Pixel ``(row, col)`` of an ``(height, width)`` image looks along ``direction`` through the
world point ``focal + ((col + 0.5) - width/2) * s * right + (height/2 - (row + 0.5)) * s * up``
with ``s = 2 * parallel_scale / height`` (row 0 at the top, as in a PNG). ``right`` is
``direction x up`` (VTK's convention), so the same camera set on a VTK renderer gives the
same picture.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ["ParallelCamera", "axis_camera", "orbit_camera"]


def _unit(v: ArrayLike, name: str) -> NDArray[np.float64]:
    a = np.asarray(v, dtype=np.float64).reshape(3)
    n = float(np.linalg.norm(a))
    if not np.isfinite(n) or n == 0.0:
        raise ValueError(f"{name} must be a finite non-zero 3-vector; got {a.tolist()}")
    return a / n


@dataclass(frozen=True, slots=True)
class ParallelCamera:
    """Orthographic camera.

    Attributes
    ----------
    focal : (3,) float
        The world point at the image centre.
    direction : (3,) float
        Unit viewing direction (from the eye into the scene).
    up : (3,) float
        Unit view-up, orthogonalised against ``direction``.
    parallel_scale : float
        Half the image height in world units.
    size : (int, int)
        ``(height, width)`` in pixels.
    """

    focal: NDArray[np.float64]
    direction: NDArray[np.float64]
    up: NDArray[np.float64]
    parallel_scale: float
    size: tuple[int, int] = (128, 128)

    def __post_init__(self) -> None:
        d = _unit(self.direction, "direction")
        u = np.asarray(self.up, dtype=np.float64).reshape(3)
        u = u - d * float(u @ d)
        u = _unit(u, "up (orthogonal to direction)")
        f = np.asarray(self.focal, dtype=np.float64).reshape(3)
        if not np.isfinite(f).all():
            raise ValueError(f"focal must be finite; got {f.tolist()}")
        if not (self.parallel_scale > 0):
            raise ValueError(f"parallel_scale must be > 0; got {self.parallel_scale}")
        h, w = (int(s) for s in self.size)
        if h < 1 or w < 1:
            raise ValueError(f"size must be positive (height, width); got {self.size}")
        for a in (d, u, f):
            a.flags.writeable = False
        object.__setattr__(self, "direction", d)
        object.__setattr__(self, "up", u)
        object.__setattr__(self, "focal", f)
        object.__setattr__(self, "parallel_scale", float(self.parallel_scale))
        object.__setattr__(self, "size", (h, w))

    @property
    def right(self) -> NDArray[np.float64]:
        """Unit right vector ``direction x up``."""
        return np.cross(self.direction, self.up)

    @property
    def pixel_size(self) -> float:
        """World size of one pixel."""
        return 2.0 * self.parallel_scale / self.size[0]

    def pixel_points(self) -> NDArray[np.float64]:
        """World points of the pixel centres on the plane through ``focal``, (h, w, 3)."""
        h, w = self.size
        s = self.pixel_size
        cols = (np.arange(w) + 0.5 - w / 2.0) * s
        rows = (h / 2.0 - (np.arange(h) + 0.5)) * s
        return (self.focal + rows[:, None, None] * self.up
                + cols[None, :, None] * self.right)

    def rotated(self, angle_deg: float, axis: ArrayLike | None = None) -> ParallelCamera:
        """The camera orbited by ``angle_deg`` about ``axis`` (default: ``up``) through focal."""
        k = _unit(self.up if axis is None else axis, "axis")
        t = np.deg2rad(angle_deg)

        def rot(v: NDArray[np.float64]) -> NDArray[np.float64]:
            return (v * np.cos(t) + np.cross(k, v) * np.sin(t)
                    + k * float(k @ v) * (1 - np.cos(t)))

        return dataclasses.replace(self, direction=rot(self.direction), up=rot(self.up))

    def with_size(self, size: tuple[int, int]) -> ParallelCamera:
        """The same view at another image size (the vertical extent is kept)."""
        return dataclasses.replace(self, size=size)


def axis_camera(bounds: ArrayLike, axis: int = 2, *, sign: int = -1,
                size: tuple[int, int] = (128, 128), margin: float = 1.05) -> ParallelCamera:
    """A camera looking along ``sign * axis`` at the box ``bounds`` (xmin..zmax), framing it.

    Examples
    --------
    >>> cam = axis_camera([0, 0, 0, 10, 10, 10], axis=2, size=(64, 64))
    >>> cam.direction.tolist(), cam.up.tolist()
    ([0.0, 0.0, -1.0], [0.0, 1.0, 0.0])
    """
    b = np.asarray(bounds, dtype=np.float64).reshape(6)
    centre = 0.5 * (b[:3] + b[3:])
    ext = b[3:] - b[:3]
    d = np.zeros(3)
    d[axis] = float(sign)
    up = np.zeros(3)
    up[2 if axis != 2 else 1] = 1.0
    h, w = size
    others = [a for a in range(3) if a != axis]
    up_axis = int(np.argmax(np.abs(up)))
    right_axis = [a for a in others if a != up_axis][0]
    half = max(ext[up_axis] / 2.0, ext[right_axis] / 2.0 * h / w) * margin
    return ParallelCamera(centre, d, up, max(half, 1e-9), size)


def orbit_camera(bounds: ArrayLike, azimuth: float = 30.0, elevation: float = 20.0, *,
                 size: tuple[int, int] = (128, 128), margin: float = 1.0,
                 up_axis: int = 2) -> ParallelCamera:
    """A camera orbiting the box centre at ``azimuth``/``elevation`` degrees, framing the
    bounding sphere (so every view of a turntable has the same scale)."""
    b = np.asarray(bounds, dtype=np.float64).reshape(6)
    centre = 0.5 * (b[:3] + b[3:])
    radius = 0.5 * float(np.linalg.norm(b[3:] - b[:3]))
    az, el = np.deg2rad(azimuth), np.deg2rad(elevation)
    up = np.zeros(3)
    up[up_axis] = 1.0
    a1, a2 = [a for a in range(3) if a != up_axis]
    eye = np.zeros(3)
    eye[a1] = np.cos(el) * np.cos(az)
    eye[a2] = np.cos(el) * np.sin(az)
    eye[up_axis] = np.sin(el)
    h, w = size
    return ParallelCamera(centre, -eye, up, max(radius * margin * max(1.0, h / w), 1e-9), size)
