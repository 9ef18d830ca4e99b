"""Who may call the service: API keys on every route but /health, per-key rate limits, the
CORS policy, and a page that escapes what it shows (a real server, a map with a hostile name)."""

from __future__ import annotations

import httpx
import pytest

from tests.service.conftest import build_rooms, running_server
from visloc.errors import OptionError
from visloc.service.security import ApiKeys, RateLimiter, key_from_headers, origin_allowed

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
    options += ["--burst", "8", "--cors-origin", ALLOWED]
    with running_server(db, *options, log=root / "server.log") as running:
        yield running


def test_every_route_but_health_needs_a_key(keyed):
    assert httpx.get(f"{keyed.url}/health").status_code == 200
    for path in ("/", "/map.json", "/metrics", "/docs", "/openapi.json", "/views/1"):
        refused = httpx.get(f"{keyed.url}{path}")
        assert refused.status_code == 401 and refused.json()["error"] == "Unauthorized", path
    assert httpx.post(f"{keyed.url}/locate", files={"image": ("a", b"x")}).status_code == 401
    wrong = httpx.get(f"{keyed.url}/map.json", headers={"X-API-Key": "not-a-key-at-all-000"})
    assert wrong.status_code == 401
    bearer = httpx.get(f"{keyed.url}/map.json", headers={"Authorization": f"Bearer {KEY}"})
    assert bearer.status_code == 200 and bearer.json()["name"] == HOSTILE
    assert httpx.get(f"{keyed.url}/map.json", headers={"X-API-Key": OTHER}).status_code == 200
    assert httpx.get(f"{keyed.url}/?key={KEY}").status_code == 200  # the page, from a link


def test_the_page_escapes_the_map_name(keyed):
    page = httpx.get(f"{keyed.url}/", headers={"X-API-Key": KEY}).text
    assert HOSTILE not in page
    assert "&lt;img src=x onerror=alert(1)&gt;" in page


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
    statuses = [httpx.get(f"{keyed.url}/metrics", headers=headers).status_code for _ in range(12)]
    assert statuses[:6] == [200] * 6 and statuses[-1] == 429
    limited = httpx.get(f"{keyed.url}/metrics", headers=headers)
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
    assert origin_allowed(None, "h:1", None)
    assert origin_allowed("http://h:1", "h:1", None)
    assert not origin_allowed("http://other:1", "h:1", None)
    assert origin_allowed(ALLOWED, "h:1", ALLOWED)
