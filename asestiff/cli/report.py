"""Reading a results database: the ``plot`` and ``summary`` subcommands, and the row
filters and tables that the sweep commands print with."""

import json
import math
import os

import numpy as np

from .. import analysis, store
from ..protocols.compression import ROPE_COMPRESSION
from ..protocols.rheology import FIBER_RHEOLOGY
from ..store import minor_version, read_rows, summary, unique_rows
from .common import _UsageError, _check_db, _check_outdir


# -- figures ---------------------------------------------------------------------------------

def _minor(row):
    """(major, minor) of the version that wrote a row; (0, 0) for one asestiff did not write."""
    return minor_version(row.get("version", "0.0"))


def _one_version(rows, what="", schema=None):
    """The rows of the model's current code (older ones, other algorithms, left out, said);
    mixed protocols are named.

    With ``schema`` (the task's :class:`asestiff.store.TaskSchema`) the current code is its
    pinned version: every row at or after the pin is a sample of the same ensemble (the
    task keys say so: a sweep skips them), whichever later minor version wrote it, and a
    sample written by several counts once, its newest
    (:func:`asestiff.analysis.rheology_curves`). Without one, the newest minor version in
    the rows."""
    rows, duplicates = unique_rows(rows)
    if duplicates:
        print(f"note: {duplicates} duplicate {what}rows (a sample stored twice) counted once")
    if not rows:
        return rows
    if schema is not None:
        pin = minor_version(schema.code_version())
        old = [r for r in rows if not schema.current(r)]
    else:
        pin = max(_minor(r) for r in rows)
        old = [r for r in rows if _minor(r) != pin]
    if old:
        kept = len(rows) - len(old)
        since = f"{pin[0]}.{pin[1]}" + (" (the task's pinned version) or later"
                                          if schema is not None else "")
        print(f"note: {len(old)} {what}rows of asestiff < {pin[0]}.{pin[1]} left out "
              f"(plotting the {kept} rows of {since})")
        left_out = {id(r) for r in old}
        rows = [r for r in rows if id(r) not in left_out]
    protocols = sorted({r.get("protocol", "{}") for r in rows})
    if len(protocols) > 1:
        print(f"note: the {what}rows come from {len(protocols)} protocols, plotted "
              "together: " + "; ".join(protocols))
    return rows


def _rope_rows(rows):
    # Rope-model rows of the compression task (its spec's parameters, read from
    # run_sample): rows of another model, protocol or program fail the spec's match or
    # lack numeric parameters (rows of asestiff <= 0.3 have no 'model' key: rope rows).
    spec = ROPE_COMPRESSION
    return [r for r in rows if spec.matches(r)
            and all(isinstance(r.get(k), (int, float)) for k in spec.names)]


def _fiber_rows(rows):
    # The composite's rheology rows (not those of another fiber protocol).
    spec = FIBER_RHEOLOGY
    return [r for r in rows if spec.matches(r) and "steps" in r.get("data", {})]


def _measured_eps_c_ext(curves):
    """eps_c,ext of the phi0 = 0 extension curves, means over seeds
    (:func:`asestiff.analysis.empty_network_extension`), as ``plot.rheology_figures``
    takes it (``used``: the inflection of log G, the paper's definition); None with a
    note if there is none or several networks."""
    found = analysis.empty_network_extension(curves)
    if found is None:
        return None
    if len(found["networks"]) > 1:
        print(f"note: phi0 = 0 extension curves of {len(found['networks'])} networks (dim, L, "
              "z, kappa, attached) in the database: eps_c,ext not measured (pass --eps-c-ext)")
        return None
    out = dict(inflection=found["inflection"], half_stretch=found["half_stretch"],
               used="inflection")
    if not math.isfinite(out["inflection"]):
        print("note: eps_c,ext not resolved by the phi0 = 0 extension curves (fewer than "
              "three strains)")
        return None
    print(f"eps_c,ext = {out['inflection']:.4f} (inflection of log G at phi0 = 0, mean of "
          f"{found['n']} seeds; H_S/H = 1/2 at {out['half_stretch']:.4f})")
    return out


