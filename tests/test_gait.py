"""Gait plans: Table III, continuity, clearance, limits, speed, refusals, descent, many different steps."""

import json

import numpy as np
import pytest

from exo_service.cli.stairs import main
from exo_service.gait.kinematics import GaitError, Leg
from exo_service.gait.plan import JOINTS
from exo_service.gait.planner import GaitParams, plan_stairs, swing_clearance
from exo_service.gait.quintic import quintic_coefficients, quintic_eval
from exo_service.gait.stairs import StairSpec


def test_fk_ik_round_trip_and_convention():
    leg = Leg()
    rng = np.random.default_rng(0)
    for _ in range(500):
        hip, knee = rng.uniform(-0.3, 1.9), rng.uniform(0.0, 2.0)
        _, foot = leg.fk(hip, knee)
        assert np.allclose(leg.ik(foot), (hip, knee), atol=1e-7)
    # Flexed hip swings the thigh forward; flexed knee bends the shank backward.
    knee_pos, foot = leg.fk(np.deg2rad(90), np.deg2rad(90))
    assert np.allclose(knee_pos, [0.40, 0.0]) and np.allclose(foot, [0.40, -0.56])
    with pytest.raises(GaitError, match="out of reach"):
        leg.ik((0.0, -1.0))


def test_quintic_meets_its_end_conditions():
    c = quintic_coefficients(0.2, 1.1, 0.7, v0=0.3, v1=-0.2, a0=1.0, a1=0.5)
    assert np.allclose(quintic_eval(c, [0.0, 0.7]), [0.2, 1.1])
    assert np.allclose(quintic_eval(c, [0.0, 0.7], 1), [0.3, -0.2])
    assert np.allclose(quintic_eval(c, [0.0, 0.7], 2), [1.0, 0.5])


@pytest.fixture(scope="module")
def ascent():
    return plan_stairs(StairSpec.uniform(0.15, 0.28, 1, 0.22))


def _state_at(plan, label):
    ph = next(p for p in plan.phases if p.label_end == label)
    hip, feet = ph.cartesian([ph.duration], plan.params.leg)
    return hip[0], feet["right"][0], feet["left"][0]


def test_table_iii_boundary_conditions(ascent):
    p = ascent.params
    L, eps, m, h = p.L, p.foot_length_m, p.clearance_margin_m, 0.15
    # The landing point, where the plan puts it; it must keep the sole the margin from both ends of the tread.
    _, right_end, _ = _state_at(ascent, "t6")
    w = float(right_end[0])
    assert w - p.heel_offset_m - 0.22 >= m - 1e-9 and 0.22 + 0.28 - (w + p.toe_offset_m) >= m - 1e-9
    first = ascent.phases[0]
    hip0, feet0 = first.cartesian([0.0], p.leg)
    assert np.allclose(hip0[0], [0, L], atol=1e-4) and np.allclose(feet0["right"][0], [0, 0], atol=1e-4)
    expected = {  # Table III, the pre-landing points lifted by the clearance margin
        "t1": (None, (w - eps, h + m), None),
        "t1'": (None, (w, h + m), None),
        "t2": (None, (w, h), None),
        "t3": ((w, np.sqrt(L**2 - w**2)), (w, h), (0, 0)),
        "t4": (None, (w, h), (w - eps, h + m)),
        "t5": ((w, 2 / 3 * h + np.sqrt(L**2 - w**2)), (w, h), (w, h + m)),
        "t6": ((w, h + L), (w, h), (w, h)),
    }
    for label, (hip, right, left) in expected.items():
        got = _state_at(ascent, label)
        for k, (want, have) in enumerate(zip((hip, right, left), got)):
            if want is None:
                continue
            if (label in ("t1", "t4") and k > 0 and want[1] > 0.1) or (label == "t5" and k == 0):
                # The swing foot passes over the pre-landing point at a safe height, never below it; the
                # hip rises in one go while the trailing foot swings, past t5's height at t5.
                assert abs(have[0] - want[0]) < 1e-4 and have[1] >= want[1] - 1e-4, (label, want, have)
            else:
                assert np.abs(np.asarray(want) - have).max() < 1e-4, (label, want, have)


