"""Who may call the service: API keys on every route but /health and the page, rate limits per
key and, before authentication, per address; the origin (scheme, host and port) and the Host
a request names; a page that escapes what it shows and sends its security headers (real
servers, a map with a hostile name)."""

from __future__ import annotations

import httpx
import pytest

from tests.service.conftest import build_rooms, running_server
from visloc.errors import OptionError
from visloc.service.limits import host_name
from visloc.service.options import ServiceOptions
from visloc.service.security import (
    ApiKeys,
    RateLimiter,
    key_from_headers,
    origin_allowed,
    origin_of,
)

KEY = "k3y-for-the-tests-0123456789"
OTHER = "another-key-for-tests-987654"
HOSTILE = "<img src=x onerror=alert(1)>"
ALLOWED = "https://app.example"


@pytest.fixture(scope="module")
def keyed(tmp_path_factory):
    root = tmp_path_factory.mktemp("keyed")
    db = build_rooms(root, name=HOSTILE)
    keys = root / "keys.txt"
    keys.write_text(f"# the tests' keys\n{KEY}\n{OTHER}  # a second client\n")
    options = ["--workers", "1", "--api-keys", str(keys), "--rate-limit", "0.2"]
    options += ["--burst", "8", "--cors-origin", ALLOWED, "--auth-rate-limit", "0.5"]
    with running_server(db, *options, log=root / "server.log") as running:
        yield running


@pytest.fixture(scope="module")
def open_service(tmp_path_factory):
    """No keys: what DNS rebinding would reach, and a page whose title names the map."""
    root = tmp_path_factory.mktemp("open")
    db = build_rooms(root, name=HOSTILE)
    with running_server(db, "--workers", "1", log=root / "server.log") as running:
        yield running


def test_every_route_but_health_and_the_page_needs_a_key(keyed):
    assert httpx.get(f"{keyed.url}/health").status_code == 200
    for path in ("/map.json", "/metrics", "/docs", "/openapi.json", "/views/1"):
        refused = httpx.get(f"{keyed.url}{path}")
        assert refused.status_code == 401 and refused.json()["error"] == "Unauthorized", path
    assert httpx.post(f"{keyed.url}/locate", files={"image": ("a", b"x")}).status_code == 401
    wrong = httpx.get(f"{keyed.url}/map.json", headers={"X-API-Key": "not-a-key-at-all-000"})
    assert wrong.status_code == 401
    # A key in the URL lands in history and logs: it is not accepted there.
    assert httpx.get(f"{keyed.url}/map.json?key={KEY}").status_code == 401
    bearer = httpx.get(f"{keyed.url}/map.json", headers={"Authorization": f"Bearer {KEY}"})
    assert bearer.status_code == 200 and bearer.json()["name"] == HOSTILE
    assert httpx.get(f"{keyed.url}/map.json", headers={"X-API-Key": OTHER}).status_code == 200
    # The page opens without a key, and holds nothing of the map (it asks for the key).
    page = httpx.get(f"{keyed.url}/")
    assert page.status_code == 200 and "keyform" in page.text
    assert "onerror" not in page.text and "<title>visloc</title>" in page.text


def test_the_page_escapes_the_map_name_and_sends_security_headers(open_service):
    page = httpx.get(f"{open_service.url}/")
    assert HOSTILE not in page.text
    assert "&lt;img src=x onerror=alert(1)&gt;" in page.text
    policy = page.headers["content-security-policy"]
    nonce = policy.split("'nonce-", 1)[1].split("'", 1)[0]
    assert len(nonce) >= 16 and "unsafe-inline" not in policy
    assert "default-src 'none'" in policy and "frame-ancestors 'none'" in policy
    # The page's one script and one style carry the nonce; nothing else is inline.
    assert page.text.count(f'nonce="{nonce}"') == 2 and page.text.count("<script") == 1
    assert " style=" not in page.text and " onclick=" not in page.text
    assert page.headers["x-frame-options"] == "DENY"
    assert page.headers["referrer-policy"] == "no-referrer"
    assert page.headers["x-content-type-options"] == "nosniff"
    again = httpx.get(f"{open_service.url}/").headers["content-security-policy"]
    assert again != policy  # a nonce per response


def test_origin_is_scheme_host_and_port_and_host_is_checked(open_service):
    url, port = open_service.url, open_service.port
    assert httpx.get(f"{url}/map.json", headers={"Origin": url}).status_code == 200
    localhost = httpx.get(f"{url}/map.json", headers={"Origin": f"http://localhost:{port}"})
    assert localhost.status_code == 200
    for origin in (f"https://127.0.0.1:{port}", f"http://127.0.0.1:{port + 1}", "null"):
        refused = httpx.get(f"{url}/map.json", headers={"Origin": origin})
        assert refused.status_code == 403, origin
        assert refused.json()["error"] == "OriginNotAllowed"
    # DNS rebinding: a page at evil.example whose name resolves to this machine.
    rebinding = {"Host": f"evil.example:{port}", "Origin": f"http://evil.example:{port}"}
    for path in ("/map.json", "/", "/health"):
        refused = httpx.get(f"{url}{path}", headers=rebinding)
        assert refused.status_code == 400 and refused.json()["error"] == "HostNotAllowed", path
    assert httpx.get(f"{url}/health", headers={"Host": f"localhost:{port}"}).status_code == 200


