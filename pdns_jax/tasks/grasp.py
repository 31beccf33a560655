"""The soft-gripper task: each design grasps the objects of several scenarios (paper section
"Grasping cases"; geometry and objectives of SPEC's table, drawn in ``docs/scenes.md``).

One finger on the design domain ``D`` (default ``[0, 50] x [-18, 8]`` mm, plane strain,
Neo-Hookean E = 1.5 MPa, nu = 0.45, 20 mm thick) meshed by the fixed background mesh. Boundary
nodes F (fixed) and S (driven) are graph nodes of every design and pads of mesh nodes in the
simulation. Each scenario: closure (S moves ``delta_y`` towards the symmetry plane
``y = y0`` in ``close_steps`` steps), then pull (F and S translate ``delta_x`` along -x in
``pull_steps`` steps) while the object stays in place; the symmetry plane is a frictionless
rigid wall (the mirror finger moves the same way along x). The object is a rigid disc, a rigid
simple polygon (concave allowed; ``object = "polygon"`` with ``vertices``) or a soft half-disc on
its own mesh (symmetric about the plane).

Objectives (minimised, more negative is better), with ``F_pull = -sum of the pads' reactions
along x`` (N; positive when the object holds the finger back; exactly 0 in a step where no force
acts on the object, where the reactions cancel up to the Newton tolerance) and ``A`` the contact
area on the object (mm^2), integrated over the pull displacement ``s`` in [0, delta_x]
(trapezoid rule over the rows the simulation records from the end of closure: the pull steps,
or with adaptive stepping, ``step_levels > 0``, the substeps it took)::

    area:         -int A ds                              (mm^3)
    energy_pull:  w * max_t E_object(t) - int F_pull ds   (N mm; w = energy_weight)
    pull:         -int F_pull ds                          (N mm)

Constraint (feasible when <= 0), with ``V`` the volume fraction of the domain: ``1 + max(V -
V_max, 0)`` for a design whose graph does not link F and S; ``V - V_max`` for a linked design
over the volume limit; for a linked design within it, ``V - V_max`` when its simulations all
converged and ``1`` when one failed. Constraint-domination ranks infeasible designs by their
violation alone and never reads their objectives, so designs that the decode already shows
infeasible (unlinked, or over the volume limit) are not simulated (``skip_infeasible``): their
objectives are 0 and their per-scenario status ``NOT_SIMULATED``, and the run's populations and
fronts are the same as with every design simulated. A failed simulation (its status is kept per
scenario) scores ``max(value of its history up to the failure, 0)``: finite, and never better
than a finger that holds nothing.

The simulated body is the material connected to the pads of F and S (:meth:`GraspTask.body`):
islands that clipping to the admissible region cuts off are dropped, as the export drops them,
while the volume constraint still counts them (material the design spends).

Admissible region: ``D`` minus every scenario's object grown by ``clearance`` and minus the band
of width ``clearance`` along the symmetry plane, rounded to the whole elements of the mesh that
lie inside it (material in an element that the object or the wall cuts would start in contact
on the staircase boundary); so every design starts intersection-free in every scenario.
"""

from __future__ import annotations

import dataclasses
import functools
import math

import jax
import jax.numpy as jnp
import numpy as np
import shapely

from fem_jax.contact import ContactModel, Disc, Polygon, Wall
from fem_jax.contact.soft import SoftDisc
from fem_jax.hyperelastic import VoidModel
from fem_jax.materials import Material
from fem_jax.mesh import StructuredMesh
from fem_jax.newton import NewtonConfig, NewtonStatus
from fem_jax.simulate import AdaptiveSteps, Scene, make_simulator, pad_dirichlet
from pdns_jax.design.descriptors import DEFAULT_DESCRIPTOR, DescriptorInput, check_names, descriptor
from pdns_jax.design.genotype import DesignSpace, Population
from pdns_jax.design.graph import decode_graph, reachable
from pdns_jax.design.phenotype import (
    Rasteriser,
    admissible_fraction,
    connected_material,
    densities,
    rasterise,
)
from pdns_jax.search.metrics import HypervolumeReference
from pdns_jax.tasks.base import Evaluation

