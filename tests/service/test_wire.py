"""Limits on the connection, against a real server over real sockets: slow headers and slow
bodies cut off with the JSON error, a refused body never read to its end, connections capped
per address. Each test asserts that the server closed the connection within a bound, not
only the status it sent."""

from __future__ import annotations

import json
import socket
import time

import httpx
import pytest

from tests.service.conftest import build_rooms, running_server
from visloc.service.wire import json_refusal

READ_TIMEOUT_S = 2
BODY_TIMEOUT_S = 4
MIN_RATE = 1000
PER_IP = 6


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    root = tmp_path_factory.mktemp("wire")
    db = build_rooms(root)
    options = ["--workers", "1", "--max-upload-mb", "4", "--read-timeout", str(READ_TIMEOUT_S)]
    options += ["--body-timeout", str(BODY_TIMEOUT_S), "--min-body-rate", str(MIN_RATE)]
    options += ["--max-connections-per-ip", str(PER_IP)]
    with running_server(db, *options, log=root / "server.log") as running:
        yield running


def _connect(port: int, timeout: float = 15.0) -> socket.socket:
    sock = socket.create_connection(("127.0.0.1", port), timeout=timeout)
    sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
    return sock


def _read_until_closed(sock: socket.socket, limit_s: float) -> tuple[bytes, float]:
    """Everything the server sends until it closes (or ``limit_s`` passes); and when."""
    started, received = time.monotonic(), b""
    sock.settimeout(0.2)
    while time.monotonic() - started < limit_s:
        try:
            chunk = sock.recv(65536)
        except TimeoutError:
            continue
        except ConnectionResetError:
            break
        if not chunk:
            break
        received += chunk
    return received, time.monotonic() - started


def _json_error(response: bytes) -> tuple[int, dict]:
    head, _, body = response.partition(b"\r\n\r\n")
    status = int(head.split(b" ", 2)[1])
    assert b"content-type: application/json" in head.lower(), head
    return status, json.loads(body)


_PART_HEAD = (
    b'--b\r\nContent-Disposition: form-data; name="image"; filename="a.jpg"\r\n'
    b"Content-Type: image/jpeg\r\n\r\n"
)


def _post_head(length: int) -> bytes:
    return (
        "POST /locate HTTP/1.1\r\nHost: 127.0.0.1\r\n"
        "Content-Type: multipart/form-data; boundary=b\r\n"
        f"Content-Length: {length}\r\n\r\n"
    ).encode()


def test_slow_headers_get_the_json_408_and_the_connection_closes(server):
    with _connect(server.port) as sock:
        sock.sendall(b"POST /locate HTTP/1.1\r\nHost: 127.0.0.1\r\n")
        received, took = _read_until_closed(sock, READ_TIMEOUT_S * 5)
    assert took < READ_TIMEOUT_S + 2.5
    status, body = _json_error(received)
    assert status == 408 and body["error"] == "RequestTimeout" and "headers" in body["detail"]


def test_slow_headers_of_a_keep_alive_request_get_the_json_408_too(server):
    with _connect(server.port) as sock:
        sock.sendall(b"GET /health HTTP/1.1\r\nHost: 127.0.0.1\r\n\r\n")
        first = b""
        while b'"pool"' not in first:
            first += sock.recv(65536)
        sock.sendall(b"GET /health HTTP/1.1\r\nHost: 127.0.0.1\r\n")  # never finished
        received, took = _read_until_closed(sock, READ_TIMEOUT_S * 5)
    status, body = _json_error(received)
    assert status == 408 and "headers" in body["detail"] and took < READ_TIMEOUT_S + 2.5


