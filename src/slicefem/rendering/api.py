"""``render_scene``: the small API behind ``slicefem render``."""

from __future__ import annotations

import os
from collections.abc import Sequence

import numpy as np

from slicefem.mesh import TetMesh, TriSurface
from slicefem.rendering.camera import ParallelCamera, orbit_camera
from slicefem.rendering.reference import ClipPlane, RenderedImage
from slicefem.rendering.transfer import TransferFunction, TransferFunction2D, preset
from slicefem.volume import ImageVolume

__all__ = ["MODES", "render_scene", "scene_for"]

MODES = ("dvr", "dvrt", "mip", "minip", "isosurface", "surface")


def _as_tf(tf, shift: float) -> TransferFunction | TransferFunction2D:
    if tf is None:
        tf = "bone"
    if isinstance(tf, str):
        return preset(tf, shift=shift)
    return tf.shifted(shift) if shift else tf


def render_scene(mesh: TetMesh | TriSurface | None = None, *, field: str | None = None,
                 volumes: Sequence[ImageVolume] | ImageVolume = (), tf=None,
                 mode: str = "dvr", clip: Sequence[ClipPlane] | ClipPlane = (),
                 clip_volume: bool = True, clip_mesh: bool = True,
                 shift: float = 0.0, shade: bool = True, sample_distance: float | None = None,
                 camera: ParallelCamera | None = None, size: tuple[int, int] = (256, 256),
                 azimuth: float = 30.0, elevation: float = 20.0, mapper: str = "auto",
                 mesh_opacity: float = 1.0, cmap: str = "viridis",
                 clim: tuple[float, float] | None = None, isovalues=(),
                 mesh_color=(0.85, 0.85, 0.8),
                 background=(0.0, 0.0, 0.0), out: str | os.PathLike[str] | None = None
                 ) -> RenderedImage:
    """Render a mesh (coloured by ``field``) and/or volumes, offscreen.

    Parameters
    ----------
    mesh : TetMesh or TriSurface, optional
    field : str, optional
        Point/cell data of the mesh to colour by, with a scalar bar.
    volumes : ImageVolume or sequence of ImageVolume
    tf : str, TransferFunction, TransferFunction2D or a sequence (one per volume)
        Preset name or function; default ``"bone"``.
    mode : {"dvr", "dvrt", "mip", "minip", "isosurface", "surface"}
        ``dvr``: VTK ray casting (mapper chosen automatically, see ``info["mappers"]``);
        ``dvrt``: our 3D-texture renderer composited over the VTK-drawn mesh (depth-correct
        for opaque meshes); ``surface``: the mesh only.
    clip : ClipPlane or sequence
        Applied to the volumes (``clip_volume``) and the mesh (``clip_mesh``).
    clim : (float, float), optional
        Colour range of ``field`` (default: its full range).
    out : path, optional
        Write a PNG there (atomically).

    Returns
    -------
    RenderedImage
        ``info["mappers"]`` names the volume renderer used for each volume.
    """
    from slicefem.rendering.dvr import VolumeLayer
    from slicefem.rendering.scene import MeshLayer, Scene, save_png

    if mode not in MODES:
        raise ValueError(f"mode must be one of {MODES}; got {mode!r}")
    vols = [volumes] if isinstance(volumes, ImageVolume) else list(volumes)
    clips = (clip,) if isinstance(clip, ClipPlane) else tuple(clip)
    if mode == "surface":
        vols = []
    if mesh is None and not vols:
        raise ValueError("nothing to render: give a mesh and/or a volume")
    tfs = tf if isinstance(tf, (list, tuple)) else [tf] * len(vols)
    if len(tfs) != len(vols):
        raise ValueError(f"got {len(tfs)} transfer functions for {len(vols)} volumes")
    tfs = [_as_tf(t, shift) for t in tfs]
    meshes = []
    if mesh is not None:
        meshes.append(MeshLayer(mesh, field, cmap=cmap, opacity=mesh_opacity,
                                color=tuple(mesh_color), clim=clim,
                                clip_planes=clips if clip_mesh else ()))
    vclips = clips if clip_volume else ()
    boxes = [v.bounds for v in vols] + ([np.r_[mesh.points.min(0), mesh.points.max(0)]]
                                        if mesh is not None else [])
    b = np.array(boxes)
    bounds = np.r_[b[:, :3].min(0), b[:, 3:].max(0)]
    cam = (camera.with_size(size) if camera else
           orbit_camera(bounds, azimuth, elevation, size=size))
    vmode = {"dvr": "composite", "dvrt": "composite", "mip": "mip", "minip": "minip",
             "isosurface": "isosurface"}.get(mode, "composite")
    if mode == "dvrt":
        from slicefem.rendering.dvrt import DVRTRenderer
        base = None
        if meshes:
            sc = Scene((), meshes, camera=cam, size=size, background=background)
            base = sc.render(cam)
            sc.close()
        rgba = np.zeros(cam.size + (4,))
        depth = np.full(cam.size, np.inf)
        infos = []
        for v, t in zip(vols, tfs, strict=True):
            step = sample_distance or 0.5 * float(np.min(v.spacing))
            r = DVRTRenderer(v, t, shade=shade)
            img = r.render(cam, sample_distance=step, clip_planes=vclips,
                           stop_depth=None if base is None else base.depth)
            rgba = rgba + (1 - rgba[..., 3:4]) * img.rgba   # non-overlapping volumes
            depth = np.minimum(depth, img.depth)
            infos.append({"volume": v.name, "mapper": "dvrt", "reason": "requested",
                          "timings": img.info["timings"]})
        if base is not None:
            bg_free = base.rgba.copy()
            rgba = rgba + (1 - rgba[..., 3:4]) * bg_free
            depth = np.minimum(depth, base.depth)
        result = RenderedImage(rgba, depth, {"renderer": "dvrt", "mappers": infos,
                                             "camera": cam})
    else:
        layers = [VolumeLayer(v, t, mode=vmode, shade=shade and vmode == "composite",
                              sample_distance=sample_distance, clip_planes=vclips,
                              isovalues=tuple(isovalues))
                  for v, t in zip(vols, tfs, strict=True)]
        sc = Scene(layers, meshes, camera=cam, size=size, mapper=mapper, background=background)
        result = sc.render(cam)
        sc.close()
    if out is not None:
        save_png(result, out, background=background)
        result.info["path"] = str(out)
    return result


