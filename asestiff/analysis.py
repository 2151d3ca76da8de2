r"""Analysis of stored results: G(ε) curves, critical strains, the rope-model collapse.

The composite's rheology rows (its task spec
:data:`asestiff.protocols.rheology.FIBER_RHEOLOGY`, one row per strain branch) are joined into curves by :func:`rheology_curves`; the paper's
derived quantities are computed from them:

- :func:`critical_extension_strain`: ε_c,ext of a curve under extension, both
  as the inflection point of log G(ε) (the steepest rise of log G, where the
  network crosses from bending to stretching) and as the strain where
  H_S/H first reaches ½;
- :func:`softening_minimum`: the strain of the minimum of G under compression;
- :func:`rope_critical_strain`: ε_c(φ0, λ_c) of the 3D rope model from its
  stored rows, interpolated linearly in λ_c, so that the predicted
  ε_c(φ0, z) = ε_c(φ0, λ_c = 1 + ε_c,ext) of the paper follows;
- :func:`collapse_spread`: how well G/G0 collapses when ε is divided by the
  predicted ε_c (the spread of the minimum's position before and after).

All functions take plain arrays or the row dicts of
:func:`asestiff.store.read_rows`; none computes anything new.
"""

import json
import math
from collections import defaultdict

import numpy as np

__all__ = ["rheology_curves", "critical_extension_strain", "softening_minimum",
           "rope_critical_strain", "collapse_spread", "protocol_of", "CURVE_KEYS",
           "CONSTRUCTION_KEYS"]

#: The parameters that identify one composite sample (its curve joins the rows of
#: its branches): the rheology task's parameters (``FIBER_RHEOLOGY.names``) without
#: ``branch``, with ``protocol`` and ``version``. Written out, not read from the spec:
#: this module imports nothing of ours (benchmarks/import_graph.py's layers);
#: tests/test_task_specs.py checks that the two agree.
CURVE_KEYS = ("dim", "L", "z", "phi0", "kappa", "attached", "seed", "protocol", "version")


def _minor(version):
    parts = str(version).split(".")
    return ".".join(parts[:2])


def _protocol_key(text, merge):
    """The protocol JSON without the keys in ``merge`` (canonical, for grouping)."""
    if not merge:
        return text
    protocol = {k: v for k, v in json.loads(text or "{}").items() if k not in merge}
    return json.dumps(protocol, sort_keys=True)


#: Row keys that tell two constructions of one seed apart (a later version may build
#: another network from it); a curve's ``construction`` holds their values in this order.
CONSTRUCTION_KEYS = ("n_atoms", "n_inclusions", "z0", "phi0_actual")


def _version_tuple(version):
    return tuple(int(p) if p.isdigit() else 0 for p in str(version).split("."))


#: The moduli of a composite step and the flag that says whether each was measured
#: reliably (relaxations converged; for the Hessian G: a positive definite Hessian,
#: no negative pivot, and a small residual).
MODULI = (("G", "G_converged"), ("G_fd", "G_fd_converged"),
          ("G_hessian", "G_hessian_converged"))


#: Protocol keys that concern one branch only (compression: where it ends and when it
#: counts as jammed; extension: where it ends): rows of one sample whose protocols differ
#: only in them are its two branches, or one branch run further, not two samples.
BRANCH_KEYS = ("eps_min", "eps_max", "jam_fraction")


