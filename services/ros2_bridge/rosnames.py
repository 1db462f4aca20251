"""ROS 2 topic names to Zenoh key expressions, for the two ways ROS 2 speaks Zenoh.

``ros2dds`` (zenoh-bridge-ros2dds): the key is the fully qualified topic name
without its leading slash, ``/equilibrium_pose`` -> ``equilibrium_pose``,
behind an optional key prefix (``prefix/equilibrium_pose``). Payload: CDR.

``rmw_zenoh`` (ROS 2's Zenoh middleware):
``<domain_id>/<topic without leading slash>/<DDS type name>/<type hash>``, e.g.
``0/chatter/std_msgs::msg::dds_::String_/RIHS01_df66...1a18``. The type hash
must equal the one the ROS side computed (``ros2 topic info -v`` prints it;
Humble's rmw_zenoh uses the literal ``TypeHashNotSupported``), so it is taken
from the profile, never guessed. Publishers attach :func:`rmw_attachment`.

rmw_zenoh's ROS graph is made of Zenoh liveliness tokens (:func:`liveliness_token`): one per
node (``NN``), publisher (``MP``), subscription (``MS``), service (``SS``) and client (``SC``),
``@ros2_lv/<domain>/<zid>/<node id>/<entity id>/<kind>/<enclave>/<namespace>/<node name>``, and
for a topic entity ``/<topic>/<DDS type>/<type hash>/<qos>``, every name with its slashes turned
into ``%``. ``ros2 node list`` / ``ros2 topic list`` are answers to a liveliness query on these.
A publisher's GID (the attachment's) is the XXH3-128 hash of its token (:func:`entity_gid`).
Source: rmw_zenoh_cpp ``src/detail/liveliness_utils.cpp`` (``Entity::Entity``, ``qos_to_keyexpr``,
``mangle_name``), ``qos.cpp`` (the defaults a QoS string omits) and ``rmw_publisher_data.cpp``
(``sequence_number_(1)``, post-incremented per sample) at the Jazzy release 0.2.10
(ros2-gbp/rmw_zenoh-release tag ``release/jazzy/rmw_zenoh_cpp/0.2.10-1``, commit d38ea19).
"""

from __future__ import annotations

import re
import struct

import xxhash

from ilosa.errors import ConfigError

KEY_FORMATS = ("ros2dds", "rmw_zenoh")
#: what Humble's rmw_zenoh puts where later distributions put a RIHS01 hash
HASH_NOT_SUPPORTED = "TypeHashNotSupported"

_TOPIC = re.compile(r"^/?[A-Za-z_][A-Za-z0-9_]*(/[A-Za-z_][A-Za-z0-9_]*)*$")
_TYPE = re.compile(r"^([A-Za-z][A-Za-z0-9_]*)/msg/([A-Z][A-Za-z0-9]*)$")
_HASH = re.compile(r"^RIHS01_[0-9a-f]{64}$")
_PREFIX = re.compile(r"^[A-Za-z0-9_\-]+(/[A-Za-z0-9_\-]+)*$")


def check_topic(topic: str) -> str:
    """A ROS 2 topic name (absolute or relative tokens, no ``~`` or substitutions); ConfigError otherwise."""
    if not isinstance(topic, str) or not _TOPIC.match(topic):
        raise ConfigError(f"topic {topic!r} is not a ROS 2 topic name like /equilibrium_pose")
    return topic


def topic_chunks(topic: str) -> str:
    """The topic name without its leading slash (``/a/b`` -> ``a/b``)."""
    return check_topic(topic).lstrip("/")


def check_prefix(prefix: str) -> str:
    """An optional key prefix: empty, or key chunks without wildcards."""
    if prefix and not _PREFIX.match(prefix):
        raise ConfigError(f"key prefix {prefix!r} must be key chunks like 'robot1' or 'lab/robot1' (no wildcards)")
    return prefix


def check_type_hash(type_hash: str) -> str:
    """``RIHS01_`` + 64 lowercase hex digits, or ``TypeHashNotSupported``; ConfigError otherwise."""
    if type_hash != HASH_NOT_SUPPORTED and not (isinstance(type_hash, str) and _HASH.match(type_hash)):
        raise ConfigError(f"type hash {type_hash!r} must be RIHS01_<64 hex digits> or {HASH_NOT_SUPPORTED} "
                          f"(copy it from `ros2 topic info -v <topic>`)")
    return type_hash


def dds_type_name(typename: str) -> str:
    """The DDS type name of a ROS 2 message type: ``std_msgs/msg/String`` -> ``std_msgs::msg::dds_::String_``."""
    m = _TYPE.match(typename or "")
    if not m:
        raise ConfigError(f"message type {typename!r} must look like package/msg/Name")
    return f"{m.group(1)}::msg::dds_::{m.group(2)}_"


