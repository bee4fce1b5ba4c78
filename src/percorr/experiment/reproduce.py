"""The main job: every experiment that percorr can run on built-in defaults, in order."""

from __future__ import annotations

import multiprocessing
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import Future, ProcessPoolExecutor
from pathlib import Path
from types import TracebackType
from typing import Any

import numpy as np

from percorr.errors import ConfigError
from percorr.experiment.evaluate import safety_table
from percorr.experiment.figures import contact_sheet, draw_boxes
from percorr.experiment.grid import GRID_TRACKS, GRID_WEATHERS
from percorr.sim.scenario import Scenario
from percorr.sim.track import resolve_track
from percorr.sim.world import World

__all__ = [
    "EXTRA_CORRECTORS",
    "REPRODUCE_CONTRACTS",
    "SEEDS",
    "reproduce",
    "summary_lines",
    "write_contact_sheet",
]

# The contracts whose corrected runs ``reproduce`` reports: the shipped default first (its tables
# are Tables I-II; the CQR that reads h's confidence columns, calibrated over episodes), then the
# BNN over y alone that was the default before it, then the paper-preset BNN fitted the same way.
REPRODUCE_CONTRACTS = ("default", "bnn", "paper_bnn")
# Seeds of the runs with h and with h corrected (the headlines are means over them).
SEEDS = 5


def write_contact_sheet(
    tracks: list[str],
    weathers: list[str],
    out: Path,
    gap: float = 25.0,
    seed: int = 0,
    scale: int = 3,
    learned: bool = False,
) -> Path:
    """One frame per (track, weather) with the ego inside the curve and the lead ``gap`` ahead.

    With ``learned``, each frame shows what h makes of it: the detected box with its confidence
    and the fitted lane boundaries (the paper's Figure 1).
    """
    scenarios = []
    for t in tracks:
        station = 0.45 * resolve_track(t).length
        for w in weathers:
            scenarios.append(
                Scenario(name=f"{t}-{w}", track=t, weather=w, ego_start=station, gap=gap)
            )
    world = World(scenarios)
    world.reset(seed)
    if learned:
        from percorr.perception import LearnedObserver, load_perception

        obs = LearnedObserver(load_perception())
        obs.reset(world.batch)
        _, frame = obs.observe(world, True)
        assert frame is not None
        boxes = obs.last_boxes
        conf = obs.last_conf
        lanes = obs.last_lanes
        tiles = [
            np.asarray(
                draw_boxes(
                    frame.rgb[i],
                    boxes[i : i + 1],
                    [f"car {conf[i]:.2f}"],
                    scale=scale,
                    lane_points=lanes[i],
                )
            )
            for i in range(world.batch)
        ]
        scale = 1
    else:
        frame = world.render()
        tiles = list(frame.rgb)
    n = len(weathers)
    grid = [[tiles[r * n + c] for c in range(n)] for r in range(len(tracks))]
    sheet = contact_sheet(
        grid, [Path(t).stem for t in tracks], [Path(w).stem for w in weathers], scale=scale
    )
    out.parent.mkdir(parents=True, exist_ok=True)
    sheet.save(out)
    return out


def _evaluate_grid(
    observer: str,
    out: Path,
    seed: int,
    contract: str | None = None,
    film: str | None = None,
    environment: bool = False,
    progress: bool = True,
    seeds: Sequence[int] | None = None,
) -> Iterator[str]:
    from percorr.experiment.stages import run_observer

    rows, path = run_observer(
        observer,
        out,
        seed=seed,
        contract=contract,
        film=film,
        environment=environment,
        progress=progress,
        seeds=seeds,
    )
    label = f"{observer} observer" + (f" (contract {contract})" if contract else "")
    yield f"== 54 scenarios with the {label}"
    yield safety_table(rows)
    yield f"wrote {path} and {path.with_name('traces.npz')}"
    if film:
        label = path.parent.name
        yield f"wrote {out / 'episode' / f'{film}-{label}.gif'} and its top-down plot"


def _perception_report(out: Path, seed: int) -> Iterator[str]:
    from percorr.experiment.perception_report import write_report
    from percorr.perception import load_perception
    from percorr.sim.weather import TEST_WEATHERS, TRAIN_WEATHERS

    rows, files = write_report(
        load_perception(), [*TEST_WEATHERS, *TRAIN_WEATHERS], out / "perception", seed=seed
    )
    yield "== accuracy of h (recall within 50 m, false-positive rate, d_F / d_L / theta MAE)"
    for r in rows:
        if str(r["weather"]).startswith("W"):
            yield (
                f"{r['weather']!s:5s} recall {float(r['recall_le50']):.3f}"
                f"  FP {float(r['fp_rate']):.3f}  d_F {float(r['dF_mae']):.2f} m"
                f"  d_L {float(r['dL_mae']):.3f} m  theta {float(r['theta_mae_deg']):.2f} deg"
            )
    yield f"wrote {files[0]} and {len(files) - 2} figures"


