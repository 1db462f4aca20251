"""State topics in a profile: their own publishing rate and the robot-state role."""

from __future__ import annotations

import json

import numpy as np
import pytest

from services.ros2_bridge import profiles
from services.ros2_bridge.profiles import ProfileError, parse_profile


def raw_human_friendly() -> dict:
    res = profiles.resources.files("services.ros2_bridge").joinpath("profiles", "human_friendly.json")
    return json.loads(res.read_text())


def test_a_state_topic_may_give_its_rate_and_a_robot_state_topic():
    raw = raw_human_friendly()
    raw["state"]["joint_states"]["rate_hz"] = 30
    raw["state"]["pose"].pop("rate_hz", None)
    raw["state"]["robot_state"] = {"topic": "/franka_robot_state_broadcaster/robot_state",
                                   "type": "franka_msgs/msg/FrankaRobotState", "rate_hz": 1000.0}
    p = parse_profile(raw)
    assert p.spec("state.joint_states").rate_hz == 30.0
    assert p.spec("state.pose").rate_hz == 0.0                       # not given: judged by max_state_age alone
    assert p.key("state.robot_state") == "franka_robot_state_broadcaster/robot_state"


@pytest.mark.parametrize("group, role, value", [("state", "joint_states", 0.0), ("state", "pose", "30"),
                                                ("state", "pose", True), ("command", "equilibrium_pose", 100.0)])
def test_a_bad_rate_names_the_field(group, role, value):
    raw = raw_human_friendly()
    raw[group][role]["rate_hz"] = value
    with pytest.raises(ProfileError, match="rate_hz"):
        parse_profile(raw)


# -- per-topic freshness ---------------------------------------------------------------------------
from services.plant.freshness import TopicClock, age_limit  # noqa: E402
from services.plant.hold import HoldConfig, HoldPolicy, HoldReason  # noqa: E402
from services.ros2_bridge.safety import SafetyLimits, StateWatch  # noqa: E402

ROBOT_CLOCK = 1.7e9  # the robot stamps in epoch seconds, we receive on a monotonic clock near 0
EPS = 1e-6           # float64 resolves epoch seconds to ~0.2 us


def test_age_limit_is_the_topics_own_periods_or_max_state_age():
    assert age_limit(0.05, 30.0, 3.0) == pytest.approx(0.1)
    assert age_limit(0.05, 1000.0, 3.0) == 0.05
    assert age_limit(0.05, 0.0, 3.0) == 0.05


def joint_30hz_and_pose_1khz(seconds: float, seed: int = 0):
    """Samples (t_rx, role, stamp) of a 30 Hz joint topic with a jittery link and a 1 kHz pose topic,
    in order of receipt; the robot's clock is ROBOT_CLOCK ahead of ours."""
    rng = np.random.default_rng(seed)
    out = []
    for i in range(int(seconds * 30)):
        t = i / 30.0
        late = 0.002 + (rng.uniform(0.02, 0.035) if rng.random() < 0.15 else rng.uniform(0.0, 0.01))
        out.append((t + late, "state.joint_states", ROBOT_CLOCK + t))
    for i in range(int(seconds * 1000)):
        t = i / 1000.0
        out.append((t + 0.001 + rng.uniform(0.0, 0.002), "state.pose", ROBOT_CLOCK + t))
    return sorted(out)


def run_ticks(samples, watch, rate_hz=100.0, until=None):
    """Bridge ticks at ``rate_hz`` over the samples; returns (stale verdicts, stale flaps by the old receipt rule)."""
    stale = flaps_old = 0
    last_rx = {}
    i, n = 0, len(samples)
    end = samples[-1][0] if until is None else until
    was_old = False
    for tick in range(1, int(end * rate_hz) + 1):
        now = tick / rate_hz
        while i < n and samples[i][0] <= now:
            t_rx, role, stamp = samples[i]
            watch.accept(role, t_rx, stamp)
            last_rx[role] = t_rx
            i += 1
        if len(last_rx) < 2:
            continue
        stale += bool(watch.stale(now))
        old = now - min(last_rx.values()) > 0.05     # the rule before: receipt age of the oldest topic
        flaps_old += old and not was_old
        was_old = old
    return stale, flaps_old