def rheology_curves(rows, merge=BRANCH_KEYS, versions="latest", unconverged="mask"):
    """Join the branch rows of each composite sample into one curve ordered by ε.

    Parameters
    ----------
    rows : list of dict
        Rows of :func:`asestiff.store.read_rows`; rows of other models, and rows of
        another protocol of the composite (those with a ``protocol_name``: the
        rheology task's rows have none, its protocol is implied), are skipped.
    merge : sequence of str
        Protocol keys that do not separate curves: rows whose protocols differ only
        in them are joined into one curve. Default :data:`BRANCH_KEYS`: a
        compression branch stopped by ``jam_fraction`` and its extension branch
        are one sample, and so is a compression branch rerun further than the
        first one (``eps_min``); ``()`` separates every protocol. At a strain present in
        several rows the row of the protocol listed first in sorted order is used;
        ``protocol`` of the curve is that of its first row.
    versions : {'latest', 'all'}
        A sample (equal parameters, seed, protocol and construction: ``n_atoms``,
        ``n_inclusions``, ``z0``, ``phi0_actual`` of its rows) recomputed by a later
        minor version is one sample: ``'latest'`` takes each of its branches (ε < 0,
        ε > 0) from the newest version that has it (so means over seeds do not count
        it twice, and a branch that only an older version computed is kept; the
        curve's ``versions`` lists those used, newest first); ``'all'`` keeps one
        curve per version. A seed whose network a later version builds differently
        (another construction) is another sample and is kept in both.
    unconverged : {'mask', 'keep'}
        ``'mask'`` (default): a modulus (``G``, ``G_fd``, ``G_hessian``) whose
        step says it did not converge (``G_converged`` etc. False: a relaxation
        did not converge, or the Hessian had a negative pivot, i.e. the relaxed
        state is not a minimum) is NaN in the curve, so it enters no mean,
        minimum or inflection; ``n_masked`` counts them (of ``G``). ``'keep'``:
        the stored values as they are. The rows keep them either way.

    Returns
    -------
    list of dict
        One per sample (the :data:`CURVE_KEYS`, with ``version`` cut to
        major.minor), sorted by (z, kappa, phi0, seed): those parameters, plus
        ``branches`` (the branch names joined), ``eps_jam`` (or None), ``G0``, and
        one 1D array per per-step field (``eps``, ``G``, ``G_fd``, ``G_hessian``,
        ``stretch_fraction``, ``nonaffinity``, ...), with ε = 0 once; NaN at the
        steps of rows that lack the field (written by a version before it).
    """
    if versions not in ("latest", "all"):
        raise ValueError(f"versions must be 'latest' or 'all', got {versions!r}")
    if unconverged not in ("mask", "keep"):
        raise ValueError(f"unconverged must be 'mask' or 'keep', got {unconverged!r}")
    groups = defaultdict(list)
    for row in rows:
        if (row.get("model") != "fiber" or row.get("protocol_name") is not None
                or "data" not in row):
            continue
        key = tuple(_minor(row.get(k)) if k == "version"
                    else _protocol_key(row.get(k), merge) if k == "protocol" else row.get(k)
                    for k in CURVE_KEYS)
        groups[key].append(row)
    curves = []
    for key, members in groups.items():
        steps = defaultdict(list)
        seen = set()
        branches = []
        eps_jam, deepest = None, np.inf
        members = sorted(members, key=lambda r: (str(r.get("branch")), str(r.get("protocol"))))
        # A field that some rows lack (written before it existed) is NaN at their steps.
        names = list(dict.fromkeys(n for row in members for n in row["data"]["steps"]))
        for row in members:
            branches.append(str(row.get("branch")))
            data = row["data"]["steps"]
            # ε_jam of the row that went furthest in compression (merged reruns).
            lowest = float(np.min(data["eps"]))
            if lowest < deepest:
                deepest, eps_jam = lowest, row.get("eps_jam")
            for k, eps in enumerate(np.asarray(data["eps"], dtype=float)):
                token = round(float(eps), 12)
                if token in seen:
                    continue
                seen.add(token)
                for name in names:
                    values = data.get(name)
                    steps[name].append(np.nan if values is None else np.asarray(values)[k])
        order = np.argsort(steps["eps"])
        curve = dict(zip(CURVE_KEYS, key))
        curve["protocol"] = members[0].get("protocol")
        curve["construction"] = tuple(members[0].get(k) for k in CONSTRUCTION_KEYS)
        curve.update(branches=",".join(dict.fromkeys(branches)), eps_jam=eps_jam,
                     n_rows=len(members))
        for name, values in steps.items():
            curve[name] = np.asarray(values)[order]
        curve["n_masked"] = 0
        if unconverged == "mask":
            for name, flag in MODULI:
                if name not in curve or flag not in curve:
                    continue
                ok = np.asarray(curve[flag], dtype=float)
                bad = ok == 0.0  # NaN (a row without the flag) is not a failure
                curve[name] = np.where(bad, np.nan, np.asarray(curve[name], dtype=float))
                if name == "G":
                    curve["n_masked"] = int(bad.sum())
        zero = np.flatnonzero(curve["eps"] == 0.0)
        curve["G0"] = float(curve["G"][zero[0]]) if len(zero) else float("nan")
        curves.append(curve)
    if versions == "latest":
        identity = [k for k in CURVE_KEYS if k != "version"] + ["construction"]

        def sample(c):
            return tuple(str(c[k]) if k == "protocol" else c[k] for k in identity)

        by_sample = defaultdict(list)
        for c in curves:
            by_sample[sample(c)].append(c)
        curves = [_newest_branches(group) for group in by_sample.values()]
    curves.sort(key=lambda c: (c["z"], c["kappa"], c["phi0"], c["seed"]))
    return curves


