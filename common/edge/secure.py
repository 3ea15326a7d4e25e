"""The secured profile: a site's certificates, credentials and access control for Zenoh.

``make_profile(folder, scenario, ...)`` writes, for one site:

- ``ca.pem`` (and its key, ``ca.key``), a site certificate authority, and the
  router's certificate and key (``router.pem``, ``router.key``) for the hosts given
  (``127.0.0.1`` and ``localhost`` always): the bus runs over TLS;
- ``users.txt``, the router's user/password dictionary, and one client
  configuration per identity (``<identity>.json5``: the TLS endpoint, the CA, its
  user name and password). Identities: ``anchor-<id>`` for every anchor of the
  scenario and for a pool of spare anchor ids (Zenoh's access control is fixed when
  the router starts, so anchors that may join later get theirs in advance),
  ``robot-<id>`` for every robot and a pool of spare robot ids, ``cc``,
  ``operator`` (the launcher: it may stop anchors) and ``rescuer`` (it may only
  query the command center);
- ``router.json5``, the router's configuration: TLS listener, the dictionary, and
  the access-control rules (default deny) below;
- ``web_users.txt``, the site map's logins (salted PBKDF2 hashes: ``rescuer`` and
  ``operator``, with the same passwords as their bus identities), and
  ``web_login.txt``, those users and passwords for the people who log in; the map is
  served over TLS with the router's certificate.

What each identity may send (ingress; what reaches a node is what it declared):

| identity | may |
|---|---|
| anchor X | put on ``anchor/X/**``; its liveliness token; answer ``anchor/X/announce``; subscribe to ``anchor/X/control``; ask whether its id is taken |
| robot R | put on ``robot/R/**``; its token; answer ``robot/R/history``; subscribe to the anchors and their tokens; query announcements |
| cc | subscribe to the robots' fixes, detections, warnings and statuses, the announcements, every token; answer ``cc/*``; query histories and announcements; its token |
| operator | put on ``anchor/*/control`` (stop an anchor); subscribe to fixes, truths and warnings; query ``cc/*``; the tokens |
| rescuer | query ``cc/*`` |

Every key is under ``uwb/<site>/``. File permissions: the keys, the dictionary and
the client configurations are written 0600.
"""

from __future__ import annotations

import datetime
import hashlib
import hmac
import ipaddress
import json
import os
import secrets
from pathlib import Path

__all__ = ["make_profile", "identities", "router_config", "client_config", "web_users", "hash_password",
           "check_password"]

WEB_USERS = ("rescuer", "operator")
PBKDF2_ITER = 200_000


def identities(scenario, spare_anchors: int = 8, spare_robots: int = 2) -> dict[str, list[str]]:
    """``{"anchor": [...], "robot": [...]}``: the scenario's ids and the spare pools
    (``A<n+1>...`` after the highest numbered anchor, ``R<n+1>...`` likewise)."""
    def pool(ids: list[str], prefix: str, n: int) -> list[str]:
        nums = [int(i[len(prefix):]) for i in ids if i.startswith(prefix) and i[len(prefix):].isdigit()]
        start = max(nums, default=0) + 1
        return ids + [f"{prefix}{k}" for k in range(start, start + n) if f"{prefix}{k}" not in ids]
    return {"anchor": pool([a.id for a in scenario.anchors], "A", spare_anchors),
            "robot": pool([r.id for r in scenario.robots], "R", spare_robots)}


def _rule(rid: str, messages: list[str], keys: list[str], flows=("ingress",)) -> dict:
    return {"id": rid, "permission": "allow", "flows": list(flows), "messages": messages, "key_exprs": keys}


