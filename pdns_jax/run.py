"""The main job: ``python -m pdns_jax.run --config FILE [--resume] [--out DIR] [--set k=v ...]``.

Runs Pareto Dominated Novelty Search on a task (a structural benchmark or the soft-gripper grasp
task, :mod:`pdns_jax.tasks`) and writes the run folder::

    DIR/config.toml      the resolved configuration
    DIR/checkpoints/N    orbax checkpoints of the engine state (every ``run.checkpoint_every``
                         generations, at the end and on Ctrl-C)
    DIR/results.h5       logged generations and the final front (``pdns_jax.runtime.results``)
    DIR/plots/*.png      hypervolume, front, gallery (``python -m pdns_jax.plot DIR``)

Each generation is one jitted call (selection, variation, sharded evaluation, competition,
truncation). Errors in the input give one line on stderr and a non-zero exit.

Started as several processes with ``JAX_COORDINATOR_ADDRESS``, ``JAX_NUM_PROCESSES`` and
``JAX_PROCESS_ID`` set (or as a SLURM job step of several tasks), the processes join
(:mod:`pdns_jax.runtime.processes`), the evaluation is sharded over all their devices, and
process 0 alone writes the run folder (docs/distributed.md).
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import os
import signal
import sys
import threading
import time
import traceback
from pathlib import Path
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import NamedSharding, PartitionSpec

import pdns_jax
from pdns_jax.design.genotype import Population, chain_population, random_population
from pdns_jax.runtime import config as config_lib
from pdns_jax.runtime import processes
from pdns_jax.runtime.checkpoint import Checkpointer, CheckpointError
from pdns_jax.runtime.cli import ArgumentParser
from pdns_jax.runtime.parallel import design_mesh, shard_batch, use_cpu_devices
from pdns_jax.runtime.results import ResultsWriter, config_changes, load_attrs
from pdns_jax.search.engine import PDNS, EngineState, front_mask
from pdns_jax.search.metrics import HypervolumeReference
from pdns_jax.search.operators import GraphVariation, graph_variation
from pdns_jax.search.refine import gradient_refiner
from pdns_jax.tasks import make_task
from pdns_jax.tasks.fidelity import FineEvaluation
from pdns_jax.tasks.hooks import hook_population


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
    """Jitted batched evaluation ``population -> Evaluation``, sharded over all devices (of
    every process) along the population axis. It is compiled on its own (once per batch size
    and task), so the initial population, every generation and a resume in the same process
    share one compiled simulation. A task with an ``evaluation_cost`` has its designs dealt to the
    devices by that cost (:func:`~pdns_jax.runtime.parallel.shard_batch`)."""
    if task not in _EVALUATORS:
        cost = getattr(task, "evaluation_cost", None)
        # Every call sees its input on all devices alike: the initial population comes from
        # the host, the offspring from the last generation's sharded outputs, and an input
        # placed otherwise would compile the whole evaluation a second time.
        everywhere = NamedSharding(design_mesh(), PartitionSpec())
        evaluate = jax.jit(lambda population: shard_batch(
            task.evaluate, population, None if cost is None else cost(population)))
        host = lambda tree: tree  # noqa: E731
        if jax.process_count() > 1:
            # Several processes: each places the population from its host copy (all alike),
            # and the output is replicated, so that each process holds all of it.
            evaluate = jax.jit(evaluate, out_shardings=everywhere)
            host = lambda tree: jax.tree_util.tree_map(np.asarray, tree)  # noqa: E731
        _EVALUATORS[task] = lambda population: evaluate(
            jax.device_put(host(population), everywhere))
    return _EVALUATORS[task]


def _tracked(population: Population, ev) -> Tracked:
    return Tracked(population, ev.status, ev.overflow, ev.extras)


def initial_designs(key, config, task, n: int) -> Population:
    """``n`` designs drawn as ``config.genotype`` says: ``init`` (uniform, or chains), the
    first ``round(hooks n)`` of them replaced by hooks (:mod:`pdns_jax.tasks.hooks`)."""
    make = chain_population if config.genotype.init == "chains" else random_population
    pop = make(key, task.space, n, config.genotype.n_init)
    n_hooks = round(config.genotype.hooks * n)
    if n_hooks:
        hooks = hook_population(jax.random.fold_in(key, 11), task, n_hooks,
                                config.genotype.n_init)
        pop = jax.tree_util.tree_map(lambda a, b: a.at[:n_hooks].set(b), pop, hooks)
    return pop


def initial_state(config, task, engine, evaluate, *, shape_only: bool = False) -> EngineState:
    """The evaluated, truncated initial population; with ``shape_only`` only its shapes and
    dtypes (``jax.ShapeDtypeStruct`` leaves, nothing evaluated: a template to restore into)."""
    key = jax.random.key(config.run.seed)
    k_pop, k_run = jax.random.split(key)
    n = config.algorithm.pop_size
    if shape_only:  # the shapes of any draw (hooks included): nothing drawn on the host
        pop = jax.eval_shape(lambda k: random_population(k, task.space, n,
                                                         config.genotype.n_init), k_pop)
    else:
        pop = initial_designs(k_pop, config, task, n)
    init = jax.jit(lambda pop, ev: engine.init_evaluated(k_run, _tracked(pop, ev), ev.objectives,
                                                         ev.descriptors, ev.constraints))
    if shape_only:  # the task's own evaluation has the sharded one's shapes
        return jax.eval_shape(init, pop, jax.eval_shape(task.evaluate, pop))
    return init(pop, evaluate(pop))


def tell_fn(engine: PDNS):
    """Jitted ``(state, population, evaluation) -> state``: the evaluated designs join the
    competition as offspring (survivors and they, truncated to the population size); any
    batch size, such as a few designs improved outside the search."""

    @jax.jit
    def tell(state: EngineState, population, ev) -> EngineState:
        return engine.tell(state, _tracked(population, ev), ev.objectives, ev.descriptors,
                           ev.constraints)

    return tell


def generation_fn(engine: PDNS, evaluate):
    """``state -> state``: one generation (the state's key drives all randomness): jitted
    selection and variation, the jitted evaluation, jitted competition and truncation."""

    @jax.jit
    def ask(state: EngineState):
        key, k_ask = jax.random.split(jax.random.wrap_key_data(state.key))
        offspring = engine.ask(k_ask, state)
        return state._replace(key=jax.random.key_data(key)), offspring.population

    tell = tell_fn(engine)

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


def _clock(seconds: float) -> str:
    seconds = int(round(seconds))
    return f"{seconds // 3600}:{seconds // 60 % 60:02d}:{seconds % 60:02d}"


class Progress:
    """Progress on stderr: generation, evaluations/s, front size, hypervolume (computed on the
    host only when shown), elapsed time and ETA. On a terminal a bar redrawn each generation;
    otherwise (a log file, CI) one plain line every ``total // 20`` generations or every minute.
    The first generation after a start or resume includes compiling the evaluation, so its line
    says so; later lines count throughput and ETA from the end of that generation."""

    def __init__(self, total: int, enabled: bool, reference: HypervolumeReference,
                 state: EngineState, stream=None, start: float | None = None):
        self.total, self.enabled, self.reference = total, enabled, reference
        self.stream = stream or sys.stderr
        self.tty = self.stream.isatty()
        self.every = 1 if self.tty else max(1, total // 20)
        self.last_line = time.perf_counter()
        self.start = self.last_line if start is None else start  # elapsed counts the whole job
        self.mark = (self.start, int(state.n_evals), int(state.generation))
        self.first = True  # the next generation is the first since the start

    def update(self, state: EngineState) -> None:
        if not self.enabled:
            return
        generation, now = int(state.generation), time.perf_counter()
        t0, evals0, gen0 = self.mark
        first, self.first = self.first, False
        if first:  # from here on, throughput without compilation
            self.mark = (now, int(state.n_evals), generation)
        due = generation % self.every == 0 or generation == self.total
        if not (self.tty or first or due or now - self.last_line >= 60):
            return
        self.last_line = now
        span = max(now - t0, 1e-9)
        rate = (int(state.n_evals) - evals0) / span
        eta = (self.total - generation) * span / max(generation - gen0, 1)
        n_front = int(np.asarray(front_mask(state)).sum())
        hv = self.reference(state.objectives, state.constraints)
        note = " (first generation, compile included)" if first else ""
        text = (f"gen {generation}/{self.total}  {rate:7.1f} evals/s{note}  front {n_front:4d}"
                f"  HV {hv:.4g}  elapsed {_clock(now - self.start)}  ETA {_clock(eta)}")
        if self.tty:
            width = 24
            done = int(width * generation / max(self.total, 1))
            self.stream.write(f"\r[{'#' * done}{'-' * (width - done)}] {text}   ")
        else:
            self.stream.write(text + "\n")
        self.stream.flush()

    def close(self):
        if self.enabled and self.tty:
            self.stream.write("\n")


class Stages:
    """One line on stderr when a part of the job outside the generations starts (start-up and
    compile, the initial population, the final front and plots) and one when it ends, with the
    time it took and the job's elapsed time (the generations' lines count from the same
    start)."""

    def __init__(self, enabled: bool, stream=None):
        self.enabled, self.stream = enabled, stream or sys.stderr
        self.start = time.perf_counter()

    @contextlib.contextmanager
    def __call__(self, what: str):
        t = time.perf_counter()
        self._say(f"{what} ...")
        yield
        now = time.perf_counter()
        self._say(f"{what}: done in {_clock(now - t)}  elapsed {_clock(now - self.start)}")

    def _say(self, text: str) -> None:
        if self.enabled:
            self.stream.write(text + "\n")
            self.stream.flush()


# Exit codes of ``python -m pdns_jax.run`` (README): one per class of failure.
EXIT_OK, EXIT_IO, EXIT_CONFIG, EXIT_RUN_FOLDER, EXIT_CHECKPOINT, EXIT_PROCESSES = 0, 1, 2, 3, 4, 5
EXIT_INTERRUPTED = 130


class RunFolderError(Exception):
    """The run folder cannot hold this run: another run is there, it is a file, or there is
    nothing to resume."""


def _has_checkpoint(out: Path) -> bool:
    return any(p.name.isdigit() for p in (out / "checkpoints").glob("*"))


def _started(out: Path) -> bool:
    """Whether ``out`` holds a run that logged its initial population (a start killed before
    that left nothing to keep, and is started again)."""
    return (out / "results.h5").exists() or _has_checkpoint(out)


def _prepare_folder(out: Path, resume: bool) -> None:
    if out.exists() and not out.is_dir():
        raise RunFolderError(f"--out {out} is a file, not a folder")
    parent = next((p for p in out.parents if p.exists()), None)
    if parent is not None and not parent.is_dir():
        raise RunFolderError(f"cannot create the run folder {out}: {parent} is a file")
    if resume:
        if not _started(out):
            raise RunFolderError(f"--resume: {out} holds no started run (no results.h5, no "
                                 "checkpoint): nothing to resume; start it without --resume")
        for marker in ("config.toml", "results.h5"):
            if not (out / marker).exists():
                raise RunFolderError(f"--resume: {out} has no {marker}: nothing to resume")
        if not _has_checkpoint(out):
            raise RunFolderError(f"--resume: {out}/checkpoints holds no checkpoint: nothing "
                                 "to resume")
        return
    if _started(out):
        raise RunFolderError(f"{out} holds another run; pass --resume or choose another --out")
    out.mkdir(parents=True, exist_ok=True)


class _FolderLock:
    """An exclusive lock on ``DIR/.lock`` for the whole run, so that a second process (a resume
    started while the run goes on) is refused instead of replacing the file the run writes."""

    def __init__(self, out: Path):
        self.path = out / ".lock"

    def __enter__(self):
        self.handle = open(self.path, "a")
        try:
            fcntl.flock(self.handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            self.handle.close()
            raise RunFolderError(f"another process is running in {self.path.parent}") from None
        return self

    def __exit__(self, *exc):
        fcntl.flock(self.handle, fcntl.LOCK_UN)
        self.handle.close()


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

    On resume ``config`` may differ from the run folder's ``config.toml`` only in
    :data:`pdns_jax.runtime.config.RESUMABLE` settings (else
    :class:`~pdns_jax.runtime.config.ConfigError`);
    such changes are applied, printed, stored in ``config.toml`` and recorded in the results
    with the generation they took effect. ``stop_after`` ends the run after that many
    generations in total (for tests), as an interruption would. On Ctrl-C the state of the last
    finished generation is checkpointed and logged, and ``KeyboardInterrupt`` is raised.

    Every process of a multi-process run calls this alike; the primary alone prepares, locks
    and writes the folder (but for the checkpoints, which all save together).
    """
    with _Interrupt() as interrupt, contextlib.ExitStack() as held:
        def claim():
            _prepare_folder(out, resume)
            held.enter_context(_FolderLock(out))

        processes.on_primary(claim, failure)
        return _locked_run(config, out, resume, stop_after, interrupt)


