"""The adjacency structures of the ring and vertex repairs (:mod:`slicefem.meshing._repair`)
against brute-force references built from their definitions, on real slab
triangulations (two offset circles: many cocircular points, rings and open fans)."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from slicefem.meshing import _repair as rp
from slicefem.meshing._slab import delaunay_3
from slicefem.meshing.reconstruct import _split_tets


def _slab(n=24, shift=0.3, keep=1.0, seed=0):
    """Sorted tets ``(kind, v, odd)`` of the Delaunay of two circles (slices 0 and 1),
    optionally a random subset (open fans, boundary faces)."""
    t = np.linspace(0, 2 * np.pi, n, endpoint=False)
    a = np.c_[np.cos(t), np.sin(t), np.zeros(n)]
    b = np.c_[shift + 0.8 * np.cos(t + 0.1), 0.8 * np.sin(t + 0.1), np.ones(n)]
    tets = delaunay_3(np.r_[a, b])
    kind, v, odd = _split_tets(tets, n)
    sub = np.random.default_rng(seed).random(len(kind)) < keep
    return kind[sub], v[sub], odd[sub], np.r_[a, b]


def _orient(p, t):
    a, b, c, d = (p[t[c_]] for c_ in range(4))
    return np.linalg.det(np.array([b - a, c - a, d - a]))


@pytest.mark.parametrize("keep", [1.0, 0.6])
@pytest.mark.parametrize("table", [None, rp.LOWER_EDGES, rp.UPPER_EDGES])
def test_rings_match_the_geometric_rotation(keep, table):
    kind, v, odd, p = _slab(keep=keep)
    r = rp.Rings(kind, v, odd, table)
    n = r.n
    # every incidence: its parent holds its edge; edges in key order, no repeats
    a, b = r.edge_keys // n, r.edge_keys % n
    for i in range(len(r.parent)):
        e = r.edge[i]
        assert {a[e], b[e]} <= set(v[r.parent[i]].tolist())
    assert np.all(np.diff(r.edge_keys) > 0)
    # reference: incidences per (table kind, slots); the successor of (t, e) is the other
    # parent across the face (e, d) where (a, b, c, d) is positive
    tab = rp.CROSS if table is None else table
    expected = sum(int((kind == typ).sum()) * len(slots) for typ, slots in tab.items())
    assert len(r.parent) == expected
    face_of = {}
    for i in range(len(r.parent)):
        t = r.parent[i]
        e = r.edge[i]
        others = [x for x in v[t] if x not in (a[e], b[e])]
        c, d = others
        if _orient(p, [a[e], b[e], c, d]) < 0:
            c, d = d, c
        face_of.setdefault((e, c), []).append(("from", i))
        face_of.setdefault((e, d), []).append(("to", i))
    for i in range(len(r.parent)):
        if r.succ[i] >= 0:
            s = r.succ[i]
            assert r.edge[s] == r.edge[i]
            shared = set(v[r.parent[i]].tolist()) & set(v[r.parent[s]].tolist())
            assert len(shared) == 3
    n_succ = sum(1 for lst in face_of.values()
                 if sorted(x for x, _ in lst) == ["from", "to"])
    assert n_succ == int((r.succ >= 0).sum())
    # closed rings: walking the successors comes back; open fans end
    for e in range(len(r.edge_keys)):
        cyc, closed = r.cycle(e)
        assert closed == bool(r.closed[e])
        inc = np.flatnonzero(r.edge == e)
        if closed:
            assert sorted(cyc) == sorted(r.parent[inc].tolist())
        # run ends with every parent kept: none around a ring, one per chain of a fan
        assert r.runs(np.ones(len(kind), bool))[e] == (0 if closed else
                                                       int((~r.has_pred[inc]).sum()))
    if keep == 1.0 and table is None:
        # the full triangulation: every cross edge not on the hull closes its ring
        assert r.closed.sum() > 0.5 * len(r.closed)
    first = r.first_incidence()
    assert np.array_equal(first, [np.flatnonzero(r.edge == e)[0]
                                  for e in range(len(r.edge_keys))])


@pytest.mark.parametrize("keep", [1.0, 0.6])
def test_faces_vertex_stars_and_mid_faces_match_brute_force(keep):
    kind, v, odd, p = _slab(keep=keep, seed=1)
    m = len(kind)
    f = rp.Faces(v)
    by_face = {}
    for t, s in itertools.product(range(m), range(4)):
        by_face.setdefault(frozenset(np.delete(v[t], s).tolist()), []).append(4 * t + s)
    for slots in by_face.values():
        assert len(slots) <= 2
        if len(slots) == 2:
            assert f.other[slots[0]] == slots[1] and f.other[slots[1]] == slots[0]
        else:
            assert f.other[slots[0]] == -1
    assert np.all(np.diff(f.key.ravel()[f.order]) >= 0)
    # vertex stars: incidences of the contour vertices of one side, linked across faces
    contour = np.zeros(int(v.max()) + 1, bool)
    contour[::3] = True
    for upper in (False, True):
        st = rp.VertexStars(kind, v, upper, contour, f)
        ref = [(t, s) for t in range(m) for s in range(4)
               if (s >= kind[t]) == upper and contour[v[t, s]]]
        assert list(zip(st.p.tolist(), st.s.tolist())) == ref
        node = {x: i for i, x in enumerate(ref)}
        links = set()
        for slots in by_face.values():
            if len(slots) == 2:
                (t, s), (u, q) = divmod(slots[0], 4), divmod(slots[1], 4)
                for x in set(v[t].tolist()) - {v[t, s]}:
                    a = node.get((t, int(np.flatnonzero(v[t] == x)[0])))
                    b = node.get((u, int(np.flatnonzero(v[u] == x)[0])))
                    if a is not None and b is not None:
                        links.add((min(a, b), max(a, b)))
        assert set(zip(st.a.tolist(), st.b.tolist())) == links
        assert len(st.a) == len(links)
        # components of a subset: scipy on the links with both ends selected
        sel = np.random.default_rng(2).random(len(st.p)) < 0.7
        comp, idx, bad = st.split_vertices(sel)
        k = sel[st.a] & sel[st.b]
        g = coo_matrix((np.ones(int(k.sum())), (st.a[k], st.b[k])), shape=(len(sel),) * 2)
        _, ref_c = connected_components(g, directed=False)
        assert np.array_equal(comp, ref_c)
        assert np.array_equal(idx, np.flatnonzero(sel))
        per_vertex = {}
        for x in idx:
            per_vertex.setdefault(int(st.vert[x]), set()).add(int(comp[x]))
        assert bad.tolist() == sorted(x for x, c in per_vertex.items() if len(c) > 1)
    # mid faces: shared faces with vertices on both slices, in key order
    q = rp.MidFaces(kind, v, f).quad
    ref = []
    for slots in by_face.values():
        if len(slots) == 2:
            t, s = divmod(slots[0], 4)
            if not ((kind[t] == 3 and s == 3) or (kind[t] == 1 and s == 0)):
                t, u = sorted((slots[0] // 4, slots[1] // 4))
                ref.append((int(f.key[slots[0] // 4, slots[0] % 4]), t, u))
    ref.sort()
    assert np.array_equal(q, np.array([[t, m + t, m + u, u] for _, t, u in ref],
                                      np.int64).reshape(-1, 4))


@pytest.mark.parametrize("keep", [1.0, 0.6])
def test_cycles_are_the_closed_rings_walks(keep):
    kind, v, odd, _ = _slab(keep=keep)
    r = rp.Rings(kind, v, odd)
    ptr, flat = rp._cycles_nb(r.first_incidence(), r.parent, r.succ, r.closed)
    assert r.closed.any() and (keep == 1.0 or not r.closed.all())
    for e in range(len(r.edge_keys)):
        want = r.cycle(e)[0] if r.closed[e] else []
        assert flat[ptr[e]:ptr[e + 1]].tolist() == want


def _components_of(nodes, links):
    """Connected components among ``nodes`` (a set) joined by ``links`` inside it."""
    nodes = sorted(nodes)
    at = {x: i for i, x in enumerate(nodes)}
    ij = [(at[a], at[b]) for a, b in links if a in at and b in at]
    i, j = (np.array(c, np.int64) for c in zip(*ij)) if ij else (np.zeros(0, np.int64),) * 2
    g = coo_matrix((np.ones(len(i)), (i, j)), shape=(len(nodes), len(nodes)))
    return connected_components(g, directed=False)[0]


def test_link_and_ring_excess_match_their_definitions():
    """The link of a cut vertex: the ring's pieces below it and above it, each joined to
    its ring neighbours on its side and to the other piece of its parent; its excess
    counts components beyond one of every nested solid {x > t}, every region {x == r}
    (r < R) and their complements. The ring excess counts runs beyond one of {x > t}
    and {x == r} (r <= R) around a closed ring."""
    rng = np.random.default_rng(3)
    for _ in range(600):
        R = int(rng.integers(1, 4))
        n = int(rng.integers(3, 9))
        bot, top = rng.integers(0, R + 1, n), rng.integers(0, R + 1, n)
        tests = [lambda x, t=t: x > t for t in range(R)] + \
                [lambda x, r=r: x == r for r in range(1, R)]
        want = 0
        links = ([(("b", i), ("b", (i + 1) % n)) for i in range(n)]
                 + [(("t", i), ("t", (i + 1) % n)) for i in range(n)]
                 + [(("b", i), ("t", i)) for i in range(n)])
        for f in tests:
            for neg in (False, True):
                nodes = {(s, i) for s, lev in (("b", bot), ("t", top)) for i in range(n)
                         if bool(f(lev[i])) != neg}
                if nodes:
                    want += _components_of(nodes, links) - 1
        w = rp._work(n)
        got = rp._link_excess_nb(bot, top, n, R, *w[3:])
        assert got == want, (bot, top, R)
        ring = 0
        for f in [lambda x, t=t: x > t for t in range(R)] + \
                 [lambda x, r=r: x == r for r in range(1, R + 1)]:
            k = np.array([bool(f(x)) for x in bot])
            if k.any():
                ring += _components_of({i for i in range(n) if k[i]},
                                       [(i, (i + 1) % n) for i in range(n)]) - 1
        assert rp._cyc_excess_nb(bot, n, R) == ring, (bot, R)


@pytest.mark.parametrize("keep", [1.0, 0.6])
def test_level_runs_are_the_runs_of_every_level(keep):
    """One pass over the incidences gives, per nested solid ``{level > j}`` and per region
    ``{level == r}``, the runs that :meth:`Rings.runs` counts for that set alone."""
    kind, v, odd, _ = _slab(keep=keep)
    for table in (None, rp.LOWER_EDGES):
        r = rp.Rings(kind, v, odd, table)
        level = np.random.default_rng(5).integers(0, 4, len(kind))
        nested = r.level_runs(level, 3)
        regions = r.level_runs(level, 3, regions=True)
        assert nested.shape == regions.shape == (3, len(r.edge_keys))
        for j in range(3):
            assert np.array_equal(nested[j], r.runs(level > j))
            assert np.array_equal(regions[j], r.runs(level == j + 1))
        assert (nested > 1).any() and (regions > 1).any()
