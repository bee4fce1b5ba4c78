"""The shipped contracts on conditions drawn afresh: weathers and roads no contract, no choice
and no test here has used (drawn by ``percorr.sim.draw`` with a seed used nowhere else).

Usage::

    python benchmarks/fresh_conditions.py --work /tmp/fresh --out benchmarks/fresh_conditions.md

It draws 12 weathers and 6 tracks (seed 23) into ``--work``, collects 3,000 pairs there as
``percorr collect`` collects D (seed 23), measures the conformance of ``default`` and ``bnn`` per
weather, and runs 36 scenarios (each weather on three of the tracks, controllers C1-C3 in turn,
the grid's lead and speeds) with h*, with h and with h corrected by each contract, over seeds
0-2. Nothing is chosen from these numbers. Files already in ``--work`` are reused.
"""

from __future__ import annotations

import argparse
import csv
import subprocess
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
from scipy.stats import binomtest

from percorr.contracts import clopper_pearson, load_dataset, load_default_contract
from percorr.experiment.collect import draw_scene_files
from percorr.experiment.grid import GRID_CONTROLLERS, grid_scenario
from percorr.experiment.scenario_files import scenarios_toml
from percorr.sim.scenario import Scenario

SEED = 23
N_WEATHERS, N_TRACKS, N_PAIRS, SEEDS = 12, 6, 3000, 3
CONTRACTS = ("default", "bnn")


def prepare(work: Path) -> tuple[list[str], list[str], Path]:
    """The drawn weathers and tracks (TOML files) and the scenario file."""
    ws, ts = draw_scene_files(work / "scenes", N_WEATHERS, N_TRACKS, seed=SEED)
    scenarios: list[Scenario] = []
    for i, w in enumerate(ws):
        for j in range(3):
            t = ts[(i + 2 * j) % len(ts)]
            c = GRID_CONTROLLERS[(i + j) % len(GRID_CONTROLLERS)]
            sc = grid_scenario(t, w, c, seed=5000 + len(scenarios))
            scenarios.append(sc.with_(name=f"{Path(t).stem}-{Path(w).stem}-{c}"))
    path = work / "scenarios.toml"
    path.write_text(scenarios_toml(scenarios, relative_to=work), encoding="utf-8")
    return ws, ts, path


def run(cmd: list[str], log: Path) -> None:
    with log.open("w", encoding="utf-8") as f:
        subprocess.run(cmd, check=True, stdout=f, stderr=subprocess.STDOUT)


def collect_and_evaluate(work: Path) -> None:
    ws, ts, scen = prepare(work)
    pairs = work / "pairs.parquet"
    if not pairs.is_file():
        run(
            [
                "percorr",
                "collect",
                "--out",
                str(pairs),
                "--pairs",
                str(N_PAIRS),
                "--seed",
                str(SEED),
                "--weathers",
                ",".join(ws),
                "--tracks",
                ",".join(ts),
                "--no-progress",
            ],
            work / "collect.log",
        )
    runs = {
        "perfect": ["--observer", "perfect"],
        "learned": ["--observer", "learned", "--seeds", str(SEEDS)],
        "corrected": ["--observer", "corrected", "--seeds", str(SEEDS)],
        "corrected-bnn": ["--observer", "corrected", "--contract", "bnn", "--seeds", str(SEEDS)],
    }
    for label, args in runs.items():
        out = work / "evaluate" / label
        if not (out / "results.csv").is_file():
            run(
                ["percorr", "evaluate", *args, "--scenario-file", str(scen), "--out", str(out)],
                work / f"evaluate_{label}.log",
            )


def _rows(path: Path) -> dict[tuple[str, int], bool]:
    with path.open(encoding="utf-8") as f:
        return {
            (r["scenario"], int(r["seed"])): r["safe"] == "True" and r["finished"] == "True"
            for r in csv.DictReader(f)
        }


