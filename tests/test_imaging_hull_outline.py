"""The hull's outline and its description read back (ppnn.imaging.hull: ``Hull.outline_mm``, ``from_json_dict``)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from ppnn.core.errors import PPNNError
from ppnn.imaging.hull import Hull, phantom_hull
from ppnn.sim.voxel_phantom import load_phantom


def test_ellipse_outline_lies_on_the_ellipse_and_is_closed() -> None:
    ell = Hull("ellipse", (5.0, 100.0), (20.0, 10.0))
    pts = ell.outline_mm(65)
    assert pts.shape == (65, 2)
    np.testing.assert_array_equal(pts[0], pts[-1])
    np.testing.assert_allclose(((pts[:, 0] - 5.0) / 20.0) ** 2 + ((pts[:, 1] - 100.0) / 10.0) ** 2, 1.0, atol=1e-12)
    # the extremes are the semi-axes: x from -15 to 25, z from 90 to 110 (65 points: every quarter turn on the grid)
    assert (pts[:, 0].min(), pts[:, 0].max()) == pytest.approx((-15.0, 25.0))
    assert (pts[:, 1].min(), pts[:, 1].max()) == pytest.approx((90.0, 110.0))
    with pytest.raises(PPNNError, match="n_points"):
        ell.outline_mm(3)


def test_polygon_outline_is_its_vertices_closed() -> None:
    sq = np.array([[-1.0, -2.0], [3.0, -2.0], [3.0, 4.0], [-1.0, 4.0]])
    pts = Hull("polygon", vertices_mm=sq).outline_mm()
    np.testing.assert_array_equal(pts, np.concatenate([sq, sq[:1]]))


def test_from_json_dict_reads_back_what_the_images_record() -> None:
    for hull in (phantom_hull(load_phantom("ctp404-air")),
                 Hull("polygon", vertices_mm=np.array([[0.0, 0.0], [2.0, 0.0], [1.0, 3.0]]), source="t")):
        d = json.loads(json.dumps({"mode": "known", **hull.to_json_dict()}))  # as in an image's meta["hull"]
        back = Hull.from_json_dict(d)
        assert back.kind == hull.kind and back.source == hull.source
        np.testing.assert_allclose(back.outline_mm(), hull.outline_mm(), atol=1e-6)
    # ctp404-air: the 75 mm body, centred on the rotation axis
    pts = phantom_hull(load_phantom("ctp404-air")).outline_mm()
    ph = load_phantom("ctp404-air")
    r = np.hypot(pts[:, 0] - ph.rotation_center_mm[0], pts[:, 1] - ph.rotation_center_mm[1])
    np.testing.assert_allclose(r, 75.0, atol=1e-9)
    with pytest.raises(PPNNError, match="not a hull description"):
        Hull.from_json_dict({"kind": "ellipse", "center_mm": [0, 0]})
    with pytest.raises(PPNNError, match="kind"):
        Hull.from_json_dict({"kind": "blob"})
