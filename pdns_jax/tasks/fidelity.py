"""The front simulated again on a finer mesh: the second fidelity of a run (``[fidelity]``).

The search evolves on ``task.nelx x task.nely``; every ``fidelity.reevaluate_every``
generations and at the end, :class:`FineEvaluation` simulates up to ``fidelity.max_designs``
designs of the feasible front again on ``final_nelx x final_nely`` (with ``final_set``'s
settings) and the run stores both values (``results.h5`` ``/fidelity``, ``docs/results.md``).
It only observes: the search's state, key and selection are untouched, so a run with a second
fidelity evolves exactly as one without.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np

from pdns_jax.design.genotype import Population
from pdns_jax.runtime import config as config_lib
from pdns_jax.search.engine import EngineState, front_mask
from pdns_jax.tasks import make_task

__all__ = ["FineEvaluation", "distinct_front", "select_front"]


def distinct_front(nodes, alive, front) -> np.ndarray:
    """``front`` (bool ``[N]``) with each design's clones (equal ``nodes [N, n_max, 4]`` and
    ``alive [N, n_max]``) left out after its first row: a clone's fine values are its
    original's."""
    nodes, alive = np.asarray(nodes), np.asarray(alive)
    rows = np.flatnonzero(front)
    keys = [nodes[i].tobytes() + alive[i].tobytes() for i in rows]
    first = {}
    for i, key in zip(rows, keys, strict=True):
        first.setdefault(key, i)
    out = np.zeros_like(np.asarray(front, bool))
    out[list(first.values())] = True
    return out


def select_front(objectives: np.ndarray, front: np.ndarray, cap: int) -> np.ndarray:
    """Indices of at most ``cap`` rows of ``front`` (bool ``[N]``), taken in turn from each
    objective's best remaining front row (``objectives [N, m]``, minimised), so every
    objective's best designs are among them; the whole front when it fits."""
    rows = np.flatnonzero(front)
    if rows.size <= cap:
        return rows
    order = [rows[np.argsort(objectives[rows, j], kind="stable")] for j in
             range(objectives.shape[1])]
    chosen, seen = [], set()
    for rank in range(rows.size):
        for j in range(len(order)):
            i = int(order[j][rank])
            if i not in seen:
                seen.add(i)
                chosen.append(i)
            if len(chosen) == cap:
                return np.sort(np.asarray(chosen))
    return np.sort(np.asarray(chosen))


class FineEvaluation:
    """Simulates designs of a run on its fine mesh, ``batch`` designs per compiled call.

    Args:
      config: the run's :class:`~pdns_jax.runtime.config.Config` (``fidelity`` enabled).
      evaluator: ``task -> (population -> Evaluation)``, the run's batched evaluation.
    """

    def __init__(self, config, evaluator):
        self.config = config_lib.fine_config(config)
        self.task = make_task(self.config)
        self.cap = config.fidelity.max_designs
        n_dev = jax.device_count()
        self.batch = math.ceil(self.cap / n_dev) * n_dev
        self._evaluate = evaluator(self.task)

    def objectives(self, population: Population) -> tuple[np.ndarray, np.ndarray]:
        """Fine objectives ``[B, m]`` and statuses ``[B]`` of ``population`` (any ``B``).

        Calls hold ``batch`` designs; the last is filled up with the bare boundary nodes of
        the population's last design (no free node alive: cheap to simulate), whose results
        are dropped.
        """
        nodes, alive = np.asarray(population.nodes), np.asarray(population.alive)
        b = nodes.shape[0]
        bare = alive[-1:] & self.task.space.fixed_mask
        values, statuses = [], []
        for start in range(0, b, self.batch):
            n = min(self.batch, b - start)
            pad = self.batch - n
            chunk = Population(
                jnp.asarray(np.concatenate([nodes[start:start + n],
                                            np.repeat(nodes[-1:], pad, 0)])),
                jnp.asarray(np.concatenate([alive[start:start + n], np.repeat(bare, pad, 0)])))
            ev = self._evaluate(chunk)
            values.append(np.asarray(ev.objectives)[:n])
            statuses.append(np.asarray(ev.status)[:n])
        m = self.task.n_objectives
        if not values:
            return np.zeros((0, m)), np.zeros(0, np.int32)
        return np.concatenate(values), np.concatenate(statuses)

    def front_rows(self, state: EngineState) -> dict:
        """The selected front designs of ``state`` (clones once) with both fidelities:
        ``{"index" [k], "coarse" [k, m], "fine" [k, m], "fine_status" [k]}`` (``index``:
        population slots)."""
        coarse = np.asarray(state.objectives)
        pop = state.genotypes.population
        front = distinct_front(pop.nodes, pop.alive, np.asarray(front_mask(state)))
        index = select_front(coarse, front, self.cap)
        chosen = Population(np.asarray(pop.nodes)[index], np.asarray(pop.alive)[index])
        fine, status = self.objectives(chosen)
        return {"index": index.astype(np.int64), "coarse": coarse[index], "fine": fine,
                "fine_status": status.astype(np.int32)}