def _predicted_eps_c(curves, rope_db, eps_c_ext):
    """{phi0: {'mean', 'sd'}} of the rope model's eps_c(phi0, lambda_c = 1 + eps_c,ext)
    from ``rope_db`` (:func:`asestiff.analysis.predicted_critical_strains`; eps_c,ext as
    the inflection of log G), or None with a note."""
    if eps_c_ext is None:
        print("note: no eps_c,ext (no phi0 = 0 extension curve; pass --eps-c-ext): no "
              "predicted eps_c, no collapse figure")
        return None
    rows = _one_version(_rope_rows(read_rows(rope_db)), what="rope-model ")
    dims = {c["dim"] for c in curves}
    if len(dims) > 1:
        print("note: composite curves of 2D and 3D: no predicted eps_c, no collapse figure")
        return None
    (dim,) = dims
    sizes = sorted({r["n"] for r in rows if r.get("dim") == dim})
    n = sizes[-1] if sizes else None
    if len(sizes) > 1:
        print(f"note: the rope-model database holds N = {sizes} in {dim}D; using N = {n}")
    lambda_c = 1.0 + eps_c_ext["inflection"]
    found, notes = analysis.predicted_critical_strains(rows, (c["phi0"] for c in curves),
                                                       eps_c_ext["inflection"], dim=dim, n=n)
    for note in notes:
        print(f"note: {note}")
    eps_c = {phi0: dict(mean=v["mean"], sd=v["sd"]) for phi0, v in found.items()}
    if not eps_c:
        print("note: no predicted eps_c: no collapse figure")
        return None
    print(f"predicted eps_c(phi0, lambda_c = {lambda_c:.4f}) of the {dim}D rope model "
          f"(N = {n}): " + ", ".join(f"{p:g}: {e['mean']:.4f}" for p, e in eps_c.items()))
    return eps_c


def _load_eps_c(path):
    """``({phi0: {'mean', 'sd'}}, what)`` from a JSON file of predicted eps_c
    (``{"what": str, "eps_c": {"0.4": {"mean": -0.09, "sd": 0.004}, ...}}``; ``sd``
    optional); a clear ``--eps-c`` error otherwise."""
    def bad(why):
        return _UsageError(f"argument --eps-c: {path!r}: {why}")
    try:
        with open(path, encoding="utf-8") as f:
            doc = json.load(f)
    except OSError as exc:
        raise bad(f"cannot be read ({exc.strerror or exc})") from None
    except ValueError as exc:
        raise bad(f"not JSON ({exc})") from None
    if not isinstance(doc, dict) or not isinstance(doc.get("eps_c"), dict) or not doc["eps_c"]:
        raise bad('needs an object with a non-empty "eps_c" mapping of phi0 to '
                  '{"mean": eps_c < 0, "sd": ...}')
    what = doc.get("what")
    if not isinstance(what, str) or not what.strip():
        raise bad('needs "what": a line saying where the predictions come from')
    eps_c = {}
    for key, value in doc["eps_c"].items():
        try:
            phi0 = float(key)
            entry = value if isinstance(value, dict) else {"mean": value}
            mean = float(entry["mean"])
            sd = float(entry.get("sd", float("nan")))
        except (TypeError, ValueError, KeyError):
            raise bad(f'entry {key!r}: {value!r} is not phi0 -> {{"mean": float, "sd": float}}') \
                from None
        if not 0 < phi0 < 1 or not (math.isfinite(mean) and mean < 0):
            raise bad(f"entry {key!r}: needs 0 < phi0 < 1 and a finite eps_c < 0, got {mean!r}")
        eps_c[phi0] = dict(mean=mean, sd=sd)
    return eps_c, what.strip()


