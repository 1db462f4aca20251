"""A real arm is never unauthenticated by default: the rule a real backend's session must pass.

Without authentication any process that reaches a service's port can resume the plant, command the arm
and forge the policy's liveliness token (the findings drove a Panda 1.6 m in 3 s so). So a backend that
moves a real arm (``--backend franka``, ``--backend ros2``) opens its session only if

- its Zenoh config (``--zenoh-config``, as ``ilosa keys init`` writes them: :mod:`services.identity`)
  authenticates every link: mutual TLS (``transport.link.protocols`` TLS only and
  ``transport.link.tls.enable_mtls``), or a user and password (``transport.auth.usrpwd``), and filters by
  identity: access control enabled (``access_control.enabled``), or the session is a client of a router
  (which filters; ``ilosa router`` with a ``keys init`` config); or
- it is started with ``--insecure-loopback``: plain TCP, but every endpoint it listens on or connects to
  is a loopback address (``127.0.0.1``, ``::1``, ``localhost``), multicast scouting stays off, and with no
  ``--listen`` it listens on ``tcp/127.0.0.1:0`` rather than Zenoh's default of every interface. Any
  local user can then drive the arm: for a bench test with the robot's brakes in reach.

Anything else is refused before a session opens, in one line naming what to give (exit 2).
"""

from __future__ import annotations

import argparse
import dataclasses
import json

from ilosa.errors import ConfigError

from .session import SessionOptions, make_config

LOOPBACK_HOSTS = ("127.0.0.1", "localhost", "[::1]", "::1")
#: where an ``--insecure-loopback`` service with no ``--listen`` listens
LOOPBACK_LISTEN = "tcp/127.0.0.1:0"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """``--insecure-loopback`` for a backend that moves a real arm (and marks its options as such)."""
    parser.add_argument("--insecure-loopback", action="store_true",
                        help="run a real arm WITHOUT authentication, on loopback endpoints only (any local user can "
                             "then command it); without it a --zenoh-config with mTLS or user/password and access "
                             "control is required (ilosa keys init)")
    parser.set_defaults(real_arm=True)


def _get(config, key: str):
    try:
        return json.loads(config.get_json(key))
    except Exception:  # an absent section: zenoh raises on some keys, returns null on others
        return None


def authentication(opts: SessionOptions) -> str | None:
    """``"mtls"`` or ``"usrpwd"`` if the session's config authenticates every link and filters by identity;
    else None."""
    if not opts.config_file:
        return None
    config = make_config(opts)
    client = _get(config, "mode") == "client"  # through a router, which filters (its own config is checked there)
    filtered = client or _get(config, "access_control/enabled") is True
    if not filtered:
        return None
    protocols = _get(config, "transport/link/protocols")
    if protocols == ["tls"] and _get(config, "transport/link/tls/enable_mtls") is True:
        return "mtls"
    if (client and _get(config, "transport/auth/usrpwd/user")) or _get(config, "transport/auth/usrpwd/dictionary_file"):
        return "usrpwd"
    return None


def _host(endpoint: str) -> str:
    """``tcp/127.0.0.1:7447`` -> ``127.0.0.1``; ``tcp/[::1]:7447`` -> ``[::1]``."""
    rest = endpoint.split("/", 1)[-1].split("#", 1)[0].split("?", 1)[0]
    return rest.rsplit(":", 1)[0] if ":" in rest else rest


def guard_real_arm(opts: SessionOptions, insecure_loopback: bool, what: str = "a real arm") -> SessionOptions:
    """The options to open a real arm's session with (see the module text); ConfigError if refused."""
    if authentication(opts) is not None:
        return opts
    if not insecure_loopback:
        raise ConfigError(f"{what} refuses to start unauthenticated: give --zenoh-config with mTLS or user/password "
                          "and access control (ilosa keys init), or --insecure-loopback to run on loopback only")
    if opts.config_file:
        raise ConfigError(f"--insecure-loopback with --zenoh-config {opts.config_file}: that config does not "
                          "authenticate; give an authenticating one, or leave it out")
    outside = [ep for ep in opts.listen + opts.connect if _host(ep) not in LOOPBACK_HOSTS]
    if outside:
        raise ConfigError(f"--insecure-loopback allows loopback endpoints only; not loopback: {', '.join(outside)}")
    if opts.multicast:
        raise ConfigError("--insecure-loopback runs without multicast scouting; leave out --multicast")
    return opts if opts.listen else dataclasses.replace(opts, listen=(LOOPBACK_LISTEN,))