def _newest_branches(group):
    """One curve of a sample from its curves of several minor versions: each branch
    (ε < 0, ε > 0) from the newest version that has it, ε = 0 from the newest.

    A branch is a task of its own, so a sample's compression can be written by one
    version and its extension by an older one (both at or after the task's pinned
    version: the same ensemble); a branch is never mixed within itself.
    """
    group = sorted(group, key=lambda c: _version_tuple(c["version"]), reverse=True)
    base = dict(group[0])
    eps = np.asarray(base["eps"], dtype=float)
    arrays = [k for k, v in base.items() if isinstance(v, np.ndarray) and v.shape == eps.shape]
    used = [base["version"]]
    for side in (np.less, np.greater):
        if side(eps, 0.0).any():
            continue
        donor = next((c for c in group[1:] if side(np.asarray(c["eps"], float), 0.0).any()),
                     None)
        if donor is None:
            continue
        take = side(np.asarray(donor["eps"], float), 0.0)
        for k in set(arrays) | {k for k, v in donor.items() if isinstance(v, np.ndarray)
                                and v.shape == take.shape}:
            mine = np.asarray(base.get(k, np.full(len(eps), np.nan)), dtype=float)
            theirs = np.asarray(donor.get(k, np.full(len(take), np.nan)), dtype=float)[take]
            base[k] = np.concatenate([mine, theirs])
        eps = np.asarray(base["eps"], dtype=float)
        arrays = [k for k, v in base.items() if isinstance(v, np.ndarray)
                  and v.shape == eps.shape]
        base["branches"] = ",".join(dict.fromkeys(base["branches"].split(",")
                                                  + donor["branches"].split(",")))
        base["n_rows"] += donor["n_rows"]
        if "G_converged" in donor:  # the donor's masked G on the branch it gives
            flags = np.asarray(donor["G_converged"], dtype=float)
            base["n_masked"] += int(np.count_nonzero(take & (flags == 0.0)))
        used.append(donor["version"])
    if len(used) > 1:
        order = np.argsort(eps, kind="stable")
        for k in arrays:
            base[k] = base[k][order]
    base["versions"] = tuple(dict.fromkeys(used))
    return base


def _finite_positive(eps, values):
    eps = np.asarray(eps, dtype=float)
    values = np.asarray(values, dtype=float)
    ok = np.isfinite(eps) & np.isfinite(values) & (values > 0)
    return eps[ok], values[ok]


