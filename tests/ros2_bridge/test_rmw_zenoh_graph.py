"""rmw_zenoh's ROS graph: the bridge's ``@ros2_lv`` liveliness tokens, checked against zenoh-ros2-sdk.

zenoh-ros2-sdk (PyPI, a third-party rmw_zenoh client with its own ``ros2 topic list`` / ``ros2 topic
info`` over Zenoh liveliness) is the oracle: its token builders give the same strings for the same
entities, its QoS parser reads our QoS string as rclcpp's defaults, and its discovery lists the live
bridge's topics, types and node. All traffic on 127.0.0.1, multicast scouting off.
"""

from __future__ import annotations

import json

import pytest
from zenoh_ros2_sdk import discovery as sdk_discovery
from zenoh_ros2_sdk.entity import EndpointEntity, EntityKind, NodeEntity
from zenoh_ros2_sdk.keyexpr import endpoint_liveliness_keyexpr, node_liveliness_keyexpr
from zenoh_ros2_sdk.qos import QosDurability, QosHistoryKind, QosProfile, QosReliability

from ilosa.errors import ConfigError
from services.ros2_bridge import rosnames
from services.ros2_bridge.profiles import load_profile

from .conftest import ROOT, wait_for
from .test_bridge_process import rig

HASH = "RIHS01_" + "0123456789abcdef" * 4
ZID = "9bd183e92ef4d2ffecc2cdaa8aa7c059"


def test_node_and_endpoint_tokens_equal_zenoh_ros2_sdks():
    node = NodeEntity(domain_id=7, session_id=ZID, node_id=0, node_name="ilosa_plant")
    assert rosnames.liveliness_token(7, ZID, 0, 0, "node", "ilosa_plant") == node_liveliness_keyexpr(node)
    for kind, sdk_kind in (("publisher", EntityKind.PUBLISHER), ("subscription", EntityKind.SUBSCRIPTION)):
        ours = rosnames.liveliness_token(7, ZID, 0, 3, kind, "ilosa_plant", topic="/a/equilibrium_pose",
                                         typename="geometry_msgs/msg/PoseStamped", type_hash=HASH)
        theirs = endpoint_liveliness_keyexpr(EndpointEntity(
            node=node, entity_id=3, kind=sdk_kind, name="/a/equilibrium_pose",
            dds_type_name="geometry_msgs::msg::dds_::PoseStamped_", type_hash=HASH, qos=rosnames.QOS_RCLCPP_DEFAULT))
        assert ours == theirs
        assert ours.split("/")[9] == "%a%equilibrium_pose"          # the topic, slashes mangled to %


def test_the_qos_string_reads_as_rclcpps_default():
    qos = QosProfile.decode(rosnames.QOS_RCLCPP_DEFAULT)
    assert (qos.reliability, qos.durability, qos.history_kind, qos.history_depth) == \
        (QosReliability.RELIABLE, QosDurability.VOLATILE, QosHistoryKind.KEEP_LAST, 10)


def test_the_gid_is_the_tokens_xxh3_128_low_half_first():
    # XXH3-128 of the empty input is 99aa06d3014798d8 6001c324468d497f (high, low: xxHash's reference vector)
    assert rosnames.entity_gid("") == bytes.fromhex("6001c324468d497f")[::-1] + bytes.fromhex("99aa06d3014798d8")[::-1]
    a = rosnames.liveliness_token(0, ZID, 0, 1, "publisher", "n", topic="/x", typename="std_msgs/msg/String",
                                  type_hash=HASH)
    assert len(rosnames.entity_gid(a)) == 16 and rosnames.entity_gid(a) != rosnames.entity_gid(a + "1")


@pytest.mark.parametrize("kw, match", [
    (dict(kind="topic"), "entity kind"), (dict(node_name="1plant"), "node name"),
    (dict(zid="XYZ"), "Zenoh id"), (dict(kind="publisher"), "needs a topic"),
])
def test_bad_token_fields_name_the_field(kw, match):
    args = dict(domain_id=0, zid=ZID, node_id=0, entity_id=0, kind="node", node_name="ilosa_plant")
    args.update(kw)
    with pytest.raises(ConfigError, match=match):
        rosnames.liveliness_token(**args)


