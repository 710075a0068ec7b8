"""The Zenoh configuration files in deploy/zenoh/ (parsed by Zenoh itself; no session is opened)."""

from __future__ import annotations

import json

import zenoh

from service.bridge.config import PEER_CONFIG, ZENOH_DIR, BridgeConfig, ZenohSettings
from service.bridge.session import zenoh_config


def test_peer_default_is_loopback_without_multicast():
    config = zenoh_config(ZenohSettings(listen=("tcp/127.0.0.1:7447",)))
    assert json.loads(config.get_json("mode")) == "peer"
    assert json.loads(config.get_json("scouting/multicast/enabled")) is False
    assert json.loads(config.get_json("listen/endpoints")) == ["tcp/127.0.0.1:7447"]
    # a process that only connects listens nowhere (Zenoh's own peer default is every interface)
    assert json.loads(zenoh_config(ZenohSettings(connect=("tcp/127.0.0.1:1",))).get_json("listen/endpoints")) == []
    assert BridgeConfig(robot="r").zenoh.config_file == PEER_CONFIG


def test_router_variant_has_mutual_tls_and_deny_by_default():
    config = zenoh.Config.from_file(str(ZENOH_DIR / "router-tls.json5"))
    assert json.loads(config.get_json("mode")) == "router"
    assert json.loads(config.get_json("transport/link/tls/enable_mtls")) is True
    acl = json.loads(config.get_json("access_control"))
    assert acl["enabled"] is True and acl["default_permission"] == "deny"
    listen = json.loads(config.get_json("listen/endpoints"))
    assert all(e.startswith("tls/") for e in (listen if isinstance(listen, list) else listen["router"]))
    client = zenoh.Config.from_file(str(ZENOH_DIR / "client-tls.json5"))
    assert json.loads(client.get_json("mode")) == "client"
    assert json.loads(client.get_json("transport/link/tls/root_ca_certificate")).endswith("ca.pem")
