"""Label volumes in and out, and label volume → contour stack by marching squares.

Formats (by extension): NIfTI ``.nii``/``.nii.gz`` (nibabel), NRRD ``.nrrd``/``.nhdr``
(pynrrd), MetaImage ``.mha``/``.mhd`` and VTK XML image data ``.vti`` (small readers and
writers here, no VTK needed), and NumPy ``.npy`` whose spacing and origin come from the
arguments or from a sidecar ``<name>.json`` (``{"spacing": [..], "origin": [..],
"labels": {"name": value}}``).

Axis-aligned orientations (any permutation and flip of the axes) are brought to the
package's convention, ``values[i, j, k]`` at ``origin + spacing * (i, j, k)`` with
positive spacing; oblique images are refused.

Contours (:func:`contours_from_labels`). Layers ``[(name_1, values_1), ..., (name_n,
values_n)]`` are given outer → inner. Per slice, from the innermost layer out, the mask of
layer ``i`` is its own voxels plus the voxels of its holes that lie within the outline of
a deeper layer (void inside a deeper layer is that layer's hole contour, which voids every
label around it). A hole of layer ``i`` holding void or an outer layer stays a hole: a
same-label contour, void by the even-odd rule. So the enamel contour encloses the dentin
and pulp it covers, a canal left out of the labels is one dentin hole contour, and a root
without enamel gets only a dentin contour.

Each mask is traced by marching squares (scikit-image; foreground 4-connected,
background 8-connected: one consistent saddle rule, so no contour touches itself). Where
a deeper mask shares a pixel edge with an outer one (a deeper layer against a hole or a
gap of an outer layer, e.g. enamel thinner than a voxel), the deeper mask is traced at a
level a little above 1/2 (0.55, 0.575, ... < 0.6) so the two contours stay apart instead of
sharing a vertex. A final check classifies every voxel whose 3×3 neighbourhood is one
layer with the contours and raises if they disagree.
"""

from __future__ import annotations

import base64
import json
import os
import re
import struct
import zlib
from collections.abc import Mapping
from pathlib import Path
from typing import Any
from xml.etree import ElementTree

import numpy as np
from numpy.typing import ArrayLike, NDArray

from slicefem._atomic import atomic_path
from slicefem._errors import ContourError, InputError
from slicefem.contours import ContourStack
from slicefem.volume import ImageVolume

__all__ = ["contours_from_labels", "read_label_volume", "write_label_volume", "write_volume"]

SUFFIXES = (".nii", ".nii.gz", ".nrrd", ".nhdr", ".mha", ".mhd", ".vti", ".npy")


def _suffix(path: Path) -> str:
    name = path.name.lower()
    if name.endswith(".nii.gz"):
        return ".nii.gz"
    return path.suffix.lower()


# ============================================================================ orientation
def _axis_aligned(direction: NDArray, values: NDArray, origin: NDArray, src: str,
                  spacing: NDArray | None = None):
    """Bring an image whose index→world map is ``origin + direction @ (i, j, k)`` to
    positive-spacing, axis-ordered form. ``direction`` columns carry the spacing unless
    ``spacing`` is given separately."""
    d = np.asarray(direction, dtype=np.float64).reshape(3, 3)
    if spacing is not None:
        d = d * np.asarray(spacing, dtype=np.float64)[None, :]
    sp = np.linalg.norm(d, axis=0)
    if np.any(sp <= 0) or not np.all(np.isfinite(d)):
        raise InputError(f"{src}: degenerate voxel axes {d.tolist()}")
    unit = d / sp
    world_axis = np.argmax(np.abs(unit), axis=0)  # world axis of each index axis
    if sorted(world_axis.tolist()) != [0, 1, 2] or np.max(
            np.abs(np.abs(unit[world_axis, [0, 1, 2]]) - 1.0)) > 1e-6:
        raise InputError(f"{src}: oblique image orientation {unit.round(6).tolist()} is not "
                         "supported (resample to axis-aligned first)")
    org = np.asarray(origin, dtype=np.float64).copy()
    v = values
    signs = np.sign(unit[world_axis, [0, 1, 2]])
    for ax in range(3):
        if signs[ax] < 0:  # flip: the last index becomes the first
            org = org + d[:, ax] * (v.shape[ax] - 1)
            v = np.flip(v, axis=ax)
    perm = np.argsort(world_axis)  # new axis w takes the index axis with world axis w
    v = np.transpose(v, perm)
    return np.ascontiguousarray(v), sp[perm], org


