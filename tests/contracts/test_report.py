import csv

import numpy as np
import pytest

from percorr.contracts import (
    ConformanceRow,
    ContractTransform,
    PairDataset,
    SampleSet,
    clopper_pearson,
    conformance_rows,
)
from percorr.errors import ConfigError
from percorr.experiment.conformance_report import conformance_report, markdown_table

Y_NAMES = ("y_theta", "y_d_L", "y_d_F")
X_NAMES = ("theta", "d_L", "d_F")


class BoxStub:
    """A contract whose box is ``y +- half`` per column; d_F opens at 100 m like a real one."""

    x_names = X_NAMES
    y_names = Y_NAMES
    confidence_level = 0.9
    transform = ContractTransform(target_caps=(("d_F", 100.0),))

    def __init__(self, half):
        self.half = np.asarray(half, dtype=float)

    def predict_set(self, Y, *, calibrated=True):
        Y = np.asarray(Y, dtype=float)
        lo, hi = Y - self.half, Y + self.half
        hi = self.transform.open_upper(hi, X_NAMES)
        s = np.stack([lo, hi], axis=1)
        return SampleSet(s, lo, hi, X_NAMES, np.ones(3), 0.0, calibrated)


def _ds(y, x):
    return PairDataset(
        np.asarray(y, float), np.asarray(x, float), np.zeros((len(y), 0)), Y_NAMES, X_NAMES
    )


def test_rows_count_joint_and_per_column_coverage_with_intervals():
    y = [[0.0, 0.0, 20.0], [0.0, 0.0, 20.0], [0.0, 0.0, 99.0], [0.0, 0.0, 20.0]]
    x = [
        [0.05, 0.1, 21.0],  # inside
        [0.2, 0.1, 21.0],  # theta outside
        [0.0, 0.0, 300.0],  # far lead, inside through the opened d_F face
        [0.2, 0.6, 30.0],  # theta, d_L and d_F outside
    ]
    rows = conformance_rows(BoxStub([0.1, 0.5, 2.0]), {"tiny": _ds(y, x)})
    by = {r.dimension: r for r in rows}
    assert [r.dimension for r in rows] == ["all", "theta", "d_L", "d_F"]
    assert (by["all"].n, by["all"].k) == (4, 2)
    assert (by["theta"].k, by["d_L"].k, by["d_F"].k) == (2, 3, 3)
    for r in rows:
        assert (r.ci_low, r.ci_high) == pytest.approx(clopper_pearson(r.k, r.n, 0.95))
        assert r.ci_level == 0.95 and r.calibrated and r.confidence_level == 0.9
    assert by["theta"].mean_width == pytest.approx(0.2) and by["d_L"].mean_width == 1.0
    # d_F: 3 sets [18, 22], one opened [97, 1000]
    assert by["d_F"].open_share == 0.25
    assert by["d_F"].mean_width_bounded == pytest.approx(4.0)
    assert by["d_F"].mean_width == pytest.approx((3 * 4.0 + 903.0) / 4)
    assert by["all"].mean_width is None and by["all"].mean_size_std is not None


def test_report_over_several_sets_and_its_files(tmp_path):
    rng = np.random.default_rng(0)
    y = np.column_stack([rng.normal(0, 0.1, 50), rng.normal(0, 1, 50), rng.uniform(10, 60, 50)])
    sets = {"D (held-out test)": _ds(y, y + 0.05), "W1": _ds(y, y + 0.3)}
    rows = conformance_report(BoxStub([0.1, 0.5, 2.0]), sets, tmp_path / "rep", title="T")
    assert len(rows) == 2 * 4
    assert [r.coverage for r in rows if r.dimension == "all"] == [1.0, 0.0]
    with (tmp_path / "rep.csv").open(encoding="utf-8") as fh:
        lines = list(csv.DictReader(fh))
    assert len(lines) == 8 and lines[0]["dataset"] == "D (held-out test)"
    # the cluster-bootstrap fields only when asked for (a report without them reads as before)
    cluster = {"groups", "cluster_low", "cluster_high"}
    assert set(lines[0]) == set(ConformanceRow.__dataclass_fields__) - cluster
    md = (tmp_path / "rep.md").read_text()
    assert md.startswith("## T") and md.count("\n| W1 | 50 | 0.000 [0.000, 0.071] |") == 1
    assert "theta coverage" in markdown_table(rows)


def test_report_refuses_mismatched_data():
    stub = BoxStub([0.1, 0.5, 2.0])
    other = PairDataset(
        np.zeros((2, 3)), np.zeros((2, 3)), np.zeros((2, 0)), ("a", "b", "c"), X_NAMES
    )
    with pytest.raises(ConfigError, match="y columns"):
        conformance_rows(stub, {"x": other})
    with pytest.raises(ConfigError, match="at least one"):
        conformance_rows(stub, {})
