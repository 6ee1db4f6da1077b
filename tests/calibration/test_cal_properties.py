"""Property tests (hypothesis) of the building blocks."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from station.calibration import moving_variance, rotations
from station.calibration.accel_fit import fisher_information_accel
from station.calibration.static_detection import intervals_below


@settings(max_examples=40, deadline=None)
@given(
    seed=st.integers(0, 2**31 - 1),
    n=st.integers(1, 400),
    w=st.integers(1, 60),
    offset=st.floats(-4e4, 4e4),
    scale=st.floats(1e-3, 1e3),
)
def test_moving_variance_is_offset_free_and_scales_quadratically(seed, n, w, offset, scale) -> None:
    x = np.random.default_rng(seed).normal(size=(n, 3))
    base = moving_variance(x, w)
    assert base.shape == (n,) and np.all(base >= 0)
    np.testing.assert_allclose(
        moving_variance(x * scale + offset, w),
        base * scale**2,
        rtol=1e-6,
        atol=1e-9 * scale**2 * (1 + abs(offset) / scale) ** 2,
    )


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), lens=st.lists(st.integers(1, 70), min_size=1, max_size=12))
def test_segment_scan_last_element_is_the_segment_product(seed, lens) -> None:
    lens = np.array(lens)
    q = rotations.qexp_t(np.random.default_rng(seed).normal(size=(3, lens.sum())))
    pre = rotations.segment_prefix(q, lens)
    tot = rotations.segment_product(q, lens)
    np.testing.assert_allclose(pre[:, np.cumsum(lens) - 1], tot, atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(pre, axis=0), 1.0, atol=1e-12)


@settings(max_examples=40, deadline=None)
@given(
    seed=st.integers(0, 2**31 - 1),
    thr=st.floats(0.1, 5.0),
    w=st.integers(2, 30),
    min_len=st.integers(1, 80),
)
def test_static_intervals_are_ordered_disjoint_and_long_enough(seed, thr, w, min_len) -> None:
    mv = np.abs(np.random.default_rng(seed).normal(size=500)).cumsum() % 3.0
    starts, ends = intervals_below(mv, thr, w, min_len)
    assert np.all(ends - starts >= min_len)
    assert np.all(starts[1:] >= ends[:-1])
    # every window ending inside an interval's still run was below the threshold
    for s, e in zip(starts, ends, strict=True):
        assert np.all(mv[min(s + w - 1, e - 1) : e] < thr)


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), m=st.integers(1, 30))
def test_fisher_information_is_symmetric_positive_semidefinite(seed, m) -> None:
    rng = np.random.default_rng(seed)
    theta = np.concatenate(
        [rng.normal(0, 0.02, 3), 1 + rng.normal(0, 0.05, 3), rng.normal(0, 0.3, 3)]
    )
    dirs = rng.normal(size=(m, 3))
    info = fisher_information_accel(dirs, theta, rng.integers(1, 500, m), 0.01)
    np.testing.assert_allclose(info, info.T, rtol=1e-12, atol=1e-9 * np.abs(info).max())
    assert np.linalg.eigvalsh(info).min() > -1e-9 * np.abs(info).max()
    assert np.linalg.matrix_rank(info, tol=1e-9 * np.abs(info).max()) <= min(m, 9)
