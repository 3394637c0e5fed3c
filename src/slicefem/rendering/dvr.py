"""Direct volume rendering through VTK's mappers, with the mapper chosen by feature.

Measured on these machines (design §9): VTK draws on Mesa llvmpipe through EGL; the
fixed-point CPU ray caster is several times faster than the GPU ray caster there but
ignores 2D transfer functions and has no isosurface blending. So
:func:`choose_mapper` takes the fixed-point mapper unless the layer needs the GPU one
(2D TF over gradient magnitude, isosurface blending, jitter, several overlapping volumes,
translucent geometry with depth peeling, or the volume's own RGBA+depth image), and says why.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from slicefem.rendering import _vtk
from slicefem.rendering.camera import ParallelCamera, orbit_camera
from slicefem.rendering.reference import ClipPlane, RenderedImage
from slicefem.rendering.transfer import TransferFunction, TransferFunction2D, corrected_opacity
from slicefem.volume import ImageVolume

__all__ = ["MAPPERS", "VolumeLayer", "choose_mapper", "vtk_render_volume"]

MAPPERS = ("auto", "fixed_point", "gpu")
_BLEND = {"composite": "Composite", "mip": "MaximumIntensity", "minip": "MinimumIntensity",
          "isosurface": "IsoSurface", "average": "AverageIntensity"}


@dataclass(frozen=True)
class VolumeLayer:
    """One volume in a scene, with how to draw it.

    Attributes
    ----------
    volume : ImageVolume
    tf : TransferFunction or TransferFunction2D
    mode : {"composite", "mip", "minip", "isosurface", "average"}
    shade : bool
        Phong shading with ``tf.shading``.
    sample_distance : float or None
        Ray step in world units (None: half the smallest spacing).
    jitter : bool
        Randomise ray starts (GPU mapper) against wood-grain artefacts.
    clip_planes : tuple of ClipPlane
    crop : (6,) float or None
        ``[xmin, xmax, ymin, ymax, zmin, zmax]`` cropping box (sub-volume kept).
    isovalues : tuple of float
        For ``mode="isosurface"``.
    second : ImageVolume or None
        The second field of a value × field 2D transfer function.
    interpolation : {"linear", "nearest"}
    """

    volume: ImageVolume
    tf: TransferFunction | TransferFunction2D
    mode: str = "composite"
    shade: bool = False
    sample_distance: float | None = None
    jitter: bool = False
    clip_planes: tuple[ClipPlane, ...] = ()
    crop: tuple[float, ...] | None = None
    isovalues: tuple[float, ...] = ()
    second: ImageVolume | None = None
    interpolation: str = "linear"
    meta: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.mode not in _BLEND:
            raise ValueError(f"mode must be one of {sorted(_BLEND)}; got {self.mode!r}")
        if self.mode == "isosurface" and not self.isovalues:
            raise ValueError("mode='isosurface' needs isovalues")
        if isinstance(self.tf, TransferFunction2D) and self.tf.second != "gradient_magnitude":
            if self.second is None or self.second.shape != self.volume.shape:
                raise ValueError(f"the 2D transfer function needs the field {self.tf.second!r} "
                                 "on the volume's grid (second=...)")

    @property
    def step(self) -> float:
        return (float(self.sample_distance) if self.sample_distance
                else 0.5 * float(np.min(self.volume.spacing)))


def _boxes_overlap(a: NDArray, b: NDArray) -> bool:
    return bool(np.all(a[:3] <= b[3:]) and np.all(b[:3] <= a[3:]))


def choose_mapper(layer: VolumeLayer, *, others: tuple[VolumeLayer, ...] = (),
                  translucent_geometry: bool = False, want_depth: bool = False,
                  requested: str = "auto") -> tuple[str, str]:
    """Pick ``"fixed_point"`` or ``"gpu"`` for ``layer``; returns ``(mapper, reason)``."""
    if requested not in MAPPERS:
        raise ValueError(f"mapper must be one of {MAPPERS}; got {requested!r}")
    needs = []
    if isinstance(layer.tf, TransferFunction2D) and layer.tf.second == "gradient_magnitude":
        needs.append("2D transfer function")
    if layer.mode in ("isosurface", "average"):
        needs.append(f"{layer.mode} blending")
    if layer.jitter:
        needs.append("jittering")
    if any(_boxes_overlap(layer.volume.bounds, o.volume.bounds) for o in others):
        needs.append("overlapping volumes")
    if translucent_geometry:
        needs.append("translucent geometry (depth peeling)")
    if want_depth:
        needs.append("volume RGBA+depth image")
    if requested == "fixed_point":
        if needs:
            raise ValueError(f"the fixed-point mapper cannot do: {', '.join(needs)}")
        return "fixed_point", "requested"
    if requested == "gpu":
        return "gpu", "requested"
    if needs:
        return "gpu", "needs " + ", ".join(needs)
    return "fixed_point", "fastest on software OpenGL and serves this layer"


def _ctf(tf: TransferFunction):
    ctf = _vtk.vtkColorTransferFunction()
    for v, r, g, b in tf.color:
        ctf.AddRGBPoint(float(v), float(r), float(g), float(b))
    return ctf


def _pwf(points: NDArray):
    p = _vtk.vtkPiecewiseFunction()
    for v, a in points:
        p.AddPoint(float(v), float(a))
    return p


def _premultiplied_rgba_volume(layer: VolumeLayer) -> NDArray[np.uint8]:
    """Pre-classify a value x field 2D TF into a 4-component uint8 volume."""
    tf = layer.tf
    rgba = tf.lookup(np.asarray(layer.volume.values, float),
                     np.asarray(layer.second.values, float))
    return np.clip(np.round(rgba * 255), 0, 255).astype(np.uint8)


def build_vtk_volume(layer: VolumeLayer, mapper_name: str):
    """A ``vtkVolume`` (mapper + property) for ``layer``."""
    vol = layer.volume
    tf = layer.tf
    prop = _vtk.vtkVolumeProperty()
    prop.SetInterpolationTypeToLinear() if layer.interpolation == "linear" \
        else prop.SetInterpolationTypeToNearest()
    prop.SetScalarOpacityUnitDistance(float(tf.unit_distance))
    is2d = isinstance(tf, TransferFunction2D)
    if is2d and tf.second != "gradient_magnitude":
        img = _vtk.image_data_from_array(_premultiplied_rgba_volume(layer), vol.spacing,
                                         vol.origin, "rgba")
        prop.IndependentComponentsOff()
        prop.SetScalarOpacity(_pwf(np.array([[0.0, 0.0], [255.0, 1.0]])))
    else:
        img = _vtk.image_data_from_array(np.asarray(vol.values, dtype=np.float32),
                                         vol.spacing, vol.origin, vol.name)
        if is2d:
            prop.SetTransferFunctionModeTo2D()
            rng = img.GetPointData().GetScalars().GetRange()
            # Measured (VTK 9.7, GPU mapper): the table's x axis spans the data range and
            # its y axis is 4 |grad v| h / (max - min), h the voxel size (isotropic grids;
            # approximate for anisotropic ones, where h is the mean spacing). Resample our
            # table onto those coordinates.
            nv, ng = 256, max(int(tf.rgba.shape[1]), 64)
            v = np.linspace(rng[0], rng[1], nv)
            h = float(np.mean(vol.spacing))
            span = max(rng[1] - rng[0], 1e-30)
            s = np.linspace(0.0, 1.0, ng) * span / (4.0 * h)
            table = tf.lookup(v[:, None], s[None, :])
            # measured: VTK applies no opacity correction to 2D tables (the opacity is
            # per sample), so correct for the step here to keep tf.unit_distance honest.
            table[..., 3] = corrected_opacity(table[..., 3], layer.step, tf.unit_distance)
            table = table.astype(np.float32)
            t2d = _vtk.vtkImageData()
            t2d.SetDimensions(nv, ng, 1)
            arr = _vtk.numpy_support.numpy_to_vtk(
                np.ascontiguousarray(table.transpose(1, 0, 2).reshape(-1, 4)), deep=True)
            t2d.GetPointData().SetScalars(arr)
            prop.SetTransferFunction2D(t2d)
        else:
            prop.SetColor(_ctf(tf))
            prop.SetScalarOpacity(_pwf(tf.opacity))
            if tf.gradient_opacity is not None:
                prop.SetGradientOpacity(_pwf(tf.gradient_opacity))
    if layer.shade:
        sh = tf.shading
        prop.ShadeOn()
        prop.SetAmbient(sh.ambient)
        prop.SetDiffuse(sh.diffuse)
        prop.SetSpecular(sh.specular)
        prop.SetSpecularPower(sh.specular_power)
    else:
        prop.ShadeOff()
    if layer.mode == "isosurface":
        for i, v in enumerate(layer.isovalues):
            prop.GetIsoSurfaceValues().SetValue(i, float(v))

    if mapper_name == "gpu":
        m = _vtk.vtkGPUVolumeRayCastMapper()
        m.SetUseJittering(int(layer.jitter))
    else:
        m = _vtk.vtkFixedPointVolumeRayCastMapper()
        m.SetLockSampleDistanceToInputSpacing(0)
        m.SetImageSampleDistance(1.0)
        m.SetAutoAdjustSampleDistances(0)
    m.SetAutoAdjustSampleDistances(0)
    m.SetSampleDistance(layer.step)
    m.SetInputData(img)
    getattr(m, f"SetBlendModeTo{_BLEND[layer.mode]}")()
    if layer.clip_planes:
        pc = _vtk.vtkPlaneCollection()
        for cp in layer.clip_planes:
            pl = _vtk.vtkPlane()
            pl.SetOrigin(*map(float, cp.origin))
            pl.SetNormal(*map(float, cp.normal))
            pc.AddItem(pl)
        m.SetClippingPlanes(pc)
    if layer.crop is not None:
        m.SetCropping(1)
        m.SetCroppingRegionPlanes(*map(float, layer.crop))
        m.SetCroppingRegionFlagsToSubVolume()
    actor = _vtk.vtkVolume()
    actor.SetMapper(m)
    actor.SetProperty(prop)
    actor._slicefem_keep = (img, prop, m)  # keep the pipeline alive with the actor
    return actor


def set_camera(renderer, camera: ParallelCamera, bounds: NDArray) -> tuple[float, float, float]:
    """Put ``camera`` on a VTK renderer (parallel projection); returns
    ``(eye distance, near, far)`` so that a z-buffer value ``z`` is at depth
    ``near + z * (far - near) - distance`` from the focal plane."""
    cam = renderer.GetActiveCamera()
    cam.ParallelProjectionOn()
    b = np.asarray(bounds, dtype=float)
    dist = 2.0 * float(np.linalg.norm(b[3:] - b[:3])) + 1.0 + float(
        np.linalg.norm(camera.focal - 0.5 * (b[:3] + b[3:])))
    cam.SetFocalPoint(*camera.focal)
    cam.SetPosition(*(camera.focal - dist * camera.direction))
    cam.SetViewUp(*camera.up)
    cam.SetParallelScale(camera.parallel_scale)
    cam.SetClippingRange(1e-3 * dist, 3.0 * dist)
    return dist, 1e-3 * dist, 3.0 * dist


def vtk_render_volume(layer: VolumeLayer | ImageVolume, tf=None,
                      camera: ParallelCamera | None = None,
                      *, mapper: str = "auto", size: tuple[int, int] = (128, 128),
                      frames: int = 1, want_depth: bool = False,
                      **layer_kw) -> RenderedImage:
    """Render one volume with a VTK mapper, offscreen.

    Parameters
    ----------
    layer : VolumeLayer or ImageVolume
        An ImageVolume is wrapped as ``VolumeLayer(volume, tf, **layer_kw)``.
    camera : ParallelCamera, optional
        Default: an orbit view framing the volume at ``size``.
    mapper : {"auto", "fixed_point", "gpu"}
    frames : int
        Render this many times (``info["frame_times"]`` holds each; the first includes
        shader compilation / texture upload).
    want_depth : bool
        Also return the volume's depth image (the GPU mapper's RenderToImage mode): depth
        from the focal plane of the first sample with non-zero opacity, ``inf`` elsewhere
        (the same definition as DVRT's Z image).

    Returns
    -------
    RenderedImage
        ``info["mapper"]`` and ``info["mapper_reason"]`` say which mapper drew it.
    """
    if isinstance(layer, ImageVolume):
        layer = VolumeLayer(layer, tf, **layer_kw)
    cam = camera or orbit_camera(layer.volume.bounds, size=size)
    name, reason = choose_mapper(layer, requested=mapper, want_depth=want_depth)
    actor = build_vtk_volume(layer, name)
    if want_depth:
        actor.GetMapper().RenderToImageOn()
    ren = _vtk.vtkRenderer()
    ren.SetBackground(0, 0, 0)
    ren.SetBackgroundAlpha(0.0)
    ren.AddVolume(actor)
    rw = _vtk.new_render_window(cam.size)
    rw.AddRenderer(ren)
    dist, near, far = set_camera(ren, cam, layer.volume.bounds)
    times = []
    for _ in range(max(1, frames)):
        t = time.perf_counter()
        rw.Render()
        times.append(time.perf_counter() - t)
    depth = np.full(cam.size, np.inf)
    if want_depth:
        m = actor.GetMapper()
        cimg, dimg = _vtk.vtkImageData(), _vtk.vtkImageData()
        m.GetColorImage(cimg)
        m.GetDepthImage(dimg)
        h, w = cam.size
        col = _vtk.numpy_support.vtk_to_numpy(cimg.GetPointData().GetScalars())
        rgba = col.reshape(h, w, -1)[::-1].astype(np.float64)
        rgba = rgba / 255.0 if col.dtype == np.uint8 else rgba
        rgba[rgba[..., 3] == 0] = 0.0   # the colour image leaves the background undefined
        z = _vtk.numpy_support.vtk_to_numpy(dimg.GetPointData().GetScalars())
        z = z.reshape(h, w, -1)[::-1, :, 0].astype(np.float64)
        z = z / 255.0 if z.max() > 1.0 else z
        depth = np.where((z < 1.0) & (rgba[..., 3] > 0), near + z * (far - near) - dist, np.inf)
    else:
        rgba, _ = _vtk.read_window(rw)
    rw.Finalize()
    # The colour buffer holds premultiplied colour over a transparent black background.
    return RenderedImage(rgba, depth,
                         {"renderer": "vtk", "mapper": name, "mapper_reason": reason,
                          "mode": layer.mode, "sample_distance": layer.step,
                          "frame_times": times})
