"""Strain-energy densities of the solid: compressible Neo-Hookean and linear elasticity.

Units: mm, N, MPa (energy densities in N mm / mm^3 = MPa), mass density in t / mm^3 (so that
forces come out in N with times in s). Every density is a function of the 2x2 in-plane
displacement gradient ``H = grad u`` (``F = I + H``) at one quadrature point.

Neo-Hookean energy (the compressible form of the deal.II code gallery's finite-strain example)::

    W(F3) = kappa / 4 (J^2 - 1 - 2 ln J) + mu / 2 (J^(-2/3) tr(F3^T F3) - 3),  J = det F3,

with ``mu = E / (2 (1 + nu))`` and ``kappa = E / (3 (1 - 2 nu))``; its linearisation at ``F = I``
is linear elasticity with Lame constants ``lam = kappa - 2 mu / 3`` and ``mu`` (the same E, nu).

Planar reduction. ``plane="strain"`` (default) sets ``F33 = 1``. The gripper fingers are
extruded parts 20 mm deep whose beams are only a few mm wide in the plane: the out-of-plane
dimension is much larger than the in-plane section, so out-of-plane strain is constrained
(plane strain), unlike a thin sheet loaded in its plane (plane stress). ``plane="stress"``
finds the stretch ``F33 > 0`` with ``dW/dF33 = 0`` by a few Newton iterations per quadrature
point; its derivatives come from the implicit function theorem (a custom JVP), so the gradient
is the plane-stress stress and the Hessian includes the static condensation of ``F33``.
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np

__all__ = ["Material", "linear_energy_density", "neo_hookean_energy_density",
           "neo_hookean_stress_plane_strain", "neo_hookean_tangent_plane_strain",
           "linear_tangent"]

_MODELS = ("neo_hookean", "linear")
_PLANES = ("strain", "stress")
_PLANE_STRESS_ITERS = 8


@dataclasses.dataclass(frozen=True)
class Material:
    """Isotropic solid. Static (hashable): part of a scene's configuration.

    Attributes:
      E: Young's modulus (MPa, > 0). Default: Elastic-50A-like elastomer of the grippers.
      nu: Poisson's ratio, in (-1, 0.5).
      model: ``"neo_hookean"`` (finite strain) or ``"linear"`` (small-strain elasticity).
      plane: ``"strain"`` (``F33 = 1``, default, extruded parts) or ``"stress"``.
      thickness: out-of-plane thickness (mm, > 0): energies and forces are per this thickness.
      density: mass density (t / mm^3, >= 0): only read by scenes with inertia.
    """

    E: float = 1.5
    nu: float = 0.45
    model: str = "neo_hookean"
    plane: str = "strain"
    thickness: float = 20.0
    density: float = 1.1e-9

    def __post_init__(self):
        if not (self.E > 0 and math.isfinite(self.E)):
            raise ValueError(f"Material: E must be finite and > 0, got {self.E!r}")
        if not (-1.0 < self.nu < 0.5):
            raise ValueError(f"Material: nu must lie in (-1, 0.5), got {self.nu!r}")
        if self.model not in _MODELS:
            raise ValueError(f"Material: model must be one of {_MODELS}, got {self.model!r}")
        if self.plane not in _PLANES:
            raise ValueError(f"Material: plane must be one of {_PLANES}, got {self.plane!r}")
        if not self.thickness > 0:
            raise ValueError(f"Material: thickness must be > 0, got {self.thickness!r}")
        if not self.density >= 0:
            raise ValueError(f"Material: density must be >= 0, got {self.density!r}")

    @property
    def mu(self) -> float:
        """Shear modulus (MPa)."""
        return self.E / (2.0 * (1.0 + self.nu))

    @property
    def kappa(self) -> float:
        """Bulk modulus (MPa)."""
        return self.E / (3.0 * (1.0 - 2.0 * self.nu))

    @property
    def lam(self) -> float:
        """First Lame constant (MPa) of the 3-D solid."""
        return self.kappa - 2.0 * self.mu / 3.0


def _lam_eff(mu, lam, plane):
    """Lame's lambda in plane strain; ``2 lam mu / (lam + 2 mu)`` in plane stress."""
    return lam if plane == "strain" else 2.0 * lam * mu / (lam + 2.0 * mu)