def critical_extension_strain(eps, G, stretch_fraction=None):
    r"""ε_c,ext of a curve under extension (ε > 0), by two definitions.

    Parameters
    ----------
    eps, G : (n,) float
        Strains and moduli of one curve (any order; only ε > 0 and G > 0 are used,
        with ε = 0 when present as the start).
    stretch_fraction : (n,) float, optional
        H_S/H at the same strains.

    Returns
    -------
    dict
        ``inflection``: the strain of the steepest rise of log G (the inflection
        point of log G(ε)), from the largest finite-difference slope between
        consecutive strains, refined by the vertex of the parabola through that
        slope and its neighbours (at the midpoints of the intervals); NaN with
        fewer than three strains. ``max_slope``: d log G/dε there.
        ``inflection_linear``: the same on a linear axis, the strain of the
        steepest rise of G itself (max dG/dε, the inflection of G(ε) drawn
        linearly); it lies later than the log reading where G grows faster
        than exponentially and then straightens, and at the last interval
        when G still curves upward at the end of the range (then it is only a
        lower bound; ``inflection_linear_interior`` says which).
        ``half_stretch``: the first strain where H_S/H reaches ½ (linear
        interpolation), NaN if never (or no ``stretch_fraction``).
    """
    e, g = _finite_positive(eps, G)
    keep = e >= 0
    e, g = e[keep], g[keep]
    order = np.argsort(e)
    e, g = e[order], g[order]
    out = dict(inflection=float("nan"), max_slope=float("nan"), half_stretch=float("nan"),
               inflection_linear=float("nan"), inflection_linear_interior=False)
    if len(e) >= 3:
        mid = 0.5 * (e[1:] + e[:-1])
        for name, values in (("inflection", np.log(g)), ("inflection_linear", g)):
            slope = np.diff(values) / np.diff(e)
            k = int(np.argmax(slope))
            if name == "inflection":
                out["max_slope"] = float(slope[k])
            else:
                out["inflection_linear_interior"] = bool(0 < k < len(slope) - 1)
            out[name] = float(mid[k])
            if 0 < k < len(slope) - 1:
                x, y = mid[k - 1:k + 2], slope[k - 1:k + 2]
                a, b, _ = np.polyfit(x, y, 2)
                if a < 0:
                    vertex = -b / (2 * a)
                    if x[0] <= vertex <= x[2]:
                        out[name] = float(vertex)
    if stretch_fraction is not None:
        e_all = np.asarray(eps, dtype=float)
        s_all = np.asarray(stretch_fraction, dtype=float)
        keep = (e_all > 0) & np.isfinite(s_all)
        order = np.argsort(e_all[keep])
        es, ss = e_all[keep][order], s_all[keep][order]
        above = np.flatnonzero(ss >= 0.5)
        if len(above):
            k = int(above[0])
            if k == 0:
                out["half_stretch"] = float(es[0])
            else:
                x0, x1, y0, y1 = es[k - 1], es[k], ss[k - 1], ss[k]
                out["half_stretch"] = float(x0 + (0.5 - y0) * (x1 - x0) / (y1 - y0))
    return out


def empty_network_extension(curves, modulus="G"):
    """ε_c,ext of the empty networks: every φ0 = 0 extension curve, each reading.

    Parameters
    ----------
    curves : list of dict
        :func:`rheology_curves`; curves with inclusions or without an extension
        branch are skipped.
    modulus : str
        The curves' modulus column read (``'G'``, the first method; ``'G_hessian'``
        where some curves lack the finite differences).

    Returns
    -------
    dict or None
        None without such a curve. Else ``per_sample`` ({(seed, version):
        :func:`critical_extension_strain` of that curve}), ``n``, ``networks``
        (the set of (dim, L, z, kappa, attached) the curves come from: a mean
        over several is no ε_c,ext of one network), and per reading
        (``inflection``, ``half_stretch``, ``inflection_linear``) its mean over
        the samples and ``<reading>_sd`` (NaN below two finite values).
    """
    empty = [c for c in curves if c["phi0"] == 0
             and set(c["branches"].split(",")) & {"extension", "both"}]
    if not empty:
        return None
    per_sample = {(c["seed"], c.get("version")): critical_extension_strain(
                      c["eps"], c[modulus], c.get("stretch_fraction")) for c in empty}
    out = dict(per_sample=per_sample, n=len(per_sample),
               networks={(c["dim"], c["L"], c["z"], c["kappa"], c["attached"]) for c in empty})
    for name in ("inflection", "half_stretch", "inflection_linear"):
        values = np.array([v[name] for v in per_sample.values()], dtype=float)
        values = values[np.isfinite(values)]
        out[name] = float(values.mean()) if len(values) else float("nan")
        out[name + "_sd"] = float(values.std(ddof=1)) if len(values) > 1 else float("nan")
    return out