HISTORY_FIELDS = ("pull_force", "contact_force", "contact_area", "object_energy", "reactions",
                  "min_distance", "iterations", "t")


@dataclasses.dataclass(frozen=True, eq=False)
class Scenario:
    """One grasp simulation set up on the background mesh (static).

    Attributes:
      name: objective name. spec: its :class:`pdns_jax.runtime.config.ScenarioConfig`.
      scene: the :class:`fem_jax.simulate.Scene`. path: ``[n_steps, n_dofs]`` pad displacements.
      base: ``[n_steps, 2]`` displacement of the base (F and S move together along x; S also
        closes along y) at the end of each step (mm).
      obstacle: the object (``Disc``, ``Polygon`` or ``SoftDisc``), or None without contact.
      simulate: ``make_simulator(scene)``.
    """

    name: str
    spec: object
    scene: Scene
    path: np.ndarray
    base: np.ndarray
    obstacle: object
    simulate: object

    @property
    def n_steps(self) -> int:
        return self.path.shape[0]

    def pull_stroke(self, t):
        """Pull stroke ``s`` (mm, from the end of closure) at places ``t`` on the path (in
        steps, as ``History.t``)."""
        spec = self.spec
        return spec.delta_x * jnp.clip((t - spec.close_steps) / spec.pull_steps, 0.0, 1.0)


def polygon_outline(spec) -> np.ndarray:
    """``[n, 2]`` vertices (mm) of a polygon scenario's object, placed at its position."""
    return np.asarray(spec.vertices, float) + np.array([spec.object_x, spec.object_y])


def admissible_region(setup, scenarios, mesh: StructuredMesh):
    """The mesh-rounded admissible region (see the module docstring) as Shapely geometry; the
    discs of ``setup.keep_out`` are excluded like objects."""
    from pdns_jax.design.geometry import rectangle_minus_discs

    bounds = (setup.x0, setup.x0 + setup.width, setup.y0 + setup.clearance,
              setup.y0 + setup.height)
    objects = [s for s in scenarios if s.contact]
    discs = [(s.object_x, s.object_y, 0.5 * s.diameter) for s in objects if s.object == "disc"]
    discs += [(x, y, 0.5 * d) for x, y, d in setup.keep_out]
    region = rectangle_minus_discs(bounds, discs, clearance=setup.clearance)
    for s in objects:
        if s.object == "polygon":
            region = region.difference(
                shapely.Polygon(polygon_outline(s)).buffer(setup.clearance, quad_segs=16))
    inside = admissible_fraction(mesh, region) >= 1.0 - 1e-9
    iy, ix = np.nonzero(inside)
    if iy.size == 0:
        raise ValueError("the admissible region holds no whole element of the mesh")
    x = mesh.x0 + ix * mesh.hx
    y = mesh.y0 + iy * mesh.hy
    return shapely.union_all(shapely.box(x, y, x + mesh.hx, y + mesh.hy))