def _composite_figures(rows, outdir, *, rope_db=None, eps_c_ext=None, source=None, keep=None,
                       modulus="G", eps_c=None):
    """The composite's figures (``plot.rheology_figures``) of fiber rows; list of paths.

    ``eps_c_ext``: a given eps_c,ext (float) instead of the one measured from the
    phi0 = 0 extension curves. ``eps_c``: ``(prediction, what)`` of
    :func:`_load_eps_c`, instead of the rope model's from ``rope_db``.
    """
    from .. import plot  # matplotlib: loaded when a figure is drawn

    rows = _one_version(rows, what="composite ", schema=FIBER_RHEOLOGY.schema)
    if not rows:
        return []
    figures = plot.rheology_figures
    curves = analysis.rheology_curves(rows)
    if eps_c_ext is None:
        eps_c_ext = _measured_eps_c_ext(curves)
    else:
        print(f"eps_c,ext = {eps_c_ext:g} (given)")
        eps_c_ext = dict(inflection=eps_c_ext, half_stretch=float("nan"), used="inflection")
    note = None
    if eps_c is not None:
        eps_c, note = eps_c
        print(f"predicted eps_c ({note}): "
              + ", ".join(f"{p:g}: {e['mean']:.4f}" for p, e in sorted(eps_c.items())))
    elif rope_db is not None:
        eps_c = _predicted_eps_c(curves, rope_db, eps_c_ext)
    paths = figures(rows, outdir, eps_c=eps_c, eps_c_ext=eps_c_ext, source=source, keep=keep,
                    modulus=modulus, eps_c_note=note)
    for path in paths:
        print(f"wrote {path}")
    return paths


def _rope_figures(rows, outdir, *, source=None, keep=None):
    from .. import plot  # matplotlib: loaded when a figure is drawn

    rows = _one_version(rows)
    if not rows:
        return []
    paths = plot.paper_figures(rows, outdir, source=source, keep=keep)
    for path in paths:
        print(f"wrote {path}")
    return paths


def _parse_where(items):
    """``KEY=VALUE`` strings → [(key, value text)]; a malformed one is a usage error."""
    out = []
    for item in items or ():
        key, sep, value = item.partition("=")
        if not sep or not key.strip() or not value.strip():
            raise _UsageError(f"argument --where: {item!r} is not KEY=VALUE (e.g. L=15, "
                              "attached=false)")
        out.append((key.strip(), value.strip()))
    return out


def _matches(value, text):
    """Whether a row's ``value`` equals the --where ``text``: booleans as true/false (or 1/0),
    numbers to 1e-9 relative, anything else as its string; ``V1,V2,...`` matches any of
    them (e.g. ``lambda_c=1.15,1.2,1.3``)."""
    if "," in text:
        return any(_matches(value, part.strip()) for part in text.split(",") if part.strip())
    if isinstance(value, (bool, np.bool_)):
        lowered = text.lower()
        if lowered not in ("true", "false", "1", "0"):
            return False
        return bool(value) == (lowered in ("true", "1"))
    if isinstance(value, (int, float, np.integer, np.floating)):
        try:
            wanted = float(text)
        except ValueError:
            return False
        return math.isclose(float(value), wanted, rel_tol=1e-9, abs_tol=1e-12)
    return str(value) == text


def _where_rows(rows, where):
    """The rows whose every --where key holds its value; a key that no row has, or a
    selection that leaves nothing, is a usage error naming the argument."""
    for key, text in where:
        if not any(key in row for row in rows):
            known = sorted({k for row in rows for k in row if not k.startswith("_")})
            raise _UsageError(f"argument --where: no row has the key {key!r} (keys: "
                              f"{', '.join(known[:30])})")
        rows = [row for row in rows if key in row and _matches(row[key], text)]
    if where and not rows:
        raise _UsageError("argument --where: no row has " +
                          " and ".join(f"{k} = {v}" for k, v in where))
    return rows


