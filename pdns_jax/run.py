"""The main job: ``python -m pdns_jax.run --config FILE [--resume] [--out DIR] [--set k=v ...]``.

Runs Pareto Dominated Novelty Search on a task (a structural benchmark or the soft-gripper grasp
task, :mod:`pdns_jax.tasks`) and writes the run folder::

    DIR/config.toml      the resolved configuration
    DIR/checkpoints/N    orbax checkpoints of the engine state (every ``run.checkpoint_every``
                         generations, at the end and on Ctrl-C)
    DIR/results.h5       logged generations and the final front (``pdns_jax.results``)
    DIR/plots/*.png      hypervolume, front, gallery (``python -m pdns_jax.plot DIR``)

Each generation is one jitted call (selection, variation, sharded evaluation, competition,
truncation). Errors in the input give one line on stderr and a non-zero exit.
"""

from __future__ import annotations

import argparse
import signal
import sys
import threading
import time
from pathlib import Path
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

import pdns_jax
from pdns_jax import config as config_lib
from pdns_jax.checkpoint import Checkpointer, CheckpointError
from pdns_jax.engine import PDNS, EngineState, front_mask
from pdns_jax.genotype import Population, random_population
from pdns_jax.metrics import hypervolume
from pdns_jax.operators import GraphVariation, graph_variation
from pdns_jax.parallel import shard_batch
from pdns_jax.refine import gradient_refiner
from pdns_jax.results import ResultsWriter, load
from pdns_jax.tasks import make_task


class Tracked(NamedTuple):
    """Genotype of the engine plus the evaluation results that travel with each individual."""

    population: Population
    status: jax.Array  # [N] int32 solver status of the last evaluation
    overflow: jax.Array  # [N] int32 rasteriser truncation
    extras: Any = None  # the task's per-design extras (grasp: per-scenario histories)


def build_engine(config, task) -> PDNS:
    a = config.algorithm
    rates = {k: getattr(a, k) for k in (
        "p_crossover", "p_position", "p_w_d", "p_w_th", "p_add", "p_remove", "p_split",
        "sigma_position", "sigma_w_d", "sigma_w_th")}
    graph_var = graph_variation(task.space, GraphVariation(**rates))
    refine = gradient_refiner(task, a.gradient_steps, a.gradient_lr) if a.gradient_steps else None

    def variation(key, parents: Tracked) -> Tracked:
        children = graph_var(key, parents.population)
        if refine is not None:
            children = refine(children)
        zeros = jnp.zeros_like(parents.status)
        return Tracked(children, zeros, zeros, jax.tree_util.tree_map(jnp.zeros_like,
                                                                      parents.extras))

    return PDNS(pop_size=a.pop_size, variation=variation, n_offspring=a.n_offspring, k=a.k,
                kappa=a.kappa)


_EVALUATORS: dict = {}


def evaluator(task):
    """Jitted batched evaluation ``population -> Evaluation``, sharded over the local devices
    along the population axis. It is compiled on its own (once per batch size and task), so
    the initial population, every generation and a resume in the same process share one
    compiled simulation."""
    if task not in _EVALUATORS:
        _EVALUATORS[task] = jax.jit(lambda population: shard_batch(task.evaluate, population))
    return _EVALUATORS[task]


def _tracked(population: Population, ev) -> Tracked:
    return Tracked(population, ev.status, ev.overflow, ev.extras)


def initial_state(config, task, engine, evaluate, *, shape_only: bool = False) -> EngineState:
    """The evaluated, truncated initial population; with ``shape_only`` only its shapes and
    dtypes (``jax.ShapeDtypeStruct`` leaves, nothing evaluated: a template to restore into)."""
    key = jax.random.key(config.run.seed)
    k_pop, k_run = jax.random.split(key)
    n = config.algorithm.pop_size
    pop = random_population(k_pop, task.space, n, config.genotype.n_init)
    init = jax.jit(lambda pop, ev: engine.init_evaluated(k_run, _tracked(pop, ev), ev.objectives,
                                                         ev.descriptors, ev.constraints))
    if shape_only:
        return jax.eval_shape(init, pop, jax.eval_shape(evaluate, pop))
    return init(pop, evaluate(pop))