# ============================================================================ readers
def read_label_volume(path: str | os.PathLike[str], *, spacing: ArrayLike | None = None,
                      origin: ArrayLike | None = None) -> ImageVolume:
    """Read a label volume (integer voxel values) by extension.

    Parameters
    ----------
    path : path-like
        ``.nii``, ``.nii.gz``, ``.nrrd``, ``.nhdr``, ``.mha``, ``.mhd``, ``.vti`` or ``.npy``.
    spacing, origin : (3,) float, optional
        Override the file's (needed for a ``.npy`` without sidecar, else spacing 1).

    Returns
    -------
    ImageVolume
        Integer ``values`` (non-integer data is refused), ``name="label"``,
        ``meta["source"]`` and, where the file names them, ``meta["labels"]``
        (``{name: value}``).
    """
    p = Path(path)
    src = str(p)
    if not p.exists():
        raise FileNotFoundError(f"{p}: no such file")
    suf = _suffix(p)
    meta: dict[str, Any] = {"source": src}
    labels = None
    if suf in (".nii", ".nii.gz"):
        values, sp, org, labels = _read_nifti(p)
    elif suf in (".nrrd", ".nhdr"):
        values, sp, org, labels = _read_nrrd(p)
    elif suf in (".mha", ".mhd"):
        values, sp, org, labels = _read_metaimage(p)
    elif suf == ".vti":
        values, sp, org, labels = _read_vti(p)
    elif suf == ".npy":
        values, sp, org, extra = _read_npy(p)
        meta.update(extra)
    else:
        raise InputError(f"{src}: unknown label volume suffix {suf!r}; use one of "
                         f"{', '.join(SUFFIXES)}")
    if labels:
        meta["labels"] = labels
    values = np.asarray(values)
    if values.ndim == 4 and values.shape[3] == 1:
        values = values[..., 0]
    if values.ndim == 2:
        values = values[:, :, None]
    if values.ndim != 3:
        raise InputError(f"{src}: a label volume must be 3D; got shape {values.shape}")
    if values.dtype.kind == "f":
        if not np.all(np.isfinite(values)) or np.any(values != np.round(values)):
            raise InputError(f"{src}: label volumes hold integers; got non-integer values "
                             f"of type {values.dtype}")
        values = values.astype(np.int64)
    elif values.dtype.kind not in "iub":
        raise InputError(f"{src}: label volumes hold integers; got {values.dtype}")
    if spacing is not None:
        sp = np.broadcast_to(np.asarray(spacing, dtype=np.float64), (3,))
    if origin is not None:
        org = np.broadcast_to(np.asarray(origin, dtype=np.float64), (3,))
    try:
        return ImageVolume(values, spacing=sp, origin=org, name="label", meta=meta)
    except ValueError as err:
        raise InputError(f"{src}: {err}") from None


def _read_nifti(p: Path):
    import nibabel as nib

    try:
        img = nib.load(str(p))
        data = np.asanyarray(img.dataobj)
    except Exception as err:  # nibabel raises many kinds
        raise InputError(f"{p}: not a readable NIfTI file ({err})") from None
    aff = np.asarray(img.affine, dtype=np.float64)
    descrip = img.header.get("descrip") if hasattr(img.header, "get") else None
    labels = _parse_labels(bytes(np.asarray(descrip).item()).decode("latin-1", "replace")
                           if descrip is not None else "")
    return (*_axis_aligned(aff[:3, :3], data, aff[:3, 3], str(p)), labels)


def _read_nrrd(p: Path):
    import nrrd

    try:
        data, hdr = nrrd.read(str(p))
    except Exception as err:  # pynrrd raises NRRDError and friends
        raise InputError(f"{p}: not a readable NRRD file ({err})") from None
    if data.ndim != 3:
        raise InputError(f"{p}: a label volume must be 3D; got shape {data.shape}")
    dirs = hdr.get("space directions")
    if dirs is not None:
        d = np.array([np.asarray(r, dtype=np.float64) for r in dirs if r is not None
                      and not (isinstance(r, float) and np.isnan(r))])
        d = d[~np.isnan(d).any(axis=1)]
        direction = d.T  # rows of 'space directions' are the index axes
    else:
        direction = np.diag(np.asarray(hdr.get("spacings", [1.0, 1.0, 1.0]), dtype=float))
    org = np.asarray(hdr.get("space origin", [0.0, 0.0, 0.0]), dtype=np.float64)
    labels = _parse_labels(str(hdr.get("slicefem_labels", "")))
    return (*_axis_aligned(direction, data, org, str(p)), labels)


