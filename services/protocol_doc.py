"""docs/protocol.md, generated from the schemas, topics and the services' own constants:
`python -m services.protocol_doc > docs/protocol.md`."""

from __future__ import annotations

import math
import sys

from ohsn_common import messages as m
from ohsn_common.sim.config import RobotConfig

ROBOT = RobotConfig()  # the limits the schemas enforce


def protocol_markdown() -> str:
    lines = [*_transport(), *_encoding(), *_schemas(), *_pairing(), *_timing(), *_goals()]
    return "\n".join([*lines, *_heartbeats()]) + "\n"


def _transport() -> list[str]:
    from ohsn_common import topics

    lines = [
        "# OHSN wire protocol",
        "",
        "Generated from `ohsn_common/schemas.py`, `ohsn_common/messages.py` and `ohsn_common/topics.py`, with the pairing and "
        "timing constants of the services (`python -m services.protocol_doc > docs/protocol.md`). "
        "Everything a client in another language needs: keys, encoding, limits, every schema with "
        "units and ranges, how messages pair, what stale input does, goal expiry, the heartbeat "
        "counters, and what a receiver does with a message that breaks a rule.",
        "",
        "## Transport and keys",
        "",
        "Eclipse Zenoh, put/subscribe. Every key is `ohsn/<robot_id>/<topic>`; `robot_id` matches "
        "`[A-Za-z0-9_-]{1,32}`. Liveliness tokens: `ohsn/<robot_id>/alive/<service>`, declared "
        "by each service once it listens; a service whose token is gone is dead.",
        "",
        "| topic | schema | published by | read by | meaning |",
        "|---|---|---|---|---|",
    ]
    for t in topics.TOPICS:
        subs = ", ".join(t.subscribers)
        lines.append(f"| `{t.topic}` | `{t.schema.id}` | {t.publisher} | {subs} | {t.doc} |")
    return lines


def _encoding() -> list[str]:
    return [
        "",
        "## Encoding",
        "",
        "Each payload is one [msgpack](https://msgpack.org) map with exactly two keys:",
        "",
        "```",
        '{"header": {"schema": "ohsn.Tracks/1", "seq": 42, "stamp_ns": 1733990400000000000,',
        '            "frame": "world", "source": "sim_source"},',
        ' "body":   {...fields of the schema...}}',
        "```",
        "",
        "- `schema`: `ohsn.<Name>/<version>`; a receiver rejects unknown names and versions, and a "
        "schema other than the key's.",
        "- `seq`: per publisher and key, increasing from 0 by one per message sent, in [0, 2^63 - 1]; "
        "it starts again at 0 when the publisher restarts. `stamp_ns`: sender wall clock, ns since "
        "the Unix epoch, in [0, 2^63 - 1].",
        "- `frame`: `world` (metres, x/y in the plane, angles counter-clockwise from +x). `source`: the sender's name.",
        "- numbers: floats as msgpack float64 (integers are accepted for floats), integers as msgpack ints; "
        f"strings UTF-8, at most {m.MAX_STR} characters; booleans as msgpack true/false.",
        '- arrays: a map `{"dtype": "<f8" | "<i8" | "|b1", "shape": [..], "bytes": <bin>}` with the raw '
        "little-endian, C-order data (booleans: bytes 0 or 1); a shared dimension (`n`, `k`) must agree "
        "across a message's arrays.",
        f"- maps: string keys, number or string values, at most {m.MAX_MAP} entries.",
        "",
        "## Limits (checked before anything else)",
        "",
        f"- a payload is at most {m.MAX_PAYLOAD_BYTES} bytes and exactly one msgpack object (no trailing bytes);",
        f"- at most {m.MAX_DEPTH} nested containers (message map > body > array map > shape list) and "
        f"{m.MAX_OBJECTS} msgpack objects in all; no container declares more than {m.MAX_OBJECTS} items;",
        "- msgpack extension types (including timestamps) are not used and are rejected;",
        f"- `n` (people) is at most {m.MAX_PEOPLE}, `k` (plan rows) at most {m.MAX_PLAN}, `m` (wall "
        f"segments) at most {m.MAX_SEGMENTS};",
        "- every float must be finite, every number within its range below (inclusive).",
        "",
        "Physical ranges: times `t` in [0, 4e9] s (Unix stamps until 2096, or simulated time); "
        f"positions within ±{m.POS_MAX_M:g} m; measured speeds within ±{m.SPEED_MAX:g} m/s and turn rates "
        f"±{m.TURN_MAX:g} rad/s; headings within ±{m.ANGLE_MAX:g} rad; commands within the robot's limits "
        f"(v in [{ROBOT.v_min:g}, {ROBOT.v_max:g}] m/s, |ω| ≤ {ROBOT.omega_max:g} rad/s). A message "
        "that breaks any rule is dropped and counted (`rejected`), never answered; the error never "
        "quotes the offending value.",
        "",
        "## Schemas",
    ]


