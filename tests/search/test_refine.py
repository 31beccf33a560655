import jax
import numpy as np

from pdns_jax.design.genotype import random_population
from pdns_jax.runtime.config import load
from pdns_jax.search.refine import gradient_refiner, scalarised_loss
from pdns_jax.tasks import make_task


def test_gradient_refinement_never_worsens_and_keeps_discrete_genes():
    config = load("configs/demo.toml", ["task.nelx=20", "task.nely=8", "genotype.n_max=10",
                                        "genotype.n_init=6"])
    task = make_task(config)
    pop = random_population(jax.random.key(2), task.space, 4, 6)
    refined = jax.jit(gradient_refiner(task, steps=4, learning_rate=0.02))(pop)
    loss = jax.jit(jax.vmap(scalarised_loss(task)))
    before, after = np.asarray(loss(pop.nodes, pop.alive)), np.asarray(loss(*refined))
    assert (after <= before).all() and (after < before).any()
    np.testing.assert_array_equal(refined.alive, pop.alive)
    np.testing.assert_array_equal(refined.nodes[..., 2], pop.nodes[..., 2])  # w_d untouched
    n_fixed = task.space.n_fixed
    np.testing.assert_array_equal(refined.nodes[:, :n_fixed], pop.nodes[:, :n_fixed])
    dead = ~np.asarray(pop.alive)
    np.testing.assert_array_equal(np.asarray(refined.nodes)[dead], np.asarray(pop.nodes)[dead])
    assert (np.asarray(refined.nodes) >= 0).all() and (np.asarray(refined.nodes) <= 1).all()