def _figures(db, outdir, *, rope=True, composite=True, rope_db=None, eps_c_ext=None,
             keep=None, phi0=None, modulus="G", eps_c=None, where=()):
    """The figures of a results database: rope-model and composite rows, each by its own
    functions. Returns ``(paths, composite rows found)``.

    ``db``: one database or a list of them (their rows drawn together). Each PNG
    records the databases' file names as its source; with ``keep`` (a list) a
    figure drawn from other databases is kept, not replaced
    (:func:`asestiff.plot.save_figure`). ``phi0`` (a list) keeps only the
    rope-model rows at those φ0 (a figure of some of a database's φ0, such as
    Fig. S3's two beside a sweep of others in the same file). ``where`` (``(key, value
    text)`` pairs, :func:`_parse_where`) keeps only the rows that hold every one (e.g. one
    size of a store that holds several)."""
    dbs = [db] if isinstance(db, (str, os.PathLike)) else list(db)
    rows = _where_rows([row for one in dbs for row in read_rows(one)], where)
    ropes, fibers = _rope_rows(rows), _fiber_rows(rows)
    foreign = len(rows) - len(ropes) - len(fibers)
    if foreign:
        print(f"note: {foreign} rows are not asestiff rope-model results and are left out")
    if phi0 is not None:
        kept = [r for r in ropes if any(abs(float(r["phi0"]) - p) <= 1e-9 for p in phi0)]
        print(f"note: --phi0: {len(kept)} of {len(ropes)} rope-model rows are at "
              f"phi0 = {' '.join(f'{p:g}' for p in phi0)}")
        ropes = kept
    source = " + ".join(os.path.basename(os.fspath(one)) for one in dbs)
    paths = _rope_figures(ropes, outdir, source=source, keep=keep) if rope else []
    if composite:
        paths += _composite_figures(fibers, outdir, rope_db=rope_db, eps_c_ext=eps_c_ext,
                                    source=source, keep=keep, modulus=modulus, eps_c=eps_c)
    return paths, bool(fibers)


def _plot(args):
    """Figures from a results database: rope-model phase diagrams, lambda_c diagrams and
    eps_c families; the composite's G(eps) figures."""
    dbs = [args.db] if isinstance(args.db, (str, os.PathLike)) else list(args.db)
    # A GSD file holds states (with their topology), not rows: its pictures.
    states = [db for db in dbs if os.fspath(db).lower().endswith(".gsd")]
    dbs = [db for db in dbs if db not in states]
    for path in states:
        if not os.path.isfile(path):
            raise _UsageError(f"argument --db: no GSD file {os.fspath(path)!r}")
    if states and not dbs:
        # The row selections and the collapse's inputs have nothing to act on in a state file.
        for flag, given in (("--rope-db", args.rope_db), ("--eps-c", args.eps_c),
                            ("--eps-c-ext", args.eps_c_ext), ("--phi0", args.phi0),
                            ("--where", getattr(args, "where", None)),
                            ("--modulus", args.modulus != "G")):
            if given:
                raise _UsageError(f"argument {flag}: applies to the rows of a results "
                                  "database, and --db names only GSD state files")
        _check_outdir(args.outdir)
        return _state_pictures(states, args)
    for db in dbs:
        _check_db(db, write=False)
    if args.rope_db is not None:
        _check_db(args.rope_db, write=False, flag="--rope-db")
    eps_c = None
    if args.eps_c is not None:
        if args.rope_db is not None:
            raise _UsageError("argument --eps-c: not allowed with --rope-db (two predictions "
                              "of eps_c; give one)")
        eps_c = _load_eps_c(args.eps_c)
    _check_outdir(args.outdir)
    keep = None if args.overwrite else []
    where = _parse_where(getattr(args, "where", None))
    paths, composite = _figures(dbs, args.outdir, rope_db=args.rope_db,
                                eps_c_ext=args.eps_c_ext, keep=keep, phi0=args.phi0,
                                modulus=args.modulus, eps_c=eps_c, where=where)
    names = " + ".join(os.path.basename(os.fspath(db)) for db in dbs)
    for path, source in keep or ():
        print(f"kept {path}: drawn from {source}, not {names} "
              "(--overwrite replaces it)")
    if not paths and not composite and not keep:
        if args.phi0 is not None:
            raise _UsageError(f"argument --phi0: {' + '.join(store.display_url(db) for db in dbs)!r} holds no rope-model rows at "
                              f"phi0 = {' '.join(f'{p:g}' for p in args.phi0)} that make "
                              "a figure")
        raise _UsageError(f"argument --db: {' + '.join(store.display_url(db) for db in dbs)!r} holds no "
                          "asestiff rope-model or composite rows that make a figure")
    if states:
        return max(_state_pictures(states, args), 0 if paths and not keep else 1)
    return 0 if paths and not keep else 1


def _state_pictures(paths, args):
    """The pictures of GSD files' states (:func:`asestiff.plot.state_pictures`); 0 when
    every one was written, 1 when some were kept."""
    from .. import plot

    keep = None if args.overwrite else []
    for path in paths:
        try:
            written = plot.state_pictures(path, args.outdir, source=os.path.basename(path),
                                          keep=keep)
        except ValueError as exc:
            raise _UsageError(f"argument --db: {os.fspath(path)!r}: {exc}") from None
        for out in written:
            print(f"wrote {out}")
    for out, source in keep or ():
        print(f"kept {out}: drawn from {source} (--overwrite replaces it)")
    return 1 if keep else 0