def linear_energy_density(H, mu, lam, plane: str = "strain"):
    """Small-strain energy ``mu eps:eps + lam/2 tr(eps)^2`` (MPa) of ``H`` ``[2, 2]``.

    In plane stress ``lam`` is replaced by ``2 lam mu / (lam + 2 mu)`` (``sigma33 = 0``).
    """
    eps = 0.5 * (H + H.T)
    lam_eff = _lam_eff(mu, lam, plane)
    return mu * jnp.sum(eps * eps) + 0.5 * lam_eff * jnp.trace(eps) ** 2


def linear_tangent(mu, lam, plane: str = "strain") -> np.ndarray:
    """``d^2 W_lin / dH^2`` ``[2, 2, 2, 2]`` (MPa) of :func:`linear_energy_density`, a
    constant: ``mu (d_ik d_jl + d_il d_jk) + lam_eff d_ij d_kl``."""
    lam_eff = _lam_eff(mu, lam, plane)
    d = np.eye(2)
    return (mu * (np.einsum("ik,jl->ijkl", d, d) + np.einsum("il,jk->ijkl", d, d))
            + lam_eff * np.einsum("ij,kl->ijkl", d, d))


def _nh_3d(j2, i1_2d, f33, mu, kappa):
    """Neo-Hookean density with in-plane ``det F = j2``, ``tr(F^T F) = i1_2d`` and stretch f33."""
    j = j2 * f33
    return 0.25 * kappa * (j * j - 1.0 - 2.0 * jnp.log(j)) + 0.5 * mu * (
        j ** (-2.0 / 3.0) * (i1_2d + f33 * f33) - 3.0
    )


def _dw_ds(s, j2, i1, mu, kappa):
    """``d/ds`` of the 3-D density at ``F33 = exp(s)`` (chain rule through ``J = j2 e^s``)."""
    f2 = jnp.exp(2.0 * s)
    j = j2 * jnp.exp(s)
    return 0.5 * kappa * (j * j - 1.0) + mu * j ** (-2.0 / 3.0) * (f2 - (i1 + f2) / 3.0)


def _d2w_ds2(s, j2, i1, mu, kappa):
    f2 = jnp.exp(2.0 * s)
    j = j2 * jnp.exp(s)
    jm = j ** (-2.0 / 3.0)
    return kappa * j * j + mu * jm * ((-2.0 / 3.0) * (f2 - (i1 + f2) / 3.0) + (4.0 / 3.0) * f2)


def _newton_log_f33(j2, i1, mu, kappa):
    """Log out-of-plane stretch ``s`` with ``dW/ds = 0`` (plane stress), by Newton from the
    small-strain guess ``eps33 = -lam / (lam + 2 mu) tr(eps)``."""
    s0 = -jnp.log(j2) * (1.0 - 6.0 * mu / (3.0 * kappa + 4.0 * mu))

    def body(_, s):
        return s - _dw_ds(s, j2, i1, mu, kappa) / _d2w_ds2(s, j2, i1, mu, kappa)

    return jax.lax.fori_loop(0, _PLANE_STRESS_ITERS, body, s0)


@jax.custom_jvp
def _log_f33(j2, i1, mu, kappa):
    return _newton_log_f33(j2, i1, mu, kappa)


@_log_f33.defjvp
def _log_f33_jvp(primals, tangents):
    """Implicit function theorem: ``ds = -(W_s,j2 dj2 + W_s,i1 di1) / W_ss``. Written with
    ``_log_f33`` itself so that it can be differentiated again (Hessians)."""
    j2, i1, mu, kappa = primals
    dj2, di1, _, _ = tangents
    s = _log_f33(j2, i1, mu, kappa)
    _, w_sx = jax.jvp(lambda a, b: _dw_ds(s, a, b, mu, kappa), (j2, i1), (dj2, di1))
    return s, -w_sx / _d2w_ds2(s, j2, i1, mu, kappa)


def _plane_strain_terms(H, mu, kappa):
    """Per point of ``H [..., 2, 2]``: ``F``, whether ``J > 0``, ``J`` (1 where not),
    ``I1 + 1``, ``B``, ``B'``, ``A'`` and ``cof F`` of ``W = A(J) + B(J) (I1 + 1)`` (see
    :func:`neo_hookean_tangent_plane_strain`)."""
    F = jnp.eye(2, dtype=H.dtype) + H
    j = F[..., 0, 0] * F[..., 1, 1] - F[..., 0, 1] * F[..., 1, 0]
    ok = j > 0
    j = jnp.where(ok, j, 1.0)
    i1p = jnp.sum(F * F, axis=(-2, -1)) + 1.0
    b = 0.5 * mu * j ** (-2.0 / 3.0)
    b1 = (-2.0 / 3.0) * b / j
    a1 = 0.5 * kappa * (j - 1.0 / j)
    cof = jnp.stack([jnp.stack([F[..., 1, 1], -F[..., 1, 0]], -1),
                     jnp.stack([-F[..., 0, 1], F[..., 0, 0]], -1)], -2)
    return F, ok, j, i1p, b, b1, a1, cof


