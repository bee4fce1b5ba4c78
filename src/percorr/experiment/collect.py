"""Collect the data set ``D = {(y_i, (x_i, e_i))}`` of a perception contract in the world.

The ego is driven by the perfect observer h* and a safe controller (C1-C3, mixed over the
scenes), so every episode stays safe, while the learned perception h runs on the rendered frame
of every step exactly as it runs in the closed loop (:class:`LearnedObserver`, with its lane-hold
memory over consecutive steps). Each step gives one pair: h's ``y`` and the true state ``x`` of
the frame, with the environment ``e`` (the weather's fields and the track's numeric id).

Excitation. Driving on h* alone would keep the car on the centre line at cruise speed, and the
contract would know nothing of the states it is asked about when h drives. Each scene therefore
draws its own initial offset, heading, gap and speeds, and one of three kinds of traffic:

* ``follow``: the lead starts 12-40 m ahead and brakes hard to a stop (4-8 m/s^2), waits,
  drives on and brakes again, so that the ego stops close behind it (the controller's spare gap
  ``gap_margin`` is drawn from 1, 2.5 or 5 m; RSS braking keeps every choice safe);
* ``approach``: the lead starts 45-95 m ahead, slower than the ego, and brakes once;
* ``free``: the lead starts 110-260 m ahead, beyond the sensor range, and drives faster than the
  ego; in half of these scenes it slows down later and comes into view from afar.

On top, a slowly varying lateral bias (Ornstein-Uhlenbeck, :attr:`CollectConfig.bias_std`) is
added to the ``d_L`` the controller sees, so the car tracks off-centre, and a small
Ornstein-Uhlenbeck steering disturbance is added to its steering command. Both use only the
excitation generator; h never sees them. An episode that ends anyway (finish line, or an
unsafe state) simply stops contributing pairs.

All scenes (``len(weathers) * len(tracks) * replicas``) run in lockstep for
:attr:`CollectConfig.duration` seconds; the valid steps are then subsampled evenly to the
requested number of pairs. Example::

    >>> ds = collect_pairs(200, weathers=("CW05",), tracks=("T3",))  # doctest: +SKIP
    >>> ds.Y.shape, ds.X.shape, ds.e_names[-1]                      # doctest: +SKIP
    ((200, 13), (200, 7), 'track_id')
"""

from __future__ import annotations

import math
import os
import tempfile
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Final

import numpy as np

import percorr
from percorr.contracts.dataset import PairDataset
from percorr.control import BatchController, make_controller, select_memory
from percorr.errors import ConfigError
from percorr.experiment.collect_plan import (
    COLLECT_TRACKS,
    SCENE_KINDS,
    CollectConfig,
    ScenePlan,
    plan_scenes,
    resolve_names,
    track_ids,
)
from percorr.experiment.perceived import FilteredObserver
from percorr.perception.learned import CONFIDENCE_COLUMNS
from percorr.perception.perfect import perfect_observer
from percorr.rng import make_rng
from percorr.runtime.lane_filter import FILTERED_Y_COLUMNS
from percorr.sim.weather import CONTRACT_WEATHERS, WEATHER_FIELDS
from percorr.sim.world import COLLISION, LANE_DEPARTURE, RUNNING, World
from percorr.types import (
    D_L,
    SENSOR_RANGE,
    STATE_NAMES,
    STEER,
    V_E,
    Y_D_L,
    FloatArray,
    IntArray,
    lead_seen,
)
from percorr.util.progress import Progress

__all__ = [
    "COLLECT_TRACKS",
    "SCENE_KINDS",
    "CollectConfig",
    "Collection",
    "check_writable",
    "collect_pairs",
    "collect_run",
    "coverage",
    "draw_scene_files",
    "error_table",
    "observation_errors",
    "plan_scenes",
    "track_ids",
    "write_collection",
]

Y_COLUMNS: Final = ("y_theta", "y_d_L", "y_d_F")
CONFIDENCE_UNITS: Final = {
    "c_lane_mass": "log(1 + probability mass)",
    "c_lane_points": "points",
    "c_lane_both": "0/1",
    "c_lane_residual": "m",
    "c_det_conf": "-",
}
E_COLUMNS: Final = (*WEATHER_FIELDS, "track_id")
CLOSE_GAP: Final = 15.0  # [m] d_F below which a pair counts as a close gap (coverage)


