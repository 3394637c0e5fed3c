"""Rendering: DVRT (ours) and VTK's mappers side by side on the same volume and image size.

For each sample distance: time of the first frame (texture/shader set-up included) and of
later frames, and the image error against the numpy reference at a fine step. Writes
``rendering.md`` and ``rendering.png`` (plus ``rendering_images.png``; and
``skull_scene.png`` when Debian's invesalius-examples is installed) into
``benchmarks/results/`` (or ``$SLICEFEM_BENCH_OUT``).

    python benchmarks/bench_rendering.py [--quick]
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

from slicefem.rendering.camera import orbit_camera
from slicefem.rendering.dvr import vtk_render_volume
from slicefem.rendering.dvrt import DVRTRenderer
from slicefem.rendering.metrics import max_abs_diff, psnr
from slicefem.rendering.reference import reference_render
from slicefem.rendering.transfer import TransferFunction
from slicefem.volume import ImageVolume

OUT = Path(os.environ.get("SLICEFEM_BENCH_OUT", Path(__file__).parent / "results"))


def test_volume(n: int) -> ImageVolume:
    """A CT-like phantom: a shell ('enamel') around a softer core ('dentin') with a canal,
    smooth edges, in a padded n^3 grid."""
    c = (n - 1) / 2
    x = (np.arange(n) - c) / (0.42 * n)
    X, Y, Z = np.meshgrid(x, x, x, indexing="ij")
    r = np.sqrt(X ** 2 + (1.25 * Y) ** 2 + (0.85 * Z) ** 2)
    canal = np.hypot(X - 0.1, Y) < 0.18
    sm = lambda t: 0.5 * (1 + np.tanh(t / 0.04))  # noqa: E731
    v = 0.55 * sm(0.8 - r) + 0.45 * sm(0.8 - r) * sm(r - 0.62) - 0.4 * canal * sm(0.7 - r)
    return ImageVolume(np.clip(v, 0, 1), spacing=(1.0, 1.0, 1.0),
                       origin=(-c, -c, -c), name="phantom")


TF = TransferFunction([[0, 0, 0, 0], [0.3, 0.9, 0.5, 0.3], [0.6, 0.95, 0.85, 0.7],
                       [1.0, 1, 1, 1]],
                      [[0, 0], [0.2, 0], [0.5, 0.02], [0.8, 0.08], [1.0, 0.2]],
                      unit_distance=1.0, name="bench")


def time_frames(fn, n_later: int):
    t = time.perf_counter()
    img = fn()
    first = time.perf_counter() - t
    later = []
    for _ in range(n_later):
        t = time.perf_counter()
        img = fn()
        later.append(time.perf_counter() - t)
    return img, first, float(np.median(later)) if later else float("nan")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true")
    args = ap.parse_args(argv)
    n, size = (48, (128, 128)) if args.quick else (64, (256, 256))
    steps = [2.0, 1.0, 0.5, 0.25]
    n_later = 2 if args.quick else 3
    vol = test_volume(n)
    cam = orbit_camera(vol.bounds, 30.0, 20.0, size=size, margin=0.5)
    t = time.perf_counter()
    truth = reference_render(vol, TF, cam, sample_distance=0.125)
    t_truth = time.perf_counter() - t
    truth_pre = reference_render(vol, TF, cam, sample_distance=0.125, classify="pre")
    rows = []
    images = {}
    for d in steps:
        # reference (numpy) at the same step
        img, first, later = time_frames(
            lambda d=d: reference_render(vol, TF, cam, sample_distance=d), 1)
        rows.append(("numpy reference", d, first, later, img))
        # DVRT: a fresh renderer per step so its first frame includes classification
        r = DVRTRenderer(vol, TF)
        img, first, later = time_frames(lambda r=r, d=d: r.render(cam, sample_distance=d),
                                        n_later)
        rows.append(("DVRT (ours)", d, first, later, img))
        r2 = DVRTRenderer(vol, TF, supersample=2)
        img, first, later = time_frames(lambda r=r2, d=d: r.render(cam, sample_distance=d),
                                        n_later)
        rows.append(("DVRT, texture x2", d, first, later, img))
        for mapper, label in (("fixed_point", "VTK fixed-point"), ("gpu", "VTK GPU (llvmpipe)")):
            out = vtk_render_volume(vol, TF, cam, mapper=mapper, sample_distance=d,
                                    frames=1 + n_later)
            ft = out.info["frame_times"]
            rows.append((label, d, ft[0], float(np.median(ft[1:])), out))
        for name, dd, *_, im in rows[-5:]:
            if dd == 0.5:
                images[name] = im
    base = {d: later for name, d, _, later, _ in rows if name == "VTK fixed-point"}
    lines = [
        "# Rendering benchmark: DVRT and VTK mappers side by side",
        "",
        f"Volume {n}^3 (CT-like phantom, spacing 1), image {size[1]}x{size[0]}, oblique "
        "parallel view (azimuth 30°, elevation 20°), composite, one 1D transfer function, no "
        "shading. Error against the numpy reference at sample distance 0.125 "
        f"(computed in {t_truth:.1f} s). 'first' = first frame (DVRT: gradients, "
        "classification and texture; GPU: shader compilation and texture upload); 'later' = "
        f"median of {n_later} further frames. The last column compares with the reference "
        "computed the texture way (classify voxels, then interpolate RGBA): DVRT's model. "
        "Ratio = later-frame time / VTK fixed-point "
        "later-frame time at the same sample distance (the default mapper; < 1 is faster).",
        "",
        f"Machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
        "Mesa llvmpipe through EGL (no GPU).",
        "",
        "| renderer | sample distance | first frame (s) | later frame (s) | ratio vs fixed-point "
        "| PSNR (dB) | max err (/255) | PSNR vs pre-classified ref. (dB) |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for name, d, first, later, img in rows:
        lines.append(f"| {name} | {d:g} | {first:.3f} | {later:.3f} | "
                     f"{later / base[d]:.2f} | {psnr(truth.rgb, img.rgb):.1f} | "
                     f"{255 * max_abs_diff(truth.rgb, img.rgb):.1f} | "
                     f"{psnr(truth_pre.rgb, img.rgb):.1f} |")
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(1, 2, figsize=(10, 4))
    for name in dict.fromkeys(r[0] for r in rows):
        sel = [r for r in rows if r[0] == name]
        ax[0].plot([r[1] for r in sel], [psnr(truth.rgb, r[4].rgb) for r in sel], "o-",
                   label=name)
        ax[1].plot([r[1] for r in sel], [r[3] for r in sel], "o-", label=name)
    ax[0].set(xscale="log", xlabel="sample distance (voxels)", ylabel="PSNR vs reference (dB)",
              title="image error")
    ax[1].set(xscale="log", yscale="log", xlabel="sample distance (voxels)",
              ylabel="later frame (s)", title="time per frame")
    ax[0].legend(fontsize=8)
    fig.tight_layout()
    OUT.mkdir(parents=True, exist_ok=True)
    fig.savefig(OUT / "rendering.png", dpi=80)
    plt.close(fig)
    # the four pictures side by side at sample distance 0.5, and the reference
    from PIL import Image
    tiles = [("reference d=0.125", truth)] + list(images.items())
    strip = Image.new("RGB", (size[1] * len(tiles), size[0]))
    for k, (_, im) in enumerate(tiles):
        strip.paste(Image.fromarray(im.to_uint8()), (k * size[1], 0))
    w = min(strip.size[0], 640)
    strip = strip.resize((w, int(strip.size[1] * w / strip.size[0])))
    strip.save(OUT / "rendering_images.png", optimize=True)
    lines += ["", "Pictures (left to right): " + ", ".join(t[0] for t in tiles)
              + " at sample distance 0.5: `rendering_images.png`; plot: `rendering.png`."]
    lines += skull_section(args.quick)
    text = "\n".join(lines) + "\n"
    (OUT / "rendering.md").write_text(text)
    sys.stdout.write(text)
    return 0


def skull_section(quick: bool) -> list[str]:
    from slicefem.io.ct import INVESALIUS_CRANIUM, read_ct
    if not INVESALIUS_CRANIUM.exists():
        return ["", f"(Skull CT scene skipped: {INVESALIUS_CRANIUM} not installed.)"]
    from slicefem.rendering import ClipPlane, render_scene
    from slicefem.rendering.realdata import segment_tooth
    ct = read_ct(INVESALIUS_CRANIUM)
    tooth = segment_tooth(ct)
    half = ImageVolume(ct.values[::2, ::2, :], ct.spacing * [2, 2, 1], ct.origin, "HU")
    g = tooth.geometry
    centre = 0.5 * (g.points.min(0) + g.points.max(0))
    size = (192, 192) if quick else (320, 320)
    out = []
    times = {}
    imgs = []
    for mode in ("dvr", "dvrt"):
        t = time.perf_counter()
        img = render_scene(g, volumes=half, tf="bone", mode=mode, size=size, azimuth=-70,
                           elevation=15, clip=ClipPlane(tuple(centre), (0, 1, 0)),
                           clip_mesh=False, mesh_color=(0.35, 0.75, 1.0))
        times[mode] = (time.perf_counter() - t, img.info["mappers"][0]["mapper"])
        imgs.append(img)
    from PIL import Image
    strip = Image.new("RGB", (2 * size[1], size[0]))
    for k, im in enumerate(imgs):
        strip.paste(Image.fromarray(im.to_uint8()), (k * size[1], 0))
    strip.save(OUT / "skull_scene.png", optimize=True)
    out += ["", "## Skull CT with a tooth segmented from it",
            "",
            f"Debian invesalius-examples `Cranium.inv3` (GPL-2 data, read at run time) at half "
            f"resolution in x, y ({half.shape}), bone preset, clip plane y = {centre[1]:.1f} mm "
            f"(the back half kept), tooth: {tooth.method} ({tooth.note}). Image "
            f"{size[1]}x{size[0]}; left VTK ({times['dvr'][1]}), right DVRT composited over the "
            "VTK-drawn tooth: `skull_scene.png`.",
            "",
            "| renderer | whole render (s, incl. set-up) |", "|---|---|",
            f"| VTK {times['dvr'][1]} | {times['dvr'][0]:.2f} |",
            f"| DVRT (ours) | {times['dvrt'][0]:.2f} |"]
    return out


if __name__ == "__main__":
    sys.exit(main())
