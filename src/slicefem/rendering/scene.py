"""Scenes: meshes coloured by a field, clipped, together with volumes; offscreen outputs.

Depth-correct by construction: opaque geometry is drawn into the depth buffer first and the
volume mappers stop rays there; translucent meshes use depth peeling (for volumes too), with
MSAA off (design §9), which needs the GPU ray caster.

Outputs: PNG, turntable frames, glTF (``vtkGLTFExporter``) and VRML (``vtkVRMLExporter``) —
both carry the geometry only, not the volumes — and an offline HTML page.
**HTML choice:** pyvista's ``export_html`` needs trame and vtk.js (not installed here and
fetched from the network), so :meth:`Scene.export_html` writes a self-contained page with
the turntable frames embedded as PNGs: drag (or use the slider) to turn the scene. It
includes the volume rendering, works offline and needs no JavaScript library.
"""

from __future__ import annotations

import base64
import io
import os
import time
import dataclasses
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from slicefem._atomic import atomic_path
from slicefem.mesh import TetMesh, TriSurface
from slicefem.rendering import _vtk
from slicefem.rendering.camera import ParallelCamera, orbit_camera
from slicefem.rendering.dvr import (
    _boxes_overlap,
    build_vtk_volume,
    choose_mapper,
    set_camera,
)
from slicefem.rendering.reference import ClipPlane, RenderedImage

__all__ = ["MeshLayer", "Scene", "save_png"]


@dataclass(frozen=True)
class MeshLayer:
    """A tet mesh or surface in a scene.

    Attributes
    ----------
    mesh : TetMesh or TriSurface
    field : str or None
        Point or cell data to colour by (vectors by their magnitude); None: ``color``.
    cmap : str, default: "viridis"
        A matplotlib colormap name.
    clim : (float, float) or None
        Colour range (default: the field's range).
    color : (3,) float
    opacity : float
        Below 1 the layer is translucent (depth peeling, GPU mapper for the volumes).
    clip_planes : tuple of ClipPlane
        A clipped tet mesh shows its interior (the cut faces carry the field).
    scalar_bar : bool
        Draw a scalar bar titled with the field name.
    """

    mesh: TetMesh | TriSurface
    field: str | None = None
    cmap: str = "viridis"
    clim: tuple[float, float] | None = None
    color: tuple[float, float, float] = (0.85, 0.85, 0.8)
    opacity: float = 1.0
    clip_planes: tuple[ClipPlane, ...] = ()
    scalar_bar: bool = True
    meta: dict = dataclasses.field(default_factory=dict)

    def field_values(self) -> tuple[NDArray, str] | None:
        if self.field is None:
            return None
        m = self.mesh
        pd = getattr(m, "point_data", {})
        cd = getattr(m, "cell_data", None)
        if cd is None:
            cd = getattr(m, "face_data", {})
        if self.field in pd:
            a, where = np.asarray(pd[self.field], float), "point"
        elif self.field in cd:
            a, where = np.asarray(cd[self.field], float), "cell"
        else:
            avail = sorted(set(pd) | set(cd))
            raise ValueError(f"field {self.field!r} not on the mesh; it has {avail}")
        if a.ndim > 1:
            a = np.linalg.norm(a.reshape(len(a), -1), axis=1)
        return a, where


def _vtk_grid(layer: MeshLayer):
    m = layer.mesh
    pts = _vtk.vtkPoints()
    pts.SetData(_vtk.numpy_support.numpy_to_vtk(np.ascontiguousarray(m.points, float),
                                                deep=True))
    if isinstance(m, TetMesh):
        grid = _vtk.vtkUnstructuredGrid()
        grid.SetPoints(pts)
        conn = np.hstack([np.full((m.n_tets, 1), 4, np.int64), m.tets]).ravel()
        cells = _vtk.vtkCellArray()
        cells.ImportLegacyFormat(_vtk.numpy_support.numpy_to_vtkIdTypeArray(conn, deep=True))
        grid.SetCells(_vtk.VTK_TETRA, cells)
    else:
        grid = _vtk.vtkPolyData()
        grid.SetPoints(pts)
        conn = np.hstack([np.full((len(m.faces), 1), 3, np.int64), m.faces]).ravel()
        cells = _vtk.vtkCellArray()
        cells.ImportLegacyFormat(_vtk.numpy_support.numpy_to_vtkIdTypeArray(conn, deep=True))
        grid.SetPolys(cells)
    fv = layer.field_values()
    if fv is not None:
        a, where = fv
        arr = _vtk.numpy_support.numpy_to_vtk(np.ascontiguousarray(a), deep=True)
        arr.SetName(layer.field)
        (grid.GetPointData() if where == "point" else grid.GetCellData()).SetScalars(arr)
    return grid