class _ResultsFile:
    """The run's results file, open on the primary only (``writer``, None elsewhere): every
    process calls :meth:`do` at the same points, the primary does the work, and every process
    sees its outcome (:func:`~pdns_jax.runtime.processes.on_primary`)."""

    def __init__(self):
        self.writer: ResultsWriter | None = None

    def do(self, fn):
        """``fn(writer)`` on the primary; returns its result (None, a bool or an int)."""
        return processes.on_primary(lambda: fn(self.writer), failure)

    def close(self) -> None:
        if self.writer is not None:
            self.writer.close()


def _host(state: EngineState) -> EngineState:
    """What the host side of a run (logging, progress, the final front) reads: with several
    processes a host copy of the state, so that nothing there starts a computation over every
    process's devices; with one the state itself."""
    if jax.process_count() == 1:
        return state
    return jax.tree_util.tree_map(np.asarray, state)


def _locked_run(config, out, resume, stop_after, interrupt) -> Path:
    stages = Stages(config.run.progress and processes.is_primary())
    changes = []
    if resume:
        changes = config_lib.resume_changes(config_lib.load(out / "config.toml"), config)
    task = make_task(config)
    checkpoints = Checkpointer(out / "checkpoints", describe=failure)
    engine, results = build_engine(config, task), _ResultsFile()
    try:
        if not resume:
            def write_config(_):
                (out / "config.toml").write_text(config.to_toml(), encoding="utf-8")
            results.do(write_config)
        state = _start(config, task, engine, out, resume, changes, checkpoints, results,
                       stages)
        return _loop(config, task, engine, state, out, stop_after, interrupt, checkpoints,
                     results, stages)
    finally:  # also on errors: an open manager leaves orbax's event loop behind
        checkpoints.close()
        results.close()