def _parse_labels(text: str) -> dict[str, int] | None:
    """``{"name": value}`` from a JSON string stored in a header, or ``None``."""
    text = text.strip().rstrip("\x00")
    if not text.startswith("{"):
        return None
    try:
        doc = json.loads(text)
    except ValueError:
        return None
    if isinstance(doc, dict) and all(isinstance(v, int) for v in doc.values()):
        return {str(k): int(v) for k, v in doc.items()}
    return None


_MET_TYPES = {
    "MET_CHAR": "i1", "MET_UCHAR": "u1", "MET_SHORT": "i2", "MET_USHORT": "u2",
    "MET_INT": "i4", "MET_UINT": "u4", "MET_LONG": "i4", "MET_ULONG": "u4",
    "MET_LONG_LONG": "i8", "MET_ULONG_LONG": "u8", "MET_FLOAT": "f4", "MET_DOUBLE": "f8",
}


def _read_metaimage(p: Path):
    raw = p.read_bytes()
    hdr: dict[str, str] = {}
    pos = 0
    while pos < len(raw):
        end = raw.find(b"\n", pos)
        end = len(raw) if end < 0 else end
        line = raw[pos:end].decode("latin-1").strip()
        pos = end + 1
        if not line:
            continue
        key, sep, val = line.partition("=")
        if not sep:
            raise InputError(f"{p}: malformed MetaImage header line {line[:60]!r}")
        hdr[key.strip()] = val.strip()
        if key.strip() == "ElementDataFile":
            break
    try:
        ndims = int(hdr.get("NDims", "3"))
        shape = [int(v) for v in hdr["DimSize"].split()]
        dtype = np.dtype(_MET_TYPES[hdr["ElementType"]])
        datafile = hdr["ElementDataFile"]
    except (KeyError, ValueError) as err:
        raise InputError(f"{p}: incomplete MetaImage header (missing or bad {err})") from None
    if ndims != 3 or len(shape) != 3:
        raise InputError(f"{p}: a label volume must be 3D; got NDims {ndims}")
    msb = hdr.get("BinaryDataByteOrderMSB", hdr.get("ElementByteOrderMSB", "False"))
    dtype = dtype.newbyteorder(">" if msb.lower() == "true" else "<")
    if datafile == "LOCAL":
        blob = raw[pos:]
    else:
        blob = (p.parent / datafile).read_bytes()
    if hdr.get("CompressedData", "False").lower() == "true":
        blob = zlib.decompress(blob)
    n = int(np.prod(shape))
    if len(blob) < n * dtype.itemsize:
        raise InputError(f"{p}: MetaImage data is short: {len(blob)} bytes for {n} voxels "
                         f"of {dtype.itemsize} bytes")
    data = np.frombuffer(blob[: n * dtype.itemsize], dtype=dtype).reshape(shape[::-1])
    data = data.transpose(2, 1, 0).astype(dtype.newbyteorder("="))  # x fastest on disk
    sp = np.asarray(hdr.get("ElementSpacing", "1 1 1").split(), dtype=np.float64)
    org_key = next((k for k in ("Offset", "Origin", "Position") if k in hdr), None)
    org = np.asarray(hdr[org_key].split(), dtype=np.float64) if org_key else np.zeros(3)
    tm = hdr.get("TransformMatrix", hdr.get("Rotation", hdr.get("Orientation")))
    direction = (np.asarray(tm.split(), dtype=np.float64).reshape(3, 3).T if tm
                 else np.eye(3))  # MetaImage stores the direction row by row, axes in rows
    labels = _parse_labels(hdr.get("Comment", "").removeprefix("slicefem_labels "))
    return (*_axis_aligned(direction, data, org, str(p), spacing=sp), labels)


_VTK_TYPES = {
    "Int8": "i1", "UInt8": "u1", "Int16": "i2", "UInt16": "u2", "Int32": "i4",
    "UInt32": "u4", "Int64": "i8", "UInt64": "u8", "Float32": "f4", "Float64": "f8",
}


