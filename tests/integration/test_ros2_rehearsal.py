"""A rehearsal without ROS, with a robot we did not write: the simulator behind zenoh-ros2-sdk's
rmw_zenoh publishers and subscriber (a "ROS robot": Odometry, people_msgs/People and
/goal_pose out every step, TwistStamped in), the whole stack (router, ros2_bridge on rmw_zenoh
with use_sim_time, coop_inference, horizon_policy, mpc, all lockstep) driving it. Lockstep as
`ohsn up ros2-sim`: the robot steps when the TwistStamped stamped with its step comes, so the
episode is the in-process run of the same method (`ohsn up ros2-sim` is the same rehearsal
with our own wire code: tests/integration/test_ros2_sim.py)."""

from __future__ import annotations

import time

import numpy as np
import torch

from ohsn_common.bench import methods
from ohsn_common.interfaces.episode import EpisodeMeter, run_episode
from ohsn_common.params import ServiceParams, for_scenario, write
from ohsn_common.ros2 import types
from ohsn_common.ros2.config import Ros2Config
from ohsn_common.sim.scenarios import load_scenario, make_episode
from ohsn_common.sim.world import World
from ohsn_common.state import Command
from tests.integration.stack import Stack, wait_alive
from tests.integration.test_ros2_interop import NS, SdkRobot, fields, header, pose

STAGES = ["coop_inference", "horizon_policy", "mpc", "ros2_bridge"]
SEED = 3
STEP_TIMEOUT_S = 20.0  # a step's TwistStamped: lockstep waits, however loaded the host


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


def stamp_ns(header) -> int:
    return int(header.stamp.sec) * 10**9 + int(header.stamp.nanosec)


def test_the_stack_drives_a_simulated_ros_robot_in_lockstep(tmp_path):
    sc = load_scenario("low")
    cfg = Ros2Config(
        transport="rmw_zenoh", cmd_type="TwistStamped", namespace=NS, use_sim_time=True
    )
    params = write(for_scenario(ServiceParams(ros2=cfg), sc), tmp_path / "params.toml")
    stack = Stack(tmp_path)
    robot = None
    try:
        stack.start("router")
        for s in ("coop_inference", "mpc"):
            stack.start(s, "--lockstep", "--params", str(params))
        stack.start("horizon_policy", "--lockstep", "--fixed", "4", "--params", str(params))
        stack.start("ros2_bridge", "--params", str(params))
        probe, _ = stack.bus()
        assert wait_alive(probe, STAGES, 120) >= set(STAGES)
        robot = SdkRobot(stack.port, cfg, tmp_path / "msgs")
        robot.open()
        time.sleep(1.0)  # the SDK's publishers and subscriber: routes to the bridge
        T = robot.T
        episode = make_episode(sc, SEED, 0)
        w = World(episode)
        meter = EpisodeMeter(w)  # scored as the simulator scores (the CrowdNav rule runs on)
        gx, gy = (float(c) for c in w.goal)
        while not w.finished:
            step_ns = stamp_ns(header(T, w.t))
            robot.pubs["goal"].publish(
                **fields(T[types.GOAL](header=header(T, w.t), pose=pose(T, gx, gy)))
            )
            robot.pubs["odom"].publish(**fields(odom(T, w)))
            robot.pubs["people"].publish(**fields(people(T, w)))
            deadline = time.monotonic() + STEP_TIMEOUT_S
            answer = None
            while answer is None:
                answer = next((g for g in robot.got if stamp_ns(g.header) == step_ns), None)
                assert time.monotonic() < deadline, f"no TwistStamped for step {w.steps} (t {w.t})"
                time.sleep(0.001)
            robot.got.clear()
            meter.before_step()
            info = w.step(Command(float(answer.twist.linear.x), float(answer.twist.angular.z)))
            meter.after_step(info, {}, 0.0)
        assert stack.procs["ros2_bridge"].poll() is None
    finally:
        if robot is not None:
            robot.close()
        stack.close()
    torch.set_num_threads(1)
    got = meter.record("ros-robot", episode)
    rec = run_episode(methods.build("mpc-h4", sc), make_episode(sc, SEED, 0))
    print(f"rehearsal: {got.outcome} in {got.steps} steps; in-process {rec.outcome} in {rec.steps}")
    assert (got.outcome, got.steps) == (rec.outcome, rec.steps)
    for key in ("path_length_m", "time_s", "min_separation_m"):
        assert abs(getattr(got, key) - getattr(rec, key)) < 1e-6, key
