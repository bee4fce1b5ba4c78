"""Gymnasium wrappers that put percorr's runtime between an environment's perception output and
the agent: :class:`CorrectionWrapper` for any environment with a perception output in its
observation, :class:`PerceptionWrapper` to give ``percorr/ACC-v0`` one (h on its camera)."""

from percorr.wrappers.correction import AccKnownState, CorrectionWrapper
from percorr.wrappers.perception import PerceptionWrapper, observation_space_y

__all__ = ["AccKnownState", "CorrectionWrapper", "PerceptionWrapper", "observation_space_y"]
