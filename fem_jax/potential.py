"""The incremental potential: a sum of composable energy terms minimised by Newton.

A *term* is a static object with

* ``energy(u, data) -> scalar`` (N mm), a pure JAX function of the displacement ``u [n_dofs]``
  (mm) and of the per-design ``data`` dict (each term reads only its own keys);
* optionally ``element_hessians(u, data) -> [n_el, 8, 8]``, its Hessian in element form on the
  structured mesh (terms without it, like the linear load term, have a zero Hessian; Newton
  projects the summed element matrices to positive semi-definite where it needs to);
* optionally ``max_step(u, du, data) -> scalar`` in (0, 1], the largest admissible step along
  ``du`` (a step filter such as "no element inverts").

:class:`IncrementalPotential` sums them; its gradient is ``jax.grad`` of the summed energy.
Terms present are exactly the effects a scene asks for: a scene without inertia has no
:class:`InertiaTerm`, so nothing of it is computed. Contact adds terms of the same shape.
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp

__all__ = ["IncrementalPotential", "LoadTerm", "InertiaTerm", "CoupledHessian",
           "coupling_hessian"]


class CoupledHessian(NamedTuple):
    """Hessian of a potential whose terms couple DOFs of different elements (contact between
    two bodies, or a body and a moving obstacle's pose):
    ``K = sum_e P_e^T (elements_e + contact_e) P_e + sum_p Q_p^T pairs_p Q_p``.

    Attributes:
      elements: ``[n_el, 8, 8]`` element matrices that Newton may project to PSD.
      contact: ``[n_el, 8, 8]`` element-diagonal blocks of the coupling terms (exact).
      pairs: ``[n_pairs, 16, 16]`` off-diagonal coupling blocks (zero 8x8 diagonal blocks;
        exact).
      pair_dofs: int ``[n_pairs, 16]`` DOFs of each coupling block.
      contact_psd, pairs_psd: the same blocks from each coupling term projected to positive
        semi-definite (per pair, as IPC does): Newton's fallback where the exact tangent is not
        positive definite. Newton starts from the exact blocks because the projected ones
        converge only linearly where a pair's Hessian has negative curvature (an object
        sliding along the body: 0.88 per iteration measured, docs/benchmarks.md).
    """

    elements: jax.Array
    contact: jax.Array
    pairs: jax.Array
    pair_dofs: jax.Array
    contact_psd: jax.Array
    pairs_psd: jax.Array

    def projected(self, project=True) -> CoupledHessian:
        """The coupling blocks projected to PSD where ``project`` (bool, traced or not);
        ``elements`` as they are."""
        return self._replace(contact=jnp.where(project, self.contact_psd, self.contact),
                             pairs=jnp.where(project, self.pairs_psd, self.pairs))


def coupling_hessian(h, h_psd, element_a, element_b, pair_dofs, n_elements) -> CoupledHessian:
    """:class:`CoupledHessian` of pairs of elements from their Hessians ``h [P, 16, 16]``
    (exact) and ``h_psd`` (projected), in the DOF order ``pair_dofs [P, 16]`` of elements
    ``element_a [P]`` then ``element_b [P]`` (of ``n_elements``): the 8 x 8 diagonal blocks go
    to the element blocks, the rest stays in the pairs."""

    def split(m):
        contact = jnp.zeros((n_elements, 8, 8), m.dtype)
        contact = contact.at[element_a].add(m[:, :8, :8]).at[element_b].add(m[:, 8:, 8:])
        return contact, m.at[:, :8, :8].set(0.0).at[:, 8:, 8:].set(0.0)

    contact, pairs = split(h)
    contact_psd, pairs_psd = split(h_psd)
    return CoupledHessian(jnp.zeros((n_elements, 8, 8), h.dtype), contact, pairs, pair_dofs,
                          contact_psd, pairs_psd)


@dataclasses.dataclass(frozen=True)
class LoadTerm:
    """Dead load: ``-f . u`` with ``f = data["f_ext"]`` ``[n_dofs]`` (N)."""

    def energy(self, u, data):
        return -jnp.dot(data["f_ext"], u)


@dataclasses.dataclass(frozen=True, eq=False)
class InertiaTerm:
    """Newmark inertia: ``|u - u_tilde|_M^2 / (2 beta dt^2)`` with a lumped mass.

    Reads ``data["u_tilde"]`` ``[n_dofs]`` (mm, the Newmark predictor), ``data["mass"]``
    ``[n_dofs]`` (t, lumped) and ``data["inertia_coef"]`` (``1 / (beta dt^2)``, 1/s^2). Its
    stationarity with the other terms is ``M a_{n+1} + f_int(u_{n+1}) = f_ext``.

    Attributes:
      element_dofs: ``mesh.element_dofs`` ``[n_el, 8]``, to spread the diagonal Hessian over
        element matrices (each element carries its share ``1 / n_el_at_node``).
      share: ``[n_el, 8]`` the fraction of each DOF's mass given to each element's matrix.
    """

    element_dofs: jax.Array
    share: jax.Array

    @classmethod
    def create(cls, mesh):
        edofs = jnp.asarray(mesh.element_dofs)
        count = jnp.zeros(mesh.n_dofs).at[edofs.reshape(-1)].add(1.0)
        return cls(edofs, 1.0 / count[edofs])

    def energy(self, u, data):
        r = u - data["u_tilde"]
        return 0.5 * data["inertia_coef"] * jnp.sum(data["mass"] * r * r)

    def element_hessians(self, u, data):
        diag = data["inertia_coef"] * data["mass"][self.element_dofs] * self.share.astype(u.dtype)
        return jax.vmap(jnp.diag)(diag)


@dataclasses.dataclass(frozen=True)
class IncrementalPotential:
    """Sum of terms (see the module docstring). Static: close over it in ``jit``."""

    terms: tuple

    def energy(self, u, data):
        """Total energy (N mm)."""
        return sum(t.energy(u, data) for t in self.terms)

    def gradient(self, u, data):
        """``d energy / du`` ``[n_dofs]`` (N)."""
        return jax.grad(self.energy)(u, data)

    def value_and_gradient(self, u, data):
        return jax.value_and_grad(self.energy)(u, data)

    def element_hessians(self, u, data):
        """Summed element Hessians ``[n_el, 8, 8]`` (N/mm), or a :class:`CoupledHessian` when
        a term couples elements."""
        parts = [t.element_hessians(u, data) for t in self.terms
                 if hasattr(t, "element_hessians")]
        if not parts:
            raise ValueError("IncrementalPotential: no term provides element_hessians")
        coupled = [p for p in parts if isinstance(p, CoupledHessian)]
        elements = sum(p for p in parts if not isinstance(p, CoupledHessian))
        if not coupled:
            return elements
        return CoupledHessian(elements + sum(c.elements for c in coupled),
                              sum(c.contact for c in coupled),
                              jnp.concatenate([c.pairs for c in coupled]),
                              jnp.concatenate([c.pair_dofs for c in coupled]),
                              sum(c.contact_psd for c in coupled),
                              jnp.concatenate([c.pairs_psd for c in coupled]))

    def max_step(self, u, du, data):
        """Largest admissible step in (0, 1] along ``du`` over all terms with a filter."""
        alpha = jnp.ones((), u.dtype)
        for t in self.terms:
            if hasattr(t, "max_step"):
                alpha = jnp.minimum(alpha, t.max_step(u, du, data))
        return alpha
