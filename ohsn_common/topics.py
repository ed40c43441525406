"""Every Zenoh key of OHSN, once: `ohsn/<robot_id>/<topic>`."""

from __future__ import annotations

import re
from dataclasses import dataclass

from ohsn_common import messages as m
from ohsn_common.errors import ConfigError

ROBOT_ID = re.compile(r"^[A-Za-z0-9_-]{1,32}$")


@dataclass(frozen=True)
class Topic:
    topic: str
    schema: m.Schema
    publisher: str
    doc: str
    subscribers: tuple[str, ...] = (
        "recorder",
    )  # the services that read it (the docs, `ohsn fuzz`)


STAGES = ("coop_inference", "horizon_policy", "mpc", "recorder")
SOURCES = "sim_source or ros2_bridge"  # the robot's source: one of them runs
TRACKS = Topic(
    "perception/tracks", m.TRACKS, SOURCES, "tracked people, once per perception cycle", STAGES
)
ODOM = Topic("state/odom", m.ODOMETRY, SOURCES, "robot odometry, with every Tracks message", STAGES)
GOAL = Topic("goal", m.GOAL, f"{SOURCES} / operator", "navigation goal (re-sent every cycle)",
             ("horizon_policy", "mpc", "recorder"))  # fmt: skip
COOP = Topic("coop/probs", m.COOP_PROBS, "coop_inference", "Stage I output for a Tracks message",
             ("horizon_policy", "mpc", "recorder"))  # fmt: skip
HORIZON = Topic("horizon/h", m.HORIZON, "horizon_policy", "Stage II output for a Tracks message",
                ("mpc", "recorder"))  # fmt: skip
CMD_VEL = Topic("control/cmd_vel", m.VELOCITY_CMD, "mpc", "the command the base must execute",
                ("sim_source", "ros2_bridge", "recorder"))  # fmt: skip
PLAN = Topic("mpc/plan", m.MPC_PLAN, "mpc", "the MPC's plan, solver report and mode",
             ("sim_source", "recorder"))  # fmt: skip
TRUTH = Topic("sim/truth", m.SIM_TRUTH, "sim_source", "hidden simulator state")
EPISODE = Topic("sim/episode", m.EPISODE, "sim_source", "episode start / end / done")
MAP = Topic(
    "map/walls",
    m.MAP,
    "sim_source",
    "the static walls near the robot (docs/maps.md); "
    "re-sent when the robot moves half the window's radius, and once a second",
    ("mpc", "recorder"),
)
ROUTE = Topic("route", m.ROUTE, "ros2_bridge (Nav2's Path) / operator",
              "a global route to the goal (docs/protocol.md, Routes)", ("mpc", "recorder"))  # fmt: skip
HEALTH = Topic("health/*", m.HEARTBEAT, "every service", "heartbeat of service `*`, 2 Hz",
               ("mpc (of coop_inference, horizon_policy)", "horizon_policy (of coop_inference)",
                "recorder"))  # fmt: skip

TOPICS = (TRACKS, ODOM, GOAL, COOP, HORIZON, CMD_VEL, PLAN, TRUTH, EPISODE, MAP, ROUTE, HEALTH)
BY_TOPIC = {t.topic: t for t in TOPICS}
# What moves a robot: `ohsn replay` leaves these out unless asked (and never beside a live MPC).
CONTROL = (CMD_VEL, GOAL, PLAN)


class RobotIdError(ConfigError, ValueError):
    """A user's mistake (one line, exit 2) that code calling with a bad id may catch as ValueError."""


def check_robot_id(robot_id: str) -> str:
    if not ROBOT_ID.match(robot_id):
        raise RobotIdError(f"robot id {robot_id!r} must match [A-Za-z0-9_-]{{1,32}}")
    return robot_id


def key(robot_id: str, topic: Topic | str) -> str:
    name = topic.topic if isinstance(topic, Topic) else topic
    return f"ohsn/{check_robot_id(robot_id)}/{name}"


def health_key(robot_id: str, service: str) -> str:
    return key(robot_id, f"health/{service}")


def alive_key(robot_id: str, service: str) -> str:
    return key(robot_id, f"alive/{service}")


def all_keys(robot_id: str) -> str:
    return f"ohsn/{check_robot_id(robot_id)}/**"


def topic_of(robot_id: str, key_expr: str) -> Topic | None:
    """The Topic a concrete key belongs to (health/<service> maps to HEALTH)."""
    prefix = f"ohsn/{robot_id}/"
    if not key_expr.startswith(prefix):
        return None
    rest = key_expr[len(prefix) :]
    if rest.startswith("health/"):
        return HEALTH
    return BY_TOPIC.get(rest)
