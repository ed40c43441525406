"""The two ROS 2 wires over Zenoh, pure: keys, rmw_zenoh's attachment, its graph tokens.

zenoh-bridge-ros2dds: key = the fully qualified ROS name without its leading `/`, payload
= the DDS sample (CDR with its 4-byte encapsulation header), no attachment.

rmw_zenoh (ros2/rmw_zenoh, rmw_zenoh_cpp >= 0.2.4): key =
`<domain>/<fq name>/<pkg>::msg::dds_::<Type>_/<RIHS01 hash>` (Humble: `TypeHashNotSupported`),
the same CDR payload, and a mandatory 33-byte attachment (int64 LE sequence from 1, int64 LE
source wall-clock ns, the 16-byte publisher GID behind its length byte 0x10): a subscriber
drops a sample without it. Graph tools (`ros2 topic list`) read liveliness tokens under
`@ros2_lv/`, names mangled `/` -> `%`. Facts: ../shared/references/ros2-zenoh.md.
"""

from __future__ import annotations

import os
import struct
import time
from dataclasses import dataclass, field
from typing import Literal

NO_HASH = "TypeHashNotSupported"  # what Humble's rmw_zenoh writes in place of the hash
GID_LEN = 16
ATTACHMENT_LEN = 8 + 8 + 1 + GID_LEN
DEFAULT_QOS = "::,10:,:,:,,"  # rmw_zenoh's token for the default QoS (reliable, volatile, depth 10)
# reliable, transient local, depth 1: a latched topic's subscription (map_server's /map); we
# do fetch the publisher's cache, so the graph says so
LATCHED_QOS = ":1:,1:,:,:,,"
ADMIN = "@ros2_lv"
# zenoh-bridge-ros2dds: a transient-local DDS writer's samples are kept in a PublicationCache
# whose queryable is `<this>/<bridge id>/<key>` (remote queries only); its own querying
# subscribers ask `<this>/*/<key>` (route_publisher.rs, route_subscriber.rs)
BRIDGE_CACHE = "@ros2_pub_cache"


class Rejected(ValueError):
    """A sample refused by either side of the wire (the bridge's inputs, the simulated robot's
    cmd_vel); `reason` is the counter's name."""

    def __init__(self, reason: str, detail: str) -> None:
        super().__init__(detail)
        self.reason = reason


def dds_type(ros_type: str) -> str:
    """ "geometry_msgs/msg/Twist" -> "geometry_msgs::msg::dds_::Twist_" (rmw_zenoh's type name)."""
    pkg, kind, name = ros_type.split("/")
    return f"{pkg}::{kind}::dds_::{name}_"


def data_key(domain_id: int, fq: str, ros_type: str, type_hash: str) -> str:
    return f"{domain_id}/{fq}/{dds_type(ros_type)}/{type_hash}"


def data_pattern(domain_id: int, fq: str) -> str:
    """Every type and hash on a topic: a sample of another type or hash is seen and counted."""
    return f"{domain_id}/{fq}/*/*"


def split_key(key: str, domain_id: int, fq: str) -> tuple[str, str] | None:
    """(dds type name, hash) of a data key on topic `fq`, or None if it is not on that topic."""
    head = f"{domain_id}/{fq}/"
    if not key.startswith(head):
        return None
    rest = key[len(head) :].split("/")
    return (rest[0], rest[1]) if len(rest) == 2 else None


def pack_attachment(seq: int, t_ns: int, gid: bytes) -> bytes:
    if len(gid) != GID_LEN:
        raise ValueError("a GID has 16 bytes")
    return struct.pack("<qqB", seq, t_ns, GID_LEN) + gid


def unpack_attachment(raw: bytes | None) -> tuple[int, int, bytes]:
    """(seq, source ns, gid); ValueError for anything but a well-formed 33-byte attachment."""
    if raw is None:
        raise ValueError("no attachment")
    if len(raw) != ATTACHMENT_LEN or raw[16] != GID_LEN:
        raise ValueError(f"attachment of {len(raw)} bytes is not rmw_zenoh's layout")
    seq, t_ns, _ = struct.unpack_from("<qqB", raw)
    return seq, t_ns, bytes(raw[17:])


@dataclass
class Writer:
    """One publisher's attachment state: a random GID for its lifetime, a sequence from 1."""

    gid: bytes = field(default_factory=lambda: os.urandom(GID_LEN))
    seq: int = 0

    def next(self, t_ns: int | None = None) -> bytes:
        self.seq += 1
        return pack_attachment(self.seq, time.time_ns() if t_ns is None else t_ns, self.gid)


def mangle(name: str) -> str:
    return name.replace("/", "%") if name.strip("/") else "%"


EntityKind = Literal["MP", "MS"]


@dataclass(frozen=True)
class Graph:
    """Where our node sits in the ROS graph (the liveliness tokens' common part)."""

    domain_id: int
    zid: str  # our Zenoh session id
    namespace: str  # "/robot1", or "/" for none
    node: str
    enclave: str = "%"

    def _head(self, eid: int, kind: str) -> str:
        return (
            f"{ADMIN}/{self.domain_id}/{self.zid}/0/{eid}/{kind}/{self.enclave}/"
            f"{mangle(self.namespace)}/{mangle(self.node)}"
        )

    def node_token(self) -> str:
        return self._head(0, "NN")

    def endpoint_token(
        self, eid: int, kind: EntityKind, fq: str, ros_type: str, h: str, qos: str = DEFAULT_QOS
    ) -> str:
        """A publisher (MP) or subscriber (MS) of topic `fq` ("robot1/odom")."""
        return f"{self._head(eid, kind)}/{mangle('/' + fq)}/{dds_type(ros_type)}/{h}/{qos}"
