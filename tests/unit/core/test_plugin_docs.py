"""docs/plugins.md shows the example plugin package exactly as it is shipped (and CI installs
and tests that package), so the documented plugin runs as written."""

from __future__ import annotations

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[3]
MARKED_BLOCK = re.compile(r"<!-- (plugins/robotstack-example/\S+) -->\n```\w*\n(.*?)```\n", re.S)


def test_every_file_of_the_example_plugin_is_in_the_docs_as_it_is() -> None:
    docs = (ROOT / "docs" / "plugins.md").read_text()
    blocks = dict(MARKED_BLOCK.findall(docs))
    package = ROOT / "plugins" / "robotstack-example"
    files = {
        str(path.relative_to(ROOT))
        for path in package.rglob("*")
        if path.is_file() and path.suffix in (".py", ".toml") and "__pycache__" not in path.parts
    }
    files.discard("plugins/robotstack-example/src/robotstack_example/__init__.py")  # a docstring
    assert set(blocks) == files
    for name, text in blocks.items():
        assert (ROOT / name).read_text() == text, name
