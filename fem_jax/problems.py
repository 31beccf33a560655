"""The three linear structural benchmarks on the structured Q4 mesh (unit square elements).

Each factory returns a frozen :class:`Problem`; :mod:`fem_jax.linear` evaluates designs on it.
Geometry follows the mesh convention (row 0 at the bottom, node ``iy * (nelx + 1) + ix``);
defaults are those of the classical codes, with the volume fractions of the paper's benchmark
figure (gripper 0.3, inverter 0.2, MBB 0.3). Definitions and sources: docs/benchmarks_linear.md.

* :func:`mbb_beam` -- the MBB half-beam of the 99-/88-line codes (Sigmund 2001; Andreassen et al.
  2011): symmetry (u_x = 0) on the left edge, roller (u_y = 0) at the bottom-right corner, unit
  downward load at the top-left corner; minimise compliance ``f . u``.
* :func:`force_inverter` -- the half force inverter of Bendsoe & Sigmund (2003, Sec. 2.6 and the
  mechanism version of the 99-line code): symmetry (u_y = 0) on the top edge, the two bottom
  nodes of the left edge clamped, unit input force +x at the top-left node with an input spring
  ``k_in``, output at the top-right node with an output spring ``k_out``; minimise the output
  displacement ``u_x(out)`` (the inverted motion is negative).
* :func:`compliant_gripper` -- the gripper mechanism of Sigmund (1997), half model about its
  horizontal plane of symmetry (the bottom edge, u_y = 0): input force +x at the bottom-left
  node with spring ``k_in``, the top of the left edge clamped, jaws at the right end; the gap
  between the jaws is passive void and the jaw pad above it passive solid; output at the jaw tip
  with spring ``k_out`` (the workpiece); minimise ``u_y(out)`` (closing is negative).

:func:`refine` puts any of them on a finer mesh of the same domain (the evaluation of finished
parts, ``docs/benchmarks_linear.md``).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from fem_jax.mesh import StructuredMesh

__all__ = ["Material", "Problem", "mbb_beam", "force_inverter", "compliant_gripper", "refine"]


@dataclasses.dataclass(frozen=True)
class Material:
    """Linear isotropic plane-stress material with SIMP interpolation.

    Attributes:
      e0: Young's modulus of solid (MPa). e_min: of void (MPa, >= 0; 1e-9 e0 in top88).
      nu: Poisson's ratio. penal: SIMP exponent p. thickness: out-of-plane thickness (mm).
    """

    e0: float = 1.0
    e_min: float = 1e-9
    nu: float = 0.3
    penal: float = 3.0
    thickness: float = 1.0

    def __post_init__(self):
        if not (self.e0 > 0 and 0 <= self.e_min < self.e0):
            raise ValueError(
                f"Material: need e0 > 0 and 0 <= e_min < e0, got {self.e0}, {self.e_min}"
            )
        if not -1.0 < self.nu < 0.5:
            raise ValueError(f"Material: nu must be in (-1, 0.5), got {self.nu}")
        if not (self.penal >= 1 and self.thickness > 0):
            raise ValueError(f"Material: need penal >= 1, thickness > 0, got {self.penal}")


@dataclasses.dataclass(frozen=True, eq=False)
class Problem:
    """A linear structural problem on a fixed mesh (static: close over it in ``jit``).

    Attributes:
      name: short name. mesh: the background mesh.
      fixed: bool ``[n_dofs]`` supported DOFs (u = 0). load: float64 ``[n_dofs]`` nodal forces (N).
      springs: float64 ``[n_dofs]`` grounded springs (N/mm). output: float64 ``[n_dofs]``; the
        objective (minimised) is ``output . u`` (compliance: ``output = load``).
      kind: ``"compliance"`` or ``"mechanism"``. volfrac: volume-fraction limit V*.
      passive_void, passive_solid: bool ``[nely, nelx]`` elements fixed at 0 / 1.
      material: :class:`Material`. input_dof, output_dof: DOF ids (output_dof -1 for compliance).
    """

    name: str
    mesh: StructuredMesh
    fixed: np.ndarray
    load: np.ndarray
    springs: np.ndarray
    output: np.ndarray
    kind: str
    volfrac: float
    passive_void: np.ndarray
    passive_solid: np.ndarray
    material: Material
    input_dof: int
    output_dof: int = -1

    def __post_init__(self):
        n = self.mesh.n_dofs
        for name in ("fixed", "load", "springs", "output"):
            arr = getattr(self, name)
            if arr.shape != (n,):
                raise ValueError(f"Problem {self.name}: {name} must be [{n}], got {arr.shape}")
            arr.setflags(write=False)
        for name in ("passive_void", "passive_solid"):
            arr = getattr(self, name)
            if arr.shape != self.mesh.shape:
                raise ValueError(f"Problem {self.name}: {name} must be {self.mesh.shape}")
            arr.setflags(write=False)
        if self.kind not in ("compliance", "mechanism"):
            raise ValueError(f"Problem: kind must be 'compliance' or 'mechanism', got {self.kind}")
        if not 0.0 < self.volfrac <= 1.0:
            raise ValueError(f"Problem {self.name}: volfrac must be in (0, 1], got {self.volfrac}")
        if np.any(self.passive_void & self.passive_solid):
            raise ValueError(f"Problem {self.name}: an element is both passive void and solid")

    @property
    def design_mask(self) -> np.ndarray:
        """bool ``[nely, nelx]``: elements free to change."""
        return ~(self.passive_void | self.passive_solid)

    def replace(self, **changes) -> Problem:
        return dataclasses.replace(self, **changes)


def _check_size(name, nelx, nely, min_x=2, min_y=2):
    if not (isinstance(nelx, (int, np.integer)) and isinstance(nely, (int, np.integer))):
        raise ValueError(f"{name}: nelx, nely must be integers, got {nelx!r}, {nely!r}")
    if nelx < min_x or nely < min_y:
        raise ValueError(f"{name}: need nelx >= {min_x}, nely >= {min_y}, got {nelx}, {nely}")


def _check_positive(name, **values):
    for key, v in values.items():
        if not (np.isfinite(v) and v > 0):
            raise ValueError(f"{name}: {key} must be finite and > 0, got {v!r}")


def mbb_beam(nelx: int = 60, nely: int = 20, volfrac: float = 0.3, *, force: float = 1.0,
             material: Material | None = None) -> Problem:
    """MBB half-beam (top88 ``nelx x nely`` unit elements): minimise compliance ``f . u`` (N mm)."""
    _check_size("mbb_beam", nelx, nely)
    _check_positive("mbb_beam", force=force)
    mesh = StructuredMesh.unit_elements(nelx, nely)
    fixed = np.zeros(mesh.n_dofs, bool)
    fixed[mesh.dofs(mesh.edge_nodes("left"), "x")] = True
    fixed[2 * mesh.node_id(nelx, 0) + 1] = True
    load = np.zeros(mesh.n_dofs)
    din = 2 * mesh.node_id(0, nely) + 1
    load[din] = -force
    none = np.zeros(mesh.shape, bool)
    return Problem("mbb_beam", mesh, fixed, load, np.zeros(mesh.n_dofs), load.copy(),
                   "compliance", float(volfrac), none, none.copy(), material or Material(), din)


def _mechanism_vectors(mesh, din, dout, force, k_in, k_out):
    """Load, grounded springs and output selector ``[n_dofs]`` of a mechanism: the input force
    and spring at ``din``, the workpiece spring at ``dout``, objective ``u[dout]``."""
    load, springs, output = (np.zeros(mesh.n_dofs) for _ in range(3))
    load[din] = force
    springs[din], springs[dout] = k_in, k_out
    output[dout] = 1.0
    return load, springs, output


def force_inverter(nelx: int = 40, nely: int = 20, volfrac: float = 0.2, *, k_in: float = 0.1,
                   k_out: float = 0.1, force: float = 1.0,
                   material: Material | None = None) -> Problem:
    """Half force inverter (Bendsoe & Sigmund 2003): minimise ``u_x`` at the output (mm)."""
    _check_size("force_inverter", nelx, nely)
    _check_positive("force_inverter", k_in=k_in, k_out=k_out, force=force)
    mesh = StructuredMesh.unit_elements(nelx, nely)
    fixed = np.zeros(mesh.n_dofs, bool)
    fixed[mesh.dofs(mesh.edge_nodes("top"), "y")] = True
    fixed[mesh.dofs([mesh.node_id(0, 0), mesh.node_id(0, 1)])] = True
    din = 2 * mesh.node_id(0, nely)
    dout = 2 * mesh.node_id(nelx, nely)
    load, springs, output = _mechanism_vectors(mesh, din, dout, force, k_in, k_out)
    none = np.zeros(mesh.shape, bool)
    return Problem("force_inverter", mesh, fixed, load, springs, output, "mechanism",
                   float(volfrac), none, none.copy(), material or Material(), din, dout)


def compliant_gripper(nelx: int = 80, nely: int = 40, volfrac: float = 0.3, *, k_in: float = 0.1,
                      k_out: float = 0.1, force: float = 1.0, jaw_length: float = 0.2,
                      gap: float = 0.15, pad: float = 0.05, support: float = 0.2,
                      material: Material | None = None) -> Problem:
    """Gripper mechanism after Sigmund (1997), half model: minimise ``u_y`` at the jaw tip (mm).

    Args (fractions of the half domain ``nelx x nely``): jaw_length: length of the jaws along x;
      gap: half-opening between the jaws (passive void below the jaw pad); pad: thickness of the
      passive-solid jaw pad above the gap; support: clamped length at the top of the left edge.
    """
    _check_size("compliant_gripper", nelx, nely, 5, 5)
    _check_positive("compliant_gripper", k_in=k_in, k_out=k_out, force=force,
                    jaw_length=jaw_length, gap=gap, pad=pad, support=support)
    if gap + pad >= 1.0 or jaw_length >= 1.0 or support >= 1.0:
        raise ValueError("compliant_gripper: gap + pad, jaw_length, support must be < 1")
    mesh = StructuredMesh.unit_elements(nelx, nely)
    n_jaw = max(1, round(jaw_length * nelx))
    n_gap = max(1, round(gap * nely))
    n_pad = max(1, round(pad * nely))
    n_sup = max(1, round(support * nely))
    fixed = np.zeros(mesh.n_dofs, bool)
    fixed[mesh.dofs(mesh.edge_nodes("bottom"), "y")] = True
    fixed[mesh.dofs(mesh.nodes_in_box(0, 0, nely - n_sup, nely))] = True
    din = 2 * mesh.node_id(0, 0)
    dout = 2 * mesh.node_id(nelx, n_gap) + 1
    load, springs, output = _mechanism_vectors(mesh, din, dout, force, k_in, k_out)
    void = np.zeros(mesh.shape, bool)
    void[:n_gap, nelx - n_jaw:] = True
    solid = np.zeros(mesh.shape, bool)
    solid[n_gap:n_gap + n_pad, nelx - n_jaw:] = True
    return Problem("compliant_gripper", mesh, fixed, load, springs, output, "mechanism",
                   float(volfrac), void, solid, material or Material(), din, dout)


def refine(problem: Problem, factor: int) -> Problem:
    """The same physical problem on a mesh ``factor`` times finer in each direction (same
    domain, elements ``1 / factor`` the size).

    Point loads, springs and the output selector stay on the node at the same position; a
    support keeps its extent (a DOF component held at both ends of a coarse element edge is held
    at every fine node along it, an isolated held node stays one node); passive elements cover
    the same area. Material and volume fraction are unchanged.
    """
    if not (isinstance(factor, int) and factor >= 1):
        raise ValueError(f"refine: factor must be an integer >= 1, got {factor!r}")
    m = problem.mesh
    fine = StructuredMesh(factor * m.nelx, factor * m.nely, m.width, m.height, m.x0, m.y0)
    iy, ix = np.divmod(np.arange(m.n_nodes), m.nelx + 1)
    node = factor * iy * (fine.nelx + 1) + factor * ix  # coarse node -> fine node

    def point(vector):
        out = np.zeros(fine.n_dofs, vector.dtype)
        for c in range(2):
            out[2 * node + c] = vector[c::2]
        return out

    fixed = point(problem.fixed)
    held = problem.fixed.reshape(m.nely + 1, m.nelx + 1, 2)
    k = np.arange(factor + 1)
    for c in range(2):
        gy, gx = np.nonzero(held[:, :-1, c] & held[:, 1:, c])  # horizontal edges
        fixed[2 * ((factor * gy)[:, None] * (fine.nelx + 1) + factor * gx[:, None] + k) + c] = True
        gy, gx = np.nonzero(held[:-1, :, c] & held[1:, :, c])  # vertical edges
        fixed[2 * ((factor * gy[:, None] + k) * (fine.nelx + 1) + factor * gx[:, None]) + c] = True
    block = np.ones((factor, factor), bool)

    def dof(d):
        return -1 if d < 0 else int(2 * node[d // 2] + d % 2)

    return Problem(problem.name, fine, fixed, point(problem.load), point(problem.springs),
                   point(problem.output), problem.kind, problem.volfrac,
                   np.kron(problem.passive_void, block), np.kron(problem.passive_solid, block),
                   problem.material, dof(problem.input_dof), dof(problem.output_dof))