def predicted_critical_strains(rope_rows, phi0_values, eps_c_ext, dim=3, n=None):
    """The rope model's prediction of the composites' ε_c: ε_c(φ0, λ_c = 1 + ε_c,ext).

    Parameters
    ----------
    rope_rows : list of dict
        Rope-model rows (:func:`asestiff.store.read_rows`).
    phi0_values : iterable of float
        The composites' φ0; φ0 ≤ 0 is skipped.
    eps_c_ext : float
        ε_c,ext of the empty network (:func:`empty_network_extension`).
    dim, n : int
        The rope model's dimension and size (``n`` None: any).

    Returns
    -------
    (dict, list of str)
        {φ0: :func:`rope_critical_strain` (``mean``, ``sd``, ...)} and one note
        per φ0 that the rows cannot predict (no rows, λ_c outside their range).
    """
    out, notes = {}, []
    if eps_c_ext is None or not math.isfinite(eps_c_ext):
        return out, ["no eps_c,ext"]
    for phi0 in sorted(set(phi0_values)):
        if phi0 <= 0:
            continue
        try:
            out[phi0] = rope_critical_strain(rope_rows, phi0, 1.0 + eps_c_ext, dim=dim, n=n)
        except ValueError as exc:
            notes.append(f"no predicted eps_c at phi0 = {phi0:g}: {exc}")
    return out, notes


def softening_minimum(eps, G):
    """The strain and value of the minimum of G under compression (ε ≤ 0).

    The smallest G on the grid, refined by the vertex of the parabola through
    log G at it and its neighbours when it is interior. Returns
    ``(eps_min, G_min, interior)``; ``interior`` is False when the minimum is
    the last (most compressed) strain or ε = 0, i.e. no minimum was resolved.
    """
    e, g = _finite_positive(eps, G)
    keep = e <= 0
    e, g = e[keep], g[keep]
    if not len(e):
        return float("nan"), float("nan"), False
    order = np.argsort(e)
    e, g = e[order], g[order]
    k = int(np.argmin(g))
    interior = 0 < k < len(e) - 1
    e_min, g_min = float(e[k]), float(g[k])
    if interior:
        a, b, c = np.polyfit(e[k - 1:k + 2], np.log(g[k - 1:k + 2]), 2)
        if a > 0:
            vertex = -b / (2 * a)
            if e[k - 1] <= vertex <= e[k + 1]:
                e_min, g_min = float(vertex), float(np.exp(c - b * b / (4 * a)))
    return e_min, g_min, interior