def _check_scenario(i, s, setup) -> None:
    from pdns_jax.runtime.config import ConfigError

    where = f"scenario[{i}] ({s.name})"
    xmin, xmax = setup.x0, setup.x0 + setup.width
    ymin, ymax = setup.y0, setup.y0 + setup.height
    if s.object == "polygon":
        _check_polygon(where, s, (xmin, xmax, ymin, ymax))
    elif s.vertices:
        raise ConfigError(f"{where}.vertices: only a polygon object has vertices (object = "
                          f"{s.object!r})")
    r = 0.5 * s.diameter if s.object == "disc" else math.inf
    gap = math.hypot(s.object_x - min(max(s.object_x, xmin), xmax),
                     s.object_y - min(max(s.object_y, ymin), ymax))
    if gap >= r:
        raise ConfigError(f"{where}.object_x: the object (centre ({s.object_x}, {s.object_y}), "
                          f"diameter {s.diameter}) lies outside the domain "
                          f"[{xmin}, {xmax}] x [{ymin}, {ymax}]")
    if s.soft and not math.isclose(s.object_y, setup.y0):
        raise ConfigError(f"{where}.object_y: a soft object is a half-disc on the symmetry plane,"
                          f" its centre must lie on y = {setup.y0}, got {s.object_y}")
    if s.soft and not s.contact:
        raise ConfigError(f"{where}.soft: a soft object needs contact = true")
    if s.soft and s.inertia:
        raise ConfigError(f"{where}.inertia: inertia with a soft object is not supported")
    if s.step_levels > 0 and s.inertia:
        raise ConfigError(f"{where}.step_levels: adaptive load stepping is quasi-static only "
                          "(inertia = false)")
    if s.self_contact and not s.contact:
        raise ConfigError(f"{where}.self_contact: self-contact needs contact = true")


def _check_polygon(where, s, box) -> None:
    from pdns_jax.runtime.config import ConfigError

    if len(s.vertices) < 3:
        raise ConfigError(f"{where}.vertices: a polygon needs at least 3 vertices, got "
                          f"{len(s.vertices)}")
    outline = shapely.Polygon(polygon_outline(s))
    if not outline.is_valid or outline.area <= 0:
        raise ConfigError(f"{where}.vertices: the outline must be a simple polygon "
                          f"({shapely.is_valid_reason(outline)})")
    if s.soft:
        raise ConfigError(f"{where}.soft: a soft object is a half-disc; polygon objects are "
                          "rigid")
    if not outline.intersects(shapely.box(box[0], box[2], box[1], box[3])):
        raise ConfigError(f"{where}.object_x: the polygon (bounds {outline.bounds}) lies "
                          f"outside the domain [{box[0]}, {box[1]}] x [{box[2]}, {box[3]}]")


def build_scenario(spec, setup, mesh: StructuredMesh, material: Material,
                   material_elements=None) -> Scenario:
    """The scene, pad path and object of one scenario on ``mesh``; ``material_elements``: the
    elements the designs may fill (:class:`~fem_jax.simulate.Scene`; default all)."""
    n_close, n_pull = spec.close_steps, spec.pull_steps
    n = n_close + n_pull
    k = np.arange(1, n + 1)
    close = np.minimum(k / n_close, 1.0)
    pull = np.clip((k - n_close) / n_pull, 0.0, 1.0)
    towards_plane = -1.0 if setup.sliding_y > setup.y0 else 1.0
    tr = np.zeros((n, 2, 2))  # [step, pad (F, S), (x, y)]
    tr[:, :, 0] = -spec.delta_x * pull[:, None]
    tr[:, 1, 1] = towards_plane * setup.delta_y * close
    pads = [mesh.nodes_near((setup.fixed_x, setup.fixed_y), setup.pad_radius),
            mesh.nodes_near((setup.sliding_x, setup.sliding_y), setup.pad_radius)]
    dirichlet, pad_of_dof, path = pad_dirichlet(mesh, pads, tr)
    contact, obstacle = None, None
    if spec.contact:
        mu = spec.mu if spec.friction else 0.0
        centre, radius = (spec.object_x, spec.object_y), 0.5 * spec.diameter
        wall = Wall((0.0, 1.0), setup.y0)  # the mirror finger's plane: frictionless
        lagging = dict(friction_iterations=spec.friction_iterations,
                       friction_rtol=spec.friction_rtol)
        if spec.soft:
            obj = Material(E=spec.object_E, nu=spec.object_nu, thickness=material.thickness)
            obstacle = SoftDisc(centre, radius, obj, n_radial=setup.soft_radial, mu=mu)
            contact = ContactModel((wall,), dhat_rel=setup.dhat_rel, soft=obstacle,
                                   self_contact=spec.self_contact, **lagging)
        else:
            obstacle = (Polygon(polygon_outline(spec), mu=mu) if spec.object == "polygon"
                        else Disc(centre, radius, mu=mu))
            contact = ContactModel((wall, obstacle), dhat_rel=setup.dhat_rel,
                                   self_contact=spec.self_contact, **lagging)
    newton = NewtonConfig(max_iters=spec.newton_iters, rtol=setup.newton_rtol)
    adaptive = (AdaptiveSteps(spec.step_levels, spec.step_rtol, spec.step_rows)
                if spec.step_levels > 0 else None)
    scene = Scene(mesh, dirichlet, pad_of_dof, 2, material, VoidModel(penal=setup.cover_penal),
                  inertia=spec.inertia, dt=spec.duration / n, newton=newton, contact=contact,
                  adaptive=adaptive, extrapolate=setup.extrapolate and not spec.inertia,
                  material_elements=material_elements)
    return Scenario(spec.name, spec, scene, path, tr[:, 1, :].copy(), obstacle,
                    make_simulator(scene))