def _trickle(port: int, head: bytes, piece: bytes, every_s: float) -> tuple[bytes, float | None]:
    """Send ``head``, then ``piece`` every ``every_s`` seconds, reading what comes back; what
    the server sent and when it closed (None: not within 20 s)."""
    with _connect(port) as sock:
        sock.sendall(head)
        started, received = time.monotonic(), b""
        sock.settimeout(every_s)
        while time.monotonic() - started < 20:
            try:
                sock.sendall(piece)
                chunk = sock.recv(65536)
            except TimeoutError:
                continue
            except (BrokenPipeError, ConnectionResetError):
                break
            if not chunk:
                break
            received += chunk
        else:
            return received, None
    return received, time.monotonic() - started


def test_a_trickled_body_is_cut_off_by_the_minimum_rate(server):
    """One byte every 0.5 s never stalls the reader for its 2 s, but averages 2 bytes/s."""
    received, closed_after = _trickle(server.port, _post_head(5000) + _PART_HEAD, b"x", 0.5)
    assert closed_after is not None and closed_after < BODY_TIMEOUT_S + 2
    status, body = _json_error(received)
    assert status == 408 and "slower than" in body["detail"]


def test_a_steady_body_is_cut_off_by_the_whole_body_deadline(server):
    """2 KB a second passes the minimum rate, but 100 KB takes longer than the deadline."""
    received, closed_after = _trickle(
        server.port, _post_head(100_000) + _PART_HEAD, b"y" * 200, 0.1
    )
    assert closed_after is not None and BODY_TIMEOUT_S - 0.5 < closed_after < BODY_TIMEOUT_S + 3
    status, body = _json_error(received)
    assert status == 408 and "longer than" in body["detail"]


def test_a_refused_body_is_not_read_to_its_end(server):
    """413 from Content-Length: the server answers, drains for at most a second, and
    closes, however much more the client would send (6 GB in 8 s before)."""
    with _connect(server.port) as sock:
        sock.sendall(_post_head(6 * 2**30))
        started, sent, closed_after = time.monotonic(), 0, None
        sock.settimeout(1.0)
        chunk = b"z" * 65536
        while time.monotonic() - started < 15:
            try:
                sent += sock.send(chunk)
            except TimeoutError:
                continue  # the server stopped reading; its close is what we wait for
            except (BrokenPipeError, ConnectionResetError):
                closed_after = time.monotonic() - started
                break
    assert closed_after is not None and closed_after < 5, (closed_after, sent)
    # What the kernel buffers on loopback plus the drain, not the declared body.
    assert sent < 256 * 2**20, sent
    assert httpx.get(f"{server.url}/health").status_code == 200


def test_the_413_reaches_a_client_that_stops_sending(server):
    with _connect(server.port) as sock:
        sock.sendall(_post_head(200 * 2**20) + b"x" * 1024)
        received, took = _read_until_closed(sock, 10)
    status, body = _json_error(received)
    assert status == 413 and body["error"] == "UploadTooLarge"
    assert b"connection: close" in received.lower() and took < 3


def test_connections_are_capped_per_address(server):
    held = [_connect(server.port) for _ in range(PER_IP)]
    try:
        time.sleep(0.2)
        with _connect(server.port) as extra:
            received, took = _read_until_closed(extra, 5)
        status, body = _json_error(received)
        assert status == 503 and body["error"] == "TooManyConnections" and took < 2
        assert b"retry-after: 1" in received.lower()
    finally:
        for sock in held:
            sock.close()
    time.sleep(0.3)
    assert httpx.get(f"{server.url}/health").status_code == 200  # the count went down again


def test_a_client_that_leaves_mid_body_is_logged_without_a_traceback(server):
    with _connect(server.port) as sock:
        sock.sendall(_post_head(50_000) + _PART_HEAD + b"w" * 1000)
        time.sleep(0.3)
    time.sleep(1.0)
    log = "\n".join(server.log_lines())
    assert "Traceback" not in log and "ClientDisconnect" not in log
    entries = [json.loads(line) for line in server.log_lines() if line.startswith("{")]
    assert any(e["path"] == "/locate" and e["status"] == 499 for e in entries), entries[-3:]


