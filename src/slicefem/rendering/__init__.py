"""Rendering: the only place slicefem imports VTK (through ``rendering/_vtk.py``).

Names are imported from their modules on first use, so ``import slicefem.rendering`` does
not load VTK; the numpy renderers (reference, DVRT) never load it.

======================  ==============================================  ==============
name                    what                                            module
======================  ==============================================  ==============
render_scene            mesh + field + volumes → image (the small API)  ``api``
Scene, MeshLayer        VTK scenes: PNG, turntable, glTF, VRML, HTML    ``scene``
VolumeLayer             one volume and how to draw it                   ``dvr``
vtk_render_volume       VTK DVR, mapper chosen by feature               ``dvr``
choose_mapper           fixed-point vs GPU ray caster, with the reason  ``dvr``
DVRTRenderer            3D-texture DVR of seed 000 §3 (numpy/numba)     ``dvrt``
dvrt_render, Material                                                   ``dvrt``
reference_render        emission–absorption ground truth (numpy)        ``reference``
ClipPlane, RenderedImage                                                ``reference``
TransferFunction(2D)    1D/gradient/2D transfer functions, JSON         ``transfer``
preset, PRESETS         bone, teeth, dental-cbct (with a shift)         ``transfer``
ParallelCamera          the camera all renderers share                  ``camera``
compare_images, psnr    image metrics: max, MAE, PSNR, SSIM             ``metrics``
signed_distance_volume  contours → SDF; mesh → labels; field → grid     ``voxelize``
======================  ==============================================  ==============
"""

from __future__ import annotations

from slicefem._lazy import lazy_getattr

_LAZY = {
    "render_scene": "api", "MODES": "api",
    "Scene": "scene", "MeshLayer": "scene", "save_png": "scene",
    "VolumeLayer": "dvr", "vtk_render_volume": "dvr", "choose_mapper": "dvr",
    "DVRTRenderer": "dvrt", "dvrt_render": "dvrt", "Material": "dvrt",
    "unit_vector_table": "dvrt", "texture_polygon": "dvrt",
    "reference_render": "reference", "ClipPlane": "reference", "RenderedImage": "reference",
    "TransferFunction": "transfer", "TransferFunction2D": "transfer", "Shading": "transfer",
    "preset": "transfer", "PRESETS": "transfer", "load_transfer_function": "transfer",
    "save_transfer_function": "transfer",
    "ParallelCamera": "camera", "axis_camera": "camera", "orbit_camera": "camera",
    "compare_images": "metrics", "psnr": "metrics", "ssim": "metrics", "mae": "metrics",
    "max_abs_diff": "metrics",
    "signed_distance_volume": "voxelize", "label_volume_from_mesh": "voxelize",
    "resample_field": "voxelize",
}

__all__ = sorted(_LAZY)


__getattr__ = lazy_getattr("slicefem.rendering", _LAZY)
