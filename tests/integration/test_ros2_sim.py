"""`ohsn up ros2-sim` (lockstep): the simulator plays a ROS 2 robot on rmw_zenoh (odometry,
people_msgs/People and /goal_pose out, TwistStamped in) and the stack drives it through the
ROS 2 bridge. Its episodes are those of `ohsn up local` on the same seed: the in-process run's
metrics, pose by pose (tests/integration/test_stack.py checks `ohsn up local` against the same
in-process run). The commands on the ROS wire are TwistStamped with rmw_zenoh's attachment,
stamped with the step they answer."""

from __future__ import annotations

import json

import numpy as np

from ohsn_common import messages as m
from ohsn_common import topics as tp
from ohsn_common.bench import methods
from ohsn_common.interfaces.episode import run_episode
from ohsn_common.ros2 import types, wire
from ohsn_common.ros2.config import Ros2Config
from ohsn_common.sim.scenarios import load_scenario, make_episode
from services.sim_source.ros2_robot import RosRobot
from tests.integration.stack import Launched
from tests.integration.test_stack import assert_equals_in_process

SEED = 0
EPISODES = 2


def test_ohsn_up_ros2_sim_equals_the_in_process_run(tmp_path):
    up = Launched(tmp_path, "lockstep", "itros", "--scenario", "mid", "--episodes", str(EPISODES),
                  "--seed", str(SEED), "--fixed-horizon", "6", profile="ros2-sim")  # fmt: skip
    cfg = Ros2Config(transport="rmw_zenoh", cmd_type="TwistStamped", use_sim_time=True)
    ros_cmd = RosRobot(cfg).cmd_key
    odom_key = tp.key(up.robot_id, tp.ODOM)  # the bridge's, from the ROS odometry
    try:
        probe, inbox = up.bus()
        probe.subscribe([odom_key, ros_cmd], inbox)
        assert up.proc.wait(300) == 0, up.log()[-3000:]
        received = inbox.pop_all()
        probe.close()
    finally:
        up.close()
    run_dir = up.run_dir()
    episodes = json.loads((run_dir / "results.json").read_text())["episodes"]
    assert [d["index"] for d in episodes] == list(range(EPISODES))
    bridge_log = (run_dir / "ros2_bridge.log").read_text()
    assert "ROS 2 over rmw_zenoh" in bridge_log

    # What went over the ROS wire: TwistStamped with rmw_zenoh's attachment, each stamped with
    # a step's data time (a multiple of the simulator's dt), the sequence counting from 1.
    sc = load_scenario("mid")
    ts = types.typestore("jazzy")
    twists = [(wire.unpack_attachment(r.attachment), ts.deserialize_cdr(r.payload, types.CMD["TwistStamped"]))
              for r in received if r.key == ros_cmd]  # fmt: skip
    steps = sum(d["steps"] for d in episodes)
    assert len(twists) >= steps // 2, (len(twists), steps)  # the probe may join late
    seqs = [a[0] for a, _ in twists]
    assert seqs == list(range(seqs[0], seqs[0] + len(seqs)))
    for _, msg in twists:
        t = msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9
        assert abs(t / sc.dt - round(t / sc.dt)) < 1e-6, t

    # The episodes: the in-process run's, and pose by pose for the first one.
    odom = [m.decode(r.payload, m.ODOMETRY) for r in received if r.key == odom_key]
    assert_equals_in_process(episodes[0], first_episode(odom), sc, make_episode(sc, SEED, 0))
    rec = run_episode(methods.build("mpc-h6", sc), make_episode(sc, SEED, 1))
    d = episodes[1]
    assert (d["outcome"], d["steps"]) == (rec.outcome, rec.steps)
    for key in ("path_length_m", "time_s", "min_separation_m"):
        assert abs(d[key] - getattr(rec, key)) < 1e-6, key


def first_episode(odom: list) -> list:
    """The odometry up to the first time it runs backwards (the next episode's start)."""
    t = np.array([o["t"] for o in odom])
    back = np.flatnonzero(np.diff(t) < 0)
    return odom[: back[0] + 1] if back.size else odom