def _trapezoid(y, x):
    return jnp.sum(0.5 * (y[1:] + y[:-1]) * jnp.diff(x))


def scenario_outputs(scenario: Scenario, hist):
    """Objective (scalar) and history dict of one simulation (one design)."""
    spec = scenario.spec
    n = hist.t.shape[0]
    dtype = hist.reactions.dtype
    pull_force = -jnp.sum(hist.reactions[:, :, 0], axis=1)
    c = hist.contact
    if c is None:
        zeros = jnp.zeros(n, dtype)
        force, area, energy, dist = jnp.zeros((n, 2), dtype), zeros, zeros, zeros
    else:
        force, area, energy, dist = (c.force_normal + c.force_tangential, c.area,
                                     c.object_energy, c.min_distance)
    # Without any force on the object (no pair within dhat, no lagged friction) the pads'
    # reactions cancel up to the Newton tolerance and the soft object's energy is round-off
    # (~1e-15 N mm): both are exactly zero there, so untouched designs tie exactly.
    loaded = jnp.any(force != 0, axis=-1)
    pull_force = jnp.where(loaded, pull_force, 0.0)
    energy = jnp.where(loaded, energy, 0.0)
    s = scenario.pull_stroke(hist.t)  # rows of the closure have s = 0: no part in the integrals
    pull_work = _trapezoid(pull_force, s)
    if spec.objective == "area":
        value = -_trapezoid(area, s)
    elif spec.objective == "energy_pull":
        value = spec.energy_weight * jnp.max(energy) - pull_work
    else:
        value = -pull_work
    converged = hist.status == 0
    value = jnp.where(converged, value, jnp.maximum(jnp.nan_to_num(value), 0.0))
    value = jnp.where(value == 0, 0.0, value)  # +0, not -0, for a finger that holds nothing
    history = {"pull_force": pull_force, "contact_force": force, "contact_area": area,
               "object_energy": energy, "reactions": hist.reactions, "min_distance": dist,
               "iterations": hist.iterations, "t": hist.t}
    return value, hist.status, history


