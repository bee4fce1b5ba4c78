"""Learning curve of the ``confidence`` recipe: test-weather conformance and set width against
the size of D, E''s reach into fog and rain, and the variety of road geometry in D.

Usage::

    OMP_NUM_THREADS=1 python benchmarks/learning_curve.py --work /tmp/lc \
        --out benchmarks/learning_curve.md

Every variant of D is collected with ``percorr collect --confidence`` (seed 0, the contract
weathers CW01-CW20 and T1-T3, plus drawn weathers and tracks) and fitted with the command of the
shipped ``confidence`` contract (CQR on y and h's confidence columns, episode-wise split,
per-column normalised score, calibrated over episodes at 0.9 / 0.8), with ``--epochs`` training
epochs (the shipped fit kept its epoch 20 of 300). Each contract is measured on

* the test weathers W1-W6 (1,800 pairs, seed 1, as ``percorr reproduce`` collects them),
* ``dev``: 2,100 pairs in the development weathers on T1-T3 (seed 7),
* ``gen``: 3,000 pairs in weathers and on roads none of the D's hold (CW01, T3 and draws with
  seed 5),

as ``benchmarks/selection_rule.md`` defines them. No choice is made from these numbers: they
measure how conformance moves with the data. Collected files are kept in ``--work`` and reused.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np


@dataclass(frozen=True)
class Variant:
    name: str
    axis: str
    pairs: int
    draw_weathers: int = 60
    draw_tracks: int = 20
    reach: float = 1.0

    def collect_args(self) -> list[str]:
        return [
            "--pairs", str(self.pairs), "--seed", "0", "--confidence",
            "--draw-weathers", str(self.draw_weathers), "--draw-tracks", str(self.draw_tracks),
            "--reach", str(self.reach),
        ]  # fmt: skip


VARIANTS = (
    Variant("D5k", "size", 5_000),
    Variant("D20k", "size", 20_000),
    Variant("D50k", "size", 50_000),
    Variant("D20k-reach0.5", "reach", 20_000, reach=0.5),
    Variant("D20k-tracks0", "tracks", 20_000, draw_tracks=0),
    Variant("D20k-tracks60", "tracks", 20_000, draw_tracks=60),
)
EVAL_SETS = {
    "dev": [
        "--pairs", "2100", "--seed", "7", "--confidence",
        "--weathers", "CW06,CW12,CW15,CW18,CW19,CW20,CW01",
    ],
    "gen": [
        "--pairs", "3000", "--seed", "5", "--confidence", "--weathers", "CW01", "--tracks", "T3",
        "--draw-weathers", "29", "--draw-tracks", "10",
    ],
}  # fmt: skip
FIT_ARGS = [
    "--method", "cqr", "--preset", "default", "--state", "theta,d_L,d_F", "--split", "default",
    "--seed", "0", "--confidence-level", "0.9", "--split-by", "episode",
    "--column-scale", "per-column", "--score", "normalized", "--cluster-level", "0.8",
]  # fmt: skip
WEATHERS = ("W1", "W2", "W3", "W4", "W5", "W6")


def _percorr(args: list[str]) -> float:
    """Run one ``percorr`` command; its wall time [s]."""
    t0 = time.perf_counter()
    subprocess.run(["percorr", *args], check=True, stdout=subprocess.DEVNULL)
    return time.perf_counter() - t0


def _collect(path: Path, args: list[str], times: dict[str, float]) -> None:
    if not path.is_file():
        print(f"collect {path.name}", flush=True)
        times[path.stem] = _percorr(["collect", "--out", str(path), "--no-progress", *args])


def _measure(contract: Any, sets: dict[str, Any]) -> dict[str, Any]:
    from percorr.contracts.report import conformance_rows

    rows = conformance_rows(contract, sets)
    out: dict[str, Any] = {}
    for r in rows:
        if r.dimension == "all":
            out[r.dataset] = {"n": r.n, "coverage": r.coverage, "ci": [r.ci_low, r.ci_high]}
    for r in rows:
        if r.dimension == "d_L":
            out[r.dataset]["d_L_width"] = r.mean_width
    return out


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--work", type=Path, required=True, help="folder for data and contracts")
    ap.add_argument("--out", type=Path, required=True, help="Markdown page to write")
    ap.add_argument("--epochs", type=int, default=40)
    ap.add_argument("--scale", type=float, default=1.0, help="pairs of every D times this")
    a = ap.parse_args(argv)
    a.work.mkdir(parents=True, exist_ok=True)

    from percorr.contracts import load_dataset
    from percorr.contracts.io import load_contract, load_default_contract
    from percorr.experiment.stages import collect_test_weathers

    times: dict[str, float] = {}
    for name, args in EVAL_SETS.items():
        _collect(a.work / f"{name}.parquet", args, times)
    sets: dict[str, Any] = {}
    t0 = time.perf_counter()
    parts = collect_test_weathers(a.work, progress=False)  # about 15 s; as reproduce does
    times["test_weathers"] = time.perf_counter() - t0
    sets.update({k: parts[k] for k in WEATHERS})
    for name in EVAL_SETS:
        sets[name] = load_dataset(a.work / f"{name}.parquet")

    results: dict[str, Any] = {}
    for v in VARIANTS:
        v = replace(v, pairs=max(100, round(v.pairs * a.scale)))
        data = a.work / f"{v.name}.parquet"
        _collect(data, v.collect_args(), times)
        pt, card = a.work / f"{v.name}.pt", a.work / f"{v.name}.json"
        if not pt.is_file():
            print(f"fit {v.name}", flush=True)
            times[f"fit {v.name}"] = _percorr(
                ["fit-ppc", str(data), *FIT_ARGS, "--epochs", str(a.epochs),
                 "--out", str(pt), "--card", str(card)]
            )  # fmt: skip
        c = json.loads(card.read_text(encoding="utf-8"))
        results[v.name] = {
            "variant": v.__dict__,
            "heldout": c["heldout"]["coverage"],
            "best_epoch": c.get("best_epoch"),
            **_measure(load_contract(pt), sets),
        }
        print(v.name, json.dumps({k: results[v.name][k] for k in ("heldout", "W1", "W6")}))
    for name in ("confidence", "default"):
        results[f"shipped {name}"] = {
            "heldout": None,
            **_measure(load_default_contract(name), sets),
        }
    (a.work / "learning_curve.json").write_text(
        json.dumps({"results": results, "seconds": times}, indent=2), encoding="utf-8"
    )
    a.out.write_text(_page(results, times, a), encoding="utf-8")
    print(f"wrote {a.out}")


def _page(results: dict[str, Any], times: dict[str, float], a: argparse.Namespace) -> str:
    import torch

    from percorr.bench import machine_info

    m = machine_info()
    head = (
        "| D | axis | pairs | drawn weathers / tracks | reach | held-out | dev | gen | "
        + " | ".join(WEATHERS)
        + " | lowest W | W6 d_L width [m] | W1-W6 mean d_L width [m] |"
    )
    lines = [head, "|" + "---|" * (head.count("|") - 1)]
    for name, r in results.items():
        v = r.get("variant")
        cov = [r[w]["coverage"] for w in WEATHERS]
        widths = [r[w]["d_L_width"] for w in WEATHERS]
        n = [r[w]["n"] for w in WEATHERS]
        mean_w = float(np.average(widths, weights=n))
        held = "-" if r["heldout"] is None else f"{r['heldout']:.3f}"
        desc = (
            [v["axis"], f"{v['pairs']:,}", f"{v['draw_weathers']} / {v['draw_tracks']}",
             f"{v['reach']:g}"]
            if v else ["shipped", "-", "-", "-"]
        )  # fmt: skip
        cells = [name, *desc, held, f"{r['dev']['coverage']:.3f}", f"{r['gen']['coverage']:.3f}"]
        cells += [f"{c:.3f}" for c in cov]
        cells += [f"{min(cov):.3f}", f"{widths[-1]:.2f}", f"{mean_w:.2f}"]
        lines.append("| " + " | ".join(cells) + " |")
    n_w = [results["D20k"][w]["n"] for w in WEATHERS]
    t = ", ".join(f"{k} {v:.0f}" for k, v in times.items())
    return "\n".join(
        [
            "# Learning curve of the `confidence` recipe",
            "",
            "Coverage of the calibrated sets (all three state columns jointly) and the mean width"
            " of the `d_L` sets, per data set the contract was fitted on. "
            f"Test-weather pairs per weather: {', '.join(map(str, n_w))}; "
            f"dev {results['D20k']['dev']['n']}, gen {results['D20k']['gen']['n']}. "
            "Every D: seed 0, CW01-CW20 x T1-T3 plus the drawn weathers and tracks shown;"
            " `reach` is the drawn weathers' share of the presets' fog and rain range."
            f" Fits: `percorr fit-ppc D.parquet {' '.join(FIT_ARGS)} --epochs {a.epochs}`;"
            " the shipped rows are the contracts in `src/percorr/data/contracts/` (`confidence`:"
            " D20k's recipe with 300 epochs; `default`: the paper's BNN on y alone).",
            "",
            *lines,
            "",
            "## Setup",
            "",
            f"- Command: `OMP_NUM_THREADS=1 python benchmarks/learning_curve.py --work <scratch>"
            f" --out {a.out} --epochs {a.epochs}`",
            f"- Machine: {m['cpu']}, {m['cores']} cores, Python {m['python']}, numpy "
            f"{np.__version__}, torch {torch.__version__}; one process",
            f"- Wall times [s]: {t}",
            "",
        ]
    )


if __name__ == "__main__":
    main()
