"""The documentation's examples as tests: find them, run them, compare what they print.

A fenced block whose language is ``console`` is a shell session: every line that starts with
``$ `` is a command (a line ending in ``\\`` continues on the next), the lines after it, up to the
next command, are what it prints (stdout and stderr together). Its exit status must be 0 unless
its output ends with a line ``[exit N]``. A command ending in `` &`` starts in the background
and is stopped (SIGTERM) when the block ends.

What varies from run to run is written as a placeholder:

- ``<n>``: a number (``3``, ``-0.25``, ``15.6``, ``1e-06``);
- ``<time>``: a clock time or duration made of digits, ``:`` and ``.`` (``0:13``, ``20:47:43``);
- ``<date>``: a date, with a time of day or not (``2026-12-15``, ``2026-12-15 20:47:43``);
- ``<path>``: a path or any other word without spaces;
- ``<any>``: anything up to the end of what follows it on the line (possibly nothing);
- a line holding only ``...``: any number of lines, none included.

Anything else is compared literally, after trailing spaces are dropped from every line.

The block can also be written as a ``{code-block} console`` directive, whose options say more:
``:class: vcan`` runs it in the vcan tier (with vcan0 up), and a ``:caption:`` that starts with
``Not run by the tests:`` followed by the reason marks a block that is shown but not run, for
examples that would take minutes (the caption shows the reason to the reader).

Every block runs in a folder of its own, which holds a link to each top-level entry of the
checkout (``dbc``, ``scripts``, ``firmware``, ...), so commands read the repository's files
while whatever they write lands in that folder. Each command runs in its own ``bash -c``,
with the virtual environment's ``bin`` first on ``PATH`` (``dyrac``, ``python``).
"""

from __future__ import annotations

import difflib
import os
import re
import shlex
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Iterator

ROOT = Path(__file__).resolve().parent.parent
#: the pages whose examples are run: the README and every page of the site
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").rglob("*.md"))]
#: links to these top-level entries of the checkout are not made in an example's folder
NOT_LINKED = {".git", "out", "build", ".pytest_cache", ".hypothesis"}
NOT_RUN = "Not run by the tests:"
COMMAND_TIMEOUT = 300.0  #: seconds; an example that takes longer must be marked not run

PLACEHOLDERS = {
    "<n>": r"[-+]?(?:\d+(?:\.\d*)?|\.\d+)(?:[eE][-+]?\d+)?",
    "<time>": r"[\d:.]*\d[\d:.]*",
    "<date>": r"\d{4}-\d\d-\d\d(?:[ T]\d\d:\d\d(?::\d\d(?:\.\d+)?)?)?",
    "<path>": r"\S+",
    "<any>": r"[^\n]*",
}
_PLACEHOLDER = re.compile("|".join(re.escape(p) for p in PLACEHOLDERS))
_FENCE = re.compile(r"^(?P<indent>\s*)(?P<fence>`{3,}|~{3,})\s*(?P<info>[^`]*)$")
_EXIT = re.compile(r"^\[exit (\d+)\]$")


@dataclass
class Command:
    line: int                      #: line of the page where the command starts
    text: str                      #: the command, continuation lines joined
    expected: list[str] = field(default_factory=list)
    background: bool = False

    @property
    def expected_status(self) -> int:
        if self.expected and _EXIT.match(self.expected[-1]):
            return int(_EXIT.match(self.expected[-1]).group(1))  # type: ignore[union-attr]
        return 0

    @property
    def expected_output(self) -> list[str]:
        return self.expected[:-1] if self.expected and _EXIT.match(self.expected[-1]) else self.expected


@dataclass
class Block:
    page: Path
    line: int                      #: line of the opening fence
    language: str
    options: dict[str, str]
    body: list[str]
    commands: list[Command] = field(default_factory=list)

    @property
    def id(self) -> str:
        page = self.page.relative_to(ROOT) if self.page.is_relative_to(ROOT) else self.page
        return f"{page}:{self.line}"

    @property
    def vcan(self) -> bool:
        return "vcan" in self.options.get("class", "").split()

    @property
    def not_run(self) -> str | None:
        """The reason a block is not run (the caption's), or None."""
        cap = self.options.get("caption", "")
        return cap[len(NOT_RUN):].strip() if cap.startswith(NOT_RUN) else None


