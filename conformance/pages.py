"""``python -m dyrac.conformance.pages [--check]``: the protocol pages generated from their sources.

* ``docs/protocol/requirements.md`` from ``dbc/dyrac.requirements.toml``;
* ``docs/protocol/traceability.md`` from a run of the suite against the simulated nodes and
  every mutant (about 20 s);
* ``docs/protocol/frames.md`` from ``dbc/dyrac.dbc`` (and the envelope: the protocol identity).

Without ``--check`` it writes the pages that changed; with it, it writes nothing and exits 1
naming the pages that are stale (the tests do the same).
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any, Callable

from dyrac.dbc.reference import frames_page
from dyrac.dbc.spec import requirements_page

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs" / "protocol"


def suite_runs(cfg: dict[str, Any] | None = None) -> tuple[dict[str, list], list[dict[str, Any]]]:
    """The suite against both simulated nodes, and the mutation table of every mutant."""
    from dyrac.harness.config import load_config

    from .sim import mutation_table, run_against_sim
    from .trace import KINDS

    cfg = cfg or load_config(None)
    return {kind: run_against_sim(kind, cfg) for kind in KINDS}, mutation_table(cfg)


def pages(runs: Callable[[], tuple[dict[str, list], list[dict[str, Any]]]] = suite_runs) -> dict[Path, str]:
    """{path: text} of every generated page."""
    from .trace import traceability_page

    results, rows = runs()
    return {DOCS / "requirements.md": requirements_page(),
            DOCS / "traceability.md": traceability_page(results, rows),
            DOCS / "frames.md": frames_page()}


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    check = "--check" in args
    stale = []
    for path, text in pages().items():
        if not path.exists() or path.read_text(encoding="utf-8") != text:
            stale.append(path)
            if not check:
                path.write_text(text, encoding="utf-8")
    for path in stale:
        print(f"{'stale' if check else 'wrote'}: {path.relative_to(ROOT)}")
    return 1 if check and stale else 0


if __name__ == "__main__":
    sys.exit(main())
