"""SIMP reference optimiser against the published values of the 88-line code and the textbook."""

import numpy as np
import pytest

from fem_jax import problems
from fem_jax.topopt import filter_matrix, simp


def test_filter_matrix_matches_the_88_line_loops():
    nelx, nely, rmin = 7, 4, 2.4
    h, hs = filter_matrix(nelx, nely, rmin)
    ref = np.zeros((nelx * nely,) * 2)
    r = int(np.ceil(rmin)) - 1
    for i1 in range(nelx):
        for j1 in range(nely):
            for i2 in range(max(i1 - r, 0), min(i1 + r + 1, nelx)):
                for j2 in range(max(j1 - r, 0), min(j1 + r + 1, nely)):
                    ref[j1 * nelx + i1, j2 * nelx + i2] = max(0.0, rmin - np.hypot(i1 - i2,
                                                                                    j1 - j2))
    np.testing.assert_allclose(h.toarray(), ref, atol=1e-15)
    np.testing.assert_allclose(hs, ref.sum(1))
    with pytest.raises(ValueError, match="rmin"):
        filter_matrix(3, 3, 0.0)


def test_mbb_top88_sensitivity_filter_published_compliance():
    """Andreassen et al. (2011), Fig. 2: MBB 60x20, V* = 0.5, rmin 2.4, ft = 1: c = 216.81."""
    res = simp(problems.mbb_beam(60, 20, volfrac=0.5), 300, rmin=2.4, filter="sensitivity")
    assert res.converged
    np.testing.assert_allclose(res.history[-1], 216.81, rtol=5e-3)
    assert abs(res.rho.mean() - 0.5) < 1e-3
    assert np.all(np.diff(res.history[:10]) < 0)  # descent from the uniform start


def test_force_inverter_textbook_value():
    """Bendsoe & Sigmund (2003) inverter 40x20, V* = 0.3, rmin 1.2, k = 0.1: u_out = -1.117."""
    res = simp(problems.force_inverter(40, 20, volfrac=0.3), 400, rmin=1.2,
               filter="sensitivity")
    assert res.converged
    np.testing.assert_allclose(res.history[-1], -1.117, rtol=5e-3)
    assert res.volume[-1] <= 0.3 + 1e-3


def test_simp_respects_passives_and_arguments():
    p = problems.compliant_gripper(20, 10)
    res = simp(p, 5, rmin=1.5)
    assert np.all(res.rho[p.passive_void] == 0.0) and np.all(res.rho[p.passive_solid] == 1.0)
    assert res.n_iter == 5 and res.history.shape == (5,) and np.all(np.isfinite(res.history))
    with pytest.raises(ValueError, match="filter"):
        simp(p, 5, filter="heaviside")


def test_mbb_top88_density_filter_published_compliance():
    """Andreassen et al. (2011), Fig. 2: MBB 60x20, V* = 0.5, rmin 2.4, ft = 2: c = 233.71."""
    res = simp(problems.mbb_beam(60, 20, volfrac=0.5), 300, rmin=2.4, filter="density")
    assert res.converged
    np.testing.assert_allclose(res.history[-1], 233.71, rtol=5e-3)
