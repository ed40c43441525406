"""Every wire schema of OHSN, once: the limits, the fields of each message and their ranges,
the heartbeat counters. The codec that enforces them is ohsn_common/messages.py (which also
re-exports all of this, so `messages.TRACKS` is the usual spelling); docs/protocol.md is
generated from these tables (`python -m services.protocol_doc`), so it cannot drift from them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

from ohsn_common.sim.config import RobotConfig

MAX_PAYLOAD_BYTES = 1 << 20  # 1 MiB: the largest message any OHSN topic may carry
MAX_DEPTH = 4  # nested containers: message map > body > array map > shape list
MAX_OBJECTS = 1024  # msgpack objects in one message (a Heartbeat with 64 counters has ~150)
MAX_PEOPLE = 512  # n: tracked people per message
MAX_PLAN = 64  # h + 1: planned states per plan
MAX_STR = 128
MAX_MAP = 64
MAX_SEGMENTS = 4096  # m: wall segments per Map message (128 KiB of coordinates)
MAX_ROUTE = 1024  # k: points per Route message (a 100 m route at 0.1 m)
MAP_ID_CHARS = 16  # hex digits of a map's content hash

# Physically plausible ranges (a value outside is a bug or an attack, never data).
T_MAX_S = 4.0e9  # s: Unix times (ROS stamps) until 2096 and any simulated time; in ns it fits int64
POS_MAX_M = 1.0e5  # m: |x|, |y| of anything in the world frame (100 km)
SPEED_MAX = 20.0  # m/s: measured speeds of people and of the robot (a sprinter runs ~12 m/s)
TURN_MAX = 20.0  # rad/s: measured turn rates
ANGLE_MAX = 100.0  # rad: headings (any representation, wrapped or not)
SEQ_MAX = 2**63 - 1
GOAL_TTL_MAX_S = 600.0  # s: the longest a goal may stay valid after its stamp
GOAL_MAX_SKEW_S = 1.0  # s: a goal stamped further in the future than this is refused
_ROBOT = RobotConfig()  # the robot's physical limits bound every command on the wire

DTYPES = {"f8": "<f8", "i8": "<i8", "b1": "|b1"}


class DecodeError(ValueError):
    """A malformed, hostile or unknown message; the text says what was wrong.

    The text never quotes the offending value (it may be huge, deeply nested or
    full of control characters): it names the field and the rule instead.
    """


@dataclass(frozen=True)
class Field:
    name: str
    kind: str  # float | int | str | bool | array | map
    unit: str
    doc: str
    dtype: str = ""  # arrays: f8 | i8 | b1
    shape: tuple[str | int, ...] = ()  # arrays: symbolic ("n") or fixed sizes
    lo: float = -math.inf  # numbers (and float arrays): inclusive range
    hi: float = math.inf
    choices: tuple[str, ...] = ()  # str: allowed values (empty = any, up to MAX_STR)


@dataclass(frozen=True)
class Schema:
    name: str
    version: int
    doc: str
    fields: tuple[Field, ...]
    dims: dict[str, int] = field(default_factory=dict)  # symbolic dimension -> cap

    @property
    def id(self) -> str:
        return f"ohsn.{self.name}/{self.version}"


def _f(name, unit, doc, lo=-math.inf, hi=math.inf) -> Field:
    return Field(name, "float", unit, doc, lo=lo, hi=hi)


def _i(name, unit, doc, lo=-(2**62), hi=2**62) -> Field:
    return Field(name, "int", unit, doc, lo=lo, hi=hi)


def _a(name, dtype, shape, unit, doc, lo=-math.inf, hi=math.inf) -> Field:
    return Field(name, "array", unit, doc, dtype=dtype, shape=shape, lo=lo, hi=hi)


def _pos(name, doc) -> Field:
    return _f(name, "m", doc, -POS_MAX_M, POS_MAX_M)


T = _f("t", "s", "simulation or tracker time of the data this message is about", 0.0, T_MAX_S)
SEQ_OF = _i(
    "tracks_seq", "", "header.seq of the Tracks message this answers (-1: none)", -1, SEQ_MAX
)
MODES = ("nominal", "coop_stale", "horizon_stale", "coop_and_horizon_stale", "stopped", "fallback")

SCHEMAS: dict[str, Schema] = {}


def _register(s: Schema) -> Schema:
    SCHEMAS[s.id] = s
    return s


TRACKS = _register(Schema("Tracks", 1, "People the robot currently sees (world frame).", (
    T,
    _a("ids", "i8", ("n",), "", "stable track id per person"),
    _a("pos", "f8", ("n", 2), "m", "position x, y", -POS_MAX_M, POS_MAX_M),
    _a("vel", "f8", ("n", 2), "m/s", "velocity vx, vy", -SPEED_MAX, SPEED_MAX),
), {"n": MAX_PEOPLE}))  # fmt: skip

ODOMETRY = _register(Schema("Odometry", 1, "Robot pose and the velocity it is moving with.", (
    T,
    _pos("x", "position x"),
    _pos("y", "position y"),
    _f("theta", "rad", "heading, counter-clockwise from +x", -ANGLE_MAX, ANGLE_MAX),
    _f("v", "m/s", "forward speed", -SPEED_MAX, SPEED_MAX),
    _f("omega", "rad/s", "turn rate", -TURN_MAX, TURN_MAX),
)))  # fmt: skip

GOAL = _register(Schema("Goal", 2, "Where the robot should go (world frame), and for how long.", (
    _pos("x", "goal x"),
    _pos("y", "goal y"),
    _f("ttl_s", "s", "the goal expires ttl_s after header.stamp_ns (see Goals below)",
       0.05, GOAL_TTL_MAX_S),
)))  # fmt: skip

COOP_PROBS = _register(Schema("CoopProbs", 1, "Stage I: P(cooperative) per track.", (
    T, SEQ_OF,
    _a("ids", "i8", ("n",), "", "track ids, as in the Tracks message answered"),
    _a("p", "f8", ("n",), "", "probability that the person yields to the robot", lo=0.0, hi=1.0),
), {"n": MAX_PEOPLE}))  # fmt: skip

HORIZON = _register(Schema("Horizon", 1, "Stage II: the MPC prediction horizon to use.", (
    T, SEQ_OF,
    _i("h", "steps", "horizon in control steps (0.25 s each)", lo=1, hi=MAX_PLAN - 1),
)))  # fmt: skip

VELOCITY_CMD = _register(Schema("VelocityCmd", 1, "Unicycle command for the robot base.", (
    T, SEQ_OF,
    _f("v", "m/s", "forward speed (the robot's limits)", _ROBOT.v_min, _ROBOT.v_max),
    _f("omega", "rad/s", "turn rate (the robot's limits)", -_ROBOT.omega_max, _ROBOT.omega_max),
    Field("mode", "str", "", "which inputs the MPC trusted (see MpcPlan.mode)", choices=MODES),
)))  # fmt: skip

MPC_PLAN = _register(Schema("MpcPlan", 1, "Stage III: the planned trajectory and solver report.", (
    T, SEQ_OF,
    _a("plan", "f8", ("k", 3), "m, m, rad", "predicted x, y, theta; row 0 is now",
       -POS_MAX_M, POS_MAX_M),
    _i("h", "steps", "horizon used", lo=0, hi=MAX_PLAN - 1),
    _f("solve_ms", "ms", "build + solve time of this step", 0.0, 1.0e6),
    Field("ok", "bool", "", "the QP was solved (false: fallback plan)"),
    Field("fallback", "str", "", "'' | shifted_plan | brake | invalid_input | stale_inputs",
          choices=("", "shifted_plan", "brake", "invalid_input", "stale_inputs")),
    Field("mode", "str", "", "nominal | coop_stale (everyone non-cooperative) | horizon_stale "
          "(default horizon) | coop_and_horizon_stale | stopped (tracks, odometry or goal "
          "missing or stale) | fallback (solver failed, or a step error: braking)",
          choices=MODES),
), {"k": MAX_PLAN}))  # fmt: skip

HEARTBEAT = _register(Schema("Heartbeat", 1, "Service health, twice a second.", (
    Field("service", "str", "", "service name; equals the `*` of its key health/*"),
    Field("state", "str", "", "starting | running | degraded | stopping",
          choices=("starting", "running", "degraded", "stopping")),
    Field("counters", "map", "", "str -> int since the service started (see Counters below)"),
)))  # fmt: skip

EPISODE = _register(Schema("EpisodeEvent", 1, "Simulator episode start / end with its outcome.", (
    T,
    Field("event", "str", "", "start | end | done (no more episodes)", choices=("start", "end", "done")),
    Field("scenario", "str", "", "scenario name"),
    _i("seed", "", "base seed"),
    _i("index", "", "episode index", lo=0),
    Field("outcome", "str", "", "'' while running | success | collision (a person) | "
          "wall_collision | timeout", choices=("", "success", "collision", "wall_collision", "timeout")),
    Field("metrics", "map", "", "str -> number: time_s, path_length_m, steps, ..."),
)))  # fmt: skip

SIM_TRUTH = _register(Schema("SimTruth", 1, "Hidden simulator state, for recording and evaluation only.", (
    T,
    _a("ids", "i8", ("n",), "", "every human's id"),
    _a("pos", "f8", ("n", 2), "m", "true positions", -POS_MAX_M, POS_MAX_M),
    _a("vel", "f8", ("n", 2), "m/s", "true velocities", -SPEED_MAX, SPEED_MAX),
    _a("cooperative", "b1", ("n",), "", "true cooperation flags"),
    _a("present", "b1", ("n",), "", "in the scene (recorded scenes)"),
), {"n": MAX_PEOPLE}))  # fmt: skip

MAP = _register(Schema("Map", 1, "Static walls near the robot (world frame): every wall segment "
    "of map `map_id` that comes closer than `radius` to (`cx`, `cy`). Sent when the robot has "
    "moved `radius` / 2 from the centre (a fresh window around it) and otherwise once a second "
    "(a late joiner has it within a second); a map that fits one message is sent whole, "
    "`complete`. No walls (the open plane): `segments` is empty. See docs/maps.md.", (
    T,
    Field("map_id", "str", "", f"the whole map's content hash ({MAP_ID_CHARS} hex digits of "
          "the sha256 of its segments): another id is another world"),
    _pos("cx", "window centre x (where the robot was when the window was cut)"),
    _pos("cy", "window centre y"),
    _f("radius", "m", f"every segment nearer the centre than this is here; smaller than asked "
       f"when more than {MAX_SEGMENTS} segments would be (the window shrinks to fit)",
       0.0, POS_MAX_M),
    Field("complete", "bool", "", "the message holds every segment of the map"),
    _a("segments", "f8", ("m", 4), "m", "x0, y0, x1, y1 of each wall edge", -POS_MAX_M, POS_MAX_M),
), {"m": MAX_SEGMENTS}))  # fmt: skip

ROUTE = _register(Schema("Route", 1, "A global route to the goal (world frame), e.g. Nav2's "
    "planner's Path: the MPC heads for a point a look-ahead along it instead of along its own "
    "route on the map. Valid like a goal (see Goals) and only while its last point is within "
    "0.5 m of the current goal; otherwise the MPC plans its own route. See Routes.", (
    _a("points", "f8", ("k", 2), "m", "x, y of each point, from near the robot to the goal (k >= 2)",
       -POS_MAX_M, POS_MAX_M),
    _f("ttl_s", "s", "the route expires ttl_s after header.stamp_ns (as a goal)", 0.05,
       GOAL_TTL_MAX_S),
), {"k": MAX_ROUTE}))  # fmt: skip

# Heartbeat counters: one name, one meaning, for every service (a service sends those it uses).
COUNTERS: dict[str, str] = {
    "received": "messages decoded and accepted",
    "rejected": "messages dropped because they broke a rule of this document (malformed, "
    "unknown schema or version, wrong type, shape, range, size; a heartbeat whose `service` "
    "differs from its key)",
    "out_of_window": "well-formed messages dropped because they fit no window (see Pairing): a "
    "`tracks_seq` far from the Tracks this service has seen, Odometry that no Tracks paired "
    "with, an expired goal or one stamped in the future, a command or plan for a Tracks this "
    "service did not send (or, at the ROS 2 bridge, sent too long ago)",
    "inbox_dropped": "messages dropped unread because they came faster than the service reads "
    "(at most 256 per key and 16 MiB queued, each message counting its payload + 256 B; the "
    "recorder: 4096 per key and 8 MiB; the oldest goes): `inbox_dropped_full` + "
    "`inbox_dropped_budget`",
    "inbox_dropped_full": "of `inbox_dropped`: the key's queue was full (its oldest went)",
    "inbox_dropped_budget": "of `inbox_dropped`: the byte budget was full (the recorder drops "
    "off the control path first: keys other than perception/tracks, state/odom, "
    "control/cmd_vel, mpc/plan and goal lose their oldest)",
    "inbox_dropped_control": "recorder: of `inbox_dropped`, messages on the control path "
    "(perception/tracks, state/odom, control/cmd_vel, mpc/plan, goal)",
    "step_errors": "inputs whose processing failed; each was answered with the safe output "
    "(everyone non-cooperative, the default horizon, a braking command)",
    "nonfinite_outputs": "outputs that came out non-finite and were replaced by the safe output",
    "publish_errors": "outputs that failed their own validation and were not sent",
    "unpaired_tracks": "Tracks dropped because their Odometry (same `t`) did not come within 1 s",
    "tracks_skipped": "realtime: older Tracks skipped for the newest one",
    "lockstep_gave_up": "lockstep: answers given up on (their peer died, restarted, answered a "
    "later Tracks, or stayed silent for the longest lockstep wait); the fallback was used",
    "resets": "times `t` ran backwards (a new episode): histories and warm starts were reset",
    "nonfinite_tracks": "track filter (coop_inference, horizon_policy, mpc): tracks with a "
    "non-finite position or velocity, refused (the person goes on as predicted)",
    "gated_tracks": "track filter: tracks refused as implausible under their own prediction "
    "(Mahalanobis gate; a 100 m jump, say); the person goes on as predicted",
    "restarted_tracks": "track filter: tracks started again where the tracker insisted "
    "(refused several times in a row)",
    "stale_tracks": "track filter: tracks in a Tracks message stamped at or before the last "
    "one taken; nothing changed",
    "published": "outputs published (coop_inference, horizon_policy)",
    "coop_stale": "horizon_policy: decisions made without a fresh CoopProbs",
    "commands": "mpc: commands published in answer to a Tracks message",
    "stops": "mpc: zero commands sent because tracks or odometry went stale",
    "map_rejected": "mpc: Map messages dropped as meaningless (a bad map_id, a partial window "
    "of no radius); the last good window stays",
    "stale_map": "mpc: zero commands sent because the latest Map window does not cover the walls "
    "within mpc.wall_reach of the robot, or because no Map came where one is required "
    "(mpc.map_required: a simulated world with walls, or a robot's profile)",
    "rehearsals": "mpc (realtime): steps run again on a twin planner just before the next "
    "Tracks was due, to have the caches warm for it; nothing was sent",
    "cmd_timeouts": "sim_source (lockstep): steps taken with a zero command because none came",
    "tracks": "ros2_bridge: Tracks published with their Odometry",
    "tracks_without_odom": "ros2_bridge: Tracks published without fresh odometry",
    "twists": "ros2_bridge: Twists sent to the base (fresh commands, clamped)",
    "clamped": "commands clamped to the robot's limits before they went out",
    "zero_twists": "ros2_bridge: zero Twists sent because no fresh command came for 0.45 s",
    "goals": "ros2_bridge: goals taken from the ROS goal topic (geometry_msgs/PoseStamped)",
    "routes": "ros2_bridge: routes taken from the ROS path topic (nav_msgs/Path, Nav2's planner), "
    "re-sent as Route messages",
    "maps": "ros2_bridge: new maps taken from the ROS map topic (nav_msgs/OccupancyGrid) and "
    "converted to walls (the same map again is not counted); mpc: Map messages taken (their "
    "walls near the robot are planned among)",
    "unknown_key": "ros2_bridge: samples on a key that is none of its ROS topics (also rejected)",
    "wrong_type": "ros2_bridge (rmw_zenoh): samples whose key has another type or type hash than "
    "the topic's (also rejected)",
    "bad_attachment": "ros2_bridge (rmw_zenoh): samples without rmw_zenoh's 33-byte attachment; "
    "sim_source as a ROS robot (`ohsn up ros2-sim`): cmd_vel samples without it (also rejected)",
    "wrong_frame": "ros2_bridge: people, odometry, goals or maps in a frame that is neither the "
    "odometry frame nor a configured fixed transform (also rejected)",
    "bad_cdr": "ros2_bridge, and sim_source as a ROS robot (its cmd_vel): payloads that are not "
    "valid CDR of the topic's type, or carry "
    "implausible values: a map whose size does not add up, too large (over 2^23 cells), not "
    "finite, out of range or without a free cell (also rejected)",
    "recorded": "recorder: messages written to the recording",
    "not_recorded": "recorder: undecodable payloads counted (as `rejected`) but not kept raw: "
    "those over 4 KiB, and all of them while the recorder is `degraded` (behind)",
    "view_errors": "recorder: messages kept raw whose viewer entities could not be drawn",
    "views_skipped": "recorder: messages kept raw whose viewer entities were not drawn because "
    "the recorder was `degraded` (behind): a topic is then drawn at most 20 times a second",
    "inbox_kb": "gauge: bytes waiting in the inbox, KiB (at most 16 MiB; the recorder's 8 MiB)",
    "rss_kb": "gauge: resident memory of the process, KiB (includes Zenoh's 16 MiB "
    "shared-memory pool once a message over 3 KiB went through on this host)",
    "uptime_s": "gauge: seconds since the service started",
}


@dataclass(frozen=True)
class Header:
    schema: str
    seq: int
    stamp_ns: int
    frame: str
    source: str


@dataclass(frozen=True)
class Message:
    header: Header
    body: dict[str, Any]

    def __getitem__(self, key: str) -> Any:
        return self.body[key]