def acl(site: str, ids: dict[str, list[str]]) -> dict:
    """The access-control block of the router (default deny)."""
    b = f"uwb/{site}"
    rules, subjects, policies = [], [], []

    def grant(subject: str, users: list[str], granted: list[dict]):
        subjects.append({"id": subject, "usernames": users})
        rules.extend(granted)
        policies.append({"rules": [r["id"] for r in granted], "subjects": [subject]})

    for a in ids["anchor"]:
        grant(f"anchor-{a}", [f"anchor-{a}"], [
            _rule(f"anchor-{a}-put", ["put"], [f"{b}/anchor/{a}/**"]),
            _rule(f"anchor-{a}-token", ["liveliness_token", "liveliness_query"], [f"{b}/alive/anchor/{a}"]),
            _rule(f"anchor-{a}-announce", ["declare_queryable", "reply"], [f"{b}/anchor/{a}/announce"]),
            _rule(f"anchor-{a}-control", ["declare_subscriber"], [f"{b}/anchor/{a}/control"])])
    for r in ids["robot"]:
        grant(f"robot-{r}", [f"robot-{r}"], [
            _rule(f"robot-{r}-put", ["put"], [f"{b}/robot/{r}/**"]),
            _rule(f"robot-{r}-token", ["liveliness_token"], [f"{b}/alive/robot/{r}"]),
            _rule(f"robot-{r}-history", ["declare_queryable", "reply"], [f"{b}/robot/{r}/history"]),
            _rule(f"robot-{r}-hear", ["declare_subscriber", "query"],
                  [f"{b}/anchor/*/announce", f"{b}/anchor/*/tx", f"{b}/anchor/*/truth"]),
            _rule(f"robot-{r}-tokens", ["declare_liveliness_subscriber", "liveliness_query"],
                  [f"{b}/alive/anchor/*"])])
    grant("cc", ["cc"], [
        _rule("cc-hear", ["declare_subscriber"], [f"{b}/robot/*/fix", f"{b}/robot/*/detection",
                                                  f"{b}/robot/*/warning", f"{b}/robot/*/status",
                                                  f"{b}/anchor/*/announce"]),
        _rule("cc-tokens", ["declare_liveliness_subscriber", "liveliness_query"], [f"{b}/alive/**"]),
        _rule("cc-token", ["liveliness_token"], [f"{b}/alive/cc/cc"]),
        _rule("cc-serve", ["declare_queryable", "reply"], [f"{b}/cc/*"]),
        _rule("cc-ask", ["query"], [f"{b}/robot/*/history", f"{b}/anchor/*/announce"])])
    grant("operator", ["operator"], [
        _rule("operator-control", ["put"], [f"{b}/anchor/*/control"]),
        _rule("operator-watch", ["declare_subscriber"], [f"{b}/robot/*/fix", f"{b}/robot/*/truth",
                                                         f"{b}/robot/*/warning"]),
        _rule("operator-ask", ["query"], [f"{b}/cc/*"]),
        _rule("operator-tokens", ["declare_liveliness_subscriber", "liveliness_query"], [f"{b}/alive/**"])])
    grant("rescuer", ["rescuer"], [_rule("rescuer-ask", ["query"], [f"{b}/cc/*"])])
    # what reaches a node is what it declared: every flow out of the router is allowed
    everyone = [s["id"] for s in subjects]
    rules.append(_rule("deliver", ["put", "delete", "declare_subscriber", "query", "declare_queryable", "reply",
                                   "liveliness_token", "declare_liveliness_subscriber", "liveliness_query"],
                       [f"{b}/**"], flows=("egress",)))
    policies.append({"rules": ["deliver"], "subjects": everyone})
    return {"enabled": True, "default_permission": "deny", "rules": rules, "subjects": subjects,
            "policies": policies}


def router_config(folder: Path, listen: str, site: str, ids: dict[str, list[str]]) -> dict:
    return {"mode": "router", "listen": {"endpoints": [listen]},
            "scouting": {"multicast": {"enabled": False}},
            "transport": {"link": {"tls": {"listen_certificate": str(folder / "router.pem"),
                                           "listen_private_key": str(folder / "router.key")}},
                          "auth": {"usrpwd": {"dictionary_file": str(folder / "users.txt")}}},
            "access_control": acl(site, ids)}


def client_config(folder: Path, connect: str, user: str, password: str) -> dict:
    return {"mode": "client", "connect": {"endpoints": [connect]},
            "scouting": {"multicast": {"enabled": False}},
            "transport": {"link": {"tls": {"root_ca_certificate": str(folder / "ca.pem")}},
                          "auth": {"usrpwd": {"user": user, "password": password}}}}


def _write(path: Path, data: bytes | str, private: bool = False) -> None:
    path.write_bytes(data if isinstance(data, bytes) else data.encode())
    if private:
        os.chmod(path, 0o600)