def ros2dds_key(topic: str, prefix: str = "") -> str:
    """The zenoh-bridge-ros2dds key of ``topic``, behind ``prefix`` when given."""
    chunks = topic_chunks(topic)
    return f"{check_prefix(prefix)}/{chunks}" if prefix else chunks


def rmw_zenoh_key(domain_id: int, topic: str, typename: str, type_hash: str) -> str:
    """The rmw_zenoh key of a topic: ``<domain>/<topic>/<DDS type>/<hash>``."""
    if isinstance(domain_id, bool) or not isinstance(domain_id, int) or not 0 <= domain_id <= 232:
        raise ConfigError(f"ROS domain id {domain_id!r} must be an int in [0, 232]")
    return f"{domain_id}/{topic_chunks(topic)}/{dds_type_name(typename)}/{check_type_hash(type_hash)}"


def rmw_attachment(sequence_number: int, source_timestamp_ns: int, gid: bytes) -> bytes:
    """The attachment an rmw_zenoh publisher sends with each sample (layout of rmw_zenoh's design document).

    8 bytes sequence number (int64, little-endian), 8 bytes source timestamp
    [ns since the Unix epoch] (int64, little-endian), 1 byte GID length, then
    the GID (16 bytes). 33 bytes in all.
    """
    if len(gid) != 16:
        raise ConfigError(f"publisher GID must be 16 bytes, got {len(gid)}")
    return struct.pack("<qqB", int(sequence_number), int(source_timestamp_ns), 16) + bytes(gid)


#: the admin space of rmw_zenoh's graph tokens
ADMIN_SPACE = "@ros2_lv"
#: entity kinds of a token
ENTITY_KINDS = {"node": "NN", "publisher": "MP", "subscription": "MS", "service": "SS", "client": "SC"}
#: rclcpp's default QoS (reliable, volatile, keep last 10, no deadline / lifespan, automatic
#: liveliness) as rmw_zenoh writes it: a field equal to rmw_zenoh's own default (reliable, volatile,
#: keep last 42, infinite durations, automatic) is left empty, so only the depth 10 remains
QOS_RCLCPP_DEFAULT = "::,10:,:,:,,"
_NODE_NAME = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")


def mangle(name: str) -> str:
    """A ROS name as one key chunk: every ``/`` becomes ``%`` (``/`` -> ``%``, ``/a/b`` -> ``%a%b``)."""
    return name.replace("/", "%")


def liveliness_token(domain_id: int, zid: str, node_id: int, entity_id: int, kind: str, node_name: str,
                     namespace: str = "/", enclave: str = "/", topic: str | None = None,
                     typename: str | None = None, type_hash: str | None = None,
                     qos: str = QOS_RCLCPP_DEFAULT) -> str:
    """The rmw_zenoh liveliness token of one graph entity (see the module docstring).

    kind: a key of :data:`ENTITY_KINDS`; a node's ``entity_id`` equals its ``node_id``. topic (absolute or
    relative to the root namespace), typename (``pkg/msg/Name``) and type_hash for every kind but a node.
    """
    if kind not in ENTITY_KINDS:
        raise ConfigError(f"entity kind {kind!r} unknown; valid: {', '.join(ENTITY_KINDS)}")
    if not _NODE_NAME.match(node_name or ""):
        raise ConfigError(f"node name {node_name!r} must be letters, digits and underscores, not starting "
                          "with a digit")
    if isinstance(domain_id, bool) or not isinstance(domain_id, int) or not 0 <= domain_id <= 232:
        raise ConfigError(f"ROS domain id {domain_id!r} must be an int in [0, 232]")
    if not re.match(r"^[0-9a-f]+$", zid or ""):
        raise ConfigError(f"Zenoh id {zid!r} must be lowercase hex digits")
    parts = [ADMIN_SPACE, str(domain_id), zid, str(int(node_id)), str(int(entity_id)), ENTITY_KINDS[kind],
             mangle(enclave), mangle(namespace), node_name]
    if kind == "node":
        if topic is not None:
            raise ConfigError("a node's token has no topic")
        return "/".join(parts)
    if topic is None or typename is None or type_hash is None:
        raise ConfigError(f"a {kind} token needs a topic, a message type and its type hash")
    name = "/" + topic_chunks(topic)
    return "/".join([*parts, mangle(name), dds_type_name(typename), check_type_hash(type_hash), qos])


def entity_gid(token: str) -> bytes:
    """The 16-byte GID rmw_zenoh gives the entity of ``token``: XXH3-128 of the token's bytes, its low 64 bits
    then its high 64 bits, each little-endian (``memcpy`` of ``low64``, ``high64`` on a little-endian host)."""
    h = xxhash.xxh3_128_intdigest(token.encode())
    return (h & 0xFFFFFFFFFFFFFFFF).to_bytes(8, "little") + (h >> 64).to_bytes(8, "little")