@dataclass(frozen=True)
class Collection:
    """The result of :func:`collect_run`: D plus per-pair labels that fitting does not use.

    ``episode`` (scene index), ``time`` [s] and ``weather_index`` (into ``info["weathers"]``)
    are ``(n,)`` arrays row-aligned with ``dataset``; ``dataset.info`` holds the metadata.
    """

    dataset: PairDataset
    episode: IntArray
    time: FloatArray
    weather_index: IntArray
    stats: dict[str, Any] = field(default_factory=dict)

    def errors(self) -> dict[str, dict[str, float]]:
        """h's errors per weather (see :func:`observation_errors`)."""
        ds = self.dataset
        return observation_errors(ds.Y[:, :3], ds.X, self.weather_index, ds.info["weathers"])


def _controller(plans: Sequence[ScenePlan]) -> BatchController:
    tags = tuple(p.controller for p in plans)
    ctrls = {}
    for tag in dict.fromkeys(tags):
        name, margin = tag.split(":")
        ctrls[tag] = make_controller(name, gap_margin=float(margin))
    return BatchController(names=tags, controllers=ctrls)


def _normals(gens: Sequence[np.random.Generator]) -> FloatArray:
    """One standard normal draw from each scene's own generator: ``(len(gens),)``."""
    return np.array([float(g.standard_normal()) for g in gens])


def _ou_step(
    z: FloatArray, std: float, a: FloatArray | float, gens: Sequence[np.random.Generator]
) -> FloatArray:
    """One Ornstein-Uhlenbeck step with decay factor ``a = exp(-step / correlation)``, each
    scene's noise from its own generator."""
    a_arr = np.asarray(a, dtype=np.float64)
    noise = _normals(gens)
    return np.asarray(a_arr * z + std * np.sqrt(1.0 - a_arr * a_arr) * noise)


def _next_bias(
    bias: FloatArray,
    x: FloatArray,
    dt: float,
    config: CollectConfig,
    gens: Sequence[np.random.Generator],
) -> FloatArray:
    """Advance the lateral bias by the distance driven; cut it back where the car is already
    more than ``guard`` off-centre on the side the bias pushes it to (bias b drives d_L to -b)."""
    a = np.exp(-np.maximum(x[:, V_E], 0.0) * dt / config.bias_length)
    new = _ou_step(bias, config.bias_std, a, gens)
    outward = -np.sign(new) * x[:, D_L] > config.guard
    new = np.where(outward, 0.5 * new, new)
    return np.asarray(np.clip(new, -config.bias_max, config.bias_max))


def coverage(X: FloatArray, names: Sequence[str] = STATE_NAMES) -> dict[str, float]:
    """Coverage of true states ``X (n, 7)``: ranges of d_L [m] and theta [rad], the share of
    close gaps (d_F < 15 m) and the share with no lead in view (d_F > sensor range)."""
    i_dl, i_th, i_df = (list(names).index(c) for c in ("d_L", "theta", "d_F"))
    d_f = X[:, i_df]
    return {
        "d_L_min": float(X[:, i_dl].min()),
        "d_L_max": float(X[:, i_dl].max()),
        "theta_min": float(X[:, i_th].min()),
        "theta_max": float(X[:, i_th].max()),
        "d_F_min": float(d_f.min()),
        "share_d_F_below_15": float(np.mean(d_f < CLOSE_GAP)),
        "share_no_lead": float(np.mean(d_f > SENSOR_RANGE)),
    }


