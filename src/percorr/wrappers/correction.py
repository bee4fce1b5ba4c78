"""``CorrectionWrapper``: percorr's runtime between an environment's perception output and the
agent.

The wrapped environment observes a dictionary with the perception output under ``y_key``
and the odometry speed under ``speed_key``; the contract reads ``y_key``'s entry followed by
those of ``extra_keys`` (for the shipped default: ``extra_keys=("confidence",)``, h's confidence
columns from :class:`~percorr.wrappers.perception.PerceptionWrapper` with ``confidence=True``;
a contract over ``y`` alone needs none). Every
observation passes through a :class:`~percorr.runtime.pipeline.CorrectionPipeline`: the agent
sees ``h*(x_hat)`` in place of ``y`` (the contract's set, the corrector's choice and the
monitor's flags go to ``info["correction"]``), and every action is fed back to the pipeline as
the applied controls (the monitor moves its sets through them).

``context(observation, info)`` says what the car knows of the state columns the contract does
not predict, ``(S,)``, from the observation and the agent's own memory, never from the true
state (an environment's ``info`` may carry the true state for evaluation: a context function
must not read it). For percorr's ACC state, :class:`AccKnownState` builds it.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import gymnasium as gym
import numpy as np

from percorr.errors import ConfigError
from percorr.runtime.pipeline import AccContext, CorrectionPipeline
from percorr.types import DT, FloatArray

__all__ = ["AccKnownState", "CorrectionWrapper"]

Context = Callable[[dict[str, Any], dict[str, Any]], FloatArray]


class CorrectionWrapper(gym.Wrapper[dict[str, Any], Any, dict[str, Any], Any]):
    """Correct the perception output ``observation[y_key]`` of one scene every step.

    Args:
        env: an environment with dictionary observations holding ``y_key``.
        pipeline: the runtime (contract, optional monitor, corrector).
        context: ``(observation, info) -> (S,)`` what the car knows (module docstring), or
            ``None`` when the contract predicts the whole state.
        y_key: the perception output's key; ``speed_key``: the odometry speed's key (needed
            with a monitor; ``None`` without one).
        extra_keys: entries appended to ``y_key``'s, in order, to make what the contract
            reads; the agent sees only the corrected ``y_key``.
        controls: ``action -> (3,)`` the applied controls the monitor replays (default: the
            action itself, CARLA's throttle, brake, steer).
    """

    def __init__(
        self,
        env: gym.Env[dict[str, Any], Any],
        pipeline: CorrectionPipeline,
        context: Context | None = None,
        *,
        y_key: str = "y",
        speed_key: str | None = "speed",
        controls: Callable[[Any], FloatArray] | None = None,
        extra_keys: Sequence[str] = (),
    ) -> None:
        super().__init__(env)
        space = env.observation_space
        if not isinstance(space, gym.spaces.Dict) or y_key not in space.spaces:
            raise ConfigError(f"the environment must observe a dictionary with a {y_key!r} entry")
        missing = [k for k in extra_keys if k not in space.spaces]
        if missing:
            raise ConfigError(f"the environment observes no {missing} (extra_keys)")
        width = sum(int(np.prod(space[k].shape or (1,))) for k in (y_key, *extra_keys))
        names = tuple(getattr(pipeline.contract, "y_names", ()))
        if names and width != len(names):
            raise ConfigError(
                f"the contract reads {len(names)} columns {list(names)}, the observation gives "
                f"{width} ({y_key!r}" + "".join(f" + {k!r}" for k in extra_keys) + "); "
                "the shipped default reads h's confidence too: PerceptionWrapper(..., "
                "confidence=True) and extra_keys=('confidence',)"
            )
        if pipeline.monitor is not None and (speed_key is None or speed_key not in space.spaces):
            raise ConfigError("a pipeline with a monitor needs the odometry speed (speed_key)")
        self.pipeline = pipeline
        self.context = context
        self.y_key = y_key
        self.extra_keys = tuple(extra_keys)
        self.speed_key = speed_key
        self.controls = controls

    def _speed(self, observation: dict[str, Any]) -> FloatArray | None:
        if self.speed_key is None or self.speed_key not in observation:
            return None
        return np.asarray(observation[self.speed_key], dtype=np.float64).reshape(1)

    def _correct(
        self, observation: dict[str, Any], info: dict[str, Any]
    ) -> tuple[dict[str, Any], dict[str, Any]]:
        y = np.concatenate(
            [
                np.asarray(observation[k], dtype=np.float64).ravel()
                for k in (self.y_key, *self.extra_keys)
            ]
        ).reshape(1, -1)
        width = int(np.asarray(observation[self.y_key]).size)
        ctx = None
        if self.context is not None:
            ctx = np.asarray(self.context(observation, info), dtype=np.float64).reshape(1, -1)
        step = self.pipeline.step(y, ctx, self._speed(observation))
        out = dict(observation)
        space = self.observation_space
        assert isinstance(space, gym.spaces.Dict)
        dtype = space[self.y_key].dtype
        out[self.y_key] = np.asarray(step.y_hat[0, :width], dtype=dtype)
        used = step.correction.set
        assert used is not None
        record: dict[str, Any] = {
            "y": y[0, :width],
            "x_hat": step.correction.x_hat[0],
            "set_lower": used.lower[0],
            "set_upper": used.upper[0],
            "fallback": bool(step.correction.fallback[0]),
        }
        if step.fired is not None and step.fallback_mode is not None:
            record["monitor_fired"] = bool(step.fired[0])
            record["fallback_mode"] = bool(step.fallback_mode[0])
        return out, {**info, "correction": record}

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, Any], dict[str, Any]]:
        observation, info = self.env.reset(seed=seed, options=options)
        self.pipeline.reset(1)
        if isinstance(self.context, AccKnownState):
            self.context.reset()
        return self._correct(observation, info)

    def step(self, action: Any) -> tuple[dict[str, Any], Any, bool, bool, dict[str, Any]]:
        u = action if self.controls is None else self.controls(action)
        self.pipeline.feedback(np.asarray(u, dtype=np.float64).reshape(1, -1))
        if isinstance(self.context, AccKnownState):
            self.context.advance()
        observation, reward, terminated, truncated, info = self.env.step(action)
        out, info = self._correct(observation, info)
        return out, reward, terminated, truncated, info


class AccKnownState:
    """What percorr's ACC car knows, as a :class:`CorrectionWrapper` context: odometry from the
    ``speed`` entry, ``d_F`` from ``y``, and the lead speed from ``lead_speed()`` (the agent's
    own estimate, e.g. its controller memory's; the ego speed when ``None``).

    Args:
        lead_speed: ``() -> (1,)`` [m/s] the agent's lead-speed estimate after its last step,
            or ``None``.
        dt: [s] the environment's time step.
    """

    def __init__(self, lead_speed: Callable[[], FloatArray] | None = None, dt: float = DT) -> None:
        self.lead_speed = lead_speed
        self.dt = float(dt)
        self.known = AccContext()
        self._v_e = np.zeros(1)

    def reset(self) -> None:
        self.known.reset(1)

    def __call__(self, observation: dict[str, Any], info: dict[str, Any]) -> FloatArray:
        del info  # the true state may be there; the car does not know it
        y = np.asarray(observation["y"], dtype=np.float64).reshape(1, 3)
        self._v_e = np.asarray(observation["speed"], dtype=np.float64).reshape(1)
        return self.known.context(y, self._v_e)[0]

    def advance(self) -> None:
        """After the agent acted: its lead-speed estimate and one step of odometry."""
        lead = self._v_e if self.lead_speed is None else self.lead_speed()
        self.known.advance(self._v_e, np.asarray(lead, dtype=np.float64).reshape(1), self.dt)