def _invariant_set(out: Path, seed: int) -> Iterator[str]:
    from percorr.experiment.invariant_set import build_invariant_set

    checks = build_invariant_set(out / "invariant", seed=seed)
    shares = ", ".join(f"{c} {100 * r['share']:.2f}%" for c, r in checks["one_step"].items())
    yield f"== invariant set R: next state inside R from fresh states in R: {shares}"
    yield f"wrote {out / 'invariant' / 'invariant_set.png'}"


def _perfect_run(out: Path, seed: int, progress: bool) -> Iterator[str]:
    """The 54 scenarios with h*, T1-W3-C1 filmed."""
    yield from _evaluate_grid("perfect", out, seed, film="T1-W3-C1", progress=progress)


def _learned_run(out: Path, seeds: Sequence[int], progress: bool) -> Iterator[str]:
    """The 54 scenarios with h over ``seeds``, T1-W2-C1 filmed (the first seed's run)."""
    yield from _evaluate_grid(
        "learned", out, seeds[0], film="T1-W2-C1", progress=progress, seeds=seeds
    )


def _corrected_run(out: Path, seeds: Sequence[int], contract: str, main: bool) -> Iterator[str]:
    """The 54 scenarios corrected with ``contract`` over ``seeds``; the main contract's run is
    filmed (the first seed's), records the environment inference and shows a progress bar."""
    from percorr.experiment.stages import FIG3_SCENARIO

    yield from _evaluate_grid(
        "corrected",
        out,
        seeds[0],
        contract=contract,
        film=FIG3_SCENARIO if main else None,
        environment=main,
        progress=main,
        seeds=seeds,
    )


def _environment_stage(out: Path, contract: str) -> Iterator[str]:
    """The weather inferred from h's observations in the main contract's corrected runs."""
    from percorr.contracts import load_default_contract
    from percorr.experiment.environment_report import write_environment_report
    from percorr.experiment.stages import corrected_label

    env_rows, env_csv, _ = write_environment_report(
        out / "environment",
        data=None,
        test_weathers=(),
        traces=[out / "evaluate" / corrected_label(contract) / "traces.npz"],
        contracts={"paper_bnn": load_default_contract("paper_bnn")},
        progress=False,
    )
    yield "== environment inferred from h's observations in the corrected runs (fog MAE, out-of-E')"
    yield ", ".join(
        f"{r.weather} {r.mae[0]:.1f} / {r.outside_rate:.2f}"
        for r in env_rows
        if r.method == "window" and r.weather.startswith("W")
    )
    yield f"wrote {env_csv}"


def _correction_report(
    out: Path, seed: int, contracts: Sequence[str], test_sets: dict[str, Any]
) -> Iterator[str]:
    """Conformance on the test-weather pairs, the tables, the figures and the report (after
    the corrected runs and every other stage: the report shows their figures)."""
    from percorr.experiment.stages import (
        FIG3_SCENARIO,
        conformance_stage,
        corrected_label,
        write_figures,
        write_html_report,
        write_tables,
    )

    yield "== conformance: pairs collected as D is, in the test weathers W1-W6 (not in D)"
    conf = conformance_stage(out, contracts, test_sets)
    for c, entry in conf.items():
        tw = entry["test_weathers"]
        per = ", ".join(f"{w} {v:.3f}" for w, v in entry["per_weather"].items())
        yield (
            f"contract {c}: coverage on W1-W6 {tw['coverage']:.3f} "
            f"[{tw['ci_low']:.3f}, {tw['ci_high']:.3f}] (n = {tw['n']}); {per}"
        )
    main = write_tables(out, contracts, conf)
    yield "== the paper's experiment (Tables I-II in results/tables/, summary.json)"
    yield from summary_lines(main)
    figures = list(write_figures(out, contracts[0]))
    gif = out / "episode" / f"{FIG3_SCENARIO}-{corrected_label(contracts[0])}.gif"
    figures.append(
        (
            gif,
            f"{FIG3_SCENARIO} corrected (the run counted in Table I): h's detections and lanes, "
            "the inferred weather, and a lane-frame inset with the predicted set (blue box), "
            "h's reading (green) and the corrector's choice (blue dot)",
        )
    )
    report = write_html_report(out, contracts, figures, seed=seed)
    for path, _ in figures:
        yield f"wrote {path}"
    yield f"wrote {report}"


