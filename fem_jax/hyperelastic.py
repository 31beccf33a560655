"""Elastic energy of a density-described design on Q4 elements (2x2 Gauss), void treatment.

One design is a density field ``rho [nely, nelx]`` on a :class:`~fem_jax.mesh.StructuredMesh`
(optionally with mapped node coordinates, e.g. the Cook's-membrane trapezoid). Its elastic
energy is a sum of element energies::

    Psi(u) = sum_e s(rho_e) sum_q w_q W_e(H_q(u)),   H_q = grad u at Gauss point q,

with ``w_q`` = Gauss weight x det(dX/dxi) x thickness (mm^3) and ``W_e`` the material's energy
density. The gradient (the first Piola stress contracted with the shape-function gradients) and
the element Hessians are in closed form in plane strain, autodiff of the element energy in plane
stress, batched over elements.

Void treatment (``VoidModel``), following Wang, Lazarov & Sigmund (2014), "Interpolation scheme
for fictitious domain techniques and topology optimization of finite strain elastic problems",
CMAME 276, with one rule tying it to node elimination: an element is **material** iff
``rho > node_threshold``; every other element is **void** and is treated exactly as ``rho = 0``
in the stiffness, the energy interpolation and the mass:

* stiffness interpolation ``s(rho) = e_min + (1 - e_min) rho^penal`` for material, ``e_min``
  for void (SIMP with a floor);
* energy interpolation: the finite-strain energy is evaluated on a scaled displacement and
  completed by linear elasticity, ``W_e(H) = W_NH(gamma H) - W_lin(gamma H) + W_lin(H)``, with
  the smooth threshold ``gamma(rho) = (tanh(beta eta) + tanh(beta (rho - eta))) / (tanh(beta
  eta) + tanh(beta (1 - eta)))`` for material and ``gamma = 0`` for void. Solid elements
  (``gamma ~ 1``) get the full Neo-Hookean energy; void elements the convex quadratic energy
  ``e_min W_lin(H)``, which cannot invert or lose rank however much they are distorted and does
  not enter the step filter, so they never stop Newton. Faint material (``rho`` just above the
  threshold, ``gamma`` from about 0.5 up) keeps part of the finite-strain energy, but all its
  nodes are free. The small-strain limit is linear elasticity for every ``rho``;
* node elimination: nodes that touch no material element are held at zero displacement (their
  DOFs become fixed), which removes the near-singular modes of void regions.

Why the same threshold: every element with a finite-strain part (``gamma > 0``) is material,
so none of its nodes is eliminated; the void elements that touch eliminated nodes carry only
the ``e_min`` linear energy, so nothing between moving material and held nodes can act as a
barrier. Before this rule, an element of ``rho = 0.009`` (the rasteriser's area fractions
produce such values along beam edges) kept ``gamma ~ 0.3`` of the Neo-Hookean energy with
eliminated nodes: it could not be compressed past ``J = 0`` and acted as a rigid stop (see
docs/accuracy.md, "Void elements", for the measured forces). Nodes shared with a material
element stay free and get their stiffness from it; a region cut off from the supports (an
island) is grounded by the ``e_min`` springs of the void elements around it.
"""

from __future__ import annotations

import dataclasses
import functools
import math

import jax
import jax.numpy as jnp
import numpy as np
from jax.custom_derivatives import SymbolicZero

from fem_jax.materials import (
    Material,
    linear_energy_density,
    linear_tangent,
    neo_hookean_energy_density,
    neo_hookean_stress_plane_strain,
    neo_hookean_tangent_plane_strain,
)
from fem_jax.mesh import StructuredMesh

__all__ = ["VoidModel", "ElasticTerm", "q4_geometry", "project_psd"]

_G = 1.0 / math.sqrt(3.0)
_GAUSS = np.array([[-_G, -_G], [_G, -_G], [_G, _G], [-_G, _G]])
_NODES = np.array([[-1.0, -1.0], [1.0, -1.0], [1.0, 1.0], [-1.0, 1.0]])


