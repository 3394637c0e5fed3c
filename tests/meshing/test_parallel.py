"""The parallel reconstruction (forked workers) gives the serial result, errors and all."""

from __future__ import annotations

import importlib
import os
import signal
import time
from pathlib import Path

import numpy as np
import pytest

from slicefem._errors import MeshingError
from slicefem.cases import CASES, nested_random_stack
from slicefem.meshing import _parallel
from slicefem.meshing._parallel import auto_workers, balanced_chunks, forked, map_shared

rc = importlib.import_module("slicefem.meshing.reconstruct")  # the module, not the function


def _children() -> set[int]:
    """Process ids of this process's live children (all threads)."""
    out: set[int] = set()
    for task in Path("/proc/self/task").iterdir():
        text = (task / "children").read_text().split()
        out.update(int(x) for x in text)
    return out


def _same(a, b) -> None:  # noqa: ANN001
    assert np.array_equal(a.points, b.points)
    assert np.array_equal(a.tets, b.tets)
    assert np.array_equal(a.region, b.region)
    for key in ("slab", "layer"):
        assert np.array_equal(a.cell_data[key], b.cell_data[key])
    assert np.array_equal(a.point_data["slice"], b.point_data["slice"])


def _report(r):  # noqa: ANN001, ANN202
    rep = dict(r.report)
    rep.pop("times")
    rep.pop("workers")  # how many processes ran it: all else must be equal
    return rep


# ---------------------------------------------------------------------------- _parallel
def test_forked_returns_results_in_order_and_arrays_exactly():
    big = np.arange(3_000_000, dtype=np.int64).reshape(-1, 4) * 7
    fortran = np.asfortranarray(np.random.default_rng(0).random((300, 5)))
    res = forked([lambda: "here", lambda: {"big": big[::-1].copy(), "f": fortran},
                  lambda: (np.zeros(0, np.int8), 3)])
    assert res[0] == "here"
    assert np.array_equal(res[1]["big"], big[::-1])
    assert res[1]["big"].dtype == np.int64 and res[1]["big"].flags.writeable
    assert np.array_equal(res[1]["f"], fortran) and res[1]["f"].flags.f_contiguous
    assert res[2][0].shape == (0,) and res[2][1] == 3


def test_forked_hands_back_exceptions_and_reports_dead_children():
    before = _children()

    class Local(Exception):  # cannot be pickled (a local class)
        pass

    def raise_local():  # noqa: ANN202
        raise Local("not picklable")

    res = forked([lambda: 1 / 0, lambda: (_ for _ in ()).throw(MeshingError("slice 3: bad")),
                  raise_local])
    assert isinstance(res[0], ZeroDivisionError)
    assert type(res[1]) is MeshingError and str(res[1]) == "slice 3: bad"
    assert isinstance(res[2], RuntimeError) and "Local: not picklable" in str(res[2])
    with pytest.raises(RuntimeError, match="exit code 3"):
        forked([lambda: 0, lambda: os._exit(3)])
    with pytest.raises(RuntimeError, match="signal 9"):
        forked([lambda: 0, lambda: os.kill(os.getpid(), signal.SIGKILL)])
    assert _children() <= before
    assert not list(Path(_parallel.scratch_dir() or "/tmp").glob(f"slicefem-{os.getpid()}-*"))


def test_forked_kills_its_children_when_interrupted():
    before = _children()

    def interrupt():  # noqa: ANN202
        raise KeyboardInterrupt

    t0 = time.monotonic()
    with pytest.raises(KeyboardInterrupt):
        forked([interrupt, lambda: time.sleep(60)])
    assert time.monotonic() - t0 < 30
    assert _children() <= before


@pytest.mark.parametrize("costs", [[1.0] * 7, [5, 1, 1, 1, 1, 1], [0, 0, 3, 0], [2]])
@pytest.mark.parametrize("parts", [1, 2, 3, 9])
def test_balanced_chunks_cover_every_item_once(costs, parts):  # noqa: ANN001
    chunks = balanced_chunks(costs, parts)
    assert [i for r in chunks for i in r] == list(range(len(costs)))
    assert all(len(r) for r in chunks)
    assert len(chunks) == min(parts, len(costs))
    if parts == 2 and len(costs) > 1:  # no move of one item makes the larger half smaller
        a = sum(costs[i] for i in chunks[0])
        worst = max(a, sum(costs) - a)
        for cut in range(1, len(costs)):
            assert worst <= max(sum(costs[:cut]), sum(costs[cut:]))


def test_map_shared_raises_the_first_error_in_item_order():
    def f(x):  # noqa: ANN001, ANN202
        if x in (2, 5):
            raise ValueError(f"item {x}")
        return x * x

    assert map_shared(lambda x: x + 1, list(range(6)), [1] * 6, 2) == list(range(1, 7))
    for workers in (1, 2, 3):
        with pytest.raises(ValueError, match="item 2"):
            map_shared(f, list(range(6)), [1] * 6, workers)
    with pytest.raises(ValueError, match="item 5"):
        map_shared(f, [0, 1, 3, 4, 5], [1] * 5, 2)


