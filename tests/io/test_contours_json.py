"""Contour JSON: exact round trip (examples and a property test) and located errors."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from slicefem import ContourError, ContourStack, InputError, phantoms
from slicefem.io import read_contours, write_contours

sys.path.insert(0, str(Path(__file__).parent))
from bad_inputs import CASES  # noqa: E402


def assert_same_stack(a: ContourStack, b: ContourStack) -> None:
    assert a.labels == b.labels and a.units == b.units and a.n_slices == b.n_slices
    for sa, sb in zip(a.slices, b.slices):
        assert sa.z == sb.z and sa.labels == sb.labels
        assert len(sa.loops) == len(sb.loops)
        for la, lb in zip(sa.loops, sb.loops):
            assert la.dtype == lb.dtype and np.array_equal(la, lb)  # bit-exact
        for name in ("parent", "depth", "fill"):
            assert np.array_equal(getattr(sa, name), getattr(sb, name))


@pytest.mark.parametrize("name", ["tooth", "hollow_cylinder", "torus_standing"])
def test_phantom_round_trip_is_exact(name, tmp_path):
    stack = phantoms.get(name).stack()
    out = write_contours(stack, tmp_path / "s.json")
    back = read_contours(out)
    assert_same_stack(stack, back)
    # and the second write is byte-identical
    again = write_contours(back, tmp_path / "t.json")
    assert out.read_bytes() == again.read_bytes()


def test_awkward_floats_survive(tmp_path):
    t = np.linspace(0.0, 2 * np.pi, 13, endpoint=False)
    loop = np.c_[np.cos(t), np.sin(t)] / 3 + [1e5 / 7, 2 / 3]  # no short decimal form
    tiny = np.array([[0.0, 0.0], [1e-150, 0.0], [1e-150, 1e-150], [5e-324, 1e-150]])
    stack = ContourStack.from_arrays([np.nextafter(1.0, 2.0), -1e-17], [[loop], [tiny]])
    back = read_contours(write_contours(stack, tmp_path / "f.json"))
    assert_same_stack(stack, back)


def test_free_orientation_order_and_defaults(tmp_path):
    doc = {"slices": [
        {"z": 2.0, "contours": [{"points": [[0, 0], [0, 1], [1, 1], [1, 0], [0, 0]]}]},
        {"z": 1.0, "contours": [{"points": [[0, 0], [1, 0], [1, 1], [0, 1]]}]},
    ]}
    p = tmp_path / "d.json"
    p.write_text(json.dumps(doc))
    st_ = read_contours(p)
    assert st_.labels == ("solid",) and st_.units == "mm" and st_.z.tolist() == [1.0, 2.0]
    np.testing.assert_allclose(st_.areas()[:, 0], 1.0)
    for s in st_.slices:
        assert len(s.loops[0]) == 4


def test_label_selection(tmp_path):
    stack = phantoms.get("tooth").stack()
    p = write_contours(stack, tmp_path / "t.json")
    sub = read_contours(p, labels="dentin,pulp")
    assert sub.labels == ("dentin", "pulp")
    assert sub.n_contours == sum(lab != "enamel" for s in stack.slices for lab in s.labels)
    with pytest.raises(InputError, match="unknown labels"):
        read_contours(p, labels="bone")


@pytest.mark.parametrize(("case", "text", "match", "located"), CASES, ids=[c[0] for c in CASES])
def test_bad_input_messages(tmp_path, case, text, match, located):
    p = tmp_path / f"{case}.json"
    p.write_text(text)
    with pytest.raises(InputError, match=match) as info:
        read_contours(p)
    msg = str(info.value)
    assert msg.startswith(str(p))
    if located:
        assert isinstance(info.value, ContourError)
        assert info.value.slice_index is not None and info.value.contour_index is not None


def test_write_refuses_other_suffixes(tmp_path):
    with pytest.raises(InputError, match=r"\.json"):
        write_contours(phantoms.get("cylinder").stack(), tmp_path / "x.txt")
    assert not (tmp_path / "x.txt").exists()


# ---------------------------------------------------------------------------- property test
@st.composite
def nested_star_stacks(draw):
    """Random valid stacks: per slice, groups of nested star-shaped contours."""
    n_slices = draw(st.integers(1, 4))
    zs = draw(st.lists(st.floats(-1e4, 1e4, allow_nan=False), min_size=n_slices,
                       max_size=n_slices, unique=True))
    pool = ["solid", "enamel", "dentin", "pulp"]
    contours, labels = [], []
    for _ in range(n_slices):
        groups = draw(st.integers(1, 2))
        loops, labs = [], []
        right = 0.0
        for _ in range(groups):
            base = draw(st.floats(0.5, 50.0))
            cx = right + 1.2 * base  # groups side by side, apart
            right = cx + 1.2 * base
            depth = draw(st.integers(1, 3))
            n_pts = draw(st.integers(3, 40))
            amp = draw(st.lists(st.floats(0.0, 0.05), min_size=3, max_size=3))
            phase = draw(st.floats(0.0, 6.3))
            t = phase + 2 * np.pi * np.arange(n_pts) / n_pts
            wobble = 1.0 + sum(a * np.cos((k + 2) * t) for k, a in enumerate(amp))
            for d in range(depth):
                r = base * (0.55**d) * wobble  # 0.55 * 1.15 < 0.85: nested, never touching
                loop = np.c_[cx + r * np.cos(t), r * np.sin(t)]
                if draw(st.booleans()):
                    loop = loop[::-1]
                loops.append(loop)
                labs.append(draw(st.sampled_from(pool)))
        contours.append(loops)
        labels.append(labs)
    return zs, contours, labels


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow,
                                                                  HealthCheck.function_scoped_fixture])
@given(data=nested_star_stacks())
def test_random_nested_star_stacks_round_trip(tmp_path, data):
    zs, contours, labels = data
    stack = ContourStack.from_arrays(zs, contours, labels)
    back = read_contours(write_contours(stack, tmp_path / "h.json"))
    assert_same_stack(stack, back)
    # the region map survives too
    s, r = stack.slices[0], back.slices[0]
    pts = np.concatenate(s.loops).mean(axis=0)
    assert s.region_at(pts[0], pts[1]) == r.region_at(pts[0], pts[1])
