"""Contour stacks in and out: the JSON format of design §4.1, and dispatch by extension.

JSON layout (``labels`` and ``units`` optional; ``label`` defaults to ``"solid"``)::

    {"units": "mm", "labels": ["enamel", "dentin"],
     "slices": [{"z": 0.0, "contours": [{"label": "enamel", "points": [[x, y], ...]}]}]}

:func:`write_contours` writes every float with ``repr`` (shortest exact form), so
``read_contours(write_contours(stack))`` gives back the very same numbers.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from slicefem._atomic import atomic_path
from slicefem._errors import ContourError, InputError
from slicefem.contours import DEFAULT_LABEL, ContourStack

__all__ = ["VOLUME_SUFFIXES", "parse_label_spec", "read_contours", "write_contours"]

#: Suffixes read as label volumes by :func:`read_contours`.
VOLUME_SUFFIXES = (".nii", ".nii.gz", ".nrrd", ".nhdr", ".mha", ".mhd", ".vti", ".npy")


def _suffix(path: Path) -> str:
    name = path.name.lower()
    for suf in (".nii.gz",):
        if name.endswith(suf):
            return suf
    return path.suffix.lower()


def parse_label_spec(spec: str | Sequence[str] | Mapping[str, Any] | None
                     ) -> list[str] | dict[str, Any] | None:
    """Parse a ``--labels`` value: ``"a,b"`` (names to keep) or ``"a=3,b=2"`` (volume values).

    Examples
    --------
    >>> parse_label_spec("enamel=3,dentin=2,pulp=1")
    {'enamel': 3, 'dentin': 2, 'pulp': 1}
    >>> parse_label_spec("enamel, dentin")
    ['enamel', 'dentin']
    """
    if spec is None or isinstance(spec, Mapping):
        return spec  # type: ignore[return-value]
    if not isinstance(spec, str):
        return [str(s) for s in spec]
    items = [s.strip() for s in spec.split(",") if s.strip()]
    if not items:
        raise InputError(f"empty label list {spec!r}")
    if all("=" in s for s in items):
        out: dict[str, Any] = {}
        for s in items:
            name, _, val = s.partition("=")
            vals = [v for v in val.split("+") if v.strip()]
            try:
                ints = [int(v) for v in vals]
            except ValueError:
                raise InputError(f"label value must be an integer in {s!r}") from None
            out[name.strip()] = ints[0] if len(ints) == 1 else ints
        return out
    if any("=" in s for s in items):
        raise InputError(f"mix of 'name' and 'name=value' in {spec!r}")
    return items


def read_contours(path: str | os.PathLike[str], *, labels: Any = None,
                  **kwargs: Any) -> ContourStack:
    """Read a contour stack from any supported input, chosen by extension.

    Parameters
    ----------
    path : path-like
        ``.json`` (design §4.1), ``.dcm`` (DICOM RTSTRUCT) or a label volume
        (``.nii``, ``.nii.gz``, ``.nrrd``, ``.nhdr``, ``.mha``, ``.mhd``, ``.vti``, ``.npy``).
    labels : str, sequence of str or mapping, optional
        For contour inputs, the labels (RTSTRUCT: ROI names) to keep, in region-id order.
        For label volumes, ``{"name": value}`` or ``"name=value,..."`` (nested outer →
        inner, see :func:`slicefem.io.volumes.contours_from_labels`).
    **kwargs
        Passed to the volume route (``axis``, ``spacing``, ``origin``).

    Raises
    ------
    ContourError
        For a malformed or invalid stack; the message names the file, slice and contour.
    InputError
        For an unknown extension or an unreadable file.
    """
    p = Path(path)
    if not p.exists():
        raise FileNotFoundError(f"{p}: no such file")
    suf = _suffix(p)
    spec = parse_label_spec(labels)
    if suf == ".json":
        stack = _read_json(p)
    elif suf in (".dcm", ".dicom"):
        from slicefem.io.rtstruct import read_rtstruct

        return read_rtstruct(p, rois=spec)
    elif suf in VOLUME_SUFFIXES:
        from slicefem.io.volumes import contours_from_labels, read_label_volume

        vol = read_label_volume(p, **{k: kwargs.pop(k) for k in ("spacing", "origin")
                                      if k in kwargs})
        return contours_from_labels(vol, labels=spec, **kwargs)
    else:
        raise InputError(f"{p}: unknown contour input suffix {suf!r}; use .json, .dcm or a "
                         f"label volume ({', '.join(VOLUME_SUFFIXES)})")
    if spec is not None:
        if isinstance(spec, Mapping):
            raise InputError(f"{p}: 'name=value' labels only apply to label volumes")
        try:
            stack = stack.with_labels(spec)
        except ValueError as err:
            raise InputError(f"{p}: {err}") from None
    return stack


# ---------------------------------------------------------------------------- JSON read
def _read_json(path: Path) -> ContourStack:
    src = str(path)
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except UnicodeDecodeError as err:
        raise InputError(f"{src}: not UTF-8 text ({err.reason} at byte {err.start})") from None
    except json.JSONDecodeError as err:
        raise InputError(f"{src}: malformed JSON at line {err.lineno}, column {err.colno}: "
                         f"{err.msg}") from None
    return stack_from_json(doc, source=src)


def _type(v: Any) -> str:
    return type(v).__name__ if v is not None else "null"


def stack_from_json(doc: Any, *, source: str | None = None) -> ContourStack:
    """Build a :class:`ContourStack` from the parsed JSON document (design §4.1)."""

    def fail(msg: str, **where: Any) -> ContourError:
        return ContourError(msg, file=source, **where)

    if not isinstance(doc, dict):
        raise fail(f"the document must be an object with 'slices'; got {_type(doc)}")
    units = doc.get("units", "mm")
    if not isinstance(units, str):
        raise fail(f"'units' must be a string; got {_type(units)}")
    slices = doc.get("slices")
    if not isinstance(slices, list):
        raise fail(f"'slices' must be a list; got {_type(slices)}")
    order = doc.get("labels")
    if order is not None and not (isinstance(order, list)
                                  and all(isinstance(s, str) for s in order)):
        raise fail("'labels' must be a list of strings")
    zs, loops, labels = [], [], []
    for i, sl in enumerate(slices):
        at = f"slices[{i}]"
        if not isinstance(sl, dict):
            raise fail(f"{at} must be an object; got {_type(sl)}", slice_index=i)
        z = sl.get("z")
        if isinstance(z, bool) or not isinstance(z, (int, float)):
            raise fail(f"{at}.z must be a number; got {_type(z)}", slice_index=i)
        z = float(z)
        if not math.isfinite(z):
            raise fail(f"{at}.z is not finite: {z}", slice_index=i)
        cs = sl.get("contours")
        if not isinstance(cs, list):
            raise fail(f"{at}.contours must be a list; got {_type(cs)}", slice_index=i, z=z)
        sl_loops, sl_labels = [], []
        for c, ct in enumerate(cs):
            cat = f"{at}.contours[{c}]"
            where = {"slice_index": i, "z": z, "contour_index": c}
            if not isinstance(ct, dict):
                raise fail(f"{cat} must be an object; got {_type(ct)}", **where)
            lab = ct.get("label", DEFAULT_LABEL)
            if not isinstance(lab, str) or not lab:
                raise fail(f"{cat}.label must be a non-empty string; got {_type(lab)}",
                           **where)
            where["label"] = lab
            pts = ct.get("points")
            arr = _points(pts)
            if arr is None:
                raise fail(f"{cat}.points must be a list of [x, y] number pairs"
                           f"{_first_bad(pts)}", **where)
            sl_loops.append(arr)
            sl_labels.append(lab)
        zs.append(z)
        loops.append(sl_loops)
        labels.append(sl_labels)
    if order is not None:
        missing = sorted({lab for sl in labels for lab in sl} - set(order))
        if missing:
            raise fail(f"contour labels {missing} are not in 'labels' {order}")
    return ContourStack.from_arrays(zs, loops, labels, units=units, label_order=order,
                                    source=source)


def _points(pts: Any) -> np.ndarray | None:
    if not isinstance(pts, list):
        return None
    if not pts:
        return np.zeros((0, 2))
    try:
        arr = np.array(pts)
    except (TypeError, ValueError):  # ragged
        return None
    if arr.dtype.kind not in "iuf" or arr.ndim != 2 or arr.shape[1] != 2:
        return None  # strings, nulls, booleans, ragged or not pairs
    return arr.astype(np.float64)


def _first_bad(pts: Any) -> str:
    if not isinstance(pts, list):
        return f"; got {_type(pts)}"
    for k, row in enumerate(pts):
        if not (isinstance(row, list) and len(row) == 2):
            return f"; points[{k}] is {json.dumps(row)[:40]}"
        for v in row:
            if isinstance(v, bool) or not isinstance(v, (int, float)):
                return f"; points[{k}] is {json.dumps(row)[:40]}"
    return ""


# ---------------------------------------------------------------------------- JSON write
def stack_to_json(stack: ContourStack) -> dict[str, Any]:
    """The JSON document of ``stack`` (plain Python objects)."""
    return {
        "units": stack.units,
        "labels": list(stack.labels),
        "slices": [
            {"z": float(s.z),
             "contours": [{"label": lab, "points": lp.tolist()}
                          for lp, lab in zip(s.loops, s.labels)]}
            for s in stack.slices
        ],
    }


def write_contours(stack: ContourStack, path: str | os.PathLike[str]) -> Path:
    """Write ``stack`` as JSON (design §4.1) through :func:`slicefem._atomic.atomic_path`.

    Floats are written with ``repr``, so reading the file back gives the same numbers.

    Examples
    --------
    >>> import tempfile, pathlib, numpy as np
    >>> from slicefem import ContourStack
    >>> t = np.linspace(0, 2 * np.pi, 16, endpoint=False)
    >>> st = ContourStack.from_arrays([0.1, 0.3], [[np.c_[np.cos(t), np.sin(t)]]] * 2)
    >>> out = write_contours(st, pathlib.Path(tempfile.mkdtemp()) / "c.json")
    >>> back = read_contours(out)
    >>> all(np.array_equal(a, b) for s, r in zip(st.slices, back.slices)
    ...     for a, b in zip(s.loops, r.loops))
    True
    """
    p = Path(path)
    if _suffix(p) != ".json":
        raise InputError(f"{p}: contour stacks are written as .json")
    text = json.dumps(stack_to_json(stack), separators=(",", ":"), allow_nan=False)
    with atomic_path(p) as tmp:
        tmp.write_text(text + "\n", encoding="utf-8")
    return p
