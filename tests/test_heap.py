"""Heap measurement from a side image: exact answers on cone profiles, replicate pooling."""

import math

import numpy as np
import pytest

from cotton_calib.measure import heap


def test_aggregate_replicates():
    rows = [{"run_id": "R01", "angle_deg": 30.0, "height_m": 0.1}, {"run_id": "R01", "angle_deg": 32.0, "height_m": 0.2},
            {"run_id": "R02", "angle_deg": 25.0, "height_m": 0.1}, {"run_id": "R02", "angle_deg": None}]
    agg = heap.aggregate(rows).set_index("run_id")
    assert agg.loc["R01", "angle_deg_mean"] == pytest.approx(31.0)
    assert agg.loc["R01", "angle_deg_sd"] == pytest.approx(math.sqrt(2.0))
    assert agg.loc["R01", "n"] == 2 and agg.loc["R02", "n"] == 1
    assert math.isnan(agg.loc["R02", "angle_deg_sd"])
    assert agg.loc["R01", "height_m_mean"] == pytest.approx(0.15)


def test_heap_volume_of_a_cone_profile_out_to_its_toe():
    """A cone's side profile turned about its apex: 94 % of πR²H/3, the rest is the skirt below the toe level."""
    R, H = 0.05, 0.03
    x = np.linspace(-0.07, 0.07, 1401)
    fit = heap.fit_flanks(heap.HeapProfile(x, np.clip(H * (1 - np.abs(x) / R), 0, None), 1e-4))
    assert fit.left.toe_r_m == pytest.approx(0.85 * R, rel=0.01)
    assert heap.heap_volume(fit) == pytest.approx(0.939 * math.pi * R**2 * H / 3, rel=0.005)
    # off-centre in the frame (a photo: axis unknown) the same volume
    off = heap.fit_flanks(heap.HeapProfile(x + 0.3, np.clip(H * (1 - np.abs(x) / R), 0, None), 1e-4,
                                           axis_known=False))
    assert heap.heap_volume(off) == pytest.approx(heap.heap_volume(fit), rel=1e-3)