def _lookup_table(cmap: str, clim):
    from matplotlib import colormaps
    cm = colormaps[cmap]
    lut = _vtk.vtkLookupTable()
    lut.SetNumberOfTableValues(256)
    lut.SetRange(*clim)
    for i, c in enumerate(cm(np.linspace(0, 1, 256))):
        lut.SetTableValue(i, *c[:3], 1.0)
    lut.Build()
    return lut


def _mesh_actor(layer: MeshLayer):
    data = _vtk_grid(layer)
    for cp in layer.clip_planes:
        pl = _vtk.vtkPlane()
        pl.SetOrigin(*map(float, cp.origin))
        pl.SetNormal(*map(float, cp.normal))
        clip = _vtk.vtkTableBasedClipDataSet()
        clip.SetInputData(data)
        clip.SetClipFunction(pl)
        clip.Update()
        data = clip.GetOutput()
    surf = _vtk.vtkDataSetSurfaceFilter()
    surf.SetInputData(data)
    surf.Update()
    poly = surf.GetOutput()
    mapper = _vtk.vtkPolyDataMapper()
    mapper.SetInputData(poly)
    actor = _vtk.vtkActor()
    actor.SetMapper(mapper)
    actor.GetProperty().SetOpacity(float(layer.opacity))
    lut = None
    fv = layer.field_values()
    if fv is not None:
        a = fv[0]
        clim = layer.clim or (float(a.min()), float(a.max()) if a.max() > a.min()
                              else float(a.min()) + 1.0)
        lut = _lookup_table(layer.cmap, clim)
        mapper.SetLookupTable(lut)
        mapper.SetScalarRange(*clim)
        mapper.ScalarVisibilityOn()
        mapper.SetScalarModeToUsePointData() if fv[1] == "point" else \
            mapper.SetScalarModeToUseCellData()
        mapper.SetColorModeToMapScalars()
        mapper.InterpolateScalarsBeforeMappingOn()
    else:
        mapper.ScalarVisibilityOff()
        actor.GetProperty().SetColor(*layer.color)
    actor._slicefem_keep = (poly, mapper)
    return actor, lut


def _multi_volume(layers):
    """Overlapping volumes in one GPU ray cast (``vtkMultiVolume``): samples of all volumes
    are composited in depth order along each ray."""
    mapper = _vtk.vtkGPUVolumeRayCastMapper()
    mapper.SetAutoAdjustSampleDistances(0)
    mapper.SetSampleDistance(min(v.step for v in layers))
    mapper.SetUseJittering(int(any(v.jitter for v in layers)))
    mv = _vtk.vtkMultiVolume()
    mv.SetMapper(mapper)
    keep = []
    for port, layer in enumerate(layers):
        actor = build_vtk_volume(layer, "gpu")
        mapper.SetInputDataObject(port, actor._slicefem_keep[0])
        mv.SetVolume(actor, port)
        keep.append(actor)
    mv._slicefem_keep = (mapper, keep)
    return mv