def q4_geometry(mesh: StructuredMesh, coords=None, thickness: float = 1.0):
    """Shape-function gradients and quadrature weights of every element (2x2 Gauss).

    Args:
      mesh: the structured mesh (connectivity).
      coords: optional reference node coordinates ``[n_nodes, 2]`` (mm) replacing
        ``mesh.coords`` (a mapped mesh with the same connectivity).
      thickness: out-of-plane thickness (mm).

    Returns:
      ``grads`` float64 ``[n_el, 4, 4, 2]`` (element, Gauss point, node, d/dX_j) in 1/mm and
      ``weights`` float64 ``[n_el, 4]`` in mm^3.
    """
    xy = np.asarray(mesh.coords if coords is None else coords, dtype=np.float64)
    if xy.shape != (mesh.n_nodes, 2) or not np.all(np.isfinite(xy)):
        raise ValueError(f"coords must be finite with shape {(mesh.n_nodes, 2)}, got {xy.shape}")
    xe = xy[mesh.elements]  # [n_el, 4, 2]
    xi, eta = _GAUSS[:, 0:1], _GAUSS[:, 1:2]  # [4(q), 1]
    dn_dxi = 0.25 * _NODES[None, :, 0] * (1.0 + _NODES[None, :, 1] * eta)  # [q, a]
    dn_deta = 0.25 * _NODES[None, :, 1] * (1.0 + _NODES[None, :, 0] * xi)
    dn = np.stack([dn_dxi, dn_deta], axis=-1)  # [q, a, 2]
    jac = np.einsum("qak,eai->eqik", dn, xe)  # dX_i/dxi_k  [e, q, 2, 2]
    det = np.linalg.det(jac)
    if np.any(det <= 0):
        raise ValueError(f"element geometry is inverted or degenerate: min det J = {det.min()}")
    grads = np.einsum("qak,eqki->eqai", dn, np.linalg.inv(jac))
    return grads, det * thickness


def project_psd(mats):
    """Clamp negative eigenvalues of symmetric matrices ``[..., n, n]`` to zero."""
    sym = 0.5 * (mats + jnp.swapaxes(mats, -1, -2))
    lam, vec = jnp.linalg.eigh(sym)
    return jnp.einsum("...ik,...k,...jk->...ij", vec, jnp.maximum(lam, 0.0), vec)


@dataclasses.dataclass(frozen=True)
class VoidModel:
    """Density interpolation of stiffness and of the energy (see the module docstring).

    Attributes:
      penal: SIMP exponent of the stiffness interpolation.
      e_min: stiffness floor (fraction of E) of void elements.
      eta, beta: threshold density and sharpness of the energy-interpolation threshold gamma.
      node_threshold: elements with ``rho <= node_threshold`` are void (treated as ``rho = 0``:
        stiffness ``e_min``, ``gamma = 0``, mass floor) and nodes touching only void elements
        are eliminated.
    """

    penal: float = 3.0
    e_min: float = 1e-9
    eta: float = 0.01
    beta: float = 500.0
    node_threshold: float = 0.01

    def __post_init__(self):
        if not self.penal >= 1:
            raise ValueError(f"VoidModel: penal must be >= 1, got {self.penal!r}")
        if not 0 < self.e_min < 1:
            raise ValueError(f"VoidModel: e_min must lie in (0, 1), got {self.e_min!r}")
        if not (0 < self.eta < 1 and self.beta > 0):
            raise ValueError(f"VoidModel: need 0 < eta < 1, beta > 0, got {self.eta}, {self.beta}")
        if not 0 <= self.node_threshold < 1:
            raise ValueError(f"VoidModel: node_threshold must lie in [0, 1), got "
                             f"{self.node_threshold!r}")

    def is_material(self, rho):
        """Material elements, ``rho > node_threshold`` (bool, same shape as ``rho``); the
        others are void: their nodes may be eliminated and they are treated as ``rho = 0``."""
        return rho > self.node_threshold

    def effective_density(self, rho):
        """``rho`` clipped to [0, 1] on material elements, exactly 0 on void elements."""
        rho = jnp.clip(rho, 0.0, 1.0)
        return jnp.where(self.is_material(rho), rho, 0.0)

    def stiffness(self, rho):
        """``s(rho)``: stiffness scale of each element, same shape as ``rho`` (``e_min`` for
        void elements)."""
        return self.e_min + (1.0 - self.e_min) * self.effective_density(rho) ** self.penal

    def gamma(self, rho):
        """Energy-interpolation threshold ``gamma(rho)`` in [0, 1]; exactly 0 for void
        elements (only the linear energy, no finite-strain barrier)."""
        b, h = self.beta, self.eta
        num = math.tanh(b * h) + jnp.tanh(b * (jnp.clip(rho, 0.0, 1.0) - h))
        g = num / (math.tanh(b * h) + math.tanh(b * (1.0 - h)))
        return jnp.where(self.is_material(rho), jnp.clip(g, 0.0, 1.0), 0.0)


