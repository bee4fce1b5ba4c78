"""The project's invariant set R is usable from contracts without the simulator."""

from __future__ import annotations

import subprocess
import sys

import numpy as np

from percorr.runtime.invariant import InvariantSet, load_invariant_set


def test_shipped_set_loads_without_importing_the_simulator() -> None:
    code = (
        "import sys; from percorr.contracts import load_invariant_set; load_invariant_set(); "
        "print(any(m.startswith('percorr.sim') for m in sys.modules))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


def test_shipped_set_follows_the_protocol_and_reads_gap_and_lane() -> None:
    r = load_invariant_set()
    assert isinstance(r, InvariantSet)
    x = np.zeros((4, 7))
    x[:, 2:4] = 15.0  # v_E, v_F
    x[:, 6] = [50.0, 5.0, 50.0, 50.0]  # d_F: far, nearly touching, far, far
    x[:, 5] = [0.0, 0.0, 1.74, 0.0]  # d_L: centre, centre, at the edge, centre
    x[3, 4] = 0.45  # theta beyond anything R allows
    np.testing.assert_array_equal(r.contains(x), [True, False, False, False])