@dataclasses.dataclass(frozen=True, eq=False)
class GraspTask:
    """Graph designs grasping the objects of ``scenarios`` (static; close over it in ``jit``)."""

    scenarios: tuple
    space: DesignSpace
    rasteriser: Rasteriser
    volume_limit: float
    features: tuple[str, ...] = DEFAULT_DESCRIPTOR
    fem_batch: int | None = None  # simulations vmapped together; None: the whole batch at once
    name: str = "grasp"
    skip_infeasible: bool = True  # designs infeasible from the decode alone are not simulated

    @property
    def n_objectives(self) -> int:
        return len(self.scenarios)

    @property
    def objective_names(self) -> tuple[str, ...]:
        return tuple(s.name for s in self.scenarios)

    @property
    def mesh(self) -> StructuredMesh:
        return self.rasteriser.mesh

    @property
    def hv_reference(self) -> HypervolumeReference:
        """Fixed hypervolume reference: every objective as it is (mm^3, N mm) against +1, one
        unit worse than a finger that holds nothing (score 0). A population that holds nothing
        has hypervolume 1; a finger that holds some objects and not others still counts (with
        the reference at 0 only fingers holding every object would)."""
        m = self.n_objectives
        return HypervolumeReference(np.ones(m), np.ones(m), np.zeros(m, bool))

    @property
    def region(self):
        return self.rasteriser.region

    def design(self, nodes, alive):
        """Graph and element densities ``[nely, nelx]`` of one design."""
        graph = decode_graph(nodes, alive, self.space)
        return graph, densities(graph, self.rasteriser)

    @functools.cached_property
    def pad_elements(self) -> np.ndarray:
        """bool ``[nely, nelx]``: the elements with a node in the pads of F or S."""
        pad_nodes = np.flatnonzero(np.asarray(self.scenarios[0].scene.pad_of_dof)[0::2] >= 0)
        return np.isin(self.mesh.elements, pad_nodes).any(axis=1).reshape(self.mesh.shape)

    def body(self, rho):
        """The simulated body of densities ``rho [nely, nelx]``: the material connected to the
        pads of F and S (islands that clipping cut off are dropped, as the export drops them;
        the volume constraint still counts them)."""
        return connected_material(rho, jnp.asarray(self.pad_elements),
                                  self.scenarios[0].scene.void.node_threshold)

    def simulate(self, rho, scenario: Scenario, skip=None):
        """Objective ``[B]``, status ``[B]`` and histories of ``scenario`` for densities
        ``[B, nely, nelx]`` (their :meth:`body` is simulated); designs where ``skip`` (bool
        ``[B]``) is true are not simulated (objective 0, zero histories, status
        ``NOT_SIMULATED``)."""
        path = jnp.asarray(scenario.path, rho.dtype)
        skip = jnp.zeros(rho.shape[0], bool) if skip is None else skip

        @jax.jit  # traced once: ``not_run``'s shapes come from the trace ``cond`` reuses
        def run(r):
            return scenario_outputs(scenario, scenario.simulate(self.body(r), path))

        def not_run(r):
            shapes = jax.eval_shape(run, r)
            value, status, history = jax.tree_util.tree_map(
                lambda x: jnp.zeros(x.shape, x.dtype), shapes)
            return value, jnp.full_like(status, NewtonStatus.NOT_SIMULATED), history

        def one(args):
            r, s = args
            return jax.lax.cond(s, not_run, run, r)

        if self.fem_batch is None:
            return jax.vmap(one)((rho, skip))
        if self.fem_batch == 1:  # a plain scan: 1.4 vs 2.2 s per design with batch_size=1
            return jax.lax.map(one, (rho, skip))
        return jax.lax.map(one, (rho, skip), batch_size=self.fem_batch)

    def linked(self, adjacency) -> jax.Array:
        """Whether a design's graph (``adjacency [n_max, n_max]``) links its fixed nodes."""
        seed = jnp.arange(self.space.n_max) == 0
        return reachable(adjacency, seed)[: self.space.n_fixed].all()

    def evaluation_cost(self, population: Population) -> jax.Array:
        """Expected relative cost of each design's evaluation ``[B]``, for sharing a batch out
        over devices: 0 for a design that is not simulated (unlinked or over the volume limit),
        else its volume fraction (more material, more contact and more free DOFs)."""
        def one(nodes, alive):
            graph = decode_graph(nodes, alive, self.space)
            rho = densities(graph, self.rasteriser)
            linked = self.linked(graph.adjacency)
            volume = rho.mean()
            feasible = linked & (volume <= self.volume_limit)
            return jnp.where(feasible | (not self.skip_infeasible), volume, 0.0)

        return jax.vmap(one)(population.nodes, population.alive)

    def evaluate(self, population: Population) -> Evaluation:
        """Batched evaluation of ``population`` (``nodes [B, n_max, 4]``); jittable.

        ``extras``: ``status [B, S]`` per scenario and ``histories`` ``{name: {field: [B,
        n_steps, ...]}}`` with the fields of :data:`HISTORY_FIELDS` (N, mm^2, N mm, mm).
        """
        def decode(nodes, alive):
            graph = decode_graph(nodes, alive, self.space)
            return (graph, *rasterise(graph, self.rasteriser))

        graphs, rho, overflow = jax.vmap(decode)(population.nodes, population.alive)
        volume = rho.mean(axis=(1, 2))
        linked = jax.vmap(self.linked)(graphs.adjacency)
        excess = volume - self.volume_limit
        skip = (~linked | (excess > 0)) if self.skip_infeasible else None
        values, statuses, histories = [], [], {}
        sim_rho = rho
        for scenario in self.scenarios:  # a handful of different scenes, unrolled at trace time
            value, status, history = self.simulate(sim_rho, scenario, skip)
            # Run the scenarios one after the other: XLA on a CPU otherwise interleaves their
            # loops, which measured 4x slower than the sum of the separate runs.
            sim_rho, value = jax.lax.optimization_barrier((rho, value))
            values.append(value)
            statuses.append(status)
            histories[scenario.name] = history
        objectives = jnp.stack(values, 1)
        status = jnp.stack(statuses, 1).astype(jnp.int32)
        failed = status != 0
        first = jnp.take_along_axis(status, jnp.argmax(failed, 1)[:, None], 1)[:, 0]
        constraint = jnp.where(~linked, 1.0 + jnp.maximum(excess, 0.0), jnp.where(
            (excess > 0) | ~failed.any(1), excess, 1.0))
        desc = jax.vmap(lambda n, g, r: descriptor(DescriptorInput(n, g, r), self.features))(
            population.nodes, graphs, rho)
        extras = {"status": status, "histories": histories}
        return Evaluation(objectives.astype(rho.dtype), desc, constraint, first, overflow,
                          extras)