@pytest.mark.parametrize("direction", ["ascending", "descending"])
def test_c2_continuity_and_the_limits_hold_exactly(direction):
    plan = plan_stairs(StairSpec.uniform(0.16, 0.29, 2, 0.22, direction))
    v, a, j = plan.params.limits
    dt = 1.0 / plan.rate_hz
    # Differences of the sampled rates are accelerations (and jerks) somewhere between the samples: every
    # one within the limit means accelerations continuous across every phase boundary (C2), no kinks.
    acc = np.diff(plan.qd, axis=0) / dt
    jerk = np.diff(plan.qd, 2, axis=0) / dt**2
    assert np.abs(plan.qd).max() <= v * (1 + 1e-9)
    assert np.abs(acc).max() <= a * (1 + 1e-9)
    assert np.abs(jerk).max() <= j * (1 + 1e-9)
    assert np.abs(np.diff(plan.q, axis=0)).max() <= v * dt * (1 + 1e-9)
    # The motions stop only where a foot has landed or the weight has settled: at rest there, with no
    # acceleration, and moving (some joint faster than 0.2 rad/s) through every other phase boundary.
    ends = {round(ph.t_start + ph.duration, 6) for ph in plan.phases if ph.u_end >= 1.0}
    for ph in plan.phases:
        t_end = ph.t_start + ph.duration
        _, qd, qdd = ph.motion([ph.duration], 2)
        if round(t_end, 6) in ends:
            assert np.abs(qd).max() < 1e-9 and np.abs(qdd).max() < 1e-6, ph.name
        else:
            assert np.abs(qd).max() > 0.2, ph.name
    assert len(ends) == 6  # three motions a step


@pytest.mark.parametrize("direction", ["ascending", "descending"])
@pytest.mark.parametrize("rise, run", [(0.12, 0.32), (0.17, 0.27), (0.20, 0.30)])
def test_swing_foot_clears_every_edge_and_limits_hold(direction, rise, run):
    plan = plan_stairs(StairSpec.uniform(rise, run, 3, 0.22, direction))
    p = plan.params
    for ph in plan.phases:
        if ph.leg != "both":
            clearance = swing_clearance(ph, ph.leg, plan.spec, p, samples=400)[0]
            assert clearance >= p.clearance_margin_m - 1e-6, (ph.name, clearance)
    for j, name in enumerate(JOINTS):
        lo, hi = p.hip_limits_rad if name.endswith("hip") else p.knee_limits_rad
        assert lo - 1e-7 <= plan.q[:, j].min() and plan.q[:, j].max() <= hi + 1e-7
    assert np.abs(plan.qd).max() <= p.max_joint_speed_rad_s
    # The limits are used: in the longest motion of each step (its phases joined, from rest to rest) some
    # joint reaches 90 % of the speed limit.
    for step in (1, 2, 3):
        spans = {}
        for ph in plan.phases:
            if ph.step == step:
                lo, hi = spans.get(id(ph.owner), (np.inf, -np.inf))
                spans[id(ph.owner)] = (min(lo, ph.t_start), max(hi, ph.t_start + ph.duration))
        lo, hi = max(spans.values(), key=lambda s: s[1] - s[0])
        sel = (plan.t >= lo) & (plan.t <= hi)
        assert np.abs(plan.qd[sel]).max() >= 0.9 * p.max_joint_speed_rad_s, (step, lo, hi)
    # No foot ever below the stairs (a planted foot within 0.1 mm: the closure between IK way-points).
    for side in ("left", "right"):
        f = plan.feet[side]
        for dx in (-p.heel_offset_m, 0.0, p.toe_offset_m):
            assert (f[:, 1] >= plan.spec.surface(f[:, 0] + dx) - 1e-4).all()
    assert plan.stance_drift_m() < 0.0005


def test_tighter_speed_limit_stretches_the_phases():
    spec = StairSpec.uniform(0.15, 0.28, 1, 0.22)
    fast = plan_stairs(spec)
    slow = plan_stairs(spec, GaitParams(max_joint_speed_rad_s=1.0))
    assert slow.duration > fast.duration and np.abs(slow.qd).max() <= 1.0


@pytest.mark.parametrize("speed", [0.1, 0.5])
def test_the_speed_setting_scales_every_limit(speed):
    spec = StairSpec.uniform(0.15, 0.28, 1, 0.22)
    full, slow = plan_stairs(spec), plan_stairs(spec, GaitParams(speed=speed))
    dt = 1.0 / slow.rate_hz
    assert np.abs(slow.qd).max() <= 3.0 * speed * (1 + 1e-9)
    assert np.abs(np.diff(slow.qd, axis=0)).max() / dt <= 30.0 * speed * (1 + 1e-9)
    assert np.abs(np.diff(slow.qd, 2, axis=0)).max() / dt**2 <= 500.0 * speed * (1 + 1e-9)
    # Slower, but along the same path: the same end states.
    assert slow.duration > full.duration / speed**0.5
    assert np.allclose(slow.q[-1], full.q[-1], atol=1e-6)
    with pytest.raises(GaitError, match="from 0.1 to 1.0"):
        plan_stairs(spec, GaitParams(speed=1.5))