def report(work: Path) -> Iterator[str]:
    yield "# The shipped contracts on conditions drawn afresh"
    yield ""
    yield (
        f"Command: `python benchmarks/fresh_conditions.py` (seed {SEED}: {N_WEATHERS} drawn "
        f"weathers, {N_TRACKS} drawn tracks; {N_PAIRS} pairs; 36 scenarios x seeds 0-"
        f"{SEEDS - 1}). Nothing here was chosen from these numbers."
    )
    yield ""
    ds = load_dataset(work / "pairs.parquet")
    widx = pq.read_table(work / "pairs.parquet").column("weather_index").to_numpy()
    names = [Path(w).stem for w in ds.info["weathers"]]
    yield "## Conformance (calibrated sets, all three state columns)"
    yield ""
    yield "| contract | pooled [95 % CP] | " + " | ".join(names) + " | weathers >= 0.90 |"
    yield "|---|---|" + "---|" * len(names) + "---|"
    widths = {}
    for cn in CONTRACTS:
        c = load_default_contract(cn)
        part = ds.contract_view(c.y_names).select_state(c.x_names)
        pset = c.predict_set(part.Y)
        inside = pset.contains(part.X)
        k, n = int(inside.sum()), int(inside.size)
        lo, hi = clopper_pearson(k, n)
        per = [float(inside[widx == i].mean()) for i in range(len(names))]
        width = pset.upper[:, 1] - pset.lower[:, 1]
        widths[cn] = [float(width[widx == i].mean()) for i in range(len(names))]
        cells = " | ".join(f"{v:.3f}" for v in per)
        ok = sum(v >= 0.9 for v in per)
        yield f"| `{cn}` | {k / n:.3f} [{lo:.3f}, {hi:.3f}] | {cells} | {ok} of {len(names)} |"
    yield ""
    yield "Mean `d_L` set width [m]:"
    yield ""
    yield "| contract | " + " | ".join(names) + " |"
    yield "|---|" + "---|" * len(names)
    for cn, w in widths.items():
        yield f"| `{cn}` | " + " | ".join(f"{v:.2f}" for v in w) + " |"
    yield ""
    yield "## Closed loop (safe and finished)"
    yield ""
    ev = work / "evaluate"
    perfect, learned = _rows(ev / "perfect" / "results.csv"), _rows(ev / "learned" / "results.csv")
    yield f"With h*: {sum(perfect.values())} of {len(perfect)}."
    yield ""
    yield (
        "| fed to the controller | per seed: unsafe with h / recovered / regressions "
        "| recovered in all |"
    )
    yield "|---|---|---|"
    corrected = {}
    for label in ("corrected", "corrected-bnn"):
        rows = _rows(ev / label / "results.csv")
        corrected[label] = rows
        by_seed = []
        for s in range(SEEDS):
            keys = [k for k in rows if k[1] == s]
            bad = sum(not learned[k] for k in keys)
            rec = sum(not learned[k] and rows[k] for k in keys)
            reg = sum(learned[k] and not rows[k] for k in keys)
            by_seed.append(f"{bad} / {rec} / {reg}")
        total = sum(not learned[k] and rows[k] for k in rows)
        unsafe = sum(not learned[k] for k in rows)
        name = "h corrected, `default`" if label == "corrected" else "h corrected, `bnn`"
        yield f"| {name} | {'; '.join(by_seed)} | {total} of {unsafe} |"
    a, b = corrected["corrected"], corrected["corrected-bnn"]
    a_only = sum(a[k] and not b[k] for k in a)
    b_only = sum(b[k] and not a[k] for k in a)
    p = binomtest(a_only, a_only + b_only).pvalue if a_only + b_only else 1.0
    yield ""
    yield (
        f"Paired on the same runs: `default` safe where `bnn` is not in {a_only}, the reverse in "
        f"{b_only} (McNemar exact p = {p:.2g})."
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--work", type=Path, default=Path("/tmp/fresh"))
    parser.add_argument("--out", type=Path, default=Path("benchmarks/fresh_conditions.md"))
    args = parser.parse_args()
    args.work.mkdir(parents=True, exist_ok=True)
    collect_and_evaluate(args.work)
    text = "\n".join(report(args.work)) + "\n"
    args.out.write_text(text, encoding="utf-8")
    print(text)


if __name__ == "__main__":
    np.seterr(all="ignore")
    main()