# The correctors beyond the paper's that ``reproduce --correctors`` runs beside it, each on the
# 54 scenarios with the main contract: (choice, behind the conformance monitor).
EXTRA_CORRECTORS = (
    ("value", False),
    ("channelwise", False),
    ("robust", False),
    ("paper", True),
    ("robust", True),
)


def _correctors(out: Path, seed: int) -> Iterator[str]:
    """Every corrector side by side on the 54 scenarios (``tables/correctors.{md,csv}``)."""
    from percorr.experiment.corrector_runs import (
        corrector_comparison,
        corrector_label,
        run_corrector,
        write_comparison,
    )

    labels = ["corrected"]  # the paper's corrector, written by the correction stage
    for choice, monitor in EXTRA_CORRECTORS:
        rows, _ = run_corrector(choice, out, seed=seed, monitor=monitor)
        labels.append(corrector_label(choice, monitor))
        yield f"== 54 scenarios with {labels[-1]}"
        yield safety_table(rows)
    md, _ = write_comparison(corrector_comparison(out, labels), out / "tables" / "correctors")
    yield "== every corrector side by side (results/tables/correctors.md)"
    yield md.read_text(encoding="utf-8").rstrip()


def summary_lines(s: dict[str, Any]) -> Iterator[str]:
    """The printed summary: ours beside the paper's."""
    from percorr.experiment.over_seeds import interval_text

    p = s["paper"]
    over = s.get("over_seeds", {})
    if len(over.get("seeds", [])) > 1:
        n = len(over["seeds"])
        yield (
            f"over {n} seeds (mean [95% interval]): unsafe with h "
            f"{interval_text(over['unsafe_with_h'])}/{s['scenarios']}; recovered "
            f"{interval_text(over['recovered'])} (paper {p['recovered']}); regressions "
            f"{interval_text(over['regressions'])}, at most {over['regressions_max']} in one "
            f"seed; time increase of the recovered "
            f"{interval_text(over['mean_time_increase_pct'])} %"
        )
        yield f"seed {over['seeds'][0]} alone:"
    yield (
        f"unsafe with h: {s['unsafe_with_h']}/{s['scenarios']} (paper {p['unsafe_with_h']}); "
        f"recovered by correction: {s['recovered']}/{s['unsafe_with_h']} "
        f"(paper {p['recovered']}/{p['unsafe_with_h']}); "
        f"regressions: {s['regressions']} (paper {p['regressions']})"
    )
    yield (
        f"mean time-to-finish increase over the recovered: {s['mean_time_increase_pct']:.1f} % "
        f"(paper {p['mean_time_increase_pct']} %)"
    )
    conf = s.get("conformance", {}).get("test_weathers")
    if conf:
        yield (
            f"conformance on the test weathers: {conf['coverage']:.3f} "
            f"[{conf['ci_low']:.3f}, {conf['ci_high']:.3f}] (paper "
            f"{p['conformance_test_weathers']:.3f})"
        )
    held = s.get("conformance", {}).get("held_out_D")
    loop = s.get("mean_set_coverage_corrected")
    if held and loop is not None:
        yield (
            f"coverage: held-out D {held['coverage']:.3f}; closed loop (steps of the corrected "
            f"runs with the true state in the set) {loop:.3f}"
        )
    unrec = s["unrecovered"]
    if unrec:
        yield (
            f"not recovered: {len(unrec)}; of these, the true state left the predicted set "
            f"before the violation in {s['unrecovered_with_set_miss_before_violation']}"
        )
    for c, other in s.get("by_contract", {}).items():
        yield (
            f"with contract {c}: recovered {other['recovered']}/{other['unsafe_with_h']}, "
            f"regressions {other['regressions']}"
            + (
                f"; over seeds recovered {interval_text(other['over_seeds']['recovered'])}"
                if len(other.get("over_seeds", {}).get("seeds", [])) > 1
                else ""
            )
        )
        test = s.get("paired", {}).get(c)
        if test:
            yield (
                f"paired on the same (scenario, seed) runs, {s.get('contract')} against {c}: "
                f"{test['a_only']} finished safely with {s.get('contract')} only, "
                f"{test['b_only']} with {c} only (McNemar exact p = {test['p_value']:.2g})"
            )


def _lines(stage: Callable[..., Iterator[str]], *args: Any) -> list[str]:
    """Run a stage to the end and keep its report lines (what a side process sends back)."""
    return list(stage(*args))


