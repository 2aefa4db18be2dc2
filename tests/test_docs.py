"""The documentation cannot drift: its examples run, its links resolve, the site builds.

- every ``console`` block of the README and of docs/ is run and its output compared
  (tests/doc_examples.py says how a block is written; vcan blocks run in the vcan tier);
- every ``dyrac ...`` line of a shell block parses with the command's current parser;
- every relative link of the README reaches a file, and its ``#anchor`` a heading there;
- the site builds with warnings as errors (broken cross-references, anchors, toctrees);
- the results blocks written by the benchmarks are whole and unedited (benchmarks/results_page.py).
"""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest

from . import doc_examples as dx

BLOCKS = dx.console_blocks()


def _params(vcan: bool) -> list:
    return [pytest.param(b, id=b.id, marks=[pytest.mark.vcan] if vcan else [])
            for b in BLOCKS if b.vcan == vcan]


@pytest.mark.parametrize("block", _params(vcan=False))
@pytest.mark.slow
def test_console_example(block, tmp_path):
    if block.not_run is not None:
        assert block.not_run, f"{block.id}: say why the block is not run"
        pytest.skip(f"not run: {block.not_run}")
    stamp = dx.ROOT / ".venv" / ".dyrac-installed"
    if any(c.text.startswith(("scripts/demo", "scripts/setup")) for c in block.commands) and (
            not stamp.exists() or stamp.stat().st_mtime < (dx.ROOT / "pyproject.toml").stat().st_mtime):
        pytest.fail(f"{block.id}: .venv is older than pyproject.toml, so scripts/setup would install "
                    "first and print what pip says: run scripts/setup, then the tests")
    failures = dx.run_block(block, dx.example_folder(tmp_path / "ex"))
    assert not failures, f"{block.id}:\n" + "\n\n".join(failures)


@pytest.mark.parametrize("block", _params(vcan=True))
def test_console_example_on_vcan(block, tmp_path, vcan):
    if block.not_run is not None:
        pytest.skip(f"not run: {block.not_run}")
    failures = dx.run_block(block, dx.example_folder(tmp_path / "ex"),
                            wait_for_background=dx.wait_for_new_frames(dx.channel_of))
    assert not failures, f"{block.id}:\n" + "\n\n".join(failures)


def test_the_docs_have_examples_that_run():
    """The runner finds the examples: the README's demo, the bus load, the identity among them."""
    run = [b for b in BLOCKS if b.not_run is None]
    commands = {c.text for b in run for c in b.commands}
    assert {"scripts/demo", "dyrac busload", "python -m dyrac.dbc", "dyrac --version"} <= commands, commands
    assert len(run) >= 10
    assert all(b.not_run for b in BLOCKS if b.not_run is not None), "a not-run block without its reason"


def test_not_run_blocks_say_why():
    for b in BLOCKS:
        if "caption" in b.options and b.options["caption"].lower().startswith("not run"):
            assert b.not_run, f"{b.id}: write the caption as `{dx.NOT_RUN} <why>`"


def _shell_lines() -> list:
    out = []
    for page in dx.PAGES:
        for b in dx.fenced_blocks(page):
            if b.language in ("sh", "bash", "shell"):
                joined, start = "", None
                for n, line in enumerate(b.body, start=b.line + 1):
                    start = start or n
                    joined += line.rstrip("\\") + " "
                    if not line.endswith("\\"):
                        argv = dx.dyrac_argv(joined)
                        if argv is not None:
                            out.append(pytest.param(argv, id=f"{page.relative_to(dx.ROOT)}:{start}"))
                        joined, start = "", None
            elif b.language == "console":
                for c in dx.parse_console(b).commands:
                    argv = dx.dyrac_argv(c.text)
                    if argv is not None and b.not_run is not None:
                        out.append(pytest.param(argv, id=f"{page.relative_to(dx.ROOT)}:{c.line}"))
    return out


SHELL_LINES = _shell_lines()


@pytest.fixture(scope="module")
def parser():
    from dyrac.cli.main import build_parser

    return build_parser()