# -- the summary of a database ---------------------------------------------------------------

def _seed_ranges(seeds):
    """'0-4,8,10-12' for a sorted list of seeds ('-' if none)."""
    spans = []
    for s in seeds:
        if spans and s == spans[-1][1] + 1:
            spans[-1][1] = s
        else:
            spans.append([s, s])
    return ",".join(f"{a}" if a == b else f"{a}-{b}" for a, b in spans) or "-"


def _certain(group, q):
    """'certain/reached' of one transition ('-' where no row says)."""
    known = group[f"{q}_certain"] + group[f"{q}_uncertain"]
    return f"{group[f'{q}_certain']}/{group[f'{q}_reached']}" if known else "-"


def _duration(seconds):
    """Seconds as s, min or h, whichever reads best."""
    if seconds < 120:
        return f"{seconds:.1f} s"
    if seconds < 7200:
        return f"{seconds / 60:.1f} min"
    return f"{seconds / 3600:.2f} h"


#: What the s/sample column is: the rows' own times, which include numba's compilation.
TIME_NOTE = ("s/sample: wall time per sample as its row recorded it (build and protocol); "
             "the first sample\nof each process includes loading or compiling the numba "
             "kernels (~30 s with a cold cache)")


def _per_sample(group):
    return group["seconds"] / group["count"] if group["count"] else math.nan


def _version_blocks(rows):
    """{(major, minor): rows}, newest first; each row gets ``_p``, a letter for its protocol
    within its block ('' when the block has one), and the block's list of protocols."""
    blocks = {}
    for row in rows:
        blocks.setdefault(_minor(row), []).append(row)
    out = {}
    for version, block in sorted(blocks.items(), reverse=True):
        protocols = sorted({r.get("protocol", "{}") for r in block})
        letters = ({p: "" for p in protocols} if len(protocols) == 1 else
                   {p: chr(ord("a") + i) if i < 26 else str(i) for i, p in enumerate(protocols)})
        out[version] = ([dict(r, _p=letters[r.get("protocol", "{}")]) for r in block],
                        [] if len(protocols) == 1 else [(letters[p], p) for p in protocols])
    return out


def _protocol_lines(protocols):
    return [f"  protocol {letter}: {text}" for letter, text in protocols]


def _summary_blocks(rows, by, quantities, title, what):
    """Per minor version, newest first: its header line, its :func:`asestiff.store.summary`
    groups (by ``by`` and the protocol letter ``_p``), its rows and its protocols."""
    for (major, minor), (block, protocols) in _version_blocks(rows).items():
        groups = summary(block, by=(*by, "_p"), quantities=quantities)
        seconds = sum(g["seconds"] for g in groups if not math.isnan(g["seconds"]))
        header = (f"{title}, asestiff {major}.{minor}: {len(block)} {what}, "
                  f"{_duration(seconds)} of per-sample time")
        yield header, groups, block, protocols


def _rope_summary_lines(rows):
    lines = []
    blocks = _summary_blocks(rows, ("dim", "n", "phi0", "lambda_c"), ("eps_c", "eps_j"),
                             "rope model", "samples")
    for header, groups, block, protocols in blocks:
        lines += ["", header,
                  f"{'dim':>3} {'n':>5} {'phi0':>6} {'lambda_c':>8} {'p':>1} {'samples':>7} "
                  f"{'seeds':<12} {'eps_c':>8} {'sd':>6} {'certain':>7} {'eps_j':>8} {'sd':>6} "
                  f"{'certain':>7} {'s/sample':>8}"]
        for g in groups:
            lines.append(f"{g['dim']:>3} {g['n']:>5} {g['phi0']:6.3f} {g['lambda_c']:8.3f} "
                         f"{g['_p'] or '-':>1} {g['count']:>7} {_seed_ranges(g['seeds']):<12} "
                         f"{g['eps_c_mean']:8.4f} {g['eps_c_sd']:6.4f} "
                         f"{_certain(g, 'eps_c'):>7} {g['eps_j_mean']:8.4f} "
                         f"{g['eps_j_sd']:6.4f} {_certain(g, 'eps_j'):>7} "
                         f"{_per_sample(g):8.1f}")
        for r in block:
            for q in ("eps_c", "eps_j"):
                if r.get(f"{q}_certain") is not None and not r[f"{q}_certain"]:
                    lines.append(f"  not certain: {q} of phi0 = {r['phi0']:g}, lambda_c = "
                                 f"{r['lambda_c']:g}, seed {r['seed']}: "
                                 f"{r.get(f'{q}_reason') or '?'}")
        lines += _protocol_lines(protocols)
    return lines