def rmw_profile(tmp_path) -> str:
    raw = json.loads((ROOT / "services/ros2_bridge/profiles/human_friendly.json").read_text())
    raw.update(name="rmw_graph", key_format="rmw_zenoh", domain_id=7)
    for group in ("state", "command"):
        for spec in raw[group].values():
            spec["type_hash"] = HASH
    path = tmp_path / "rmw_graph.json"
    path.write_text(json.dumps(raw))
    return str(path)


def parse(token: str) -> dict:
    """A token split as rmw_zenoh's Entity::make splits it (KeyexprIndex order)."""
    names = ["admin", "domain", "zid", "nid", "id", "kind", "enclave", "namespace", "node", "topic", "type",
             "hash", "qos"]
    return dict(zip(names, token.split("/")))


def bridge_tokens(session) -> list[str]:
    """The ilosa_plant tokens a liveliness query on domain 7 answers (bounded: 2 s)."""
    return sorted({str(r.ok.key_expr) for r in session.liveliness().get("@ros2_lv/7/**", timeout=2.0)
                   if r.ok is not None and "/ilosa_plant" in str(r.ok.key_expr)})


def test_the_live_bridge_is_on_the_ros_graph_and_its_gids_are_its_tokens(ports, tmp_path, monkeypatch):
    path = rmw_profile(tmp_path)
    prof = load_profile(path)
    with rig(ports, profile=path) as (fake, bridge, pol):
        wait_for(lambda: pol.states, 60.0, "a state over rmw_zenoh keys")
        found = wait_for(lambda: (lambda t: t if len(t) >= 7 else None)(bridge_tokens(fake.session)), 10.0,
                         "node + 3 subscriptions + 3 publishers")
        tokens = [parse(t) for t in found]
        assert sorted(t["kind"] for t in tokens) == ["MP", "MP", "MP", "MS", "MS", "MS", "NN"]
        assert len({t["zid"] for t in tokens}) == 1 and len({t["id"] for t in tokens}) == 7
        node = next(t for t in tokens if t["kind"] == "NN")
        assert (node["enclave"], node["namespace"], node["node"], node["nid"], node["id"]) == \
            ("%", "%", "ilosa_plant", "0", "0")
        for t in tokens:
            if t["kind"] != "NN":
                assert (t["hash"], t["qos"]) == (HASH, rosnames.QOS_RCLCPP_DEFAULT)
        # every command sample's attachment carries its publisher's GID: the XXH3-128 of its token
        gid = {parse(t)["topic"]: rosnames.entity_gid(t) for t in found if parse(t)["kind"] == "MP"}
        wait_for(lambda: len(fake.received) >= 6, 5.0, "command samples")
        with fake._lock:
            samples = list(fake.received)
        for role, _, _, att in samples:
            assert att[17:] == gid[rosnames.mangle("/" + prof.topics[role].topic.lstrip("/"))], role

        # zenoh-ros2-sdk's own discovery (its `ros2 topic list` / `ros2 topic info -v`) lists the bridge
        monkeypatch.setenv("ZENOH_CONFIG_OVERRIDE",
                           'listen/endpoints=["tcp/127.0.0.1:0"];scouting/multicast/enabled=false')
        from zenoh_ros2_sdk.session import ZenohSession
        try:
            port = int(ports[1])
            listed = dict(sdk_discovery.get_topic_names_and_types(domain_id=7, router_port=port, timeout=2.0))
            for spec in prof.topics.values():
                assert listed.get("/" + spec.topic.lstrip("/")) == [spec.type], (spec.topic, listed)
            info = sdk_discovery.get_topic_info("/equilibrium_pose", domain_id=7, router_port=port, timeout=2.0,
                                                verbose=True)
            assert info is not None and [(p.node_name, p.node_namespace) for p in info.publishers] == \
                [("ilosa_plant", "/")]
            info = sdk_discovery.get_topic_info("/joint_states", domain_id=7, router_port=port, timeout=2.0,
                                                verbose=True)
            assert [s.node_name for s in info.subscribers] == ["ilosa_plant"]
        finally:
            if ZenohSession._instance is not None:
                ZenohSession._instance.close()
        # the tokens are liveliness: they go with the bridge
        assert bridge.stop() in (0, -15)
        wait_for(lambda: bridge_tokens(fake.session) == [], 10.0, "the tokens withdrawn")