def _start(config, task, engine, out, resume, changes, checkpoints, results, stages):
    """The state to run from (the evaluated initial population or the latest checkpoint),
    with the results file open."""
    evaluate = evaluator(task)
    if not resume:
        with stages(f"initial population: evaluating {config.algorithm.pop_size} designs "
                    "(compile included)"):
            state = jax.block_until_ready(initial_state(config, task, engine, evaluate))
        attrs = {"config": config.to_toml(), "version": pdns_jax.__version__, "task": task.name,
                 "n_objectives": task.n_objectives, **task.hv_reference.attrs(),
                 "config_changes": "[]"}
        host = _host(state)

        def create(_):
            results.writer = ResultsWriter(out / "results.h5", attrs=attrs,
                                           template=record(host))

        results.do(create)
        checkpoints.save(state, 0)
        results.do(lambda w: w.append_generation(0, int(host.n_evals), record(host)))
        return state
    state = checkpoints.restore(initial_state(config, task, engine, evaluate, shape_only=True))
    generation, host = int(state.generation), _host(state)

    def reopen(_):  # every process has read config.toml before this (a collective)
        recorded = config_changes(load_attrs(out / "results.h5"))
        recorded += [{"generation": generation, "key": k, "old": was, "new": now}
                     for k, was, now in changes]
        results.writer = ResultsWriter(
            out / "results.h5", template=record(host), keep_through=generation,
            attrs={"config": config.to_toml(), "config_changes": json.dumps(recorded)})

    results.do(reopen)

    def catch_up(writer):
        if writer.last_generation != generation:  # the checkpoint's generation was not logged
            writer.append_generation(generation, int(host.n_evals), record(host))
        if changes:
            (out / "config.toml").write_text(config.to_toml(), encoding="utf-8")

    results.do(catch_up)
    if processes.is_primary():
        for key, was, now in changes:
            print(f"resume: {key} = {config_lib.toml_value(now)} (was "
                  f"{config_lib.toml_value(was)}) from generation {generation}",
                  file=sys.stderr)
    return state


