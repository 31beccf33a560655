"""Hook-shaped initial designs (``genotype.hooks``): linked, within the volume limit, resting
on the symmetry wall behind the objects; a share of the initial population, the rest as the
paper draws it; clear errors where they cannot be drawn."""

import jax
import numpy as np
import pytest

from pdns_jax.run import initial_designs
from pdns_jax.runtime import config as config_lib
from pdns_jax.runtime.config import ConfigError
from pdns_jax.tasks import make_task
from pdns_jax.tasks.hooks import hook_population

GRASP_1MM = ["task.nelx=50", "task.nely=26"]


@pytest.fixture(scope="module")
def grasp():
    config = config_lib.load("configs/grasp_4obj.toml", GRASP_1MM)
    return config, make_task(config)


def test_hooks_link_f_and_s_and_rest_on_the_wall_behind_the_large_disc(grasp):
    """Every hook decodes to a linked design within the volume limit whose material reaches
    the element row next to the wall band behind the large disc (x > 46 mm, its far edge with
    the clearance), where a uniform design rarely has any."""
    config, task = grasp
    pop = hook_population(jax.random.key(4), task, 24, config.genotype.n_init)

    @jax.jit
    @jax.vmap
    def decode(nodes, alive):
        graph, rho = task.design(nodes, alive)
        return task.linked(graph.adjacency), rho

    linked, rho = (np.asarray(x) for x in decode(pop.nodes, pop.alive))
    assert linked.all()
    assert (rho.mean((1, 2)) <= config.task.volfrac).all()
    mesh = task.mesh
    row = int(round((-17.0 - mesh.y0) / mesh.hy))  # the first row the region admits
    cols = mesh.x0 + (np.arange(mesh.nelx) + 0.5) * mesh.hx > 46.0
    behind = rho[:, row, cols].max(axis=1) > 0.5
    assert behind.all()
    uniform = initial_designs(jax.random.key(4), config, task, 24)
    _, rho_u = (np.asarray(x) for x in decode(uniform.nodes, uniform.alive))
    assert (rho_u[:, row, cols].max(axis=1) > 0.5).sum() <= 6


@pytest.mark.parametrize("share, n_hooks", [(0.0, 0), (0.1, 1), (0.49, 4), (1.0, 8)])
def test_hooks_replace_the_first_share_of_the_paper_initial_population(grasp, share, n_hooks):
    config, task = grasp
    key = jax.random.key(9)
    plain = initial_designs(key, config, task, 8)
    config_h = config_lib.load("configs/grasp_4obj.toml", [*GRASP_1MM, f"genotype.hooks={share}"])
    mixed = initial_designs(key, config_h, task, 8)
    np.testing.assert_array_equal(mixed.nodes[n_hooks:], plain.nodes[n_hooks:])
    np.testing.assert_array_equal(mixed.alive[n_hooks:], plain.alive[n_hooks:])
    if n_hooks:
        hooks = hook_population(jax.random.fold_in(key, 11), task, n_hooks,
                                config.genotype.n_init)
        np.testing.assert_array_equal(mixed.nodes[:n_hooks], hooks.nodes)
        assert not np.array_equal(mixed.nodes[:n_hooks], plain.nodes[:n_hooks])


def test_hooks_are_a_grasp_setting_in_zero_to_one():
    with pytest.raises(ConfigError, match="genotype.hooks: applies to the grasp task only"):
        config_lib.load("configs/mbb.toml", ["genotype.hooks=0.5"])
    with pytest.raises(ConfigError, match="genotype.hooks"):
        config_lib.load("configs/grasp_4obj.toml", ["genotype.hooks=1.5"])


def test_no_clear_path_to_the_wall_is_a_clear_error():
    """A keep-out disc across the whole height at x = 20 mm parts F and S from the wall behind
    the objects."""
    config = config_lib.load("configs/grasp_4obj.toml",
                             [*GRASP_1MM, "grasp.keep_out=[[20.0, -5.0, 29.0]]"])
    with pytest.raises(ValueError, match="hooks: no path"):
        hook_population(jax.random.key(0), make_task(config), 4, config.genotype.n_init)
