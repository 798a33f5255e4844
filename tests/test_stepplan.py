"""A step's plan through shared memory: the loop reads what the planner wrote."""

import queue

import numpy as np
import pytest

from exo_service.gait.planner import plan_stairs
from exo_service.gait.stairs import StairSpec
from exo_service.service.planner_worker import _publish_plan
from exo_service.service.stepplan import StepPlan


@pytest.fixture
def published():
    """A one-step plan, published as step 1 of 3, and the loop's view of it."""
    plan = plan_stairs(StairSpec.uniform(0.15, 0.28, 1, 0.22))
    results, segments = queue.Queue(), []
    _publish_plan(plan, 1, 3, results, segments)
    step = StepPlan(results.get_nowait())
    yield plan, step
    step.close()
    for shm in segments:
        shm.close()
        shm.unlink()


def test_step_plan_from_shared_memory_answers_as_the_gait_plan(published):
    plan, step = published
    assert (step.step, step.count, step.duration) == (1, 3, plan.duration)
    rng = np.random.default_rng(0)
    for t in [-1.0, 0.0, *rng.uniform(0, plan.duration, 50), plan.duration, plan.duration + 5]:
        (q, qd), (q_ref, qd_ref) = step.query(float(t)), plan.query(float(t))
        assert np.array_equal(q, q_ref) and np.array_equal(qd, qd_ref)
    assert [p[0] for p in step.phases] == [ph.name for ph in plan.phases]


def test_the_loop_queries_shared_memory_without_copying_it(published):
    _, step = published
    step.query(0.5)
    # Copying ~1500 samples into lists would take about 1 ms of one control cycle.
    assert step._q is step.q and step._qd is step.qd
