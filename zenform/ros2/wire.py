"""rmw_zenoh's wire format, as rmw_zenoh_cpp (Jazzy and later) puts ROS 2 topics on Zenoh.

- A topic's data key: `<domain_id>/<topic without its leading '/'>/<pkg>::msg::dds_::<Type>_/<RIHS01 hash>`.
- A sample: the CDR (little-endian) bytes of the message with Zenoh encoding `application/cdr`,
  and a 33-byte attachment `z_serialize((Int64(seq), Int64(source timestamp ns), gid))`:
  two little-endian int64, the GID's length (16, one LEB128 byte) and the 16-byte GID.
- Discovery: one liveliness token per node and per endpoint,
  `@ros2_lv/<domain>/<zid>/<node_id>/<node_id>/NN/<enclave>/<ns>/<node>` and
  `@ros2_lv/<domain>/<zid>/<node_id>/<entity_id>/MP/<enclave>/<ns>/<node>/<topic>/<type>/<hash>/<qos>`,
  each name with '/' mangled to '%' ('%' alone for the root namespace and enclave).
- QoS in a token: `<reliability>:<durability>:<history>,<depth>:<deadline s>,<ns>:<lifespan s>,<ns>:
  <liveliness>,<lease s>,<ns>`, each field empty where it is the default (reliable, volatile,
  keep last, depth 10, infinite, automatic): `::,:,:,:,,` is the default profile, `::,7:,:,:,,`
  the same with depth 7, `:1:,1:,:,:,,` transient local with depth 1.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass

ADMIN_SPACE = "@ros2_lv"
PUBLISHER, SUBSCRIPTION, NODE = "MP", "MS", "NN"
RELIABILITY_BEST_EFFORT = 2  # rmw_qos_reliability_policy_e
DURABILITY_TRANSIENT_LOCAL = 1  # rmw_qos_durability_policy_e
GID_BYTES = 16
DEFAULT_DEPTH = 10  # rmw_qos_profile_default's: left out of a token, as every other default


def dds_type_name(msgtype: str) -> str:
    """`geometry_msgs/msg/Twist` -> `geometry_msgs::msg::dds_::Twist_`."""
    pkg, kind, name = msgtype.split("/")
    return f"{pkg}::{kind}::dds_::{name}_"


def data_key(domain_id: int, topic: str, msgtype: str, type_hash: str) -> str:
    """The Zenoh key a topic's samples are put on."""
    return f"{domain_id}/{topic.lstrip('/')}/{dds_type_name(msgtype)}/{type_hash}"


def mangle(name: str) -> str:
    """A name as one key chunk: '/' as '%' ('%' for the empty or root name)."""
    return "%" if name in ("", "/") else name.replace("/", "%")


@dataclass(frozen=True)
class Qos:
    """The QoS of an endpoint, as far as zenform offers any: reliability, durability, depth."""

    reliable: bool = True
    transient_local: bool = False
    depth: int = 10

    def encode(self) -> str:
        """The token's QoS chunk (defaults left empty, as rmw_zenoh writes them)."""
        rel = "" if self.reliable else str(RELIABILITY_BEST_EFFORT)
        dur = str(DURABILITY_TRANSIENT_LOCAL) if self.transient_local else ""
        depth = "" if self.depth == DEFAULT_DEPTH else str(self.depth)
        return f"{rel}:{dur}:,{depth}:,:,:,,"


@dataclass(frozen=True)
class Node:
    """A ROS 2 node as its tokens name it."""

    domain_id: int
    zid: str
    node_id: int
    name: str
    namespace: str = "/"
    enclave: str = "/"

    def token(self) -> str:
        """The node's liveliness token."""
        return (f"{ADMIN_SPACE}/{self.domain_id}/{self.zid}/{self.node_id}/{self.node_id}/{NODE}/"
                f"{mangle(self.enclave)}/{mangle(self.namespace)}/{self.name}")

    def endpoint_token(self, entity_id: int, kind: str, topic: str, msgtype: str, type_hash: str, qos: Qos) -> str:
        """The liveliness token of one of the node's publishers (MP) or subscriptions (MS)."""
        return (f"{ADMIN_SPACE}/{self.domain_id}/{self.zid}/{self.node_id}/{entity_id}/{kind}/"
                f"{mangle(self.enclave)}/{mangle(self.namespace)}/{self.name}/"
                f"{mangle(topic)}/{dds_type_name(msgtype)}/{type_hash}/{qos.encode()}")


@dataclass(frozen=True)
class Endpoint:
    """An endpoint as its liveliness token names it (`parse_endpoint_token`); names mangled."""

    domain_id: int
    zid: str
    kind: str
    node: str
    topic: str
    dds_type: str


def parse_endpoint_token(key: str) -> Endpoint | None:
    """The endpoint of an `MP`/`MS`/`SS`/`SC` liveliness token; None for a node's, or any other key."""
    parts = key.split("/")
    if len(parts) != 13 or parts[0] != ADMIN_SPACE or parts[5] not in ("MP", "MS", "SS", "SC"):
        return None
    try:
        domain_id = int(parts[1])
    except ValueError:
        return None
    return Endpoint(domain_id, parts[2], parts[5], parts[8], parts[9], parts[10])


def gid_of(token: str) -> bytes:
    """A publisher's 16-byte GID: unique per endpoint token (so per session and entity)."""
    return hashlib.sha256(token.encode()).digest()[:GID_BYTES]


def attachment(seq: int, source_ns: int, gid: bytes) -> bytes:
    """The 33-byte attachment of a sample: sequence number, source timestamp (ns) and GID."""
    from zenoh.ext import Int64, z_serialize

    return z_serialize((Int64(seq), Int64(source_ns), bytes(gid))).to_bytes()


def parse_attachment(data: bytes) -> tuple[int, int, bytes]:
    """(seq, source timestamp ns, gid) of an attachment; ValueError if it is not one."""
    if len(data) < 17 or data[16] != len(data) - 17:
        raise ValueError(f"not an rmw_zenoh attachment ({len(data)} bytes)")
    return (int.from_bytes(data[0:8], "little", signed=True), int.from_bytes(data[8:16], "little", signed=True),
            bytes(data[17:]))