def test_auto_workers(monkeypatch):  # noqa: ANN001
    monkeypatch.setattr(os, "getloadavg", lambda: (0.9, 0.9, 0.9))
    assert auto_workers(0, 10, (100, 1000)) == 1
    assert auto_workers(0, 100, (100, 1000)) == min(2, _parallel.cores())
    assert auto_workers(0, 1000, (100, 1000)) == 1
    monkeypatch.setattr(os, "getloadavg", lambda: (_parallel.cores() - 0.4,) * 3)
    assert auto_workers(0, 100, (100, 1000)) == 1   # the second core is busy
    assert auto_workers(3, 10, (100, 1000)) == 3
    with pytest.raises(ValueError, match="workers"):
        auto_workers(-1, 10, (100, 1000))


# ---------------------------------------------------------------------------- reconstruct
STACKS = {
    "tooth_coarse": lambda: CASES["tooth_coarse"].stack(),
    "y_split": lambda: CASES["y_split"].stack(),
    "annulus": lambda: CASES["annulus"].stack(),
    "random 3 labels": lambda: nested_random_stack(3, "shifted", 3),
}


@pytest.mark.parametrize("name", sorted(STACKS))
@pytest.mark.parametrize("workers", [2, 3])
def test_parallel_gives_the_serial_mesh(name, workers):  # noqa: ANN001
    st = STACKS[name]()
    before = _children()
    a = rc.reconstruct(st, verify=False, workers=1)
    b = rc.reconstruct(st, verify=False, workers=workers)
    _same(a.mesh, b.mesh)
    assert _report(a) == _report(b)
    assert (a.report["workers"], b.report["workers"]) == (1, workers)
    assert _children() <= before


@pytest.mark.parametrize("name", ["y_split", "tooth_coarse"])
def test_parallel_smoothing_gives_the_serial_mesh(name):  # noqa: ANN001
    st = STACKS[name]()
    a = rc.reconstruct(st, verify=False, workers=1, smooth=True)
    b = rc.reconstruct(st, verify=False, workers=2, smooth=True)
    assert a.report["smoothing"] == b.report["smoothing"]
    _same(a.mesh, b.mesh)


def test_a_wrong_touch_guess_is_redone(monkeypatch):  # noqa: ANN001
    """The workers start their chunks from an empty ``touch``; where the slab below
    touches the chunk's first slice, the parent redoes that chunk's slabs until a redone
    slab hands on the ``touch`` the worker had (then the worker's results stand). Here
    every upper slice vertex of a T13 counts as touched (a stand-in that makes
    ``touch`` non-empty everywhere), in the serial and the parallel run alike."""
    real_touch, real_stage = rc._touching_vertices, rc._slab_stage
    seen, calls = [], []

    def everywhere(kind, v, nA, level_upper, c2, n_b):  # noqa: ANN001, ANN202
        out = real_touch(kind, v, nA, level_upper, c2, n_b)
        out[v[kind == 1, 1:].ravel() - nA] = True
        seen.append(int(out.sum()))
        return out

    def stage(k, *args):  # noqa: ANN001, ANN002, ANN202
        calls.append(k)
        return real_stage(k, *args)

    monkeypatch.setattr(rc, "_touching_vertices", everywhere)
    monkeypatch.setattr(rc, "_slab_stage", stage)
    st = CASES["tooth_coarse"].stack()
    a = rc.reconstruct(st, verify=False, workers=1)
    assert min(seen) > 0
    n_slabs = st.n_slices - 1
    h = balanced_chunks([s["delaunay_tets"] for s in a.report["per_slab"]], 2)[1].start
    calls.clear()
    b = rc.reconstruct(st, verify=False, workers=2)
    # here: the first chunk, then some of the second redone, the rest from the worker
    assert calls == list(range(len(calls))) and h < len(calls) < n_slabs
    _same(a.mesh, b.mesh)
    assert _report(a) == _report(b)


@pytest.mark.parametrize("where", ["first", "last"])
@pytest.mark.parametrize("stage", ["_slab_stage", "delaunay_3", "classify_slice"])
def test_errors_surface_as_in_the_serial_path(monkeypatch, where, stage):  # noqa: ANN001
    st = CASES["tooth_coarse"].stack()
    n_slabs = st.n_slices - 1
    bad = 0 if where == "first" else n_slabs - 1
    real = getattr(rc, stage)

    def failing(*args):  # noqa: ANN002, ANN202
        if stage == "_slab_stage" and args[0] == bad:
            raise MeshingError(f"slab {bad}: made to fail")
        if stage == "delaunay_3" and np.min(args[0][:, 2]) == st.z[bad]:
            raise ValueError(f"slab {bad}: points are coplanar")
        if stage == "classify_slice" and args[5].z == st.z[bad]:
            raise MeshingError(f"slab {bad}: slice made to fail")
        return real(*args)

    monkeypatch.setattr(rc, stage, failing)
    errors = []
    before = _children()
    for workers in (1, 2, 3):
        with pytest.raises((MeshingError, ValueError)) as info:
            rc.reconstruct(st, verify=False, workers=workers)
        errors.append((type(info.value), str(info.value)))
    assert errors[0][1].startswith(f"slab {bad}:")
    assert errors[1] == errors[0] and errors[2] == errors[0]
    assert _children() <= before