def neo_hookean_stress_plane_strain(H, mu, kappa):
    """``dW / dH`` ``[..., 2, 2]`` (MPa, the first Piola stress) of the plane-strain
    Neo-Hookean density at ``H [..., 2, 2]``, in closed form (equal to autodiff of
    :func:`neo_hookean_energy_density`); zero where ``det(I + H) <= 0``.

    With ``W = A(J) + B(J) (I1 + 1)`` as in :func:`neo_hookean_tangent_plane_strain`:
    ``dW/dF = (A' + B' (I1 + 1)) cof F + 2 B F``.
    """
    F, ok, _, i1p, b, b1, a1, cof = _plane_strain_terms(H, mu, kappa)
    p = (a1 + b1 * i1p)[..., None, None] * cof + (2.0 * b)[..., None, None] * F
    return jnp.where(ok[..., None, None], p, 0.0)


def neo_hookean_tangent_plane_strain(H, mu, kappa):
    """``d^2 W / dH^2`` ``[..., 2, 2, 2, 2]`` (MPa) of the plane-strain Neo-Hookean density at
    ``H [..., 2, 2]``, in closed form (equal to autodiff of :func:`neo_hookean_energy_density`);
    zero where ``det(I + H) <= 0``.

    With ``W = A(J) + B(J) (I1 + 1)``, ``A = kappa/4 (J^2 - 1 - 2 ln J) - 3 mu / 2``,
    ``B = mu/2 J^(-2/3)``, ``dJ/dF = cof F`` and ``d^2 J/dF00 dF11 = -d^2 J/dF01 dF10 = 1``::

        d2W = (A'' + B'' (I1 + 1)) cof F (x) cof F + (A' + B' (I1 + 1)) d2J
              + 2 B' (cof F (x) F + F (x) cof F) + 2 B I
    """
    F, ok, j, i1p, b, b1, a1, cof = _plane_strain_terms(H, mu, kappa)
    b2 = (-5.0 / 3.0) * b1 / j
    a2 = 0.5 * kappa * (1.0 + 1.0 / (j * j))
    d2j = np.zeros((2, 2, 2, 2))
    d2j[0, 0, 1, 1] = d2j[1, 1, 0, 0] = 1.0
    d2j[0, 1, 1, 0] = d2j[1, 0, 0, 1] = -1.0
    eye4 = np.einsum("ik,jl->ijkl", np.eye(2), np.eye(2))
    ex = lambda x: x[..., None, None, None, None]  # noqa: E731
    outer = lambda p, q: p[..., :, :, None, None] * q[..., None, None, :, :]  # noqa: E731
    t = (ex(a2 + b2 * i1p) * outer(cof, cof) + ex(a1 + b1 * i1p) * jnp.asarray(d2j, H.dtype)
         + ex(2.0 * b1) * (outer(cof, F) + outer(F, cof)) + ex(2.0 * b) * jnp.asarray(
             eye4, H.dtype))
    return jnp.where(ex(ok), t, 0.0)


def neo_hookean_energy_density(H, mu, kappa, plane: str = "strain"):
    """Compressible Neo-Hookean density (MPa) of ``H`` ``[2, 2]`` (see the module docstring).

    Returns ``+inf`` where ``det(I + H) <= 0`` (an inverted point): a line search on the energy
    rejects such states, and no NaN is produced (gradients there are zero, never NaN).
    """
    F = jnp.eye(2, dtype=H.dtype) + H
    j2 = F[0, 0] * F[1, 1] - F[0, 1] * F[1, 0]
    ok = j2 > 0
    j2s = jnp.where(ok, j2, 1.0)
    i1 = jnp.sum(F * F)
    if plane == "strain":
        w = _nh_3d(j2s, i1, 1.0, mu, kappa)
    else:
        mu_, kappa_ = jnp.asarray(mu, H.dtype), jnp.asarray(kappa, H.dtype)
        s = _log_f33(j2s, i1, mu_, kappa_)
        w = _nh_3d(j2s, i1, jnp.exp(s), mu, kappa)
    return jnp.where(ok, w, jnp.inf)