def _schemas() -> list[str]:
    lines: list[str] = []
    for s in m.SCHEMAS.values():
        lines += [
            "",
            f"### `{s.id}`",
            "",
            s.doc,
            "",
            "| field | type | unit | range / values | meaning |",
            "|---|---|---|---|---|",
        ]
        for f in s.fields:
            if f.kind == "array":
                typ = f"array {m.DTYPES[f.dtype]} [{', '.join(map(str, f.shape))}]"
            else:
                typ = f.kind
            rng = ""
            if f.choices:
                rng = " \\| ".join(f"`{c}`" if c else "`''`" for c in f.choices)
            elif math.isfinite(f.lo) or math.isfinite(f.hi):
                rng = f"[{f.lo:g}, {f.hi:g}]"
            lines.append(f"| `{f.name}` | {typ} | {f.unit} | {rng} | {f.doc} |")
    return lines


# How the services pair, wait, fall back and count: the constants are the services' own.
def _pairing() -> list[str]:
    from services import pairing as pr
    from services.ros2_bridge.core import CMD_VEL_TIMEOUT_S
    from services.sim_source.loop import SENT_WINDOW

    return [
        "",
        "## Pairing",
        "",
        "Messages on different keys may overtake each other; receivers pair them by content (stamps "
        "and sequence numbers), never by which key's message came first. Every table a receiver "
        "keeps is keyed by values a peer chose, so each one is windowed and capped: what falls "
        "outside is dropped and counted (`out_of_window`).",
        "",
        "- **Tracks ↔ Odometry**: the same `t`, exactly. The source (the simulator or the ROS 2 "
        f"bridge) publishes the Odometry of a step just before its Tracks. A Tracks waits at most {pr.PAIR_WAIT_S:g} s for its Odometry "
        f"(then `unpaired_tracks`); at most {pr.MAX_PENDING} Tracks and {pr.ODOM_CAP} Odometry "
        "messages wait (beyond, the oldest arrival goes, counted). Each key's messages come in "
        "order, so pairs are made message by message in arrival order, and once a pair is made, "
        "the Tracks and Odometry that arrived before it can no longer pair and are dropped "
        "(`unpaired_tracks`, `out_of_window`); those that arrived after it stay, whatever their "
        "stamps (a new episode starts at `t` = 0 again, so a receiver's backlog may hold two "
        "steps stamped alike).",
        "- **CoopProbs / Horizon ↔ Tracks**: `tracks_seq` is the `header.seq` of the Tracks answered "
        "and `t` its `t`; both must match. An answer is kept only if `tracks_seq` is within "
        f"[c − {pr.BEHIND}, c + {pr.AHEAD}] of c = the newest Tracks paired or the newest Tracks "
        f"received (at most {pr.BEHIND + pr.AHEAD + 1} kept; before the first Tracks, any "
        "`tracks_seq`, still capped). A `tracks_seq` of 10^9 when the Tracks are at 1000 is "
        "dropped on arrival.",
        "- **VelocityCmd / MpcPlan ↔ Tracks**: the same fields. The simulator accepts a command only "
        f"if it answers one of the last {SENT_WINDOW} Tracks it sent (same seq and `t`); the ROS 2 "
        f"bridge only if it answers a Tracks it sent less than {CMD_VEL_TIMEOUT_S:g} s ago.",
        "- **Heartbeats**: a heartbeat counts only on the key of its own `service` "
        "(`health/<service>`); another is rejected.",
        "- A publisher that restarts starts again at `seq` 0: the windows follow the newest Tracks, "
        "and older rows are dropped. Time going backwards in paired Tracks means a new episode: "
        "histories and warm starts are reset (`resets`).",
        "- **Track filtering**: each consumer of Tracks (coop_inference, horizon_policy, mpc) "
        "filters them itself, with the same per-id Kalman filter and the profile's `[tracking]` "
        "parameters, so a Tracks message is a tracker's raw report: a person it stops reporting "
        "is still planned around for `coast_s` (the answers then carry that id too), a position "
        "or velocity far outside what the person's track predicts is refused "
        "(`gated_tracks`) until it repeats, and a Tracks stamped at or before the last one "
        "changes nothing (`stale_tracks`).",
    ]


