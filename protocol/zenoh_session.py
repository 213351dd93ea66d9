"""Zenoh session configurations: the loopback-only default and the user's explicit choices.

The default (and every test) runs on a loopback-only configuration: multicast and gossip
scouting off, listen and connect only on tcp/127.0.0.1 endpoints, so nothing ever reaches
another address. A user joins a fleet elsewhere only by naming it: `--zenoh tcp/HOST:7447`
(connect to that router or peer, still without scouting) or a Zenoh JSON5 config file
(scouting still off unless the file itself turns it on).

`ZenohSettings` is plain data (JSON5 text) so it crosses module and process boundaries; only
`open_session` turns it into a live zenoh session.
"""

from __future__ import annotations

import ipaddress
import json
import logging
import re
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import json5
import zenoh

log = logging.getLogger(__name__)

LOCAL_ENDPOINT = "tcp/127.0.0.1:7447"
# A listener on an ephemeral loopback port: lets others connect back without a fixed port.
EPHEMERAL_LOOPBACK = "tcp/127.0.0.1:0"
LOOPBACK_HOSTS = ("127.0.0.1",)

_PROTOCOLS = ("tcp", "udp", "tls", "quic", "ws")
_ENDPOINT_RE = re.compile(
    r"^(?P<proto>[a-z]+)/(?P<host>\[[^\]\s/]+\]|[^/:\[\]\s]+):(?P<port>\d+)$"
)
_HOSTNAME_RE = re.compile(r"^[A-Za-z0-9]([A-Za-z0-9-]{0,62})(\.[A-Za-z0-9]([A-Za-z0-9-]{0,62}))*$")


class ZenohConfigError(ValueError):
    """A Zenoh endpoint or configuration that cannot be used; one line meant for the user."""


@dataclass(frozen=True)
class Endpoint:
    protocol: str
    host: str
    port: int

    def __str__(self) -> str:
        return f"{self.protocol}/{self.host}:{self.port}"

    @property
    def is_loopback(self) -> bool:
        return self.host in LOOPBACK_HOSTS


def parse_endpoint(
    text: str, *, what: str = "zenoh endpoint", allow_port_zero: bool = False
) -> Endpoint:
    """`tcp/HOST:PORT` -> Endpoint; ZenohConfigError naming the problem otherwise."""
    if not isinstance(text, str):
        raise ZenohConfigError(f"{what} {text!r}: expected a string like tcp/127.0.0.1:7447")
    m = _ENDPOINT_RE.match(text.strip())
    if m is None:
        raise ZenohConfigError(
            f"{what} {text!r}: expected PROTOCOL/HOST:PORT, e.g. tcp/127.0.0.1:7447"
        )
    proto, host, port_text = m["proto"], m["host"], m["port"]
    if proto not in _PROTOCOLS:
        raise ZenohConfigError(
            f"{what} {text!r}: unknown protocol {proto!r} (one of {', '.join(_PROTOCOLS)})"
        )
    port = int(port_text)
    if not (0 if allow_port_zero else 1) <= port <= 65535:
        raise ZenohConfigError(f"{what} {text!r}: port {port} is outside 1-65535")
    bare = host[1:-1] if host.startswith("[") else host
    try:
        ipaddress.ip_address(bare)
    except ValueError:
        if host.startswith("[") or not _HOSTNAME_RE.match(host):
            raise ZenohConfigError(f"{what} {text!r}: {host!r} is not a valid host") from None
    return Endpoint(proto, host, port)


@dataclass(frozen=True)
class ZenohSettings:
    """A complete Zenoh configuration (JSON5 text) and where it came from."""

    json5: str
    source: str
    listen: tuple[str, ...] = ()
    connect: tuple[str, ...] = ()

    def describe(self) -> str:
        parts = [self.source]
        if self.listen:
            parts.append("listening on " + ", ".join(self.listen))
        if self.connect:
            parts.append("connecting to " + ", ".join(self.connect))
        return "; ".join(parts)

    def to_config(self) -> zenoh.Config:
        try:
            return zenoh.Config.from_json5(self.json5)
        except zenoh.ZError as exc:
            reason = _first_line(exc)
            msg = f"{self.source}: not a valid Zenoh configuration: {reason}"
            raise ZenohConfigError(msg) from None


def _no_scouting() -> dict[str, Any]:
    return {"multicast": {"enabled": False}, "gossip": {"enabled": False}}


def _settings(
    source: str, mode: str, listen: Sequence[str], connect: Sequence[str]
) -> ZenohSettings:
    if mode not in ("peer", "router", "client"):
        raise ZenohConfigError(f"zenoh mode {mode!r}: expected peer, router or client")
    body: dict[str, Any] = {
        "mode": mode,
        # Always explicit: an absent listen section makes zenoh listen on every interface.
        "listen": {"endpoints": list(listen)},
        "connect": {"endpoints": list(connect)},
        "scouting": _no_scouting(),
    }
    return ZenohSettings(json.dumps(body), source, tuple(listen), tuple(connect))


