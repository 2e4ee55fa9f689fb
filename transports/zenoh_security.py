"""Zenoh with mutual TLS and an access-control list: each agent may publish only its own keys.

``local_tls_config(swarm_id, agent_id, base_port, agent_ids, tls)`` is ``local_peer_config``
over ``tls/<host>:<base_port + i>`` endpoints (the only protocol allowed), with

- ``transport/link/tls``: ``root_ca_certificate`` (the swarm CA), ``listen_certificate`` /
  ``listen_private_key`` and ``connect_certificate`` / ``connect_private_key`` (this agent's
  certificate, common name ``agent_common_name(swarm_id, i)``), ``enable_mtls: true`` (the
  listener demands a client certificate signed by the CA) and ``verify_name_on_connect: true``
  (the listener's certificate must name the host dialled: give it an IP SAN 127.0.0.1);
- ``access_control`` (``acl=True``, default deny), identical for every agent of the swarm (so a
  router may carry the same block): from a peer whose certificate says agent ``j`` only
  ``put`` / ``liveliness_token`` on ``swarm/<id>/agent/<j>/state``, ``.../<j>/alive`` and its
  view report ``.../<j>/view`` are let in; subscriptions, liveliness subscriptions and queries
  on ``swarm/<id>/**`` are let in from every agent of the swarm and from its viewer (common
  name ``viewer_common_name``: the live view, which may read every key and write none); every
  message of the swarm's keys may go out to them.

Key names checked against eclipse-zenoh's ``DEFAULT_CONFIG.json5`` (1.9 tree) and by the
installed 1.10.2 wheel, which rejects unknown keys (tests/security/test_security_zenoh.py).

``make_local_pki(directory, swarm_id, agent_ids)`` makes a throw-away CA and one certificate per
agent with the ``openssl`` CLI (tests and local runs; never commit the keys it writes).
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

import zenoh

from transports.zenoh_config import (
    DEFAULT_LEASE_MS,
    client_config,
    config_summary,
    local_peer_config,
)
from transports.zenoh_keys import alive_key, aux_key, check_swarm_id, state_key


@dataclass(frozen=True)
class TlsFiles:
    """PEM files of one agent: the swarm CA, its certificate and its private key."""

    root_ca: str
    cert: str
    key: str


def agent_common_name(swarm_id: str, agent_id: int) -> str:
    """The certificate common name (CN) of agent ``agent_id``: ``<swarm_id>.agent-<id>``."""
    return f"{check_swarm_id(swarm_id)}.agent-{int(agent_id)}"


def viewer_common_name(swarm_id: str) -> str:
    """The certificate common name of the swarm's live view: ``<swarm_id>.viewer``."""
    return f"{check_swarm_id(swarm_id)}.viewer"


def acl_config(swarm_id: str, agent_ids: Iterable[int]) -> dict:
    """The ``access_control`` block: agent j may publish only its own state, token and view
    report; the viewer may subscribe and publish nothing."""
    ids = sorted({int(i) for i in agent_ids})
    prefix = f"swarm/{check_swarm_id(swarm_id)}/**"
    rules: list[dict] = [
        {
            "id": "swarm-declarations-in",
            "messages": [
                "declare_subscriber",
                "declare_liveliness_subscriber",
                "liveliness_query",
                "query",
            ],
            "flows": ["ingress"],
            "permission": "allow",
            "key_exprs": [prefix],
        },
        {
            "id": "swarm-out",
            "messages": [
                "put",
                "delete",
                "declare_subscriber",
                "query",
                "reply",
                "liveliness_token",
                "liveliness_query",
                "declare_liveliness_subscriber",
            ],
            "flows": ["egress"],
            "permission": "allow",
            "key_exprs": [prefix],
        },
    ]
    subjects: list[dict] = []
    policies: list[dict] = []
    for j in ids:
        rules.append(
            {
                "id": f"own-keys-{j}",
                "messages": ["put", "liveliness_token", "reply"],
                "flows": ["ingress"],
                "permission": "allow",
                "key_exprs": [
                    state_key(swarm_id, j),
                    alive_key(swarm_id, j),
                    aux_key(swarm_id, j, "view"),
                ],
            }
        )
        subjects.append({"id": f"agent-{j}", "cert_common_names": [agent_common_name(swarm_id, j)]})
        policies.append(
            {"id": f"agent-{j}-own", "rules": [f"own-keys-{j}"], "subjects": [f"agent-{j}"]}
        )
    subjects.append({"id": "viewer", "cert_common_names": [viewer_common_name(swarm_id)]})
    every = [f"agent-{j}" for j in ids]
    policies.append(
        {
            "id": "swarm",
            "rules": ["swarm-declarations-in", "swarm-out"],
            "subjects": [*every, "viewer"],
        }
    )
    return {
        "enabled": True,
        "default_permission": "deny",
        "rules": rules,
        "subjects": subjects,
        "policies": policies,
    }