def _timing() -> list[str]:
    from ohsn_common.interfaces.fallback import FallbackConfig
    from ohsn_common.mpc.config import MpcConfig
    from services import pairing as pr
    from services.sim_source.loop import LOCKSTEP_CMD_TIMEOUT_S

    fb, mc = FallbackConfig(), MpcConfig()
    return [
        "",
        "## Timing, stale input and fallbacks",
        "",
        "**Realtime** (a robot; `--clock realtime` in simulation): each stage answers only the newest "
        "pair (older ones are skipped, `tracks_skipped`). The MPC uses the newest accepted CoopProbs "
        f"and Horizon if they arrived at most {fb.coop_max_age_s:g} s / {fb.horizon_max_age_s:g} s "
        "ago and their sender is alive (liveliness) and not frozen (a heartbeat within "
        f"{pr.HEARTBEAT_TIMEOUT_S:g} s); otherwise it falls back: everyone non-cooperative "
        f"(P = 0) and/or the default horizon h = {mc.h_default} (`mode` says which). With no "
        f"Tracks + Odometry pair for {fb.tracks_max_age_s:g} s it stops the robot: a zero command "
        f"(`mode` = `stopped`) every {fb.period_s:g} s.",
        "",
        "**Lockstep** (simulation: the simulator waits for the robot): every pair is answered, in "
        "order, except the pairs whose Tracks reached Stage I before it declared its liveliness token "
        "(a restart's backlog, which no peer waits for): those only extend its histories. A stage "
        "waits for the answer to *this* Tracks from a peer only while that answer "
        "can still come: the peer is alive, not frozen, was already up when the Tracks arrived, has "
        f"not answered a later Tracks, and at most {pr.LOCKSTEP_WAIT_S:g} s; otherwise it answers "
        "with the fallback (`lockstep_gave_up`). The simulator steps when the command answering its "
        "Tracks arrives; with the MPC alive and no command after "
        f"{LOCKSTEP_CMD_TIMEOUT_S:g} s (a lost message) it steps with a zero command "
        "(`cmd_timeouts`); while the MPC is down it waits, and steps at once when the MPC comes back "
        "(it cannot have seen the Tracks sent before). So a lost message or a restarted peer costs "
        "one step and the run resumes within 1 s.",
        "",
        "**Safe outputs**: a service never dies on its input. A step that fails is logged "
        "(rate-limited), counted (`step_errors`) and answered: Stage I with P = 0 for every track, "
        f"Stage II with h = {mc.h_default}, the MPC with a zero command (`mode` = `fallback`, "
        "`MpcPlan.fallback` = `brake`). No service publishes a non-finite value: such an output is "
        "replaced by the same safe answer (`nonfinite_outputs`); an output that fails its own "
        "validation is not sent (`publish_errors`).",
    ]


