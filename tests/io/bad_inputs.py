"""Bad contour JSON documents, one per failure the issue lists, with what the error must say.

Each case: (id, document or raw text, regex the message must match, located) where
``located`` says whether the message must name a slice and a contour.
"""

from __future__ import annotations

import json

import numpy as np


def _circle(r: float, n: int = 12, cx: float = 0.0) -> list[list[float]]:
    t = np.linspace(0.0, 2.0 * np.pi, n, endpoint=False)
    return np.c_[cx + r * np.cos(t), r * np.sin(t)].tolist()


def _doc(second_slice_contours, z2: float = 2.5) -> str:
    return json.dumps({"units": "mm", "slices": [
        {"z": 0.0, "contours": [{"label": "dentin", "points": _circle(5.0)}]},
        {"z": z2, "contours": second_slice_contours},
    ]})


SQUARE = [[0, 0], [1, 0], [1, 1], [0, 1]]

CASES = [
    ("nan", _doc([{"label": "pulp", "points": [[0, 0], [1, 0], [float("nan"), 1]]}]),
     r"slice 1, z=2\.5: contour 0 \('pulp'\): point 2 is not finite: \(nan, 1", True),
    ("inf", _doc([{"label": "pulp", "points": [[0, 0], [float("inf"), 0], [0, 1]]}]),
     r"slice 1, z=2\.5: contour 0 \('pulp'\): point 1 is not finite: \(inf, 0", True),
    ("two_points", _doc([{"label": "pulp", "points": [[0, 0], [1, 0], [0, 0], [1, 0]]}]),
     r"slice 1, z=2\.5: contour 0 \('pulp'\): a contour needs at least 3 distinct points; "
     r"got 2: \(0, 0\), \(1, 0\)", True),
    ("self_intersecting", _doc([{"label": "pulp", "points": [[0, 0], [1, 1], [1, 0], [0, 1]]}]),
     r"slice 1, z=2\.5: contour 0 \('pulp'\): contour is self-intersecting at \(0\.5, 0\.5\), "
     r"near point \d \(", True),
    ("crossing", _doc([{"label": "pulp", "points": _circle(1.0)},
                       {"label": "pulp", "points": _circle(1.0, cx=1.5)}]),
     r"slice 1, z=2\.5: contour 0 \('pulp'\): contour crosses or touches contour 1 "
     r"\('pulp'\) at \(", True),
    ("touching", _doc([{"label": "pulp", "points": SQUARE},
                       {"label": "dentin", "points": [[1, 1], [2, 1], [2, 2], [1, 2]]}]),
     r"slice 1, z=2\.5: contour 0 \('pulp'\): contour crosses or touches contour 1 "
     r"\('dentin'\) at \(1, 1\)", True),
    ("same_z", _doc([{"label": "pulp", "points": SQUARE}], z2=0.0),
     r"slice 1, z=0: slices 0 and 1 are both at z=0", False),
    ("empty_stack", json.dumps({"slices": []}), r"the contour stack is empty", False),
    ("malformed", '{"slices": [{"z": 0.0, "contours": [}', r"malformed JSON at line 1", False),
    ("points_not_pairs", _doc([{"label": "pulp", "points": [[0, 0, 0], [1, 0, 0], [0, 1, 0]]}]),
     r"slice 1, z=2\.5: contour 0 \('pulp'\): slices\[1\]\.contours\[0\]\.points must be a "
     r"list of \[x, y\] number pairs; points\[0\] is \[0, 0, 0\]", True),
    ("points_strings", _doc([{"label": "pulp", "points": [[0, 0], ["1", 0], [0, 1]]}]),
     r"slice 1, z=2\.5: contour 0 \('pulp'\): slices\[1\]\.contours\[0\]\.points .* "
     r"points\[1\] is \[\"1\", 0\]", True),
    ("label_not_string", _doc([{"label": 7, "points": SQUARE}]),
     r"slice 1, z=2\.5: contour 0: slices\[1\]\.contours\[0\]\.label must be a non-empty "
     r"string; got int", True),
    ("z_not_number", json.dumps({"slices": [{"z": "0", "contours": []}]}),
     r"slice 0: slices\[0\]\.z must be a number; got str", False),
    ("slices_not_list", json.dumps({"slices": {"z": 0}}), r"'slices' must be a list; got dict",
     False),
]
