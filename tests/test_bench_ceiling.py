"""The scaling bench's ceiling: the ratio a machine's cores allow the two-node sweep (hand-computed values)."""

from __future__ import annotations

import pytest

from geoadapt.bench.scaling import ratio_ceiling

pytestmark = pytest.mark.exact


def test_the_ceiling_is_the_two_node_cpu_done_by_every_core_at_once():
    one = {"trials": 16, "trials_per_minute": 16 / 90.0 * 60}  # 90 s on one node
    two = {"trials": 16, "driver_cpu_s": 15.0, "nodes_cpu_s": 95.0}  # 110 CPU s: >= 55 s on 2 cores
    assert ratio_ceiling(one, two, 2) == pytest.approx(90.0 / 55.0)
    assert ratio_ceiling(one, two, 4) == pytest.approx(90.0 / 27.5)  # more cores, a higher ceiling