def _goals() -> list[str]:
    from ohsn_common.maps.known import GIVEN_END_TOL_M
    from ohsn_common.mpc.config import MpcConfig
    from services.ros2_bridge.core import CMD_VEL_TIMEOUT_S, ZERO_PERIOD_S

    mc = MpcConfig()
    return [
        "",
        "## Goals",
        "",
        "A goal is valid from its `header.stamp_ns` until `stamp_ns + ttl_s`, judged by the "
        "receiver's wall clock; a goal stamped more than "
        f"{m.GOAL_MAX_SKEW_S:g} s in the future is refused. So hosts must keep their clocks "
        "synchronised (NTP) well within `ttl_s`. The newest valid goal is used; an expired or "
        "refused one counts as `out_of_window`. Without a valid goal the MPC stops the robot "
        f"(`mode` = `stopped`) and Stage II answers with h = {mc.h_default}. The simulator and the "
        "ROS 2 bridge (`--goal X Y`) re-send the goal every cycle with `ttl_s` = `--goal-ttl` "
        "(default 2 s); an operator's tool sets `ttl_s` to how long its goal should hold (at most "
        f"{m.GOAL_TTL_MAX_S:g} s). A goal from a previous run, or replayed from a recording, has "
        "expired and never moves the robot.",
        "",
        "## Routes",
        "",
        "A `Route` (the ROS 2 bridge's translation of Nav2's `nav_msgs/msg/Path`, re-sent with "
        "every Tracks as the goal is) is valid exactly as a goal is: from `header.stamp_ns` for "
        "`ttl_s`, refused when stamped more than "
        f"{m.GOAL_MAX_SKEW_S:g} s in the future (`out_of_window`); one of fewer than 2 points "
        "counts as `rejected`. The newest valid route is used, and only while its last point lies "
        f"within {GIVEN_END_TOL_M:g} m of the current goal: the MPC then heads for the point "
        f"{mc.route_lookahead:g} m along it (never cutting a corner of the walls it knows) instead "
        "of along its own shortest route on the map. A route for another goal, an expired one, or "
        "none: the MPC routes itself. A route never moves the robot without a valid goal.",
        "",
        "## Commands at the last hop",
        "",
        "`VelocityCmd` carries only values within the robot's limits (its schema range); the MPC "
        "clamps what its solver returns and brakes on a non-finite result (`clamped`, "
        "`nonfinite_outputs`). The ROS 2 bridge clamps every Twist to the same limits, forwards "
        "only fresh commands (see Pairing), and when no fresh command came for "
        f"{CMD_VEL_TIMEOUT_S:g} s it sends a zero Twist, repeated every {ZERO_PERIOD_S:g} s "
        "(`zero_twists`), so the base has zero within 0.5 s (like diff_drive_controller's "
        "`cmd_vel_timeout`); and zero when it exits. `ohsn replay` never republishes "
        "`control/cmd_vel`, `goal` or `mpc/plan` unless given `--control`, and refuses that while "
        "a liveliness token `alive/mpc` exists on the robot id (it looks before it starts and "
        "keeps watching; it stops when an MPC appears).",
    ]


def _heartbeats() -> list[str]:
    lines = [
        "",
        "## Heartbeats",
        "",
        "Every service publishes `health/<service>` twice a second. `state`: `starting`, `running`, "
        "`degraded` (the MPC in a fallback mode; the recorder while it is behind: it drops and "
        "counts by reason, the control path last), `stopping` (the last one). `counters` hold counts "
        "since the service started (they restart at 0 with it, as `uptime_s` does) and a few "
        "gauges; a service sends the ones it uses:",
        "",
        "| counter | meaning |",
        "|---|---|",
    ]
    lines += [f"| `{k}` | {v} |" for k, v in m.COUNTERS.items()]
    lines += [
        "",
        "## Recordings",
        "",
        "The recorder keeps every message under `ohsn/<robot_id>/**` in a rerun recording: the raw "
        "payload of everything that decodes, and of undecodable payloads up to 4 KiB (larger ones "
        "are counted as `not_recorded`). A restarted recorder never truncates: given `<run>.rrd` "
        "that exists, it writes the next segment `<run>.1.rrd`, `<run>.2.rrd`, ..., and it moves on "
        "to the next segment every 10 minutes, 200 000 messages or 8 MB of rerun's in-memory index "
        "of the file (~2.6 KiB a drawn row: about every 1-2 minutes in a simulated run; bounded "
        "memory). A segment whose "
        "recorder was killed is repaired (complete chunks kept, the file passes `rerun rrd verify`) "
        "by the next recorder, after it already records; data reaches the file every 0.25 s, so a "
        "crash loses at most about a second. Every segment starts with the viewer layout "
        "(`ohsn_common/recording_view.py`) and has two timelines: `wall_time` (arrival) and "
        "`sim_time` (the messages' `t`, each simulated episode placed after the one before); only "
        "`wall_time` orders the raw payloads. A restarted simulator continues after the episodes its "
        "results file already holds (episode numbering resumes; the episode cut by the crash is run "
        "again from its start).",
        "",
        "Under load the recorder's memory stays bounded whatever the arrival rate "
        "(`ohsn_common/recording_load.py`): it queues at most 8 MiB (each message counting its "
        "payload + 256 B) and takes 1 MiB at a time, the control path (`perception/tracks`, "
        "`state/odom`, `control/cmd_vel`, `mpc/plan`, `goal`) first, waiting for each batch to "
        "reach the file before the next. When the budget is full, other keys lose their oldest "
        "first. While it is behind its state is `degraded`: undecodable payloads are counted but "
        "not kept raw, and a topic's viewer entities are drawn at most 20 times a second (the raw "
        "payload of every message it takes is still kept). What it drops is counted by reason "
        "(`inbox_dropped_full`, `inbox_dropped_budget`, `inbox_dropped_control`, `not_recorded`).",
    ]
    return lines


if __name__ == "__main__":
    sys.stdout.write(protocol_markdown())
