"""Structural tasks: a linear-FEM benchmark seen as a graph design problem.

A :class:`StructuralTask` binds a problem of ``fem_jax.problems`` (mesh, supports, loads,
springs, volume fraction) to a graph design space whose boundary-condition nodes sit where the
problem loads and supports the structure, and gives the batched evaluation the engine calls:
genotypes → graph → element densities → linear FEM → objectives, descriptors, constraint.

Constraint (feasible when <= 0): the volume fraction minus the limit for designs whose graph
links all boundary-condition nodes, whose densities are exact (no rasteriser overflow) and
whose solve succeeded (``SolveStatus.OK``). A design whose graph does not link them (its load
is carried by void material only), whose rasterisation left beams out (its densities, volume
and objective are those of a different design) or whose solve failed or is inaccurate gets
``1 + max(excess, 0)``: infeasible, so constraint-domination ranks it below every sound design,
its objective value is never trusted.

Lengths are in element units (the problems use unit square elements).
"""

from __future__ import annotations

import dataclasses
import functools
import math

import jax
import jax.numpy as jnp
import numpy as np

from fem_jax import linear, problems
from fem_jax.problems import Problem
from fem_jax.solvers import SolveStatus
from pdns_jax.design.descriptors import DEFAULT_DESCRIPTOR, DescriptorInput, check_names, descriptor
from pdns_jax.design.genotype import DesignSpace, Population
from pdns_jax.design.graph import decode_graph, reachable
from pdns_jax.design.phenotype import Rasteriser, densities, rasterise
from pdns_jax.search.metrics import HypervolumeReference
from pdns_jax.tasks.base import Evaluation

_FACTORIES = {
    "mbb": problems.mbb_beam,
    "inverter": problems.force_inverter,
    "gripper": problems.compliant_gripper,
}