def generation_fn(engine: PDNS, evaluate):
    """``state -> state``: one generation (the state's key drives all randomness): jitted
    selection and variation, the jitted evaluation, jitted competition and truncation."""

    @jax.jit
    def ask(state: EngineState):
        key, k_ask = jax.random.split(jax.random.wrap_key_data(state.key))
        offspring = engine.ask(k_ask, state)
        return state._replace(key=jax.random.key_data(key)), offspring.population

    @jax.jit
    def tell(state: EngineState, population, ev) -> EngineState:
        return engine.tell(state, _tracked(population, ev), ev.objectives, ev.descriptors,
                           ev.constraints)

    def generation(state: EngineState) -> EngineState:
        state, population = ask(state)
        return tell(state, population, evaluate(population))

    return generation


def record(state: EngineState) -> dict:
    g: Tracked = state.genotypes
    return {
        "nodes": np.asarray(g.population.nodes), "alive": np.asarray(g.population.alive),
        "objectives": np.asarray(state.objectives), "descriptors": np.asarray(state.descriptors),
        "constraints": np.asarray(state.constraints), "status": np.asarray(g.status),
        "overflow": np.asarray(g.overflow),
        "fitness": np.asarray(state.fitness),
    }


def reference_point(objectives, constraints) -> np.ndarray:
    """Hypervolume reference from the initial population, robust to a few very bad designs:
    per objective, the median of the feasible values plus their distance to the best
    (``2 median - min``), plus 1e-9 of the scale so that the median design counts."""
    f = np.asarray(objectives)
    ok = np.isfinite(f).all(1) & (np.asarray(constraints) <= 0)
    f = f[ok] if ok.any() else f[np.isfinite(f).all(1)]
    if f.size == 0:
        return np.ones(np.asarray(objectives).shape[1])
    median, best = np.median(f, axis=0), f.min(0)
    return 2 * median - best + 1e-9 * np.maximum(np.abs(median), 1.0)


class Progress:
    """A one-line progress bar on stderr: generation, evaluations/s, front size, hypervolume
    (computed on the host only while the bar is shown)."""

    def __init__(self, total: int, enabled: bool, reference: np.ndarray):
        self.total, self.enabled, self.reference = total, enabled, reference
        self.start = time.perf_counter()
        self.evals0 = None

    def update(self, state: EngineState) -> None:
        if not self.enabled:
            return
        generation, n_evals = int(state.generation), int(state.n_evals)
        if self.evals0 is None:
            self.evals0, self.start = n_evals, time.perf_counter()
        rate = (n_evals - self.evals0) / max(time.perf_counter() - self.start, 1e-9)
        n_front = int(np.asarray(front_mask(state)).sum())
        hv = hypervolume(state.objectives, self.reference, state.constraints)
        width = 24
        done = int(width * generation / max(self.total, 1))
        bar = "#" * done + "-" * (width - done)
        sys.stderr.write(f"\r[{bar}] gen {generation}/{self.total}  {rate:7.1f} evals/s  "
                         f"front {n_front:4d}  HV {hv:.4g}   ")
        sys.stderr.flush()

    def close(self):
        if self.enabled:
            sys.stderr.write("\n")


def _prepare_folder(out: Path, resume: bool) -> None:
    markers = [out / "config.toml", out / "results.h5", out / "checkpoints"]
    if resume:
        if not (out / "checkpoints").is_dir():
            raise CheckpointError(f"--resume: no checkpoints in {out}")
        return
    if any(m.exists() for m in markers):
        raise FileExistsError(f"{out} holds another run; pass --resume or choose another --out")
    out.mkdir(parents=True, exist_ok=True)


class _Interrupt:
    """Ctrl-C (SIGINT) sets a flag that the generation loop checks, so the run stops between
    generations with a consistent state; a second Ctrl-C aborts at once."""

    def __init__(self):
        self.requested = False
        self._previous = None

    def __enter__(self):
        if threading.current_thread() is threading.main_thread():
            self._previous = signal.signal(signal.SIGINT, self._handle)
        return self

    def _handle(self, signum, frame):
        if self.requested:
            raise KeyboardInterrupt
        self.requested = True

    def __exit__(self, *exc):
        if self._previous is not None:
            signal.signal(signal.SIGINT, self._previous)


