"""Preimage perception contracts on arrays: data set D, estimators of ``M^-1``, conformal
calibration, the risk function ``J``, the corrector ``C_J`` and the runtime module.

Independent of the simulator: a contract can be fitted on pairs logged anywhere.
"""

from percorr.contracts.conformal import (
    ConformanceReport,
    box_score,
    clopper_pearson,
    conformal_quantile,
    conformance,
)
from percorr.contracts.corrector import Contract, Correction, RuntimeCorrector, correct
from percorr.contracts.dataset import PairDataset, load_dataset
from percorr.contracts.estimators import (
    ESTIMATORS,
    BNNConfig,
    BNNEstimator,
    CQRConfig,
    CQREstimator,
    DeepEnsembleConfig,
    DeepEnsembleEstimator,
    MCDropoutConfig,
    MCDropoutEstimator,
    PPCEstimator,
    make_estimator,
)
from percorr.contracts.exact import BoundedErrorContract
from percorr.contracts.fitting import (
    D_SPLIT,
    ContractSplit,
    FittedContract,
    SplitParts,
    contract_card,
    fit_on_split,
    split_dataset,
)
from percorr.contracts.grid_invariant import GridInvariantSet, load_invariant_set
from percorr.contracts.invariant import BoxInvariantSet, InvariantSet
from percorr.contracts.io import (
    SHIPPED_CONTRACTS,
    load_contract,
    load_contract_card,
    load_default_contract,
    save_contract,
    shipped_contract_path,
)
from percorr.contracts.report import ConformanceRow, conformance_rows
from percorr.contracts.risk import PAPER_RISK_WEIGHTS, VEHICLE_LENGTH, RiskFunction
from percorr.contracts.sets import SampleSet
from percorr.contracts.synthetic import make_synthetic_dataset
from percorr.contracts.transform import DISTANCE_CAP, ContractTransform

__all__ = [
    "DISTANCE_CAP",
    "D_SPLIT",
    "ESTIMATORS",
    "PAPER_RISK_WEIGHTS",
    "SHIPPED_CONTRACTS",
    "VEHICLE_LENGTH",
    "BNNConfig",
    "BNNEstimator",
    "BoundedErrorContract",
    "BoxInvariantSet",
    "CQRConfig",
    "CQREstimator",
    "ConformanceReport",
    "ConformanceRow",
    "Contract",
    "ContractSplit",
    "ContractTransform",
    "Correction",
    "DeepEnsembleConfig",
    "DeepEnsembleEstimator",
    "FittedContract",
    "GridInvariantSet",
    "InvariantSet",
    "MCDropoutConfig",
    "MCDropoutEstimator",
    "PPCEstimator",
    "PairDataset",
    "RiskFunction",
    "RuntimeCorrector",
    "SampleSet",
    "SplitParts",
    "box_score",
    "clopper_pearson",
    "conformal_quantile",
    "conformance",
    "conformance_rows",
    "contract_card",
    "correct",
    "fit_on_split",
    "load_contract",
    "load_contract_card",
    "load_dataset",
    "load_default_contract",
    "load_invariant_set",
    "make_estimator",
    "make_synthetic_dataset",
    "save_contract",
    "shipped_contract_path",
    "split_dataset",
]