def test_a_malformed_request_gets_the_json_400(server):
    for garbage in (b"NOT HTTP AT ALL\r\n\r\n", b"GET / HTTP/1.1\r\nHost: x\r\nBad Header\r\n\r\n"):
        with _connect(server.port) as sock:
            sock.sendall(garbage)
            received, took = _read_until_closed(sock, 5)
        status, body = _json_error(received)
        assert status == 400 and body["error"] == "BadRequest" and took < 3


def test_json_refusal_is_a_whole_response():
    response = json_refusal(503, "TooManyConnections", "x" * 400, retry_after=2)
    head, _, body = response.partition(b"\r\n\r\n")
    assert head.startswith(b"HTTP/1.1 503 Service Unavailable")
    assert b"retry-after: 2" in head and b"connection: close" in head
    assert int(head.split(b"content-length: ")[1].split(b"\r\n")[0]) == len(body)
    assert len(json.loads(body)["detail"]) == 300


def _health_ms(client: httpx.Client | None, url: str) -> float:
    started = time.perf_counter()
    answer = client.get(url) if client is not None else httpx.get(url)
    assert answer.status_code == 200
    return (time.perf_counter() - started) * 1000.0


def test_keep_alive_requests_are_not_held_back_by_nagle(server):
    """A request on a kept-alive connection costs no more than one on a new connection
    (without TCP_NODELAY each waited ~40 ms for the client's delayed ACK)."""
    url = f"{server.url}/health"
    fresh = sorted(_health_ms(None, url) for _ in range(15))
    with httpx.Client() as client:
        _health_ms(client, url)
        kept = sorted(_health_ms(client, url) for _ in range(15))
    assert kept[7] < fresh[7] + 10.0, (kept, fresh)


def _idle_from(
    addresses: list[str], port: int, per_address: int, total: int = 10_000
) -> list[socket.socket]:
    """Connections that send nothing, ``per_address`` from each loopback address (at most
    ``total``)."""
    held: list[socket.socket] = []
    for address in addresses:
        for _ in range(per_address):
            if len(held) == total:
                return held
            sock = socket.socket()
            sock.bind((address, 0))
            sock.settimeout(5)
            sock.connect(("127.0.0.1", port))
            held.append(sock)
    return held


def test_idle_sockets_from_many_addresses_cannot_starve_health(server):
    """The whole connection cap (512) held idle from other addresses, each under its own
    cap: a new connection closes the oldest idle one, and /health answers within 1 s."""
    addresses = [f"127.0.{k // 250}.{k % 250 + 2}" for k in range(86)]  # 86 x 6 = 516
    held = _idle_from(addresses, server.port, PER_IP)
    try:
        started = time.monotonic()
        answer = httpx.get(f"{server.url}/health", timeout=5)
        assert answer.status_code == 200 and time.monotonic() - started < 1.0
        # The oldest idle connection made room: the server closed it.
        held[0].settimeout(2)
        assert held[0].recv(1) == b""
    finally:
        for sock in held:
            sock.close()
    time.sleep(0.3)
    assert httpx.get(f"{server.url}/health").status_code == 200


def test_with_no_idle_connection_to_close_a_reserve_still_answers_health(server):
    """The cap held by connections in the middle of a request (not idle): the next few
    connections answer /health and nothing else."""
    addresses = [f"127.1.{k // 250}.{k % 250 + 2}" for k in range(86)]
    held = _idle_from(addresses, server.port, PER_IP, total=512)
    try:
        for sock in held:
            sock.sendall(b"GET /health HTTP/1.1\r\nHost: 127.0.0.1\r\n")  # headers unfinished
        time.sleep(0.2)
        with httpx.Client(timeout=5) as client:
            assert client.get(f"{server.url}/health").status_code == 200
        refused = httpx.get(f"{server.url}/map.json", timeout=5)
        assert refused.status_code == 503 and refused.json()["error"] == "TooManyConnections"
        assert refused.headers["retry-after"] == "1"
    finally:
        for sock in held:
            sock.close()