def watch_for(rate_joint: float, max_stale_age: float = 0.2) -> StateWatch:
    raw = raw_human_friendly()
    raw["state"]["joint_states"].pop("rate_hz", None)     # the shipped profile gives 30 Hz
    if rate_joint:
        raw["state"]["joint_states"]["rate_hz"] = rate_joint
    raw["state"]["pose"]["rate_hz"] = 1000
    del raw["state"]["wrench"]
    return StateWatch(parse_profile(raw), SafetyLimits(max_state_age=0.05, max_stale_age=max_stale_age),
                      ("state.joint_states", "state.pose"))


def test_a_30hz_joint_topic_does_not_flap_into_state_stale_at_max_state_age_50ms():
    samples = joint_30hz_and_pose_1khz(8.0)
    stale, flaps_old = run_ticks(samples, watch_for(30.0))
    assert flaps_old >= 5          # the same stream flapped under the receipt-age rule (issue #14: 11 in 8 s)
    assert stale == 0              # judged against its own period: never stale


def test_without_its_rate_the_same_topic_is_judged_by_its_measured_rate():
    stale, _ = run_ticks(joint_30hz_and_pose_1khz(8.0), watch_for(0.0))
    assert stale == 0              # 3 measured periods (100 ms), not max_state_age
    stale, _ = run_ticks(joint_30hz_and_pose_1khz(8.0), watch_for(0.0, max_stale_age=0.0))
    assert stale > 0               # without the measured rate: max_state_age alone, and it goes stale


def test_a_silent_30hz_topic_is_stale_after_three_of_its_periods():
    samples = [s for s in joint_30hz_and_pose_1khz(4.0) if not (s[1] == "state.joint_states" and s[2] > ROBOT_CLOCK + 2.0)]
    watch = watch_for(30.0)
    run_ticks(samples, watch, until=2.05)
    last_joint = max(s[2] for s in samples if s[1] == "state.joint_states") - ROBOT_CLOCK
    offset = watch.clocks["state.joint_states"].offset
    # stale exactly when now - (stamp + offset) > 0.1 s (closed form from the last stamp and the estimate)
    t_stale = last_joint + ROBOT_CLOCK + offset + 0.1
    later = [s for s in samples if s[0] > 2.05]
    for now in np.arange(2.05, 3.0, 0.001):
        while later and later[0][0] <= now:
            t_rx, role, stamp = later.pop(0)
            watch.accept(role, t_rx, stamp)
        if abs(now - t_stale) > EPS:
            assert bool(watch.stale(now)) == (now > t_stale), now


def test_the_offset_is_the_fastest_delivery_and_a_late_sample_is_as_old_as_its_stamp():
    c = TopicClock("pose", limit=0.05)
    for i in range(50):                                  # 1 kHz, 3 ms latency, once 1 ms
        t = i / 1000.0
        assert c.accept(t + (0.001 if i == 20 else 0.003), ROBOT_CLOCK + t)
    assert c.offset == pytest.approx(0.001 - ROBOT_CLOCK, abs=EPS)
    # a sample measured at 0.1 s but delivered 80 ms late: fresh by its receipt time, 0.079 s old by its stamp
    assert c.accept(0.18, ROBOT_CLOCK + 0.1)
    assert c.age(0.18) == pytest.approx(0.079, abs=EPS)
    assert c.stale(0.18).startswith("pose 79 ms old > 50 ms")


def test_a_stamp_going_backwards_is_refused_and_does_not_refresh():
    c = TopicClock("pose", limit=0.05)
    for i in range(20):
        assert c.accept(i / 1000.0 + 0.002, ROBOT_CLOCK + i / 1000.0)
    age = c.age(0.1)
    assert not c.accept(0.1, ROBOT_CLOCK + 0.005)       # an old sample replayed
    assert c.refused["stamp_backwards"] == 1 and c.age(0.1) == age


def test_a_stamp_far_ahead_of_the_estimate_is_refused_until_the_clock_is_seen_to_have_stepped():
    c = TopicClock("pose", limit=0.05, max_clock_step=0.05, resync_after=20)
    for i in range(20):
        assert c.accept(i / 1000.0 + 0.002, ROBOT_CLOCK + i / 1000.0)
    results = [c.accept(0.02 + i / 1000.0 + 0.002, ROBOT_CLOCK + 1.0 + i / 1000.0) for i in range(25)]
    assert results[:20] == [False] * 20 and c.refused["stamp_ahead"] == 20 and c.resyncs == 1
    assert all(results[20:])                             # the new clock, estimated afresh
    assert c.offset == pytest.approx(0.002 - ROBOT_CLOCK - 0.98, abs=EPS)
    assert not c.stale(0.045)


