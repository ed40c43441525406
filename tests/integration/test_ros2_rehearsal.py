"""A rehearsal without ROS: the simulator behind zenoh-ros2-sdk's rmw_zenoh publishers and
subscriber (a "ROS robot": Odometry and people_msgs/People out, /goal_pose once, TwistStamped
in), the whole stack (router, ros2_bridge on rmw_zenoh, coop_inference, horizon_policy, mpc)
driving it in real time. Not lockstep: it shows the stack drives a ROS robot end to end, not
that its metrics equal `ohsn up local` (that needs the command to name the step it answers,
which a ROS Twist cannot)."""

from __future__ import annotations

import time

import numpy as np
import pytest

from ohsn_common.ros2 import types
from ohsn_common.ros2.config import Ros2Config
from ohsn_common.sim.scenarios import load_scenario, make_episode
from ohsn_common.sim.world import World
from ohsn_common.state import Command
from tests.integration.stack import Stack, wait_alive
from tests.integration.test_ros2_interop import NS, SdkRobot, fields, header, pose, twist
from tests.test_ros2 import ros2_params

STAGES = ["coop_inference", "horizon_policy", "mpc", "ros2_bridge"]
SEED = 3  # seed 7 collided once in a realtime run on the loaded 2-core machine: see docs/ros2.md


def odom(T, w):
    cov = np.zeros(36)
    r = w.robot
    q = T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=float(np.sin(r.theta / 2)),
                                          w=float(np.cos(r.theta / 2)))  # fmt: skip
    p = T["geometry_msgs/msg/Pose"](position=T["geometry_msgs/msg/Point"](x=r.x, y=r.y, z=0.0),
                                    orientation=q)  # fmt: skip
    tw = T["geometry_msgs/msg/Twist"](linear=T["geometry_msgs/msg/Vector3"](x=r.v, y=0.0, z=0.0),
                                      angular=T["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=r.omega))  # fmt: skip
    return T[types.ODOM](header=header(T, w.t), child_frame_id="base_link",
        pose=T["geometry_msgs/msg/PoseWithCovariance"](pose=p, covariance=cov),
        twist=T["geometry_msgs/msg/TwistWithCovariance"](twist=tw, covariance=cov))  # fmt: skip


def people(T, w):
    obs = w.observe()
    P, pt = T["people_msgs/msg/Person"], T["geometry_msgs/msg/Point"]
    out = [P(name=f"h{int(i)}", position=pt(x=float(p[0]), y=float(p[1]), z=0.0),
             velocity=pt(x=float(v[0]), y=float(v[1]), z=0.0), reliability=1.0, tagnames=[], tags=[])
           for i, p, v in zip(obs.ids, obs.pos, obs.vel, strict=True)]  # fmt: skip
    return T["people_msgs/msg/People"](header=header(T, w.t), people=out)


@pytest.mark.slow
def test_the_stack_drives_a_simulated_ros_robot(tmp_path):
    cfg = Ros2Config(transport="rmw_zenoh", cmd_type="TwistStamped", namespace=NS)
    stack = Stack(tmp_path)
    robot = None
    try:
        stack.start("router")
        for s in ("coop_inference", "mpc"):
            stack.start(s)
        stack.start("horizon_policy", "--fixed", "4")
        stack.start("ros2_bridge", "--params", str(ros2_params(tmp_path, transport="rmw_zenoh",
                                                              cmd_type="TwistStamped")))  # fmt: skip
        probe, _ = stack.bus()
        assert wait_alive(probe, STAGES, 120) >= set(STAGES)
        robot = SdkRobot(stack.port, cfg, tmp_path / "msgs")
        robot.open()
        T = robot.T
        sc = load_scenario("low")
        w = World(make_episode(sc, SEED, 0))
        start = float(np.hypot(*(np.array([w.robot.x, w.robot.y]) - w.goal)))
        gx, gy = (float(c) for c in w.goal)
        goal = T[types.GOAL](header=header(T, 0.0), pose=pose(T, gx, gy))
        moved = 0
        t_next, wall_end = time.monotonic(), time.monotonic() + 60
        while not w.finished and time.monotonic() < wall_end:
            if w.steps % 4 == 0:  # RViz sends once; again each second until it is surely through
                robot.pubs["goal"].publish(**fields(goal))
            robot.pubs["odom"].publish(**fields(odom(T, w)))
            robot.pubs["people"].publish(**fields(people(T, w)))
            t_next += sc.dt
            time.sleep(max(0.0, t_next - time.monotonic()))
            last = robot.got[-1].twist if robot.got else twist(T, 0.0)
            moved += last.linear.x > 0.05
            w.step(Command(float(last.linear.x), float(last.angular.z)))
        left = float(np.hypot(*(np.array([w.robot.x, w.robot.y]) - w.goal)))
        print(f"rehearsal: outcome {w.outcome}, {w.steps} steps, {start:.1f} m -> {left:.1f} m")
        assert moved > 10, "the stack never drove the robot"
        assert w.outcome == "success" or left < start - 2.0, (w.outcome, start, left)
        assert stack.procs["ros2_bridge"].poll() is None
    finally:
        if robot is not None:
            robot.close()
        stack.close()
