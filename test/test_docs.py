"""The README and docs name only paths that exist (history/ keeps superseded reports as they were written)."""
import re
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
DOCS = [REPO / "README.md", *sorted((REPO / "docs").glob("*.md")), *sorted((REPO / "docs" / "models").glob("*.md")),
        REPO / "docs" / "results" / "README.md"]
#: a repository path named in prose: these folders, then a file or folder name
NAMED = re.compile(r"(?<![\w./-])((?:docs|bench|gvdepth_core|gvdepth_ros|configs|params|test|bags)/[\w./-]*[\w/])")
LINK = re.compile(r"\]\(([^)#\s]+)(?:#[^)]*)?\)")
#: placeholders in prose (the pattern of a file, or the user's own file a command writes)
PATTERN = re.compile(r"[*{}<>]|NAME|NNNN|mine")
#: a removed file may be named with where it is now
IN_HISTORY = re.compile(r"^[^\n]{0,40}in git history")


def named_paths(doc: Path) -> list[tuple[str, Path]]:
    text = doc.read_text()
    found = [(m.group(1), REPO / m.group(1)) for m in NAMED.finditer(text) if not IN_HISTORY.match(text[m.end():])]
    found += [(m, (doc.parent / m).resolve()) for m in LINK.findall(text) if "://" not in m]
    return [(name, path) for name, path in found if not PATTERN.search(name)]


def exists(path: Path) -> bool:
    """The path, or a report named without its extension (``--out docs/results/scan`` writes scan.md and .json)."""
    return path.exists() or any(path.parent.glob(path.name + ".*"))


@pytest.mark.parametrize("doc", DOCS, ids=lambda p: str(p.relative_to(REPO)))
def test_every_path_a_doc_names_exists(doc):
    missing = sorted({name for name, path in named_paths(doc) if not exists(path)})
    assert not missing, f"{doc.relative_to(REPO)} names paths that do not exist: {missing}"


def test_the_check_finds_a_missing_path(tmp_path):
    doc = tmp_path / "x.md"
    doc.write_text("see `bench/no_such_script.py` and [this](nowhere.md)")
    names = {name for name, path in named_paths(doc) if not exists(path)}
    assert names == {"bench/no_such_script.py", "nowhere.md"}
    doc.write_text("`bench/gone.py`, in git history at abc1234, and `docs/results/scan` (its .md and .json)")
    assert {name for name, path in named_paths(doc) if not exists(path)} == set()
