"""Every code block of the README, run: the Python example executed as written; every
``visloc`` command of the shell blocks parsed by the real command line (each option, value
and choice, with and without its ``[optional]`` parts); every ``curl`` line sent to a real
server; ``make`` targets and ``pip`` extras found where the README says."""

from __future__ import annotations

import itertools
import json
import re
import shlex
import tomllib
from pathlib import Path

import httpx
import typer
from typer.exceptions import TyperException

from tests.service.conftest import build_rooms, running_server
from tests.synthetic import (
    random_homography,
    textured_scene,
    warped_view,
    write_image,
    write_places,
)
from visloc.cli import app
from visloc.errors import OptionError
from visloc.io.layouts import get_reader
from visloc.methods import get_method

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"


def blocks(language: str) -> list[str]:
    """The README's fenced code blocks in ``language``."""
    return re.findall(rf"^```{language}\n(.*?)^```", README.read_text(), re.S | re.M)


def shell_commands() -> list[str]:
    """Each shell command of the README's bash blocks: continuation lines joined, comments
    cut, ``&&`` chains split."""
    commands = []
    for block in blocks("bash"):
        for line in block.replace("\\\n", " ").splitlines():
            code = re.split(r"(?:^|\s)#", line, maxsplit=1)[0].strip()
            commands += [part.strip() for part in code.split("&&") if part.strip()]
    return commands


def variants(command: str) -> list[str]:
    """The command without its ``[optional]`` parts, and with each one's first choice."""
    bare = re.sub(r"\s*\[[^\[\]]*\]", "", command)
    full = re.sub(r"\[([^\[\]]*)\]", lambda m: m.group(1).split(" | ")[0], command)
    return list(dict.fromkeys([bare, full]))


def visloc_args(command: str) -> list[str]:
    """A ``visloc`` command's arguments: environment assignments before it dropped, a
    trailing ``...`` (more of the same) dropped, an option's ``...`` value made a word."""
    words = shlex.split(command)
    while words and re.fullmatch(r"[A-Z_]+=.*", words[0]):
        words = words[1:]
    assert words[0] == "visloc", command
    args = []
    for word in words[1:]:
        if word == "...":
            if args and args[-1].startswith("--"):
                args.append("x")
            continue
        args.append(word)
    return args


def parse(args: list[str]) -> None:
    """Find the subcommand and parse its arguments as the CLI would: types, choices, unknown
    options and missing arguments raise."""
    command = typer.main.get_command(app)
    depth = 0
    while depth < len(args) and args[depth] in getattr(command, "commands", {}):
        command = command.commands[args[depth]]  # type: ignore[attr-defined]
        depth += 1
    assert not hasattr(command, "commands"), f"no command at {' '.join(args[: depth + 1])!r}"
    command.make_context(" ".join(["visloc", *args[:depth]]), args[depth:])
    # The names the CLI checks only when it runs: layouts and methods.
    for option, value in itertools.pairwise(args):
        if option == "--layout":
            get_reader(value)
        elif option == "--method":
            get_method(value)


def test_every_visloc_command_of_the_readme_parses():
    commands = [c for c in shell_commands() if re.match(r"([A-Z_]+=\S+\s+)*visloc\s", c)]
    assert len(commands) > 40  # the tour, the layouts, the server, the cluster
    failures = []
    for command in commands:
        for variant in variants(command):
            try:
                parse(visloc_args(variant))
            except (TyperException, OptionError, AssertionError) as exc:
                failures.append(f"{variant}\n    {exc}")
    assert not failures, "\n".join(failures)


def test_the_other_shell_lines_name_what_exists():
    others = [c for c in shell_commands() if not re.match(r"([A-Z_]+=\S+\s+)*visloc\s", c)]
    makefile = (ROOT / "Makefile").read_text()
    extras = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"][
        "optional-dependencies"
    ]
    kinds = set()
    for command in others:
        # S=$(curl ... | jq ...): the command inside, without the pipe.
        words = shlex.split(re.sub(r"^[A-Z]+=\$\((.*?)(\s*\|.*)?\)$", r"\1", command))
        kinds.add(words[0])
        if words[0] == "make":
            assert re.search(rf"^{words[1]}:", makefile, re.M), command
        elif words[0] == "pip":
            extra = re.fullmatch(r"\.\[(\w+)\]", words[-1])
            assert extra and extra.group(1) in extras, command
        else:
            assert words[0] == "curl", command
    assert {"make", "pip", "curl"} <= kinds


def test_the_readme_python_example_runs(tmp_path, monkeypatch):
    (example,) = blocks("python")
    write_places(tmp_path / "data" / "rooms", n_places=3, views=3)
    write_places(tmp_path / "data" / "more", n_places=4, views=3)
    scene = textured_scene(101)  # room-1's scene
    write_image(tmp_path / "photo.jpg", warped_view(scene, random_homography(5, scene.shape[:2])))
    monkeypatch.chdir(tmp_path)
    printed: list[str] = []
    exec(compile(example, "README.md", "exec"), {"print": lambda *a: printed.append(str(a))})
    assert len(printed) == 4  # three places, then the answer
    assert "localized" in printed[-1] and "room-1" in printed[-1]


def curl_request(command: str, url: str, session: str | None) -> httpx.Request:
    """The request a README ``curl`` line sends, to the server at ``url``."""
    words = shlex.split(re.sub(r"^S=\$\((.*?)\s*\|.*\)$", r"\1", command))[1:]
    method, headers, files, data, target = "GET", {}, {}, {}, ""
    words = iter(words)
    for word in words:
        if word == "-X":
            method = next(words)
        elif word == "-H":
            key, _, value = next(words).partition(": ")
            headers[key] = value
        elif word == "-F":
            key, _, value = next(words).partition("=")
            method = "POST" if method == "GET" else method
            if value.startswith("@"):
                files[key] = (value[1:], Path(value[1:]).read_bytes())
            else:
                data[key] = value
        elif word.startswith("http"):
            target = re.sub(r"^https?://[^/]+", url, word).replace("$S", session or "")
    return httpx.Request(method, target, headers=headers, files=files or None, data=data or None)


def test_every_curl_line_of_the_readme_reaches_a_real_route(tmp_path, monkeypatch):
    db = build_rooms(tmp_path)
    scene = textured_scene(101)
    view = warped_view(scene, random_homography(5, scene.shape[:2]))
    for name in ("photo.jpg", "frame-0001.jpg"):
        write_image(tmp_path / name, view)
    monkeypatch.chdir(tmp_path)
    curls = [c for c in shell_commands() if re.match(r"(S=\$\()?curl\s", c)]
    assert len(curls) >= 4
    session = None
    with running_server(db, log=tmp_path / "server.log") as server, httpx.Client() as client:
        for command in curls:
            for variant in variants(command):
                reply = client.send(curl_request(variant, server.url, session))
                assert reply.status_code < 300, (variant, reply.status_code, reply.text)
                if variant.startswith("S="):
                    session = json.loads(reply.text)["session"]
    assert session is not None
