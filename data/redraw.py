"""Redraw every committed figure from the committed data, and compare with docs/figures.

    python data/redraw.py                  # into a new temporary folder, then compare
    python data/redraw.py --out DIR        # into DIR (docs/figures itself: --out docs/figures)

Each folder of ``docs/figures`` is drawn by one ``asestiff plot`` command below, from the
stores and state files under ``data/`` only. Then every committed PNG is looked up in the
redraw and its pixels compared: *same* (every pixel equal), *differs* (how many pixels,
e.g. another matplotlib or fonts), or *not redrawn* (no command draws it: the figure has no
committed data). The exit status is 1 when any committed PNG is not redrawn. A command
also writes figures the repository does not keep (the 3-φ0 phase diagrams of a λ_c sweep);
those are counted, not compared.
"""

import argparse
import glob
import os
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
FIGURES = ROOT / "docs" / "figures"

#: (folder under docs/figures, ``asestiff plot`` arguments but --outdir), paths from the root.
COMMANDS = [
    ("", ["--db", *sorted(glob.glob("data/pictures/*.gsd", root_dir=ROOT))]),
    ("", ["--db", "data/rope/rope3d_fig2b.db"]),
    ("", ["--db", "data/rope/rope2d_figS1.db"]),
    ("rope2d_lambda", ["--db", "data/rope/rope2d_lambda.db"]),
    # ε_c(φ0, λ_c = 1.3) and Fig. 2c: complete in the 3D λ_c store, which is still being
    # computed (S3 and the collapse's λ_c = 1.15, 1.2 follow when their rows are in).
    ("rope3d_lambda", ["--db", "data/rope/rope3d_lambda.db", "--where", "lambda_c=1.3"]),
    ("rope3d_lambda", ["--db", "data/rope/rope3d_lambda.db", "--where", "phi0=0.5"]),  # Fig. 2c
    ("rope3d_collapse", ["--db", "data/rope/rope3d_lambda.db", "--where", "lambda_c=1.3"]),
    ("fig4_stats", ["--db", "data/fig4/fiber3d_L15_fig4.db", "--modulus", "G_hessian",
                    "--eps-c", "data/collapse/rope_gap_eps_c.json"]),
    ("fig4_stats_fd", ["--db", "data/fig4/fiber3d_L15_fig4.db", "--modulus", "G_fd",
                       "--eps-c", "data/collapse/rope_gap_eps_c.json"]),
    ("si", ["--db", "data/fig4/fiber3d_L15_fig4.db", "data/si/fiber_si.db", "--where", "dim=3",
            "L=15", "--modulus", "G_hessian"]),
    ("s10_2d_L40", ["--db", "data/si/fiber_si.db", "--modulus", "G_hessian", "--where", "dim=2",
                    "L=40"]),
    ("s10_2d_L80", ["--db", "data/si/fiber_si.db", "--modulus", "G_hessian", "--where", "dim=2",
                    "L=80"]),
    ("s12_L10", ["--db", "data/si/fiber_si.db", "--where", "dim=3", "L=10", "attached=false",
                 "--modulus", "G_hessian"]),
    ("s12_L15", ["--db", "data/si/fiber_si.db", "--where", "dim=3", "L=15", "attached=false",
                 "--modulus", "G_hessian"]),
]


def redraw(out, commands=COMMANDS):
    """Run each command into ``out/<folder>``; returns the folders drawn."""
    from asestiff.cli import main

    cwd = os.getcwd()
    os.chdir(ROOT)  # the commands name the data by paths from the root
    try:
        for folder, argv in commands:
            target = Path(out) / folder
            print(f"asestiff plot {' '.join(argv)} --outdir {target}", flush=True)
            status = main(["plot", *argv, "--outdir", str(target), "--overwrite"])
            if status not in (0, None):
                raise SystemExit(f"redraw: the command for {folder or '.'!r} failed ({status})")
    finally:
        os.chdir(cwd)


def compare(committed, redrawn):
    """{relative path: 'same' | 'differs in N of M pixels' | 'not redrawn'} of every
    committed PNG, and the number of redrawn PNGs the repository does not keep."""
    from matplotlib.image import imread

    committed, redrawn = Path(committed), Path(redrawn)
    mine = {p.relative_to(committed) for p in committed.rglob("*.png")}
    theirs = {p.relative_to(redrawn) for p in redrawn.rglob("*.png")}
    out = {}
    for rel in sorted(mine):
        if rel not in theirs:
            out[rel] = "not redrawn"
            continue
        a, b = imread(committed / rel), imread(redrawn / rel)
        if a.shape != b.shape:
            out[rel] = f"differs in size {a.shape[:2]} against {b.shape[:2]}"
            continue
        diff = int(np.any(a != b, axis=-1).sum()) if a.ndim == 3 else int((a != b).sum())
        out[rel] = "same" if diff == 0 else f"differs in {diff} of {a.shape[0] * a.shape[1]} pixels"
    return out, len(theirs - mine)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default=None, help="folder to draw into (default: a new "
                                                     "temporary folder)")
    args = parser.parse_args(argv)
    out = Path(args.out) if args.out else Path(tempfile.mkdtemp(prefix="redraw-"))
    redraw(out)
    if out.resolve() == FIGURES.resolve():
        return 0
    result, extra = compare(FIGURES, out)
    for rel, verdict in result.items():
        print(f"{verdict:>36}  {rel}")
    missing = [rel for rel, v in result.items() if v == "not redrawn"]
    same = sum(v == "same" for v in result.values())
    print(f"{len(result)} committed PNGs: {same} the same, {len(result) - same - len(missing)} "
          f"differ, {len(missing)} not redrawn; {extra} redrawn PNGs not kept in the repository "
          f"(drawn into {out})")
    return 1 if missing else 0


if __name__ == "__main__":
    sys.exit(main())
