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


def readme_links() -> list[tuple[str, str]]:
    text = (dx.ROOT / "README.md").read_text(encoding="utf-8")
    return re.findall(r"\]\(([^)\s]+)\)", text)


def test_readme_links_resolve():
    links = readme_links()
    assert len(links) >= 10
    for link in links:
        if re.match(r"^[a-z]+:", link):
            continue
        target, _, anchor = link.partition("#")
        path = (dx.ROOT / target) if target else dx.ROOT / "README.md"
        assert path.exists(), f"README.md links to {link}: no such file"
        if anchor:
            assert anchor in _anchors(path), f"README.md links to {link}: no such heading in {target}"


def test_slugs_as_github_makes_them():
    assert _slug("Adapters and CAN FD timing") == "adapters-and-can-fd-timing"
    assert _slug("The trace (`--trace FILE.csv`)") == "the-trace---trace-filecsv"
    assert _slug("Bring-up: `dyrac check`") == "bring-up-dyrac-check"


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