def test_a_lower_jerk_limit_is_kept():
    plan = plan_stairs(StairSpec.uniform(0.15, 0.28, 1, 0.22), GaitParams(max_joint_jerk_rad_s3=200.0))
    dt = 1.0 / plan.rate_hz
    assert np.abs(np.diff(plan.qd, 2, axis=0)).max() / dt**2 <= 200.0 * (1 + 1e-9)


@pytest.mark.parametrize("direction", ["ascending", "descending"])
@pytest.mark.parametrize("rise_mm", [100, 150, 200])
@pytest.mark.parametrize("run_mm", [240, 295, 350])
def test_every_code_compliant_staircase_is_planned(direction, rise_mm, run_mm):
    plan = plan_stairs(StairSpec.uniform(rise_mm / 1e3, run_mm / 1e3, 3, 0.22, direction))
    p = plan.params
    assert len(plan.step_durations_s) == 3 and abs(sum(plan.step_durations_s) - plan.duration) <= 1 / plan.rate_hz
    for ph in plan.phases:
        if ph.leg != "both":
            assert swing_clearance(ph, ph.leg, plan.spec, p, samples=300)[0] >= p.clearance_margin_m - 1e-6
    assert plan.stance_drift_m() < 0.0005
    # The pace the issue asks for at the default limits (planned durations, not wall time).
    assert max(plan.step_durations_s) <= 3.0


def test_the_weight_shift_up_turns_the_straight_trailing_leg_about_its_foot():
    plan = plan_stairs(StairSpec.uniform(0.2, 0.35, 1, 0.22))
    shift = next(ph for ph in plan.phases if ph.name == "step1-weight-shift")
    s = np.linspace(0.0, shift.duration, 200)
    q = shift.joints(s)
    assert np.all(q[:, 1] == 0.0)                      # the left (trailing) knee, exactly straight
    hip, feet = shift.cartesian(s, plan.params.leg)
    assert np.allclose(np.hypot(*(hip - feet["left"]).T), plan.params.L, atol=1e-12)
    assert np.ptp(q[:, 0]) > 0.2                        # and the leg turns


def test_a_leg_held_straight_has_a_knee_of_exactly_zero():
    leg = Leg()
    angles = np.linspace(-0.4, 0.4, 101)
    # Points a rounding error from the full length: through ik_many the knee is the square root of that error.
    rounding = (1.0 - 1e-16 * (np.arange(101) % 3))[:, None]
    pts = leg.length * np.stack([np.sin(angles), -np.cos(angles)], axis=1) * rounding
    q = leg.ik_straight(pts)
    assert np.all(q[:, 1] == 0.0) and np.allclose(q[:, 0], angles, atol=1e-12)
    assert np.allclose(leg.ik_many(pts), q, atol=1e-6)
    with pytest.raises(GaitError, match="straight leg"):
        leg.ik_straight(np.array([[0.0, -0.95]]))


def test_a_pivot_is_for_both_feet_down_and_the_straight_leg_stands_on_it():
    from exo_service.gait.planner import Curve

    feet = {"left": np.zeros(2), "right": np.array([0.3, 0.1])}
    hips = np.array([[0.0, 0.96], [0.1, 0.95]])
    with pytest.raises(ValueError, match="both feet down"):
        Curve((0.0, 1.0), hips, feet, "right", pivot=feet["left"])
    with pytest.raises(ValueError, match="foot at the pivot"):
        Curve((0.0, 1.0), hips, feet, "both", pivot=feet["left"], straight_leg="right")


@pytest.mark.parametrize("direction", ["ascending", "descending"])
def test_the_stance_leg_straightens_at_the_end_of_the_rise_with_a_smooth_knee(direction):
    plan = plan_stairs(StairSpec.uniform(0.17, 0.28, 1, 0.22, direction))
    trail = plan.motions[2]                       # the right foot leads: the right leg stands at the end
    u = 1.0 - np.array([0.02, 0.01, 0.005, 0.002, 0.0005])
    knee_accel = np.abs(trail.path(u, 2)[2][:, 3])
    # As (1 - u)^3 its second derivative falls to 0; as (1 - u)^1.5 it would grow without bound.
    assert knee_accel.max() < 5.0 and knee_accel[-1] < 0.1 and np.all(np.diff(knee_accel) < 0), knee_accel