def test_cors_is_off_but_for_the_allowed_origin(keyed):
    headers = {"X-API-Key": KEY}
    foreign = httpx.get(
        f"{keyed.url}/map.json", headers=headers | {"Origin": "https://evil.example"}
    )
    assert foreign.status_code == 403 and foreign.json()["error"] == "OriginNotAllowed"
    assert "access-control-allow-origin" not in foreign.headers
    allowed = httpx.get(f"{keyed.url}/map.json", headers=headers | {"Origin": ALLOWED})
    assert allowed.status_code == 200
    assert allowed.headers["access-control-allow-origin"] == ALLOWED
    preflight = httpx.options(
        f"{keyed.url}/locate",
        headers={
            "Origin": ALLOWED,
            "Access-Control-Request-Method": "POST",
            "Access-Control-Request-Headers": "X-API-Key",
        },
    )
    assert (
        preflight.status_code == 200 and "POST" in preflight.headers["access-control-allow-methods"]
    )
    own = httpx.get(f"{keyed.url}/map.json", headers=headers | {"Origin": keyed.url})
    assert own.status_code == 200  # the page's own origin


def test_each_key_has_its_own_rate_limit(keyed):
    headers = {"X-API-Key": OTHER}
    answers = [httpx.get(f"{keyed.url}/metrics", headers=headers) for _ in range(12)]
    statuses = [a.status_code for a in answers]
    assert statuses[:6] == [200] * 6 and statuses[-1] == 429
    # The refused answer itself (a request after it may find the bucket refilled, on a slow
    # machine, and get the metrics).
    limited = answers[-1]
    assert limited.json()["error"] == "RateLimited" and int(limited.headers["retry-after"]) >= 1
    assert httpx.get(f"{keyed.url}/health").status_code == 200  # never limited
    # The other key's bucket is untouched by this one's.
    assert httpx.get(f"{keyed.url}/map.json", headers={"X-API-Key": KEY}).status_code == 200


def test_keys_are_read_from_a_file(tmp_path):
    short = tmp_path / "short.txt"
    short.write_text("tooshort\n")
    with pytest.raises(OptionError, match="16 characters"):
        ApiKeys.from_file(short)
    empty = tmp_path / "empty.txt"
    empty.write_text("# nothing\n\n")
    with pytest.raises(OptionError, match="no API key"):
        ApiKeys.from_file(empty)
    keys = ApiKeys([KEY])
    assert keys.identify(KEY) is not None and keys.identify(OTHER) is None
    assert keys.identify(None) is None
    assert key_from_headers(f"Bearer {KEY}", None) == KEY
    assert key_from_headers("Basic abc", None) is None
    assert key_from_headers(None, f" {KEY} ") == KEY


def test_rate_limiter_and_origins():
    limiter = RateLimiter(rate=1.0, burst=2)
    assert [limiter.acquire("a") == 0 for _ in range(3)] == [True, True, False]
    assert limiter.acquire("b") == 0  # per client
    assert 0 < limiter.acquire("a") <= 1.0
    assert not RateLimiter(rate=0, burst=1).enabled
    own = frozenset(["http://h:1"])
    assert origin_allowed(None, own, None)
    assert origin_allowed("http://h:1", own, None)
    assert origin_allowed("HTTP://H:1/", own, None)  # origins compare normalised
    assert not origin_allowed("https://h:1", own, None)
    assert not origin_allowed("http://h:2", own, None)
    assert not origin_allowed("http://other:1", own, None)
    assert not origin_allowed("null", own, None)
    assert origin_allowed(ALLOWED, own, ALLOWED)
    # Any Host answered (--allowed-hosts '*'): the request's own scheme and host.
    assert origin_allowed("http://h:1", None, None, host="h:1")
    assert not origin_allowed("https://h:1", None, None, scheme="http", host="h:1")
    assert origin_of("https://App.Example:443/path") == "https://app.example"
    assert origin_of("http://[::1]:8000") == "http://[::1]:8000"
    with pytest.raises(OptionError):
        origin_of("ftp://x")


def test_service_options_are_bounded_and_hosts_default_to_the_bind():
    with pytest.raises(OptionError, match="--deadline must lie in"):
        ServiceOptions(deadline_s=0)
    with pytest.raises(OptionError, match="--max-connections-per-ip must lie in"):
        ServiceOptions(max_connections_per_ip=0)
    options = ServiceOptions(bind_host="127.0.0.1", port=8123)
    assert options.host_names == frozenset(["127.0.0.1", "localhost", "::1"])
    assert "http://localhost:8123" in options.own_origins
    public = ServiceOptions(public_url="https://visloc.example/app", allowed_hosts=("10.0.0.2",))
    assert public.own_origins == frozenset(["https://visloc.example"])
    assert public.host_names == frozenset(["10.0.0.2", "visloc.example"])
    assert ServiceOptions(allowed_hosts=("*",)).host_names is None
    assert host_name("[::1]:80") == "::1" and host_name("Example.COM:8000") == "example.com"
    assert host_name("example.com") == "example.com"


def test_requests_without_a_valid_key_are_rate_limited_per_address(keyed):
    """Before authentication: a flood without a key is answered 429 from the address's
    bucket (0.5 a second, burst 8), not 401 for ever. (Last: it drains this address.)"""
    statuses = [httpx.get(f"{keyed.url}/map.json").status_code for _ in range(30)]
    assert set(statuses) <= {401, 429} and statuses.count(429) >= 20, statuses
    # A wrong key draws on the same bucket. The bucket refills a token every 2 s while the
    # flood runs (30 requests take about that on a loaded machine): the first of two requests
    # in a row may take it, the second cannot.
    wrong = {"X-API-Key": "wrong-key-0123456789"}
    limited = [httpx.get(f"{keyed.url}/metrics", headers=wrong) for _ in range(2)]
    assert limited[-1].status_code == 429, [r.status_code for r in limited]
    assert int(limited[-1].headers["retry-after"]) >= 1
    # A valid key has its own bucket: the flood did not lock it out.
    assert httpx.get(f"{keyed.url}/map.json", headers={"X-API-Key": KEY}).status_code == 200
    assert httpx.get(f"{keyed.url}/health").status_code == 200
