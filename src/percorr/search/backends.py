"""Execution backends for batch workloads: lists of scenario batches run with one observer.

A sweep (``percorr evaluate`` on a large scenario file, ``percorr falsify``, a severity map) is a
list of :class:`BatchJob` s, each a lockstep batch of scenarios, plus one :class:`ObserverSpec`
and a seed. A backend runs the jobs and hands back one :class:`BatchResult` per job:

* :class:`LocalBackend` (``--backend local``): one job after another in this process;
* :class:`RayBackend` (``--backend ray``): one Ray task per job; it connects to the cluster at
  ``RAY_ADDRESS`` when that is set and otherwise starts a local Ray (``pip install -e ".[ray]"``).

Determinism. A scene's result depends only on its scenario and the seed: its random streams
are its own (the seed mixed with the scene's content, :func:`~percorr.sim.world.scene_key`),
h's and the contract's numerics are the same for a frame whatever the batch around it, and an
ended scene leaves the batch. So a scene gives the same row alone, in any batch, at any position,
on any worker, in any order of finishing, resumed or not: the local and the Ray backend, and
any ``--batch-size``, give the same rows bit for bit as one local batch.

Files. A scenario may name weather or track TOML files; a job carries their text
(:attr:`BatchJob.files`) and a contract file travels inside the :class:`ObserverSpec`, so that
workers on other machines need only percorr itself installed, not this machine's files.

Resuming. :func:`run_sweep` writes each finished batch to ``<checkpoints>/<key>.json``
atomically (a temporary file, then a rename) and, when started again with the same jobs, loads
those and runs only the others: an interrupted sweep (Ctrl-C, a killed worker or machine)
restarted with the same command and output folder loses no finished batch. ``key`` hashes
everything the result depends on, so a changed scenario, observer, contract, seed or version is
recomputed rather than mistaken for a finished one; a job found again at another position
(a sweep with a sampler more or less) is reused.

Example::

    >>> jobs = split_batches(scenario_grid(), batch_size=18)          # doctest: +SKIP
    >>> results = run_sweep(jobs, ObserverSpec("perfect"), 0, LocalBackend())  # doctest: +SKIP
    >>> [r.robustness for r in results[0].margins][:2]                 # doctest: +SKIP
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import tempfile
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Final, Protocol

from percorr import __version__
from percorr.errors import ConfigError
from percorr.experiment.evaluate import ScenarioResult
from percorr.experiment.observers import ClosedLoop, check_corrector
from percorr.experiment.runner import Observer
from percorr.experiment.scenario_files import scenario_to_dict
from percorr.search.robustness import Robustness
from percorr.sim.scenario import Scenario
from percorr.util.files import float_from_json, write_json, write_text_atomic

__all__ = [
    "BACKENDS",
    "Backend",
    "BatchJob",
    "BatchResult",
    "LocalBackend",
    "ObserverSpec",
    "RayBackend",
    "make_backend",
    "run_batch",
    "run_sweep",
    "split_batches",
    "sweep_rows",
]

BACKENDS: Final = ("local", "ray")
_CHECKPOINT_FORMAT: Final = "percorr.batch/1"


def _sha256(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def _is_file_ref(value: str) -> bool:
    return value.strip().lower().endswith(".toml")


# ----------------------------------------------------------------------------- the observer
@dataclass(frozen=True)
class ObserverSpec:
    """What to build in every worker: an observer by name (and contract), or a factory.

    ``name``: ``perfect``, ``learned``, ``filtered`` or ``corrected`` (see
    :func:`percorr.experiment.observers.make_observer`). ``contract``: for ``corrected``, a file
    (``*.pt``) or the name of a shipped contract; :meth:`create` reads a file's bytes into
    ``contract_bytes`` so that remote workers need not see it. ``corrector`` and ``monitor``: for
    ``corrected``, the corrector (``paper``, ``value``, ``channelwise``, ``robust``) and whether
    its sets pass the conformance monitor (:func:`percorr.experiment.observers.make_loop`); the
    defaults ``paper`` without monitor are the paper's observer, and only other choices enter
    :meth:`identity` (so the keys of existing checkpoints stay valid). ``factory``: a picklable
    zero-argument callable returning an :class:`~percorr.experiment.runner.Observer` (driven by
    the scenarios' own controllers), for observers that ``make_loop`` does not build; ``name``
    then only labels it, and the result key includes the factory's qualified name, not its
    state.
    """

    name: str
    contract: str | None = None
    contract_bytes: bytes | None = field(default=None, repr=False)
    factory: Callable[[], Observer] | None = None
    corrector: str = "paper"
    monitor: bool = False

    def __post_init__(self) -> None:
        if self.factory is not None:
            if self.corrector != "paper" or self.monitor:
                raise ConfigError("an observer factory takes no corrector or monitor choice")
            return
        check_corrector(self.name, self.corrector, self.monitor)

    @property
    def default_corrector(self) -> bool:
        """The paper's corrector without monitor (or no corrected observer at all)."""
        return self.corrector == "paper" and not self.monitor

    @classmethod
    def create(
        cls,
        name: str,
        contract: str | Path | None = None,
        corrector: str = "paper",
        monitor: bool = False,
    ) -> ObserverSpec:
        """A spec for ``make_loop(name, contract, corrector, monitor)``, checked now (unknown
        observer or corrector, a contract, corrector or monitor for another observer, a missing
        or unreadable contract file)."""
        from percorr.experiment.observers import OBSERVERS, load_contract_spec

        if name not in OBSERVERS:
            raise ConfigError(f"unknown observer {name!r}; known: {', '.join(OBSERVERS)}")
        if contract is not None and name != "corrected":
            raise ConfigError("a contract applies only to the corrected observer")
        check_corrector(name, corrector, monitor)
        if name != "corrected":
            return cls(name)
        spec = str(contract) if contract is not None else None
        load_contract_spec(spec if spec is not None else "default")  # fails early, clearly
        data = None
        if spec is not None and Path(spec).is_file():
            data = Path(spec).read_bytes()
        return cls(name, spec, data, corrector=corrector, monitor=monitor)

    def identity(self) -> dict[str, Any]:
        """What the results depend on (hashed into every job key)."""
        contract: str | None = self.contract
        if self.contract_bytes is not None:
            contract = f"sha256:{_sha256(self.contract_bytes)}"
        factory = None
        if self.factory is not None:
            f = self.factory
            factory = f"{getattr(f, '__module__', '?')}.{getattr(f, '__qualname__', repr(f))}"
        out: dict[str, Any] = {"observer": self.name, "contract": contract, "factory": factory}
        if not self.default_corrector:
            out.update(corrector=self.corrector, monitor=self.monitor)
        return out

    def build(self) -> Observer:
        """The observer, in this process (contract bytes written to a temporary file if the
        original path is not here). A corrector or monitor choice needs its own controllers
        too: see :meth:`build_loop`."""
        return self.build_loop().observer

    def build_loop(self) -> ClosedLoop:
        """The observer with the controllers it runs with, in this process."""
        from percorr.experiment.observers import make_loop, scenario_controllers

        if self.factory is not None:
            return ClosedLoop(self.factory(), scenario_controllers, self.name)
        contract: str | None = self.contract
        if self.contract_bytes is not None:
            contract = str(_materialise_contract(self.contract, self.contract_bytes))
        return make_loop(self.name, contract, self.corrector, self.monitor, self.contract)


def _materialise_contract(original: str | None, data: bytes) -> Path:
    digest = _sha256(data)
    if original is not None:
        p = Path(original)
        if p.is_file() and _sha256(p.read_bytes()) == digest:
            return p
    folder = Path(tempfile.gettempdir()) / "percorr-sweep-files" / "contracts"
    path = folder / f"{digest[:32]}.pt"
    if not path.is_file():
        folder.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
        tmp.write_bytes(data)
        os.replace(tmp, path)
    return path


# ----------------------------------------------------------------------------- jobs
# Bumped whenever what a scene computes changes (a checkpoint of older results is then stale).
# 2: per-scene random streams and batch-invariant numerics.
RESULTS_FORMAT = 2


@dataclass(frozen=True)
class BatchJob:
    """One lockstep batch: its position in the sweep, its scenarios and the TOML files they name.

    ``files``: ``(path as written in a scenario, file text)`` for every weather or track file the
    scenarios refer to (see :meth:`of`).
    """

    index: int
    scenarios: tuple[Scenario, ...]
    files: tuple[tuple[str, str], ...] = ()

    def __post_init__(self) -> None:
        if not self.scenarios:
            raise ConfigError("a batch job needs at least one scenario")
        names = [s.name for s in self.scenarios]
        if len(set(names)) != len(names):
            raise ConfigError(f"batch {self.index}: scenario names must be unique")

    @classmethod
    def of(cls, index: int, scenarios: Sequence[Scenario]) -> BatchJob:
        """A job with the text of every weather and track file its scenarios name."""
        files: dict[str, str] = {}
        for sc in scenarios:
            for ref in (sc.track, sc.weather):
                if _is_file_ref(ref) and ref not in files:
                    try:
                        files[ref] = Path(ref.strip()).read_text(encoding="utf-8")
                    except OSError as exc:
                        raise ConfigError(
                            f"scenario {sc.name!r}: cannot read {ref}: {exc}"
                        ) from None
        return cls(index, tuple(scenarios), tuple(sorted(files.items())))

    def key(self, observer: ObserverSpec, seed: int) -> str:
        """A hash of everything the job's result depends on (not of file paths, only of their
        names and content, so that a moved output folder still resumes)."""
        contents = dict(self.files)

        def ref(value: str) -> str:
            if value in contents:
                return f"{Path(value).name}@sha256:{_sha256(contents[value].encode())}"
            return value

        scenes = []
        for sc in self.scenarios:
            d = scenario_to_dict(sc)
            d["track"], d["weather"] = ref(sc.track), ref(sc.weather)
            scenes.append(d)
        payload = {
            "scenarios": scenes,
            "seed": int(seed),
            "version": __version__,
            "results_format": RESULTS_FORMAT,
            **observer.identity(),
        }
        text = json.dumps(payload, sort_keys=True, allow_nan=True)
        return _sha256(text.encode())[:24]


def split_batches(scenarios: Sequence[Scenario], batch_size: int = 0) -> list[BatchJob]:
    """Consecutive batches of ``batch_size`` scenarios in the given order (0: one batch)."""
    if batch_size < 0:
        raise ConfigError(f"batch size must be >= 0 (0: one batch), got {batch_size}")
    if not scenarios:
        raise ConfigError("no scenarios to run")
    size = len(scenarios) if batch_size == 0 else batch_size
    return [
        BatchJob.of(i, scenarios[start : start + size])
        for i, start in enumerate(range(0, len(scenarios), size))
    ]


# ----------------------------------------------------------------------------- results
@dataclass(frozen=True)
class BatchResult:
    """What one job produced: a results row and the margins of every scenario, in job order."""

    index: int
    key: str
    rows: tuple[ScenarioResult, ...]
    margins: tuple[Robustness, ...]
    seconds: float = 0.0  # wall-clock time of the batch where it ran (not part of the result)

    def to_json(self) -> dict[str, Any]:
        return {
            "format": _CHECKPOINT_FORMAT,
            "index": self.index,
            "key": self.key,
            "seconds": self.seconds,
            "rows": [dataclasses.asdict(r) for r in self.rows],
            "margins": [dataclasses.asdict(m) for m in self.margins],
        }

    @classmethod
    def from_json(cls, data: dict[str, Any]) -> BatchResult:
        if data.get("format") != _CHECKPOINT_FORMAT:
            raise ValueError(f"not a batch checkpoint ({data.get('format')!r})")
        return cls(
            index=int(data["index"]),
            key=str(data["key"]),
            rows=tuple(ScenarioResult(**_floats(ScenarioResult, r)) for r in data["rows"]),
            margins=tuple(Robustness(**_floats(Robustness, m)) for m in data["margins"]),
            seconds=float(data["seconds"]),
        )

    def fingerprint(self) -> str:
        """A hash of the result itself (rows and margins, floats to the last bit; no timing)."""
        d = self.to_json()
        d.pop("seconds")
        return _sha256(json.dumps(d, sort_keys=True, allow_nan=True).encode())


def _floats(cls: type, row: dict[str, Any]) -> dict[str, Any]:
    """A checkpoint row with its float fields read back (``null`` NaN, ``"inf"``)."""
    floats = {f.name for f in dataclasses.fields(cls) if f.type in ("float", float)}
    return {k: float_from_json(v) if k in floats else v for k, v in row.items()}


def run_batch(job: BatchJob, observer: ObserverSpec, seed: int) -> BatchResult:
    """Run one job in this process: one world of its scenarios, reset with ``seed``.

    With the observer's own name in every row (a factory-built observer keeps its own), and the
    controllers that go with it (:meth:`ObserverSpec.build_loop`).
    """
    from percorr.experiment.evaluate import evaluate
    from percorr.search.robustness import episode_robustness

    t0 = time.perf_counter()
    scenarios, originals = _local_scenarios(job)
    loop = observer.build_loop()
    rows, log = evaluate(scenarios, loop.observer, loop.make_controller, seed=seed)
    rows = [
        dataclasses.replace(r, track=o.track, weather=o.weather)
        for r, o in zip(rows, originals, strict=True)
    ]
    return BatchResult(
        index=job.index,
        key=job.key(observer, seed),
        rows=tuple(rows),
        margins=tuple(episode_robustness(log)),
        seconds=time.perf_counter() - t0,
    )


def _local_scenarios(job: BatchJob) -> tuple[list[Scenario], tuple[Scenario, ...]]:
    """The job's scenarios with file references that work here: the original path when it holds
    the same text, else a copy written under the temporary folder (one per original path)."""
    mapping: dict[str, str] = {}
    for ref, text in job.files:
        p = Path(ref.strip())
        try:
            same = p.is_file() and p.read_text(encoding="utf-8") == text
        except OSError:
            same = False
        if same:
            continue
        digest = _sha256(f"{ref}\0{text}".encode())[:32]
        target = Path(tempfile.gettempdir()) / "percorr-sweep-files" / digest / p.name
        if not target.is_file():
            write_text_atomic(target, text)
        mapping[ref] = str(target)
    local = [
        sc.with_(track=mapping.get(sc.track, sc.track), weather=mapping.get(sc.weather, sc.weather))
        for sc in job.scenarios
    ]
    return local, job.scenarios


# ----------------------------------------------------------------------------- backends
class Backend(Protocol):
    """Runs jobs; yields one result per job as each finishes (in any order)."""

    name: str

    def run(
        self, jobs: Sequence[BatchJob], observer: ObserverSpec, seed: int
    ) -> Iterator[BatchResult]: ...

    def close(self) -> None: ...


@dataclass
class LocalBackend:
    """The jobs one after another in this process (the lockstep batch is the parallelism)."""

    name: str = "local"

    def run(
        self, jobs: Sequence[BatchJob], observer: ObserverSpec, seed: int
    ) -> Iterator[BatchResult]:
        for job in jobs:
            yield run_batch(job, observer, seed)

    def close(self) -> None:
        return None


def _import_ray() -> Any:
    try:
        import ray
    except ImportError:
        raise ConfigError(
            'the ray backend needs Ray: pip install -c constraints.txt -e ".[ray]"'
        ) from None
    return ray


class RayBackend:
    """One Ray task per job (``num_cpus=1`` each), results yielded as tasks finish.

    Connects to ``address`` (default: the ``RAY_ADDRESS`` environment variable) or, without one,
    starts a local Ray with ``num_cpus`` CPUs (default: all). A Ray already initialised in this
    process is used as it is. Ray retries a task whose worker died (``max_retries``); a retried
    job gives the same result, as every job is deterministic.
    """

    name = "ray"

    def __init__(
        self, address: str | None = None, num_cpus: int | None = None, max_retries: int = 3
    ) -> None:
        ray = _import_ray()
        self._ray = ray
        self._owns = False
        if not ray.is_initialized():
            addr = address or os.environ.get("RAY_ADDRESS") or None
            kwargs: dict[str, Any] = {"log_to_driver": False, "configure_logging": False}
            if addr:
                ray.init(address=addr, **kwargs)
            else:
                ray.init(num_cpus=num_cpus, include_dashboard=False, **kwargs)
            self._owns = True
        self._task = ray.remote(num_cpus=1, max_retries=max_retries)(run_batch)

    @property
    def cpus(self) -> int:
        """CPUs the cluster offers (what the tasks can use at once)."""
        return int(self._ray.cluster_resources().get("CPU", 1))

    def run(
        self, jobs: Sequence[BatchJob], observer: ObserverSpec, seed: int
    ) -> Iterator[BatchResult]:
        ray = self._ray
        if not jobs:
            return
        spec = ray.put(observer)
        pending = [self._task.remote(job, spec, seed) for job in jobs]
        try:
            while pending:
                done, pending = ray.wait(pending, num_returns=1)
                yield ray.get(done[0])
        finally:
            for ref in pending:  # interrupted: do not leave work running
                ray.cancel(ref)

    def close(self) -> None:
        if self._owns and self._ray.is_initialized():
            self._ray.shutdown()
        self._owns = False


def make_backend(name: str, address: str | None = None, num_cpus: int | None = None) -> Backend:
    """``local`` or ``ray`` (see the classes)."""
    if name == "local":
        return LocalBackend()
    if name == "ray":
        return RayBackend(address=address, num_cpus=num_cpus)
    raise ConfigError(f"unknown backend {name!r}; known: {', '.join(BACKENDS)}")


# ----------------------------------------------------------------------------- sweeps
def _checkpoint_path(folder: Path, key: str) -> Path:
    return folder / f"{key}.json"


def _load_checkpoint(path: Path, job: BatchJob, key: str) -> BatchResult | None:
    try:
        result = BatchResult.from_json(json.loads(path.read_text(encoding="utf-8")))
    except (OSError, ValueError, KeyError, TypeError):
        return None  # missing, torn or foreign: run the job again
    if result.key != key or len(result.rows) != len(job.scenarios):
        return None
    return dataclasses.replace(result, index=job.index)


def run_sweep(
    jobs: Sequence[BatchJob],
    observer: ObserverSpec,
    seed: int,
    backend: Backend,
    checkpoints: Path | None = None,
    on_result: Callable[[BatchResult, bool], None] | None = None,
) -> list[BatchResult]:
    """Run every job (skipping those already in ``checkpoints``); results in job order.

    ``on_result(result, resumed)`` is called once per job, ``resumed`` true for a job loaded from
    its checkpoint. Each new result is written to its checkpoint as soon as it arrives, so an
    interruption loses at most the batches still running.
    """
    indices = [j.index for j in jobs]
    if len(set(indices)) != len(indices):
        raise ConfigError("batch jobs must have distinct indices")
    keys = {j.index: j.key(observer, seed) for j in jobs}
    done: dict[int, BatchResult] = {}
    todo: list[BatchJob] = []
    for job in jobs:
        found = None
        if checkpoints is not None:
            key = keys[job.index]
            found = _load_checkpoint(_checkpoint_path(checkpoints, key), job, key)
        if found is not None:
            done[job.index] = found
            if on_result is not None:
                on_result(found, True)
        else:
            todo.append(job)
    if todo:
        for result in backend.run(todo, observer, seed):
            if result.key != keys[result.index]:
                raise RuntimeError(f"batch {result.index}: result key does not match its job")
            if checkpoints is not None:
                path = _checkpoint_path(checkpoints, result.key)
                write_json(path, result.to_json(), indent=None)
            done[result.index] = result
            if on_result is not None:
                on_result(result, False)
    return [done[i] for i in indices]


def sweep_rows(results: Sequence[BatchResult]) -> list[ScenarioResult]:
    """All result rows of a sweep, in job order."""
    return [r for res in results for r in res.rows]