#: What each shear-modulus method measures, for the lines that print G0.
_G_METHODS = {"finite-difference": "the paper's secant over +-dgamma of shear",
              "hessian": "the tangent at the relaxed state, exact linear response"}


def _g0_lines(methods):
    """Lines saying which modulus a printed G0 is, and when the two methods differ."""
    methods = list(dict.fromkeys(methods))
    which = " or ".join(f"by {m} ({_G_METHODS.get(m, m)})" for m in methods)
    return [f"G0: G at eps = 0 {which}" + (", the protocol's first method" if len(methods) > 1
                                             else ""),
            "The methods differ where G changes within +-dgamma of the state: at phi0 ~ 0.4 "
            "the composite",
            "at rest sits at the onset of stiffening (README: G0 0.0185 by finite-difference, "
            "0.0089 by hessian)"]


def _fiber_summary_lines(rows):
    lines = []
    blocks = _summary_blocks(rows, ("dim", "L", "z", "kappa", "attached", "branch", "phi0"),
                             ("G0",), "fiber composite", "sample branches")
    for header, groups, block, protocols in blocks:
        lines += ["", header,
                  f"{'dim':>3} {'L':>3} {'z':>5} {'kappa':>7} {'attached':>8} {'branch':>11} "
                  f"{'phi0':>6} {'p':>1} {'samples':>7} {'seeds':<12} {'converged':>9} "
                  f"{'G0':>10} {'s/sample':>8}"]
        for g in groups:
            converged = f"{g['converged']}/{g['count']}"
            lines.append(f"{g['dim']:>3} {g['L']:>3} {g['z']:5.2f} {g['kappa']:7.0e} "
                         f"{str(g['attached']):>8} {g['branch']:>11} {g['phi0']:6.3f} "
                         f"{g['_p'] or '-':>1} {g['count']:>7} {_seed_ranges(g['seeds']):<12} "
                         f"{converged:>9} {g['G0_mean']:10.3e} {_per_sample(g):8.1f}")
        # G0 is the row's G at eps = 0 by its protocol's first method (Rheology.G0).
        lines += _g0_lines(sorted({str(r.get("method") or "finite-difference").split(",")[0]
                                   for r in block}))
        lines += _protocol_lines(protocols)
    return lines


def _summary(args):
    """What a results database holds, per asestiff minor version and parameter point:
    samples and seeds, eps_c and eps_j (mean, sd, how many certain) or the composite's
    G0, and the time per sample (what a resumed sweep has done so far)."""
    _check_db(args.db, write=False)
    rows = read_rows(args.db)
    ropes, fibers = _rope_rows(rows), _fiber_rows(rows)
    foreign = len(rows) - len(ropes) - len(fibers)
    if not ropes and not fibers:
        raise _UsageError(f"argument --db: {store.display_url(args.db)!r} holds no asestiff "
                          "rope-model or composite rows")
    ropes, dup_r = unique_rows(ropes)
    fibers, dup_f = unique_rows(fibers)
    print(f"{store.display_url(args.db)}: {len(ropes)} rope-model samples, {len(fibers)} composite sample "
          "branches")
    if foreign:
        print(f"note: {foreign} rows are not asestiff results and are left out")
    if dup_r + dup_f:
        print(f"note: {dup_r + dup_f} duplicate rows (a sample stored twice) counted once")
    lines = _rope_summary_lines(ropes) + _fiber_summary_lines(fibers)
    print("\n".join(lines[1:] + ["", TIME_NOTE]))
    return 0
