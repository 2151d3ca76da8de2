"""A model is a set of terms: a term added in this file alone joins every part of the house.

Issue 28, item 1. :class:`CrosslinkTerm` (harmonic crosslinkers between chosen pairs of
network nodes, a standard manipulation of fibre networks) is written here, and the
fiber model gets it by one line (:class:`CrosslinkedFiber`). Nothing in ``asestiff``
knows it: energies, forces, stress, the Hessian and its blocks, the compiled optimizer
loop and the quasistatic path must all take it, checked against finite differences and
against the model without it.
"""

import numpy as np
import pytest
from conftest import FD_RTOL, assert_close_scaled, numerical_forces, numerical_stress

from asestiff import LBFGS, FiberCalculator, QuasistaticPath, apply_strain
from asestiff.calculators.terms import Term, TermLists, parameters_of
from asestiff.kernels.central import SPRING
from asestiff.kernels.relax import energy_gradient
from asestiff.structures import fiber_network


class CrosslinkTerm(Term):
    """(k_crosslink/2) Σ (ℓ − ℓ_0)² / ℓ_0 over ``calc.crosslinks`` (M, 2), with
    ``calc.crosslink_shifts`` (M, 3) and ``calc.crosslink_rest`` (M,)."""

    name = "energy_crosslink"
    kind = "central"
    parameters = {"k_crosslink": 0.5}
    zero_allowed = ("k_crosslink",)

    def build(self, calc, ctx):
        i, j = calc.crosslinks[:, 0], calc.crosslinks[:, 1]
        rest = calc.crosslink_rest
        return (i, j, ctx.offsets(calc.crosslink_shifts, i, j), rest,
                calc.parameters["k_crosslink"] / rest, SPRING)


class CrosslinkedFiber(FiberCalculator):
    """The fiber model with crosslinkers: its terms, and one more."""

    terms = FiberCalculator.terms + (CrosslinkTerm(),)

    def __init__(self, crosslinks, crosslink_shifts, crosslink_rest, *args, **kwargs):
        self.crosslinks = np.ascontiguousarray(crosslinks, dtype=np.int64)
        self.crosslink_shifts = np.ascontiguousarray(crosslink_shifts, dtype=np.int64)
        self.crosslink_rest = np.ascontiguousarray(crosslink_rest, dtype=float)
        super().__init__(*args, **kwargs)  # k_crosslink too: a parameter of its terms

    def copy(self):
        return self._copy_reference_to(CrosslinkedFiber(
            self.crosslinks, self.crosslink_shifts, self.crosslink_rest, self.bonds,
            self.rest_lengths, self.shifts, self.bend_pairs, self.rest_angles,
            inclusions=self.inclusions, n_atoms=self.n_atoms, **self.scalar_parameters()))


def fiber_kwargs(calc):
    """The keyword arguments of a FiberCalculator like ``calc`` (its own parameters only)."""
    return dict(inclusions=calc.inclusions, n_atoms=calc.n_atoms,
                **{k: calc.parameters[k] for k in FiberCalculator.parameter_names})


def crosslinked(atoms, n_links=12, seed=0, prestretch=0.85):
    """``atoms`` (a fiber network) with its calculator replaced by a :class:`CrosslinkedFiber`
    that ties ``n_links`` random pairs of network nodes 1.0–2.5 apart (minimum image), at
    rest lengths ``prestretch`` × their length (so the crosslinks carry load)."""
    calc = atoms.calc
    dim = 3 if atoms.pbc[2] else 2
    x = atoms.positions[:, :dim]
    h = atoms.cell.array[:dim, :dim]
    nodes = np.flatnonzero(calc.inclusions["body"] < 0) if calc.inclusions else np.arange(len(x))
    rng = np.random.default_rng(seed)
    links, shifts, rest = [], [], []
    while len(links) < n_links:
        i, j = rng.choice(nodes, 2, replace=False)
        s = x[j] @ np.linalg.inv(h) - x[i] @ np.linalg.inv(h)
        shift = -np.rint(s)
        length = np.linalg.norm((s + shift) @ h)
        if 1.0 < length < 2.5:
            links.append((i, j))
            shifts.append(np.concatenate([shift, np.zeros(3 - dim)]).astype(int))
            rest.append(prestretch * length)
    atoms.calc = CrosslinkedFiber(np.array(links), np.array(shifts), np.array(rest),
                                  calc.bonds, calc.rest_lengths, calc.shifts, calc.bend_pairs,
                                  calc.rest_angles, **fiber_kwargs(calc))
    return atoms


@pytest.fixture(params=[2, 3], ids=["2D", "3D"])
def network(request):
    atoms = fiber_network(z=4.0, phi0=0.0 if request.param == 2 else 0.2, L=5,
                          dim=request.param, seed=1)
    return crosslinked(atoms)