def fenced_blocks(page: Path) -> Iterator[Block]:
    """Every fenced code block of a markdown page, with its language and directive options."""
    lines = page.read_text(encoding="utf-8").splitlines()
    i = 0
    while i < len(lines):
        m = _FENCE.match(lines[i])
        if not m:
            i += 1
            continue
        indent, fence, info = len(m["indent"]), m["fence"], m["info"].strip()
        start, body = i + 1, []
        i += 1
        while i < len(lines):
            close = lines[i].strip()
            if close.startswith(fence[0] * len(fence)) and not close.strip(fence[0]):
                break
            body.append(lines[i][indent:] if lines[i][:indent].strip() == "" else lines[i].lstrip())
            i += 1
        i += 1
        options: dict[str, str] = {}
        language = info.split()[0] if info else ""
        d = re.match(r"^\{(code-block|code|sourcecode)\}\s*(\S*)", info)
        if d:
            language = d.group(2)
            while body and re.match(r"^:[\w-]+:", body[0]):
                key, _, value = body.pop(0)[1:].partition(":")
                options[key.strip()] = value.strip().strip('"')
                start += 1
            if body and not body[0].strip():
                body.pop(0)
                start += 1
        yield Block(page, start, language, options, body)


def parse_console(block: Block) -> Block:
    """Split a console block into its commands and their expected output."""
    current: Command | None = None
    lines = iter(enumerate(block.body, start=block.line + 1))
    for n, text in lines:
        if text.startswith("$ "):
            cmd = text[2:]
            while cmd.endswith("\\"):
                _, more = next(lines)
                cmd = cmd[:-1].rstrip() + " " + more.strip()
            current = Command(n, cmd.strip())
            if current.text.endswith("&") and not current.text.endswith("&&"):
                current.text, current.background = current.text[:-1].rstrip(), True
            block.commands.append(current)
        elif current is None:
            if text.strip():
                raise ValueError(f"{block.id}: console block: output before the first `$ ` command: {text!r}")
        else:
            current.expected.append(text.rstrip())
    for c in block.commands:
        while c.expected and not c.expected[-1]:
            c.expected.pop()
        if c.background and c.expected:
            raise ValueError(f"{block.id}: a background command (`&`) shows no output: {c.text}")
    if not block.commands:
        raise ValueError(f"{block.id}: console block without a `$ ` command")
    return block


def console_blocks(pages: list[Path] | None = None) -> list[Block]:
    return [parse_console(b) for page in (pages or PAGES) for b in fenced_blocks(page)
            if b.language == "console"]


def pattern(expected: list[str]) -> re.Pattern[str]:
    """The regular expression that an output (lines joined by newlines, one at the end) must match."""
    parts = []
    for line in expected:
        if line.strip() == "...":
            parts.append(r"(?:[^\n]*\n)*?")
            continue
        rx, pos = "", 0
        for m in _PLACEHOLDER.finditer(line):
            rx += re.escape(line[pos:m.start()]) + PLACEHOLDERS[m.group()]
            pos = m.end()
        rx += re.escape(line[pos:])
        parts.append(rx + r"\n")
    return re.compile("".join(parts))


def normalise(output: str) -> str:
    lines = [ln.rstrip() for ln in output.replace("\r\n", "\n").split("\n")]
    while lines and not lines[-1]:
        lines.pop()
    return "".join(ln + "\n" for ln in lines)


def matches(expected: list[str], output: str) -> bool:
    return pattern(expected).fullmatch(normalise(output)) is not None


def mismatch(command: Command, output: str, status: int) -> str:
    diff = "\n".join(difflib.unified_diff(command.expected_output, normalise(output).splitlines(),
                                          "shown in the docs", "printed now", lineterm=""))
    return (f"`{command.text}` (line {command.line}) exited {status} "
            f"(shown: {command.expected_status}); its output differs:\n{diff}")


def example_folder(tmp: Path) -> Path:
    """A folder that looks like the checkout: a link to each of its top-level entries."""
    tmp.mkdir(parents=True, exist_ok=True)
    for entry in ROOT.iterdir():
        if entry.name not in NOT_LINKED and not (tmp / entry.name).exists():
            (tmp / entry.name).symlink_to(entry)
    return tmp


