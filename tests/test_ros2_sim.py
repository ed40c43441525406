"""The simulator as a ROS 2 robot (services/sim_source/ros2_robot.py): what it puts on the ROS
wire, how it takes a TwistStamped as the answer to its step (by the stamp), what it drops; the
ROS 2 bridge's sim clock (use_sim_time) that stamps each command with the step it answers."""

import numpy as np
import pytest

from ohsn_common import messages as m
from ohsn_common import topics as tp
from ohsn_common.errors import ConfigError
from ohsn_common.ros2 import types, wire
from ohsn_common.ros2.config import Ros2Config
from ohsn_common.sim.scenarios import SUITE_DIR, load_scenario
from services.ros2_bridge.core import Ros2Adapter
from services.sim_source.core import SimSource
from services.sim_source.loop import SimLoop
from services.sim_source.ros2_robot import RosRobot, check_config, stamp_ns
from tests.fake_runtime import FakeRuntime

CFG = Ros2Config(transport="rmw_zenoh", cmd_type="TwistStamped", use_sim_time=True)


def twist_cdr(t_ns: int, v: float, w: float = 0.0) -> bytes:
    """What the bridge writes: its own adapter's TwistStamped CDR."""
    return Ros2Adapter(CFG).command(v, w, t_ns)


def test_what_the_simulated_robot_says_is_what_the_bridge_reads():
    robot, ad = RosRobot(CFG), Ros2Adapter(CFG)
    src = SimSource(load_scenario("mid"), 0, 0, 1)
    outs = {o.topic.topic: o.body for o in src.begin()}
    odom = robot.sample(tp.ODOM, outs[tp.ODOM.topic], 0.0)
    people = robot.sample(tp.TRACKS, outs[tp.TRACKS.topic], 0.0)
    goal = robot.sample(tp.GOAL, outs[tp.GOAL.topic], 0.0)
    state, t = ad.odometry(odom.payload)
    o = outs[tp.ODOM.topic]
    assert t == o["t"] and (state.x, state.y, state.v, state.omega) == (
        o["x"],
        o["y"],
        o["v"],
        o["omega"],
    )
    assert state.theta == pytest.approx(o["theta"], abs=1e-12)  # through a quaternion
    obs = ad.people(people.payload, state)
    tr = outs[tp.TRACKS.topic]
    np.testing.assert_array_equal(obs.pos, tr["pos"])
    np.testing.assert_array_equal(obs.vel, tr["vel"])
    assert len(obs.ids) == len(tr["ids"]) and obs.t == tr["t"]
    assert ad.goal(goal.payload) == (outs[tp.GOAL.topic]["x"], outs[tp.GOAL.topic]["y"], 0.0)
    # rmw_zenoh's keys (type and hash) and an attachment per sample, one GID per publisher
    assert people.key == wire.data_key(0, "people", "people_msgs/msg/People",
                                       types.type_hash("people_msgs/msg/People"))  # fmt: skip
    gids = {wire.unpack_attachment(s.attachment)[2] for s in (odom, people, goal)}
    assert len(gids) == 3 and wire.unpack_attachment(odom.attachment)[0] == 1


def test_a_twist_is_taken_only_with_its_attachment_and_decodable():
    robot = RosRobot(CFG)
    raw = twist_cdr(stamp_ns(1.25), 0.4, -0.1)
    tw = robot.twist(raw, wire.Writer().next())
    assert (tw.t_ns, tw.v, tw.omega) == (1_250_000_000, pytest.approx(0.4), pytest.approx(-0.1))
    with pytest.raises(wire.Rejected) as no_attachment:
        robot.twist(raw, None)  # a ROS subscriber drops a sample without the attachment
    with pytest.raises(wire.Rejected, match="not a TwistStamped") as truncated:
        robot.twist(raw[:9], wire.Writer().next())
    assert (no_attachment.value.reason, truncated.value.reason) == ("bad_attachment", "bad_cdr")


def test_the_simulated_robot_needs_sim_time_stamped_commands_and_an_open_plane():
    sc = load_scenario("mid")
    check_config(CFG, sc)
    for bad in (Ros2Config(transport="rmw_zenoh", cmd_type="TwistStamped"),  # no sim time
                Ros2Config(cmd_type="TwistStamped", use_sim_time=True),  # the DDS bridge
                Ros2Config(transport="rmw_zenoh", cmd_type="Twist", use_sim_time=True)):  # fmt: skip
        with pytest.raises(ConfigError, match=r"ros2-sim\.toml"):
            check_config(bad, sc)
    with pytest.raises(ConfigError, match="walls"):
        check_config(CFG, load_scenario(str(SUITE_DIR / "doorway.toml")))


def ros_sim(until: float):
    rt = FakeRuntime("sim_source", until=until)
    sc = load_scenario("mid")
    robot = RosRobot(CFG)
    loop = SimLoop(rt, SimSource(sc, 0, 0, 1), rt.robot_id, True, sc.dt, robot)
    return rt, loop, robot