def _loop(config, task, engine, state, out, stop_after, interrupt, checkpoints, results,
          stages) -> Path:
    step = generation_fn(engine, evaluator(task))
    total = config.budget.generations if stop_after is None else min(stop_after,
                                                                     config.budget.generations)
    progress = Progress(config.budget.generations, config.run.progress and processes.is_primary(),
                        task.hv_reference, _host(state), start=stages.start)

    logged = int(state.generation)  # the starting state is in the results already

    def log(host):
        nonlocal logged
        logged = int(host.generation)
        results.do(lambda w: w.append_generation(logged, int(host.n_evals), record(host)))

    fine = FineEvaluation(config, evaluator) if config.fidelity.enabled else None
    every = config.fidelity.reevaluate_every
    stop = processes.any_process(interrupt.requested)
    while int(state.generation) < total and not stop:
        state = step(state)
        host, gen = _host(state), int(state.generation)
        progress.update(host)
        due = fine is not None and every and gen % every == 0
        if gen % config.run.log_every == 0 or gen == total or due:
            log(host)  # a re-evaluated generation is logged: /fidelity's slots refer to it
        if due:
            # before the checkpoint: a resume from it never lacks this generation's rows
            reevaluate(fine, host, results, stages)
        if gen % config.run.checkpoint_every == 0 or gen == total:
            checkpoints.save(state, gen)
        stop = processes.any_process(interrupt.requested)
    progress.close()
    host = _host(state)
    if stop:
        checkpoints.save(state, int(host.generation))
        if logged != int(host.generation):
            log(host)
        if processes.is_primary():
            print(f"interrupted: state of generation {int(host.generation)} saved in {out}; "
                  "continue with --resume", file=sys.stderr)
        raise processes.agreed(KeyboardInterrupt())
    if int(host.generation) >= config.budget.generations:
        rows = None
        if fine is not None and not results.do(
                lambda w: w.fidelity_generation == int(host.generation)):
            rows = reevaluate(fine, host, results, stages)
        results.do(lambda w: finish(task, host, w, out, stages, fine_rows=(
            None if fine is None else rows if rows is not None else w.fidelity_rows())))
    return out