def test_an_unstamped_topic_falls_back_to_receipt_time():
    c = TopicClock("pose", limit=0.05)
    assert c.accept(1.0, 0.0)
    assert c.age(1.03) == pytest.approx(0.03, abs=EPS) and c.stale(1.06)


def test_a_stale_topic_holds_through_the_shared_policy():
    gate = HoldPolicy(HoldConfig(command_timeout_s=0.25, max_state_age_s=None, start_latched=False))
    v = gate.check(now=1.0, index=1, received_at=1.0, state_age=0.0, stale="joint_states 120 ms old > 100 ms")
    assert v.reason is HoldReason.STATE_STALE and v.text == "state_stale: joint_states 120 ms old > 100 ms"
    assert gate.check(now=1.0, index=1, received_at=1.0, state_age=0.0).reason is None


# -- franka_ros2's robot state ---------------------------------------------------------------------
from services.ros2_bridge import franka_msgs  # noqa: E402
from services.ros2_bridge.cdr import CdrError  # noqa: E402


def payload(mode: int, errors=(), stamp_ns: int = 1_765_000_000_250_000_000, pad: int = 0) -> bytes:
    b = bytes(franka_msgs.TYPESTORE.serialize_cdr(franka_msgs.new_state(robot_mode=mode, current_errors=set(errors),
                                                                        stamp_ns=stamp_ns), franka_msgs.TYPENAME))
    return b[:3] + bytes([b[3] | pad]) + b[4:] + bytes(pad) if pad else b


@pytest.mark.parametrize("seed", range(5))
@pytest.mark.parametrize("pad", [0, 3])
def test_the_fixed_place_fields_equal_rosbags_full_decode(seed, pad):
    rng = np.random.default_rng(seed)
    errors = tuple(n for n in franka_msgs.ERRORS if rng.random() < 0.2)
    mode = int(rng.integers(0, 7))
    b = payload(mode, errors, stamp_ns=int(rng.integers(1, 2**31 * 10**9)), pad=pad)
    full = franka_msgs.decode(b)                                   # the oracle: rosbags' CDR deserialiser
    assert franka_msgs.peek(b) == franka_msgs.fields_of(full)
    assert franka_msgs.peek(b)[1:] == (mode, errors)


def test_the_fault_names_the_mode_and_the_errors():
    assert franka_msgs.robot_fault(franka_msgs.decode(payload(2))) == ""
    assert franka_msgs.fault_text(5, ()) == "robot_mode user_stopped"
    assert franka_msgs.fault_text(2, ("joint_reflex", "power_limit_violation")) == \
        "current_errors: joint_reflex, power_limit_violation"
    assert franka_msgs.robot_fault(franka_msgs.decode(payload(4, ("cartesian_reflex",)))) == \
        "robot_mode reflex; current_errors: cartesian_reflex"


def test_a_bad_robot_state_payload_is_a_cdr_error():
    with pytest.raises(CdrError):
        franka_msgs.peek(b"\x00\x01\x00\x00" + bytes(20))
    with pytest.raises(CdrError):
        franka_msgs.decode(payload(2)[:200])
    with pytest.raises(CdrError, match="unknown Franka errors"):
        franka_msgs.new_state(current_errors={"no_such_error"})


# -- the bridge's reader: the newest sample of each topic, decoded on the tick ----------------------------------
class _Session:
    """What :class:`RosSide` uses of a Zenoh session in a dry run with a ros2dds profile: subscribers."""

    def __init__(self) -> None:
        self.callbacks: dict[str, object] = {}

    def declare_subscriber(self, key, callback):
        self.callbacks[key] = callback
        return self

    def undeclare(self) -> None:
        pass


class _Sample:
    def __init__(self, payload: bytes) -> None:
        self.payload = type("Payload", (), {"to_bytes": lambda _self: payload})()


def _joint_payload(stamp: float, q0: float) -> bytes:
    """A ``/joint_states`` sample built with zenoh-ros-type (the third party's CDR), as the fake arm sends it."""
    from zenoh_ros_type import Header, JointState, Time

    sec, nsec = divmod(int(round(stamp * 1e9)), 1_000_000_000)
    names = [f"panda_joint{i}" for i in range(1, 8)]
    return JointState(header=Header(stamp=Time(sec=sec, nanosec=nsec), frame_id=""), name=names,
                      position=[q0] + [0.0] * 6, velocity=[0.0] * 7, effort=[0.0] * 7).serialize()


