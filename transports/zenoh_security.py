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
  ``put`` / ``liveliness_token`` on ``swarm/<id>/agent/<j>/state`` and ``.../<j>/alive`` are let
  in; subscriptions, liveliness subscriptions and queries on ``swarm/<id>/**`` are let in from
  every agent of the swarm; every message of the swarm's keys may go out to them.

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
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

import zenoh

from transports.zenoh_transport import (
    DEFAULT_LEASE_MS,
    alive_key,
    check_swarm_id,
    local_peer_config,
    state_key,
)


@dataclass(frozen=True)
class TlsFiles:
    """PEM files of one agent: the swarm CA, its certificate and its private key."""

    root_ca: str
    cert: str
    key: str


def agent_common_name(swarm_id: str, agent_id: int) -> str:
    """The certificate common name (CN) of agent ``agent_id``: ``<swarm_id>.agent-<id>``."""
    return f"{check_swarm_id(swarm_id)}.agent-{int(agent_id)}"


def acl_config(swarm_id: str, agent_ids: Iterable[int]) -> dict:
    """The ``access_control`` block: agent j may publish only its own state and token."""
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
                "key_exprs": [state_key(swarm_id, j), alive_key(swarm_id, j)],
            }
        )
        subjects.append({"id": f"agent-{j}", "cert_common_names": [agent_common_name(swarm_id, j)]})
        policies.append(
            {"id": f"agent-{j}-own", "rules": [f"own-keys-{j}"], "subjects": [f"agent-{j}"]}
        )
    every = [f"agent-{j}" for j in ids]
    policies.append(
        {"id": "swarm", "rules": ["swarm-declarations-in", "swarm-out"], "subjects": every}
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
    for path in (tls.root_ca, tls.cert, tls.key):
        if not Path(path).is_file():
            raise FileNotFoundError(f"TLS file {path!r} not found")
    conf = local_peer_config(swarm_id, agent_id, base_port, ids, host=host, lease_ms=lease_ms)
    conf.insert_json5("listen/endpoints", json.dumps([f"tls/{host}:{base_port + agent_id}"]))
    conf.insert_json5(
        "connect/endpoints",
        json.dumps([f"tls/{host}:{base_port + j}" for j in ids if j < agent_id]),
    )
    conf.insert_json5("transport/link/protocols", json.dumps(["tls"]))
    tls_block = {
        "root_ca_certificate": str(tls.root_ca),
        "listen_certificate": str(tls.cert),
        "listen_private_key": str(tls.key),
        "connect_certificate": str(tls.cert),
        "connect_private_key": str(tls.key),
        "enable_mtls": True,
        "verify_name_on_connect": True,
    }
    conf.insert_json5("transport/link/tls", json.dumps(tls_block))
    if acl:
        conf.insert_json5("access_control", json.dumps(acl_config(swarm_id, ids)))
    return conf


def make_local_pki(
    directory: str | Path, swarm_id: str, agent_ids: Iterable[int], *, days: int = 2
) -> tuple[str, dict[int, TlsFiles]]:
    """A throw-away CA and one certificate per agent (CN ``agent_common_name``, SAN
    IP:127.0.0.1 and DNS:localhost), made with the ``openssl`` CLI in ``directory``.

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
    for i in sorted({int(a) for a in agent_ids}):
        key, csr, crt, ext = (d / f"agent{i}.{s}" for s in ("key", "csr", "crt", "ext"))
        run("ecparam", "-name", "prime256v1", "-genkey", "-noout", "-out", str(key))
        run("req", "-new", "-key", str(key), "-subj", f"/CN={agent_common_name(swarm_id, i)}",
            "-out", str(csr))  # fmt: skip
        ext.write_text(
            "basicConstraints=CA:FALSE\nkeyUsage=critical,digitalSignature\n"
            "extendedKeyUsage=serverAuth,clientAuth\n"
            "subjectAltName=IP:127.0.0.1,DNS:localhost\n"
        )
        run(
            "x509", "-req", "-in", str(csr), "-CA", str(ca_crt), "-CAkey", str(ca_key),
            "-CAcreateserial", "-days", str(days), "-sha256", "-extfile", str(ext),
            "-out", str(crt),
        )  # fmt: skip
        os.chmod(key, 0o600)
        out[i] = TlsFiles(root_ca=str(ca_crt), cert=str(crt), key=str(key))
    os.chmod(ca_key, 0o600)
    return str(ca_crt), out
