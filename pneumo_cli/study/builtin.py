"""The shipped studies (package data ``pneumo_profiles/studies/*.yaml``) and study files by path."""

from __future__ import annotations

import os
from pathlib import Path

from pneumo_cli.errors import ProfileError
from pneumo_cli.profiles import loader
from pneumo_cli.study.model import StudyDefinition, parse

STUDIES = "studies"


def names() -> list[str]:
    return loader.shipped_names(STUDIES)


def _is_path(ref: str) -> bool:
    return ref.endswith((".yaml", ".yml")) or "/" in ref or "\\" in ref or Path(ref).is_file()


def load_with_source(ref: str | os.PathLike) -> tuple[StudyDefinition, str]:
    """(definition, display name) of a shipped study by name or a study file by path."""
    text_ref = os.fspath(ref)
    if _is_path(text_ref):
        path = Path(text_ref)
        source = str(path)
        if not path.is_file():
            raise ProfileError(source, "", "no such study file")
        try:
            text = path.read_text(encoding="utf-8")
        except (OSError, UnicodeDecodeError) as exc:
            raise ProfileError(source, "", f"cannot read: {exc}") from None
    else:
        resource = loader.shipped_dir(STUDIES) / f"{text_ref}.yaml"
        source = f"{text_ref}.yaml"
        if not resource.is_file():
            raise ProfileError(text_ref, "", f"unknown study; shipped: {', '.join(names())}; or give a path to a .yaml file")
        text = resource.read_text(encoding="utf-8")
    data = loader.parse_yaml(text, source)
    return parse(data, source), source


def load(ref: str | os.PathLike) -> StudyDefinition:
    return load_with_source(ref)[0]


def describe() -> list[tuple[str, str]]:
    """(name, description) of every shipped study."""
    return [(name, load(name).description) for name in names()]