@pytest.mark.parametrize("spec, params", [
    (StairSpec((0.20405496695077224,), (0.3154387100247878,), 0.2561362972711845, "descending"),
     GaitParams(speed=0.5, max_joint_jerk_rad_s3=100.0, max_joint_accel_rad_s2=100.0)),
    (StairSpec((0.12236838683648006, 0.11460501295984202), (0.40637357216645065, 0.3671332278743568),
               0.24478794846241786), GaitParams(speed=0.7, max_joint_jerk_rad_s3=10.0)),
])
def test_low_limits_are_met_by_stretching_where_tightening_falls_short(spec, params):
    plan = plan_stairs(spec, params)
    dt = 1.0 / plan.rate_hz
    v, a, j = params.limits
    assert np.abs(plan.qd).max() <= v * (1 + 1e-9)
    assert np.abs(np.diff(plan.qd, axis=0)).max() / dt <= a * (1 + 1e-9)
    assert np.abs(np.diff(plan.qd, 2, axis=0)).max() / dt**2 <= j * (1 + 1e-9)


@pytest.mark.parametrize("direction", ["ascending", "descending"])
def test_sixteen_uneven_steps(direction):
    rises = tuple(0.16 + 0.01 * ((-1) ** k) * (k % 3 > 0) for k in range(16))   # 150..170 mm, +-10 mm apart
    runs = tuple(0.24 + 0.01 * (k % 4) for k in range(16))
    plan = plan_stairs(StairSpec(rises, runs, 0.22, direction))
    assert len(plan.step_durations_s) == 16
    heights = [ph.feet_end[ph.leg][1] for ph in plan.phases if ph.name.endswith("trail-place")]
    assert np.allclose(heights, np.cumsum(rises) * (1 if direction == "ascending" else -1), atol=1e-9)


def test_descent_flexes_the_stance_knee_and_ends_standing():
    plan = plan_stairs(StairSpec.uniform(0.16, 0.28, 2, 0.22, "descending"))
    swing = next(ph for ph in plan.phases if ph.name == "step1-lead-swing")
    stance_knee = swing.joints(np.linspace(0, swing.duration, 50))[:, 1]  # right leads, left stands
    assert stance_knee.max() > np.deg2rad(20)
    end = plan.feet["left"][-1], plan.feet["right"][-1]
    assert np.allclose(end[0], end[1]) and np.isclose(end[0][1], -0.32)
    assert np.isclose(plan.hip[-1][1], -0.32 + plan.params.L, atol=1e-4)


def test_multi_step_alternates_legs_and_fits_each_step():
    spec = StairSpec((0.14, 0.17, 0.155), (0.29, 0.27, 0.31), 0.22)
    plan = plan_stairs(spec)
    leads = [ph.leg for ph in plan.phases if ph.name.endswith("lead-swing")]
    assert leads == ["right", "left", "right"]
    heights = [ph.feet_end[ph.leg][1] for ph in plan.phases if ph.name.endswith("trail-place")]
    assert np.allclose(heights, np.cumsum(spec.rises_m))
    landings = [ph.feet_end[ph.leg][0] for ph in plan.phases if ph.name.endswith("lead-place")]
    assert np.allclose(np.diff(landings), spec.runs_m[:2])


@pytest.mark.parametrize("spec, why", [
    (StairSpec.uniform(0.30, 0.28, 1, 0.22), "exceeds 250 mm"),
    (StairSpec.uniform(0.15, 0.19, 2, 0.22), "below 200 mm"),
    (StairSpec.uniform(float("nan"), 0.28, 1, 0.22), "not a number"),
    (StairSpec.uniform(0.15, 0.23, 2, 0.22), r"step 1: tread of 230 mm is too short for a 180 mm foot with 30 mm "
                                              r"from both edges \(needs 180 \+ 2 x 30 = 240 mm\)"),
    # One step of several, as the service plans them: its tread ends where its run says, with no next edge.
    (StairSpec((0.15,), (0.22,), 0.35), "step 1: tread of 220 mm is too short"),
    (StairSpec((0.15,), (0.20,), 0.35, "descending"), "step 1: tread of 200 mm is too short"),
    (StairSpec.uniform(0.15, 0.28, 1, 0.05), r"closer than toe plus margin \(140 \+ 30 = 170 mm\)"),
    (StairSpec.uniform(0.15, 0.28, 1, 0.22, "sideways"), "direction"),
    (StairSpec((0.15, 0.15), (0.28,), 0.22), "2 rises but 1 runs"),
])
def test_impossible_stairs_are_refused(spec, why):
    with pytest.raises(GaitError, match=why):
        plan_stairs(spec)


