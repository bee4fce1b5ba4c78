"""Gymnasium environments of percorr's world. Importing this package registers
``percorr/ACC-v0`` (:class:`~percorr.envs.acc.AccEnv`)."""

from percorr.envs.acc import ENV_ID, AccEnv

__all__ = ["ENV_ID", "AccEnv"]