@pytest.mark.parametrize("argv", SHELL_LINES)
def test_shown_commands_parse(argv, parser, capsys):
    """A `dyrac ...` line shown without its output (or not run) still names real options."""
    try:
        parser.parse_args(argv)
    except SystemExit as exc:
        err = capsys.readouterr().err.strip()
        pytest.fail(f"`dyrac {' '.join(argv)}` no longer parses (exit {exc.code}): {err}")


def test_shell_lines_are_found():
    assert len(SHELL_LINES) >= 20


def _slug(heading: str) -> str:
    """The anchor GitHub (and MyST's heading anchors) give a heading."""
    text = re.sub(r"[`*_]|\[([^\]]*)\]\([^)]*\)", lambda m: m.group(1) or "", heading.strip().lower())
    text = re.sub(r"[^\w\- ]", "", text)
    return text.replace(" ", "-")


def _anchors(page: Path) -> set[str]:
    found, in_fence = set(), False
    for line in page.read_text(encoding="utf-8").splitlines():
        if line.lstrip().startswith(("```", "~~~")):
            in_fence = not in_fence
        elif not in_fence and re.match(r"^#{1,6} ", line):
            found.add(_slug(line.lstrip("#")))
    return found


def broken_links(page: Path) -> list[str]:
    """The relative links of a markdown page (outside the site) that reach no file or heading."""
    bad, links = [], re.findall(r"\]\(([^)\s]+)\)", page.read_text(encoding="utf-8"))
    for link in links:
        if re.match(r"^[a-z]+:", link):
            continue
        target, _, anchor = link.partition("#")
        path = (page.parent / target) if target else page
        if not path.exists():
            bad.append(f"{link}: no such file")
        elif anchor and anchor not in _anchors(path):
            bad.append(f"{link}: no such heading in {target or page.name}")
    return bad


def test_readme_links_resolve():
    text = (dx.ROOT / "README.md").read_text(encoding="utf-8")
    assert len(re.findall(r"\]\(docs/", text)) >= 20
    assert not broken_links(dx.ROOT / "README.md")


def test_the_link_check_catches_a_missing_page_and_anchor(tmp_path):
    (tmp_path / "docs").mkdir()
    (tmp_path / "docs" / "a.md").write_text("# A page\n\n## Bus options\n", encoding="utf-8")
    page = tmp_path / "README.md"
    page.write_text("[ok](docs/a.md#bus-options) [gone](docs/b.md) [typo](docs/a.md#bus-option) "
                    "[web](https://example.org/x)\n", encoding="utf-8")
    assert broken_links(page) == ["docs/b.md: no such file", "docs/a.md#bus-option: no such heading in docs/a.md"]


def test_slugs_as_github_makes_them():
    assert _slug("Adapters and CAN FD timing") == "adapters-and-can-fd-timing"
    assert _slug("The trace (`--trace FILE.csv`)") == "the-trace---trace-filecsv"
    assert _slug("Bring-up: `dyrac check`") == "bring-up-dyrac-check"


