"""Preimage perception contracts fitted on arrays: the data set D, estimators of ``M^-1``,
split-conformal calibration, conformance metrics and the contract file format.

Independent of the simulator: a contract can be fitted on pairs logged anywhere. What runs
between perception and controller (the risk ``J``, ``C_J``, the invariant set, the monitor) is
:mod:`percorr.runtime`.

Names are loaded on first use, so that ``import percorr.contracts.sets`` (what the runtime
needs) loads neither torch nor pyarrow. The runtime names this package used to hold
(``RuntimeCorrector``, ``RiskFunction``, ``load_invariant_set``, ...) still resolve here, with a
:class:`DeprecationWarning` that names their new home.
"""

from __future__ import annotations

import importlib
import warnings
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:  # the names below, for type checkers and IDEs
    from percorr.contracts.conformal import (
        ConformanceReport,
        box_score,
        clopper_pearson,
        cluster_bootstrap,
        conformal_quantile,
        conformance,
        per_column_inflation,
    )
    from percorr.contracts.dataset import PairDataset, load_dataset
    from percorr.contracts.domain import InputDomain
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
    from percorr.contracts.groupwise import GroupCalibration, calibrate_groups
    from percorr.contracts.io import (
        load_contract,
        load_contract_card,
        load_default_contract,
        save_contract,
        shipped_contract_path,
    )
    from percorr.contracts.onpolicy import (
        CoverageRecord,
        RoundRecord,
        closed_loop_coverage,
        on_policy_rounds,
    )
    from percorr.contracts.report import ConformanceRow, conformance_rows
    from percorr.contracts.sets import Contract, SampleSet
    from percorr.contracts.shipped import SHIPPED_CONTRACTS, shipped_name
    from percorr.contracts.transform import DISTANCE_CAP, ContractTransform

_HOME: dict[str, str] = {
    **dict.fromkeys(
        (
            "ConformanceReport",
            "box_score",
            "clopper_pearson",
            "cluster_bootstrap",
            "conformal_quantile",
            "conformance",
            "per_column_inflation",
        ),
        "conformal",
    ),
    **dict.fromkeys(
        ("CoverageRecord", "RoundRecord", "closed_loop_coverage", "on_policy_rounds"), "onpolicy"
    ),
    **dict.fromkeys(("PairDataset", "load_dataset"), "dataset"),
    "InputDomain": "domain",
    **dict.fromkeys(("GroupCalibration", "calibrate_groups"), "groupwise"),
    **dict.fromkeys(
        (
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
        ),
        "estimators",
    ),
    "BoundedErrorContract": "exact",
    **dict.fromkeys(
        (
            "D_SPLIT",
            "ContractSplit",
            "FittedContract",
            "SplitParts",
            "contract_card",
            "fit_on_split",
            "split_dataset",
        ),
        "fitting",
    ),
    **dict.fromkeys(
        (
            "load_contract",
            "load_contract_card",
            "load_default_contract",
            "save_contract",
            "shipped_contract_path",
        ),
        "io",
    ),
    **dict.fromkeys(("SHIPPED_CONTRACTS", "shipped_name"), "shipped"),
    **dict.fromkeys(("ConformanceRow", "conformance_rows"), "report"),
    **dict.fromkeys(("Contract", "SampleSet"), "sets"),
    **dict.fromkeys(("DISTANCE_CAP", "ContractTransform"), "transform"),
}

# Names that moved out of this package: old name -> new module.
_MOVED: dict[str, str] = {
    **dict.fromkeys(("Correction", "RuntimeCorrector", "correct"), "percorr.runtime.corrector"),
    **dict.fromkeys(("PAPER_RISK_WEIGHTS", "RiskFunction"), "percorr.runtime.risk"),
    **dict.fromkeys(
        ("BoxInvariantSet", "GridInvariantSet", "InvariantSet", "load_invariant_set"),
        "percorr.runtime.invariant",
    ),
    "VEHICLE_LENGTH": "percorr.types",
    "make_synthetic_dataset": "percorr.studies.synthetic",
}

__all__ = [
    "DISTANCE_CAP",
    "D_SPLIT",
    "ESTIMATORS",
    "SHIPPED_CONTRACTS",
    "BNNConfig",
    "BNNEstimator",
    "BoundedErrorContract",
    "CQRConfig",
    "CQREstimator",
    "ConformanceReport",
    "ConformanceRow",
    "Contract",
    "ContractSplit",
    "ContractTransform",
    "CoverageRecord",
    "DeepEnsembleConfig",
    "DeepEnsembleEstimator",
    "FittedContract",
    "GroupCalibration",
    "InputDomain",
    "MCDropoutConfig",
    "MCDropoutEstimator",
    "PPCEstimator",
    "PairDataset",
    "RoundRecord",
    "SampleSet",
    "SplitParts",
    "box_score",
    "calibrate_groups",
    "clopper_pearson",
    "closed_loop_coverage",
    "cluster_bootstrap",
    "conformal_quantile",
    "conformance",
    "conformance_rows",
    "contract_card",
    "fit_on_split",
    "load_contract",
    "load_contract_card",
    "load_dataset",
    "load_default_contract",
    "make_estimator",
    "on_policy_rounds",
    "per_column_inflation",
    "save_contract",
    "shipped_contract_path",
    "shipped_name",
    "split_dataset",
]


def __getattr__(name: str) -> Any:
    if name in _HOME:
        value = getattr(importlib.import_module(f"percorr.contracts.{_HOME[name]}"), name)
    elif name in _MOVED:
        warnings.warn(
            f"percorr.contracts.{name} moved to {_MOVED[name]}.{name}; import it from there",
            DeprecationWarning,
            stacklevel=2,
        )
        value = getattr(importlib.import_module(_MOVED[name]), name)
    else:
        raise AttributeError(f"module 'percorr.contracts' has no attribute {name!r}")
    return value


def __dir__() -> list[str]:
    return sorted(set(__all__) | set(_MOVED))
