"""Shared helpers for the benchmark scripts: machine description and Markdown tables."""

import json
import os
import platform
import sys
import time
from pathlib import Path

import torch

from ncds_drake.compiled.cache import cpu as cpu_of_this_machine

DOCS = Path(__file__).resolve().parent.parent / "docs" / "benchmarks"


def machine() -> str:
    cpu = cpu_of_this_machine()["cpu"]
    return (f"{cpu}, {os.cpu_count()} cores, torch {torch.__version__} ({torch.get_num_threads()} threads), "
            f"Python {platform.python_version()}")


def table(header: list[str], rows: list[list]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(str(c) for c in row) + " |" for row in rows]
    return "\n".join(lines)


def write_report(name: str, title: str, body: str, raw=None) -> Path:
    """Print the report and write it to docs/benchmarks/NAME.md with the command that made it;
    ``raw`` (JSON-ready), the numbers behind the table, goes to NAME.json beside it."""
    command = "python " + " ".join([os.path.relpath(sys.argv[0])] + sys.argv[1:])
    DOCS.mkdir(parents=True, exist_ok=True)
    if raw is not None:
        (DOCS / f"{name}.json").write_text(json.dumps(raw, indent=1, default=float))
        body += f"\n\nRaw numbers: `docs/benchmarks/{name}.json`."
    text = (f"# {title}\n\nMade by `{command}` on {time.strftime('%Y-%m-%d')}.\n"
            f"Machine: {machine()}.\n\n{body}\n")
    print(text)
    path = DOCS / f"{name}.md"
    path.write_text(text)
    return path