def _read_vti(p: Path):
    raw = p.read_bytes()
    src = str(p)
    app_at = raw.find(b"<AppendedData")
    appended = b""
    if app_at >= 0:  # raw appended data is not XML: cut it out before parsing
        start = raw.index(b"_", raw.index(b">", app_at)) + 1
        stop = raw.rfind(b"</AppendedData>")
        appended = raw[start:stop]
        raw = raw[:app_at] + b"<AppendedData/>" + raw[stop + len(b"</AppendedData>"):]
    try:
        root = ElementTree.fromstring(raw)
    except ElementTree.ParseError as err:
        raise InputError(f"{src}: malformed VTI XML ({err})") from None
    if root.get("type") != "ImageData":
        raise InputError(f"{src}: not a VTK ImageData file (type {root.get('type')!r})")
    header_t = np.dtype("u8" if root.get("header_type") == "UInt64" else "u4")
    big = root.get("byte_order") == "BigEndian"
    header_t = header_t.newbyteorder(">" if big else "<")
    compressed = root.get("compressor") is not None
    img = root.find("ImageData")
    ext = [int(v) for v in img.get("WholeExtent").split()]
    shape = (ext[1] - ext[0] + 1, ext[3] - ext[2] + 1, ext[5] - ext[4] + 1)
    org = np.asarray(img.get("Origin", "0 0 0").split(), dtype=np.float64)
    sp = np.asarray(img.get("Spacing", "1 1 1").split(), dtype=np.float64)
    direction = np.asarray(img.get("Direction", "1 0 0 0 1 0 0 0 1").split(),
                           dtype=np.float64).reshape(3, 3)  # row-major, columns = axes
    org = org + (direction * sp[None, :]) @ np.array(ext[0::2], dtype=np.float64)
    arrays = img.findall("./Piece/PointData/DataArray") or img.findall(
        "./Piece/CellData/DataArray")
    if not arrays:
        raise InputError(f"{src}: no point data array in the VTI file")
    pd = img.find("./Piece/PointData")
    want = pd.get("Scalars") if pd is not None else None
    da = next((a for a in arrays if a.get("Name") == want), arrays[0])
    if int(da.get("NumberOfComponents", "1")) != 1:
        raise InputError(f"{src}: array {da.get('Name')!r} has several components")
    dtype = np.dtype(_VTK_TYPES[da.get("type")]).newbyteorder(">" if big else "<")
    fmt = da.get("format", "ascii")
    n = int(np.prod(shape))
    if fmt == "ascii":
        data = np.asarray((da.text or "").split(), dtype=dtype)
    elif fmt == "binary":
        data = _vtk_decode(base64.b64decode("".join((da.text or "").split())), header_t,
                           dtype, compressed, base64_blocks=True, text=(da.text or ""))
    elif fmt == "appended":
        off = int(da.get("offset", "0"))
        enc = root.find("AppendedData")
        if enc is not None and enc.get("encoding") == "base64":
            raise InputError(f"{src}: base64 appended VTI data is not supported")
        data = _vtk_decode(appended[off:], header_t, dtype, compressed)
    else:
        raise InputError(f"{src}: unknown DataArray format {fmt!r}")
    if data.size < n:
        raise InputError(f"{src}: {data.size} values for {n} points")
    data = data[:n].reshape(shape[::-1]).transpose(2, 1, 0)
    m = re.search(rb'<!-- slicefem_labels="([^"]*)" -->', raw)
    labels = _parse_labels(m.group(1).decode("ascii").replace("&quot;", '"').replace(
        "&lt;", "<").replace("&amp;", "&") if m else "")
    return (*_axis_aligned(direction, data.astype(dtype.newbyteorder("=")), org, src,
                           spacing=sp), labels)


def _vtk_decode(buf: bytes, header_t: np.dtype, dtype: np.dtype, compressed: bool,
                base64_blocks: bool = False, text: str = "") -> NDArray:
    h = header_t.itemsize
    if not compressed:
        nbytes = int(np.frombuffer(buf[:h], dtype=header_t)[0])
        return np.frombuffer(buf[h:h + nbytes], dtype=dtype)
    if base64_blocks:  # inline binary: header and data are two separate base64 streams
        txt = "".join(text.split())
        nb = int(np.frombuffer(base64.b64decode(txt[:_b64len(3 * h)]), dtype=header_t)[0])
        head_len = _b64len((3 + nb) * h)
        head = np.frombuffer(base64.b64decode(txt[:head_len]), dtype=header_t)
        body = base64.b64decode(txt[head_len:])
    else:
        nb = int(np.frombuffer(buf[:h], dtype=header_t)[0])
        head = np.frombuffer(buf[: (3 + nb) * h], dtype=header_t)
        body = buf[(3 + nb) * h:]
    sizes = head[3:3 + int(head[0])].astype(int)
    out, pos = [], 0
    for s in sizes:
        out.append(zlib.decompress(body[pos:pos + s]))
        pos += s
    return np.frombuffer(b"".join(out), dtype=dtype)


