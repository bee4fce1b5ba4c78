"""Samplers of the unit cube ``[0, 1]^d`` behind one ask/tell interface.

:class:`Sampler` is the interface (``ask(n)`` gives ``(n, d)`` points, ``tell(rho)`` takes their
robustness ``(n,)`` [m]); :class:`UniformSampler` is the uniform baseline and
:class:`VerifaiSampler` adapts VerifAI's cross-entropy, simulated-annealing, bandit and
Bayesian-optimisation samplers, each on generators of its own. :func:`make_sampler` builds one
by name.
"""

from __future__ import annotations

import contextlib
import random
import warnings
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from typing import Any, Final, Protocol

import numpy as np

from percorr.errors import ConfigError
from percorr.rng import make_rng
from percorr.types import FloatArray

SAMPLERS: Final = ("random", "ce", "sa", "mab", "bo")
VERIFAI_SAMPLERS: Final = ("ce", "sa", "mab", "bo")

# Sampler settings used when the space file gives none (rho is in metres).
DEFAULT_SAMPLER_PARAMS: Final[dict[str, dict[str, float]]] = {
    # cross-entropy: 5 buckets per coordinate; a run closer than 0.9 m to the unsafe set moves
    # the bucket distribution towards it (smoothing alpha)
    "ce": {"alpha": 0.9, "thres": 0.9, "buckets": 5},
    # bandit: per coordinate, the bucket with the highest UCB score of "rho < thres"
    "mab": {"alpha": 0.9, "thres": 0.9, "buckets": 5},
    # annealing: initial temperature [m], proposal width decay per step, steps per epoch
    "sa": {"T": 0.5, "decay_rate": 0.9, "iterations": 20},
    # Bayesian optimisation: random points before the Gaussian process takes over
    "bo": {"init_num": 10},
}


class Sampler(Protocol):
    """Proposes points of the unit cube and learns from their robustness."""

    name: str

    def ask(self, n: int) -> FloatArray:
        """``(n, d)`` points in ``[0, 1]``."""
        ...

    def tell(self, rho: FloatArray) -> None:
        """Robustness ``(n,)`` [m] of the points of the last :meth:`ask`, in order."""
        ...


@dataclass
class UniformSampler:
    """Uniform random points of the cube (the baseline)."""

    dimension: int
    rng: np.random.Generator
    name: str = "random"

    def ask(self, n: int) -> FloatArray:
        return self.rng.random((n, self.dimension))

    def tell(self, rho: FloatArray) -> None:
        del rho


def _import_verifai() -> Any:
    try:
        with warnings.catch_warnings():  # Scenic, imported by VerifAI, warns about sys.excepthook
            warnings.simplefilter("ignore", UserWarning)
            from dotmap import DotMap
            from verifai.features import Box, Feature, FeatureSpace
            from verifai.samplers import FeatureSampler
    except ImportError as exc:
        raise ConfigError(
            f"VerifAI's samplers need the falsify extra: pip install -c constraints.txt -e "
            f'".[falsify]" ({exc})'
        ) from None
    return DotMap, Box, Feature, FeatureSpace, FeatureSampler