def collect_run(
    n_pairs: int = 5000,
    weathers: Sequence[str] = CONTRACT_WEATHERS,
    tracks: Sequence[str] = COLLECT_TRACKS,
    seed: int = 0,
    progress: bool = True,
    config: CollectConfig = CollectConfig(),
    lane_filter: bool = False,
    confidence: bool = True,
) -> Collection:
    """Run the collection and return D with per-pair labels (see the module docstring).

    With ``confidence`` (the default) D's observation columns also hold what h computed about
    each frame (:data:`~percorr.perception.learned.CONFIDENCE_COLUMNS`), which the shipped
    default contract reads; without it, ``y`` alone, what the collection gave before they were
    logged by default (the same bytes).

    With ``lane_filter`` h's outputs pass through the lane filter
    (:class:`~percorr.experiment.perceived.FilteredObserver`, fed the controls actually
    applied), and D's observation columns are
    :data:`~percorr.runtime.lane_filter.FILTERED_Y_COLUMNS`.

    Raises:
        ConfigError: ``n_pairs <= 0``, an unknown weather or track, or a run that produced
            fewer valid steps than ``n_pairs``.
    """
    from percorr.perception import LearnedObserver, load_perception

    if isinstance(n_pairs, bool) or not isinstance(n_pairs, int | np.integer) or n_pairs <= 0:
        raise ConfigError(f"the number of pairs must be a positive integer, got {n_pairs!r}")
    weathers, tracks = tuple(weathers), tuple(tracks)
    ws, _ = resolve_names(weathers, tracks)
    rng = make_rng(np.random.SeedSequence([int(seed), 0xC011EC7]))
    plans = plan_scenes(weathers, tracks, int(n_pairs), rng, config)
    world = World([p.scenario for p in plans])
    ctrl = _controller(plans)
    learned = LearnedObserver(load_perception(camera=world.camera))
    h: LearnedObserver | FilteredObserver = FilteredObserver(learned) if lane_filter else learned
    b, dt = world.batch, world.dt
    n_steps = max(round(config.duration / dt), 1)

    world.reset(int(seed))
    h.reset(b)
    memory = ctrl.init_memory(b, world.set_speed)
    # each scene's excitation from a stream of its own (the run's seed and the scene's content)
    gens = [make_rng(np.random.SeedSequence([int(seed), 0xE8C17E, *k])) for k in world.keys]
    bias = np.clip(config.bias_std * _normals(gens), -config.bias_max, config.bias_max)
    steer = config.steer_std * _normals(gens)
    xs = np.zeros((n_steps, b, len(STATE_NAMES)))
    y_columns = (FILTERED_Y_COLUMNS if lane_filter else Y_COLUMNS) + (
        CONFIDENCE_COLUMNS if confidence else ()
    )
    ys = np.zeros((n_steps, b, len(y_columns)))
    valid = np.zeros((n_steps, b), dtype=bool)
    active = np.flatnonzero(world.outcome == RUNNING)  # an ended scene leaves the batch
    h.select(active)
    ctrl = ctrl.select(active)
    memory = select_memory(memory, active)
    decay = math.exp(-dt / config.steer_tau)
    with Progress(n_steps, f"collect {b} scenes", enabled=progress) as bar:
        for t in range(n_steps):
            if active.size == 0:
                break
            valid[t, active] = True
            x = world.x
            xs[t] = x
            view = world.view(active)
            y_t, _ = h.observe(view, False)  # h on this step's frame, as in the loop
            y_obs = h.features if isinstance(h, FilteredObserver) else y_t
            ys[t, active] = np.column_stack([y_obs, learned.confidence]) if confidence else y_obs
            seen = perfect_observer(x[active])
            seen[:, Y_D_L] += bias[active]
            u_a, memory = ctrl.act(seen, view.ego_speed, memory, dt)
            u_a[:, STEER] = np.clip(u_a[:, STEER] + steer[active], -1.0, 1.0)
            if isinstance(h, FilteredObserver):
                h.after_control(u_a, memory, dt)
            u = np.zeros((b, 3))
            u[active] = u_a
            world.step(u)
            mine = [gens[i] for i in active]
            bias[active] = _next_bias(bias[active], world.x[active], dt, config, mine)
            steer[active] = _ou_step(steer[active], config.steer_std, decay, mine)
            still = np.flatnonzero(~world.done[active])
            if still.size < active.size:
                h.select(still)
                ctrl = ctrl.select(still)
                memory = select_memory(memory, still)
                active = active[still]
            bar.update(t + 1, f"{active.size} running")

    # Valid steps, scene by scene in time order; then an even subsample.
    scene_idx, step_idx = np.nonzero(valid.T)
    total = scene_idx.size
    if total < n_pairs:
        raise ConfigError(
            f"the run gave only {total} valid steps for {n_pairs} pairs; "
            "ask for fewer pairs or a longer duration"
        )
    pick = np.round(np.linspace(0.0, total - 1.0, int(n_pairs))).astype(np.int64)
    si, ti = scene_idx[pick], step_idx[pick]
    X = xs[ti, si]
    Y = ys[ti, si]
    w_idx = np.array([plans[i].weather_index for i in si], dtype=np.int64)
    params = np.array([w.params() for w in ws], dtype=np.float64)
    E = np.column_stack([params[w_idx], [float(plans[i].track_id) for i in si]])

    outcomes = world.outcome
    unsafe = int(np.sum((outcomes == COLLISION) | (outcomes == LANE_DEPARTURE)))
    ids = track_ids(tracks)
    info: dict[str, Any] = {
        "generator": "percorr collect",
        "perception": ("h + lane filter" if lane_filter else "h")
        + (", with h's confidence columns" if confidence else ""),
        "percorr_version": percorr.__version__,
        "seed": int(seed),
        "n_pairs": int(n_pairs),
        "weathers": [w.name for w in ws],
        "weather_params": {w.name: dict(zip(WEATHER_FIELDS, w.params(), strict=True)) for w in ws},
        "tracks": list(tracks),
        "track_ids": {str(v): k for k, v in ids.items()},
        "scenes": b,
        "steps_per_scene": n_steps,
        "dt": dt,
        "valid_steps": int(total),
        "unsafe_episodes": unsafe,
        "scene_kinds": {k: sum(p.kind == k for p in plans) for k in SCENE_KINDS},
        "config": asdict(config),
        "coverage": coverage(X),
    }
    units = {
        **{c: "m" for c in y_columns[3:] if c not in CONFIDENCE_COLUMNS},
        **CONFIDENCE_UNITS,
        y_columns[0]: "rad",
        y_columns[1]: "m",
        "y_d_F": "m",
        "p_E": "m",
        "p_F": "m",
        "v_E": "m/s",
        "v_F": "m/s",
        "theta": "rad",
        "d_L": "m",
        "d_F": "m",
        "sun_azimuth_angle": "deg",
        "sun_altitude_angle": "deg",
        "fog_distance": "m",
        "track_id": "id (see info.track_ids)",
    }
    ds = PairDataset(Y, X, E, y_columns, STATE_NAMES, E_COLUMNS, units, info)
    return Collection(
        dataset=ds,
        episode=si.astype(np.int64),
        time=ti.astype(np.float64) * dt,
        weather_index=w_idx,
        stats={"unsafe_episodes": unsafe, "valid_steps": int(total), "scenes": b},
    )


