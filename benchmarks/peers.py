"""Peer implementations for the asestiff benchmark (soft-sphere repulsion).

This module is deliberately independent of ``asestiff``: every function takes
and returns plain NumPy data, so the benchmark can compare asestiff against
established tools on exactly the same configurations.

Physics
-------
For particles ``m, n`` with radii ``r_m, r_n`` at minimum-image centre distance
``l`` in a periodic cubic (3D) or square (2D) box of side ``L``, with
``sigma = r_m + r_n``::

    E_mn = (mu_p / 2) * (1 - l / sigma)**2   if l < sigma, else 0,   mu_p = 1.

This is JAX-MD's ``energy.soft_sphere`` with ``alpha = 2``,
``epsilon = mu_p`` and a per-pair ``sigma`` (species + sigma matrix).
Lengths are in the units of the radii, energies in units of ``mu_p``, forces in
``mu_p / length``; the (FIRE) mass is 1, so times are in
``length * sqrt(mass / mu_p)``.

Peers provided
--------------
* :func:`jaxmd_fire` -- JAX-MD FIRE minimisation (jitted, neighbour list).
* :func:`jaxmd_eval_cost` -- JAX-MD cost of one energy + forces evaluation.
* :func:`vesin_eval_cost` / :class:`SoftSphereVesin` -- the common
  "ASE calculator + vesin neighbour list + vectorised NumPy" path.
* :func:`matscipy_eval_cost` / :func:`matscipy_calculator` -- matscipy's
  ``PairPotential`` calculator with a soft-sphere ``CutoffInteraction``
  (matscipy's generic pair-potential calculator takes any pair function with
  first/second derivatives, so this is a natural fit).
* :func:`reference_energy` -- brute-force all-pairs minimum-image NumPy energy.

Environment (CPU only, float64), kept outside the repository::

    python3 -m venv /work/venv-bench
    /work/venv-bench/bin/pip install numpy==2.4.6 scipy==1.17.1 ase==3.29.0 \\
        numba==0.68.1 jax==0.10.2 jaxlib==0.10.2 jax-md==0.2.29 \\
        vesin==0.6.2 matscipy==1.3.1

(the unpinned ``pip install numpy scipy ase numba jax jaxlib jax-md vesin
matscipy`` resolved to exactly these versions; jax-md 0.2.29 works with
jax 0.10.2 without any older pin.)

JAX-MD quirks worth knowing
---------------------------
* ``energy.soft_sphere_neighbor_list`` passes ``sigma``/``epsilon``/``alpha``
  through ``util.maybe_downcast``, which casts anything that is *not* already
  a float64 ``jax.Array`` to float32 (2.4 would become 2.4000000953...).  We
  therefore always pass float64 ``jnp`` arrays.
* ``minimize.fire_descent`` stores ``dt``, ``alpha`` and the FIRE constants via
  ``util.static_cast`` (``numpy.min_scalar_type``), i.e. as float16 on CPU.
  Only the step-size bookkeeping is affected; positions, momenta and forces
  stay float64.
* ``fire_descent`` regularises the force norm in the velocity mixing as
  ``sqrt(|F|^2 + 1e-6)`` (see the ``NOTE`` in ``jax_md/minimize.py``), so the
  FIRE mixing degrades into plain damping once ``|F| << 1e-3``.

Run ``python benchmarks/peers.py`` for a self-check (3D N=1000 at phi=0.7 and
2D bidisperse N=900 at phi=0.9).
"""

from __future__ import annotations

import os
import time

import numpy as np

__all__ = [
    "reference_energy",
    "reference_forces",
    "jaxmd_fire",
    "jaxmd_eval_cost",
    "SoftSphereVesin",
    "vesin_eval_cost",
    "matscipy_calculator",
    "matscipy_eval_cost",
    "random_packing",
]

MU_P = 1.0


# --------------------------------------------------------------------------
# Helpers
# --------------------------------------------------------------------------
def _as_inputs(positions, radii, box_length):
    """Validate and wrap inputs.

    Parameters
    ----------
    positions : array_like, shape (N, d)
        Particle centres (length), d = 2 or 3; may lie outside the box.
    radii : array_like, shape (N,)
        Particle radii (length).
    box_length : float
        Side L of the periodic cubic/square box (length).

    Returns
    -------
    positions : ndarray, shape (N, d)
        Positions wrapped into ``[0, L)``.
    radii : ndarray, shape (N,)
    box_length : float
    """
    positions = np.asarray(positions, dtype=np.float64)
    radii = np.asarray(radii, dtype=np.float64)
    box_length = float(box_length)
    if positions.ndim != 2 or positions.shape[1] not in (2, 3):
        raise ValueError("positions must have shape (N, 2) or (N, 3)")
    if radii.shape != (positions.shape[0],):
        raise ValueError("radii must have shape (N,)")
    if 2.0 * radii.max() >= 0.5 * box_length:
        raise ValueError("box too small for minimum image: need 2*max(r) < L/2")
    positions = np.mod(positions, box_length)
    # np.mod can return exactly L for tiny negative inputs.
    positions[positions >= box_length] = 0.0
    return positions, radii, box_length