def rope_critical_strain(rows, phi0, lambda_c, dim=3, n=None, versions="latest"):
    """ε_c(φ0, λ_c) of the rope model from stored rows: mean and sd over seeds.

    Rows at the requested φ0 (within 1e-9) are grouped by λ_c; ``lambda_c``
    between two stored values is interpolated linearly (mean and sd alike);
    outside the stored range it is an error. Samples without ε_c (not reached)
    are left out and counted.

    ``versions='latest'`` (default) uses only the rows of the newest minor
    version among those at this φ0 (all λ_c alike, so that an interpolation
    never joins two versions): a minor version grows other samples from the
    same seeds and may fix what older rows got wrong (0.5 fixed image flags in
    thin cells), so older rows are neither averaged with newer ones nor used
    where the newer sweep lacks a λ_c. ``'all'`` pools every row.

    Returns
    -------
    dict
        ``mean``, ``sd``, ``n_samples`` (at the bracketing λ_c values, summed),
        ``lambda_c_values`` (the stored ones used), ``version`` (the minor
        version used, or None with ``versions='all'``).
    """
    if versions not in ("latest", "all"):
        raise ValueError(f"versions must be 'latest' or 'all', got {versions!r}")
    chosen = []
    for row in rows:
        # rope rows of the compression task (no protocol_name: its protocol is implied)
        if (row.get("model", "rope") != "rope" or row.get("protocol_name") is not None
                or row.get("dim") != dim):
            continue
        if n is not None and row.get("n") != n:
            continue
        if not math.isclose(float(row.get("phi0", -1)), float(phi0), abs_tol=1e-9):
            continue
        chosen.append(row)
    version = None
    if versions == "latest" and chosen:
        newest = max(_version_tuple(_minor(r.get("version", "0.0"))) for r in chosen)
        chosen = [r for r in chosen
                  if _version_tuple(_minor(r.get("version", "0.0"))) == newest]
        version = ".".join(str(v) for v in newest)
    by_lambda = defaultdict(list)
    for row in chosen:
        if row.get("eps_c") is None:
            continue
        by_lambda[float(row["lambda_c"])].append(float(row["eps_c"]))
    if not by_lambda:
        raise ValueError(f"rows: no rope-model eps_c stored at phi0 = {phi0} (dim {dim})")
    values = sorted(by_lambda)
    stats = {lc: (float(np.mean(v)), float(np.std(v, ddof=1)) if len(v) > 1 else float("nan"),
                  len(v)) for lc, v in by_lambda.items()}
    lambda_c = float(lambda_c)
    for lc in values:
        if math.isclose(lc, lambda_c, abs_tol=1e-9):
            m, s, k = stats[lc]
            return dict(mean=m, sd=s, n_samples=k, lambda_c_values=[lc], version=version)
    lower = [v for v in values if v < lambda_c]
    upper = [v for v in values if v > lambda_c]
    if not lower or not upper:
        where = f" of asestiff {version}" if version else ""
        raise ValueError(f"lambda_c = {lambda_c} is outside the stored rope-model values"
                         f"{where} {values} at phi0 = {phi0}; run that sweep")
    a, b = lower[-1], upper[0]
    w = (lambda_c - a) / (b - a)
    (ma, sa, ka), (mb, sb, kb) = stats[a], stats[b]
    return dict(mean=(1 - w) * ma + w * mb, sd=(1 - w) * sa + w * sb, n_samples=ka + kb,
                lambda_c_values=[a, b], version=version)


def collapse_spread(eps_min, eps_c):
    """How well dividing by the predicted ε_c collapses the softening minima.

    Parameters
    ----------
    eps_min : (k,) float
        Strain of the minimum of G of each curve (compression, < 0).
    eps_c : (k,) float
        The predicted ε_c(φ0, z) of each curve (< 0).

    Returns
    -------
    dict
        ``spread_eps``: sd/|mean| of ε_min (the relative spread before scaling),
        ``spread_scaled``: sd/|mean| of ε_min/ε_c (after), ``ratio``:
        spread_scaled / spread_eps (< 1: the scaling collapses the minima).
    """
    e = np.asarray(eps_min, dtype=float)
    c = np.asarray(eps_c, dtype=float)
    ok = np.isfinite(e) & np.isfinite(c) & (c != 0)
    e, c = e[ok], c[ok]
    if len(e) < 2:
        return dict(spread_eps=float("nan"), spread_scaled=float("nan"), ratio=float("nan"),
                    n_curves=int(len(e)))
    scaled = e / c
    spread_eps = float(np.std(e, ddof=1) / abs(np.mean(e)))
    spread_scaled = float(np.std(scaled, ddof=1) / abs(np.mean(scaled)))
    return dict(spread_eps=spread_eps, spread_scaled=spread_scaled,
                ratio=spread_scaled / spread_eps if spread_eps > 0 else float("nan"),
                n_curves=int(len(e)))


def protocol_of(curve):
    """The protocol dict of a curve (its rows' canonical JSON)."""
    return json.loads(curve.get("protocol") or "{}")
