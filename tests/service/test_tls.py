"""``visloc serve --tls-cert --tls-key``: HTTPS with a certificate from a throw-away
authority (trustme), the page's own https origin allowed, and bad certificates refused in one
line before anything is served."""

from __future__ import annotations

import ssl

import httpx
import pytest

from tests.service.conftest import build_rooms, free_port, running_server
from tests.test_cli import assert_clean_failure, visloc


@pytest.fixture
def certificate(tmp_path):
    trustme = pytest.importorskip("trustme")  # a test dependency: make test installs it
    authority = trustme.CA()
    issued = authority.issue_cert("127.0.0.1", "localhost")
    cert, key, ca = tmp_path / "cert.pem", tmp_path / "key.pem", tmp_path / "ca.pem"
    issued.private_key_pem.write_to_path(str(key))
    issued.cert_chain_pems[0].write_to_path(str(cert))
    authority.cert_pem.write_to_path(str(ca))
    return cert, key, ssl.create_default_context(cafile=str(ca))


def test_the_service_answers_over_https(tmp_path, certificate):
    cert, key, ca = certificate
    db = build_rooms(tmp_path)
    tls = ("--tls-cert", str(cert), "--tls-key", str(key), "--workers", "1")
    with (
        running_server(db, *tls, log=tmp_path / "log", scheme="https", verify=ca) as server,
        httpx.Client(verify=ca, timeout=30) as client,
    ):
        assert client.get(f"{server.url}/health").json()["status"] == "ok"
        page = client.get(f"{server.url}/")
        assert page.status_code == 200 and "getUserMedia" in page.text
        own = client.post(f"{server.url}/sessions", headers={"Origin": server.url})
        assert own.status_code == 201
        plain = client.post(
            f"{server.url}/sessions",
            headers={"Origin": f"http://127.0.0.1:{server.port}"},
        )
        assert plain.status_code == 403  # the page's origin is https now
        with pytest.raises(httpx.TransportError):
            httpx.get(f"http://127.0.0.1:{server.port}/health", timeout=5).raise_for_status()


def test_bad_certificates_are_refused_in_one_line(tmp_path, certificate):
    cert, key, _ = certificate
    db = str(build_rooms(tmp_path))
    port = str(free_port())
    missing = visloc("serve", "--db", db, "--port", port, "--tls-cert", str(cert))
    assert_clean_failure(missing, 2, "go together")
    wrong = visloc(
        "serve", "--db", db, "--port", port, "--tls-cert", str(key), "--tls-key", str(key)
    )
    assert_clean_failure(wrong, 2, "cannot be used")
    absent = tmp_path / "absent.pem"
    gone = visloc(
        "serve", "--db", db, "--port", port, "--tls-cert", str(absent), "--tls-key", str(key)
    )
    assert_clean_failure(gone, 2, "cannot be used")
