"""A helper the tests share: JSON read as a strict parser reads it (jq, JavaScript, most
databases), refusing NaN, Infinity and -Infinity, which Python's json module accepts."""

import json
from pathlib import Path
from typing import Any


def _refuse(constant: str) -> Any:
    raise ValueError(f"not standard JSON: {constant}")


def strict_loads(text: str | bytes) -> Any:
    """``json.loads`` that refuses the non-standard constants."""
    return json.loads(text, parse_constant=_refuse)


def strict_files(folder: Path) -> dict[str, Any]:
    """Every ``*.json`` under ``folder``, each read strictly: {path relative to folder: value}."""
    files = sorted(folder.rglob("*.json"))
    assert files, f"no JSON file under {folder}"
    return {str(path.relative_to(folder)): strict_loads(path.read_text()) for path in files}
