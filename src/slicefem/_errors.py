"""Exception and warning classes of slicefem.

Every class subclasses a builtin so that ``except ValueError`` keeps working.
"""

from __future__ import annotations

__all__ = [
    "ContourError",
    "InputError",
    "InvalidMeshError",
    "MeshingError",
    "MissingDependencyError",
    "SlicefemError",
    "SlicefemWarning",
    "VerificationError",
]


class SlicefemError(Exception):
    """Base class of every slicefem error."""


class SlicefemWarning(UserWarning):
    """Base class of every slicefem warning."""


class InputError(SlicefemError, ValueError):
    """A file or argument that cannot be read as the input it claims to be."""


class ContourError(InputError):
    """An invalid contour stack, located by file, slice and contour.

    Parameters
    ----------
    message : str
        What is wrong, e.g. ``"self-intersection at (1.5, 2.0)"``.
    file : str, optional
        The file the stack came from.
    slice_index : int, optional
        Index of the slice in the input (after sorting by z).
    z : float, optional
        Height of the slice.
    contour_index : int, optional
        Index of the contour within its slice, as given in the input.
    label : str, optional
        Label of the contour.
    """

    def __init__(
        self,
        message: str,
        *,
        file: str | None = None,
        slice_index: int | None = None,
        z: float | None = None,
        contour_index: int | None = None,
        label: str | None = None,
    ) -> None:
        self.message = message
        self.file = file
        self.slice_index = slice_index
        self.z = z
        self.contour_index = contour_index
        self.label = label
        super().__init__(self._format())

    def _format(self) -> str:
        where = []
        if self.file is not None:
            where.append(str(self.file))
        if self.slice_index is not None:
            zs = f", z={self.z:g}" if self.z is not None else ""
            where.append(f"slice {self.slice_index}{zs}")
        elif self.z is not None:
            where.append(f"slice at z={self.z:g}")
        if self.contour_index is not None:
            lab = f" ('{self.label}')" if self.label is not None else ""
            where.append(f"contour {self.contour_index}{lab}")
        return (": ".join(where) + ": " if where else "") + self.message

    def located(self, **context: object) -> ContourError:
        """Return a copy with more location fields filled in (existing ones win)."""
        fields = {
            k: getattr(self, k)
            for k in ("file", "slice_index", "z", "contour_index", "label")
        }
        for k, v in context.items():
            if fields.get(k) is None:
                fields[k] = v
        return ContourError(self.message, **fields)  # type: ignore[arg-type]


class InvalidMeshError(SlicefemError, ValueError):
    """A mesh that violates the invariants of :class:`slicefem.TetMesh`."""


class MeshingError(SlicefemError, RuntimeError):
    """The reconstruction or a mesh operation could not produce a valid mesh."""


class VerificationError(MeshingError):
    """A mesh failed a verified property; ``report`` holds the details."""

    def __init__(self, message: str, report: object = None) -> None:
        super().__init__(message)
        self.report = report


class MissingDependencyError(SlicefemError, ImportError):
    """An optional dependency is missing; the message names the pip extra."""