class VerifaiSampler:
    """One of VerifAI's samplers over the unit cube, behind :class:`Sampler`.

    VerifAI draws from numpy's and Python's global generators; each sampler here keeps states of
    its own, seeded from ``seed``, and swaps them in only while it works, so samplers do not
    disturb each other or the rest of the program, and the same seed gives the same points.

    Batches: ``ask(n)`` draws ``n`` samples before any feedback, ``tell`` feeds them back in
    order. Two workarounds of VerifAI 2.2.0 behaviour, both in this adapter only:

    * ``sa``: the simulated-annealing sampler clears its "first sample" flag only on feedback
      ``None``, which its own assertion then rejects, so through the sampling API it would draw
      every point uniformly. The adapter clears the flag after the first point, so that later
      points are proposals around the current one (width shrinking by ``decay_rate`` per step)
      accepted by the Metropolis rule at temperature ``T``.
    * ``bo``: a batch from one Gaussian-process fit would be ``n`` near-copies of one point.
      Within a batch the adapter feeds each suggestion back with a "constant liar" value (the
      mean robustness seen so far) before asking for the next, and replaces the lies by the
      true values at ``tell``.
    """

    def __init__(self, kind: str, dimension: int, seed: int, params: Mapping[str, float]) -> None:
        if kind not in VERIFAI_SAMPLERS:
            raise ConfigError(f"unknown VerifAI sampler {kind!r}; known: {VERIFAI_SAMPLERS}")
        dotmap, box, feature, feature_space, feature_sampler = _import_verifai()
        self.name = kind
        self.kind = kind
        self.dimension = dimension
        self._np_state = np.random.RandomState(seed % 2**32).get_state()
        self._py_state = random.Random(seed).getstate()
        space = feature_space({"u": feature(box(*[(0.0, 1.0)] * dimension))})
        p = dict(params)
        with self._own_random():
            if kind == "ce":
                self._s = feature_sampler.crossEntropySamplerFor(space, self._bucket_params(p))
            elif kind == "mab":
                self._s = feature_sampler.multiArmedBanditSamplerFor(space, self._bucket_params(p))
            elif kind == "sa":
                sa = dotmap(
                    T=float(p["T"]),
                    decay_rate=float(p["decay_rate"]),
                    iterations=int(p["iterations"]),
                    num_epoch=10**9,  # never run out (its end raises a NameError in 2.2.0)
                )
                self._s = feature_sampler.simulatedAnnealingSamplerFor(space, sa)
            else:
                try:
                    import GPyOpt  # noqa: F401  (VerifAI's BayesOptSampler imports it lazily)
                except Exception as exc:  # ImportError, or pkg_resources missing in GPyOpt
                    raise ConfigError(
                        "the bo sampler needs GPyOpt and GPy: pip install -c constraints.txt "
                        f'-e ".[falsify-bo]" ({type(exc).__name__}: {exc})'
                    ) from None
                bo = dotmap(init_num=int(p["init_num"]))
                self._s = feature_sampler.bayesianOptimizationSamplerFor(space, BO_params=bo)
        self._pending: list[tuple[Any, Any]] = []
        self._dotmap = dotmap
        self._rho_seen: list[float] = []
        self._lies = 0

    def _bucket_params(self, p: Mapping[str, float]) -> Any:
        dm = _import_verifai()[0]
        return dm(
            alpha=float(p["alpha"]),
            thres=float(p["thres"]),
            cont=dm(buckets=int(p["buckets"]), dist=None),
            disc=dm(dist=None),
        )

    @contextlib.contextmanager
    def _own_random(self) -> Iterator[None]:
        # VerifAI draws from the legacy global generators: swap this sampler's states in.
        saved_np, saved_py = np.random.get_state(), random.getstate()  # noqa: NPY002
        np.random.set_state(self._np_state)  # noqa: NPY002
        random.setstate(self._py_state)
        try:
            yield
        finally:
            self._np_state, self._py_state = np.random.get_state(), random.getstate()  # noqa: NPY002
            np.random.set_state(saved_np)  # noqa: NPY002
            random.setstate(saved_py)

    def _inner(self) -> Any:
        """The box sampler inside VerifAI's wrappers (simulated annealing, BO)."""
        return self._s.domainSampler.samplers[0]

    def ask(self, n: int) -> FloatArray:
        if self._pending:
            raise RuntimeError("tell() the robustness of the last batch before asking again")
        out = np.empty((n, self.dimension))
        with self._own_random():
            inner: Any = self._inner() if self.kind in ("sa", "bo") else None
            lie_ok = self.kind == "bo" and len(inner.X) >= inner.init_num
            for j in range(n):
                sample, info = self._s.getSample()
                if self.kind == "sa" and inner.is_first_sample:
                    inner.is_first_sample = False  # see the class docstring
                self._pending.append((sample, info))
                out[j] = np.clip(np.asarray(sample.u, dtype=np.float64), 0.0, 1.0)
                if lie_ok and j < n - 1:
                    lie = float(np.mean(self._rho_seen)) if self._rho_seen else 0.0
                    self._s.update(sample, info, lie)
                    self._lies += 1
        return out

    def tell(self, rho: FloatArray) -> None:
        rho = np.asarray(rho, dtype=np.float64)
        if rho.shape != (len(self._pending),):
            raise ValueError(f"expected {len(self._pending)} robustness values, got {rho.shape}")
        with self._own_random():
            if self._lies:
                inner = self._inner()
                keep = len(inner.X) - self._lies
                inner.X, inner.Y = inner.X[:keep], inner.Y[:keep]
                self._lies = 0
            for (sample, info), r in zip(self._pending, rho, strict=True):
                self._s.update(sample, info, float(r))
        self._rho_seen.extend(float(r) for r in rho)
        self._pending = []


def make_sampler(
    kind: str, dimension: int, seed: int, params: Mapping[str, Mapping[str, float]] | None = None
) -> Sampler:
    """A sampler by name (:data:`SAMPLERS`), seeded."""
    if kind == "random":
        return UniformSampler(dimension, make_rng(seed))
    if kind in VERIFAI_SAMPLERS:
        p = (params or DEFAULT_SAMPLER_PARAMS).get(kind, DEFAULT_SAMPLER_PARAMS[kind])
        return VerifaiSampler(kind, dimension, seed, p)
    raise ConfigError(f"unknown sampler {kind!r}; known: {', '.join(SAMPLERS)}")