def local_tls_config(
    swarm_id: str,
    agent_id: int,
    base_port: int,
    agent_ids: Iterable[int],
    tls: TlsFiles,
    *,
    acl: bool = True,
    host: str = "127.0.0.1",
    lease_ms: int = DEFAULT_LEASE_MS,
) -> zenoh.Config:
    """``local_peer_config`` over mutual TLS, with the swarm ACL unless ``acl=False``."""
    ids = sorted({int(i) for i in agent_ids} | {int(agent_id)})
    conf = local_peer_config(swarm_id, agent_id, base_port, ids, host=host, lease_ms=lease_ms)
    conf.insert_json5("listen/endpoints", json.dumps([f"tls/{host}:{base_port + agent_id}"]))
    conf.insert_json5(
        "connect/endpoints",
        json.dumps([f"tls/{host}:{base_port + j}" for j in ids if j < agent_id]),
    )
    conf = with_tls(conf, tls, f"agent {agent_id}")
    if acl:
        conf.insert_json5("access_control", json.dumps(acl_config(swarm_id, ids)))
    return conf


def tls_block(tls: TlsFiles) -> dict:
    """``transport/link/tls``: ``tls``'s certificate for listening and for connecting, the
    swarm CA as the only root, client certificates demanded (mutual TLS) and the dialled
    host checked against the listener's certificate."""
    for path in (tls.root_ca, tls.cert, tls.key):
        if not Path(path).is_file():
            raise FileNotFoundError(f"TLS file {path!r} not found")
    return {
        "root_ca_certificate": str(tls.root_ca),
        "listen_certificate": str(tls.cert),
        "listen_private_key": str(tls.key),
        "connect_certificate": str(tls.cert),
        "connect_private_key": str(tls.key),
        "enable_mtls": True,
        "verify_name_on_connect": True,
    }


def _require_tls(endpoints: Iterable[str], what: str) -> None:
    plain = [e for e in endpoints if not e.startswith("tls/")]
    if plain:
        raise ValueError(f"{what}: {', '.join(plain)}: with TLS every endpoint must be tls/...")


def client_tls_config(
    endpoints: Iterable[str],
    tls: TlsFiles,
    *,
    lease_ms: int = DEFAULT_LEASE_MS,
    connect_timeout_ms: int = 30_000,
) -> zenoh.Config:
    """``client_config`` over mutual TLS: the agent shows its own certificate to the router
    (whose ACL decides what it may publish); TLS is the only protocol. No ACL here: the
    client's one link is to the router, which enforces the swarm's."""
    eps = list(endpoints)
    _require_tls(eps, "router endpoint")  # before client_config judges them
    conf = client_config(eps, lease_ms=lease_ms, connect_timeout_ms=connect_timeout_ms)
    return with_tls(conf, tls, "router endpoint")


def apply_tls(
    conf: zenoh.Config, swarm_id: str, agent_ids: Iterable[int], tls: TlsFiles, what: str
) -> zenoh.Config:
    """Make a user's Zenoh config (``swarm.zenoh_config``) mutual TLS with ``tls``'s
    certificate: every listen / connect endpoint in it must already be ``tls/`` (ValueError
    naming ``what`` otherwise); a peer or router also gets the swarm ACL (a client's ACL
    would judge the router, not the agents: the router enforces it)."""
    conf = with_tls(conf, tls, what)
    if config_summary(conf)["mode"] != "client":
        conf.insert_json5("access_control", json.dumps(acl_config(swarm_id, agent_ids)))
    return conf


def router_common_name(swarm_id: str) -> str:
    """The certificate common name of the swarm's router: ``<swarm_id>.router``."""
    return f"{check_swarm_id(swarm_id)}.router"