def _certificates(folder: Path, hosts: list[str], days: int) -> None:
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes, serialization
    from cryptography.hazmat.primitives.asymmetric import ec
    from cryptography.x509.oid import NameOID

    now = datetime.datetime.now(datetime.timezone.utc)
    start, end = now - datetime.timedelta(minutes=5), now + datetime.timedelta(days=days)
    ca_key = ec.generate_private_key(ec.SECP256R1())
    ca_name = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, "uwb rescue site CA")])
    ca = (x509.CertificateBuilder().subject_name(ca_name).issuer_name(ca_name).public_key(ca_key.public_key())
          .serial_number(x509.random_serial_number()).not_valid_before(start).not_valid_after(end)
          .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
          .add_extension(x509.KeyUsage(digital_signature=True, key_cert_sign=True, crl_sign=True,
                                       content_commitment=False, key_encipherment=False, data_encipherment=False,
                                       key_agreement=False, encipher_only=False, decipher_only=False), critical=True)
          .sign(ca_key, hashes.SHA256()))
    names = []
    for h in dict.fromkeys(["127.0.0.1", "localhost", *hosts]):
        try:
            names.append(x509.IPAddress(ipaddress.ip_address(h)))
        except ValueError:
            names.append(x509.DNSName(h))
    key = ec.generate_private_key(ec.SECP256R1())
    cert = (x509.CertificateBuilder().subject_name(x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, "localhost")]))
            .issuer_name(ca_name).public_key(key.public_key()).serial_number(x509.random_serial_number())
            .not_valid_before(start).not_valid_after(end)
            .add_extension(x509.SubjectAlternativeName(names), critical=False)
            .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
            .sign(ca_key, hashes.SHA256()))
    pem = serialization.Encoding.PEM
    pkcs8 = serialization.PrivateFormat.PKCS8
    _write(folder / "ca.pem", ca.public_bytes(pem))
    _write(folder / "ca.key", ca_key.private_bytes(pem, pkcs8, serialization.NoEncryption()), private=True)
    _write(folder / "router.pem", cert.public_bytes(pem))
    _write(folder / "router.key", key.private_bytes(pem, pkcs8, serialization.NoEncryption()), private=True)


def make_profile(folder: str | Path, scenario, endpoint: str = "tls/127.0.0.1:7447", hosts: list[str] = (),
                 spare_anchors: int = 8, spare_robots: int = 2, days: int = 30) -> dict[str, Path]:
    """Write the secured profile of ``scenario``'s site into ``folder`` (see the module doc);
    returns ``identity -> client configuration file`` (and ``"router"``)."""
    if not endpoint.startswith("tls/"):
        raise ValueError(f"the secured profile runs over TLS: the endpoint must be tls/HOST:PORT, not {endpoint!r}")
    folder = Path(folder).resolve()
    folder.mkdir(parents=True, exist_ok=True)
    host = endpoint[len("tls/"):].rsplit(":", 1)[0]
    _certificates(folder, [host, *hosts], days)
    ids = identities(scenario, spare_anchors, spare_robots)
    users = [f"anchor-{a}" for a in ids["anchor"]] + [f"robot-{r}" for r in ids["robot"]] + \
        ["cc", "operator", "rescuer"]
    creds = {u: secrets.token_urlsafe(18) for u in users}
    _write(folder / "users.txt", "".join(f"{u}:{p}\n" for u, p in creds.items()), private=True)
    out = {}
    for u, pw in creds.items():
        path = folder / f"{u}.json5"
        _write(path, json.dumps(client_config(folder, endpoint, u, pw), indent=1), private=True)
        out[u] = path
    listen = endpoint if host in ("127.0.0.1", "localhost") else f"tls/0.0.0.0:{endpoint.rsplit(':', 1)[1]}"
    out["router"] = folder / "router.json5"
    _write(out["router"], json.dumps(router_config(folder, listen, scenario.site_id, ids), indent=1), private=True)
    web_users(folder)
    return out


def hash_password(password: str, salt: bytes | None = None) -> str:
    """``pbkdf2_sha256$<iterations>$<salt hex>$<hash hex>``."""
    salt = secrets.token_bytes(16) if salt is None else salt
    h = hashlib.pbkdf2_hmac("sha256", password.encode(), salt, PBKDF2_ITER)
    return f"pbkdf2_sha256${PBKDF2_ITER}${salt.hex()}${h.hex()}"


def check_password(password: str, stored: str) -> bool:
    try:
        algo, it, salt, want = stored.split("$")
        if algo != "pbkdf2_sha256":
            return False
        got = hashlib.pbkdf2_hmac("sha256", password.encode(), bytes.fromhex(salt), int(it))
    except ValueError:
        return False
    return hmac.compare_digest(got.hex(), want)


def web_users(folder: str | Path) -> Path:
    """The site map's login file of a profile (made from its dictionary if missing)."""
    folder = Path(folder)
    path = folder / "web_users.txt"
    if path.exists():
        return path
    creds = dict(line.split(":", 1) for line in (folder / "users.txt").read_text().splitlines() if ":" in line)
    missing = [u for u in WEB_USERS if u not in creds]
    if missing:
        raise ValueError(f"{folder}/users.txt has no {', '.join(missing)}: make the profile again")
    _write(folder / "web_login.txt", "".join(f"{u} {creds[u]}\n" for u in WEB_USERS), private=True)
    _write(path, "".join(f"{u}:{hash_password(creds[u])}\n" for u in WEB_USERS), private=True)
    return path