@dataclasses.dataclass(frozen=True, eq=False)
class ElasticTerm:
    """Elastic energy term of the incremental potential (one design).

    Reads ``data["densities"]`` (``[nely, nelx]`` or ``[n_el]``, in [0, 1]). Static: build it
    once per scene and close over it.

    Attributes:
      mesh: the structured mesh.
      material: the solid (``material.thickness`` scales the quadrature weights).
      void: the density interpolation.
      grads, weights: from :func:`q4_geometry` (use :meth:`create`).
      j_min_ratio: the step filter keeps ``J >= j_min_ratio * J_current`` at every Gauss point
        of every element whose finite-strain energy is evaluated.
      material_elements: sorted int ``[n_m]``, the only elements that may hold material
        (e.g. those of an admissible region), or ``None`` (all). The finite-strain part is
        computed on these alone: on every other element it is zero, provided that element is
        void (:meth:`admits` tells).
    """

    mesh: StructuredMesh
    material: Material
    void: VoidModel
    grads: np.ndarray
    weights: np.ndarray
    j_min_ratio: float = 0.1
    material_elements: np.ndarray | None = None

    @classmethod
    def create(cls, mesh, material=None, void=None, coords=None, j_min_ratio: float = 0.1,
               material_elements=None):
        """Precompute the element geometry (``coords``: optional mapped node coordinates;
        ``material``, ``void`` default to ``Material()``, ``VoidModel()``)."""
        material = Material() if material is None else material
        void = VoidModel() if void is None else void
        grads, weights = q4_geometry(mesh, coords, material.thickness)
        if material_elements is not None:
            material_elements = np.unique(np.asarray(material_elements, np.int64))
            if material_elements.size == 0 or material_elements[0] < 0 \
                    or material_elements[-1] >= mesh.n_elements:
                raise ValueError(f"ElasticTerm: material_elements must be element ids in [0, "
                                 f"{mesh.n_elements}), at least one")
        return cls(mesh, material, void, grads, weights, j_min_ratio, material_elements)

    @functools.cached_property
    def k_lin(self) -> np.ndarray:
        """``[n_el, 8, 8]`` each element's small-strain stiffness at unit stiffness scale
        (N/mm), computed once."""
        m = self.material
        c_lin = linear_tangent(m.mu, m.lam, m.plane)
        k = np.einsum("eq,eqaj,ijkl,eqbl->eaibk", self.weights, self.grads, c_lin, self.grads)
        return k.reshape(-1, 8, 8)

    @property
    def nonlinear(self) -> bool:
        return self.material.model == "neo_hookean"

    def _rho(self, data):
        return jnp.reshape(data["densities"], (self.mesh.n_elements,))

    def admits(self, data):
        """Whether every element outside ``material_elements`` is void (bool scalar)."""
        if self.material_elements is None:
            return jnp.asarray(True)
        outside = np.ones(self.mesh.n_elements, bool)
        outside[self.material_elements] = False
        rho = self._rho(data)[jnp.asarray(np.flatnonzero(outside))]
        return ~jnp.any(self.void.is_material(rho))

    def _gauss_state(self, u, data, elements=None):
        """Displacement gradients ``[n, 4, 2, 2]``, Gauss weights x stiffness ``[n, 4]`` and
        thresholds ``gamma`` ``[n]`` of the ``elements`` (int, static; default all)."""
        pick = slice(None) if elements is None else elements
        rho = self._rho(data)[pick]
        ue = u[jnp.asarray(self.mesh.element_dofs[pick])].reshape(-1, 4, 2)
        h = jnp.einsum("eai,eqaj->eqij", ue, jnp.asarray(self.grads[pick], u.dtype))
        ws = (jnp.asarray(self.weights[pick], u.dtype)
              * self.void.stiffness(rho).astype(u.dtype)[:, None])
        return h, ws, self.void.gamma(rho).astype(u.dtype)

    def _on_material(self, part):
        """``part [n_m, ...]``, given on the ``material_elements``, as ``[n_el, ...]`` with
        zeros elsewhere (a gather: the scatter-add it replaced measured slower on the CPU)."""
        if self.material_elements is None:
            return part
        slot = np.full(self.mesh.n_elements, len(self.material_elements))
        slot[self.material_elements] = np.arange(len(self.material_elements))
        padded = jnp.concatenate([part, jnp.zeros((1, *part.shape[1:]), part.dtype)])
        return padded[jnp.asarray(slot)]

    def _linear_energies(self, u, data):
        m = self.material
        h, ws, _ = self._gauss_state(u, data)
        w = jax.vmap(jax.vmap(lambda hq: linear_energy_density(hq, m.mu, m.lam, m.plane)))(h)
        return jnp.sum(ws * w, axis=1)

    def _corrections(self, u, data):
        """Finite-strain correction of each of the ``material_elements`` (N mm), ``[n_m]``."""
        h, ws, gamma = self._gauss_state(u, data, self.material_elements)
        return jnp.sum(ws * jax.vmap(jax.vmap(self._correction, (0, None)))(h, gamma), axis=1)

    def element_energies(self, u, data):
        """Energy of each element (N mm), ``[n_el]``; ``+inf`` where a Gauss point inverts:
        the linear energy of every element plus the finite-strain correction of the
        ``material_elements``."""
        energies = self._linear_energies(u, data)
        if not self.nonlinear:
            return energies
        return energies + self._on_material(self._corrections(u, data))

    def energy(self, u, data):
        """Elastic energy (N mm) of displacement ``u [n_dofs]`` (mm). Its derivative in ``u``
        is :meth:`gradient` (closed form, exact to round-off), in the densities autodiff's."""
        return _energy(self, u, self._rho(data))

    def _energy_of(self, u, rho):
        data = {"densities": rho}
        energy = jnp.sum(self._linear_energies(u, data))
        return energy + jnp.sum(self._corrections(u, data)) if self.nonlinear else energy

    def gradient(self, u, data):
        """``d energy / du`` ``[n_dofs]`` (N): the linear part's element forces ``s_e k_lin_e
        u_e`` on every element plus, on the ``material_elements``, the correction's
        ``sum_q w_q s_e gamma (P_NH(gamma H) - C_lin : gamma H) : dN/dX`` with the closed-form
        stress (:func:`~fem_jax.materials.neo_hookean_stress_plane_strain`; autodiff of the
        energy in plane stress), assembled. Zero stress where a Gauss point inverts, as
        autodiff of the ``+inf`` energy gives."""
        rho = self._rho(data)
        if self.nonlinear and self.material.plane != "strain":
            return jax.grad(self._energy_of)(u, rho)
        edofs = jnp.asarray(self.mesh.element_dofs)
        forces = jnp.einsum("e,eab,eb->ea", self.void.stiffness(rho).astype(u.dtype),
                            jnp.asarray(self.k_lin, u.dtype), u[edofs])
        g = jnp.zeros_like(u).at[edofs].add(forces)
        if not self.nonlinear:
            return g
        idx = self.material_elements
        h, ws, gamma = self._gauss_state(u, data, idx)
        m = self.material
        gh = gamma[:, None, None, None] * h
        c_lin = jnp.asarray(linear_tangent(m.mu, m.lam, m.plane), u.dtype)
        stress = gamma[:, None, None, None] * (neo_hookean_stress_plane_strain(gh, m.mu, m.kappa)
                                               - jnp.einsum("ijkl,eqkl->eqij", c_lin, gh))
        grads = jnp.asarray(self.grads if idx is None else self.grads[idx], u.dtype)
        forces = jnp.einsum("eq,eqij,eqaj->eai", ws, stress, grads).reshape(-1, 8)
        picked = edofs if idx is None else jnp.asarray(self.mesh.element_dofs[idx])
        return g.at[picked].add(forces)

    def _correction(self, h, gamma):
        """``W_NH(gamma h) - W_lin(gamma h)`` (MPa) at one Gauss point."""
        m = self.material
        gh = gamma * h
        return (neo_hookean_energy_density(gh, m.mu, m.kappa, m.plane)
                - linear_energy_density(gh, m.mu, m.lam, m.plane))

    def _correction_tangent(self, h, gamma):
        """``d^2 [W_NH(gamma h) - W_lin(gamma h)] / dh^2`` ``[n_el, 4, 2, 2, 2, 2]`` (MPa): in
        closed form in plane strain, by autodiff in plane stress (condensed ``F33``)."""
        m = self.material
        if m.plane != "strain":
            return jax.vmap(jax.vmap(jax.hessian(self._correction), (0, None)))(h, gamma)
        g = gamma[:, None, None, None, None, None]
        c_nh = neo_hookean_tangent_plane_strain(gamma[:, None, None, None] * h, m.mu, m.kappa)
        c_lin = jnp.asarray(linear_tangent(m.mu, m.lam, m.plane), h.dtype)
        return g * g * (c_nh - c_lin)

    def element_hessians(self, u, data):
        """Element Hessians ``[n_el, 8, 8]`` (N/mm) in the DOF order of ``mesh.element_dofs``.

        With ``W = W_lin(H) + [W_NH(gamma H) - W_lin(gamma H)]``: the linear part is the
        element's constant matrix ``s_e k_lin_e`` (:attr:`k_lin`, computed once), the
        bracket's tangent is zero on void elements (``gamma = 0``) and in closed form
        elsewhere (:func:`~fem_jax.materials.neo_hookean_tangent_plane_strain`; autodiff in
        plane stress), contracted with the shape-function gradients.
        """
        rho = self._rho(data)
        ke = (self.void.stiffness(rho).astype(u.dtype)[:, None, None]
              * jnp.asarray(self.k_lin, u.dtype))
        if not self.nonlinear:
            return ke
        idx = self.material_elements
        h, ws, gamma = self._gauss_state(u, data, idx)
        tangent = self._correction_tangent(h, gamma)
        grads = jnp.asarray(self.grads if idx is None else self.grads[idx], u.dtype)
        corr = jnp.einsum("eq,eqaj,eqijkl,eqbl->eaibk", ws, grads, tangent, grads)
        return ke + self._on_material(corr.reshape(-1, 8, 8))

    def max_step(self, u, du, data):
        """Largest step ``alpha`` in (0, 1] along ``du`` keeping ``J >= j_min_ratio J(u)``.

        ``J(alpha) = det(I + gamma (H + alpha dH))`` is quadratic in ``alpha`` at each Gauss
        point; the filter takes its first crossing of ``j_min_ratio J(u)``.
        """
        if not self.nonlinear:
            return jnp.ones((), u.dtype)
        h, _, gamma = self._gauss_state(u, data, self.material_elements)
        dh, _, _ = self._gauss_state(du, data, self.material_elements)
        h = gamma[:, None, None, None] * h
        dh = gamma[:, None, None, None] * dh
        f = h + jnp.eye(2, dtype=u.dtype)
        j0 = f[..., 0, 0] * f[..., 1, 1] - f[..., 0, 1] * f[..., 1, 0]
        c1 = (f[..., 0, 0] * dh[..., 1, 1] + f[..., 1, 1] * dh[..., 0, 0]
              - f[..., 0, 1] * dh[..., 1, 0] - f[..., 1, 0] * dh[..., 0, 1])
        c2 = dh[..., 0, 0] * dh[..., 1, 1] - dh[..., 0, 1] * dh[..., 1, 0]
        root = _first_positive_root(c2, c1, (1.0 - self.j_min_ratio) * j0)
        return jnp.minimum(1.0, jnp.min(root)).astype(u.dtype)

    def active_dofs(self, data):
        """DOFs of nodes touching material (``rho > node_threshold``): bool ``[n_dofs]``."""
        solid = self.void.is_material(self._rho(data))
        touched = jnp.zeros(self.mesh.n_nodes, bool).at[jnp.asarray(self.mesh.elements)].max(
            jnp.broadcast_to(solid[:, None], (self.mesh.n_elements, 4))
        )
        return jnp.repeat(touched, 2)

    def lumped_mass(self, data, dtype=jnp.float64):
        """Row-sum lumped mass of each DOF (t), ``[n_dofs]``; element mass scales with
        ``e_min + (1 - e_min) rho`` (no penalisation: mass is proportional to material; void
        elements, ``rho <= node_threshold``, count as ``rho = 0``)."""
        rho = self.void.effective_density(self._rho(data))
        scale = self.void.e_min + (1.0 - self.void.e_min) * rho
        m_el = self.material.density * jnp.asarray(self.weights, dtype).sum(axis=1) * scale
        m_node = jnp.zeros(self.mesh.n_nodes, dtype).at[jnp.asarray(self.mesh.elements)].add(
            jnp.broadcast_to(0.25 * m_el[:, None], (self.mesh.n_elements, 4))
        )
        return jnp.repeat(m_node, 2)


