"""Do the gap sets open below the collision distance when the lead was seen a moment ago?

Usage::

    percorr collect --out dev.parquet --pairs 2100 --seed 7 \\
        --weathers CW06,CW12,CW15,CW18,CW19,CW20,CW01
    python benchmarks/gap_floor.py dev.parquet results/conformance/test_weathers.parquet \\
        --out benchmarks/gap_floor.md

The measure of ``benchmarks/selection_rule.md``: among the pairs where h reported the lead 1-20
frames ago but not now (``c_lead_frames`` in [1, 20], ``y_d_F`` the no-lead value) while the
lead is truly 15-100 m ahead, the share whose calibrated gap set reaches below 5 m, for each
shipped contract over ``y`` (``bnn``) and over ``y`` and h's confidence (``default``). The first
file is the development pairs of the selection rule; the second the test-weather pairs that
``percorr reproduce`` collects. Nothing is chosen from it.
"""

from __future__ import annotations

import argparse
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from percorr.contracts import clopper_pearson, load_dataset, load_default_contract

FLOOR = 5.0  # [m] about the collision distance (the car is 4.79 m long)
CONTRACTS = ("default", "bnn")


def rows(path: Path) -> Iterator[str]:
    ds = load_dataset(path)
    y = dict(zip(ds.y_names, ds.Y.T, strict=True))
    x = dict(zip(ds.x_names, ds.X.T, strict=True))
    recent = (y["c_lead_frames"] >= 1) & (y["c_lead_frames"] <= 20) & (y["y_d_F"] >= 500.0)
    chosen = recent & (x["d_F"] >= 15.0) & (x["d_F"] <= 100.0)
    n = int(chosen.sum())
    for name in CONTRACTS:
        c = load_default_contract(name)
        part = ds.contract_view(c.y_names).select_state(c.x_names)
        pset = c.predict_set(part.Y[chosen])
        low = pset.lower[:, list(c.x_names).index("d_F")]
        k = int((low < FLOOR).sum())
        lo, hi = clopper_pearson(k, n)
        held = float(pset.contains(part.X[chosen]).mean())
        yield (
            f"| {path.name} | `{name}` | {n} of {len(ds)} | {k / n:.3f} [{lo:.3f}, {hi:.3f}] "
            f"| {np.median(low):.1f} | {held:.3f} |"
        )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("data", type=Path, nargs="+")
    parser.add_argument("--out", type=Path, default=Path("benchmarks/gap_floor.md"))
    args = parser.parse_args()
    lines = [
        "# Gap sets when the lead was seen a moment ago",
        "",
        "Pairs where h reported the lead 1-20 frames ago but not now, with the lead truly",
        f"15-100 m ahead; share of calibrated gap sets reaching below {FLOOR:g} m (Clopper-Pearson",
        "95 %), the median lower gap bound, and the share of these sets holding the true state.",
        "Command: `python benchmarks/gap_floor.py " + " ".join(p.name for p in args.data) + "`.",
        "",
        "| pairs | contract | such pairs | set below 5 m | median lower d_F [m] | set holds x |",
        "|---|---|---|---|---|---|",
    ]
    for path in args.data:
        lines.extend(rows(path))
    text = "\n".join(lines) + "\n"
    args.out.write_text(text, encoding="utf-8")
    print(text)


if __name__ == "__main__":
    main()