def _b64len(nbytes: int) -> int:
    return 4 * ((nbytes + 2) // 3)


def _read_npy(p: Path):
    try:
        data = np.load(str(p), allow_pickle=False)
    except (ValueError, OSError) as err:
        raise InputError(f"{p}: not a readable .npy file ({err})") from None
    side = p.with_suffix(".json")
    sp, org, extra = np.ones(3), np.zeros(3), {}
    if side.exists():
        try:
            doc = json.loads(side.read_text(encoding="utf-8"))
            sp = np.asarray(doc.get("spacing", [1, 1, 1]), dtype=np.float64).reshape(3)
            org = np.asarray(doc.get("origin", [0, 0, 0]), dtype=np.float64).reshape(3)
        except (ValueError, TypeError, AttributeError) as err:
            raise InputError(f"{side}: bad sidecar for {p.name} ({err}); expected "
                             '{"spacing": [sx, sy, sz], "origin": [ox, oy, oz]}') from None
        if isinstance(doc.get("labels"), dict):
            extra["labels"] = dict(doc["labels"])
    return data, sp, org, extra


# ============================================================================ writers
def write_label_volume(vol: ImageVolume, path: str | os.PathLike[str],
                       labels: Mapping[str, int] | None = None) -> Path:
    """Write a label volume by extension, atomically.

    ``labels`` (name → value; default ``vol.meta["labels"]`` when it is a mapping, or names
    in region-id order) is stored where the format allows (NRRD key, MetaImage comment,
    VTI comment, NIfTI description, ``.npy`` sidecar).

    Examples
    --------
    >>> import tempfile, pathlib, numpy as np
    >>> from slicefem.volume import ImageVolume
    >>> vol = ImageVolume(np.arange(24, dtype=np.uint8).reshape(2, 3, 4), spacing=(1, 2, 3))
    >>> out = write_label_volume(vol, pathlib.Path(tempfile.mkdtemp()) / "v.mha")
    >>> back = read_label_volume(out)
    >>> bool(np.array_equal(back.values, vol.values)), back.spacing.tolist()
    (True, [1.0, 2.0, 3.0])
    """
    return write_volume(vol, path, labels=labels, integer=True)


def write_volume(vol: ImageVolume, path: str | os.PathLike[str], *,
                 labels: Mapping[str, int] | None = None, integer: bool = False) -> Path:
    """Write any scalar volume (e.g. CT intensities) by extension, atomically.

    As :func:`write_label_volume`, which is this with ``integer=True``.
    """
    p = Path(path)
    suf = _suffix(p)
    lab = labels if labels is not None else _labels_map(vol.meta.get("labels"))
    values = np.asarray(vol.values)
    if integer and values.dtype.kind not in "iub":
        raise InputError(f"{p}: label volumes hold integers; got {values.dtype}")
    if values.dtype.kind not in "iubf":
        raise InputError(f"{p}: cannot write values of type {values.dtype}")
    if values.dtype.kind == "b":
        values = values.astype(np.uint8)
    if suf not in SUFFIXES:
        raise InputError(f"{p}: unknown label volume suffix {suf!r}; use one of "
                         f"{', '.join(SUFFIXES)}")
    with atomic_path(p) as tmp:
        if suf in (".nii", ".nii.gz"):
            import nibabel as nib

            aff = np.diag([*vol.spacing, 1.0])
            aff[:3, 3] = vol.origin
            img = nib.Nifti1Image(values, aff)
            img.header.set_xyzt_units("mm")
            if lab:
                img.header["descrip"] = json.dumps(lab)[:79].encode()
            nib.save(img, str(tmp))
        elif suf in (".nrrd", ".nhdr"):
            import nrrd

            hdr = {"space": "left-posterior-superior", "space directions": np.diag(vol.spacing),
                   "space origin": vol.origin, "encoding": "gzip"}
            if lab:
                hdr["slicefem_labels"] = json.dumps(lab)
            if suf == ".nhdr":
                raise InputError(f"{p}: write .nrrd (detached .nhdr is read only)")
            nrrd.write(str(tmp), values, hdr)
        elif suf in (".mha", ".mhd"):
            _write_metaimage(tmp, values, vol, lab, detached=suf == ".mhd", final=p)
        elif suf == ".vti":
            _write_vti(tmp, values, vol, lab)
        else:
            np.save(str(tmp), values)
    if suf == ".npy":
        with atomic_path(p.with_suffix(".json")) as tmp:
            doc = {"spacing": vol.spacing.tolist(), "origin": vol.origin.tolist()}
            if lab:
                doc["labels"] = lab
            tmp.write_text(json.dumps(doc) + "\n", encoding="utf-8")
    return p


def _labels_map(meta_labels: Any) -> dict[str, int] | None:
    if isinstance(meta_labels, Mapping):
        return {str(k): v for k, v in meta_labels.items()}
    if isinstance(meta_labels, (list, tuple)):
        return {str(n): i + 1 for i, n in enumerate(meta_labels)}
    return None


_NP_TO_MET = {np.dtype(v).str[1:]: k for k, v in _MET_TYPES.items() if k not in
              ("MET_LONG", "MET_ULONG")}


def _write_metaimage(tmp: Path, values: NDArray, vol: ImageVolume, lab, *, detached: bool,
                     final: Path) -> None:
    v = np.ascontiguousarray(values.transpose(2, 1, 0))
    v = v.astype(v.dtype.newbyteorder("<"))
    met = _NP_TO_MET[np.dtype(v.dtype).str[1:]]
    data_name = final.with_suffix(".raw").name if detached else "LOCAL"
    lines = [
        "ObjectType = Image", "NDims = 3", "BinaryData = True",
        "BinaryDataByteOrderMSB = False", "CompressedData = True",
        "TransformMatrix = 1 0 0 0 1 0 0 0 1",
        "Offset = " + " ".join(repr(float(x)) for x in vol.origin),
        "ElementSpacing = " + " ".join(repr(float(x)) for x in vol.spacing),
        "DimSize = " + " ".join(str(s) for s in values.shape),
        f"ElementType = {met}",
    ]
    if lab:
        lines.insert(1, "Comment = slicefem_labels " + json.dumps(lab))
    blob = zlib.compress(v.tobytes(), 6)
    lines.append(f"CompressedDataSize = {len(blob)}")
    lines.append(f"ElementDataFile = {data_name}")
    head = ("\n".join(lines) + "\n").encode("latin-1")
    if detached:
        with atomic_path(final.with_suffix(".raw")) as rtmp:
            rtmp.write_bytes(blob)
        tmp.write_bytes(head)
    else:
        tmp.write_bytes(head + blob)


def _write_vti(tmp: Path, values: NDArray, vol: ImageVolume, lab) -> None:
    v = np.ascontiguousarray(values.transpose(2, 1, 0)).astype(values.dtype.newbyteorder("<"))
    vtk_t = {np.dtype(t).str[1:]: k for k, t in _VTK_TYPES.items()}[v.dtype.str[1:]]
    data = v.tobytes()
    payload = base64.b64encode(struct.pack("<Q", len(data)) + data).decode("ascii")
    nx, ny, nz = values.shape
    field = ""
    if lab:
        enc = json.dumps(lab).replace("&", "&amp;").replace('"', "&quot;").replace("<", "&lt;")
        field = f'    <!-- slicefem_labels="{enc}" -->\n'
    text = (
        '<?xml version="1.0"?>\n'
        '<VTKFile type="ImageData" version="1.0" byte_order="LittleEndian" '
        'header_type="UInt64">\n'
        f'  <ImageData WholeExtent="0 {nx - 1} 0 {ny - 1} 0 {nz - 1}" '
        f'Origin="{" ".join(repr(float(x)) for x in vol.origin)}" '
        f'Spacing="{" ".join(repr(float(x)) for x in vol.spacing)}" '
        'Direction="1 0 0 0 1 0 0 0 1">\n'
        f"{field}"
        f'    <Piece Extent="0 {nx - 1} 0 {ny - 1} 0 {nz - 1}">\n'
        '      <PointData Scalars="label">\n'
        f'        <DataArray type="{vtk_t}" Name="label" format="binary">{payload}'
        "</DataArray>\n"
        "      </PointData>\n      <CellData/>\n    </Piece>\n  </ImageData>\n</VTKFile>\n"
    )
    tmp.write_text(text, encoding="ascii")


# ============================================================================ contours
def _layers(vol: ImageVolume, labels: Any) -> list[tuple[str, list[int]]]:
    """Resolve a label spec to ``[(name, values)]`` outer → inner."""
    present = [int(v) for v in np.unique(vol.values) if v != 0]
    if labels is None:
        names = vol.meta.get("labels")
        if isinstance(names, Mapping):
            items = [(str(k), [int(v)] if np.isscalar(v) else [int(x) for x in v])
                     for k, v in names.items()]
        elif isinstance(names, (list, tuple)):
            items = [(str(n), [i + 1]) for i, n in enumerate(names)]
        else:
            items = [(f"label_{v}", [v]) for v in present]
        return [(n, vs) for n, vs in items if set(vs) & set(present)] or items
    if isinstance(labels, str):
        from slicefem.io.contours import parse_label_spec

        labels = parse_label_spec(labels)
    if isinstance(labels, Mapping):
        out = []
        for k, v in labels.items():
            vs = [int(v)] if np.isscalar(v) else [int(x) for x in v]
            out.append((str(k), vs))
        return out
    # a list of names: look them up in meta["labels"]
    known = {n: vs for n, vs in _layers(vol, None)}
    missing = [str(n) for n in labels if str(n) not in known]
    if missing:
        raise InputError(f"{vol.meta.get('source', 'volume')}: labels {missing} are not named "
                         f"in the volume (it names {list(known)}); give name=value pairs")
    return [(str(n), known[str(n)]) for n in labels]


_PLANE_AXES = {0: (1, 2), 1: (2, 0), 2: (0, 1)}  # in-plane (u, v) axes, right-handed


def contours_from_labels(vol: ImageVolume, *, labels: Any = None, axis: int = 2,
                         simplify: float = 0.0) -> ContourStack:
    """Contours per slice of a label volume by marching squares.

    Parameters
    ----------
    vol : ImageVolume
        Integer labels; 0 (and any value not in ``labels``) is void.
    labels : mapping, str or sequence, optional
        Layers outer → inner: ``{"enamel": 3, "dentin": 2, "pulp": 1}`` (a value or a
        list of values per name) or ``"enamel=3,dentin=2,pulp=1"``; a list of names looks
        the values up in ``vol.meta["labels"]``. Default: ``vol.meta["labels"]`` in its
        order, else every non-zero value in increasing order.
    axis : {0, 1, 2}, default: 2
        Slice axis. The stack's ``z`` is the coordinate along it and the contour points
        are ``(u, v)`` = ``(y, z)``, ``(z, x)`` or ``(x, y)`` for axis 0, 1, 2 (cyclic).
    simplify : float, default: 0.0
        If positive, Douglas–Peucker tolerance (world units) applied to each contour.

    Returns
    -------
    ContourStack
        Labels in layer order; slices without any layer voxel are left out.

    Raises
    ------
    ContourError
        If no voxel has any of the labels, or the labels do not nest in the given order
        (a voxel of a layer lies where the contours say another layer is).
    """
    from skimage.measure import find_contours

    if axis not in (0, 1, 2):
        raise InputError(f"axis must be 0, 1 or 2; got {axis}")
    src = str(vol.meta.get("source", "label volume"))
    layers = _layers(vol, labels)
    if not layers:
        raise ContourError("the volume has no non-zero label", file=src)
    values = np.asarray(vol.values)
    depth_of = {}
    for i, (_, vs) in enumerate(layers):
        for v in vs:
            if v in depth_of:
                raise InputError(f"{src}: value {v} is given to two labels")
            depth_of[v] = i + 1
    lut_keys = np.array(sorted(depth_of), dtype=np.int64)
    lut_vals = np.array([depth_of[k] for k in lut_keys], dtype=np.int64)
    flat = values.astype(np.int64)
    pos = np.clip(np.searchsorted(lut_keys, flat), 0, max(len(lut_keys) - 1, 0))
    hit = lut_keys[pos] == flat if len(lut_keys) else np.zeros(flat.shape, bool)
    depth = np.where(hit, lut_vals[pos], 0).astype(np.float64)  # layer index, 0 = void
    # nested sets: the mask of layer i is depth >= i, and the depth field is their sum
    ua, va = _PLANE_AXES[axis]
    depth = np.moveaxis(depth, (ua, va, axis), (0, 1, 2))
    su, sv = vol.spacing[ua], vol.spacing[va]
    ou, ov = vol.origin[ua], vol.origin[va]
    zc = vol.axis_coordinates(axis)
    names = [n for n, _ in layers]
    n_layers = len(layers)
    zs, loops, labs = [], [], []
    for k in range(depth.shape[2]):
        f = depth[:, :, k]
        if not f.any():
            continue
        f = np.pad(f, 1)
        sl_loops, sl_labs = [], []
        edges: list[tuple[NDArray, NDArray]] = []
        masks = _layer_masks(f, n_layers)
        for i in range(1, n_layers + 1):
            mask = masks[i - 1]
            if not mask.any():
                continue
            # A pixel edge on the boundary of two masks would put a vertex of both contours
            # at its midpoint: trace such a deeper mask a little above 1/2 instead.
            eh, ev = mask[1:, :] != mask[:-1, :], mask[:, 1:] != mask[:, :-1]
            shared = any((eh & a).any() or (ev & b).any() for a, b in edges)
            edges.append((eh, ev))
            level = 0.6 - 0.1 * 0.5 ** (i - 1) if shared else 0.5  # 0.55, 0.575, ... < 0.6
            for c in find_contours(mask.astype(np.float64), level, fully_connected="low"):
                pts = np.c_[ou + su * (c[:, 0] - 1.0), ov + sv * (c[:, 1] - 1.0)]
                if simplify > 0:
                    pts = _simplified(pts, simplify)
                sl_loops.append(pts)
                sl_labs.append(names[i - 1])
        zs.append(float(zc[k]))
        loops.append(sl_loops)
        labs.append(sl_labs)
    if not zs:
        raise ContourError(f"no voxel has any of the labels {names}", file=src)
    stack = ContourStack.from_arrays(zs, loops, labs, label_order=names, source=src)
    _check_layering(stack, depth, zs, zc, (ou, ov, su, sv), names, src)
    return stack


_EIGHT = np.ones((3, 3), dtype=bool)


def _holes(own: NDArray[np.bool_]) -> NDArray[np.bool_]:
    """Pixels enclosed by ``own``: 8-connected components of the complement that do not
    touch the (padded) border, matching the 4-connected foreground of
    ``find_contours(fully_connected="low")``."""
    from scipy.ndimage import label

    comp, n = label(~own, structure=_EIGHT)
    if n == 0:
        return np.zeros_like(own)
    inner = np.ones(n + 1, dtype=bool)
    inner[0] = False
    inner[np.unique(np.r_[comp[0], comp[-1], comp[:, 0], comp[:, -1]])] = False
    return inner[comp]


def _layer_masks(f: NDArray, n_layers: int) -> list[NDArray[np.bool_]]:
    """Mask of each layer (1-based index ``i`` at position ``i - 1``), inner first.

    Layer ``i`` takes its own pixels plus the pixels of its holes that lie within a deeper
    layer's outline (the deeper layer's mask with its holes filled: void inside a deeper
    layer is that layer's hole, so the outer layers enclose it).
    """
    masks: list[NDArray[np.bool_]] = [np.zeros(f.shape, bool)] * n_layers
    covered = np.zeros(f.shape, dtype=bool)  # union of the outlines of deeper layers
    for i in range(n_layers, 0, -1):
        own = f == i
        if own.any():
            mask = own | (_holes(own) & covered)
            masks[i - 1] = mask
            covered |= mask | _holes(mask)
    return masks


def _simplified(pts: NDArray, tol: float) -> NDArray:
    import shapely

    ring = shapely.simplify(shapely.LinearRing(pts), tol, preserve_topology=True)
    out = shapely.get_coordinates(ring)[:-1]
    return out if len(out) >= 3 else pts


def _check_layering(stack: ContourStack, depth: NDArray, zs, zc, grid, names, src) -> None:
    """Voxels whose 3x3 neighbourhood is one layer must get that layer from the contours."""
    from scipy.ndimage import maximum_filter, minimum_filter

    ou, ov, su, sv = grid
    ks = np.searchsorted(zc, zs)
    for s, k in zip(stack.slices, ks):
        f = depth[:, :, k]
        uniform = (maximum_filter(f, 3, mode="constant") == f) & (
            minimum_filter(f, 3, mode="constant") == f)
        iu, iv = np.nonzero(uniform & (f > 0))
        if len(iu) == 0:
            continue
        got = s.region_at(ou + su * iu, ov + sv * iv)
        bad = got != f[iu, iv]
        if bad.any():
            j = int(np.argmax(bad))
            want, have = names[int(f[iu[j], iv[j]]) - 1], int(got[j])
            have_s = "void" if have == 0 else repr(names[have - 1])
            raise ContourError(
                f"labels do not nest in the order {names} (outer → inner): the voxel at "
                f"({ou + su * iu[j]:g}, {ov + sv * iv[j]:g}) is '{want}' but the contours "
                f"make it {have_s}; give the labels outer to inner, e.g. "
                "--labels enamel=3,dentin=2,pulp=1", file=src, z=float(s.z))