class Scene:
    """Volumes and meshes with a camera; renders offscreen.

    Parameters
    ----------
    volumes : sequence of VolumeLayer
    meshes : sequence of MeshLayer
    camera : ParallelCamera, optional
        Default: an orbit view framing everything.
    size : (int, int), optional
        ``(height, width)``; default: the camera's, else (256, 256).
    mapper : {"auto", "fixed_point", "gpu"}
    background : (3,) float
    """

    def __init__(self, volumes=(), meshes=(), *, camera: ParallelCamera | None = None,
                 size: tuple[int, int] | None = None, mapper: str = "auto",
                 background=(0.0, 0.0, 0.0)) -> None:
        self.volumes = tuple(volumes)
        self.meshes = tuple(meshes)
        if not self.volumes and not self.meshes:
            raise ValueError("a scene needs at least one volume or mesh")
        if size is None:
            size = camera.size if camera is not None else (256, 256)
        self.size = (int(size[0]), int(size[1]))
        self.camera = camera.with_size(self.size) if camera else orbit_camera(
            self.bounds, size=self.size)
        self.mapper = mapper
        self.background = tuple(float(c) for c in background)
        self._window = None

    @property
    def bounds(self) -> NDArray[np.float64]:
        bs = [v.volume.bounds for v in self.volumes] + [
            np.r_[m.mesh.points.min(0), m.mesh.points.max(0)] for m in self.meshes]
        b = np.array(bs)
        return np.r_[b[:, :3].min(0), b[:, 3:].max(0)]

    def _build(self):
        translucent = any(m.opacity < 1.0 for m in self.meshes)
        ren = _vtk.vtkRenderer()
        ren.SetBackground(*self.background)
        ren.SetBackgroundAlpha(0.0)
        rw = _vtk.new_render_window(self.size, multisamples=0)
        rw.AddRenderer(ren)
        mappers = []
        luts = []
        for m in self.meshes:
            actor, lut = _mesh_actor(m)
            ren.AddActor(actor)
            if lut is not None and m.scalar_bar:
                luts.append((lut, m.field))
        overlapping = [i for i, v in enumerate(self.volumes)
                       if any(_boxes_overlap(v.volume.bounds, o.volume.bounds)
                              for j, o in enumerate(self.volumes) if j != i)]
        for i, v in enumerate(self.volumes):
            others = self.volumes[:i] + self.volumes[i + 1:]
            name, reason = choose_mapper(v, others=others, translucent_geometry=translucent,
                                         requested=self.mapper)
            if i in overlapping and name == "gpu":
                reason += "; drawn as one vtkMultiVolume"
            mappers.append({"volume": v.volume.name, "mapper": name, "reason": reason})
            if i not in overlapping or name != "gpu":
                ren.AddVolume(build_vtk_volume(v, name))
        if len(overlapping) > 1 and all(mappers[i]["mapper"] == "gpu" for i in overlapping):
            ren.AddVolume(_multi_volume([self.volumes[i] for i in overlapping]))
        for k, (lut, title) in enumerate(luts[:2]):
            bar = _vtk.vtkScalarBarActor()
            bar.SetLookupTable(lut)
            bar.SetTitle(title)
            bar.SetNumberOfLabels(4)
            bar.SetPosition(0.86, 0.1 + 0.45 * k)
            bar.SetWidth(0.12)
            bar.SetHeight(0.4)
            ren.AddViewProp(bar)
        if translucent:
            ren.SetUseDepthPeeling(1)
            ren.SetUseDepthPeelingForVolumes(1)
            ren.SetMaximumNumberOfPeels(8)
            ren.SetOcclusionRatio(0.0)
        ren.LightFollowCameraOn()
        self._renderer, self._window, self._mappers = ren, rw, mappers
        return ren, rw

    def render(self, camera: ParallelCamera | None = None) -> RenderedImage:
        """Render one frame; ``info["mappers"]`` lists the volume mapper used for each
        volume and why, ``info["frame_time"]`` the seconds taken."""
        if self._window is None:
            self._build()
        cam = (camera or self.camera).with_size(self.size)
        dist, near, far = set_camera(self._renderer, cam, self.bounds)
        t = time.perf_counter()
        self._window.Render()
        dt = time.perf_counter() - t
        rgba, z = _vtk.read_window(self._window, depth=True)
        depth = np.where(z >= 1.0, np.inf, near + z * (far - near) - dist)
        return RenderedImage(rgba, depth,
                             {"renderer": "vtk-scene", "mappers": list(self._mappers),
                              "frame_time": dt, "camera": cam})

    def close(self) -> None:
        if self._window is not None:
            self._window.Finalize()
            self._window = None

    # -- outputs ------------------------------------------------------------------------
    def save_png(self, path: str | os.PathLike[str]) -> RenderedImage:
        """Render and write a PNG (atomically); returns the image."""
        img = self.render()
        save_png(img, path, background=self.background)
        return img

    def turntable(self, n_frames: int = 12, *, axis=None) -> list[RenderedImage]:
        """Frames orbiting the scene about ``axis`` (default the camera's up)."""
        return [self.render(self.camera.rotated(360.0 * k / n_frames, axis))
                for k in range(n_frames)]

    def save_turntable(self, out_dir: str | os.PathLike[str], n_frames: int = 12) -> list[Path]:
        out = Path(out_dir)
        paths = []
        for k, img in enumerate(self.turntable(n_frames)):
            paths.append(save_png(img, out / f"frame_{k:03d}.png", background=self.background))
        return paths

    def _export(self, exporter, path: Path) -> Path:
        if self._window is None:
            self._build()
        self.render()
        exporter.SetRenderWindow(self._window)
        with atomic_path(path) as tmp:
            exporter.SetFileName(str(tmp))
            exporter.Write()
        return path

    def export_gltf(self, path: str | os.PathLike[str]) -> Path:
        """glTF 2.0 of the geometry (volumes are not part of glTF), data inlined."""
        e = _vtk.vtkGLTFExporter()
        e.InlineDataOn()
        return self._export(e, Path(path))

    def export_vrml(self, path: str | os.PathLike[str]) -> Path:
        """VRML 2.0 of the geometry (as the seed exported)."""
        return self._export(_vtk.vtkVRMLExporter(), Path(path))

    def export_html(self, path: str | os.PathLike[str], n_frames: int = 24,
                    title: str = "slicefem scene") -> Path:
        """A self-contained, offline HTML turntable (drag or slide to rotate)."""
        frames = []
        for img in self.turntable(n_frames):
            buf = io.BytesIO()
            _pil_image(img, self.background).save(buf, format="PNG")
            frames.append(base64.b64encode(buf.getvalue()).decode("ascii"))
        h, w = self.size
        js_frames = ",".join(f'"data:image/png;base64,{f}"' for f in frames)
        html = f"""<!DOCTYPE html>
<html><head><meta charset="utf-8"><title>{title}</title>
<style>body{{background:#222;color:#ddd;font-family:sans-serif}}img{{cursor:ew-resize}}</style>
</head><body><h3>{title}</h3>
<img id="v" width="{w}" height="{h}" draggable="false"><br>
<input id="s" type="range" min="0" max="{n_frames - 1}" value="0" style="width:{w}px">
<p>Drag the picture or move the slider to turn the scene ({n_frames} views).</p>
<script>
const F=[{js_frames}];const v=document.getElementById('v'),s=document.getElementById('s');
let k=0,x0=null;function show(i){{k=((i%F.length)+F.length)%F.length;v.src=F[k];s.value=k;}}
s.oninput=()=>show(+s.value);v.onmousedown=e=>{{x0=e.clientX}};
window.onmouseup=()=>{{x0=null}};window.onmousemove=e=>{{if(x0===null)return;
const d=Math.round((e.clientX-x0)/8);if(d){{show(k+d);x0=e.clientX;}}}};show(0);
</script></body></html>
"""
        target = Path(path)
        with atomic_path(target) as tmp:
            tmp.write_text(html)
        return target


def _pil_image(img: RenderedImage, background=(0.0, 0.0, 0.0)):
    from PIL import Image
    return Image.fromarray(img.to_uint8(background), mode="RGB")


def save_png(img: RenderedImage | NDArray, path: str | os.PathLike[str], *,
             background=(0.0, 0.0, 0.0)) -> Path:
    """Write an image (RenderedImage, or (h, w, 3|4) float/uint8 array) as PNG, atomically."""
    from PIL import Image
    if isinstance(img, RenderedImage):
        pil = _pil_image(img, background)
    else:
        a = np.asarray(img)
        if a.dtype != np.uint8:
            a = np.clip(np.round(a * 255), 0, 255).astype(np.uint8)
        pil = Image.fromarray(a)
    target = Path(path)
    with atomic_path(target) as tmp:
        pil.save(tmp, format="PNG")
    return target
