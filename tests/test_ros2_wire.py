"""The [ros2] table, rmw_zenoh's keys, hashes, attachment and graph tokens, and what the
bridge's link accepts (pure: no Zenoh session)."""

from pathlib import Path

import pytest

from ohsn_common.dataconf import from_dict
from ohsn_common.errors import ConfigError
from ohsn_common.params import ServiceParams, params_from
from ohsn_common.ros2 import types, wire
from ohsn_common.ros2.config import PEOPLE_TYPES, FixedFrame, Ros2Config
from ohsn_common.ros2.trackers import ADAPTERS
from ohsn_common.ros2.wire import Rejected
from services.ros2_bridge.link import Link

# Published RIHS01 hashes (../shared/references/ros2-zenoh.md, from rosbags' stores and the
# rmw_zenoh keys of a live system): copied here so that the test stands without that file.
PUBLISHED = {
    "geometry_msgs/msg/Twist": "RIHS01_9c45bf16fe0983d80e3cfe750d6835843d265a9a6c46bd2e609fcddde6fb8d2a",
    "geometry_msgs/msg/TwistStamped": "RIHS01_5f0fcd4f81d5d06ad9b4c4c63e3ea51b82d6ae4d0558f1d475229b1121db6f64",
    "nav_msgs/msg/Odometry": "RIHS01_3cc97dc7fb7502f8714462c526d369e35b603cfc34d946e3f2eda2766dfec6e0",
    "geometry_msgs/msg/PoseArray": "RIHS01_af0cc36d190e104d546d168d6b39df04fa4b4ccecf59cb4c9ed328d3d5004aa0",
}  # fmt: skip
REFERENCES = Path("/work/shared/references/ros2-zenoh.md")


@pytest.mark.parametrize("distro", ["jazzy", "kilted"])
def test_hashes_of_the_types_we_use_are_the_published_ones(distro):
    for name, h in PUBLISHED.items():
        assert types.type_hash(name, distro) == h
    assert types.type_hash("nav_msgs/msg/Odometry", "humble") == wire.NO_HASH
    if REFERENCES.exists():  # and the copy above is the file's
        text = REFERENCES.read_text()
        assert all(f"| {n} | {h} |" in text for n, h in PUBLISHED.items())


def test_every_type_we_use_has_a_hash_and_agrees_across_stores():
    used = [*PEOPLE_TYPES, types.GOAL, *types.CMD.values(), types.ODOM, types.MAP]
    for name in used:
        h = types.type_hash(name, "jazzy")
        assert h.startswith("RIHS01_") and len(h) == 7 + 64
        assert h == types.type_hash(name, "kilted")
        assert types.typestore("humble").hash_rihs01(name) == h  # the definitions are the same
    assert set(ADAPTERS) == set(PEOPLE_TYPES)


def test_keys_and_attachment_layout():
    key = wire.data_key(3, "robot1/cmd_vel", "geometry_msgs/msg/TwistStamped", "RIHS01_ab")
    assert key == "3/robot1/cmd_vel/geometry_msgs::msg::dds_::TwistStamped_/RIHS01_ab"
    assert wire.split_key(key, 3, "robot1/cmd_vel") == (
        "geometry_msgs::msg::dds_::TwistStamped_",
        "RIHS01_ab",
    )
    assert wire.split_key(key, 4, "robot1/cmd_vel") is None
    w = wire.Writer()
    a1, a2 = w.next(t_ns=123), w.next(t_ns=456)
    assert len(a1) == 33 and a1[16] == 0x10 and a1[17:] == w.gid
    assert wire.unpack_attachment(a1) == (1, 123, w.gid)  # the sequence starts at 1
    assert wire.unpack_attachment(a2)[:2] == (2, 456)
    assert wire.Writer().gid != w.gid  # random per publisher
    for bad in (None, b"", a1[:-1], a1 + b"\0", a1[:16] + b"\x0f" + a1[17:]):
        with pytest.raises(ValueError):
            wire.unpack_attachment(bad)


def test_config_is_strict_and_round_trips_through_params():
    with pytest.raises(ConfigError, match=r"ros2\.transport"):
        params_from({"ros2": {"transport": "dds"}}, "p")
    with pytest.raises(ConfigError, match=r"ros2\.cmd_typ"):
        params_from({"ros2": {"cmd_typ": "Twist"}}, "p")
    with pytest.raises(ConfigError, match="people_type"):
        params_from({"ros2": {"people_type": "my_msgs/msg/Crowd"}}, "p")
    with pytest.raises(ConfigError, match="domain_id"):
        params_from({"ros2": {"domain_id": 300}}, "p")
    with pytest.raises(ConfigError, match="fixed_frames"):
        params_from({"ros2": {"fixed_frames": [{"frame": "odom"}]}}, "p")
    p = params_from(
        {"ros2": {"transport": "rmw_zenoh", "fixed_frames": [{"frame": "laser", "parent": "base",
                                                             "x": 0.2, "yaw": 3.14}]}},
        "p",
    )  # fmt: skip
    assert p.ros2.fixed_frames == (FixedFrame("laser", "base", 0.2, 0.0, 3.14),)
    import tomllib

    from ohsn_common.params import dumps

    assert params_from(tomllib.loads(dumps(p)), "again") == p
    assert ServiceParams().ros2 == from_dict(Ros2Config, {})


