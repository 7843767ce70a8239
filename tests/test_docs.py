"""The project documents itself: every document the code and the docs point at exists."""

from __future__ import annotations

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent

# Topic pages other branches are adding; while one is absent its links are not yet checked.
ARRIVING = {"rig.md", "identification.md", "tuning.md", "studies.md", "fast-path.md", "files-and-exit-codes.md"}

SOURCES = [*ROOT.glob("pneumo_cli/**/*.py"), *ROOT.glob("plugins/**/*.py"), *ROOT.glob("profiles/**/*.yaml"),
           *ROOT.glob("examples/**/*.yaml"), *ROOT.glob("examples/**/*.md"), *ROOT.glob("docs/**/*.md")]


def test_no_reference_to_a_design_document_the_repository_does_not_contain():
    offenders = [f"{p.relative_to(ROOT)}:{n}" for p in SOURCES if p.suffix != ".md" or "docs" not in p.parts
                 for n, line in enumerate(p.read_text(encoding="utf-8").splitlines(), 1) if re.search(r"\bDESIGN\b", line)]
    # identify, tune and report are being rewritten on their own branches; they drop the word there.
    offenders = [o for o in offenders if not o.startswith(("pneumo_cli/identify", "pneumo_cli/tune", "pneumo_cli/report"))]
    assert not offenders, offenders


def test_every_docs_path_named_in_the_code_exists():
    missing = []
    for path in SOURCES:
        for match in re.finditer(r"\bdocs/[\w./-]+\.md", path.read_text(encoding="utf-8")):
            target = ROOT / match.group(0)
            if not target.is_file() and target.name not in ARRIVING:
                missing.append(f"{path.relative_to(ROOT)}: {match.group(0)}")
    assert not missing, missing


def test_every_relative_link_in_the_docs_resolves():
    missing = []
    pages = list(ROOT.glob("docs/**/*.md"))
    assert len(pages) >= 8  # the design notes and the guide's index and six steps
    for page in pages:
        for target in re.findall(r"\]\(([^)#]+)(?:#[^)]*)?\)", page.read_text(encoding="utf-8")):
            if "://" in target:
                continue
            resolved = (page.parent / target).resolve()
            if not resolved.exists() and resolved.name not in ARRIVING:
                missing.append(f"{page.relative_to(ROOT)}: {target}")
    assert not missing, missing


def test_files_the_design_notes_cite_exist():
    text = (ROOT / "docs" / "design.md").read_text(encoding="utf-8")
    cited = set(re.findall(r"`((?:pneumo_cli|plugins|tests|examples|bench|profiles|docs)/[\w./-]*\w)`", text))
    assert len(cited) > 15
    missing = [c for c in sorted(cited) if not (ROOT / c).exists()]
    assert not missing, missing
