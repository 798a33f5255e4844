"""Where unbound kernel work may run, against the CPU perception keeps busy."""

import pytest

from exo_service.service import workqueue


def test_cpumask_round_trip_and_long_masks():
    assert workqueue.parse_cpumask("3\n") == {0, 1}
    assert workqueue.parse_cpumask("1,00000002") == {1, 32}
    assert workqueue.format_cpumask({1}) == "2"
    assert workqueue.parse_cpumask(workqueue.format_cpumask({0, 5, 40})) == {0, 5, 40}
    with pytest.raises(ValueError, match="not a CPU mask"):
        workqueue.parse_cpumask("zz")
    with pytest.raises(ValueError, match="numbered from 0"):
        workqueue.format_cpumask(set())


def test_note_only_when_perceptions_cpu_may_run_kernel_work(tmp_path):
    mask = tmp_path / "cpumask"
    mask.write_text("3\n")
    line = workqueue.note(0, workqueue.unbound_cpus(mask), 2)
    assert "CPU 0" in line and f"write 2 to {workqueue.CPUMASK}" in line
    mask.write_text("2\n")
    assert workqueue.note(0, workqueue.unbound_cpus(mask), 2) is None
    assert workqueue.note(-1, {0, 1}, 2) is None  # perception not pinned: nothing to say
    assert workqueue.unbound_cpus(tmp_path / "missing") is None
    assert workqueue.note(0, None, 2) is None
