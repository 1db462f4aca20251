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
"""

from __future__ import annotations

import re
import struct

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