def reevaluate(fine: FineEvaluation, state: EngineState, results: _ResultsFile,
               stages: Stages) -> dict:
    """Simulate the (host) state's front again on the fine mesh (every process) and append
    it to the results."""
    n_front = int(np.asarray(front_mask(state)).sum())
    with stages(f"generation {int(state.generation)}: up to {fine.cap} distinct of {n_front} "
                f"front designs on the fine mesh ({fine.config.task.nelx} x "
                f"{fine.config.task.nely})"):
        rows = fine.front_rows(state)
    results.do(lambda w: w.append_fidelity(int(state.generation), rows))
    return rows


def finish(task, state: EngineState, writer: ResultsWriter, out: Path,
           stages: Stages | None = None, fine_rows: dict | None = None) -> None:
    """Write the final front (with density fields, the task's extras and, with ``fine_rows``
    of its last re-evaluation, the fine mesh's objectives) and the plots."""
    stages = stages or Stages(False)
    front = np.nonzero(np.asarray(front_mask(state)))[0]
    rec = {k: v[front] for k, v in record(state).items()}
    pop = Population(jnp.asarray(rec["nodes"]), jnp.asarray(rec["alive"]))
    rho = jax.jit(jax.vmap(lambda n, a: task.design(n, a)[1]))(pop.nodes, pop.alive)
    extras = jax.tree_util.tree_map(lambda x: np.asarray(x)[front], state.genotypes.extras)
    fine = None
    if fine_rows is not None:  # by genotype: a clone shares its original's fine values
        nodes, alive = np.asarray(state.genotypes.population.nodes), np.asarray(
            state.genotypes.population.alive)
        at = {nodes[i].tobytes() + alive[i].tobytes(): r
              for r, i in enumerate(fine_rows["index"])}
        fine = {"objectives_fine": np.full((front.size, task.n_objectives), np.nan),
                "fine_status": np.full(front.size, -1, np.int32)}
        for k in range(front.size):
            r = at.get(rec["nodes"][k].tobytes() + rec["alive"][k].tobytes())
            if r is not None:
                fine["objectives_fine"][k] = fine_rows["fine"][r]
                fine["fine_status"][k] = fine_rows["fine_status"][r]
    writer.write_front(rec, np.asarray(rho), task.mesh, extras=extras,
                       objective_names=list(task.objective_names), fine=fine)
    from pdns_jax.analysis.plot import plot_run

    frames = " (the best design per objective simulated again for its frames)" if (
        task.name == "grasp") else ""
    with stages(f"final front of {front.size} designs: plots{frames}"):
        plot_run(out)


