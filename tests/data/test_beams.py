import numpy as np

from stbeamsnet.data.beams import NoiseConfig, beam_matrix, beam_velocities, least_squares_velocity, unit_under_test


def test_beam_geometry_is_the_x_configuration():
    H = beam_matrix(20.0)
    s, c = np.sin(np.deg2rad(20.0)), np.cos(np.deg2rad(20.0))
    r = np.sqrt(0.5)
    np.testing.assert_allclose(H[0], [r * s, r * s, c])
    np.testing.assert_allclose(H[1], [-r * s, r * s, c])
    np.testing.assert_allclose(H[2], [-r * s, -r * s, c])
    np.testing.assert_allclose(H[3], [r * s, -r * s, c])
    np.testing.assert_allclose(np.linalg.norm(H, axis=1), 1.0)


def test_least_squares_inverts_the_beams():
    v = np.array([[1.9, -0.3, 0.05], [0.0, 0.0, 0.0], [2.2, 0.4, -0.1]])
    np.testing.assert_allclose(least_squares_velocity(beam_velocities(v, 20.0), 20.0), v, atol=1e-12)


def test_noise_terms_act_as_parameters():
    v = np.tile([2.0, 0.3, 0.02], (20000, 1))
    clean = unit_under_test(v, NoiseConfig(scale_factor=0, bias_mps=0, std_mps=0), np.random.default_rng(0))
    np.testing.assert_allclose(clean, v, atol=1e-12)
    scaled = unit_under_test(v[:1], NoiseConfig(scale_factor=0.007, bias_mps=0, std_mps=0), np.random.default_rng(0))
    np.testing.assert_allclose(scaled, v[:1] * 1.007, atol=1e-12)
    # A common bias b on all four beams is a vertical velocity b / cos(theta).
    biased = unit_under_test(v[:1], NoiseConfig(scale_factor=0, bias_mps=0.01, std_mps=0), np.random.default_rng(0))
    np.testing.assert_allclose(biased - v[:1], [[0, 0, 0.01 / np.cos(np.deg2rad(20))]], atol=1e-12)
    noisy = unit_under_test(v, NoiseConfig(scale_factor=0, bias_mps=0, std_mps=0.042), np.random.default_rng(1))
    # LS of four beams: var(v_x) = sigma^2 / (4 * 0.5 * sin^2 theta), var(v_z) = sigma^2 / (4 cos^2 theta).
    s, c = np.sin(np.deg2rad(20)), np.cos(np.deg2rad(20))
    np.testing.assert_allclose(
        (noisy - v).std(axis=0), [0.042 / np.sqrt(2) / s, 0.042 / np.sqrt(2) / s, 0.042 / 2 / c], rtol=0.03
    )


def test_same_generator_seed_same_noise():
    v = np.ones((10, 3))
    a = unit_under_test(v, NoiseConfig(), np.random.default_rng(5))
    b = unit_under_test(v, NoiseConfig(), np.random.default_rng(5))
    assert np.array_equal(a, b)
    assert not np.array_equal(a, unit_under_test(v, NoiseConfig(), np.random.default_rng(6)))