def _pose_payload() -> bytes:
    from zenoh_ros_type import Header, Point, Pose, PoseStamped, Quaternion, Time

    return PoseStamped(header=Header(stamp=Time(sec=0, nanosec=0), frame_id=""),  # human_friendly: no stamp
                       pose=Pose(position=Point(x=0.4, y=0.0, z=0.4),
                                 orientation=Quaternion(x=1.0, y=0.0, z=0.0, w=0.0))).serialize()


def _wrench_payload(stamp: float) -> bytes:
    from zenoh_ros_type import Header, Time, Vector3, Wrench, WrenchStamped

    sec, nsec = divmod(int(round(stamp * 1e9)), 1_000_000_000)
    return WrenchStamped(header=Header(stamp=Time(sec=sec, nanosec=nsec), frame_id="panda_link0"),
                         wrench=Wrench(force=Vector3(x=0.0, y=0.0, z=1.0),
                                       torque=Vector3(x=0.0, y=0.0, z=0.0))).serialize()


def test_the_reader_decodes_the_newest_sample_of_each_topic_a_tick_and_a_silent_topic_still_goes_stale(monkeypatch):
    """Issue #25 item 5: at 1 kHz the bridge decoded every joint sample (about 50 us each) in its subscriber, which on
    a loaded machine delayed every topic behind them into ``state_stale``. Now a tick decodes the newest payload of
    each topic and counts the others as superseded; the newest is what the state carries; a malformed newest one is
    counted and dropped and refreshes nothing; and a topic that stops is stale one limit after its last sample.
    The samples are zenoh-ros-type's; time is passed in (no wall clock)."""
    import io

    from services.ros2_bridge import cdr, ros_io
    from services.ros2_bridge.profiles import load_profile

    decodes = []
    real = cdr.decode
    monkeypatch.setattr(ros_io.cdr, "decode", lambda payload, typename: decodes.append(typename) or real(payload, typename))
    profile = load_profile("human_friendly")
    session, now = _Session(), [0.0]
    watch = StateWatch(profile, SafetyLimits(max_state_age=0.05), ros_io.STATE_ROLES)
    ros = ros_io.RosSide(session, profile, dry_run=True, out=io.StringIO(), clock=lambda: now[0], watch=watch)
    joint, pose, wrench = (session.callbacks[profile.key(f"state.{r}")] for r in ("joint_states", "pose", "wrench"))
    t = 0.0
    for tick in range(20):                                  # 10 ms ticks, the joint topic at 1 kHz, the pose at 200 Hz
        decodes.clear()
        for i in range(10):
            now[0] = t = tick * 0.01 + i * 0.001
            joint(_Sample(_joint_payload(ROBOT_CLOCK + t, q0=t)))
            if i % 5 == 0:
                pose(_Sample(_pose_payload()))
                wrench(_Sample(_wrench_payload(ROBOT_CLOCK + t)))
        now[0] = t + 0.0005
        sample = ros.snapshot()
        assert sorted(decodes) == ["geometry_msgs/msg/PoseStamped", "geometry_msgs/msg/WrenchStamped",
                                   "sensor_msgs/msg/JointState"]  # one of each topic a tick
        assert sample.q[0] == pytest.approx(t) and not watch.stale(now[0])                        # the newest one
    counts = ros.counters()
    assert counts["superseded_joint_states"] == 20 * 9
    assert counts["superseded_pose"] == counts["superseded_wrench"] == 20 * 1
    # a malformed newest joint payload (a good one before it, overtaken): counted, dropped, refreshes nothing
    joint(_Sample(_joint_payload(ROBOT_CLOCK + t + 0.001, q0=1.0)))
    joint(_Sample(b"\x00\x01\x00\x00garbage"))
    now[0] = t + 0.002
    assert ros.snapshot().q[0] == pytest.approx(t) and ros.counters()["bad_joint_states"] == 1
    # the joint topic stops, the pose goes on: stale once its newest sample is older than its limit (the profile's
    # 30 Hz: 3 periods, 100 ms)
    last, limit = t, watch.clocks["state.joint_states"].limit_now()
    assert limit == pytest.approx(0.1)
    for k in range(1, 160):
        now[0] = last + k * 0.001
        if k % 5 == 0:
            pose(_Sample(_pose_payload()))
            wrench(_Sample(_wrench_payload(ROBOT_CLOCK + now[0])))
        ros.snapshot()
        why = watch.stale(now[0])
        age = watch.age("state.joint_states", now[0])
        if abs(age - limit) > EPS:
            assert bool(why) == (age > limit), (k, why, age)
        if why:
            assert why.startswith("joint_states")
    assert why