def collect_pairs(
    n_pairs: int = 5000,
    weathers: Sequence[str] = CONTRACT_WEATHERS,
    tracks: Sequence[str] = COLLECT_TRACKS,
    seed: int = 0,
    progress: bool = True,
    config: CollectConfig = CollectConfig(),
    lane_filter: bool = False,
    confidence: bool = True,
) -> PairDataset:
    """D alone (see :func:`collect_run`): ``Y (n, 13)`` (``(n, 3)`` without ``confidence``),
    ``X (n, 7)``, ``E (n, 15)`` and ``info``."""
    return collect_run(
        n_pairs, weathers, tracks, seed, progress, config, lane_filter, confidence
    ).dataset


def draw_scene_files(
    folder: str | Path,
    n_weathers: int,
    n_tracks: int,
    seed: int = 0,
    *,
    reach: float = 1.0,
) -> tuple[list[str], list[str]]:
    """Draw weathers and tracks (:mod:`percorr.sim.draw`) from ``seed`` and write them as TOML
    files into ``folder`` (``weathers/DW000.toml``, ``tracks/DT000.toml``, ...); returns their
    paths, to pass as ``weathers=`` and ``tracks=`` of :func:`collect_run` beside presets."""
    from percorr.sim.draw import draw_tracks, draw_weathers, write_track_toml, write_weather_toml

    root = Path(folder)
    rng = make_rng(np.random.SeedSequence([int(seed), 0xD4A3]))
    ws = draw_weathers(n_weathers, rng, reach=reach)
    ts = draw_tracks(n_tracks, rng)
    if ws:
        (root / "weathers").mkdir(parents=True, exist_ok=True)
    if ts:
        (root / "tracks").mkdir(parents=True, exist_ok=True)
    w_paths = [str(write_weather_toml(w, root / "weathers" / f"{w.name}.toml")) for w in ws]
    t_paths = [str(write_track_toml(t, root / "tracks" / f"{t.name}.toml")) for t in ts]
    return w_paths, t_paths


