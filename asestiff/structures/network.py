"""Packing-derived fiber networks (the paper's Methods, "Generation of subisostatic networks").

A dense soft-sphere packing gives a contact network of mean connectivity
z0 ≈ 8 (3D); random bond dilution with removal of dangling ends brings it
down to the target z. The topology helpers here (:func:`dilute`,
:func:`prune`, :func:`bend_pairs`) are shared with
:mod:`asestiff.structures.inclusions`.
"""

import warnings

import numpy as np
from ase import Atoms

from ..calculators import RopeCalculator
from ..calculators.base import integer_at_least
from ..calculators.fiber import FIBER_DEFAULTS, FiberCalculator, rest_geometry
from ..kernels.neighbors import pair_search
from ..optimize import LBFGS
from .display import FIBER_POINT_SYMBOLS

__all__ = ["packing_network", "network_arrays", "jammed_contacts", "dilute", "prune",
           "bend_pairs", "bond_vectors", "attach_fiber_calculator", "Z0_TARGET", "PHI_START",
           "NODE_SYMBOL"]

#: Default connectivity of the undiluted contact network (non-rattlers only).
#: 3D: the paper's z0 ≈ 8. 2D: our choice, 5.5 — well above the 2D isostatic
#: value 4 (so that 2D dilutions to z ≲ 5 are possible) while reachable
#: without extreme overlap (area fraction ≈ 1.03, see :data:`PHI_START`).
Z0_TARGET = {3: 8.0, 2: 5.5}

#: First-guess packing fraction Σ v_i / V of the 50:50, 1:1.4 bidisperse
#: soft spheres (disks) that gives ``Z0_TARGET`` after an energy quench from
#: random positions (measured, seed 0: 3D N = 3375, φ = 0.70 → z0 = 7.89,
#: 0.705 → 7.99, 0.71 → 8.11; 2D N = 900, φ = 0.95 → 5.20, 1.00 → 5.44,
#: 1.05 → 5.59). The jamming point is φ_c ≈ 0.65 (3D) and 0.84 (2D), and
#: z0 − 2d ∝ (φ − φ_c)^½ above it (O'Hern et al. 2003), so z0 = 8 needs a
#: compression well past the onset of pressure (z0 ≈ 6).
PHI_START = {3: 0.705, 2: 1.03}

#: Jamming packing fractions used only to extrapolate the compression step.
_PHI_C = {3: 0.648, 2: 0.842}

#: Chemical symbol of network nodes, a display symbol
#: (:data:`asestiff.structures.display.FIBER_POINT_SYMBOLS`: ase gui draws H at
#: radius 0.28, a small dot next to bonds of length ~1); the model ignores it.
NODE_SYMBOL = FIBER_POINT_SYMBOLS[0]


# -- packing ---------------------------------------------------------------------


def _contacts(x, cell, radii, dim):
    """Overlapping pairs (ℓ < r_i + r_j) with image shifts for the given positions."""
    h = np.ascontiguousarray(cell[:dim, :dim], dtype=float)
    i, j, s = pair_search(np.ascontiguousarray(x[:, :dim]), h,
                          np.ascontiguousarray(radii, dtype=float), 0.0)
    return i, j, s


def _remove_rattlers(n, i, j, dim):
    """Iteratively drop particles with fewer than dim + 1 contacts.

    Returns
    -------
    alive : (n,) bool
        Non-rattlers.
    keep : (P,) bool
        Contacts between two non-rattlers.
    """
    alive = np.ones(n, bool)
    keep = np.ones(len(i), bool)
    while True:
        deg = np.bincount(i[keep], minlength=n) + np.bincount(j[keep], minlength=n)
        rattler = alive & (deg < dim + 1)
        if not rattler.any():
            return alive, keep
        alive &= ~rattler
        keep &= alive[i] & alive[j]