def failure(err: BaseException) -> tuple[int, str] | None:
    """How ``err`` ends the job: ``(exit code, line for stderr)`` (an empty line: nothing to
    add), or None for an error that is a defect (it propagates with its traceback). In a run
    of several processes every error ends the job: a defect, or the failed collective of a
    process whose partner stopped, is :data:`EXIT_PROCESSES` with its traceback printed."""
    if isinstance(err, KeyboardInterrupt):
        return EXIT_INTERRUPTED, ""
    if isinstance(err, processes.RelayedFailure):
        return err.code, err.line
    if isinstance(err, processes.ProcessError):
        return EXIT_PROCESSES, f"error: {err}"
    for kind, code in ((config_lib.ConfigError, EXIT_CONFIG), (RunFolderError, EXIT_RUN_FOLDER),
                       (CheckpointError, EXIT_CHECKPOINT)):
        if isinstance(err, kind):
            return code, f"error: {err}"
    if isinstance(err, OSError):  # disk full, permissions, an unreadable results file
        where = f": {err.filename}" if err.filename else ""
        return EXIT_IO, f"error: {err.strerror or err}{where}"
    if jax.distributed.is_initialized():  # a stopped process fails the others' collectives
        first = str(err).splitlines()[0] if str(err) else ""
        return EXIT_PROCESSES, (f"error: process {jax.process_index()} of "
                                f"{jax.process_count()}: the run stopped ({type(err).__name__}: "
                                f"{first}); another process may have ended; once every process "
                                "has ended, continue with --resume")
    return None


def _ends_every_process(err: BaseException) -> bool:
    """Whether every process of the run ends with ``err`` at the same point: agreed through
    the processes, or met alike by all (the configuration, the run folder, a checkpoint)."""
    return processes.is_agreed(err) or isinstance(
        err, (config_lib.ConfigError, RunFolderError, CheckpointError, processes.ProcessError))


def main(argv=None) -> int:
    parser = ArgumentParser(prog="python -m pdns_jax.run", description=__doc__.split(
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
        use_cpu_devices(config.run.cpu_devices)
        n_processes = processes.join()
        if processes.is_primary():
            print(config.to_toml())
            over = f" in {n_processes} processes" if n_processes > 1 else ""
            print(f"run folder: {out}  devices: {jax.device_count()} x "
                  f"{jax.devices()[0].platform}{over}")
        run(config, out, resume=args.resume)
    except BaseException as err:  # noqa: BLE001 - what failure() does not know propagates
        described = failure(err)
        if described is None:
            raise
        code, line = described
        if code == EXIT_PROCESSES and not _ends_every_process(err):
            traceback.print_exc()
        if line:
            print(line, file=sys.stderr)
        if jax.distributed.is_initialized() and not _ends_every_process(err):
            # This process alone fails: without JAX's shutdown barrier, which would wait for
            # the others (in a collective with this one, or gone) and then abort, so their
            # next collective fails at once and each ends with its code. (All alive and
            # ending alike, they pass the barrier: process 0, which holds JAX's coordination
            # service, must not leave before the others.)
            sys.stdout.flush()
            sys.stderr.flush()
            os._exit(code)
        return code
    if processes.is_primary():
        print(f"done: {out}")
    return EXIT_OK


if __name__ == "__main__":
    sys.exit(main())
