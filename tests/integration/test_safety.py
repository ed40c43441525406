"""The last hop, end to end with real processes: the ROS 2 bridge never sends a Twist outside the
robot's limits, the base gets zero within 0.5 s of the last fresh command, and an expired goal
never moves the robot (issue 11)."""

from __future__ import annotations

import signal
import threading
import time

import numpy as np
import pytest

from ohsn_common import messages as m
from ohsn_common import topics as tp
from ohsn_common.sim.config import RobotConfig
from services.ros2_bridge.core import Ros2Adapter
from tests.integration.stack import Stack, wait_alive
from tests.test_ros2 import header, people_cdr, point, ros2_params

STAGES = ["coop_inference", "horizon_policy", "mpc"]


def odom_cdr(ad: Ros2Adapter, t: float) -> bytes:
    T = ad.ts.types
    q = T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0)
    pose = T["geometry_msgs/msg/PoseWithCovariance"](
        pose=T["geometry_msgs/msg/Pose"](position=point(ad.ts, 0, 0), orientation=q),
        covariance=np.zeros(36),
    )
    vec = T["geometry_msgs/msg/Vector3"]
    tw = T["geometry_msgs/msg/TwistWithCovariance"](
        twist=T["geometry_msgs/msg/Twist"](linear=vec(x=0.0, y=0.0, z=0.0),
                                          angular=vec(x=0.0, y=0.0, z=0.0)),
        covariance=np.zeros(36))  # fmt: skip
    msg = T["nav_msgs/msg/Odometry"](header=header(ad.ts, t), child_frame_id="base", pose=pose,
                                     twist=tw)  # fmt: skip
    return bytes(ad.ts.serialize_cdr(msg, "nav_msgs/msg/Odometry"))


class Robot:
    """The robot side of the bridge: odometry and people at 10 Hz, every Twist it receives."""

    def __init__(self, stack: Stack) -> None:
        self.ad = Ros2Adapter()
        self.bus, self.inbox = stack.bus("robot")
        self.bus.subscribe(["robotA/cmd_vel"], self.inbox)
        self.twists: list[tuple[float, float, float]] = []  # (arrival, v, omega)
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self) -> None:
        t = 1000.0
        while not self.stop.wait(0.1):
            t += 0.1
            self.bus.put_raw("robotA/odom", odom_cdr(self.ad, t))
            self.bus.put_raw("robotA/people", people_cdr(self.ad, t, [("p1", (3, 2), (0, 0))]))

    def collect(self, seconds: float) -> list[tuple[float, float, float]]:
        got, deadline = [], time.monotonic() + seconds
        while time.monotonic() < deadline:
            self.inbox.wait(0.05)
            for r in self.inbox.pop_all():
                tw = self.ad.ts.deserialize_cdr(r.payload, "geometry_msgs/msg/Twist")
                got.append((r.t_recv, tw.linear.x, tw.angular.z))
        self.twists += got
        return got

    def close(self) -> None:
        self.stop.set()
        self.thread.join(2)
        self.bus.close()


def goal(probe, ttl_s: float, age_s: float = 0.0) -> None:
    body = {"x": 6.0, "y": 0.0, "ttl_s": ttl_s}
    stamp = time.time_ns() - int(age_s * 1e9)
    probe.put_raw(tp.key(probe.robot_id, tp.GOAL), m.encode(m.GOAL, body, 0, stamp, "operator"))


@pytest.fixture
def chain(tmp_path):
    stack = Stack(tmp_path)
    stack.start("router")
    stack.start("coop_inference")
    stack.start("horizon_policy", "--fixed", "4")
    stack.start("mpc")
    stack.start("ros2_bridge", "--params", str(ros2_params(tmp_path)))
    probe, _ = stack.bus("operator")
    assert wait_alive(probe, [*STAGES, "ros2_bridge"], 90) >= {*STAGES, "ros2_bridge"}
    robot = Robot(stack)
    yield stack, probe, robot
    robot.close()
    probe.close()
    stack.close()


def moving(twists) -> bool:
    return any(abs(v) > 0.05 or abs(w) > 0.05 for _, v, w in twists)


def test_bridge_limits_timeout_and_goal_expiry(chain):
    stack, probe, robot = chain
    rc = RobotConfig()
    # No goal, then a goal from the past (a previous run): the robot never moves.
    assert not moving(robot.collect(2.0))
    for _ in range(10):
        goal(probe, ttl_s=2.0, age_s=30.0)
        assert not moving(robot.collect(0.2))
    goal(probe, ttl_s=600.0, age_s=-3600.0)  # stamped an hour ahead: refused too
    assert not moving(robot.collect(1.0))
    # A fresh goal moves it; when the operator stops re-sending it, it expires and the robot stops.
    goal(probe, ttl_s=1.5)
    got = robot.collect(1.5)
    assert moving(got), got[-5:]
    late = robot.collect(2.0)
    assert not moving([x for x in late if x[0] > late[0][0] + 0.6]), late  # expired at 1.5 s
    # The MPC freezes mid-motion (it sends nothing): zero within 0.5 s of its last command.
    stop_resending = threading.Event()

    def keep_goal() -> None:
        while not stop_resending.wait(0.2):
            goal(probe, ttl_s=1.0)

    keeper = threading.Thread(target=keep_goal, daemon=True)
    keeper.start()
    try:
        assert moving(robot.collect(2.0))
        stack.kill("mpc", signal.SIGSTOP)
        t_freeze = time.monotonic()
        after = robot.collect(1.5)
        last_move = max((t for t, v, w in robot.twists if t < t_freeze + 0.2 and (v or w)),
                        default=None)  # fmt: skip
        first_zero = next(t for t, v, w in after if (v, w) == (0.0, 0.0) and t > (last_move or 0))
        assert last_move is not None and first_zero - last_move <= 0.5 + 0.05, (
            first_zero - last_move
        )
        print(f"MPC frozen: zero Twist {first_zero - last_move:.3f} s after the last command")
        # Well-formed commands that answer nothing the bridge sent are not forwarded.
        for k in range(20):
            cmd = {"t": 1.0, "tracks_seq": 10**9 + k, "v": rc.v_max, "omega": rc.omega_max,
                   "mode": "nominal"}  # fmt: skip
            probe.publish(tp.CMD_VEL, m.VELOCITY_CMD, cmd)
            time.sleep(0.05)
        assert not moving(robot.collect(0.5)[1:])
        stack.kill("mpc", signal.SIGCONT)
        assert moving(robot.collect(2.0))
    finally:
        stop_resending.set()
        keeper.join(1)
    # Never a Twist outside the robot's limits, and the bridge is still up.
    v = np.array([x[1] for x in robot.twists])
    w = np.array([x[2] for x in robot.twists])
    assert robot.twists and v.min() >= rc.v_min and v.max() <= rc.v_max
    assert np.abs(w).max() <= rc.omega_max
    assert stack.procs["ros2_bridge"].poll() is None