@pytest.mark.parametrize("direction", ["ascending", "descending"])
def test_one_rule_for_one_step_and_several(direction):
    # The same tread as the first of three and as a single step with a run (as the service plans each step
    # but the last): the same answer, 240 mm planned and 239 mm refused alike.
    for run, ok in ((0.24, True), (0.239, False)):
        for spec in (StairSpec.uniform(0.17, run, 3, 0.22, direction), StairSpec((0.17,), (run,), 0.22, direction)):
            if ok:
                plan_stairs(spec)
            else:
                with pytest.raises(GaitError, match="step 1: tread of 239 mm is too short.*= 240 mm"):
                    plan_stairs(spec)


def test_gait_cli_json_csv_and_refusal(tmp_path, capsys):
    assert main(["gait", "--rise-mm", "150", "--run-mm", "280", "--steps", "2", "--json",
                 "--plot", str(tmp_path / "g.png")]) == 0
    data = json.loads(capsys.readouterr().out)
    n = len(data["t"])
    assert data["rate_hz"] == 500.0 and np.allclose(np.diff(data["t"]), 0.002)
    assert set(data["joints"]) == set(JOINTS) and all(len(v) == n for v in data["joints"].values())
    assert len(data["feet"]["left"]) == n and len(data["hip"]) == n and len(data["hip"][0]) == 2
    assert data["params"]["l1"] == 0.40 and data["params"]["l2"] == 0.56 and data["stairs"]["steps"] == 2
    assert {"name", "leg", "step", "t_start", "t_end"} <= set(data["phases"][0])
    assert len(data["step_durations_s"]) == 2 and abs(sum(data["step_durations_s"]) - data["t"][-1]) < 0.01
    assert (tmp_path / "g.png").exists()
    assert main(["gait", "--csv", "--rate-hz", "100"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0].startswith("t,left_hip") and len(lines) > 100
    assert main(["gait", "--rise-mm", "400"]) == 2
    assert "exceeds 250 mm" in capsys.readouterr().err
    assert main(["gait", "--speed", "0.5"]) == 0
    out = capsys.readouterr().out
    assert "speed 0.5" in out and "step durations (s): " in out
    assert main(["gait", "--speed", "0"]) == 2
    assert "from 0.1 to 1.0" in capsys.readouterr().err


def test_plan_query_matches_samples(ascent):
    for k in (0, 10, len(ascent.t) // 2, len(ascent.t) - 1):
        q, qd = ascent.query(float(ascent.t[k]))
        assert np.allclose(q, ascent.q[k]) and np.allclose(qd, ascent.qd[k] if 0 < k < len(ascent.t) - 1 else 0)
    q_mid, _ = ascent.query(float(ascent.t[5] + 0.001))
    assert np.allclose(q_mid, (ascent.q[5] + ascent.q[6]) / 2)
    assert np.allclose(ascent.query(-1.0)[0], ascent.q[0]) and np.allclose(ascent.query(1e9)[0], ascent.q[-1])


def test_vectorised_ik_matches_the_scalar_one_and_names_the_point_out_of_reach():
    leg = Leg()
    rng = np.random.default_rng(3)
    pts = np.stack([rng.uniform(-0.4, 0.4, 200), rng.uniform(-0.95, -0.3, 200)], axis=1)
    pts = pts[np.hypot(pts[:, 0], pts[:, 1]) < leg.length]
    many = leg.ik_many(pts)
    assert np.allclose(many, [leg.ik(p) for p in pts], atol=1e-12)
    with pytest.raises(GaitError, match="out of reach"):
        leg.ik_many(np.array([[0.0, -0.5], [0.0, -1.2]]))


def test_rest_to_rest_is_the_rest_to_rest_quintic():
    from exo_service.gait.quintic import rest_to_rest

    c = quintic_coefficients(0.0, 1.0, 1.0)
    tau = np.linspace(-0.5, 1.5, 401)
    inside = np.clip(tau, 0.0, 1.0)
    for d in (0, 1, 2):
        want = quintic_eval(c, inside, d)
        if d:
            want = np.where((tau > 0) & (tau < 1), want, 0.0)
        assert np.allclose(rest_to_rest(tau, d), want, rtol=0, atol=1e-12), d


def test_the_pace_and_the_jerk_limit_come_from_the_config(tmp_path):
    from pathlib import Path

    from drivers.config import ConfigError
    from exo_service.service.config import load_config
    from exo_service.service.planner_worker import gait_params

    text = (Path(__file__).resolve().parents[1] / "config" / "mock.toml").read_text()
    assert "speed = 1.0" in text and "max_joint_jerk_rad_s3 = 500.0" in text

    def load(speed, jerk):
        path = tmp_path / "c.toml"
        path.write_text(text.replace("speed = 1.0", f"speed = {speed}")
                        .replace("max_joint_jerk_rad_s3 = 500.0", f"max_joint_jerk_rad_s3 = {jerk}"))
        return load_config(path)

    p = gait_params(load(0.4, 300.0))
    assert (p.speed, p.max_joint_jerk_rad_s3) == (0.4, 300.0) and p.limits == pytest.approx((1.2, 12.0, 120.0))
    for speed, jerk, key in ((1.5, 500.0, "speed"), (0.05, 500.0, "speed"), (1.0, 0.0, "max_joint_jerk_rad_s3")):
        with pytest.raises(ConfigError, match=f"gait.{key}"):
            load(speed, jerk)


def test_a_landing_spot_out_of_reach_from_standing_is_refused_with_the_distance_that_would_do():
    with pytest.raises(GaitError, match=r"1044 mm from the standing hip, beyond the leg.s 960 mm: the riser must be "
                                        r"at most 395 mm ahead"):
        plan_stairs(StairSpec.uniform(0.12, 0.28, 2, 0.55))
    plan_stairs(StairSpec.uniform(0.12, 0.28, 2, 0.394))


def _excess_reference(m, v, a, j, dt):
    """The limits' excess in numpy, from the motion's own evaluation (what limit_excess fuses)."""
    t = np.arange(int(round(m.duration / dt)) + 1) * dt
    qd = m.motion(t, 1)[1]
    acc = np.abs(np.diff(qd, axis=0)).max(axis=1) / dt
    jerk = np.abs(np.diff(qd, 2, axis=0)).max(axis=1) / dt**2
    f = np.abs(qd).max(axis=1) / (0.995 * v)
    ra = np.sqrt(acc / (0.99 * a))
    f[1:] = np.maximum(f[1:], ra)
    f[:-1] = np.maximum(f[:-1], ra)
    rj = np.cbrt(jerk / (0.98 * j))
    for k in range(3):
        f[k:len(rj) + k] = np.maximum(f[k:len(rj) + k], rj)
    return t, f


@pytest.mark.parametrize("direction", ["ascending", "descending"])
def test_the_fused_limit_check_is_the_motion_evaluated(direction):
    from exo_service.gait.planner import _excess

    plan = plan_stairs(StairSpec.uniform(0.17, 0.26, 1, 0.22, direction), GaitParams(speed=0.7))
    v, a, j = plan.params.limits
    for m in plan.motions:
        # Each limit in turn the one that binds: as planned, and checked against a lower acceleration or jerk.
        for stretch, aa, jj in ((1.0, a, j), (1.3, a, j), (1.0, a / 20, j), (1.0, a, j / 50)):
            m.law.stretch = stretch
            t, f = _excess(m, v, aa, jj, 1.0 / plan.rate_hz)
            t_ref, f_ref = _excess_reference(m, v, aa, jj, 1.0 / plan.rate_hz)
            assert np.array_equal(t, t_ref) and np.allclose(f, f_ref, rtol=1e-9, atol=1e-12)
            assert f.max() > 0.5



def test_an_acceleration_limit_beyond_reach_of_the_jerk_limit_costs_no_time():
    # sqrt(v j) = sqrt(6 x 500) = 54.8 rad/s^2 is as much as a joint can ramp to within 6 rad/s; more allowed
    # must not lengthen the jerk's window and the motion with it (it made a step 4.6 s at 200 rad/s^2).
    spec = StairSpec.uniform(0.15, 0.28, 2, 0.35)
    reach = plan_stairs(spec, GaitParams(max_joint_speed_rad_s=6.0, max_joint_accel_rad_s2=float(np.sqrt(3000.0))))
    beyond = plan_stairs(spec, GaitParams(max_joint_speed_rad_s=6.0, max_joint_accel_rad_s2=200.0))
    assert np.allclose(beyond.step_durations_s, reach.step_durations_s, rtol=1e-3)
    assert max(beyond.step_durations_s) < 3.5
