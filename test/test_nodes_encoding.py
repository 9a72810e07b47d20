"""The profile message as the node and ``estimate`` write it (``messages.encode_rails``, its points
written in place) is ``encode_profile``'s bytes on the two rails' columns joined (``encode_cloud``'s
bytes are the type store's: test_bags)."""
from __future__ import annotations

import numpy as np
import pytest

from train_track_monitor.io import messages as m


@pytest.mark.parametrize("n", [0, 1, 9, 10, 37])
@pytest.mark.parametrize("stamp", [0, 1_700_000_000_123_456_789, -1_500_000_001])
@pytest.mark.parametrize("sigma", [True, False])
@pytest.mark.parametrize("valid", [True, False])
def test_encode_rails_gives_encode_profile_bytes(n, stamp, sigma, valid):
    rng = np.random.default_rng(n)
    x, left, right, ls, rs = (rng.normal(size=n) for _ in range(5))
    ok = rng.random(n) > 0.3 if valid else None
    got = m.encode_rails(stamp, x, left, right, 0.7175, *((ls, rs) if sigma else (None, None)), ok)
    zeros = np.zeros(n)
    want = m.encode_profile(stamp, np.r_[x, x], np.r_[np.full(n, 0.7175), np.full(n, -0.7175)], np.r_[left, right],
                            np.r_[ls, rs] if sigma else np.r_[zeros, zeros], None if ok is None else np.r_[ok, ok])
    assert got == want
    back = m.decode_profile(m.deserialize(got, m.POINTCLOUD2))
    np.testing.assert_array_equal(back["z"], np.concatenate([left, right]))
    np.testing.assert_array_equal(back["valid"], np.r_[ok, ok] if valid else np.ones(2 * n, bool))
