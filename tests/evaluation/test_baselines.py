import numpy as np
import pytest

from stbeamsnet.evaluation import baselines
from stbeamsnet.evaluation.baselines import BASELINES, baseline

# two outage epochs, n = 3 past vectors each, oldest first
DVL = np.array(
    [
        [[1.0, 0.0, 0.0], [2.0, 0.0, 0.0], [3.0, 0.0, 0.0]],
        [[1.0, 2.0, 3.0], [1.0, 2.0, 3.0], [4.0, 5.0, 9.0]],
    ]
)
IMU = np.zeros((2, 100, 6))


def test_registry_has_the_three_methods():
    assert {"ma", "last", "linear"} <= set(BASELINES)


def test_moving_average_by_hand():
    np.testing.assert_allclose(BASELINES["ma"]({"imu": IMU, "dvl_past": DVL}), [[2.0, 0.0, 0.0], [2.0, 3.0, 5.0]])


def test_last_value_by_hand():
    out = BASELINES["last"]({"imu": IMU, "dvl_past": DVL})
    np.testing.assert_array_equal(out, [[3.0, 0.0, 0.0], [4.0, 5.0, 9.0]])
    out[:] = 0.0  # a copy: the input is untouched
    assert DVL[1, 2, 2] == 9.0


def test_linear_by_hand():
    # row 0 lies on a line: 4; row 1: (4 v3 + v2 - 2 v1) / 3 = [5, 6, 11]
    np.testing.assert_allclose(BASELINES["linear"]({"imu": IMU, "dvl_past": DVL}), [[4.0, 0.0, 0.0], [5.0, 6.0, 11.0]])
    # n = 2: two-point extrapolation; n = 1: the last value
    np.testing.assert_allclose(
        BASELINES["linear"]({"imu": IMU, "dvl_past": DVL[:, 1:]}), [[4.0, 0.0, 0.0], [7.0, 8.0, 15.0]]
    )
    np.testing.assert_allclose(BASELINES["linear"]({"imu": IMU, "dvl_past": DVL[:, 2:]}), DVL[:, 2])


@pytest.mark.parametrize("name", sorted(BASELINES))
def test_every_baseline_returns_one_vector_per_epoch(name):
    rng = np.random.default_rng(0)
    out = BASELINES[name]({"imu": rng.normal(size=(7, 100, 6)), "dvl_past": rng.normal(size=(7, 3, 3))})
    assert out.shape == (7, 3) and np.isfinite(out).all()


def test_bad_shapes_are_refused():
    with pytest.raises(ValueError, match=r"dvl_past must be \(N, n >= 1, 3\)"):
        BASELINES["ma"]({"imu": IMU, "dvl_past": np.zeros((2, 3))})
    with pytest.raises(ValueError, match=r"imu must be \(N=2, L, C >= 6\)"):
        BASELINES["ma"]({"imu": np.zeros((3, 100, 6)), "dvl_past": DVL})
    with pytest.raises(ValueError, match=r"imu must be \(N=2, L, C >= 6\), got \(2, 100, 5\)"):
        BASELINES["ma"]({"imu": np.zeros((2, 100, 5)), "dvl_past": DVL})


def test_a_new_method_is_added_in_one_place():
    try:

        @baseline("zero")
        def zero(batch):
            return np.zeros((len(batch["dvl_past"]), 3))

        np.testing.assert_array_equal(BASELINES["zero"]({"imu": IMU, "dvl_past": DVL}), np.zeros((2, 3)))
        with pytest.raises(ValueError, match="'zero' is already registered"):
            baseline("zero")(zero)
    finally:
        baselines.BASELINES.pop("zero", None)
