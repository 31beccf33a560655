"""Smoke tests of the plots: they draw what they are given, with the right geometry."""

import matplotlib

matplotlib.use("Agg")

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

from fem_jax import linear, plot, problems  # noqa: E402


def test_density_and_deformed_plots():
    p = problems.mbb_beam(12, 4)
    rho = np.random.default_rng(0).random(p.mesh.shape)
    ax = plot.plot_density(p.mesh, rho, title="rho")
    img = ax.get_images()[0]
    np.testing.assert_allclose(img.get_array(), rho)
    assert img.get_extent() == [0.0, 12.0, 0.0, 4.0]
    u, _ = linear.solve(p, jnp.asarray(rho))
    ax = plot.plot_deformed(p.mesh, u, rho, scale=2.0)
    polys = ax.collections[0].get_paths()
    assert len(polys) == int((rho > 0.5).sum())
    with pytest.raises(ValueError, match="rho"):
        plot.plot_density(p.mesh, rho.T)
