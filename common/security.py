"""The secure profile: mutual TLS between every process and the router, and access control.

``apfnav certs DIR`` makes a private CA and one certificate per identity
(common name = the service: ``router``, ``sim``, ``apf``, ``lyapunov``, ``navigator``,
``rerun_bridge``, ``operator``) with OpenSSL. With ``--secure DIR`` a process
presents ``DIR/<identity>.pem`` and trusts only ``DIR/ca.pem``; the router
also enforces :func:`router_access_control`: deny by default, every
authenticated identity may subscribe, query and report status, and only the
named identity may put on each command or state key (only ``lyapunov`` on
``cmd_vel``, only ``sim`` on ``odom``). Services run as clients in this
profile, so every sample passes the router and its rules (peer-to-peer links
would bypass them).
"""

from __future__ import annotations

import subprocess
import tempfile
from pathlib import Path

IDENTITIES = ("router", "sim", "apf", "lyapunov", "navigator", "rerun_bridge", "operator")


class SecurityError(ValueError):
    """Missing or unusable certificates."""


def tls_files(secure_dir: Path, identity: str) -> dict[str, Path]:
    files = {
        "root_ca_certificate": secure_dir / "ca.pem",
        "certificate": secure_dir / f"{identity}.pem",
        "private_key": secure_dir / f"{identity}.key",
    }
    missing = [str(p) for p in files.values() if not p.is_file()]
    if missing:
        raise SecurityError(
            f"secure profile: missing {', '.join(missing)} (make them with `apfnav certs {secure_dir}`)"
        )
    return files


def tls_settings(secure_dir: Path, identity: str) -> list[tuple[str, object]]:
    """Zenoh config entries for mutual TLS as ``identity``."""
    files = tls_files(secure_dir, identity)
    prefix = "transport/link/tls"
    return [
        (f"{prefix}/root_ca_certificate", str(files["root_ca_certificate"])),
        (f"{prefix}/listen_certificate", str(files["certificate"])),
        (f"{prefix}/listen_private_key", str(files["private_key"])),
        (f"{prefix}/connect_certificate", str(files["certificate"])),
        (f"{prefix}/connect_private_key", str(files["private_key"])),
        (f"{prefix}/enable_mtls", True),
    ]


def router_access_control(namespace: str) -> dict:
    """Deny by default; who may put where, by certificate common name."""
    ns = namespace

    def put_rule(rule_id: str, keys: list[str], flow: str = "ingress") -> dict:
        # The router checks a put twice: coming in from the publisher (ingress, the publisher's
        # identity) and going out to each subscriber (egress, the subscriber's identity). Who may
        # publish is decided on ingress; delivery to any authenticated subscriber is allowed.
        return {"id": rule_id, "permission": "allow", "messages": ["put", "delete"], "flows": [flow], "key_exprs": keys}

    return {
        "enabled": True,
        "default_permission": "deny",
        "rules": [
            {
                "id": "observe",
                "permission": "allow",
                "flows": ["ingress", "egress"],
                "messages": [
                    "declare_subscriber",
                    "declare_queryable",
                    "query",
                    "reply",
                    "liveliness_token",
                    "liveliness_query",
                    "declare_liveliness_subscriber",
                ],
                "key_exprs": [f"{ns}/**"],
            },
            put_rule("deliver", [f"{ns}/**"], flow="egress"),
            put_rule("report-status", [f"{ns}/status/*"]),
            put_rule("sim-state", [f"{ns}/odom", f"{ns}/scan", f"{ns}/obstacles", f"{ns}/run/summary"]),
            put_rule("planner-output", [f"{ns}/desired_pose", f"{ns}/route"]),
            put_rule("controller-output", [f"{ns}/cmd_vel"]),
            put_rule("navigator-output", [f"{ns}/goal", f"{ns}/navigate/feedback", f"{ns}/navigate/result"]),
        ],
        "subjects": [
            {"id": "authenticated"},  # no constraint: with mTLS, anyone holding a certificate of our CA
            {"id": "sim", "cert_common_names": ["sim"]},
            {"id": "apf", "cert_common_names": ["apf"]},
            {"id": "lyapunov", "cert_common_names": ["lyapunov"]},
            {"id": "navigator", "cert_common_names": ["navigator"]},
        ],
        "policies": [
            {"rules": ["observe", "deliver", "report-status"], "subjects": ["authenticated"]},
            {"rules": ["sim-state"], "subjects": ["sim"]},
            {"rules": ["planner-output"], "subjects": ["apf"]},
            {"rules": ["controller-output"], "subjects": ["lyapunov"]},
            {"rules": ["navigator-output"], "subjects": ["navigator"]},
        ],
    }


def _openssl(*args: str) -> None:
    done = subprocess.run(["openssl", *args], capture_output=True, text=True)
    if done.returncode != 0:
        raise SecurityError(f"openssl {args[0]} failed: {done.stderr.strip()[-500:]}")


def make_certificates(
    out: Path,
    identities: tuple[str, ...] = IDENTITIES,
    router_hosts: tuple[str, ...] = ("localhost", "127.0.0.1"),
    days: int = 365,
) -> list[Path]:
    """A private CA and one ECDSA P-256 certificate per identity in ``out`` (keys readable by the owner only)."""
    out.mkdir(parents=True, exist_ok=True)
    curve = ["-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes"]
    _openssl(
        "req",
        "-x509",
        *curve,
        "-keyout",
        str(out / "ca.key"),
        "-out",
        str(out / "ca.pem"),
        "-days",
        str(days),
        "-subj",
        "/CN=apfnav-ca",
    )
    written = [out / "ca.pem"]
    alt = ",".join(f"IP:{h}" if h.replace(".", "").isdigit() else f"DNS:{h}" for h in router_hosts)
    with tempfile.TemporaryDirectory() as tmp:
        for identity in identities:
            csr = Path(tmp) / f"{identity}.csr"
            ext = Path(tmp) / f"{identity}.ext"
            ext.write_text(
                "basicConstraints=CA:FALSE\nkeyUsage=digitalSignature,keyEncipherment\n"
                "extendedKeyUsage=serverAuth,clientAuth\n"
                f"subjectAltName=DNS:{identity},{alt}\n"
            )
            _openssl(
                "req", *curve, "-keyout", str(out / f"{identity}.key"), "-out", str(csr), "-subj", f"/CN={identity}"
            )
            _openssl(
                "x509",
                "-req",
                "-in",
                str(csr),
                "-CA",
                str(out / "ca.pem"),
                "-CAkey",
                str(out / "ca.key"),
                "-CAcreateserial",
                "-out",
                str(out / f"{identity}.pem"),
                "-days",
                str(days),
                "-extfile",
                str(ext),
            )
            written.append(out / f"{identity}.pem")
    for key in out.glob("*.key"):
        key.chmod(0o600)
    return written
