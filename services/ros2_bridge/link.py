"""Which keys carry which ROS topic, for the profile's transport, and what a sample must
have to be taken: pure (the service's main does the Zenoh calls).

bridge: the key is the ROS name (zenoh-bridge-ros2dds), a sample needs nothing more.
rmw_zenoh: the key carries the domain, the type and its hash; we listen to every type and
hash on the topic, so that a sample of a wrong type or hash is seen, rejected and counted,
and a sample without rmw_zenoh's attachment is rejected and counted too.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from ohsn_common.ros2 import types, wire
from ohsn_common.ros2.config import Ros2Config
from ohsn_common.ros2.wire import Rejected


@dataclass(frozen=True)
class Topic:
    role: str  # "odom", "people", "goal", "map", "path", "cmd"
    fq: str  # the fully qualified name without its leading slash
    ros_type: str
    type_hash: str


@dataclass
class Link:
    cfg: Ros2Config
    writer: wire.Writer = field(default_factory=wire.Writer)

    def __post_init__(self) -> None:
        c = self.cfg
        roles = [("odom", c.odom_topic, types.ODOM), ("people", c.people_topic, c.people_type)]
        if c.goal_topic:
            roles.append(("goal", c.goal_topic, types.GOAL))
        if c.map_topic:
            roles.append(("map", c.map_topic, types.MAP))
        if c.path_topic:
            roles.append(("path", c.path_topic, types.PATH))
        self.inputs = [self._topic(*r) for r in roles]
        self.map = next((t for t in self.inputs if t.role == "map"), None)
        self.cmd = self._topic("cmd", c.cmd_vel_topic, types.CMD[c.cmd_type])

    def _topic(self, role: str, name: str, ros_type: str) -> Topic:
        return Topic(role, self.cfg.fq(name), ros_type, types.type_hash(ros_type, self.cfg.distro))

    @property
    def rmw(self) -> bool:
        return self.cfg.transport == "rmw_zenoh"

    def _key(self, t: Topic) -> str:
        return wire.data_pattern(self.cfg.domain_id, t.fq) if self.rmw else t.fq

    def subscriptions(self) -> list[str]:
        """The streaming inputs (the map has its own subscription: `map_subscription`)."""
        return [self._key(t) for t in self.inputs if t.role != "map"]

    def map_subscription(self) -> tuple[str, str | None] | None:
        """(key expression, cache selector) of the map topic, None without one.

        A ROS map is latched (transient local): published once, kept for late joiners. On
        rmw_zenoh the publisher is a zenoh-ext AdvancedPublisher with a cache, so the key
        expression is subscribed with history (Bus.subscribe_history): no selector. Through
        zenoh-bridge-ros2dds the bridge keeps a transient-local writer's samples in a
        PublicationCache that answers on `@ros2_pub_cache/<bridge id>/<key>`: the selector,
        asked once at start (besides, the bridge creates its DDS reader when our subscriber
        appears, and DDS hands that new reader the latched map, live)."""
        if self.map is None:
            return None
        if self.rmw:
            return self._key(self.map), None
        return self.map.fq, f"{wire.BRIDGE_CACHE}/*/{self.map.fq}"

    def classify(self, key: str, attachment: bytes | None) -> Topic:
        """The input topic a sample is on; Rejected if it must not be decoded."""
        if not self.rmw:
            for t in self.inputs:
                if key == t.fq:
                    return t
            raise Rejected("unknown_key", f"no ROS topic on key {key}")
        for t in self.inputs:
            parts = wire.split_key(key, self.cfg.domain_id, t.fq)
            if parts is None:
                continue
            if parts != (wire.dds_type(t.ros_type), t.type_hash):
                raise Rejected("wrong_type", f"{key}: expected {wire.dds_type(t.ros_type)}/"
                               f"{t.type_hash}")  # fmt: skip
            try:
                wire.unpack_attachment(attachment)
            except ValueError as exc:
                raise Rejected("bad_attachment", f"{key}: {exc}") from None
            return t
        raise Rejected("unknown_key", f"no ROS topic on key {key}")

    def cmd_key(self) -> str:
        t = self.cmd
        if not self.rmw:
            return t.fq
        return wire.data_key(self.cfg.domain_id, t.fq, t.ros_type, t.type_hash)

    def out(self) -> tuple[str, bytes | None]:
        """(key, attachment) for the next command sample."""
        return self.cmd_key(), self.writer.next() if self.rmw else None

    def tokens(self, zid: str) -> list[str]:
        """rmw_zenoh graph tokens: our node, our subscriptions (MS), our publisher (MP)."""
        if not self.rmw:
            return []
        ns = "/" + self.cfg.namespace.strip("/")
        g = wire.Graph(self.cfg.domain_id, zid, ns, self.cfg.node_name)
        ends = [(t, "MS") for t in self.inputs] + [(self.cmd, "MP")]
        return [g.node_token()] + [
            g.endpoint_token(eid, kind, t.fq, t.ros_type, t.type_hash,  # type: ignore[arg-type]
                             wire.LATCHED_QOS if t.role == "map" else wire.DEFAULT_QOS)
            for eid, (t, kind) in enumerate(ends, start=1)
        ]  # fmt: skip