def _species(radii, max_species=64):
    """Map radii to species indices and a per-species sigma matrix.

    Parameters
    ----------
    radii : ndarray, shape (N,)
        Particle radii (length).
    max_species : int
        Largest number of distinct radii accepted (JAX-MD builds an
        (S, S) parameter matrix).

    Returns
    -------
    species : ndarray of int32, shape (N,) or None
        None when all radii are equal (monodisperse).
    sigma : ndarray, shape () or (S, S)
        Contact distance ``r_a + r_b`` (length).
    """
    unique, species = np.unique(radii, return_inverse=True)
    if unique.size == 1:
        return None, np.asarray(2.0 * unique[0])
    if unique.size > max_species:
        raise ValueError(
            f"{unique.size} distinct radii; the JAX-MD peer supports at most "
            f"{max_species} species"
        )
    return species.astype(np.int32), unique[:, None] + unique[None, :]


def random_packing(n, phi, dim, radii_values=(1.0,), seed=0):
    """Uniform random (overlapping) configuration at packing fraction phi.

    Parameters
    ----------
    n : int
        Number of particles; split evenly (in order) over ``radii_values``.
    phi : float
        Packing fraction ``sum(v_i) / L**dim`` (dimensionless), with
        ``v_i = 4/3 pi r_i^3`` (3D) or ``pi r_i^2`` (2D).
    dim : {2, 3}
        Dimension.
    radii_values : sequence of float
        Distinct radii (length), in equal proportions.
    seed : int
        Seed of ``numpy.random.default_rng``.

    Returns
    -------
    positions : ndarray, shape (n, dim)
        Uniform in ``[0, L)^dim`` (length).
    radii : ndarray, shape (n,)
        Radii (length).
    box_length : float
        Box side L (length).
    """
    k = len(radii_values)
    if n % k:
        raise ValueError("n must be divisible by the number of radii")
    radii = np.repeat(np.asarray(radii_values, dtype=np.float64), n // k)
    if dim == 3:
        volume = np.sum(4.0 / 3.0 * np.pi * radii**3)
    elif dim == 2:
        volume = np.sum(np.pi * radii**2)
    else:
        raise ValueError("dim must be 2 or 3")
    box_length = float((volume / phi) ** (1.0 / dim))
    rng = np.random.default_rng(seed)
    positions = rng.uniform(0.0, box_length, size=(n, dim))
    return positions, radii, box_length


# --------------------------------------------------------------------------
# Brute-force NumPy reference
# --------------------------------------------------------------------------
def _reference_pairs(positions, radii, box_length):
    positions, radii, box_length = _as_inputs(positions, radii, box_length)
    n = positions.shape[0]
    i, j = np.triu_indices(n, k=1)
    d = positions[j] - positions[i]
    d -= box_length * np.round(d / box_length)
    l = np.sqrt(np.sum(d * d, axis=1))
    sigma = radii[i] + radii[j]
    mask = l < sigma
    return i[mask], j[mask], d[mask], l[mask], sigma[mask], positions.shape


def reference_energy(positions, radii, box_length, mu_p=MU_P):
    """Brute-force all-pairs minimum-image soft-sphere energy.

    Parameters
    ----------
    positions : array_like, shape (N, d)
        Particle centres (length), d = 2 or 3.
    radii : array_like, shape (N,)
        Radii (length).
    box_length : float
        Periodic box side L (length); requires ``2*max(radii) < L/2``.
    mu_p : float
        Pair stiffness (energy).

    Returns
    -------
    float
        Total energy ``sum_{m<n} (mu_p/2) (1 - l/sigma)^2 [l < sigma]``
        (energy). O(N^2) memory and time: meant for N up to a few thousand.
    """
    _, _, _, l, sigma, _ = _reference_pairs(positions, radii, box_length)
    return float(0.5 * mu_p * np.sum((1.0 - l / sigma) ** 2))


def reference_forces(positions, radii, box_length, mu_p=MU_P):
    """Brute-force all-pairs minimum-image soft-sphere forces.

    Parameters
    ----------
    positions, radii, box_length, mu_p
        As in :func:`reference_energy`.

    Returns
    -------
    ndarray, shape (N, d)
        Forces ``-dE/dx`` (energy / length).
    """
    i, j, d, l, sigma, shape = _reference_pairs(positions, radii, box_length)
    # dE/dl = -(mu_p/sigma)(1 - l/sigma); force on j along +d/l is -dE/dl.
    fj = (mu_p / sigma * (1.0 - l / sigma) / l)[:, None] * d
    forces = np.zeros(shape)
    np.add.at(forces, j, fj)
    np.add.at(forces, i, -fj)
    return forces


# --------------------------------------------------------------------------
# JAX-MD
# --------------------------------------------------------------------------
def _import_jax():
    try:
        import jax

        jax.config.update("jax_enable_x64", True)
        jax.config.update("jax_platforms", "cpu")
        import jax.numpy as jnp
        from jax_md import energy, minimize, partition, simulate, space
        from jax_md.util import f32
    except ImportError as exc:  # pragma: no cover - environment dependent
        raise ImportError(
            "JAX-MD peer needs jax, jaxlib and jax-md "
            "(pip install jax==0.10.2 jaxlib==0.10.2 jax-md==0.2.29)"
        ) from exc
    return jax, jnp, energy, minimize, partition, simulate, space, f32


def _float_cutoff_neighbor_list(partition):
    """``partition.neighbor_list`` with the cutoff and skin cast to float.

    ``soft_sphere_neighbor_list`` passes ``r_cutoff = jnp.max(sigma)`` (a jax
    array); the cell size derived from it then ends up as a jax array in a
    *static* (hashed, compared) field of the ``NeighborList`` pytree, and a
    second system with the same box makes JAX's tree-equality check raise
    "Exception raised while checking equality of metadata fields of pytree".
    Plain floats avoid that.
    """

    def neighbor_list(displacement, box, r_cutoff, dr_threshold, **kwargs):
        return partition.neighbor_list(
            displacement, box, float(r_cutoff), float(dr_threshold), **kwargs
        )

    return neighbor_list


def _jaxmd_system(
    positions, radii, box_length, skin=None, capacity_multiplier=1.5, cell_list=True
):
    """Build the JAX-MD space, neighbour-list and energy functions.

    Parameters
    ----------
    positions : ndarray, shape (N, d)
        Wrapped positions (length).
    radii : ndarray, shape (N,)
        Radii (length).
    box_length : float
        Box side (length).
    skin : float, optional
        Neighbour-list skin ``dr_threshold`` (length); the list holds pairs
        within ``max(sigma) + skin`` and is rebuilt when a particle moved more
        than ``skin/2``.  Default ``0.25 * max(sigma)`` (fastest of a scan
        over 0.05-0.4 sigma for the self-check systems: the JAX-MD cell-list
        rebuild costs ~25 ms (3D, N=1000) / ~5 ms (2D, N=900) on 2 CPU
        cores, i.e. 10-50 force evaluations).
    cell_list : bool
        Use JAX-MD's cell list to (re)build the neighbour list (much faster
        here than the O(N^2) build).
    capacity_multiplier : float
        Spare neighbour-list capacity factor.

    Returns
    -------
    dict
        ``shift``, ``neighbor_fn``, ``energy_fn``, ``jax``, ``jnp``,
        ``minimize``.
    """
    jax, jnp, energy, minimize, partition, simulate, space, f32 = _import_jax()
    species, sigma = _species(radii)
    if skin is None:
        skin = 0.25 * float(np.max(sigma))
    displacement, shift = space.periodic(box_length)
    f64 = lambda x: jnp.asarray(x, dtype=jnp.float64)  # noqa: E731
    neighbor_fn, energy_fn = energy.soft_sphere_neighbor_list(
        displacement,
        box_length,
        species=None if species is None else jnp.asarray(species),
        sigma=f64(sigma),
        epsilon=f64(MU_P),
        alpha=f64(2.0),
        dr_threshold=f64(skin),
        capacity_multiplier=capacity_multiplier,
        format=partition.OrderedSparse,
        neighbor_list_fn=_float_cutoff_neighbor_list(partition),
        disable_cell_list=not cell_list,
    )
    return dict(
        jax=jax,
        jnp=jnp,
        minimize=minimize,
        simulate=simulate,
        f32=f32,
        shift=shift,
        neighbor_fn=neighbor_fn,
        energy_fn=energy_fn,
    )


def _overflowed(nbrs):
    return bool(np.asarray(nbrs.did_buffer_overflow) != 0)


def _allocate(neighbor_fn, R, extra_capacity=0):
    nbrs = neighbor_fn.allocate(R, extra_capacity=extra_capacity)
    if bool(np.asarray(nbrs.cell_size_too_small) != 0):
        raise RuntimeError("JAX-MD cell size too small for this box")
    return nbrs


def jaxmd_energy(positions, radii, box_length):
    """Total soft-sphere energy computed by JAX-MD's neighbour-list energy.

    Parameters
    ----------
    positions : array_like, shape (N, d)
        Particle centres (length); wrapped into the box first.
    radii : array_like, shape (N,)
        Radii (length).
    box_length : float
        Periodic box side (length).

    Returns
    -------
    float
        Energy (units of mu_p).
    """
    positions, radii, box_length = _as_inputs(positions, radii, box_length)
    sysd = _jaxmd_system(positions, radii, box_length)
    R = sysd["jnp"].asarray(positions)
    nbrs = _allocate(sysd["neighbor_fn"], R)
    return float(sysd["energy_fn"](R, neighbor=nbrs))


def jaxmd_fire(
    positions,
    radii,
    box_length,
    fmax=1e-10,
    max_steps=10**6,
    dt_start=None,
    dt_max=None,
    chunk=1000,
    skin=None,
):
    """Minimise the soft-sphere energy with JAX-MD's FIRE.

    The FIRE loop runs in jitted chunks of ``chunk`` steps
    (``jax.lax.while_loop``) and leaves a chunk as soon as
    ``max_i |F_i| <= fmax`` (checked after every step, so the step count is
    exact) or the neighbour buffer overflows.  On overflow the step is
    discarded, the list reallocated (bigger) and the run continues, so the
    step count is unaffected.  The whole minimisation is first run once as a
    warm-up (compiling everything and sizing the neighbour buffer), then
    timed again from the same start.

    Neighbour list: in each step the list is updated at the positions where
    that step will evaluate the forces (the velocity-Verlet position update
    depends only on the old state, so it is computed beforehand with JAX-MD's
    own ``momentum_step``/``position_step``).  Every force is therefore
    exact.  The usual JAX-MD pattern -- ``state = apply_fn(state,
    neighbor=nbrs); nbrs = nbrs.update(state.position)`` -- evaluates each
    step's forces with a list checked only at the *previous* positions; from
    a random start, where particles move fast, it misses pairs and the
    result depended on the skin (3D self-check: 2139-3100 steps, final
    energies 0.937-0.977 for skins 0.1-0.4) whereas this version gives the
    same trajectory (2139 steps, E = 0.950942484655148) for every skin.

    Step size: the pair stiffness is ``d2E/dl2 = mu_p / sigma^2`` and the
    mass is 1, so the natural time unit is ``tau = sigma_min * sqrt(m/mu_p)``
    (the pair oscillation period is ``~ 2 pi tau / sqrt(2)``).  We use JAX-MD's
    default FIRE settings expressed in that unit, ``dt_start = 0.1 tau`` and
    ``dt_max = 0.4 tau``; velocity Verlet stays stable for
    ``dt < 2 / omega_max`` with ``omega_max^2 <~ 2 z mu_p / sigma^2``
    (Gershgorin over z contacts), i.e. ``dt_max`` is safely stable for
    coordination numbers up to ~12.

    Parameters
    ----------
    positions : array_like, shape (N, d)
        Start positions (length), d = 2 or 3; wrapped into the box first.
    radii : array_like, shape (N,)
        Radii (length).
    box_length : float
        Periodic box side L (length).
    fmax : float
        Convergence threshold on the largest per-particle force norm
        (energy / length).
    max_steps : int
        Maximum number of FIRE steps.
    dt_start, dt_max : float, optional
        FIRE initial and maximal time step (time); defaults above.
    chunk : int
        FIRE steps per jitted chunk.
    skin : float, optional
        Neighbour-list skin (length), default ``0.25 * max(sigma)``.

    Returns
    -------
    dict
        ``seconds`` (float): wall time of the timed minimisation (excluding
        compilation); ``n_evals`` (int): FIRE steps, each one force
        evaluation (the one extra force evaluation of ``init_fn`` is not
        counted); ``energy`` (float): final total energy; ``fmax`` (float):
        final max per-particle force norm; ``converged`` (bool);
        ``energy_start`` (float); ``positions`` (ndarray, shape (N, d)):
        final wrapped positions; ``n_reallocations`` (int): neighbour-list
        reallocations in the timed run; ``n_rebuilds`` (int): neighbour-list
        rebuilds (skin exceeded) in the timed run; ``dt_start``, ``dt_max``
        (float).
    """
    positions, radii, box_length = _as_inputs(positions, radii, box_length)
    sysd = _jaxmd_system(positions, radii, box_length, skin=skin)
    jax, jnp, minimize = sysd["jax"], sysd["jnp"], sysd["minimize"]
    neighbor_fn, energy_fn = sysd["neighbor_fn"], sysd["energy_fn"]

    tau = 2.0 * float(np.min(radii)) * float(np.sqrt(1.0 / MU_P))
    dt_start = 0.1 * tau if dt_start is None else float(dt_start)
    dt_max = 0.4 * tau if dt_max is None else float(dt_max)
    init_fn, apply_fn = minimize.fire_descent(
        energy_fn, sysd["shift"], dt_start=dt_start, dt_max=dt_max
    )
    fmax2 = float(fmax) ** 2
    chunk = int(chunk)

    def max_f2(force):
        return jnp.max(jnp.sum(force * force, axis=1))

    shift = sysd["shift"]
    simulate, f32 = sysd["simulate"], sysd["f32"]

    def predicted_position(state):
        # Exactly the position update of JAX-MD's velocity Verlet
        # (simulate.velocity_verlet), which depends only on the old state.
        dt = f32(state.dt)
        half = simulate.momentum_step(state, f32(dt / 2))
        return simulate.position_step(half, shift, dt).position

    @jax.jit
    def run_chunk(state, nbrs, n_left):
        n_iter = jnp.minimum(n_left, chunk)

        def cond(carry):
            state, nbrs, i, _ = carry
            return (
                (i < n_iter)
                & (max_f2(state.force) > fmax2)
                & (nbrs.did_buffer_overflow == 0)
            )

        def body(carry):
            state, nbrs, i, n_build = carry
            # Update (rebuild if needed) the list at the positions where this
            # step evaluates the forces, so every force evaluation is exact.
            old_ref = nbrs.reference_position
            nbrs = nbrs.update(predicted_position(state))
            ok = nbrs.did_buffer_overflow == 0
            new = apply_fn(state, neighbor=nbrs)
            # On overflow keep the old state; the caller reallocates.
            state = jax.tree_util.tree_map(
                lambda a, b: jnp.where(ok, a, b), new, state
            )
            rebuilt = jnp.any(nbrs.reference_position != old_ref) & ok
            return state, nbrs, i + ok, n_build + rebuilt

        zero = jnp.zeros((), jnp.int64)
        return jax.lax.while_loop(cond, body, (state, nbrs, zero, zero))

    init_jit = jax.jit(init_fn)
    energy_jit = jax.jit(energy_fn)

    R0 = jnp.asarray(positions)

    def minimise(nbrs):
        n_steps, n_realloc, n_rebuild, extra = 0, 0, 0, 0
        state = init_jit(R0, neighbor=nbrs)
        while True:
            state, nbrs, i, n_build = run_chunk(state, nbrs, max_steps - n_steps)
            n_steps += int(i)
            n_rebuild += int(n_build)
            if _overflowed(nbrs):
                # Grow the buffer; repeated overflow without progress adds
                # explicit extra capacity.
                extra = extra * 2 + 8 if int(i) == 0 else 0
                nbrs = _allocate(neighbor_fn, state.position, extra)
                n_realloc += 1
                continue
            if float(max_f2(state.force)) <= fmax2 or n_steps >= max_steps:
                break
        jax.block_until_ready(state)
        return state, nbrs, n_steps, n_realloc, n_rebuild

    # Warm-up: compiles init/chunk and finds the neighbour capacity needed.
    nbrs0 = _allocate(neighbor_fn, R0)
    energy_start = float(energy_jit(R0, neighbor=nbrs0))
    nbrs_warm = minimise(nbrs0)[1]

    # Timed run from the same start, reusing the (large enough) buffer.
    t0 = time.perf_counter()
    nbrs = nbrs_warm.update(R0)
    if _overflowed(nbrs):
        nbrs = _allocate(neighbor_fn, R0)
    state, nbrs, n_steps, n_realloc, n_rebuild = minimise(nbrs)
    seconds = time.perf_counter() - t0

    R = state.position
    nbrs = nbrs.update(R)
    if _overflowed(nbrs):
        nbrs = _allocate(neighbor_fn, R)
    final_fmax = float(np.sqrt(max_f2(state.force)))
    return dict(
        seconds=seconds,
        n_evals=int(n_steps),
        energy=float(energy_jit(R, neighbor=nbrs)),
        fmax=final_fmax,
        converged=bool(final_fmax <= fmax),
        energy_start=energy_start,
        positions=np.asarray(R),
        n_reallocations=n_realloc,
        n_rebuilds=n_rebuild,
        dt_start=float(dt_start),
        dt_max=float(dt_max),
    )


def jaxmd_eval_cost(positions, radii, box_length, repeat=200):
    """Cost of one JAX-MD energy + forces evaluation.

    Times the jitted ``jax.value_and_grad`` of the neighbour-list energy with
    a pre-built neighbour list (forces ``-grad`` computed inside the jitted
    function), with ``block_until_ready``; the neighbour-list update is not
    included.

    Parameters
    ----------
    positions : array_like, shape (N, d)
        Positions (length).
    radii : array_like, shape (N,)
        Radii (length).
    box_length : float
        Periodic box side (length).
    repeat : int
        Number of timed calls.

    Returns
    -------
    float
        Median wall time per evaluation (microseconds).
    """
    positions, radii, box_length = _as_inputs(positions, radii, box_length)
    sysd = _jaxmd_system(positions, radii, box_length)
    jax, jnp = sysd["jax"], sysd["jnp"]
    energy_fn = sysd["energy_fn"]
    R = jnp.asarray(positions)
    nbrs = _allocate(sysd["neighbor_fn"], R)
    vg = jax.value_and_grad(energy_fn)

    @jax.jit
    def energy_forces(R, nbrs):
        e, g = vg(R, neighbor=nbrs)
        return e, -g

    jax.block_until_ready(energy_forces(R, nbrs))  # compile
    times = np.empty(repeat)
    for k in range(repeat):
        t0 = time.perf_counter()
        jax.block_until_ready(energy_forces(R, nbrs))
        times[k] = time.perf_counter() - t0
    return float(np.median(times) * 1e6)


# --------------------------------------------------------------------------
# ASE + vesin + NumPy
# --------------------------------------------------------------------------
try:
    from ase.calculators.calculator import Calculator, all_changes
except ImportError:  # pragma: no cover - environment dependent
    Calculator, all_changes = object, None


def _to_atoms(positions, radii, box_length, numbers=None):
    """ASE Atoms for a cubic (3D) or square (2D, embedded at z=0) box.

    Parameters
    ----------
    positions : ndarray, shape (N, d)
        Wrapped positions (length).
    radii : ndarray, shape (N,)
        Radii (length), stored as the per-atom array ``"radii"``.
    box_length : float
        Box side (length).
    numbers : ndarray of int, shape (N,), optional
        Atomic numbers (default all 1).

    Returns
    -------
    ase.Atoms
        In 2D the cell is ``diag(L, L, L)`` with ``pbc = (True, True, False)``.
    """
    from ase import Atoms

    n, d = positions.shape
    pos3 = np.zeros((n, 3))
    pos3[:, :d] = positions
    pbc = (True, True, True) if d == 3 else (True, True, False)
    atoms = Atoms(
        numbers=np.ones(n, dtype=int) if numbers is None else numbers,
        positions=pos3,
        cell=np.eye(3) * box_length,
        pbc=pbc,
    )
    atoms.set_array("radii", radii)
    return atoms


class SoftSphereVesin(Calculator):
    """ASE calculator: soft spheres via a vesin neighbour list and NumPy.

    Every :meth:`calculate` builds a fresh half neighbour list with
    ``vesin.NeighborList(cutoff=2*max(radii), full_list=False)`` and evaluates
    ``E = sum (mu_p/2)(1 - l/sigma)^2`` over overlapping pairs and the forces
    with vectorised NumPy (``np.bincount`` scatter).

    Parameters
    ----------
    radii : array_like, shape (N,), optional
        Radii (length); if omitted, the per-atom array ``"radii"`` of the
        Atoms is used.
    mu_p : float
        Pair stiffness (energy).
    """

    implemented_properties = ["energy", "free_energy", "forces"]

    def __init__(self, radii=None, mu_p=MU_P, **kwargs):
        try:
            import vesin
        except ImportError as exc:  # pragma: no cover - environment dependent
            raise ImportError("SoftSphereVesin needs vesin (pip install vesin==0.6.2)") from exc
        if Calculator is object:  # pragma: no cover
            raise ImportError("SoftSphereVesin needs ase (pip install ase==3.29.0)")
        super().__init__(**kwargs)
        self._vesin = vesin
        self.radii = None if radii is None else np.asarray(radii, dtype=np.float64)
        self.mu_p = float(mu_p)
        self._nl = None
        self._cutoff = None

    def calculate(self, atoms=None, properties=("energy",), system_changes=all_changes):
        """Compute energy (energy units) and forces (energy / length)."""
        super().calculate(atoms, properties, system_changes)
        atoms = self.atoms
        radii = self.radii if self.radii is not None else atoms.get_array("radii")
        cutoff = 2.0 * float(radii.max())
        if self._nl is None or cutoff != self._cutoff:
            self._nl = self._vesin.NeighborList(cutoff=cutoff, full_list=False)
            self._cutoff = cutoff
        i, j, d, D = self._nl.compute(
            points=atoms.positions,
            box=atoms.cell.array,
            periodic=atoms.pbc,
            quantities="ijdD",
            copy=False,
        )
        sigma = radii[i] + radii[j]
        mask = d < sigma
        i, j, d, D, sigma = i[mask], j[mask], d[mask], D[mask], sigma[mask]
        overlap = 1.0 - d / sigma
        energy = 0.5 * self.mu_p * np.dot(overlap, overlap)
        # D = x_j - x_i (+ shift): force on j is (mu_p/sigma)(1 - l/sigma) D/l.
        fj = (self.mu_p * overlap / (sigma * d))[:, None] * D
        n = len(atoms)
        forces = np.empty((n, 3))
        for a in range(3):
            forces[:, a] = np.bincount(j, fj[:, a], minlength=n) - np.bincount(
                i, fj[:, a], minlength=n
            )
        self.results = {"energy": energy, "free_energy": energy, "forces": forces}


def _eval_cost_ase(atoms, repeat, seed=1, amplitude=1e-6):
    """Median microseconds of ``get_forces`` on freshly perturbed positions."""
    rng = np.random.default_rng(seed)
    base = atoms.get_positions()
    perturbed = base + amplitude * rng.standard_normal((repeat + 1,) + base.shape)
    if not all(atoms.pbc):
        perturbed[..., 2] = base[:, 2]  # stay in the plane in 2D
    atoms.set_positions(perturbed[-1])
    atoms.get_forces()  # warm-up (allocations, first neighbour list)
    times = np.empty(repeat)
    for k in range(repeat):
        atoms.set_positions(perturbed[k])
        t0 = time.perf_counter()
        atoms.get_potential_energy()  # one calculate: energy and forces together
        atoms.get_forces()  # served from the results of that calculate
        times[k] = time.perf_counter() - t0
    return float(np.median(times) * 1e6)


def vesin_eval_cost(positions, radii, box_length, repeat=50):
    """Cost of one energy + forces evaluation through ASE + vesin + NumPy.

    Positions are perturbed (1e-6 length) before every call so the ASE
    results cache cannot be reused; each call rebuilds the neighbour list.

    Parameters
    ----------
    positions : array_like, shape (N, d)
        Positions (length), d = 2 (embedded at z=0, non-periodic z) or 3.
    radii : array_like, shape (N,)
        Radii (length).
    box_length : float
        Periodic box side (length).
    repeat : int
        Number of timed calls.

    Returns
    -------
    float
        Median wall time per evaluation (microseconds).
    """
    positions, radii, box_length = _as_inputs(positions, radii, box_length)
    atoms = _to_atoms(positions, radii, box_length)
    atoms.calc = SoftSphereVesin(radii=radii)
    return _eval_cost_ase(atoms, repeat)


# --------------------------------------------------------------------------
# matscipy
# --------------------------------------------------------------------------
def matscipy_calculator(radii, mu_p=MU_P):
    """matscipy ``PairPotential`` for soft spheres, plus the atomic numbers.

    Each distinct radius becomes a pseudo-element (atomic numbers 1, 2, ...);
    every element pair ``(a, b)`` gets a soft-sphere ``CutoffInteraction``
    with ``sigma = r_a + r_b`` and cutoff ``sigma``.

    Parameters
    ----------
    radii : array_like, shape (N,)
        Radii (length).
    mu_p : float
        Pair stiffness (energy).

    Returns
    -------
    calc : matscipy.calculators.pair_potential.PairPotential
    numbers : ndarray of int, shape (N,)
        Atomic numbers to give the Atoms.
    """
    try:
        from matscipy.calculators.pair_potential import PairPotential
        from matscipy.calculators.pair_potential.calculator import CutoffInteraction
    except ImportError as exc:  # pragma: no cover - environment dependent
        raise ImportError("matscipy peer needs matscipy (pip install matscipy==1.3.1)") from exc

    class SoftSphere(CutoffInteraction):
        """(mu_p/2)(1 - r/sigma)^2 for r < sigma (cutoff = sigma)."""

        def __init__(self, sigma, mu_p):
            super().__init__(sigma)
            self.sigma, self.mu_p = float(sigma), float(mu_p)

        def __call__(self, r, *args):
            x = 1.0 - r / self.sigma
            return np.where(x > 0, 0.5 * self.mu_p * x * x, 0.0)

        def first_derivative(self, r, *args):
            x = 1.0 - r / self.sigma
            return np.where(x > 0, -self.mu_p / self.sigma * x, 0.0)

        def second_derivative(self, r, *args):
            x = 1.0 - r / self.sigma
            return np.where(x > 0, self.mu_p / self.sigma**2, 0.0)

    unique, inverse = np.unique(np.asarray(radii, dtype=np.float64), return_inverse=True)
    pairs = {}
    for a in range(unique.size):
        for b in range(a, unique.size):
            pairs[(a + 1, b + 1)] = SoftSphere(unique[a] + unique[b], mu_p)
    return PairPotential(pairs), inverse.astype(int) + 1


def matscipy_eval_cost(positions, radii, box_length, repeat=50):
    """Cost of one energy + forces evaluation with matscipy's PairPotential.

    matscipy builds its own (full) neighbour list on every call; it also
    computes the virial.  Positions are perturbed before every call.

    Parameters
    ----------
    positions, radii, box_length, repeat
        As in :func:`vesin_eval_cost`.

    Returns
    -------
    float
        Median wall time per evaluation (microseconds).
    """
    positions, radii, box_length = _as_inputs(positions, radii, box_length)
    calc, numbers = matscipy_calculator(radii)
    atoms = _to_atoms(positions, radii, box_length, numbers=numbers)
    atoms.calc = calc
    return _eval_cost_ase(atoms, repeat)


# --------------------------------------------------------------------------
# Self-check
# --------------------------------------------------------------------------
def _self_check():
    cases = [
        ("3D monodisperse N=1000 phi=0.7", random_packing(1000, 0.7, 3, (1.0,), seed=0)),
        ("2D bidisperse N=900 phi=0.9", random_packing(900, 0.9, 2, (1.0, 1.4), seed=0)),
    ]
    print(f"CPU cores available: {os.cpu_count()}")
    ok = True
    for name, (pos, radii, box) in cases:
        print(f"\n=== {name}, L = {box:.6f}")
        e_ref = reference_energy(pos, radii, box)
        e_jax = jaxmd_energy(pos, radii, box)
        rel = abs(e_jax - e_ref) / abs(e_ref)
        print(f"start energy: reference {e_ref:.15e}  jax-md {e_jax:.15e}  rel diff {rel:.2e}")
        ok &= rel <= 1e-12

        # Cross-check energies and forces of the ASE-based peers.
        wrapped, _, _ = _as_inputs(pos, radii, box)
        f_ref = reference_forces(pos, radii, box)
        d = pos.shape[1]
        atoms = _to_atoms(wrapped, radii, box)
        atoms.calc = SoftSphereVesin(radii=radii)
        e_v, f_v = atoms.get_potential_energy(), atoms.get_forces()[:, :d]
        calc, numbers = matscipy_calculator(radii)
        atoms = _to_atoms(wrapped, radii, box, numbers=numbers)
        atoms.calc = calc
        e_m, f_m = atoms.get_potential_energy(), atoms.get_forces()[:, :d]
        fscale = np.abs(f_ref).max()
        for label, e, f in (("vesin", e_v, f_v), ("matscipy", e_m, f_m)):
            re, rf = abs(e - e_ref) / e_ref, np.abs(f - f_ref).max() / fscale
            print(f"{label:>8}: energy rel diff {re:.2e}, forces max rel diff {rf:.2e}")
            ok &= re <= 1e-12 and rf <= 1e-12

        res = jaxmd_fire(pos, radii, box, fmax=1e-10)
        final_ref = reference_energy(res["positions"], radii, box)
        shown = {k: v for k, v in res.items() if k != "positions"}
        print("jaxmd_fire:", shown)
        print(f"final energy by reference: {final_ref:.15e}")

        print(f"jax-md   eval: {jaxmd_eval_cost(pos, radii, box):10.1f} us")
        print(f"vesin    eval: {vesin_eval_cost(pos, radii, box):10.1f} us")
        print(f"matscipy eval: {matscipy_eval_cost(pos, radii, box):10.1f} us")
    print("\nself-check", "PASSED" if ok else "FAILED")
    return ok


if __name__ == "__main__":
    raise SystemExit(0 if _self_check() else 1)