def test_lockstep_as_a_ros_robot_steps_on_the_twist_stamped_with_its_step():
    rt, loop, robot = ros_sim(until=2.0)
    rt.alive_at(0.0, "mpc")
    ts = types.typestore("jazzy")
    writer = wire.Writer()

    def bridge(now, payload, attachment):  # answers each people message 0.1 s later
        msg = ts.deserialize_cdr(payload, "people_msgs/msg/People")
        t_ns = msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec
        rt.raw_at(now + 0.05, robot.cmd_key, twist_cdr(t_ns + 1, 9.0), writer.next())
        rt.raw_at(now + 0.06, robot.cmd_key, twist_cdr(t_ns, 0.5), None)  # dropped
        rt.raw_at(now + 0.1, robot.cmd_key, twist_cdr(t_ns, 0.5), writer.next())
        # the MPC's plan, on our bus, answers the bridge's own Tracks (another seq), same t
        plan = {"t": msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9, "tracks_seq": 1000 + len(rt.bus.sent), "plan": np.zeros((2, 3)),
                "h": 4, "solve_ms": 1.0, "ok": True, "fallback": "", "mode": "nominal"}  # fmt: skip
        rt.at(now + 0.1, tp.PLAN, m.MPC_PLAN, plan, source="mpc")

    rt.reply_raw(robot.key_of(tp.TRACKS), bridge)
    loop.run(on_episode=lambda: None)
    people = [(t, ts.deserialize_cdr(p, "people_msgs/msg/People")) for t, k, p in rt.bus.sent
              if k == robot.key_of(tp.TRACKS)]  # fmt: skip
    sent_at = np.array([t for t, _ in people])
    assert len(people) >= 15 and np.allclose(np.diff(sent_at), 0.1, atol=0.006)
    stamps = [p.header.stamp.sec + p.header.stamp.nanosec * 1e-9 for _, p in people]
    assert stamps[:3] == pytest.approx([0.0, 0.25, 0.5])  # simulated time, one step per answer
    # none of our own Tracks, Odometry or Goal on our bus: the bridge makes them
    assert not rt.published(tp.TRACKS, m.TRACKS) and not rt.published(tp.ODOM, m.ODOMETRY)
    assert rt.published(tp.TRUTH, m.SIM_TRUTH)  # the simulator's truth stays ours
    assert rt.counters["out_of_window"] >= 15 and rt.counters["bad_attachment"] >= 15
    assert rt.counters["cmd_timeouts"] == 0
    assert loop.src.world is not None and loop.src.world.robot.v > 0.1
    meter = loop.src.meter  # the plans' stats reach the episode's record, matched by t
    assert meter is not None and meter.horizons and set(meter.horizons) == {4}


def test_the_bridge_on_sim_time_stamps_the_answered_step_and_waits_with_the_simulator():
    from services.ros2_bridge.core import CMD_VEL_TIMEOUT_S, CmdGate

    gate = CmdGate()
    gate.restart_clock(0.0)  # the bridge, on sim time, at the robot's first stamp
    assert not gate.zero_due(0.0) and not gate.zero_due(0.25)
    # The robot's clock stands at the step's stamp while the planner thinks (3 s of wall time)
    gate.tracks_sent(7, 12.25, 12.25)
    cmd = {"tracks_seq": 7, "t": 12.25, "v": 0.3, "omega": 0.0}
    assert gate.command(cmd, 12.25) == (0.3, 0.0, False)
    assert not gate.zero_due(12.25)
    # ... and zero comes only once the robot's own time ran on without a fresh command
    assert gate.zero_due(12.25 + CMD_VEL_TIMEOUT_S + 0.25)
    gate.restart_clock(0.0)  # the simulator's next episode: time ran backwards
    assert not gate.zero_due(0.0)
    # a step's time as ROS nanoseconds is rounded, not truncated (0.1 * 3 is 0.30000000000000004)
    assert stamp_ns(0.1 * 3) == 300_000_000 and stamp_ns(2.9999999999) == 3_000_000_000


def test_on_sim_time_people_wait_for_the_odometry_and_goal_of_their_own_time():
    from ohsn_common.state import Observation
    from services.ros2_bridge.core import PAIR_WAIT_S, SimTimeHold

    hold = SimTimeHold()
    hold.odometry(1.0)
    assert hold.hold(Observation(1.25), now=0.0) is None
    assert hold.release(now=0.01) is None  # the odometry of 1.25 has not come (overtaken)
    hold.odometry(1.25)
    assert hold.release(now=0.02).t == 1.25
    # the next episode: the clock ran back while the old goal was held
    hold.clock_ran_back(need_goal=True)
    hold.hold(Observation(0.0), now=1.0)
    hold.odometry(0.0)
    assert hold.release(now=1.01) is None  # the new episode's goal has not come
    hold.goal()
    assert hold.release(now=1.02).t == 0.0
    # a lost sample: the people go on with what there is after PAIR_WAIT_S
    hold.hold(Observation(0.25), now=2.0)
    assert hold.release(now=2.0 + PAIR_WAIT_S / 2) is None
    assert hold.release(now=2.0 + PAIR_WAIT_S).t == 0.25
    # a newer people message while one is held: the held one goes at once
    hold.hold(Observation(0.5), now=3.0)
    assert hold.hold(Observation(0.75), now=3.01).t == 0.5
