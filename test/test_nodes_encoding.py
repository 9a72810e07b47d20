"""estimator_node's profile messages written at their fixed CDR layout (io/cdr.ProfileWriter) are the codec's bytes."""
from __future__ import annotations

import numpy as np
import pytest

from train_track_monitor.io import cdr, messages as m


@pytest.mark.parametrize("n", [0, 1, 9, 10, 37])
@pytest.mark.parametrize("stamp", [0, 1_700_000_000_123_456_789, -1_500_000_001])
def test_profile_writer_gives_encode_rails_bytes(n, stamp):
    rng = np.random.default_rng(n)
    x, left, right, ls, rs = (rng.normal(size=n) for _ in range(5))
    w = cdr.ProfileWriter(0.7175)
    assert w.ok
    assert w.encode(stamp, x, left, right, ls, rs) == m.encode_rails(stamp, x, left, right, 0.7175, ls, rs)
    got = m.decode_profile(m.deserialize(w.encode(stamp, x, left, right, ls, rs), m.POINTCLOUD2))
    np.testing.assert_array_equal(got["z"], np.concatenate([left, right]))
    np.testing.assert_array_equal(got["y"], np.r_[np.full(n, 0.7175), np.full(n, -0.7175)])
