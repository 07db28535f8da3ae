"""How every benchmark prints its figures and writes its JSON, so their outputs read alike."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any


def print_rows(title: str, header: list[str], rows: list[list[str]]) -> None:
    """A titled, right-aligned table on stdout."""
    widths = [max(len(str(c)) for c in column) for column in zip(header, *rows, strict=True)]
    print(f"\n{title}")
    for line in (header, *rows):
        print("  ".join(str(c).rjust(w) for c, w in zip(line, widths, strict=True)))


def write_json(path: Path, figures: dict[str, Any]) -> None:
    path.write_text(json.dumps(figures, indent=2) + "\n")
    print(f"\nfigures written to {path}")
