"""Sphinx configuration of the dyrac-bench documentation (MyST markdown pages).

Build: ``scripts/docs`` (warnings are errors; the tests build it the same way).
"""

from __future__ import annotations

import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE / "_ext"))

project = "dyrac-bench"
author = "dyrac-bench contributors"
copyright = "dyrac-bench contributors, MIT licence"

extensions = [
    "myst_parser",
    "cli_reference",  # docs/_ext/cli_reference.py: cli/reference.md from the argparse parsers
]
source_suffix = {".md": "markdown"}
root_doc = "index"
exclude_patterns = ["_build", "README.md"]

# headings up to ### get anchors, so [text](page.md#a-heading) is checked by the build
myst_heading_anchors = 3
myst_enable_extensions = ["colon_fence", "dollarmath"]
# a console block is shown as a shell session; the tests run it (docs/development/docs.md)
highlight_language = "none"

html_theme = "furo"
html_title = "dyrac-bench"
html_static_path: list[str] = []
html_show_sourcelink = False

# every cross-reference must resolve
nitpicky = True
