"""Preimage perception contract estimators with one lifecycle: fit -> conformalize -> predict_set.

Every estimator maps an observation ``y`` to a :class:`~percorr.contracts.SampleSet`: N sampled
states and the box hull around them. The lifecycle (after MAPIE)::

    est = BNNEstimator.preset("paper")
    est.fit(Y_train, X_train, E_train, rng=make_rng(0))      # returns est
    est.conformalize(Y_cal, X_cal, confidence_level=0.9)     # returns est
    pset = est.predict_set(Y_test)                            # SampleSet, calibrated box
    raw = est.predict_set(Y_test, calibrated=False)           # the uncalibrated hull

Calls out of order raise :class:`~percorr.errors.NotFittedError`. Every estimator carries a
:class:`~percorr.contracts.transform.ContractTransform` (capped "no lead" distance plus a seen
flag on the input, capped true gap on the target; chosen by column name unless given), applied
inside ``fit``, ``conformalize`` and ``predict_set``: callers pass raw y and raw x. All
arithmetic is done in normalised units (training mean and standard deviation per feature and per
target column); ``fit`` is the only step that draws random numbers (weights, shuffles and the
frozen noise banks used for prediction), so ``conformalize`` and ``predict_set`` are
deterministic functions of their inputs. ``fit(..., validation=(Y_val, X_val, E_val))`` records
a validation loss on the state columns every 10 epochs (``val_loss``) and, for presets with
``keep_best``, keeps the weights of the epoch with the lowest one.

Estimators:

* :class:`BNNEstimator` - mean-field Gaussian Bayesian MLP, prior ``N(0, prior_sigma^2)``, outputs
  x and e; samples by local reparameterisation with a frozen noise bank (one batched pass for N
  samples). Preset ``paper`` is the paper's recipe as torchbnn runs it (loss = MSE +
  ``kl_weight`` * per-parameter mean KL, posterior std initialised at the prior's 0.3); preset
  ``default`` is a variational-inference recipe that trains (posterior std initialised small,
  Gaussian likelihood, KL scaled by 1/n as in the ELBO, predicted noise added to the samples,
  state outputs only).
* :class:`MCDropoutEstimator` - MLP with dropout kept on at prediction (frozen masks).
* :class:`DeepEnsembleEstimator` - M MLPs with Gaussian (mean, variance) heads; samples drawn
  from the equal-weight mixture with a frozen standard-normal bank.
* :class:`CQREstimator` - quantile regression of per-column lower and upper quantiles (pinball
  loss); the set's box is the quantile box, samples are a frozen uniform grid inside it.

Modules: :mod:`~percorr.contracts.estimators.base` (the lifecycle shared by all, in
:class:`PPCEstimator`), one module per method (:mod:`~percorr.contracts.estimators.bnn`,
:mod:`~percorr.contracts.estimators.mc_dropout`, :mod:`~percorr.contracts.estimators.ensemble`,
:mod:`~percorr.contracts.estimators.cqr`, each with its config) and
:mod:`~percorr.contracts.estimators.registry` (:data:`ESTIMATORS`, :func:`make_estimator`).
"""

from percorr.contracts.estimators.base import VALIDATION_EVERY as VALIDATION_EVERY
from percorr.contracts.estimators.base import PPCEstimator
from percorr.contracts.estimators.bnn import BNN_KL_SCALINGS as BNN_KL_SCALINGS
from percorr.contracts.estimators.bnn import BNN_LIKELIHOODS as BNN_LIKELIHOODS
from percorr.contracts.estimators.bnn import BNNConfig, BNNEstimator
from percorr.contracts.estimators.cqr import CQRConfig, CQREstimator
from percorr.contracts.estimators.ensemble import DeepEnsembleConfig, DeepEnsembleEstimator
from percorr.contracts.estimators.mc_dropout import MCDropoutConfig, MCDropoutEstimator
from percorr.contracts.estimators.registry import ESTIMATORS, make_estimator

__all__ = [
    "ESTIMATORS",
    "BNNConfig",
    "BNNEstimator",
    "CQRConfig",
    "CQREstimator",
    "DeepEnsembleConfig",
    "DeepEnsembleEstimator",
    "MCDropoutConfig",
    "MCDropoutEstimator",
    "PPCEstimator",
    "make_estimator",
]