def run(config, out: Path, *, resume: bool = False, stop_after: int | None = None) -> Path:
    """Run (or resume) the job described by ``config`` into ``out``; returns ``out``.

    ``stop_after`` ends the run after that many generations in total (for tests), as an
    interruption would. On Ctrl-C the state of the last finished generation is checkpointed and
    logged, and ``KeyboardInterrupt`` is raised.
    """
    with _Interrupt() as interrupt:
        _prepare_folder(out, resume)
        task = make_task(config)
        if not resume:
            (out / "config.toml").write_text(config.to_toml(), encoding="utf-8")
        checkpoints = Checkpointer(out / "checkpoints")
        try:
            return _run(config, task, out, resume, stop_after, interrupt, checkpoints)
        finally:  # also on errors: an open manager leaves orbax's event loop behind
            checkpoints.close()


def _run(config, task, out, resume, stop_after, interrupt, checkpoints) -> Path:
    engine = build_engine(config, task)
    evaluate = evaluator(task)
    writer = ResultsWriter(out / "results.h5", config_toml=config.to_toml(),
                           version=pdns_jax.__version__, task=task.name,
                           n_objectives=task.n_objectives)
    if resume:
        state = checkpoints.restore(initial_state(config, task, engine, evaluate,
                                                  shape_only=True))
        writer.drop_after(int(state.generation))
        ref = np.asarray(load(out)["attrs"]["hv_reference"])
    else:
        state = initial_state(config, task, engine, evaluate)
        ref = reference_point(state.objectives, state.constraints)
        writer.set_attrs(hv_reference=ref)
    step = generation_fn(engine, evaluate)
    total = config.budget.generations if stop_after is None else min(stop_after,
                                                                     config.budget.generations)
    progress = Progress(config.budget.generations, config.run.progress, ref)

    def log(state):
        writer.append_generation(int(state.generation), int(state.n_evals), record(state))

    if not resume:
        checkpoints.save(state, 0)
        log(state)
    while int(state.generation) < total and not interrupt.requested:
        state = step(state)
        gen = int(state.generation)
        progress.update(state)
        if gen % config.run.log_every == 0 or gen == total:
            log(state)
        if gen % config.run.checkpoint_every == 0 or gen == total:
            checkpoints.save(state, gen)
    if interrupt.requested:
        progress.close()
        checkpoints.save(state, int(state.generation))
        log(state)
        print(f"interrupted: state of generation {int(state.generation)} saved in {out}; "
              "continue with --resume", file=sys.stderr)
        raise KeyboardInterrupt
    progress.close()
    if int(state.generation) >= config.budget.generations:
        finish(task, state, writer, out)
    return out


def finish(task, state: EngineState, writer: ResultsWriter, out: Path) -> None:
    """Write the final front (with density fields and the task's extras) and the plots."""
    front = np.nonzero(np.asarray(front_mask(state)))[0]
    rec = {k: v[front] for k, v in record(state).items()}
    pop = Population(jnp.asarray(rec["nodes"]), jnp.asarray(rec["alive"]))
    rho = jax.jit(jax.vmap(lambda n, a: task.design(n, a)[1]))(pop.nodes, pop.alive)
    extras = jax.tree_util.tree_map(lambda x: np.asarray(x)[front], state.genotypes.extras)
    writer.write_front(rec, np.asarray(rho), task.mesh, extras=extras,
                       objective_names=list(task.objective_names))
    from pdns_jax.plot import plot_run

    plot_run(out)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m pdns_jax.run", description=__doc__.split(
        "\n")[0])
    parser.add_argument("--config", required=True, help="TOML configuration file")
    parser.add_argument("--out", help="run folder (default: the config's run.out)")
    parser.add_argument("--resume", action="store_true", help="continue the run in --out")
    parser.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE",
                        help="override a configuration value (repeatable)")
    args = parser.parse_args(argv)
    try:
        config = config_lib.load(args.config, args.set)
        out = Path(args.out or config.run.out)
        if args.resume and (out / "config.toml").exists() and not args.set:
            config = config_lib.load(out / "config.toml")
        print(config.to_toml())
        print(f"run folder: {out}  devices: {jax.device_count()} x {jax.devices()[0].platform}")
        run(config, out, resume=args.resume)
    except KeyboardInterrupt:
        return 130
    except (config_lib.ConfigError, CheckpointError, FileExistsError, FileNotFoundError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    except OSError as err:  # disk full, permissions
        print(f"error: {err.strerror or err}: {err.filename or ''}", file=sys.stderr)
        return 1
    print(f"done: {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