def _polyline(points, spacing):
    """Points along a polyline, about ``spacing`` apart, ends included."""
    points = np.asarray(points, float)
    out = [points[0]]
    for a, b in zip(points[:-1], points[1:], strict=True):
        n = max(1, int(np.ceil(np.linalg.norm(b - a) / spacing)))
        out += [a + (b - a) * t for t in np.arange(1, n + 1) / n]
    return np.asarray(out)


def chain_design(space: DesignSpace, members, spacing: float) -> Population:
    """One hand-built graph design (``Population`` of one) from polylines in mm.

    ``members``: ``[(points [(x, y), ...], w_th), ...]``; nodes are placed about ``spacing`` mm
    apart along each polyline (its first point is skipped, so a member can start at a node of
    another, such as F or S), all with the distance weight that makes the edge rule link free
    nodes up to ``1.2 spacing`` apart (``dist < L (d_max - w_i w_j)``).
    """
    xmin, xmax, ymin, ymax = space.bounds
    chains = [(_polyline(m, spacing)[1:], w) for m, w in members]
    xy = np.concatenate([c for c, _ in chains])
    th = np.concatenate([np.full(len(c), w) for c, w in chains])
    n_free = space.n_max - space.n_fixed
    if xy.shape[0] > n_free:
        raise ValueError(f"the design needs {xy.shape[0]} free nodes, the design space has "
                         f"{n_free} (raise genotype.n_max or the spacing)")
    diag = math.hypot(xmax - xmin, ymax - ymin)
    w_d = math.sqrt(max(space.d_max - 1.2 * spacing / diag, 0.0))
    nodes = np.zeros((space.n_max, 4))
    alive = np.zeros(space.n_max, bool)
    nodes[: space.n_fixed] = np.asarray(space.fixed_genes)
    alive[: space.n_fixed + xy.shape[0]] = True
    sl = slice(space.n_fixed, space.n_fixed + xy.shape[0])
    nodes[sl, 0] = (xy[:, 0] - xmin) / (xmax - xmin)
    nodes[sl, 1] = (xy[:, 1] - ymin) / (ymax - ymin)
    nodes[sl, 2] = min(w_d, 1.0)
    nodes[sl, 3] = th
    return Population(jnp.asarray(np.clip(nodes, 0.0, 1.0))[None], jnp.asarray(alive)[None])


