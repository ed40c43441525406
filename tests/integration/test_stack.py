"""The distributed stack with real processes on loopback: equivalence, fallbacks, hostile input."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
import torch

from ohsn_common import messages as m
from ohsn_common import topics as tp
from ohsn_common.bench import methods
from ohsn_common.interfaces.episode import Trace, run_episode
from ohsn_common.params import ServiceParams, for_scenario, write
from ohsn_common.sim.scenarios import BUILTIN, load_scenario, make_episode
from tests.integration.stack import Launched, Stack, decode_all, wait_alive

STAGES = ["coop_inference", "horizon_policy", "mpc"]


@pytest.fixture
def stack(tmp_path):
    s = Stack(tmp_path)
    yield s
    s.close()


def test_lockstep_episodes_equal_the_in_process_run(stack, tmp_path):
    # The parameters `ohsn up` would give the stages for `mid` (the track filter calibrated to
    # its tracker, as in the in-process run).
    params = write(for_scenario(ServiceParams(), BUILTIN["mid"]), tmp_path / "params.toml")
    stack.start("router")
    for name in STAGES:
        extra = ["--fixed", "6"] if name == "horizon_policy" else []
        stack.start(name, "--lockstep", "--params", str(params), *extra)
    probe, inbox = stack.bus()
    probe.subscribe([stack.key(tp.ODOM)], inbox)
    results = tmp_path / "results.json"
    sim = stack.start("sim_source", "--clock", "lockstep", "--scenario", "mid",
                      "--seed", "0", "--episodes", "2", "--results", str(results),
                      "--wait-for", ",".join(STAGES))  # fmt: skip
    assert sim.wait(300) == 0, stack.log("sim_source")
    time.sleep(0.3)
    odom = [msg for _, msg in decode_all(inbox, stack.key(tp.ODOM), m.ODOMETRY)]
    probe.close()
    distributed = json.loads(results.read_text())["episodes"]

    torch.set_num_threads(1)
    sc = BUILTIN["mid"]
    policy = methods.build("mpc-h6", sc)
    poses = []
    for i in range(2):
        trace = Trace()
        rec = run_episode(policy, make_episode(sc, 0, i), trace=trace)
        d = distributed[i]
        assert (d["outcome"], d["steps"]) == (rec.outcome, rec.steps)
        assert abs(d["path_length_m"] - rec.path_length_m) < 1e-6
        poses += [p[:2] for p in trace.robot]
    # The whole trajectory, step by step: every odometry message against the in-process poses.
    got = np.array([[o["x"], o["y"]] for o in odom])
    assert got.shape[0] == len(poses) - 2  # the final pose of each episode is not published
    expected = np.array([p for ep_poses in _split(poses, distributed) for p in ep_poses[:-1]])
    assert expected.shape == got.shape
    np.testing.assert_allclose(got, expected, atol=1e-6, rtol=0)


def _split(poses, episodes, dt=0.25):
    """Per episode its poses: every step until both collision rules are done (the CrowdNav rule
    may run on after a swept contact)."""
    out, k = [], 0
    for e in episodes:
        steps = round(e["crowdnav_time_s"] / dt)
        out.append(poses[k : k + steps + 1])
        k += steps + 1
    return out


# Every parameter the deployed services used to take from code defaults, changed: the time
# step, the robot's limits, the people's radius (the old services collide in episode 0).
NON_DEFAULT_SCENARIO = """name = "slow"
dt = 0.2
time_limit = 30.0
[robot]
v_max = 0.8
accel_max = 1.5
[humans]
cooperative = 3
non_cooperative = 7
radius = 0.35
"""


def test_ohsn_up_on_a_non_default_scenario_equals_the_in_process_run(tmp_path):
    """Issue 14: `ohsn up local --scenario X.toml` (lockstep) hands the services the scenario's
    dt, robot and humans.radius, so its episode is the one `ohsn bench` runs in process."""
    scenario = tmp_path / "slow.toml"
    scenario.write_text(NON_DEFAULT_SCENARIO)
    up = Launched(tmp_path, "lockstep", "itparams", "--scenario", str(scenario),
                  "--episodes", "1", "--seed", "0", "--fixed-horizon", "6")  # fmt: skip
    try:
        probe, inbox = up.bus()
        probe.subscribe([tp.key(up.robot_id, tp.ODOM)], inbox)
        assert up.proc.wait(300) == 0, up.log()[-3000:]
        odom = [msg for _, msg in decode_all(inbox, tp.key(up.robot_id, tp.ODOM), m.ODOMETRY)]
        probe.close()
    finally:
        up.close()
    assert "robot, humans.radius, orca and dt from the scenario slow" in up.log()
    d = json.loads((up.run_dir() / "results.json").read_text())["episodes"][0]

    sc = load_scenario(str(scenario))
    assert_equals_in_process(d, odom, sc, make_episode(sc, 0, 0))


def assert_equals_in_process(d, odom, sc, episode) -> None:
    """The distributed episode `d` (results.json) and the odometry a probe saw are the
    in-process mpc-h6 run of `episode`: its metrics, and pose by pose as far as the probe saw."""
    torch.set_num_threads(1)
    trace = Trace()
    rec = run_episode(methods.build("mpc-h6", sc), episode, trace=trace)
    assert (d["outcome"], d["steps"]) == (rec.outcome, rec.steps)
    for key in ("path_length_m", "time_s", "min_separation_m", "crowdnav_time_s"):
        assert abs(d[key] - getattr(rec, key)) < 1e-6, key
    # Pose by pose, as far as the probe saw them (it may join after the first steps).
    expected = np.array(_split([p[:2] for p in trace.robot], [d], sc.dt)[0][:-1])
    got = np.array([[o["x"], o["y"]] for o in odom])
    assert len(expected) // 2 <= len(got) <= len(expected)
    np.testing.assert_allclose(got, expected[len(expected) - len(got) :], atol=1e-6, rtol=0)


def test_realtime_stack_survives_hostile_input_and_falls_back(stack):
    stack.start("router")
    stack.start("coop_inference")
    stack.start("horizon_policy", "--fixed", "6")
    stack.start("mpc")
    probe, inbox = stack.bus()
    probe.subscribe([stack.key(tp.CMD_VEL), stack.key("health/*")], inbox)
    assert wait_alive(probe, STAGES, 60) >= set(STAGES), "stages did not come up"
    stack.start("sim_source", "--clock", "realtime", "--scenario", "high", "--forever",
                "--wait-for", ",".join(STAGES))  # fmt: skip
    cmd_key = stack.key(tp.CMD_VEL)

    def cmds(timeout: float, until) -> list[tuple[float, m.Message]]:
        got, deadline = [], time.monotonic() + timeout
        while time.monotonic() < deadline:
            inbox.wait(0.05)
            for r in inbox.pop_all():
                if r.key != cmd_key:
                    continue
                try:
                    got.append((r.t_recv, m.decode(r.payload, m.VELOCITY_CMD)))
                except m.DecodeError:
                    continue  # our own hostile flood on this key
                if until(got[-1][1]):
                    return got
        return got

    assert cmds(60, lambda c: c["mode"] == "nominal")[-1][1]["mode"] == "nominal", stack.log("mpc")

    fuzz_attached(stack)
    assert cmds(5, lambda c: c["mode"] == "nominal")[-1][1]["mode"] == "nominal"

    # A dead inference service: fallback within 0.5 s, and the robot keeps moving.
    t_kill = stack.kill("coop_inference")
    seen = cmds(5, lambda c: c["mode"] in ("coop_stale", "coop_and_horizon_stale"))
    t_fallback = seen[-1][0] - t_kill
    assert seen[-1][1]["mode"] in ("coop_stale", "coop_and_horizon_stale")
    assert t_fallback <= 0.5, f"fallback after {t_fallback:.2f} s"
    moving = cmds(10, lambda c: abs(c["v"]) > 0.05)
    assert abs(moving[-1][1]["v"]) > 0.05 and moving[-1][1]["mode"] != "stopped"

    # A frozen horizon service (alive for Zenoh, silent): the default horizon once its last
    # output is 0.5 s old, i.e. within 0.5 s plus one control period of freezing.
    t_freeze = stack.kill("horizon_policy", signal.SIGSTOP)
    seen = cmds(5, lambda c: c["mode"] == "coop_and_horizon_stale")
    t_frozen = seen[-1][0] - t_freeze
    assert seen[-1][1]["mode"] == "coop_and_horizon_stale" and t_frozen <= 0.5 + 0.25 + 0.1, (
        t_frozen
    )
    stack.kill("horizon_policy", signal.SIGCONT)
    assert (
        cmds(5, lambda c: c["mode"] == "coop_stale")[-1][1]["mode"] == "coop_stale"
    )  # it recovers

    # A dead source: the robot stops within 3 control periods.
    t_kill = stack.kill("sim_source")
    seen = cmds(5, lambda c: c["mode"] == "stopped")
    t_stop = seen[-1][0] - t_kill
    assert seen[-1][1]["mode"] == "stopped" and seen[-1][1]["v"] == 0.0
    assert t_stop <= 3 * 0.25 + 0.25, f"stopped after {t_stop:.2f} s"

    # SIGTERM: every remaining service exits cleanly within 2 s.
    probe.close()
    for name in ("mpc", "horizon_policy", "router"):
        t0 = stack.kill(name, signal.SIGTERM)
        code = stack.procs[name].wait(5)
        assert code == 0 and time.monotonic() - t0 <= 2.0, (
            f"{name}: exit {code} after {time.monotonic() - t0:.2f} s"
        )


def fuzz_attached(stack):
    """`ohsn fuzz`, attached: 2000 hostile messages of every category on every subscribed key."""
    from ohsn_common import fuzz

    # Half `ohsn fuzz`'s default rate: this checks survival and the fallbacks on a loaded CI
    # host (4000/s starved the MPC to 0.8 Hz there, twice in three runs); throughput under the
    # full rate is the benchmark command's (`ohsn fuzz --count 100000`, docs/deployment.md).
    rep = fuzz.run({"count": 2000, "rate": 2000.0, "seed": 0, "settle_s": 2.0,
                    "connect": stack.endpoint, "robot_id": stack.robot_id,
                    "services": ["router", *STAGES, "sim_source"]})  # fmt: skip
    for name, p in stack.procs.items():
        assert p.poll() is None, f"{name} died under hostile input:\n{stack.log(name)[-2000:]}"
    counts = {k: (s["counted"], s["must_count"], s["counters"]) for k, s in rep["services"].items()
              if s["counted"] < s["must_count"]}  # fmt: skip
    assert rep["crashes"] == 0 and rep["checks"]["every_rejection_counted"], counts
    for svc in (*STAGES, "sim_source"):
        s = rep["services"][svc]
        assert s["counters"]["rejected"] >= 0.85 * s["hostile_in"], (svc, s)  # decoded, refused
        assert s["counters"].get("step_errors", 0) == 0, (svc, s)
    assert rep["cmd_vel_ratio"] >= 0.8, rep["cmd_vel_hz"]


def test_ros2_source_bridges_cdr_both_ways(stack, tmp_path):
    from services.ros2_bridge.core import Ros2Adapter
    from tests.test_ros2 import people_cdr, ros2_params

    stack.start("router")
    probe, inbox = stack.bus()
    probe.subscribe([stack.key(tp.TRACKS), stack.key(tp.ODOM), "robotA/cmd_vel"], inbox)
    stack.start("ros2_bridge", "--params", str(ros2_params(tmp_path)), "--goal", "5", "0")
    assert wait_alive(probe, ["ros2_bridge"], 60) >= {"ros2_bridge"}
    ad = Ros2Adapter()
    from tests.test_ros2 import header, point

    T = ad.ts.types
    q = T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0)
    pose = T["geometry_msgs/msg/PoseWithCovariance"](
        pose=T["geometry_msgs/msg/Pose"](position=point(ad.ts, 0, 0), orientation=q),
        covariance=np.zeros(36),
    )
    vec = T["geometry_msgs/msg/Vector3"]
    tw = T["geometry_msgs/msg/TwistWithCovariance"](
        twist=T["geometry_msgs/msg/Twist"](linear=vec(x=0.2, y=0.0, z=0.0), angular=vec(x=0.0, y=0.0, z=0.0)),
        covariance=np.zeros(36))  # fmt: skip
    odom = T["nav_msgs/msg/Odometry"](
        header=header(ad.ts, 1.0), child_frame_id="base", pose=pose, twist=tw
    )
    deadline = time.monotonic() + 10
    got: dict = {}
    next_put = 0.0
    while time.monotonic() < deadline and len(got) < 2:
        if (
            time.monotonic() >= next_put
        ):  # again until it is through: a put before the route is lost
            next_put = time.monotonic() + 1.0
            probe.put_raw("robotA/odom", bytes(ad.ts.serialize_cdr(odom, "nav_msgs/msg/Odometry")))
            time.sleep(0.2)
            probe.put_raw("robotA/people", people_cdr(ad, 1.25, [("p1", (2, 1), (0, -0.5))]))
            probe.put_raw("robotA/people", b"not cdr at all")  # counted, not fatal
        inbox.wait(0.1)
        for r in inbox.pop_all():
            if r.key == stack.key(tp.TRACKS):
                got["tracks"] = m.decode(r.payload, m.TRACKS)
            elif r.key == stack.key(tp.ODOM):
                got["odom"] = m.decode(r.payload, m.ODOMETRY)
    assert (
        got["tracks"]["t"] == got["odom"]["t"] == pytest.approx(1.25)
    )  # odometry paired at the tracks' time
    np.testing.assert_allclose(got["tracks"]["pos"], [[2, 1]])
    assert got["odom"]["v"] == pytest.approx(0.2)
    # The answer must come within the bridge's 0.45 s window and name a Tracks it paired with
    # odometry: answer the newest Tracks at once, again with fresh input until a Twist comes.
    cmd = {"t": 1.25, "tracks_seq": got["tracks"].header.seq, "v": 0.3, "omega": -0.1,
           "mode": "nominal"}  # fmt: skip
    probe.publish(tp.CMD_VEL, m.VELOCITY_CMD, cmd)
    deadline, next_put = time.monotonic() + 10, time.monotonic() + 1.0
    twist = None
    while time.monotonic() < deadline and twist is None:
        if time.monotonic() >= next_put:
            next_put = time.monotonic() + 1.0
            probe.put_raw("robotA/odom", bytes(ad.ts.serialize_cdr(odom, "nav_msgs/msg/Odometry")))
            time.sleep(0.1)
            probe.put_raw("robotA/people", people_cdr(ad, 1.25, [("p1", (2, 1), (0, -0.5))]))
        inbox.wait(0.1)
        for r in inbox.pop_all():
            if r.key == stack.key(tp.TRACKS):
                cmd["tracks_seq"] = m.decode(r.payload, m.TRACKS).header.seq
                probe.publish(tp.CMD_VEL, m.VELOCITY_CMD, cmd)
            if r.key == "robotA/cmd_vel":
                tw = ad.ts.deserialize_cdr(r.payload, "geometry_msgs/msg/Twist")
                if (tw.linear.x, tw.angular.z) != (0.0, 0.0):  # not the bridge's idle zeros
                    twist = tw
    assert twist is not None and (twist.linear.x, twist.angular.z) == pytest.approx((0.3, -0.1))
    assert stack.procs["ros2_bridge"].poll() is None
    probe.close()


FORGETFUL_CLIENT = """
import sys
from ohsn_common.bus import Bus, Inbox, zenoh_config
bus = Bus("forgetful", sys.argv[2], zenoh_config("local", [sys.argv[1]]))
bus.subscribe(["%s/anything" % sys.argv[2]], Inbox(depth=10))
bus.watch_alive(["router"], lambda s, up: None)
print("subscribed", flush=True)
sys.stdin.readline()  # ends without bus.close()
"""


def test_a_program_that_never_closes_its_session_still_exits(tmp_path):
    """Zenoh runs subscriber callbacks in non-daemon threads: an unclosed session once held a
    failed test's interpreter (and CI) forever after its router had shut down."""
    st = Stack(tmp_path, "forget")
    st.start("router")
    client = subprocess.Popen(
        [sys.executable, "-c", FORGETFUL_CLIENT, st.endpoint, st.robot_id],
        stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        assert client.stdout is not None and client.stdin is not None
        assert client.stdout.readline().strip() == "subscribed"
        st.close()  # the router shuts down first, gracefully
        client.stdin.write("\n")
        client.stdin.close()
        assert client.wait(20) == 0
    finally:
        if client.poll() is None:
            client.kill()
            client.wait()