def loopback_config(
    listen: Sequence[str] | None = None,
    connect: Sequence[str] = (),
    mode: str = "peer",
) -> ZenohSettings:
    """Loopback-only settings: every endpoint must be tcp/127.0.0.1:PORT, no scouting.

    `listen` defaults to an ephemeral loopback port for a peer or router, none for a client.
    Without gossip a peer talks only to the peers it is directly connected to; to reach
    everyone behind a router or a hub peer, connect as a client (`mode="client"`).
    """
    if listen is None:
        listen = () if mode == "client" else (EPHEMERAL_LOOPBACK,)
    if mode == "client" and listen:
        raise ZenohConfigError("a zenoh client does not listen: give it connect endpoints only")
    for role, endpoints in (("listen", listen), ("connect", connect)):
        for text in endpoints:
            ep = parse_endpoint(text, what=f"{role} endpoint", allow_port_zero=role == "listen")
            if ep.protocol != "tcp" or not ep.is_loopback:
                raise ZenohConfigError(
                    f"{role} endpoint {text!r}: the loopback configuration only allows "
                    "tcp/127.0.0.1:PORT"
                )
    return _settings("loopback-only zenoh", mode, listen, connect)


def config_from_args(
    zenoh_endpoint: str | None,
    config_file: str | None,
    default_listen: Sequence[str] = (LOCAL_ENDPOINT,),
) -> ZenohSettings:
    """Settings from the command line.

    - neither: loopback-only, listening on `default_listen` (the local endpoint by default);
    - `--zenoh ENDPOINT`: a client of that router or peer (the user's explicit choice), no
      listener, no scouting. A client reaches everyone its router (or hub peer) serves, which
      a gossip-less peer would not;
    - a JSON5 config file: used as written, except that multicast and gossip scouting stay
      off unless the file sets `scouting/multicast/enabled` or `scouting/gossip/enabled`
      itself (an explicit `true` is respected, with one warning); with `--zenoh` as well,
      its connect endpoints are replaced by ENDPOINT.
    """
    endpoint = None
    if zenoh_endpoint is not None:
        endpoint = str(parse_endpoint(zenoh_endpoint, what="--zenoh"))
    if config_file is None:
        if endpoint is None:
            return loopback_config(listen=default_listen)
        return _settings(f"--zenoh {endpoint}", "client", [], [endpoint])
    return _from_file(config_file, endpoint)


def _from_file(config_file: str, endpoint: str | None) -> ZenohSettings:
    path = Path(config_file)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ZenohConfigError(f"{path}: no such file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ZenohConfigError(f"{path}: cannot read: {exc}") from None
    try:
        cfg = zenoh.Config.from_json5(text)
        if endpoint is not None:
            cfg.insert_json5("connect/endpoints", json.dumps([endpoint]))
        _scouting_off_unless_explicit(cfg, text, path)
        listen = _as_tuple(json.loads(cfg.get_json("listen/endpoints")))
        connect = _as_tuple(json.loads(cfg.get_json("connect/endpoints")))
    except zenoh.ZError as exc:
        reason = _first_line(exc)
        raise ZenohConfigError(f"{path}: not a valid Zenoh JSON5 configuration: {reason}") from None
    source = f"zenoh config {path}" + (f" with --zenoh {endpoint}" if endpoint else "")
    return ZenohSettings(str(cfg), source, listen, connect)


_SCOUTING_KEYS = ("multicast", "gossip")


def _scouting_off_unless_explicit(cfg: zenoh.Config, text: str, path: Path) -> None:
    """Zenoh's own default is multicast and gossip scouting on; ours is off everywhere."""
    try:
        scouting = _json5_object(text).get("scouting", {})
    except ValueError:
        scouting = {}  # zenoh accepted it but our reader did not: keep the safe default
    explicit_on = []
    for key in _SCOUTING_KEYS:
        section = scouting.get(key) if isinstance(scouting, dict) else None
        if isinstance(section, dict) and "enabled" in section:
            if section["enabled"] is True:
                explicit_on.append(f"scouting/{key}/enabled")
        else:
            cfg.insert_json5(f"scouting/{key}/enabled", "false")
    if explicit_on:
        log.warning("%s: %s set to true: this session scouts beyond its configured endpoints",
                    path, " and ".join(explicit_on))


def _json5_object(text: str) -> dict[str, Any]:
    """The JSON5 text zenoh accepted, as Python data; ValueError if it is not an object."""
    try:
        data = json5.loads(text)
    except ValueError as exc:
        raise ValueError(str(exc)) from None
    if not isinstance(data, dict):
        raise ValueError("not an object")
    return data


def _first_line(exc: BaseException) -> str:
    # Zenoh errors span lines (JSON5 errors put the position first); keep one line.
    text = " ".join(part.strip() for part in str(exc).splitlines() if part.strip())
    # Drop the Rust source locations zenoh appends ("... at /path/file.rs:61.").
    text = re.sub(r"\s+at \S+\.rs:\d+\.?", "", text).strip()
    return text[:240] if text else type(exc).__name__


def _as_tuple(endpoints: Any) -> tuple[str, ...]:
    # Endpoints may also be a per-mode mapping ({"peer": [...], ...}); show all of them.
    if isinstance(endpoints, dict):
        endpoints = [e for v in endpoints.values() if isinstance(v, list) for e in v]
    if not isinstance(endpoints, list):
        return ()
    return tuple(str(e) for e in endpoints)


def open_session(settings: ZenohSettings) -> zenoh.Session:
    """Open a zenoh session; ZenohConfigError (one line) if the config or a listener fails."""
    config = settings.to_config()
    try:
        return zenoh.open(config)
    except zenoh.ZError as exc:
        reason = _first_line(exc)
        msg = f"{settings.describe()}: cannot open a zenoh session: {reason}"
        raise ZenohConfigError(msg) from None