@pytest.mark.slow
def test_the_site_builds_with_warnings_as_errors(tmp_path):
    """scripts/docs's build: a broken link, anchor, toctree or directive fails it."""
    r = subprocess.run([sys.executable, "-m", "sphinx", "-W", "--keep-going", "-q", "-b", "html",
                        "-d", str(tmp_path / "doctrees"), str(dx.ROOT / "docs"), str(tmp_path / "html")],
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stdout + r.stderr
    html = (tmp_path / "html" / "cli" / "reference.html").read_text(encoding="utf-8")
    assert "dyrac sim" in html and "--duration" in html


def _results_pages() -> list[Path]:
    return [p for p in (dx.ROOT / "docs").rglob("*.md")
            if re.search(r"^<!-- results: ", p.read_text(encoding="utf-8"), re.M)]


def test_results_blocks_are_as_their_benchmark_wrote_them():
    sys.path.insert(0, str(dx.ROOT / "benchmarks"))
    import results_page

    pages = _results_pages()
    assert dx.ROOT / "docs" / "benchmarks" / "results.md" in pages
    for page in pages:
        text = page.read_text(encoding="utf-8")
        found = results_page.blocks(text)
        starts = re.findall(r"^<!-- results: ", text, re.M)
        assert len(starts) == len(found), f"{page}: a results block without its end line"
        for name, (body, sha) in found.items():
            assert results_page.digest(body) == sha, (
                f"{page.relative_to(dx.ROOT)}: block {name} was edited by hand; run its command "
                f"with --record again")


def test_a_results_block_is_replaced_whole_and_an_edit_is_caught(tmp_path):
    sys.path.insert(0, str(dx.ROOT / "benchmarks"))
    import results_page

    page = tmp_path / "results.md"
    page.write_text("# Results\n\n## Core\n\ntext of the page\n", encoding="utf-8")
    results_page.write("bench_x", "speed 1.0x\n", "python benchmarks/bench_x.py --record", page)
    results_page.write("bench_y", "other\n", "python benchmarks/bench_y.py --record", page)
    results_page.write("bench_x", "speed 2.0x\n", "python benchmarks/bench_x.py --record", page)
    text = page.read_text(encoding="utf-8")
    assert "text of the page" in text and "speed 2.0x" in text and "speed 1.0x" not in text
    assert text.count("<!-- results: bench_x -->") == 1 and "## bench_y" in text
    body, sha = results_page.blocks(text)["bench_x"]
    assert results_page.digest(body) == sha
    assert "Recorded 20" in body and " cores" in body and "`python benchmarks/bench_x.py --record`" in body
    edited = text.replace("speed 2.0x", "speed 9.0x")
    body, sha = results_page.blocks(edited)["bench_x"]
    assert results_page.digest(body) != sha
    assert not list(tmp_path.glob(".results-*")), "a temporary file was left behind"


# --- the example runner itself: shown failing against stale examples ---------------------------

def _block(tmp_path: Path, text: str) -> "dx.Block":
    page = tmp_path / "page.md"
    page.write_text(text, encoding="utf-8")
    blocks = dx.console_blocks([page])
    assert len(blocks) == 1
    return blocks[0]


def _run(tmp_path: Path, text: str) -> list[str]:
    return dx.run_block(_block(tmp_path, text), dx.example_folder(tmp_path / "ex"))


def test_a_stale_output_fails_and_a_placeholder_matches_what_varies(tmp_path):
    stale = _run(tmp_path, "```console\n$ echo 'worst-case load: 44.6%'\nworst-case load: 43.3%\n```\n")
    assert len(stale) == 1 and "-worst-case load: 43.3%" in stale[0] and "+worst-case load: 44.6%" in stale[0]
    assert not _run(tmp_path, "```console\n$ echo 'in 0.192 s (15.6x real time)'\nin <n> s (<n>x real time)\n```\n")
    assert _run(tmp_path, "```console\n$ echo 'in 0.192 s'\nin <n> s (<n>x real time)\n```\n")


def test_placeholders():
    assert dx.matches(["took <n> s, <n>x, <n>"], "took 0.192 s, -1.5e-06x, 12\n")
    assert not dx.matches(["took <n> s"], "took fast s\n")
    assert dx.matches(["at <date> UTC, <time> left"], "at 2026-12-15 20:47:43 UTC, 0:13 left\n")
    assert dx.matches(["wrote <path>"], "wrote out/x/bode.png\n")
    assert not dx.matches(["wrote <path>"], "wrote two words\n")
    assert dx.matches(["first", "...", "last"], "first\nlast\n")
    assert dx.matches(["first", "...", "last"], "first\na\nb\nlast\n")
    assert not dx.matches(["first", "...", "last"], "first\na\nlast\nmore\n")
    assert dx.matches(["a <any>"], "a whatever: 1, 2\n") and not dx.matches(["a <any>"], "a x\nb\n")
    assert dx.matches(["max <= 16 ms (<n> ms)"], "max <= 16 ms (10.00 ms)\n")  # a literal "<" is literal
    assert dx.matches(["x"], "x   \n\n\n")  # trailing spaces and blank lines do not count


def test_an_exit_status_must_be_shown(tmp_path):
    failed = _run(tmp_path, "```console\n$ sh -c 'echo no; exit 2'\nno\n```\n")
    assert len(failed) == 1 and "exited 2 (shown: 0)" in failed[0]
    assert not _run(tmp_path, "```console\n$ sh -c 'echo no; exit 2'\nno\n[exit 2]\n```\n")
    assert _run(tmp_path, "```console\n$ true\n[exit 1]\n```\n")


def test_commands_share_the_folder_and_background_ones_are_stopped(tmp_path):
    text = ("```console\n$ sleep 600 &\n$ printf 'x = 1\\n' > f.toml\n$ cat f.toml\nx = 1\n"
            "$ ls -d dbc scripts\ndbc\nscripts\n```\n")
    block = _block(tmp_path, text)
    assert block.commands[0].background and block.commands[0].text == "sleep 600"
    start = __import__("time").monotonic()
    assert not dx.run_block(block, dx.example_folder(tmp_path / "ex"))
    assert __import__("time").monotonic() - start < 60
    assert (tmp_path / "ex" / "f.toml").exists() and not (dx.ROOT / "f.toml").exists()
    assert subprocess.run(["pgrep", "-f", "^sleep 600$"], capture_output=True).returncode != 0


def test_block_options_and_continuations(tmp_path):
    b = _block(tmp_path, "```{code-block} console\n:class: vcan\n\n$ echo a \\\n  b\na b\n```\n")
    assert b.vcan and b.not_run is None and b.commands[0].text == "echo a b"
    b = _block(tmp_path, "```{code-block} console\n:caption: Not run by the tests: takes an hour\n\n"
                         "$ sleep 3600\n```\n")
    assert b.not_run == "takes an hour"
    with pytest.raises(ValueError, match="output before the first"):
        _block(tmp_path, "```console\noutput\n$ echo\n```\n")


def test_shell_lines_are_parsed_as_the_command_would():
    assert dx.dyrac_argv("sudo dyrac check -i socketcan -c can0   # bring-up") == ["check", "-i", "socketcan", "-c", "can0"]
    assert dx.dyrac_argv(".venv/bin/dyrac sim --mode L &") == ["sim", "--mode", "L"]
    assert dx.dyrac_argv("make -C firmware") is None


def test_a_renamed_option_in_a_shell_block_fails(parser, capsys):
    with pytest.raises(SystemExit):
        parser.parse_args(["sim", "--operater", "step"])


# --- the command reference ----------------------------------------------------------------------

def test_the_reference_has_every_command_and_option(parser):
    import argparse

    sys.path.insert(0, str(dx.ROOT / "docs" / "_ext"))
    import cli_reference

    text = cli_reference.render()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    for name, p in sub.choices.items():
        assert f"\n## dyrac {name}\n" in text
        for a in p._actions:
            if a.help == argparse.SUPPRESS:
                continue
            for opt in a.option_strings:
                if opt not in ("-h", "--help"):
                    assert opt in text, f"dyrac {name} {opt} is not in the reference"


@pytest.mark.slow
def test_the_build_fails_on_a_broken_anchor(tmp_path):
    """The build's warnings-as-errors is what catches broken links: shown on a two-page site."""
    src = tmp_path / "src"
    src.mkdir()
    (src / "index.md").write_text("# Home\n\n```{toctree}\ncli/reference\nother\n```\n\n"
                                  "[fine](other.md#a-heading)\n", encoding="utf-8")
    (src / "other.md").write_text("# Other\n\n## A heading\n\n[broken](index.md#no-such-heading)\n",
                                  encoding="utf-8")
    r = subprocess.run([sys.executable, "-m", "sphinx", "-W", "--keep-going", "-q", "-b", "html",
                        "-c", str(dx.ROOT / "docs"), str(src), str(tmp_path / "html")],
                       capture_output=True, text=True, timeout=600)
    assert r.returncode != 0 and "no-such-heading" in r.stderr, r.stderr
    assert "a-heading" not in r.stderr