def _test_weather_sets(out: Path) -> dict[str, Any]:
    from percorr.experiment.stages import collect_test_weathers

    return collect_test_weathers(out, progress=False)


class _SideStages:
    """Stages that need nothing from the main sequence, run beside it in one worker process.

    With ``jobs == 1`` each stage runs at once, in this process, when it is submitted. A side
    stage draws its own random numbers from its own seed, so where it runs changes no result.
    The worker is started with ``spawn`` (torch and forked processes do not mix well).
    """

    def __init__(self, jobs: int) -> None:
        if jobs < 1:
            raise ConfigError(f"jobs must be >= 1, got {jobs}")
        self._pool = (
            ProcessPoolExecutor(1, mp_context=multiprocessing.get_context("spawn"))
            if jobs > 1
            else None
        )
        self._pending: list[Future[list[str]]] = []

    @property
    def inline(self) -> bool:
        """True when the stages run in this process (``jobs == 1``)."""
        return self._pool is None

    def __enter__(self) -> _SideStages:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=exc_type is None, cancel_futures=exc_type is not None)

    def submit(self, fn: Callable[..., Any], *args: Any) -> Future[Any]:
        if self._pool is not None:
            return self._pool.submit(fn, *args)
        done: Future[Any] = Future()
        done.set_result(fn(*args))
        return done

    def lines(self, stage: Callable[..., Iterator[str]], *args: Any) -> None:
        """Submit a stage whose report lines :meth:`ready` yields once it has finished."""
        self._pending.append(self.submit(_lines, stage, *args))

    def ready(self, wait: bool = False) -> Iterator[str]:
        """The lines of the finished stages, in submission order (all of them with ``wait``)."""
        while self._pending and (wait or self._pending[0].done()):
            yield from self._pending.pop(0).result()


def reproduce(
    out: Path,
    seed: int = 0,
    learned: bool = True,
    invariant: bool = True,
    contracts: Sequence[str] = REPRODUCE_CONTRACTS,
    correctors: bool = False,
    jobs: int = 2,
    seeds: Sequence[int] | None = None,
) -> Iterator[str]:
    """Run the stages and yield report lines as they finish.

    ``seeds``: the seeds of the runs with h and with h corrected (default: :data:`SEEDS`
    seeds from ``seed`` on); h* draws no noise and runs once, with ``seed``.

    With ``jobs = 2`` (the default) this process runs the contact sheets, the 54 scenarios
    corrected with the main contract and the accuracy report of h, while a second one runs the
    rest in turn (the 54 scenarios with h and with h*, the invariant set, the collection of the
    test-weather pairs, the corrected runs with the other contracts, the environment
    inference); the tables, figures and report come when both are done. ``jobs = 1`` runs
    everything here. The files written are the same either way, bit for bit.

    ``correctors`` adds every corrector beyond the paper's (:data:`EXTRA_CORRECTORS`) on the 54
    scenarios; it is off by default because those runs take several minutes each.
    """
    out.mkdir(parents=True, exist_ok=True)
    run_seeds = list(seeds) if seeds is not None else [seed + k for k in range(SEEDS)]
    run_contracts = learned and bool(contracts)
    with _SideStages(jobs) as side:
        # The side process: everything but the main corrected run and the accuracy report
        # (which come to about as much time as these), in turn, without progress bars.
        show = side.inline
        if learned:
            side.lines(_learned_run, out, run_seeds, show)
        side.lines(_perfect_run, out, seed, show)
        if invariant:
            side.lines(_invariant_set, out, seed)
        if run_contracts:
            test_sets = side.submit(_test_weather_sets, out)
            for c in contracts[1:]:
                side.lines(_corrected_run, out, run_seeds, c, False)
        sheet = write_contact_sheet(
            list(GRID_TRACKS), list(GRID_WEATHERS), out / "sheet.png", seed=seed
        )
        yield f"wrote {sheet}"
        if learned:
            sheet_h = write_contact_sheet(
                list(GRID_TRACKS),
                list(GRID_WEATHERS),
                out / "sheet_learned.png",
                seed=seed,
                learned=True,
            )
            yield f"wrote {sheet_h}"
        yield from side.ready()
        if run_contracts:
            yield from _corrected_run(out, run_seeds, contracts[0], True)
            side.lines(_environment_stage, out, contracts[0])
        yield from side.ready()
        if learned:
            yield from _perception_report(out, seed)
        if run_contracts:
            yield from side.ready(wait=True)
            yield from _correction_report(out, seed, contracts, test_sets.result())
            if correctors:
                yield from _correctors(out, seed)
        yield from side.ready(wait=True)