def scene_for(mesh=None, *, field=None, volumes=(), tf=None, mode="dvr", clip=(),
              shift=0.0, shade=True, sample_distance=None, size=(256, 256), azimuth=30.0,
              elevation=20.0, mapper="auto", mesh_opacity=1.0, cmap="viridis",
              background=(0.0, 0.0, 0.0)):
    """The VTK :class:`~slicefem.rendering.scene.Scene` behind ``render_scene`` (for
    turntables and exports; ``mode="dvrt"`` falls back to VTK's ray casting here)."""
    from slicefem.rendering.dvr import VolumeLayer
    from slicefem.rendering.scene import MeshLayer, Scene

    vols = [volumes] if isinstance(volumes, ImageVolume) else list(volumes)
    if mode == "surface":
        vols = []
    clips = (clip,) if isinstance(clip, ClipPlane) else tuple(clip)
    tfs = tf if isinstance(tf, (list, tuple)) else [tf] * len(vols)
    vmode = {"mip": "mip", "minip": "minip"}.get(mode, "composite")
    layers = [VolumeLayer(v, _as_tf(t, shift), mode=vmode, shade=shade and vmode == "composite",
                          sample_distance=sample_distance, clip_planes=clips)
              for v, t in zip(vols, tfs, strict=True)]
    meshes = [] if mesh is None else [MeshLayer(mesh, field, cmap=cmap, opacity=mesh_opacity,
                                                clip_planes=clips)]
    sc = Scene(layers, meshes, size=size, mapper=mapper, background=background)
    sc.camera = orbit_camera(sc.bounds, azimuth, elevation, size=sc.size)
    return sc