def boundary_points(problem: Problem) -> list[tuple[float, float]]:
    """Physical positions of the boundary-condition nodes of a structural problem.

    The load (input) node, the output node of a mechanism, and one point of the support that
    is not a symmetry line: the MBB roller, the inverter's clamped pair, the gripper's clamp.
    """
    mesh = problem.mesh
    coords = mesh.coords
    points = [tuple(coords[problem.input_dof // 2])]
    if problem.output_dof >= 0:
        points.append(tuple(coords[problem.output_dof // 2]))
    fixed = problem.fixed.reshape(-1, 2)  # [n_nodes, (x, y)]
    clamped = np.nonzero(fixed.all(axis=1))[0]
    if clamped.size:
        points.append(tuple(coords[clamped].mean(axis=0)))
    else:  # rollers: a direction fixed at one or two nodes only (not a symmetry edge)
        for axis in (0, 1):
            nodes = np.nonzero(fixed[:, axis])[0]
            if 0 < nodes.size <= 2:
                points += [tuple(coords[n]) for n in nodes]
    return [(float(x), float(y)) for x, y in points]


@dataclasses.dataclass(frozen=True, eq=False)
class StructuralTask:
    """A structural benchmark as a graph design task (static; close over it in ``jit``)."""

    name: str
    problem: Problem
    space: DesignSpace
    rasteriser: Rasteriser
    features: tuple[str, ...] = DEFAULT_DESCRIPTOR
    volume_objective: bool = False
    fem_batch: int | None = None  # FEM solves vmapped together; None: the whole batch at once

    @functools.cached_property
    def hv_reference(self) -> HypervolumeReference:
        """Fixed hypervolume reference (:class:`~pdns_jax.search.metrics.HypervolumeReference`).

        Compliance in decades above the full solid domain's, ``log10(C / C_solid)``, against
        that of the all-void domain, ``log10(E_0 / E_min)`` (9 for top88's contrast; 12 when
        ``E_min = 0``), so every design that carries its load counts and each halving of the
        best compliance moves the curve by the same amount.
        Mechanism output in mm against 0 (no motion); volume fraction against 1."""
        if self.problem.kind == "compliance":
            solid = linear.evaluate(self.problem, jnp.ones((self.mesh.nely, self.mesh.nelx)))[0]
            mat = self.problem.material
            void = math.log10(mat.e0 / mat.e_min) if mat.e_min > 0 else 12.0
            point, unit, log = [void], [float(solid)], [True]
        else:
            point, unit, log = [0.0], [1.0], [False]
        if self.volume_objective:
            point, unit, log = point + [1.0], unit + [1.0], log + [False]
        return HypervolumeReference(np.array(point), np.array(unit), np.array(log))

    @property
    def n_objectives(self) -> int:
        return 2 if self.volume_objective else 1

    @property
    def objective_names(self) -> tuple[str, ...]:
        names = (self.problem.kind,)
        return names + ("volume fraction",) if self.volume_objective else names

    @property
    def mesh(self):
        return self.problem.mesh

    @property
    def region(self):
        return self.rasteriser.region

    @property
    def volume_limit(self) -> float:
        return self.problem.volfrac

    def design(self, nodes, alive):
        """Graph and element densities ``[nely, nelx]`` of one design."""
        graph = decode_graph(nodes, alive, self.space)
        return graph, densities(graph, self.rasteriser)

    def evaluate(self, population: Population) -> Evaluation:
        """Batched evaluation of ``population`` (``nodes [B, n_max, 4]``); jittable.

        Decoding, rasterisation and descriptors are vmapped over the batch; the FEM solves run
        ``fem_batch`` designs at a time (``lax.map``; one at a time is fastest on a CPU, the
        whole batch on a GPU or when the batch is sharded over devices).
        """
        def decode(nodes, alive):
            graph = decode_graph(nodes, alive, self.space)
            return (graph, *rasterise(graph, self.rasteriser))

        graphs, rho, overflow = jax.vmap(decode)(population.nodes, population.alive)

        def fem(r):
            value, status, _ = linear.evaluate(self.problem, r)
            return value, status, linear.volume_fraction(self.problem, r)

        if self.fem_batch is None:
            value, status, volume = jax.vmap(fem)(rho)
        else:
            value, status, volume = jax.lax.map(fem, rho, batch_size=self.fem_batch)
        objectives = jnp.stack([value, volume], 1) if self.volume_objective else value[:, None]
        desc = jax.vmap(lambda n, g, r: descriptor(DescriptorInput(n, g, r), self.features))(
            population.nodes, graphs, rho)
        constraint = jax.vmap(self.constraint)(graphs.adjacency, volume, status, overflow)
        return Evaluation(objectives, desc, constraint, status, overflow)

    def constraint(self, adjacency, volume, status, overflow):
        """Constraint value of one design (module docstring; feasible when <= 0) from its
        graph's adjacency ``[n_max, n_max]``, volume fraction, solve status and rasteriser
        overflow (scalars)."""
        seed = jnp.arange(self.space.n_max) == 0
        linked = reachable(adjacency, seed)[: self.space.n_fixed].all()
        excess = volume - self.problem.volfrac
        sound = linked & (status == SolveStatus.OK) & (overflow == 0)
        return jnp.where(sound, excess, 1.0 + jnp.maximum(excess, 0.0))


def make_structural_task(config) -> StructuralTask:
    """The task of a validated :class:`pdns_jax.runtime.config.Config`."""
    from pdns_jax.runtime.config import ConfigError

    t, g = config.task, config.genotype
    if t.name not in _FACTORIES:
        raise ConfigError(f"task.name: unknown task {t.name!r} (known: {list(_FACTORIES)})")
    try:
        problem = _FACTORIES[t.name](t.nelx, t.nely, volfrac=t.volfrac,
                                     material=problems.Material(penal=t.cover_penal))
    except ValueError as err:
        raise ConfigError(f"task: {err}") from None
    mesh = problem.mesh
    bounds = (mesh.x0, mesh.x0 + mesh.width, mesh.y0, mesh.y0 + mesh.height)
    points = boundary_points(problem)
    if g.n_init > g.n_max - len(points):
        raise ConfigError(
            f"genotype.n_init: must be <= n_max - {len(points)} boundary nodes = "
            f"{g.n_max - len(points)}, got {g.n_init}"
        )
    space = DesignSpace.with_fixed_points(g.n_max, bounds, points, d_max=g.d_max, th_max=g.th_max)
    features = check_names(config.descriptor.features or DEFAULT_DESCRIPTOR)
    # One FEM solve at a time is fastest on a CPU device (docs/benchmarks_linear.md); whole
    # batches on accelerators. Several CPU devices each take their own rows one at a time.
    on_cpu = jax.default_backend() == "cpu"
    return StructuralTask(t.name, problem, space, Rasteriser(mesh), features, t.volume_objective,
                          fem_batch=1 if on_cpu else None)
