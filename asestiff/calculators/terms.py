"""A model is a set of terms: each a law of :mod:`asestiff.kernels`, a list builder, a name.

A :class:`Term` is one energy part of a model (``energy_repulsion``,
``energy_rope``, ``energy_stretch``, ...). It says

* its **kind**, the family of compiled laws its list is written for:
  ``'central'`` (:mod:`asestiff.kernels.central`: a function of one distance,
  the law chosen by the list's mode, e.g. ``REPULSIVE``, ``ROPE``, ``SPRING``)
  or ``'bend'`` (:mod:`asestiff.kernels.bend`: an angle at a shared node);
* its **parameters**, with their defaults (the calculator's
  ``default_parameters`` are the union over its terms, plus the skin);
* how its **list** is built at a configuration (:meth:`Term.build`, from the
  calculator's topology and parameters and a :class:`BuildContext`);
* its **observables** (e.g. the rope term's tensions), as methods.

Everything else is the same code for every term of a kind: energy, forces and
virial, the Hessian, its diagonal blocks and the affine response
(:data:`KINDS`), in the calculator (:class:`asestiff.calculators.base.StiffCalculator`)
and in the optimizer's compiled loop (:mod:`asestiff.kernels.relax`), which
takes the lists grouped by kind: ``(central, bends)``, each a tuple of lists.
Adding a term of an existing kind to a model is a :class:`Term` subclass and
its place in the model's ``terms`` (``tests/test_terms.py`` adds a tether); a
new kind of law is a kernel module and an entry in :data:`KINDS` and in
:func:`asestiff.kernels.relax.energy_gradient_virial`.
"""

from abc import ABC, abstractmethod

import numpy as np

from ..kernels.bend import (bend_terms, bend_terms_affine, bend_terms_hessian,
                            bend_terms_hessian_blocks)
from ..kernels.central import (pair_terms, pair_terms_affine, pair_terms_hessian,
                               pair_terms_hessian_blocks, pair_terms_near_contact)
from ..kernels.neighbors import _image_offsets

__all__ = ["Term", "BuildContext", "TermLists", "KINDS", "Kind", "empty_list",
           "parameters_of"]


class Kind:
    """The compiled laws of one kind of term list, called the same way for every term.

    Each function takes the positions ``x_nc`` (N, dim) and one list of the kind.
    """

    def __init__(self, name, energy, hessian, blocks, affine, empty, size, near=None):
        self.name = name
        #: ``energy(x, lst, want_forces, f_nc, virial) -> (energy, n_active, signature)``
        self.energy = energy
        #: ``hessian(x, lst, psd) -> (rows, cols, values)`` (COO, dof dim·n + c)
        self.hessian = hessian
        #: ``blocks(x, lst, psd, blocks_ndd)``: adds the diagonal blocks
        self.blocks = blocks
        #: ``affine(x, lst, axis, xi_nc) -> born``: adds Ξ, returns ∂²H/∂γ²
        self.affine = affine
        #: ``empty(dim)``: a list of no terms
        self.empty = empty
        #: ``size(lst)``: the number of terms in the list
        self.size = size
        #: ``near(x, lst, reach) -> (a, gap, d)``: the contacts of a one-sided repulsive
        #: list within ``reach`` (:func:`asestiff.kernels.central.pair_terms_near_contact`);
        #: None: a kind without contacts
        self.near = near


def _central_energy(x, lst, want, f, vir):
    return pair_terms(x, *lst[:5], lst[5], want, f, vir)


def _bend_energy(x, lst, want, f, vir):
    if not len(lst[0]):
        return 0.0, 0, 0
    return bend_terms(x, *lst, want, f, vir), len(lst[0]), 0


def _bend_hessian(x, lst, psd):
    if not len(lst[0]):
        return np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0)
    return bend_terms_hessian(x, *lst, psd)


def _bend_blocks(x, lst, psd, blocks):
    if len(lst[0]):
        bend_terms_hessian_blocks(x, *lst, psd, blocks)


def _bend_affine(x, lst, axis, xi):
    return bend_terms_affine(x, *lst, axis, xi) if len(lst[0]) else 0.0


def _empty_central(dim, mode=0):
    return (np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros((0, dim)), np.zeros(0),
            np.zeros(0), int(mode))


def _empty_bends(dim):
    return (np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0, np.int64),
            np.zeros((0, dim)), np.zeros((0, dim)), np.zeros(0), np.zeros(0))


#: The kinds of term lists, in the order the compiled loop takes them.
KINDS = {
    "central": Kind("central", _central_energy,
                    lambda x, lst, psd: pair_terms_hessian(x, *lst[:5], lst[5], psd),
                    lambda x, lst, psd, blocks: pair_terms_hessian_blocks(x, *lst[:5], lst[5],
                                                                          psd, blocks),
                    lambda x, lst, axis, xi: pair_terms_affine(x, *lst[:5], lst[5], axis, xi),
                    _empty_central, lambda lst: len(lst[0]),
                    near=lambda x, lst, reach: pair_terms_near_contact(x, *lst[:4], lst[5],
                                                                       reach)),
    "bend": Kind("bend", _bend_energy, _bend_hessian, _bend_blocks, _bend_affine, _empty_bends,
                 lambda lst: len(lst[0])),
}


