"""Boundary conditions of the three structural problems (as defined in the classical codes)."""

import numpy as np
import pytest

from fem_jax import problems
from fem_jax.problems import Material


def _node_xy(mesh, dof):
    return tuple(mesh.coords[dof // 2])


def test_mbb_matches_top88_definition():
    p = problems.mbb_beam(6, 3, volfrac=0.5)
    m = p.mesh
    fixed = np.nonzero(p.fixed)[0]
    # u_x on the 4 left-edge nodes and u_y at the bottom-right corner: 5 DOFs as in top88.
    assert fixed.size == 5
    assert set(fixed[fixed % 2 == 0] // 2) == set(m.edge_nodes("left"))
    assert [_node_xy(m, d) for d in fixed if d % 2 == 1] == [(6.0, 0.0)]
    (dof,) = np.nonzero(p.load)[0]
    assert dof % 2 == 1 and _node_xy(m, dof) == (0.0, 3.0) and p.load[dof] == -1.0
    np.testing.assert_array_equal(p.output, p.load)
    assert p.kind == "compliance" and p.volfrac == 0.5 and not p.springs.any()
    assert problems.mbb_beam(6, 3).volfrac == 0.3  # the paper's benchmark figure


def test_force_inverter_matches_textbook_definition():
    p = problems.force_inverter(8, 4, volfrac=0.3, k_in=0.1, k_out=0.1)
    m = p.mesh
    fixed = np.nonzero(p.fixed)[0]
    top = set(m.edge_nodes("top"))
    ys = {d // 2 for d in fixed if d % 2 == 1}
    xs = {d // 2 for d in fixed if d % 2 == 0}
    assert top <= ys and xs == {m.node_id(0, 0), m.node_id(0, 1)}
    assert ys - top == xs and fixed.size == len(top) + 4
    assert _node_xy(m, p.input_dof) == (0.0, 4.0) and p.input_dof % 2 == 0
    assert _node_xy(m, p.output_dof) == (8.0, 4.0) and p.output_dof % 2 == 0
    assert p.load[p.input_dof] == 1.0 and np.count_nonzero(p.load) == 1
    assert p.springs[p.input_dof] == p.springs[p.output_dof] == 0.1
    assert np.count_nonzero(p.springs) == 2 and p.output[p.output_dof] == 1.0
    assert p.kind == "mechanism" and problems.force_inverter().volfrac == 0.2


def test_gripper_definition():
    p = problems.compliant_gripper(20, 10)
    m = p.mesh
    assert p.volfrac == 0.3 and p.kind == "mechanism"
    assert _node_xy(m, p.input_dof) == (0.0, 0.0) and p.load[p.input_dof] > 0
    x_out, y_out = _node_xy(m, p.output_dof)
    assert x_out == 20.0 and 0 < y_out < 10 and p.output_dof % 2 == 1
    assert p.output[p.output_dof] == 1.0  # minimising u_y closes the jaw
    # Symmetry on the bottom edge, clamp at the top of the left edge.
    assert np.all(p.fixed[m.dofs(m.edge_nodes("bottom"), "y")])
    assert p.fixed[m.dofs([m.node_id(0, 10)])].all() and not p.fixed[p.input_dof]
    # The jaw gap is void and lies under the jaw pad; both at the right end.
    gap_rows = np.nonzero(p.passive_void.any(1))[0]
    pad_rows = np.nonzero(p.passive_solid.any(1))[0]
    assert gap_rows.max() < pad_rows.min() and p.passive_void[:, -1].any()
    assert p.design_mask.sum() == m.n_elements - p.passive_void.sum() - p.passive_solid.sum()
    # The output node sits on the jaw pad (its lower corner).
    assert y_out == pad_rows.min()


@pytest.mark.parametrize(
    "call, match",
    [
        (lambda: problems.mbb_beam(1, 3), "nelx"),
        (lambda: problems.mbb_beam(6, 3, volfrac=1.5), "volfrac"),
        (lambda: problems.force_inverter(8, 4, k_in=-1.0), "k_in"),
        (lambda: problems.compliant_gripper(20, 10, gap=0.9, pad=0.2), "gap"),
        (lambda: Material(e_min=2.0), "e_min"),
        (lambda: Material(nu=0.5), "nu"),
    ],
)
def test_bad_arguments_raise(call, match):
    with pytest.raises(ValueError, match=match):
        call()


def test_problem_arrays_are_read_only():
    p = problems.mbb_beam(6, 3)
    with pytest.raises(ValueError):
        p.load[0] = 1.0


@pytest.mark.parametrize("make, coarse, fine", [
    (problems.mbb_beam, (6, 2), (12, 4)), (problems.mbb_beam, (6, 2), (24, 8)),
    (problems.compliant_gripper, (40, 20), (80, 40))])
def test_refine_is_the_problem_built_at_the_finer_size(make, coarse, fine):
    """Refining a problem of unit elements gives the problem built on the finer grid (its
    supports, loads, springs, output and passives at the same places; the domain is scaled,
    which 2D linear elasticity does not see): the same arrays, and the same objective of a
    uniform design."""
    import jax.numpy as jnp

    from fem_jax import linear

    refined = problems.refine(make(*coarse), fine[0] // coarse[0])
    built = make(*fine)
    for name in ("fixed", "load", "springs", "output", "passive_void", "passive_solid"):
        np.testing.assert_array_equal(getattr(refined, name), getattr(built, name), err_msg=name)
    assert (refined.input_dof, refined.output_dof) == (built.input_dof, built.output_dof)
    assert refined.mesh.width == make(*coarse).mesh.width  # same domain, smaller elements
    rho = jnp.full(built.mesh.shape, 0.5)
    np.testing.assert_allclose(float(linear.objective(refined, rho)),
                               float(linear.objective(built, rho)), rtol=1e-10)


def test_refine_keeps_a_support_s_extent():
    """The inverter clamps the two lowest nodes of its left edge (one element edge): refined
    by 3, the four fine nodes along that edge are clamped; factor 1 changes nothing."""
    p = problems.force_inverter(8, 4)
    r = problems.refine(p, 3)
    clamped = np.nonzero(r.fixed.reshape(-1, 2).all(axis=1))[0]
    np.testing.assert_array_equal(r.mesh.coords[clamped], [[0, 0], [0, 1 / 3], [0, 2 / 3],
                                                           [0, 1]])
    same = problems.refine(p, 1)
    np.testing.assert_array_equal(same.fixed, p.fixed)
    with pytest.raises(ValueError, match="factor"):
        problems.refine(p, 0)