def make_local_pki(
    directory: str | Path,
    swarm_id: str,
    agent_ids: Iterable[int],
    *,
    days: int = 2,
    router_hosts: Iterable[str] = ("127.0.0.1",),
) -> tuple[str, dict[int, TlsFiles]]:
    """A throw-away CA, one certificate per agent (CN ``agent_common_name``, SAN
    IP:127.0.0.1 and DNS:localhost), one for the swarm's router (``router.crt`` /
    ``router.key``, CN ``router_common_name``, a SAN for each of ``router_hosts``: the
    addresses agents dial) and one for its live view (``viewer.crt`` / ``viewer.key``, CN
    ``viewer_common_name``), made with the ``openssl`` CLI in ``directory``.

    Returns (CA certificate path, {agent: TlsFiles}). Private keys are written 0600."""
    openssl = shutil.which("openssl")
    if openssl is None:
        raise RuntimeError("the openssl CLI is not installed")
    d = Path(directory)
    d.mkdir(parents=True, exist_ok=True)

    def run(*args: str) -> None:
        subprocess.run([openssl, *args], check=True, capture_output=True, timeout=30)

    ca_key, ca_crt = d / "ca.key", d / "ca.crt"
    run("ecparam", "-name", "prime256v1", "-genkey", "-noout", "-out", str(ca_key))
    run(
        "req", "-x509", "-new", "-key", str(ca_key), "-sha256", "-days", str(days),
        "-subj", f"/CN={check_swarm_id(swarm_id)}-ca", "-out", str(ca_crt),
        "-addext", "basicConstraints=critical,CA:TRUE", "-addext", "keyUsage=critical,keyCertSign",
    )  # fmt: skip
    out: dict[int, TlsFiles] = {}
    local = "IP:127.0.0.1,DNS:localhost"
    rsan = ",".join(dict.fromkeys(_san(h) for h in [*router_hosts, "127.0.0.1", "localhost"]))
    names = [(f"agent{i}", agent_common_name(swarm_id, i), local)
             for i in sorted({int(a) for a in agent_ids})]  # fmt: skip
    names.append(("router", router_common_name(swarm_id), rsan))
    names.append(("viewer", viewer_common_name(swarm_id), local))
    for stem, cn, san in names:
        key, csr, crt, ext = (d / f"{stem}.{s}" for s in ("key", "csr", "crt", "ext"))
        run("ecparam", "-name", "prime256v1", "-genkey", "-noout", "-out", str(key))
        run("req", "-new", "-key", str(key), "-subj", f"/CN={cn}", "-out", str(csr))
        ext.write_text(
            "basicConstraints=CA:FALSE\nkeyUsage=critical,digitalSignature\n"
            "extendedKeyUsage=serverAuth,clientAuth\n"
            f"subjectAltName={san}\n"
        )
        run(
            "x509", "-req", "-in", str(csr), "-CA", str(ca_crt), "-CAkey", str(ca_key),
            "-CAcreateserial", "-days", str(days), "-sha256", "-extfile", str(ext),
            "-out", str(crt),
        )  # fmt: skip
        os.chmod(key, 0o600)
        if stem.startswith("agent"):
            out[int(stem[5:])] = TlsFiles(root_ca=str(ca_crt), cert=str(crt), key=str(key))
    os.chmod(ca_key, 0o600)
    return str(ca_crt), out


def router_tls_files(directory: str | Path) -> TlsFiles:
    """The router's PEM files in a PKI directory (``ca.crt``, ``router.crt``, ``router.key``)."""
    d = Path(directory)
    return TlsFiles(str(d / "ca.crt"), str(d / "router.crt"), str(d / "router.key"))


def viewer_tls_files(directory: str | Path) -> TlsFiles:
    """The viewer's PEM files in a PKI directory (``ca.crt``, ``viewer.crt``, ``viewer.key``)."""
    d = Path(directory)
    return TlsFiles(str(d / "ca.crt"), str(d / "viewer.crt"), str(d / "viewer.key"))


def with_tls(conf: zenoh.Config, tls: TlsFiles, what: str) -> zenoh.Config:
    """``conf`` over mutual TLS with ``tls``'s certificate and no ACL of its own (a viewer: the
    agents' and the router's ACL judge it); every endpoint in it must be ``tls/``."""
    info = config_summary(conf)
    _require_tls(info["listen"] + info["connect"], what)
    conf.insert_json5("transport/link/protocols", json.dumps(["tls"]))
    conf.insert_json5("transport/link/tls", json.dumps(tls_block(tls)))
    return conf


def _san(host: str) -> str:
    """A subjectAltName entry for ``host``: IP:... for an IPv4 address, else DNS:..."""
    import ipaddress

    try:
        ipaddress.ip_address(host)
    except ValueError:
        return f"DNS:{host}"
    return f"IP:{host}"


def main(argv: list[str] | None = None) -> int:
    """``python -m transports.zenoh_security DIR --swarm-id ID --agents N [--router-host A]``:
    a throw-away PKI for a swarm of N agents (0..N-1) whose router hosts dial at A (repeatable;
    a multi-host run copies DIR to every host and sets ``[swarm] zenoh_tls_dir``), with the
    live view's certificate."""
    import argparse

    p = argparse.ArgumentParser(
        prog="python -m transports.zenoh_security", description=main.__doc__
    )
    p.add_argument("dir", help="directory to write ca.crt, agent<i>.crt/.key, router.crt/.key, "
                   "viewer.crt/.key")  # fmt: skip
    p.add_argument("--swarm-id", required=True, help="the scenario's swarm.swarm_id")
    p.add_argument("--agents", type=int, required=True, help="number of agents (leader included)")
    p.add_argument("--router-host", action="append", default=[], help="router address (SAN)")
    p.add_argument("--days", type=int, default=30, help="validity in days")
    a = p.parse_args(argv)
    if a.agents < 1:
        p.error(f"--agents = {a.agents}: must be >= 1")
    try:
        make_local_pki(a.dir, a.swarm_id, range(a.agents), days=a.days,
                       router_hosts=a.router_host or ["127.0.0.1"])  # fmt: skip
    except (RuntimeError, ValueError, OSError, subprocess.CalledProcessError) as exc:
        print(f"zenoh_security: error: {exc}", file=sys.stderr)
        return 2
    print(f"wrote {a.dir}/: ca.crt, agent0..{a.agents - 1}.crt/.key, router.crt/.key, "
          "viewer.crt/.key")  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