def jammed_contacts(dim, n, rng, z0_target, z0_tol=0.1, phi_start=None, fmax=1e-10,
                    max_compressions=10):
    """A compressed soft-sphere packing whose non-rattler contact network has z0 ≈ target.

    Centres uniformly random in a periodic cube (square) sized for
    ``phi_start``; radii 50:50 of 0.5 and 0.7 (ratio 1.4); the harmonic
    repulsion of a :class:`~asestiff.RopeCalculator` with no ropes
    (μ_p = 1) is relaxed with :class:`asestiff.LBFGS` to ``fmax`` (an energy
    quench, O'Hern et al. 2003). The contact network of the non-rattlers
    gives z0; if ``|z0 − z0_target| > z0_tol`` the radii are rescaled (the
    packing compressed or decompressed) and the packing re-relaxed from its
    current state, with the step extrapolated from z0 − 2d ∝ (φ − φ_c)^½.

    Parameters
    ----------
    dim : {2, 3}
    n : int
        Particles.
    rng : numpy.random.Generator
        Source of the initial centres.
    z0_target, z0_tol : float
    phi_start : float, optional
        First packing fraction, default :data:`PHI_START`.
    fmax : float
        Force tolerance of each relaxation; at fmax = 1e-10 the smallest
        contact overlaps (~1e-3 of a diameter at z0 = 8) are resolved.
    max_compressions : int
        Rescalings before giving up (with a warning).

    Returns
    -------
    dict
        ``positions`` (n, 3), ``cell`` (3, 3), ``radii`` (n,), ``i``, ``j``
        (P,) int64 and ``shifts`` (P, 3) int64 of the contacts between
        non-rattlers (shifts valid for the returned, unwrapped positions),
        ``alive`` (n,) bool (non-rattlers), ``z0``, ``phi`` (final packing
        fraction), ``compressions`` (rescalings done).
    """
    phi = PHI_START[dim] if phi_start is None else float(phi_start)
    radii = np.full(n, 0.5)
    radii[n // 2:] = 0.7
    unit = 4.0 / 3.0 * np.pi if dim == 3 else np.pi
    box = (unit * np.sum(radii**dim) / phi) ** (1.0 / dim)
    positions = np.zeros((n, 3))
    positions[:, :dim] = rng.uniform(0.0, box, size=(n, dim))
    cell = np.diag([box, box, box if dim == 3 else 1.0])
    atoms = Atoms(f"{NODE_SYMBOL}{n}", positions=positions, cell=cell,
                  pbc=(True, True, dim == 3))
    no_ropes = np.zeros((0, 2), np.int64)
    z_iso = 2.0 * dim
    best = None
    for compression in range(max_compressions + 1):
        atoms.calc = RopeCalculator(radii, no_ropes, np.zeros(0), mu_p=1.0)
        opt = LBFGS(atoms)
        if not opt.run(fmax=fmax, steps=200_000):
            raise RuntimeError(f"packing relaxation did not converge: {opt.result.message}")
        i, j, s = _contacts(atoms.positions, cell, radii, dim)
        alive, keep = _remove_rattlers(n, i, j, dim)
        z0 = 2.0 * keep.sum() / max(alive.sum(), 1)
        state = dict(positions=atoms.positions.copy(), radii=radii.copy(), i=i[keep],
                     j=j[keep], shifts=s[keep], alive=alive, z0=float(z0), phi=phi,
                     compressions=compression)
        if best is None or abs(z0 - z0_target) < abs(best["z0"] - z0_target):
            best = state
        if abs(z0 - z0_target) <= z0_tol:
            break
        if compression == max_compressions:
            warnings.warn(f"packing: z0 = {best['z0']:.3f} after {max_compressions} "
                          f"compressions, target {z0_target} ± {z0_tol} (small box?)",
                          RuntimeWarning, stacklevel=3)
            break
        # (z0 - z_iso)² is ~linear in φ - φ_c: rescale that excess.
        excess = max(phi - _PHI_C[dim], 1e-3)
        ratio = ((z0_target - z_iso) / max(z0 - z_iso, 0.1)) ** 2
        phi_new = _PHI_C[dim] + excess * ratio
        # Damped: never more than ±5 % in φ per step.
        phi_new = float(np.clip(phi_new, 0.95 * phi, 1.05 * phi))
        radii = radii * (phi_new / phi) ** (1.0 / dim)
        phi = phi_new
    shifts = np.zeros((len(best["i"]), 3), np.int64)
    shifts[:, :dim] = best["shifts"]
    best.update(cell=cell, shifts=shifts, i=best["i"].astype(np.int64),
                j=best["j"].astype(np.int64))
    return best


# -- topology --------------------------------------------------------------------


def prune(n, bonds, alive_nodes=None, alive_bonds=None):
    """Remove dangling ends (one bond) and isolated nodes (no bond) until none is left.

    Parameters
    ----------
    n : int
        Nodes.
    bonds : (M, 2) int
    alive_nodes : (n,) bool, optional
        Nodes still present (default all). Nodes listed False never count.
    alive_bonds : (M,) bool, optional
        Bonds still present (default all).

    Returns
    -------
    alive_nodes : (n,) bool
    alive_bonds : (M,) bool
    """
    bonds = np.asarray(bonds, dtype=np.int64).reshape(-1, 2)
    alive_nodes = np.ones(n, bool) if alive_nodes is None else np.array(alive_nodes, bool)
    alive_bonds = (np.ones(len(bonds), bool) if alive_bonds is None
                   else np.array(alive_bonds, bool))
    alive_bonds &= alive_nodes[bonds[:, 0]] & alive_nodes[bonds[:, 1]]
    while True:
        b = bonds[alive_bonds]
        deg = np.bincount(b[:, 0], minlength=n) + np.bincount(b[:, 1], minlength=n)
        dead = alive_nodes & (deg < 2)
        if not dead.any():
            return alive_nodes, alive_bonds
        alive_nodes &= ~dead
        alive_bonds &= alive_nodes[bonds[:, 0]] & alive_nodes[bonds[:, 1]]


class _Diluter:
    """Bond removal with incremental pruning of dangling ends (a pure state object)."""

    def __init__(self, n, bonds):
        self.bonds = bonds
        self.alive_bond = np.ones(len(bonds), bool)
        self.deg = np.bincount(bonds.ravel(), minlength=n).astype(np.int64)
        self.alive_node = self.deg > 0
        self.n_nodes = int(self.alive_node.sum())
        self.n_bonds = len(bonds)
        self.incident = [[] for _ in range(n)]
        for b, (i, j) in enumerate(bonds.tolist()):
            self.incident[i].append(b)
            self.incident[j].append(b)

    @property
    def z(self):
        return 2.0 * self.n_bonds / self.n_nodes if self.n_nodes else 0.0

    def _drop_bond(self, b, stack):
        self.alive_bond[b] = False
        self.n_bonds -= 1
        for v in self.bonds[b].tolist():
            self.deg[v] -= 1
            stack.append(v)

    def remove(self, b):
        """Remove bond ``b`` (if alive) and prune the dangling ends it leaves."""
        if not self.alive_bond[b]:
            return
        stack = []
        self._drop_bond(b, stack)
        while stack:
            v = stack.pop()
            if not self.alive_node[v] or self.deg[v] >= 2:
                continue
            if self.deg[v] == 1:
                for c in self.incident[v]:
                    if self.alive_bond[c]:
                        self._drop_bond(c, stack)
                        break
            self.alive_node[v] = False
            self.n_nodes -= 1


def dilute(n, bonds, z, rng, tol=0.05):
    """Random bond removal with pruning until the connectivity is z.

    Bonds are removed in a random order (a permutation from ``rng``); after
    each removal, dangling ends and isolated nodes are pruned (repeatedly).
    The connectivity z = 2 M / N is counted over the remaining nodes.
    Removal stops at the first state with z ≤ the target; that state or the
    one before it, whichever is closer, is returned. Because one removal
    changes z by ~2/N, the result lies within ``tol`` of the target unless
    the network is tiny (then a ``RuntimeWarning`` says so). Networks
    diluted from the same permutation to different z are nested.

    Parameters
    ----------
    n : int
        Nodes.
    bonds : (M, 2) int
        Every node with a bond must have at least two (no dangling ends).
    z : float
        Target connectivity, > 2.
    rng : numpy.random.Generator
    tol : float
        Largest accepted |z_achieved − z| before warning.

    Returns
    -------
    alive_nodes : (n,) bool
    alive_bonds : (M,) bool
    z : float
        Achieved connectivity.
    """
    bonds = np.asarray(bonds, dtype=np.int64).reshape(-1, 2)
    order = rng.permutation(len(bonds))
    state = _Diluter(n, bonds)
    history = [state.z]
    stop = 0
    if state.z > z:
        stop = None
        for k, b in enumerate(order.tolist()):
            state.remove(b)
            history.append(state.z)
            if state.n_nodes and state.z <= z:
                stop = k + 1
                break
        if stop is None:
            raise RuntimeError(f"z: dilution removed the whole network before reaching "
                               f"z = {z}")
    if stop and abs(history[stop - 1] - z) < abs(history[stop] - z):
        # The state before the last removal is closer: replay up to it.
        state = _Diluter(n, bonds)
        for b in order[: stop - 1].tolist():
            state.remove(b)
    if abs(state.z - z) > tol:
        warnings.warn(f"z: achieved z = {state.z:.4f}, more than {tol} from the target {z} "
                      f"(a network of {state.n_nodes} nodes cannot resolve it)",
                      RuntimeWarning, stacklevel=2)
    return state.alive_node.copy(), state.alive_bond.copy(), state.z


def bend_pairs(bonds, n_atoms, free=None):
    """Every pair of bonds that share an atom, at the atoms marked ``free``.

    Parameters
    ----------
    bonds : (M, 2) int
    n_atoms : int
    free : (n_atoms,) bool, optional
        Atoms that carry bending terms (default all). Anchors and inclusion
        centres are freely rotating joints: pass False for them.

    Returns
    -------
    (K, 2) int64
        Indices into ``bonds``, ``a < b``, grouped by shared atom (ascending).
    """
    bonds = np.asarray(bonds, dtype=np.int64).reshape(-1, 2)
    if np.any(bonds[:, 0] == bonds[:, 1]):
        raise ValueError("bonds: a bond joins an atom to itself (box too small?)")
    free = np.ones(n_atoms, bool) if free is None else np.asarray(free, bool)
    ends = np.concatenate([bonds[:, 0], bonds[:, 1]])
    ids = np.concatenate([np.arange(len(bonds)), np.arange(len(bonds))])
    order = np.lexsort((ids, ends))
    ends, ids = ends[order], ids[order]
    starts = np.searchsorted(ends, np.arange(n_atoms + 1))
    pairs = []
    for v in np.flatnonzero(free & (np.diff(starts) >= 2)):
        group = ids[starts[v]:starts[v + 1]]
        a, b = np.triu_indices(len(group), k=1)
        pairs.append(np.stack([group[a], group[b]], axis=1))
    if not pairs:
        return np.zeros((0, 2), np.int64)
    return np.concatenate(pairs).astype(np.int64)


def bond_vectors(positions, cell, bonds, shifts, dim):
    """``x[j] − x[i] + shift @ cell`` for every bond, shape (M, dim)."""
    x = np.asarray(positions, dtype=float)[:, :dim]
    h = np.asarray(cell, dtype=float)[:dim, :dim]
    bonds = np.asarray(bonds, dtype=np.int64).reshape(-1, 2)
    shifts = np.asarray(shifts, dtype=np.int64).reshape(-1, 3)
    return x[bonds[:, 1]] - x[bonds[:, 0]] + shifts[:, :dim] @ h


def attach_fiber_calculator(atoms, bonds, shifts, free, mu, kappa, mu_R=FIBER_DEFAULTS["mu_R"],
                            inclusions=None):
    """Attach a stress-free :class:`~asestiff.FiberCalculator` to ``atoms``.

    Bending pairs are every pair of bonds at a ``free`` atom; rest lengths
    and angles are those of the current geometry (zero energy as built).
    Returns the calculator.
    """
    pairs = bend_pairs(bonds, len(atoms), free)
    rest_lengths, rest_angles = rest_geometry(atoms.positions, atoms.cell.array, bonds,
                                              shifts, pairs)
    atoms.calc = FiberCalculator(bonds, rest_lengths, shifts=shifts, bend_pairs=pairs,
                                 rest_angles=rest_angles, mu=mu, kappa=kappa, mu_R=mu_R,
                                 inclusions=inclusions, n_atoms=len(atoms))
    # The shifts are those of these positions (not all inside the cell): say so, or
    # a wrap before the first evaluation would tie bonds to other images.
    atoms.calc.set_reference(atoms)
    return atoms.calc


# -- the builder -------------------------------------------------------------------


def _check_common(dim, L):
    if dim not in (2, 3):
        raise ValueError(f"dim must be 2 or 3, got {dim!r}")
    if isinstance(L, bool) or int(L) != L or L < 3:
        raise ValueError(f"L must be an integer >= 3, got {L!r}")
    return int(L)


def _streams(seed):
    """Independent generators for packing, dilution and inclusion placement.

    Separate streams keep the packing independent of z and the inclusions
    independent of the network (the same seed at another z gives a nested
    dilution of the same packing).
    """
    seed = integer_at_least(seed, "seed", 0)  # not truncated: 1.5 is not a seed
    packing, dilution, inclusions = np.random.SeedSequence(seed).spawn(3)
    return (np.random.default_rng(packing), np.random.default_rng(dilution),
            np.random.default_rng(inclusions))


def network_arrays(dim=3, L=15, z=4.0, seed=0, z0_target=None, z0_tol=0.1, z_tol=0.05,
                   packing_fmax=1e-10):
    """The geometry and topology of :func:`packing_network`, without a calculator.

    Returns
    -------
    dict
        ``positions`` (N, 3), ``cell`` (3, 3), ``bonds`` (M, 2) int64,
        ``shifts`` (M, 3) int64, ``info`` (the keys of ``atoms.info``).
    """
    L = _check_common(dim, L)
    z0_target = Z0_TARGET[dim] if z0_target is None else float(z0_target)
    if not z0_target > 2 * dim - 2:
        raise ValueError(f"z0_target must exceed {2 * dim - 2} (a jammed packing), "
                         f"got {z0_target}")
    z = float(z)
    if not 2.0 < z < z0_target:
        raise ValueError(f"z must lie in (2, z0 = {z0_target}), got {z}")
    rng_packing, rng_dilution, _ = _streams(seed)
    n = L**dim
    pk = jammed_contacts(dim, n, rng_packing, z0_target, z0_tol=z0_tol, fmax=packing_fmax)
    # Uniform rescaling to side L: the packing's n = L^dim particles then
    # have number density 1 (the paper's N = L³ nodes in V = L³). Integer
    # shifts count lattice vectors, so they are unchanged by the rescaling.
    scale = L / pk["cell"][0, 0]
    positions = pk["positions"] * scale
    cell = pk["cell"].copy()
    cell[:dim, :dim] *= scale
    if dim == 2:
        positions[:, 2] = 0.0
    contacts = np.stack([pk["i"], pk["j"]], axis=1)
    alive_nodes, alive_bonds, z_achieved = dilute(n, contacts, z, rng_dilution, tol=z_tol)
    # Drop removed nodes and re-index the bonds.
    index = np.full(n, -1, np.int64)
    index[alive_nodes] = np.arange(alive_nodes.sum())
    bonds = index[contacts[alive_bonds]]
    shifts = pk["shifts"][alive_bonds]
    positions = positions[alive_nodes]
    lengths = np.linalg.norm(bond_vectors(positions, cell, bonds, shifts, dim), axis=1)
    info = dict(dim=dim, L=L, seed=int(seed), z0=pk["z0"], z0_target=z0_target,
                z=float(z_achieved), z_target=z, n_particles=n,
                n_nodes0=int(pk["alive"].sum()), packing_phi=float(pk["phi"]),
                packing_compressions=int(pk["compressions"]),
                mean_bond_length=float(lengths.mean()), volume0=float(L**dim))
    return dict(positions=positions, cell=cell, bonds=bonds, shifts=shifts, info=info)


def packing_network(dim=3, L=15, z=4.0, seed=0, mu=FIBER_DEFAULTS["mu"],
                    kappa=FIBER_DEFAULTS["kappa"], z0_target=None,
                    z0_tol=0.1, z_tol=0.05, packing_fmax=1e-10):
    """A packing-derived network of connectivity z (paper, Methods).

    1. **Packing**: N = L^dim soft spheres (disks), 50:50 bidisperse with
       radius ratio 1.4, random centres quenched by L-BFGS at a packing
       fraction φ past jamming (:func:`jammed_contacts`), then compressed
       (radii rescaled, re-relaxed) until the contact network of the
       non-rattlers has z0 within ``z0_tol`` of ``z0_target``. Measured
       (seed 0, N = 3375): z0 = 8 in 3D at φ ≈ 0.705 (the onset of pressure,
       z0 ≈ 6, is at φ_c ≈ 0.65); in 2D our z0 = 5.5 at φ ≈ 1.03 (contacts
       overlap by ~10 % of a diameter there). Rattlers (fewer than dim + 1
       contacts, removed iteratively) are no nodes.
    2. **Nodes and bonds**: nodes at particle centres, bonds along contacts
       with the image shifts of the pair search. Positions and cell are
       scaled uniformly to side L, so the N packing particles have number
       density 1 (V = L^dim). The mean bond length is then ≈ 1.09 in 3D
       (z = 4, L = 8-15, seeds 0-3: 1.089-1.097) and ≈ 1.07 in 2D (z = 3.5,
       L = 12-30: 1.066-1.072); ``atoms.info['mean_bond_length']`` has the
       sample's value.
    3. **Dilution** (:func:`dilute`): bonds removed in random order, dangling
       ends and isolated nodes pruned after each removal, until the
       connectivity 2M/N_nodes over the remaining nodes is within ``z_tol``
       of z. Removed nodes are dropped from the Atoms.
    4. **Energy**: a :class:`~asestiff.FiberCalculator` with bending terms on
       every pair of bonds at a node, rest lengths and angles of the built
       state (zero energy).

    Parameters
    ----------
    dim : {2, 3}
    L : int
        Box side (≥ 3); N = L^dim packing particles.
    z : float
        Target connectivity, 2 < z < z0.
    seed : int
        Seeds three independent streams (packing, dilution, inclusions of
        :func:`~asestiff.structures.fiber_network`): the same seed at another z
        is a nested dilution of the same packing.
    mu, kappa : float
        Stretching and bending moduli of the calculator.
    z0_target : float, optional
        Default 8 (3D) or 5.5 (2D), :data:`Z0_TARGET`.
    z0_tol, z_tol : float
        Accepted deviations of z0 and z (a ``RuntimeWarning`` otherwise,
        which only tiny boxes trigger).
    packing_fmax : float
        Force tolerance of the packing relaxations.

    Returns
    -------
    ase.Atoms
        Nodes with symbol ``'H'`` (:data:`NODE_SYMBOL`, for display), the calculator
        attached; 3D pbc (T, T, T), 2D as in :mod:`asestiff.cell`.
        ``atoms.info``: ``z0``, ``z`` (achieved), ``z_target``, ``L``,
        ``seed``, ``mean_bond_length``, ``n_nodes0`` (non-rattlers),
        ``packing_phi``, ``volume0``; ``atoms.arrays['body']`` is −1.

    Raises
    ------
    ValueError
        For dim not in (2, 3), L not an integer ≥ 3, z outside (2, z0).
    """
    arrays = network_arrays(dim, L, z, seed, z0_target=z0_target, z0_tol=z0_tol,
                            z_tol=z_tol, packing_fmax=packing_fmax)
    atoms = _network_atoms(arrays, dim)
    attach_fiber_calculator(atoms, arrays["bonds"], arrays["shifts"], None, mu, kappa)
    return atoms


def _network_atoms(arrays, dim):
    n = len(arrays["positions"])
    atoms = Atoms(f"{NODE_SYMBOL}{n}" if n > 1 else NODE_SYMBOL,
                  positions=arrays["positions"], cell=arrays["cell"],
                  pbc=(True, True, dim == 3))
    atoms.arrays["body"] = np.full(n, -1, np.int64)
    atoms.info.update(arrays["info"])
    return atoms
