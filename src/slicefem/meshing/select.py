"""Model only what the scene needs: a subset of labels, a z-range, a box, merged labels.

All of it works on the contour stack *before* reconstruction, so the reconstruction
closes what is left with caps (the first and last slices, the box sides) by itself.
"""

from __future__ import annotations

import warnings
from collections.abc import Iterable, Mapping, Sequence

import numpy as np
import shapely

from slicefem._errors import InputError, SlicefemWarning

__all__ = ["clip_to_box", "make_voids", "merge_labels", "parse_box", "parse_merge", "parse_z_range",
           "select"]


def select(stack, *, labels: Iterable[str] | None = None, merge: Mapping[str, str] | None = None,
           voids: Iterable[str] | None = None, z_range: tuple[float, float] | None = None,
           box: Sequence[float] | None = None, gap: float | None = None):
    """The part of a contour stack a scene needs.

    Parameters
    ----------
    stack : ContourStack
    labels : iterable of str, optional
        Keep only these labels (after ``merge``). Dropping a nested label fills its place
        with the label around it (its contours are gone); to keep it empty use ``voids``.
    voids : iterable of str, optional
        Labels whose regions become empty cavities (e.g. ``["pulp"]``: a hollow pulp
        chamber): each of their contours becomes a hole of the material around it.
    merge : dict of str to str, optional
        Rename labels; several labels renamed to one are merged (e.g.
        ``{"enamel": "crown", "dentin": "crown"}``).
    z_range : (float, float), optional
        Keep the slices with ``zmin <= z <= zmax``. Labels with no contour left there are
        dropped from the label map (a :class:`~slicefem.SlicefemWarning` names them).
    box : (xmin, ymin, zmin, xmax, ymax, zmax), optional
        Keep what lies in the box: slices within its z extent, contours clipped to its
        xy rectangle (see :func:`clip_to_box`).
    gap : float, optional
        See :func:`clip_to_box`.

    Returns
    -------
    ContourStack

    Raises
    ------
    InputError
        For an unknown label, an empty selection (no slice or no contour in the z range
        or box) or a malformed box.

    Examples
    --------
    >>> import numpy as np
    >>> from slicefem.contours import ContourStack
    >>> sq = np.array([[0, 0], [2, 0], [2, 2], [0, 2]], float)
    >>> s = ContourStack.from_arrays([0, 1, 2], [[sq], [sq], [sq]])
    >>> select(s, box=(1, 0, 0.5, 3, 3, 3)).areas().ravel().tolist()
    [2.0, 2.0]
    """
    try:
        if merge:
            stack = merge_labels(stack, merge)
        if voids:
            stack = make_voids(stack, voids)
        if labels is not None:
            stack = stack.with_labels(list(labels))
        if z_range is not None:
            lo, hi = (float(v) for v in z_range)
            if not lo <= hi:
                raise InputError(f"z range must have zmin <= zmax; got {lo}, {hi}")
            stack = _without_empty_labels(stack.cropped(lo, hi), f"z range [{lo:g}, {hi:g}]")
        if box is not None:
            stack = clip_to_box(stack, box, gap=gap)
    except InputError:
        raise
    except ValueError as err:
        raise InputError(f"selection: {err}") from err
    return stack


def _without_empty_labels(stack, where: str):
    """``stack`` with the labels that have no contour dropped from its label map (a
    warning names them)."""
    present = {lab for s in stack.slices for lab in s.labels}
    empty = [lab for lab in stack.labels if lab not in present]
    if not empty:
        return stack
    warnings.warn(f"selection: labels {empty} have no contour in the {where}; dropped from "
                  f"the label map (left: {[lab for lab in stack.labels if lab in present]})",
                  SlicefemWarning, stacklevel=3)
    return stack.with_labels([lab for lab in stack.labels if lab in present])


def _numbers(text: str, n: int, what: str) -> tuple[float, ...]:
    """``n`` comma-separated floats, or an InputError saying ``what`` they must be."""
    try:
        vals = tuple(float(v) for v in str(text).split(","))
    except ValueError:
        vals = ()
    if len(vals) != n:
        raise InputError(f"{what}; got {text!r}")
    return vals


def parse_box(text: str) -> tuple[float, ...]:
    """``"xmin,ymin,zmin,xmax,ymax,zmax"`` → a tuple of 6 floats.

    Raises
    ------
    InputError
    """
    return _numbers(text, 6, "box must be 6 numbers xmin,ymin,zmin,xmax,ymax,zmax")


def parse_z_range(text: str) -> tuple[float, float]:
    """``"zmin,zmax"`` → a tuple of 2 floats with ``zmin <= zmax``.

    Raises
    ------
    InputError
    """
    what = "z-range must be 2 numbers zmin,zmax with zmin <= zmax"
    lo, hi = _numbers(text, 2, what)
    if not lo <= hi:
        raise InputError(f"{what}; got {text!r}")
    return lo, hi


def parse_merge(text: str) -> dict[str, str]:
    """``"enamel=crown,dentin=crown"`` → ``{"enamel": "crown", "dentin": "crown"}``.

    Raises
    ------
    InputError
    """
    out = {}
    for item in str(text).split(","):
        old, eq, new = item.partition("=")
        if not eq or not old.strip() or not new.strip():
            raise InputError(f"merge must be OLD=NEW pairs separated by commas; got {item!r}")
        out[old.strip()] = new.strip()
    return out


