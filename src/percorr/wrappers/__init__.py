"""Gymnasium wrappers that put percorr's runtime between an environment's perception output and
the agent."""
