"""The soak: the mock climb, up and down in turn, repeated in one process (benchmarks/bench_faults.py soak).

``EXO_SOAK_MINUTES`` sets its length (2 by default, at least 4 climbs; make bench runs 30).
"""

import importlib.util
import os
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def _bench():
    spec = importlib.util.spec_from_file_location("bench_faults", REPO / "benchmarks" / "bench_faults.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_repeated_climbs_leak_nothing_and_all_finish(tmp_path):
    res = _bench().soak(float(os.environ.get("EXO_SOAK_MINUTES", "2")), str(tmp_path))
    climbs = res["climbs"]
    assert len(climbs) >= 2 and {c["direction"] for c in climbs} == {"ascending", "descending"}
    assert res["all_finished"], [(c["direction"], c["state"], c["faults"]) for c in climbs]
    assert all(c["outside_limits"] == 0 and c["over_speed"] == 0 and c["commands"] > 1000 for c in climbs), climbs
    assert res["rss_growth_mb"] <= 5.0, [c["rss_mb"] for c in climbs]
    assert res["fd_growth"] <= 0 and res["thread_growth"] <= 0, [(c["fds"], c["threads"]) for c in climbs]