@functools.partial(jax.custom_jvp, nondiff_argnums=(0,))
def _energy(term, u, rho):
    """``term``'s energy at ``u`` for densities ``rho [n_el]``, differentiated in ``u`` through
    the closed-form :meth:`ElasticTerm.gradient` (the reverse pass of the energy's autodiff
    cost 5x as much)."""
    return term._energy_of(u, rho)


def _energy_jvp(term, primals, tangents):
    u, rho = primals
    du, drho = tangents
    value = term._energy_of(u, rho)
    tangent = jnp.zeros_like(value)
    if not isinstance(du, SymbolicZero):
        tangent = tangent + jnp.vdot(term.gradient(u, {"densities": rho}), du)
    if not isinstance(drho, SymbolicZero):
        tangent = tangent + jax.jvp(lambda r: term._energy_of(u, r), (rho,), (drho,))[1]
    return value, tangent


_energy.defjvp(_energy_jvp, symbolic_zeros=True)


def _first_positive_root(a, b, c):
    """Smallest root > 0 of ``a x^2 + b x + c`` with ``c > 0`` (``+inf`` if none)."""
    inf = jnp.asarray(jnp.inf, c.dtype)
    disc = b * b - 4.0 * a * c
    sq = jnp.sqrt(jnp.maximum(disc, 0.0))
    q = -0.5 * (b + jnp.where(b >= 0, sq, -sq))
    r1 = jnp.where(a != 0, q / jnp.where(a != 0, a, 1.0), inf)
    r2 = jnp.where(q != 0, c / jnp.where(q != 0, q, 1.0), inf)
    r1 = jnp.where(r1 > 0, r1, inf)
    r2 = jnp.where(r2 > 0, r2, inf)
    return jnp.where(disc >= 0, jnp.minimum(r1, r2), inf)