def environment() -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith(("CAN_", "PYTEST_", "COV_"))}
    env["PATH"] = f"{Path(sys.executable).parent}{os.pathsep}{env.get('PATH', '')}"
    env.update(COLUMNS="100", TZ="UTC", LC_ALL="C.UTF-8", PYTHONUNBUFFERED="1")
    env.pop("VIRTUAL_ENV", None)
    return env


def run_block(block: Block, folder: Path,
              wait_for_background: Callable[[Command], None] | None = None) -> list[str]:
    """Run every command of a block in ``folder``; the list of mismatches (empty: all as shown)."""
    env, failures, background = environment(), [], []
    try:
        for c in block.commands:
            if c.background:
                background.append(subprocess.Popen(["bash", "-c", c.text], cwd=folder, env=env,
                                                   stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                                                   stderr=subprocess.DEVNULL, start_new_session=True))
                if wait_for_background is not None:
                    wait_for_background(c)
                continue
            try:
                r = subprocess.run(["bash", "-c", c.text], cwd=folder, env=env, stdin=subprocess.DEVNULL,
                                   stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                   timeout=COMMAND_TIMEOUT)
            except subprocess.TimeoutExpired:
                failures.append(f"`{c.text}` (line {c.line}) took more than {COMMAND_TIMEOUT:g} s: "
                                f"mark the block `{NOT_RUN} ...` with the reason, or make it shorter")
                continue
            out = r.stdout.decode("utf-8", "replace")
            if r.returncode != c.expected_status or not matches(c.expected_output, out):
                failures.append(mismatch(c, out, r.returncode))
    finally:
        for p in background:
            stop(p)
    return failures


def stop(p: subprocess.Popen) -> None:
    if p.poll() is None:
        try:
            os.killpg(p.pid, signal.SIGTERM)
            p.wait(timeout=10)
        except subprocess.TimeoutExpired:
            os.killpg(p.pid, signal.SIGKILL)
            p.wait()
        except ProcessLookupError:
            pass


def dyrac_argv(line: str) -> list[str] | None:
    """The arguments of a ``dyrac ...`` command line of a shell block, or None if it is not one."""
    line = line.split(" #")[0].strip()
    if not line or line.startswith("#"):
        return None
    try:
        words = shlex.split(line)
    except ValueError:
        return None
    while words and (words[0] in ("sudo", "exec") or re.match(r"^\w+=", words[0])):
        words.pop(0)
    if not words or Path(words[0]).name != "dyrac":
        return None
    words = words[1:]
    for stop_word in ("&", "&&", "|", ";", ">", "2>", "||"):
        if stop_word in words:
            words = words[:words.index(stop_word)]
    return words


def wait_for_new_frames(channel_of: Callable[[Command], str], timeout: float = 60.0) -> Callable[[Command], None]:
    """A background hook for vcan blocks: after a node starts, wait until it is on the bus.

    It waits until a CAN id that was not on the channel before the command started is seen
    (a node's status frame), so the next command finds the node there.
    """
    import can

    seen: dict[str, set[int]] = {}

    def ids(bus: can.BusABC, within: float) -> set[int]:
        got, end = set(), time.monotonic() + within
        while time.monotonic() < end:
            m = bus.recv(0.05)
            if m is not None and not m.is_error_frame:
                got.add(m.arbitration_id)
        return got

    def wait(command: Command) -> None:
        channel = channel_of(command)
        with can.Bus(interface="socketcan", channel=channel, fd=True) as bus:
            before = seen.setdefault(channel, set())
            end = time.monotonic() + timeout
            while time.monotonic() < end:
                new = ids(bus, 0.2) - before
                if new:
                    before |= new
                    time.sleep(0.2)
                    return
        raise AssertionError(f"`{command.text}` put no new frame on {channel} within {timeout:g} s")

    return wait


def channel_of(command: Command) -> str:
    words = command.text.split()
    for flag in ("--channel", "-c"):
        if flag in words and words.index(flag) + 1 < len(words):
            return words[words.index(flag) + 1]
    return "vcan0"