def test_topic_names_resolve_like_ros():
    c = Ros2Config(namespace="/robot1")
    assert (c.fq("odom"), c.fq("/goal_pose"), Ros2Config().fq("cmd_vel")) == (
        "robot1/odom",
        "goal_pose",
        "cmd_vel",
    )


def test_bridge_link_is_the_ros_name_without_attachment():
    link = Link(Ros2Config(namespace="robotA"))
    assert link.subscriptions() == [
        "robotA/odom",
        "robotA/people",
        "robotA/goal_pose",
        "robotA/plan",
    ]
    assert link.classify("robotA/people", None).role == "people"
    assert link.out() == ("robotA/cmd_vel", None)
    assert link.tokens("zid") == []
    with pytest.raises(Rejected) as e:
        link.classify("robotA/other", None)
    assert e.value.reason == "unknown_key"


def test_rmw_link_checks_type_hash_and_attachment():
    cfg = Ros2Config(transport="rmw_zenoh", domain_id=7, cmd_type="TwistStamped")
    link = Link(cfg)
    assert link.subscriptions()[0] == "7/odom/*/*"
    odom_key = wire.data_key(7, "odom", types.ODOM, PUBLISHED[types.ODOM])
    att = wire.Writer().next()
    assert link.classify(odom_key, att).role == "odom"
    cases = {
        "bad_attachment": (odom_key, None),
        "wrong_type": (odom_key.replace("RIHS01_3c", "RIHS01_00"), att),
        "unknown_key": ("8/odom/x/y", att),
    }
    for reason, (key, a) in cases.items():
        with pytest.raises(Rejected) as e:
            link.classify(key, a)
        assert e.value.reason == reason
    humble = Link(Ros2Config(transport="rmw_zenoh", distro="humble"))
    assert humble.classify(wire.data_key(0, "odom", types.ODOM, wire.NO_HASH), att).role == "odom"
    key, a1 = link.out()
    _, a2 = link.out()
    assert (
        key
        == "7/cmd_vel/geometry_msgs::msg::dds_::TwistStamped_/"
        + PUBLISHED[types.CMD["TwistStamped"]]
    )
    assert wire.unpack_attachment(a1)[0] == 1 and wire.unpack_attachment(a2)[0] == 2


def test_graph_tokens_name_our_node_and_endpoints():
    link = Link(Ros2Config(transport="rmw_zenoh", namespace="/robot1", domain_id=2))
    node, *ends = link.tokens("aabbcc")
    assert node == "@ros2_lv/2/aabbcc/0/0/NN/%/%robot1/ohsn_bridge"
    assert len(ends) == 6  # odom, people, goal, map, path in; cmd_vel out
    sub = ends[0].split("/")
    assert sub[5] == "MS" and sub[9:12] == ["%robot1%odom", "nav_msgs::msg::dds_::Odometry_",
                                            PUBLISHED[types.ODOM]]  # fmt: skip
    assert ends[-1].split("/")[5] == "MP" and "%robot1%cmd_vel" in ends[-1]
    assert len({e.split("/")[4] for e in ends}) == 6  # one entity id each


def test_a_profile_carries_the_table_to_the_bridge_only(tmp_path):
    from ohsn_common.launch.launcher import load_profile
    from tests.test_launcher import commands, flag

    robot = (Path(__file__).resolve().parents[1] / "deploy" / "profiles" / "robot.toml").read_text()
    prof = tmp_path / "rosbot.toml"
    prof.write_text(robot + '\n[ros2]\ntransport = "rmw_zenoh"\ncmd_type = "TwistStamped"\n'
                    'fixed_frames = [{frame = "laser", parent = "base", x = 0.1}]\n')  # fmt: skip
    p = load_profile(str(prof))
    assert p.params.ros2.transport == "rmw_zenoh" and p.params.ros2.fixed_frames[0].x == 0.1
    cmds = commands(str(prof), tmp_path, params=tmp_path / "params.toml")
    assert flag(cmds["ros2_bridge"], "--params") == [str(tmp_path / "params.toml")]
    assert "--params" not in cmds["recorder"]
    prof.write_text(robot + '\n[ros2]\ncmd_type = "Twst"\n')
    with pytest.raises(ConfigError, match=r"ros2\.cmd_type: must be one of"):
        load_profile(str(prof))