def clip_to_box(stack, box: Sequence[float], *, gap: float | None = None):
    """Contours clipped to an axis-aligned box (shapely), slices outside it dropped.

    A contour model cannot have two contours touch, so where a box side cuts nested
    contours (say a pulp inside dentin), each nesting level is clipped to the box shrunk
    by ``depth × gap``: the inner material stops ``gap`` short of the box side, and the
    outer one closes the side. The change is reported nowhere else: keep ``gap`` small.

    Parameters
    ----------
    stack : ContourStack
    box : (xmin, ymin, zmin, xmax, ymax, zmax)
    gap : float, optional
        Default ``1e-3 ×`` the box's smaller xy side.

    Returns
    -------
    ContourStack
    """
    from slicefem.contours import ContourStack

    b = [float(v) for v in box]
    if len(b) != 6 or not (b[0] < b[3] and b[1] < b[4] and b[2] <= b[5]):
        raise InputError(f"box must be (xmin, ymin, zmin, xmax, ymax, zmax) with min < max; got {box}")
    gap = 1e-3 * min(b[3] - b[0], b[4] - b[1]) if gap is None else float(gap)
    z, loops, labels = [], [], []
    for s in stack.slices:
        if not b[2] <= s.z <= b[5]:
            continue
        out_l, out_lab = [], []
        for c, lp in enumerate(s.loops):
            d = float(s.depth[c]) * gap
            rect = shapely.box(b[0] + d, b[1] + d, b[3] - d, b[4] - d)
            piece = shapely.intersection(shapely.Polygon(lp), rect)
            for g in getattr(piece, "geoms", [piece]):
                if isinstance(g, shapely.Polygon) and not g.is_empty and g.area > 0:
                    xy = np.asarray(g.exterior.coords)[:-1]
                    out_l.append(xy)
                    out_lab.append(s.labels[c])
        if out_l:
            z.append(s.z)
            loops.append(out_l)
            labels.append(out_lab)
    if not z:
        raise InputError(f"no contour lies in the box {tuple(b)}")
    return ContourStack.from_arrays(z, loops, labels, units=stack.units,
                                    label_order=[lab for lab in stack.labels
                                                 if any(lab in ls for ls in labels)],
                                    source=stack.source)


def merge_labels(stack, mapping: Mapping[str, str]):
    """Rename labels; labels renamed to one name become one material.

    A contour that separated two materials now merged (a pulp inside the dentin, both
    renamed ``"tooth"``) is dropped, so the merged material is solid (a plain relabelling
    would make the inner contour a hole).

    Raises
    ------
    InputError
        If a merged slice does not have the summed areas (nesting this model cannot
        express after the merge).
    """
    from slicefem.contours import ContourStack

    mapping = {str(k): str(v) for k, v in mapping.items()}
    unknown = sorted(set(mapping) - set(stack.labels))
    if unknown:
        raise InputError(f"merge: unknown labels {unknown}; the stack has {list(stack.labels)}")
    new_of = [mapping.get(lab, lab) for lab in stack.labels]  # by old region id - 1
    order: dict[str, None] = {}
    for lab in new_of:
        order.setdefault(lab, None)
    z, loops, labels = [], [], []
    for s in stack.slices:
        keep = []
        for c in range(s.n_loops):
            f, of = int(s.fill[c]), s.outer_fill(c)
            if f > 0 and of > 0 and new_of[f - 1] == new_of[of - 1]:
                continue  # separates two materials that are now one
            keep.append(c)
        z.append(s.z)
        loops.append([s.loops[c] for c in keep])
        labels.append([mapping.get(s.labels[c], s.labels[c]) for c in keep])
    out = ContourStack.from_arrays(z, loops, labels, units=stack.units, label_order=tuple(order),
                                   source=stack.source)
    a_old, a_new = stack.areas(), out.areas()
    for j, lab in enumerate(out.labels):
        cols = [i for i, n in enumerate(new_of) if n == lab]
        want = a_old[:, cols].sum(axis=1)
        if not np.allclose(a_new[:, j], want, rtol=1e-9, atol=1e-12 * max(want.max(), 1.0)):
            k = int(np.argmax(np.abs(a_new[:, j] - want)))
            raise InputError(f"merge: label {lab!r} at z={stack.z[k]:g} has area {a_new[k, j]:.6g}, "
                             f"expected {want[k]:.6g}; these labels cannot be merged in this model")
    return out


def make_voids(stack, voids: Iterable[str]):
    """Turn the regions of ``voids`` into cavities: each of their contours is relabelled
    to the material just outside it (so it bounds a hole of that material), or dropped
    where it lies in the void already."""
    from slicefem.contours import ContourStack

    voids = {str(v) for v in voids}
    unknown = sorted(voids - set(stack.labels))
    if unknown:
        raise InputError(f"voids: unknown labels {unknown}; the stack has {list(stack.labels)}")
    z, loops, labels = [], [], []
    for s in stack.slices:
        lp, lab = [], []
        for c in range(s.n_loops):
            if s.labels[c] in voids:
                outer = s.outer_fill(c)
                if outer == 0 or stack.labels[outer - 1] in voids:
                    continue
                lp.append(s.loops[c])
                lab.append(stack.labels[outer - 1])
            else:
                lp.append(s.loops[c])
                lab.append(s.labels[c])
        if lp:
            z.append(s.z)
            loops.append(lp)
            labels.append(lab)
    keep = [lab for lab in stack.labels if lab not in voids]
    return ContourStack.from_arrays(z, loops, labels, units=stack.units, label_order=keep,
                                    source=stack.source)
