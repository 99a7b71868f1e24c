"""The one Zenoh config builder: loopback listeners, multicast off unless asked for."""

import argparse
import json

import pytest

from apfnav.common.zenoh_session import (
    ConfigError,
    ConnectionOptions,
    add_connection_args,
    build_config,
    options_from_args,
)


def parse(*argv, default_mode="peer"):
    parser = argparse.ArgumentParser()
    add_connection_args(parser, default_mode=default_mode)
    return options_from_args(parser.parse_args(list(argv)))


def get(config, key):
    return json.loads(config.get_json(key))


def test_defaults_peer_with_gossip_to_the_local_router_and_no_multicast(monkeypatch):
    monkeypatch.delenv("APFNAV_ROUTER", raising=False)
    config = build_config(parse())
    assert get(config, "mode") == "peer"
    assert get(config, "scouting/multicast/enabled") is False
    assert get(config, "scouting/gossip/enabled") is True
    assert get(config, "listen/endpoints") == ["tcp/127.0.0.1:0"]
    assert get(config, "connect/endpoints") == ["tcp/127.0.0.1:7447"]


def test_router_listens_on_loopback_by_default():
    config = build_config(parse(default_mode="router"))
    assert get(config, "mode") == "router"
    assert get(config, "listen/endpoints") == ["tcp/127.0.0.1:7447"]
    assert get(config, "scouting/multicast/enabled") is False


def test_router_endpoint_from_the_environment(monkeypatch):
    monkeypatch.setenv("APFNAV_ROUTER", "tcp/10.0.0.2:7447, tcp/10.0.0.3:7447")
    assert parse().connect == ("tcp/10.0.0.2:7447", "tcp/10.0.0.3:7447")


def test_neither_a_config_file_nor_cfg_can_turn_multicast_on_without_the_flag(tmp_path):
    path = tmp_path / "z.json5"
    path.write_text("{ scouting: { multicast: { enabled: true } } }")
    config = build_config(parse("--config", str(path), "--cfg", "scouting/multicast/enabled:true"))
    assert get(config, "scouting/multicast/enabled") is False


def test_scouting_flag_turns_multicast_on():
    assert get(build_config(parse("--scouting")), "scouting/multicast/enabled") is True


def test_client_mode_and_extra_keys():
    config = build_config(parse("--mode", "client", "--cfg", "transport/unicast/max_links:2"))
    assert get(config, "mode") == "client"
    assert get(config, "transport/unicast/max_links") == 2


@pytest.mark.parametrize(
    "argv",
    [("--connect", "localhost"), ("--listen", "tcp/"), ("--cfg", "no-colon"), ("--ns", "robot/*")],
)
def test_bad_flags_are_refused_with_a_clear_error(argv):
    with pytest.raises((ConfigError, ValueError)):
        build_config(parse(*argv))


def test_unreadable_config_file_is_refused(tmp_path):
    with pytest.raises(ConfigError, match="zenoh config"):
        build_config(ConnectionOptions(config_file=tmp_path / "missing.json5"))