def empty_list(kind, dim):
    """A list of no terms of ``kind`` ('central' or 'bend') in ``dim`` dimensions."""
    return KINDS[kind].empty(dim)


def _contiguous(lst):
    """The list with C-contiguous arrays of the kernels' dtypes (the compiled loop takes
    the lists of one kind as a homogeneous tuple: one type for all)."""
    out = []
    for a in lst:
        if isinstance(a, np.ndarray):
            dtype = np.int64 if np.issubdtype(a.dtype, np.integer) else np.float64
            out.append(np.ascontiguousarray(a, dtype=dtype))
        else:
            out.append(int(a))
    return tuple(out)


class TermLists(tuple):
    """The lists of a model's terms at one build: the tuple ``(central, bends)`` that the
    compiled loop takes (each a tuple of the lists of that kind, never empty: a kind no
    term has gets one empty list), with the lists by term name in :attr:`by_name`."""

    def __new__(cls, terms, lists, dim):
        by_kind = {kind: [] for kind in KINDS}
        for term, lst in zip(terms, lists):
            by_kind[term.kind].append(_contiguous(lst))
        grouped = tuple(tuple(by_kind[k]) if by_kind[k] else (empty_list(k, dim),)
                        for k in KINDS)
        self = tuple.__new__(cls, grouped)
        self.terms = tuple(terms)
        self.by_name = {term.name: lst for term, lst in zip(terms, lists)}
        return self

    def __getnewargs__(self):  # pickling (a path's checkpoint keeps its lists)
        return (self.terms, tuple(self.by_name[t.name] for t in self.terms),
                self[0][0][2].shape[1])

    def items(self):
        """``(term, list)`` pairs in the model's order."""
        return ((term, self.by_name[term.name]) for term in self.terms)


class BuildContext:
    """What every term's build of one configuration shares (computed once per build).

    Attributes
    ----------
    x_nc : (N, dim) float
        Positions (checked).
    cell : (dim, dim) float
    dim : int
    skin : float
        Verlet skin of the build (length).
    geometry : CellGeometry
        The cell's cached geometry (reduced basis, pair-search layout).
    flags : (N, dim) int64
        Image flags of ``x_nc`` (:mod:`asestiff.calculators.base`, "Image flags").
    h_topology : (dim, dim) float
        The cell in the rows the topology's shifts count.
    """

    def __init__(self, x_nc, cell, dim, skin, geometry, flags, h_topology):
        self.x_nc, self.cell, self.dim, self.skin = x_nc, cell, dim, skin
        self.geometry, self.flags, self.h_topology = geometry, flags, h_topology

    def offsets(self, shift_mc, i_m, j_m):
        """(M, dim) float: the lattice offsets of fixed-topology terms i → j whose shifts
        ``shift_mc`` (M, 3) int were written for the reference configuration, for the
        images the positions hold now (``x_j − x_i + offset`` is the term's vector)."""
        return _image_offsets(np.ascontiguousarray(shift_mc, dtype=np.int64),
                              np.ascontiguousarray(i_m, dtype=np.int64),
                              np.ascontiguousarray(j_m, dtype=np.int64), self.flags,
                              self.h_topology)


class Term(ABC):
    """One energy term of a model (module docstring). Subclasses set :attr:`name`,
    :attr:`kind`, :attr:`parameters` and :attr:`zero_allowed`, and define :meth:`build`.

    Terms hold no state: the topology and the parameters are the calculator's, so one
    instance serves every calculator of its model.
    """

    #: The energy part's result name (``calc.results[name]``, ``evaluate()[name]``).
    name = None
    #: 'central' or 'bend' (:data:`KINDS`).
    kind = None
    #: {parameter name: default}
    parameters = {}
    #: Parameters that may be zero (the others must be > 0).
    zero_allowed = ()
    #: True if the list depends on the positions beyond the image flags (a pair
    #: search, the ropes that may turn taut): documentation only, every list is
    #: rebuilt by the Verlet list.
    searched = False

    @abstractmethod
    def build(self, calc, ctx):
        """The term's list (a tuple of its kind's arrays) at ``ctx`` (:class:`BuildContext`)."""

    def __repr__(self):
        return f"{type(self).__name__}()"


def parameters_of(terms, **extra):
    """``(default_parameters, zero_allowed)`` of a model made of ``terms``: the union of the
    terms' parameters (a name in two terms must have one default), then ``extra``."""
    defaults, zero = {}, []
    for term in terms:
        for name, value in term.parameters.items():
            if name in defaults and defaults[name] != value:
                raise ValueError(f"parameter {name!r} has two defaults: {defaults[name]} and "
                                 f"{value} ({type(term).__name__})")
            defaults[name] = value
        zero.extend(p for p in term.zero_allowed if p not in zero)
    defaults.update(extra)
    return defaults, tuple(zero)