def reference_finger(task: GraspTask, spacing: float = 4.0) -> Population:
    """A hand-built fin-ray-like finger as one graph design of ``task`` (``Population`` of one).

    Drawn for the default scenes (SPEC, "Grasping scenes"): a top band from F along the jaw
    side, a tip pillar down to the symmetry plane behind the large disc's equator, a lower flank
    from S following the large disc at a 2.1 mm gap, and three ribs from the flank up to the
    band (:func:`chain_design`).
    """
    sp = task.space
    ymin = sp.bounds[2]
    (fx, fy), (sx, sy) = (tuple(float(v) for v in sp.to_physical(jnp.asarray(g[:2])))
                          for g in sp.fixed_genes)
    cx, r = 28.0, 19.6
    arc = [(cx + r * np.cos(a), ymin + r * np.sin(a)) for a in np.radians(np.linspace(150, 20, 9))]
    tip_x, top = 47.5, fy - 1.25
    members = [  # (polyline, thickness weight); each starts at a node of another member
        ([(fx, fy), (fx + spacing, top), (tip_x, top)], 0.75),
        ([(tip_x, top), (tip_x, ymin + 1.0)], 0.9),
        ([(sx, sy), arc[0]], 0.7),
        (arc, 0.7),  # its last node lies 1.1 mm from the pillar's axis
    ]
    members += [([arc[k], (arc[k][0] + 3.0, top - 1.0)], 0.45) for k in (2, 4, 6)]
    return chain_design(sp, members, spacing)


def make_grasp_task(config) -> GraspTask:
    """The grasp task of a validated :class:`pdns_jax.runtime.config.Config` (``task.name =
    "grasp"``)."""
    from pdns_jax.runtime.config import ConfigError

    setup, g, t = config.grasp, config.genotype, config.task
    for i, s in enumerate(config.scenario):
        _check_scenario(i, s, setup)
    mesh = StructuredMesh(t.nelx, t.nely, setup.width, setup.height, setup.x0, setup.y0)
    try:
        region = admissible_region(setup, config.scenario, mesh)
    except ValueError as err:
        raise ConfigError(f"grasp: {err}") from None
    points = [(setup.fixed_x, setup.fixed_y), (setup.sliding_x, setup.sliding_y)]
    for name, p in zip(("fixed", "sliding"), points, strict=True):
        if not region.buffer(1e-9).covers(shapely.Point(p)):
            raise ConfigError(f"grasp.{name}_x: boundary node {name} at {p} lies outside the "
                              "admissible region")
    if g.n_init > g.n_max - len(points):
        raise ConfigError(f"genotype.n_init: must be <= n_max - {len(points)} boundary nodes = "
                          f"{g.n_max - len(points)}, got {g.n_init}")
    bounds = (setup.x0, setup.x0 + setup.width, setup.y0, setup.y0 + setup.height)
    space = DesignSpace.with_fixed_points(g.n_max, bounds, points, d_max=g.d_max, th_max=g.th_max)
    material = Material(E=setup.E, nu=setup.nu, thickness=setup.thickness)
    rasteriser = Rasteriser(mesh, region)
    try:
        # The rasteriser leaves every element outside the (element-rounded) region empty.
        inside = np.flatnonzero(rasteriser.admissible.ravel() >= 1.0 - 1e-9)
        scenarios = tuple(build_scenario(s, setup, mesh, material, inside)
                          for s in config.scenario)
    except ValueError as err:
        raise ConfigError(f"scenario: {err}") from None
    features = check_names(config.descriptor.features or DEFAULT_DESCRIPTOR)
    on_cpu = jax.default_backend() == "cpu"
    return GraspTask(scenarios, space, rasteriser, t.volfrac, features,
                     fem_batch=1 if on_cpu else None)