def check_writable(path: str | Path) -> Path:
    """``path`` as a Path if a file can be written there; :class:`ConfigError` otherwise."""
    p = Path(path)
    if p.is_dir():
        raise ConfigError(f"--out {p} is a directory; give a file name such as D.parquet")
    parent = p.parent if str(p.parent) else Path(".")
    if not parent.is_dir():
        raise ConfigError(f"cannot write {p}: folder {parent} does not exist")
    if not os.access(parent, os.W_OK):
        raise ConfigError(f"cannot write {p}: folder {parent} is not writable")
    if p.exists() and not os.access(p, os.W_OK):
        raise ConfigError(f"cannot write {p}: the file is not writable")
    return p


def write_collection(collection: Collection, path: str | Path) -> Path:
    """Write D in the data set schema, with the columns ``episode``, ``time`` and
    ``weather_index`` beside it (ignored by fitting). Written to a temporary file first and
    then renamed, so a reader never sees half a file."""
    p = check_writable(path)
    extra = {
        "episode": collection.episode,
        "time": collection.time,
        "weather_index": collection.weather_index,
    }
    fd, tmp = tempfile.mkstemp(prefix=f".{p.name}.", suffix=".tmp", dir=p.parent)
    os.close(fd)
    try:
        collection.dataset.to_parquet(tmp, extra=extra)
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)  # mkstemp makes the file private; use the usual mode
        os.replace(tmp, p)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    return p


def observation_errors(
    Y: FloatArray, X: FloatArray, groups: IntArray, names: Sequence[str]
) -> dict[str, dict[str, float]]:
    """h's error against h*(x) per group (weather): ``Y (n, 3)`` h's observations, ``X (n, 7)``
    true states, ``groups (n,)`` indices into ``names``.

    Per name: ``n``; ``mae_theta`` [rad] and ``mae_d_L`` [m] over all pairs; ``mae_d_F`` [m]
    over the pairs where both h and h* see a lead (NaN if none); ``missed`` the share of pairs
    with a lead in view that h did not see; ``ghost`` the share of pairs without a lead in view
    where h reported one.
    """
    y_star = perfect_observer(X)
    out: dict[str, dict[str, float]] = {}
    for gi, name in enumerate(names):
        rows = groups == gi
        if not rows.any():
            continue
        y, ys = Y[rows], y_star[rows]
        err = np.abs(y - ys)
        h_sees, in_view = lead_seen(y), lead_seen(ys)
        both = h_sees & in_view
        out[name] = {
            "n": float(rows.sum()),
            "mae_theta": float(err[:, 0].mean()),
            "mae_d_L": float(err[:, 1].mean()),
            "mae_d_F": float(err[both, 2].mean()) if both.any() else float("nan"),
            "missed": float(np.mean(~h_sees[in_view])) if in_view.any() else float("nan"),
            "ghost": float(np.mean(h_sees[~in_view])) if (~in_view).any() else float("nan"),
        }
    return out


def error_table(errors: dict[str, dict[str, float]]) -> str:
    """The per-weather errors of :func:`observation_errors` as a plain-text table."""
    head = f"{'weather':10s} {'n':>5s} {'|dtheta|':>9s} {'|d_L|':>7s} {'|d_F|':>7s} "
    head += f"{'missed':>7s} {'ghost':>6s}"
    lines = [head]

    def pct(v: float, width: int) -> str:
        return f"{'-':>{width}s}" if math.isnan(v) else f"{v:{width}.1%}"

    for name, e in errors.items():
        d_f = f"{'-':>7s}" if math.isnan(e["mae_d_F"]) else f"{e['mae_d_F']:7.2f}"
        lines.append(
            f"{name:10s} {int(e['n']):5d} {e['mae_theta']:9.3f} {e['mae_d_L']:7.2f} "
            f"{d_f} {pct(e['missed'], 7)} {pct(e['ghost'], 6)}"
        )
    return "\n".join(lines)