def test_a_late_tick_lets_waiting_samples_in_once_before_it_holds_a_topic_stale():
    """Issue #25 item 5: a bridge tick that runs late (its process descheduled on a loaded machine) found the pose
    topic's newest sample over its 50 ms limit while newer samples waited for the GIL in their callbacks, and held
    ``state_stale`` for nothing. :meth:`RosSide.look` then lets them in (``sleep(recheck_s)``) and looks again: a
    sample that arrives meanwhile clears it; a topic that is really silent is still stale after the second look;
    with ``recheck_s`` 0 the first look decides. Time and the sleep are passed in; the samples are zenoh-ros-type's."""
    import io

    from services.ros2_bridge import ros_io
    from services.ros2_bridge.profiles import load_profile

    profile = load_profile("human_friendly")           # the pose unstamped (receipt time), its limit 50 ms
    session, now = _Session(), [0.0]
    watch = StateWatch(profile, SafetyLimits(max_state_age=0.05), ros_io.STATE_ROLES)
    ros = ros_io.RosSide(session, profile, dry_run=True, out=io.StringIO(), clock=lambda: now[0], watch=watch)
    joint, pose, wrench = (session.callbacks[profile.key(f"state.{r}")] for r in ("joint_states", "pose", "wrench"))

    def deliver(t: float) -> None:
        now[0] = t
        joint(_Sample(_joint_payload(ROBOT_CLOCK + t, q0=t)))
        pose(_Sample(_pose_payload()))
        wrench(_Sample(_wrench_payload(ROBOT_CLOCK + t)))

    for i in range(200):                               # 1 kHz for 0.2 s, a tick every 10 ms
        deliver(i * 0.001)
        if i % 10 == 9:
            assert ros.look(0.002)[2] == ""
    last = 0.199
    slept = []

    def late_samples(s: float) -> None:                # what arrives while the tick lets them in
        slept.append(s)
        deliver(now[0] + s)

    now[0] = last + 0.06                               # the tick is 60 ms late: the pose looks 60 ms old
    assert ros.judge(now[0])[0].startswith("pose")
    t, sample, stale, fault = ros.look(0.002, sleep=late_samples)
    assert slept == [0.002] and stale == "" and fault == "" and t == pytest.approx(last + 0.062)
    assert sample.q[0] == pytest.approx(last + 0.062)  # the sample the second look let in
    assert ros.counters()["stale_rechecks"] == 1 and ros.counters()["stale_cleared"] == 1
    # the arm really falls silent: the second look finds nothing new, and the tick holds
    now[0] = last + 0.062 + 0.06
    t, _, stale, _ = ros.look(0.002, sleep=lambda s: (slept.append(s), now.__setitem__(0, now[0] + s)))
    assert stale.startswith("pose") and t == pytest.approx(last + 0.124)
    assert ros.counters()["stale_rechecks"] == 2 and ros.counters()["stale_cleared"] == 1
    # no second look asked for: the first decides, and nothing sleeps
    slept.clear()
    assert ros.look(0.0, sleep=slept.append)[2].startswith("pose") and slept == []


def test_the_fake_arms_restamped_joint_sample_is_zenoh_ros_types_message_with_that_stamp():
    """The fake arm serialises a burst's joint state once and writes each sample's stamp into its bytes: the oracle
    is zenoh-ros-type's own deserialisation of those bytes."""
    from zenoh_ros_type import Header, JointState, Time

    from .fake_arm import restamp

    js = JointState(header=Header(stamp=Time(sec=5, nanosec=6), frame_id="base"), name=["a", "b"],
                    position=[0.1, 0.2], velocity=[0.0, 0.0], effort=[0.0, 0.0])
    t_ns = 1_765_000_123_456_789_012
    out = JointState.deserialize(restamp(js.serialize(), t_ns))
    assert (out.header.stamp.sec, out.header.stamp.nanosec) == divmod(t_ns, 1_000_000_000)
    js.header.stamp = Time(sec=t_ns // 1_000_000_000, nanosec=t_ns % 1_000_000_000)
    assert restamp(js.serialize(), t_ns) == js.serialize()