def test_the_model_is_its_terms_and_the_new_term_is_one_of_them(network):
    calc = network.calc
    assert calc.part_names == ("energy_repulsion", "energy_stretch", "energy_bend",
                               "energy_crosslink")
    assert calc.default_parameters == {"mu_R": 100.0, "mu": 1.0, "kappa": 1e-4,
                                       "k_crosslink": 0.5, "skin": 0.3}
    assert "energy_crosslink" in calc.implemented_properties
    energy = network.get_potential_energy()
    parts = [calc.results[name] for name in calc.part_names]
    assert calc.results["energy_crosslink"] > 0
    assert energy == pytest.approx(sum(parts), rel=1e-14)
    dim = 3 if network.pbc[2] else 2
    out = calc.evaluate(np.ascontiguousarray(network.positions[:, :dim]), network.cell.array)
    assert out["n_active"]["energy_crosslink"] == len(calc.crosslinks)
    assert set(calc.term_list("energy_crosslink")[0]) <= set(calc.crosslinks[:, 0])


def test_without_stiffness_the_new_term_leaves_the_model_as_it_was(network):
    dim = 3 if network.pbc[2] else 2
    x = np.ascontiguousarray(network.positions[:, :dim])
    calc = network.calc
    base = FiberCalculator(calc.bonds, calc.rest_lengths, calc.shifts, calc.bend_pairs,
                           calc.rest_angles, **fiber_kwargs(calc))
    calc.set(k_crosslink=0.0)
    with_term = calc.evaluate(x, network.cell.array, stress=True)
    without = base.evaluate(x, network.cell.array, stress=True)
    assert with_term["energy"] == without["energy"]  # + 0.0: to the bit
    assert np.array_equal(with_term["forces"], without["forces"])
    assert np.array_equal(with_term["virial"], without["virial"])


def test_forces_and_stress_of_the_new_term_are_its_energy_derivatives(network):
    apply_strain(network, -0.05, 0.03)
    network.calc.set(mu_R=0.0)  # smooth: no contact may switch within the difference step
    assert_close_scaled(network.get_forces()[:, :3 if network.pbc[2] else 2],
                        numerical_forces(network), FD_RTOL, "forces")
    assert_close_scaled(network.get_stress(), numerical_stress(network), FD_RTOL, "stress")


def test_hessian_and_blocks_of_the_new_term(network):
    dim = 3 if network.pbc[2] else 2
    calc = network.calc
    calc.set(mu_R=0.0)
    x = np.ascontiguousarray(network.positions[:, :dim])
    cell = network.cell.array
    hess = calc.hessian(x, cell).toarray()
    step = 1e-6
    numeric = np.zeros_like(hess)
    for a in range(x.size):
        xp, xm = x.copy().ravel(), x.copy().ravel()
        xp[a] += step
        xm[a] -= step
        fp = calc.evaluate(xp.reshape(x.shape), cell)["forces"].ravel()
        fm = calc.evaluate(xm.reshape(x.shape), cell)["forces"].ravel()
        numeric[:, a] = -(fp - fm) / (2 * step)
    assert_close_scaled(hess, numeric, 1e-6, "hessian")
    blocks = calc.hessian_blocks(x, cell, psd=False)
    for n in range(len(x)):
        assert np.allclose(blocks[n], hess[n * dim:(n + 1) * dim, n * dim:(n + 1) * dim],
                           rtol=1e-12, atol=1e-14)


def test_the_compiled_loop_takes_the_new_term(network):
    dim = 3 if network.pbc[2] else 2
    calc = network.calc
    x = np.ascontiguousarray(network.positions[:, :dim])
    lists = calc.verlet.ensure(x, network.cell.array)
    assert isinstance(lists, TermLists) and len(lists[0]) == 3  # three central terms
    g = np.empty(x.size)
    e = energy_gradient(x.ravel().copy(), dim, *lists, g)
    out = calc.evaluate(x, network.cell.array)
    assert e == pytest.approx(out["energy"], rel=1e-13)
    assert np.allclose(-g.reshape(x.shape), out["forces"], rtol=1e-12, atol=1e-15)
    before = network.get_potential_energy()
    opt = LBFGS(network)
    assert opt.run(fmax=1e-8, steps=20_000), opt.result.message
    assert network.get_potential_energy() < before


def test_a_path_relaxes_a_model_with_the_new_term_and_its_copy_keeps_it(network):
    path = QuasistaticPath(network)
    path.strain(-0.03)
    res = path.relax(1e-8, 50_000)
    assert res.converged, res.message
    copy = network.calc.copy()
    assert type(copy) is CrosslinkedFiber and copy.parameters == network.calc.parameters
    assert np.array_equal(copy.crosslinks, network.calc.crosslinks)


def test_two_defaults_for_one_parameter_are_refused():
    class Other(CrosslinkTerm):
        parameters = {"k_crosslink": 1.0}

    with pytest.raises(ValueError, match="k_crosslink"):
        parameters_of((CrosslinkTerm(), Other()))
